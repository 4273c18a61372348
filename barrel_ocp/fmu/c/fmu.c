/* barrel-ocp's FMI 2.0 wrapper (Model Exchange and Co-Simulation in one binary) around a
   hybrid model exported by `barrel-ocp export-fmu`. The model itself (per-mode right-hand
   sides, guards, resets, outputs, one RK4 step per mode and the initial state x0(p)) is
   CasADi-generated C in model.c, described by the tables of model.h.

   Event rules (those of barrel_ocp/core/hybrid.py):
   - guard j of the current mode has the noise level tol_j = ATOL |dg/dx| nominal
     + 4 EVENT_TOL |dg/dt|; it fires when g_j < -tol_j (violated) or |g_j| <= tol_j while
     falling (grazing). The event indicator is g_j + tol_j: a tangency (g touching 0) does
     not cross it, and a reset that leaves a guard at exactly 0 starts it at +tol.
   - a chain of mode changes at one instant that would return to a mode already visited
     stops there if the blocked change only grazes its guard; if the guard is violated
     the model has no consistent mode (error). At most MAX_CHAIN changes at one instant,
     at most CHATTER_COUNT within CHATTER_WINDOW seconds.
   - Co-Simulation: fixed RK4 steps of at most BO_STEP inside each communication step;
     a guard that changes sign over a step (or whose cubic Hermite interpolant dips below
     zero) is located by the Illinois method on RK4 steps from the step's start to
     EVENT_TOL; the event is placed EVENT_TOL past the root.
   - RK4's stability at every mode entry (Co-Simulation): with rho the spectral radius of
     the Jacobian, a step h with h rho <= SAFE_RADIUS is stable whatever the eigenvalues'
     directions (fixed_step.py). rho is bounded from above by ||A^(2^6)||^(1/2^6), A the
     nominal-scaled Jacobian; where BO_STEP is above SAFE_RADIUS / bound the mode runs
     with STABILITY_MARGIN times that (logged) until the next mode entry. (The project's
     integrator switches to CVODES there instead.)
   Log messages are passed pre-formatted, without '%' (an importer in Python does not
   expand a format string's arguments). */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "model.h"

enum { PH_INSTANTIATED, PH_INIT, PH_EVENT, PH_CONT, PH_STEP, PH_TERMINATED, PH_ERROR };

/* Everything fmi2GetFMUstate saves: plain data, so copying it is serialising it. */
typedef struct {
    unsigned int magic, size;
    double t, x[BO_NX > 0 ? BO_NX : 1], p[BO_NP > 0 ? BO_NP : 1];
    double h;                                    /* the RK4 step in the current mode */
    int mode;
    int visited[BO_MAX_CHAIN + 2], nvisited;     /* the current event iteration's chain */
    int values_changed;                          /* valuesOfContinuousStatesChanged */
    int entry_pending;                           /* entry checks before the next step */
    double chatter[BO_CHATTER_COUNT + 1];        /* ring of the latest event times */
    int nchatter, ichatter;
    long nevents;
    int phase;
} bo_state;

typedef struct {
    bo_state s;
    fmi2Type type;
    char *name;
    fmi2CallbackFunctions cb;
    int log_events, log_errors;
    double start_time;
    const casadi_real *arg[BO_SZ_ARG];
    casadi_real *res[BO_SZ_RES];
    casadi_int iw[BO_SZ_IW > 0 ? BO_SZ_IW : 1];
    casadi_real *w;
} bo_inst;

#define STATE_MAGIC 0xB0F30002u

/* ---- logging ------------------------------------------------------------------------- */
static void say(bo_inst *c, fmi2Status st, const char *cat, const char *msg) {
    int on = (st == fmi2OK) ? c->log_events : c->log_errors;
    if (on && c->cb.logger) c->cb.logger(c->cb.componentEnvironment, c->name, st, cat, msg);
}

static fmi2Status fail(bo_inst *c, const char *msg) {
    say(c, fmi2Error, "logStatusError", msg);
    c->s.phase = PH_ERROR;
    return fmi2Error;
}

/* ---- calls of the generated functions ------------------------------------------------ */
static int call(bo_inst *c, bo_fn F, const double *a0, const double *a1, const double *a2,
                double *r0, double *r1, double *r2) {
    int i;
    for (i = 0; i < BO_SZ_ARG; i++) c->arg[i] = 0;
    for (i = 0; i < BO_SZ_RES; i++) c->res[i] = 0;
    c->arg[0] = a0; c->arg[1] = a1; c->arg[2] = a2;
    c->res[0] = r0; c->res[1] = r1; c->res[2] = r2;
    return F(c->arg, c->res, c->iw, c->w, 0);
}

static void rhs(bo_inst *c, double t, const double *x, double *dx) {
    call(c, BO_MODES[c->s.mode].f, &t, x, c->s.p, dx, 0, 0);
}

/* One RK4 step of h from (t, x) in the current mode. */
static void rk4(bo_inst *c, double t, const double *x, double h, double *xf) {
    double pp[BO_NP + 2];
    memcpy(pp, c->s.p, sizeof(double) * BO_NP);
    pp[BO_NP] = t; pp[BO_NP + 1] = h;
    call(c, BO_MODES[c->s.mode].rk4, x, pp, 0, xf, 0, 0);
}

/* Guards of the current mode with their time derivatives and noise levels. */
static int guards(bo_inst *c, double t, const double *x, double *g, double *gd, double *tol) {
    int j, ng = BO_MODES[c->s.mode].ng;
    double noise[BO_NG + 1];
    if (!ng) return 0;
    call(c, BO_MODES[c->s.mode].g, &t, x, c->s.p, g, gd, noise);
    for (j = 0; j < ng; j++) tol[j] = BO_ATOL * noise[j] + 4 * BO_EVENT_TOL * fabs(gd[j]);
    return ng;
}

/* The first guard that fires on entering the current mode at (t, x): violated, or at
   zero within its noise level and falling; -1 if none. */
static int fires(bo_inst *c, double t, const double *x, int *grazing) {
    double g[BO_NG + 1], gd[BO_NG + 1], tol[BO_NG + 1];
    int j, ng = guards(c, t, x, g, gd, tol);
    for (j = 0; j < ng; j++) {
        if (g[j] < -tol[j]) { *grazing = 0; return j; }
        if (g[j] <= tol[j] && gd[j] < 0) { *grazing = 1; return j; }
    }
    return -1;
}

static int all_finite(const double *x, int n) {
    int i;
    for (i = 0; i < n; i++) if (!isfinite(x[i])) return 0;
    return 1;
}

/* ---- mode changes -------------------------------------------------------------------- */
static void chain_start(bo_inst *c) {
    c->s.visited[0] = c->s.mode;
    c->s.nvisited = 1;
}

/* Guard j of the current mode fires at (t, x): the chain rules, the reset, the chatter
   count. Returns 1 (changed), 0 (a grazing change back into the chain: stop here) or -1
   (error, logged). */
static int change(bo_inst *c, int j, int grazing) {
    const bo_mode *m = &BO_MODES[c->s.mode];
    int k, target = m->target[j];
    double xp[BO_NX + 1];
    char msg[400];
    if (c->s.nvisited > 1)
        for (k = 0; k < c->s.nvisited; k++)
            if (c->s.visited[k] == target) {
                if (grazing) return 0;
                snprintf(msg, sizeof msg, "chattering: no consistent mode at t = %.9f s: "
                         "the chain returns to mode %s, whose guard %s is violated",
                         c->s.t, BO_MODES[target].name, m->guard[j]);
                fail(c, msg);
                return -1;
            }
    if (c->s.nvisited > BO_MAX_CHAIN) {
        snprintf(msg, sizeof msg, "chattering: more than %d mode changes at the same "
                 "instant t = %.9f s", BO_MAX_CHAIN, c->s.t);
        fail(c, msg);
        return -1;
    }
    call(c, m->reset[j], &c->s.t, c->s.x, c->s.p, xp, 0, 0);
    memcpy(c->s.x, xp, sizeof(double) * BO_NX);
    c->s.mode = target;
    c->s.visited[c->s.nvisited++] = target;
    c->s.values_changed = 1;
    c->s.nevents++;
    /* chatter: CHATTER_COUNT + 1 changes within CHATTER_WINDOW seconds */
    c->s.chatter[c->s.ichatter] = c->s.t;
    c->s.ichatter = (c->s.ichatter + 1) % (BO_CHATTER_COUNT + 1);
    if (c->s.nchatter < BO_CHATTER_COUNT + 1) c->s.nchatter++;
    else if (c->s.t - c->s.chatter[c->s.ichatter] <= BO_CHATTER_WINDOW) {
        snprintf(msg, sizeof msg, "chattering: %d mode changes within %g s up to t = %.6f s "
                 "(last guard %s); the hybrid model switches faster than it moves",
                 BO_CHATTER_COUNT + 1, BO_CHATTER_WINDOW, c->s.t, m->guard[j]);
        fail(c, msg);
        return -1;
    }
    if (c->log_events) {
        snprintf(msg, sizeof msg, "event at t = %.17g s: %s, %s -> %s", c->s.t, m->guard[j],
                 m->name, BO_MODES[target].name);
        say(c, fmi2OK, "logEvents", msg);
    }
    return 1;
}

/* The whole chain at the current instant (guard `first` fired, or -1: entry checks). */
static int resolve(bo_inst *c, int first) {
    int j = first, grazing = 0, r;
    chain_start(c);
    for (;;) {
        if (j < 0) j = fires(c, c->s.t, c->s.x, &grazing);
        if (j < 0) return 0;
        r = change(c, j, grazing);
        if (r <= 0) return r;
        j = -1;
    }
}

/* ---- Co-Simulation: RK4 with event location ------------------------------------------ */
/* An upper bound on the spectral radius of the Jacobian J (column-major): the infinity
   norm of A^64 to the power 1/64, A = D^-1 J D with D the nominal values; squarings with
   rescaling (the log of the scale carried) so that nothing overflows. */
static double spectral_bound(const double *J) {
    static const int K = 6;
    double A[BO_NX * BO_NX + 1], B[BO_NX * BO_NX + 1], logc = 0, s, r;
    int i, j, k, l, n = BO_NX;
    for (j = 0; j < n; j++)
        for (i = 0; i < n; i++) A[i + j * n] = J[i + j * n] * BO_NOMINAL[j] / BO_NOMINAL[i];
    for (k = 0; k <= K; k++) {
        s = 0;
        for (i = 0; i < n * n; i++) s = fmax(s, fabs(A[i]));
        if (s == 0 || !isfinite(s)) return s;
        for (i = 0; i < n * n; i++) A[i] /= s;
        logc += log(s) * ldexp(1.0, -k);        /* A0^(2^k) = A * c^(2^k) */
        if (k == K) break;
        for (j = 0; j < n; j++)
            for (i = 0; i < n; i++) {
                double v = 0;
                for (l = 0; l < n; l++) v += A[i + l * n] * A[l + j * n];
                B[i + j * n] = v;
            }
        memcpy(A, B, sizeof(double) * n * n);
    }
    r = 0;
    for (i = 0; i < n; i++) {
        double row = 0;
        for (j = 0; j < n; j++) row += fabs(A[i + j * n]);
        r = fmax(r, row);
    }
    return r > 0 ? exp(logc + log(r) * ldexp(1.0, -K)) : 0.0;
}

/* The RK4 step on entering the current mode at (t, x): BO_STEP, or less where it is not
   surely stable. */
static void entry_step(bo_inst *c) {
    double J[BO_NX * BO_NX + 1], rho, h = BO_STEP;
    char msg[300];
    if (BO_NX == 0) return;
    call(c, BO_MODES[c->s.mode].jac, &c->s.t, c->s.x, c->s.p, J, 0, 0);
    rho = spectral_bound(J);
    if (isfinite(rho) && BO_STEP * rho > BO_SAFE_RADIUS) {
        h = BO_STABILITY_MARGIN * BO_SAFE_RADIUS / rho;
        snprintf(msg, sizeof msg, "rk4: the step %.4g s is above the stability bound %.4g s "
                 "on entering mode %s at t = %.9f s; this mode runs with %.4g s", BO_STEP,
                 BO_SAFE_RADIUS / rho, BO_MODES[c->s.mode].name, c->s.t, h);
        say(c, fmi2OK, "logEvents", msg);
    }
    c->s.h = h;
}

static double guard_at(bo_inst *c, double ta, const double *xa, double tc, int j, double *xc) {
    double g[BO_NG + 1], gd[BO_NG + 1], tol[BO_NG + 1];
    rk4(c, ta, xa, tc - ta, xc);
    guards(c, tc, xc, g, gd, tol);
    return g[j];
}

/* For a guard without a plain sign change (a dip between positive ends, or a start at
   zero): a point with g > 0 followed by one with g < 0 (hybrid.py's _probe). */
static int probe(bo_inst *c, double ta, const double *xa, double tb, int j, double ga,
                 double gb, double tol, double *a, double *fa, double *b, double *fb) {
    double xc[BO_NX + 1], pc = 0, pf = 0, nc = 0, nf = 0, cc, fc;
    int k, pos = ga > tol, neg = 0;
    if (pos) { pc = ta; pf = ga; }
    for (k = 1; k < 8; k++) {
        cc = ta + (tb - ta) * k / 8.0;
        fc = guard_at(c, ta, xa, cc, j, xc);
        if (fc > 0 && !neg) { pos = 1; pc = cc; pf = fc; }
        else if (fc < 0) {
            if (pos) { *a = pc; *fa = pf; *b = cc; *fb = fc; return 1; }
            if (!neg) { neg = 1; nc = cc; nf = fc; }
        }
    }
    if (pos) {
        if (gb < 0) { *a = pc; *fa = pf; *b = tb; *fb = gb; return 1; }
        return 0;
    }
    if (ga > tol) return 0;
    if (!neg) {
        if (gb < 0) { neg = 1; nc = tb; nf = gb; } else return 0;
    }
    for (k = 0; k < 40; k++) {           /* geometric search towards the start */
        cc = ta + 0.125 * (nc - ta);
        fc = guard_at(c, ta, xa, cc, j, xc);
        if (fc > 0) { *a = cc; *fa = fc; *b = nc; *fb = nf; return 1; }
        if (fc < 0) { nc = cc; nf = fc; }
        if (cc - ta <= BO_EVENT_TOL) break;
    }
    *a = nc; *fa = 0.0; *b = nc; *fb = nf;   /* a zero-length excursion: the event is at nc */
    return 1;
}

/* Hermite interpolant of a guard between positive ends falling then rising: below 0? */
static int dips(double ga, double gda, double gb, double gdb, double h) {
    int k;
    for (k = 1; k < 32; k++) {
        double s = k / 32.0, s2 = s * s, s3 = s2 * s;
        double v = (2 * s3 - 3 * s2 + 1) * ga + (s3 - 2 * s2 + s) * h * gda
                 + (-2 * s3 + 3 * s2) * gb + (s3 - s2) * h * gdb;
        if (v < 0) return 1;
    }
    return 0;
}

/* One RK4 step [ta, tb] from xa in the current mode: the earliest guard crossing in it,
   located, or none. Returns the guard index (te, xe set) or -1 (xb set). */
static int step_locate(bo_inst *c, double ta, const double *xa, double tb, double *xb,
                       double *te, double *xe) {
    double ga[BO_NG + 1], gda[BO_NG + 1], tol[BO_NG + 1], gb[BO_NG + 1], gdb[BO_NG + 1];
    double tolb[BO_NG + 1], xc[BO_NX + 1], best = tb + 1;
    int j, ng, jbest = -1;
    rk4(c, ta, xa, tb - ta, xb);
    if (!all_finite(xb, BO_NX)) return -2;
    ng = guards(c, ta, xa, ga, gda, tol);
    if (!ng) return -1;
    guards(c, tb, xb, gb, gdb, tolb);
    for (j = 0; j < ng; j++) {
        double a = ta, fa = ga[j], b = tb, fb = gb[j], cc, fc;
        int side = 0, it = 0;
        int cand = (ga[j] >= -tol[j] && gb[j] < 0) ||
                   (ga[j] > 0 && gb[j] > 0 && gda[j] < 0 && gdb[j] > 0 &&
                    dips(ga[j], gda[j], gb[j], gdb[j], tb - ta));
        if (!cand) continue;
        if (fb >= 0 || fa <= tol[j])
            if (!probe(c, ta, xa, tb, j, ga[j], gb[j], tol[j], &a, &fa, &b, &fb)) continue;
        if (a >= best) continue;
        if (fa <= 0) b = a;
        while (b - a > BO_EVENT_TOL && it < 200) {    /* Illinois */
            it++;
            cc = b - fb * (b - a) / (fb - fa);
            if (!(a < cc && cc < b)) cc = 0.5 * (a + b);
            fc = guard_at(c, ta, xa, cc, j, xc);
            if (fc < 0) { b = cc; fb = fc; if (side == -1) fa *= 0.5; side = -1; }
            else if (fc > 0) { a = cc; fa = fc; if (side == 1) fb *= 0.5; side = 1; }
            else { b = cc; break; }
        }
        b = fmin(b + BO_EVENT_TOL, tb);    /* past the root: the guard negative beyond rounding */
        if (b < best) { best = b; jbest = j; }
    }
    if (jbest < 0) return -1;
    *te = best;
    rk4(c, ta, xa, best - ta, xe);
    return jbest;
}

/* From c->s.t to t_end: equal RK4 steps of at most the mode's step (as the project's
   integrator divides an output interval), each checked for events; after an event the
   step runs on from the event to the end of its grid interval. */
static fmi2Status advance(bo_inst *c, double t_end) {
    double H = t_end - c->s.t, xb[BO_NX + 1], xe[BO_NX + 1], te, tk, tb;
    long n = (long)ceil(H / c->s.h * (1 - 1e-12)), k;
    char msg[300];
    double t0 = c->s.t, hh;
    if (n < 1) n = 1;
    hh = H / n;
    for (k = 1; k <= n; k++) {
        tk = (k == n) ? t_end : t0 + k * hh;
        while (c->s.t < tk) {
            int j, last = c->s.t + c->s.h * (1 + 1e-12) >= tk;
            tb = last ? tk : c->s.t + c->s.h;   /* a step shrunk at a mode entry */
            j = step_locate(c, c->s.t, c->s.x, tb, xb, &te, xe);
            if (j == -2) {
                snprintf(msg, sizeof msg, "rk4: non-finite state between t = %.6f s and "
                         "%.6f s in mode %s", c->s.t, tb, BO_MODES[c->s.mode].name);
                return fail(c, msg);
            }
            if (j < 0) {
                memcpy(c->s.x, xb, sizeof(double) * BO_NX);
                c->s.t = tb;
                continue;
            }
            memcpy(c->s.x, xe, sizeof(double) * BO_NX);
            c->s.t = te;
            if (resolve(c, j) < 0) return fmi2Error;
            entry_step(c);
        }
    }
    return fmi2OK;
}

/* ---- instances ------------------------------------------------------------------------ */
static void init_state(bo_inst *c) {
    memset(&c->s, 0, sizeof c->s);
    c->s.magic = STATE_MAGIC;
    c->s.size = sizeof(bo_state);
    memcpy(c->s.p, BO_P_START, sizeof(double) * BO_NP);
    c->s.mode = BO_INITIAL_MODE;
    c->s.t = c->start_time;
    c->s.h = BO_STEP;
    c->s.phase = PH_INSTANTIATED;
}

static void initial_state(bo_inst *c) {
    call(c, BO_X0, c->s.p, 0, 0, c->s.x, 0, 0);
}

/* Before initialisation ends the states are x0(p) of the parameters set so far. */
static void sync_initial(bo_inst *c) {
    if (c->s.phase == PH_INIT || c->s.phase == PH_INSTANTIATED) initial_state(c);
}

/* The relations the parameters must keep (generated: each value >= 0). */
static int check_parameters(bo_inst *c, const char *where) {
    double v[BO_NCHECK + 1];
    char msg[400];
    int k;
    if (BO_NCHECK == 0) return 0;
    call(c, BO_CHECKS, c->s.p, 0, 0, v, 0, 0);
    for (k = 0; k < BO_NCHECK; k++)
        if (!(v[k] >= 0)) {
            snprintf(msg, sizeof msg, "%s: %s (short by %g)", where, BO_CHECK_MSG[k], -v[k]);
            fail(c, msg);
            return -1;
        }
    return 0;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn) {
    bo_inst *c;
    (void)fmuResourceLocation; (void)visible;
    if (!functions || !functions->allocateMemory || !functions->freeMemory) return NULL;
    if (!fmuGUID || strcmp(fmuGUID, BO_GUID) != 0) {
        if (functions->logger)
            functions->logger(functions->componentEnvironment, instanceName, fmi2Error,
                              "logStatusError", "fmi2Instantiate: the GUID does not match "
                              "this binary (" BO_GUID "): modelDescription.xml and the binary "
                              "come from different exports");
        return NULL;
    }
    c = (bo_inst *)functions->allocateMemory(1, sizeof(bo_inst));
    if (!c) return NULL;
    c->w = (casadi_real *)functions->allocateMemory(BO_SZ_W, sizeof(casadi_real));
    c->name = (char *)functions->allocateMemory(strlen(instanceName ? instanceName : "") + 1, 1);
    if (!c->w || !c->name) {
        if (c->w) functions->freeMemory(c->w);
        if (c->name) functions->freeMemory(c->name);
        functions->freeMemory(c);
        return NULL;
    }
    strcpy(c->name, instanceName ? instanceName : "");
    c->cb = *functions;
    c->type = fmuType;
    c->log_errors = 1;              /* errors are reported unless switched off */
    c->log_events = loggingOn ? 1 : 0;
    c->start_time = 0.0;
    init_state(c);
    return c;
}

void fmi2FreeInstance(fmi2Component comp) {
    bo_inst *c = (bo_inst *)comp;
    if (!c) return;
    c->cb.freeMemory(c->w);
    c->cb.freeMemory(c->name);
    c->cb.freeMemory(c);
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component comp, fmi2Boolean loggingOn, size_t n,
                               const fmi2String categories[]) {
    bo_inst *c = (bo_inst *)comp;
    size_t i;
    if (n == 0) { c->log_events = loggingOn ? 1 : 0; return fmi2OK; }
    for (i = 0; i < n; i++) {
        if (strcmp(categories[i], "logEvents") == 0) c->log_events = loggingOn ? 1 : 0;
        else if (strcmp(categories[i], "logStatusError") == 0) c->log_errors = loggingOn ? 1 : 0;
        else return fail(c, "fmi2SetDebugLogging: unknown log category (known: logEvents, "
                            "logStatusError)");
    }
    return fmi2OK;
}

fmi2Status fmi2SetupExperiment(fmi2Component comp, fmi2Boolean toleranceDefined,
                               fmi2Real tolerance, fmi2Real startTime,
                               fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    bo_inst *c = (bo_inst *)comp;
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    if (c->s.phase != PH_INSTANTIATED) return fail(c, "fmi2SetupExperiment: only after fmi2Instantiate");
    c->start_time = c->s.t = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component comp) {
    bo_inst *c = (bo_inst *)comp;
    if (c->s.phase != PH_INSTANTIATED) return fail(c, "fmi2EnterInitializationMode: only after fmi2Instantiate");
    c->s.phase = PH_INIT;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component comp) {
    bo_inst *c = (bo_inst *)comp;
    if (c->s.phase != PH_INIT) return fail(c, "fmi2ExitInitializationMode: not in initialization mode");
    if (check_parameters(c, "fmi2ExitInitializationMode") < 0) return fmi2Error;
    initial_state(c);
    if (!all_finite(c->s.x, BO_NX)) return fail(c, "fmi2ExitInitializationMode: the initial "
                                                   "state x0(p) is not finite; check the parameters");
    c->s.mode = BO_INITIAL_MODE;
    c->s.t = c->start_time;
    /* Entry checks at the start: a guard already past its threshold fires now. */
    if (resolve(c, -1) < 0) return fmi2Error;
    if (c->type == fmi2CoSimulation) entry_step(c);
    chain_start(c);              /* the importer's first event iteration follows */
    c->s.values_changed = 0;
    c->s.phase = (c->type == fmi2ModelExchange) ? PH_EVENT : PH_STEP;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component comp) {
    ((bo_inst *)comp)->s.phase = PH_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component comp) {
    bo_inst *c = (bo_inst *)comp;
    c->start_time = 0.0;
    init_state(c);
    return fmi2OK;
}

/* ---- values ---------------------------------------------------------------------------- */
/* Real value references: states [0, NX), derivatives [NX, 2 NX), parameters
   [2 NX, 2 NX + NP), outputs after them. Integer 0: the mode (1-based). */
#define VR_DER (BO_NX)
#define VR_PAR (2 * BO_NX)
#define VR_OUT (2 * BO_NX + BO_NP)
#define VR_END (2 * BO_NX + BO_NP + BO_NY)

fmi2Status fmi2GetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                       fmi2Real value[]) {
    bo_inst *c = (bo_inst *)comp;
    double dx[BO_NX + 1], y[BO_NY + 1], x[BO_NX + 1];
    int have_dx = 0, have_y = 0;
    size_t i;
    memcpy(x, c->s.x, sizeof(double) * BO_NX);
    if (c->s.phase == PH_INIT || c->s.phase == PH_INSTANTIATED)
        call(c, BO_X0, c->s.p, 0, 0, x, 0, 0);         /* states are calculated from p */
    for (i = 0; i < nvr; i++) {
        fmi2ValueReference r = vr[i];
        if (r < VR_DER) value[i] = x[r];
        else if (r < VR_PAR) {
            if (!have_dx) { call(c, BO_MODES[c->s.mode].f, &c->s.t, x, c->s.p, dx, 0, 0); have_dx = 1; }
            value[i] = dx[r - VR_DER];
        } else if (r < VR_OUT) value[i] = c->s.p[r - VR_PAR];
        else if (r < VR_END) {
            if (!have_y) { call(c, BO_MODES[c->s.mode].y, &c->s.t, x, c->s.p, y, 0, 0); have_y = 1; }
            value[i] = y[r - VR_OUT];
        } else return fail(c, "fmi2GetReal: unknown value reference");
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real value[]) {
    bo_inst *c = (bo_inst *)comp;
    size_t i;
    char msg[300];
    for (i = 0; i < nvr; i++) {
        fmi2ValueReference r = vr[i];
        if (r < VR_PAR || r >= VR_OUT)
            return fail(c, "fmi2SetReal: only parameters can be set (states are calculated "
                           "from them; derivatives and outputs are computed)");
        if (!BO_P_TUNABLE[r - VR_PAR] && c->s.phase != PH_INSTANTIATED && c->s.phase != PH_INIT) {
            snprintf(msg, sizeof msg, "fmi2SetReal: %s is a fixed parameter (set it before "
                     "initialization)", BO_P_NAME[r - VR_PAR]);
            return fail(c, msg);
        }
        if (!(value[i] >= BO_P_MIN[r - VR_PAR] && value[i] <= BO_P_MAX[r - VR_PAR])) {
            snprintf(msg, sizeof msg, "fmi2SetReal: %s = %g is outside its allowed range "
                     "[%g, %g]", BO_P_NAME[r - VR_PAR], value[i], BO_P_MIN[r - VR_PAR],
                     BO_P_MAX[r - VR_PAR]);
            return fail(c, msg);
        }
        c->s.p[r - VR_PAR] = value[i];
    }
    if (c->s.phase == PH_STEP || c->s.phase == PH_EVENT || c->s.phase == PH_CONT) {
        if (check_parameters(c, "fmi2SetReal") < 0) return fmi2Error;
        c->s.entry_pending = 1;     /* a parameter change may put a guard past zero */
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Integer value[]) {
    bo_inst *c = (bo_inst *)comp;
    size_t i;
    for (i = 0; i < nvr; i++) {
        if (vr[i] != 0) return fail(c, "fmi2GetInteger: unknown value reference");
        value[i] = c->s.mode + 1;
    }
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[]) {
    (void)vr; (void)value;
    return nvr ? fail((bo_inst *)comp, "fmi2SetInteger: the mode is an output") : fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Boolean value[]) {
    (void)vr; (void)value;
    return nvr ? fail((bo_inst *)comp, "fmi2GetBoolean: the model has no Boolean variables") : fmi2OK;
}

fmi2Status fmi2SetBoolean(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[]) {
    (void)vr; (void)value;
    return nvr ? fail((bo_inst *)comp, "fmi2SetBoolean: the model has no Boolean variables") : fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                         fmi2String value[]) {
    (void)vr; (void)value;
    return nvr ? fail((bo_inst *)comp, "fmi2GetString: the model has no String variables") : fmi2OK;
}

fmi2Status fmi2SetString(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[]) {
    (void)vr; (void)value;
    return nvr ? fail((bo_inst *)comp, "fmi2SetString: the model has no String variables") : fmi2OK;
}

/* ---- FMU state ------------------------------------------------------------------------- */
fmi2Status fmi2GetFMUstate(fmi2Component comp, fmi2FMUstate *st) {
    bo_inst *c = (bo_inst *)comp;
    if (!*st) *st = c->cb.allocateMemory(1, sizeof(bo_state));
    if (!*st) return fail(c, "fmi2GetFMUstate: out of memory");
    memcpy(*st, &c->s, sizeof(bo_state));
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component comp, fmi2FMUstate st) {
    bo_inst *c = (bo_inst *)comp;
    const bo_state *s = (const bo_state *)st;
    if (!s || s->magic != STATE_MAGIC || s->size != sizeof(bo_state))
        return fail(c, "fmi2SetFMUstate: not a state of this FMU");
    memcpy(&c->s, s, sizeof(bo_state));
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component comp, fmi2FMUstate *st) {
    bo_inst *c = (bo_inst *)comp;
    if (st && *st) { c->cb.freeMemory(*st); *st = NULL; }
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component comp, fmi2FMUstate st, size_t *size) {
    (void)comp; (void)st;
    *size = sizeof(bo_state);
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component comp, fmi2FMUstate st, fmi2Byte data[],
                                 size_t size) {
    if (size < sizeof(bo_state)) return fail((bo_inst *)comp, "fmi2SerializeFMUstate: buffer too small");
    memcpy(data, st, sizeof(bo_state));
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component comp, const fmi2Byte data[], size_t size,
                                   fmi2FMUstate *st) {
    bo_inst *c = (bo_inst *)comp;
    const bo_state *s = (const bo_state *)data;
    if (size != sizeof(bo_state) || s->magic != STATE_MAGIC || s->size != sizeof(bo_state))
        return fail(c, "fmi2DeSerializeFMUstate: not a serialised state of this FMU");
    if (!*st) *st = c->cb.allocateMemory(1, sizeof(bo_state));
    if (!*st) return fail(c, "fmi2DeSerializeFMUstate: out of memory");
    memcpy(*st, data, sizeof(bo_state));
    return fmi2OK;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component comp, const fmi2ValueReference u[],
                                        size_t nu, const fmi2ValueReference z[], size_t nz,
                                        const fmi2Real dv[], fmi2Real dz[]) {
    (void)u; (void)nu; (void)z; (void)nz; (void)dv; (void)dz;
    return fail((bo_inst *)comp, "fmi2GetDirectionalDerivative: not provided by this FMU");
}

/* ---- Model Exchange -------------------------------------------------------------------- */
fmi2Status fmi2EnterEventMode(fmi2Component comp) {
    bo_inst *c = (bo_inst *)comp;
    c->s.phase = PH_EVENT;
    chain_start(c);
    c->s.values_changed = 0;
    return fmi2OK;
}

/* One mode change per call while a chain continues (newDiscreteStatesNeeded). */
fmi2Status fmi2NewDiscreteStates(fmi2Component comp, fmi2EventInfo *info) {
    bo_inst *c = (bo_inst *)comp;
    int grazing = 0, j, r;
    info->newDiscreteStatesNeeded = fmi2False;
    info->terminateSimulation = fmi2False;
    info->nominalsOfContinuousStatesChanged = fmi2False;
    info->nextEventTimeDefined = fmi2False;
    info->nextEventTime = 0.0;
    c->s.entry_pending = 0;
    j = fires(c, c->s.t, c->s.x, &grazing);
    if (j >= 0) {
        r = change(c, j, grazing);
        if (r < 0) return fmi2Error;
        if (r > 0) info->newDiscreteStatesNeeded = fmi2True;
    }
    info->valuesOfContinuousStatesChanged = c->s.values_changed ? fmi2True : fmi2False;
    return fmi2OK;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component comp) {
    ((bo_inst *)comp)->s.phase = PH_CONT;
    return fmi2OK;
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component comp, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation) {
    bo_inst *c = (bo_inst *)comp;
    double g[BO_NG + 1], gd[BO_NG + 1], tol[BO_NG + 1];
    int j, ng = guards(c, c->s.t, c->s.x, g, gd, tol);
    (void)noSetFMUStatePriorToCurrentPoint;
    *enterEventMode = c->s.entry_pending ? fmi2True : fmi2False;
    *terminateSimulation = fmi2False;
    for (j = 0; j < ng; j++) if (g[j] < -tol[j]) *enterEventMode = fmi2True;
    return fmi2OK;
}

fmi2Status fmi2SetTime(fmi2Component comp, fmi2Real time) {
    ((bo_inst *)comp)->s.t = time;
    return fmi2OK;
}

fmi2Status fmi2SetContinuousStates(fmi2Component comp, const fmi2Real x[], size_t nx) {
    bo_inst *c = (bo_inst *)comp;
    if (nx != BO_NX) return fail(c, "fmi2SetContinuousStates: wrong number of states");
    memcpy(c->s.x, x, sizeof(double) * BO_NX);
    return fmi2OK;
}

fmi2Status fmi2GetDerivatives(fmi2Component comp, fmi2Real dx[], size_t nx) {
    bo_inst *c = (bo_inst *)comp;
    if (nx != BO_NX) return fail(c, "fmi2GetDerivatives: wrong number of states");
    sync_initial(c);
    rhs(c, c->s.t, c->s.x, dx);
    return fmi2OK;
}

fmi2Status fmi2GetEventIndicators(fmi2Component comp, fmi2Real z[], size_t ni) {
    bo_inst *c = (bo_inst *)comp;
    double g[BO_NG + 1], gd[BO_NG + 1], tol[BO_NG + 1];
    size_t j;
    int ng;
    if (ni != BO_NG) return fail(c, "fmi2GetEventIndicators: wrong number of indicators");
    sync_initial(c);
    ng = guards(c, c->s.t, c->s.x, g, gd, tol);
    for (j = 0; j < ni; j++) z[j] = ((int)j < ng) ? g[j] + tol[j] : 1.0;
    return fmi2OK;
}

fmi2Status fmi2GetContinuousStates(fmi2Component comp, fmi2Real x[], size_t nx) {
    bo_inst *c = (bo_inst *)comp;
    if (nx != BO_NX) return fail(c, "fmi2GetContinuousStates: wrong number of states");
    sync_initial(c);
    memcpy(x, c->s.x, sizeof(double) * BO_NX);
    return fmi2OK;
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component comp, fmi2Real x_nominal[], size_t nx) {
    bo_inst *c = (bo_inst *)comp;
    if (nx != BO_NX) return fail(c, "fmi2GetNominalsOfContinuousStates: wrong number of states");
    memcpy(x_nominal, BO_NOMINAL, sizeof(double) * BO_NX);
    return fmi2OK;
}

/* ---- Co-Simulation --------------------------------------------------------------------- */
fmi2Status fmi2SetRealInputDerivatives(fmi2Component comp, const fmi2ValueReference vr[],
                                       size_t nvr, const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr; (void)order; (void)value;
    return nvr ? fail((bo_inst *)comp, "fmi2SetRealInputDerivatives: the model has no inputs") : fmi2OK;
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component comp, const fmi2ValueReference vr[],
                                        size_t nvr, const fmi2Integer order[], fmi2Real value[]) {
    (void)vr; (void)order; (void)value;
    return nvr ? fail((bo_inst *)comp, "fmi2GetRealOutputDerivatives: not provided by this FMU") : fmi2OK;
}

fmi2Status fmi2DoStep(fmi2Component comp, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior) {
    bo_inst *c = (bo_inst *)comp;
    char msg[200];
    (void)noSetPrior;
    if (c->s.phase != PH_STEP) return fail(c, "fmi2DoStep: not in step mode");
    if (!(h > 0)) return fail(c, "fmi2DoStep: the communication step must be > 0");
    if (fabs(t - c->s.t) > 1e-9 * fmax(1.0, fabs(t))) {
        snprintf(msg, sizeof msg, "fmi2DoStep: currentCommunicationPoint %.12g s is not the "
                 "FMU's time %.12g s", t, c->s.t);
        return fail(c, msg);
    }
    c->s.t = t;
    if (c->s.entry_pending) {       /* after a parameter change */
        c->s.entry_pending = 0;
        if (resolve(c, -1) < 0) return fmi2Error;
        entry_step(c);
    }
    return advance(c, t + h);
}

fmi2Status fmi2CancelStep(fmi2Component comp) {
    return fail((bo_inst *)comp, "fmi2CancelStep: fmi2DoStep never runs asynchronously");
}

fmi2Status fmi2GetStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Status *value) {
    (void)s; (void)value;
    return fail((bo_inst *)comp, "fmi2GetStatus: fmi2DoStep never returns fmi2Pending");
}

fmi2Status fmi2GetRealStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Real *value) {
    bo_inst *c = (bo_inst *)comp;
    if (s != fmi2LastSuccessfulTime) return fail(c, "fmi2GetRealStatus: only fmi2LastSuccessfulTime");
    *value = c->s.t;
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Integer *value) {
    (void)s; (void)value;
    return fail((bo_inst *)comp, "fmi2GetIntegerStatus: no integer status");
}

fmi2Status fmi2GetBooleanStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Boolean *value) {
    (void)s; (void)value;
    return fail((bo_inst *)comp, "fmi2GetBooleanStatus: no boolean status");
}

fmi2Status fmi2GetStringStatus(fmi2Component comp, const fmi2StatusKind s, fmi2String *value) {
    (void)s; (void)value;
    return fail((bo_inst *)comp, "fmi2GetStringStatus: no string status");
}
