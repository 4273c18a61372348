/* The RK4 chunk and piece of the fast path, compiled with a mode's generated functions
   (appended to their CasADi CodeGenerator source: bo_step, one RK4 step on the scaled
   states, and bo_g, the guards with their time derivatives and noise levels; see
   barrel_ocp/core/fixed_step.py, CompiledScan, and hybrid.py, _Run.go).

   bo_new takes the sizes, the run's constants and the caller's buffers once and returns
   a context; the calls then take only what changes.

   bo_scan integrates up to M output intervals of dt from (t0, x0) with nsub RK4 steps
   each, and does on the way what the event loop asks of a chunk (`_RK4Fns.chunk_scan`
   computes the same in CasADi symbols, for the interpreter): the guards, their rates and
   noise levels at every grid point; every stride-th interval again with 2 nsub steps and
   the local-error estimate of its result (16/15 of the difference in the weighted RMS
   norm of the tolerances rtol, atol: 1 = at the tolerance); how many states are at or
   below their lower limit at each point. Unlike a CasADi map it stops after the first
   interval that holds a candidate crossing (`bo_candidate`, the rule of
   `_Run._candidates`; tol from the guards' noise levels at the chunk's first point), a
   state that is not finite, or an error sample above 1 (or not finite): nothing is
   computed past an event or past what the event loop will redo (`_Run._estimate` takes
   the chunk up to its first interval above the tolerances). Returns the number of
   intervals computed; *stop = 1 when the last one holds a candidate crossing, 2 when its
   state is not finite, 3 when its error sample is above 1 (and it holds no candidate),
   else 0. Layouts are column-major as CasADi's: U (nu, M + 1),
   X (nx, M) scaled states, G, GD, N (ng, M + 1), err (ceil(M / stride), room for M),
   low (M).

   bo_piece: one interval of h between events, the same steps and checks, and the
   guards' tolerances at its end (`_Run.gtol`). bo_guard_values: the guards and their
   tolerances at (t, x unscaled); bo_jacobian: the Jacobian of the right-hand side there
   (bo_jac, the entry check's). */
#include <math.h>
#include <stdlib.h>
#include <string.h>

typedef struct {
    int nx, np, nu, ng, M, nherm;
    const double *nominal, *lower, *herm;
    double rtol, atol, abstol, event_tol;
    /* the caller's buffers: inputs */
    const double *x0, *p, *U, *u;
    /* chunk outputs */
    double *X, *G, *GD, *N, *err, *low;
    /* piece outputs; J: bo_jacobian's (nx, nx) */
    double *xf, *xfine, *perr, *g, *gd, *noise, *tol, *J;
    /* owned here */
    const casadi_real **arg;
    casadi_real **res;
    casadi_int *iw;
    casadi_real *w;
    double *pp, *tmp;
} bo_ctx;

void bo_free(bo_ctx *c) {
    if (!c) return;
    free(c->arg); free(c->res); free(c->iw); free(c->w); free(c->pp); free(c->tmp);
    free(c);
}

bo_ctx *bo_new(int nx, int np, int nu, int ng, int M, const double *nominal,
               const double *lower, const double *herm, int nherm, double rtol, double atol,
               double abstol, double event_tol, const double *x0, const double *p,
               const double *U, const double *u, double *X, double *G, double *GD,
               double *N, double *err, double *low, double *xf, double *xfine, double *perr,
               double *g, double *gd, double *noise, double *tol, double *J) {
    casadi_int a1, r1, i1, w1, a2, r2, i2, w2, a3, r3, i3, w3;
    bo_ctx *c = calloc(1, sizeof(bo_ctx));
    if (!c) return 0;
    c->nx = nx; c->np = np; c->nu = nu; c->ng = ng; c->M = M;
    c->nominal = nominal; c->lower = lower; c->herm = herm; c->nherm = nherm;
    c->rtol = rtol; c->atol = atol; c->abstol = abstol; c->event_tol = event_tol;
    c->x0 = x0; c->p = p; c->U = U; c->u = u;
    c->X = X; c->G = G; c->GD = GD; c->N = N; c->err = err; c->low = low;
    c->xf = xf; c->xfine = xfine; c->perr = perr; c->g = g; c->gd = gd; c->noise = noise;
    c->tol = tol; c->J = J;
    bo_step_work(&a1, &r1, &i1, &w1);
    bo_g_work(&a2, &r2, &i2, &w2);
    bo_jac_work(&a3, &r3, &i3, &w3);
    if (a2 > a1) a1 = a2;
    if (r2 > r1) r1 = r2;
    if (i2 > i1) i1 = i2;
    if (w2 > w1) w1 = w2;
    if (a3 > a1) a1 = a3;
    if (r3 > r1) r1 = r3;
    if (i3 > i1) i1 = i3;
    if (w3 > w1) w1 = w3;
    c->arg = calloc(a1 + 4, sizeof(*c->arg));
    c->res = calloc(r1 + 3, sizeof(*c->res));
    c->iw = calloc(i1 + 1, sizeof(*c->iw));
    c->w = calloc(w1 + 1, sizeof(*c->w));
    c->pp = calloc(np + 2, sizeof(double));
    c->tmp = calloc(4 * nx + ng + 1, sizeof(double));
    if (!c->arg || !c->res || !c->iw || !c->w || !c->pp || !c->tmp) {
        bo_free(c);
        return 0;
    }
    return c;
}

/* n RK4 steps of h / n from (t, x0) to xf (scaled states; u held) */
static void bo_steps(bo_ctx *c, int n, double t, double h, const double *x0,
                     const double *u, double *xf) {
    double hh = h / n, *tmp = c->tmp;
    int i;
    memcpy(c->pp, c->p, sizeof(double) * c->np);
    memcpy(tmp, x0, sizeof(double) * c->nx);
    for (i = 0; i < n; i++) {
        c->pp[c->np] = t + i * hh;
        c->pp[c->np + 1] = hh;
        c->arg[0] = tmp; c->arg[1] = c->pp; c->arg[2] = u;
        c->res[0] = xf;
        bo_step(c->arg, c->res, c->iw, c->w, 0);
        if (i + 1 < n) memcpy(tmp, xf, sizeof(double) * c->nx);
    }
}

/* the guards, rates and noise levels at (t, x unscaled) */
static void bo_guards_u(bo_ctx *c, double t, const double *xu, const double *u, double *g,
                        double *gd, double *noise) {
    c->arg[0] = &t; c->arg[1] = xu; c->arg[2] = c->p; c->arg[3] = u;
    c->res[0] = g; c->res[1] = gd; c->res[2] = noise;
    bo_g(c->arg, c->res, c->iw, c->w, 0);
}

/* the same at (t, x scaled) */
static void bo_guards(bo_ctx *c, double t, const double *xs, const double *u, double *g,
                      double *gd, double *noise) {
    double *xu = c->tmp + 2 * c->nx;
    int i;
    for (i = 0; i < c->nx; i++) xu[i] = xs[i] * c->nominal[i];
    bo_guards_u(c, t, xu, u, g, gd, noise);
}

static void bo_tolerances(bo_ctx *c, const double *noise, const double *gd, double *tol) {
    int j;
    for (j = 0; j < c->ng; j++) tol[j] = c->abstol * noise[j] + 4 * c->event_tol * fabs(gd[j]);
}

/* The candidate test of one guard over an interval of h (`_Run._candidates`): values a, b
   and rates da, db at its ends, noise level tol; herm: the cubic Hermite basis at nherm
   points (rows of 4). */
int bo_candidate(double a, double da, double b, double db, double h, double tol,
                 const double *herm, int nherm) {
    int r;
    if (a >= -tol && b < 0) return 1;
    if (a > 0 && b > 0 && da < 0 && db > 0)
        for (r = 0; r < nherm; r++)
            if (herm[4 * r] * a + herm[4 * r + 1] * (h * da) + herm[4 * r + 2] * b +
                herm[4 * r + 3] * (h * db) < 0)
                return 1;
    return 0;
}

/* the local-error estimate of the result xb from the half steps' fine (scaled states) */
static double bo_error(bo_ctx *c, const double *xb, const double *fine) {
    double s = 0;
    int j;
    for (j = 0; j < c->nx; j++) {
        double d = (xb[j] - fine[j]) * (16.0 / 15.0) / (c->rtol * fabs(fine[j]) + c->atol);
        s += d * d;
    }
    return sqrt(s / c->nx);
}

void bo_piece(bo_ctx *c, double t0, double h, int nsub, int check) {
    bo_steps(c, nsub, t0, h, c->x0, c->u, c->xf);
    if (check) {
        bo_steps(c, 2 * nsub, t0, h, c->x0, c->u, c->xfine);
        *c->perr = bo_error(c, c->xf, c->xfine);
    }
    if (c->ng) {
        bo_guards(c, t0 + h, c->xf, c->u, c->g, c->gd, c->noise);
        bo_tolerances(c, c->noise, c->gd, c->tol);
    }
}

/* the Jacobian of the right-hand side at (t, x unscaled in x0, u): J, column-major */
void bo_jacobian(bo_ctx *c, double t) {
    c->arg[0] = &t; c->arg[1] = c->x0; c->arg[2] = c->p; c->arg[3] = c->u;
    c->res[0] = c->J;
    bo_jac(c->arg, c->res, c->iw, c->w, 0);
}

void bo_guard_values(bo_ctx *c, double t) {
    if (!c->ng) return;
    bo_guards_u(c, t, c->x0, c->u, c->g, c->gd, c->noise);
    bo_tolerances(c, c->noise, c->gd, c->tol);
}

int bo_scan(bo_ctx *c, double t0, int M, double dt, int nsub, int stride, int *stop) {
    int nx = c->nx, ng = c->ng, nu = c->nu, i, j, n = 0;
    double *fine = c->tmp + 3 * nx, *tol = c->tmp + 4 * nx;
    *stop = 0;
    if (M > c->M) M = c->M;
    bo_guards(c, t0, c->x0, c->U, c->G, c->GD, c->N);
    bo_tolerances(c, c->N, c->GD, tol);
    for (i = 0; i < M; i++) {
        const double *xa = i ? c->X + (size_t)(i - 1) * nx : c->x0, *u = c->U + (size_t)i * nu;
        double *xb = c->X + (size_t)i * nx, t = t0 + dt * i, lowc = 0;
        int bad = 0, over = 0;
        bo_steps(c, nsub, t, dt, xa, u, xb);
        n = i + 1;
        for (j = 0; j < nx; j++) {
            if (!isfinite(xb[j])) bad = 1;
            if (xb[j] * c->nominal[j] <= c->lower[j]) lowc += 1;
        }
        c->low[i] = lowc;
        if (i % stride == 0) {     /* the error sample: the half steps */
            bo_steps(c, 2 * nsub, t, dt, xa, u, fine);
            c->err[i / stride] = bo_error(c, xb, fine);
            if (!(c->err[i / stride] <= 1)) over = 1;
        }
        if (bad) { *stop = 2; break; }
        bo_guards(c, t0 + dt * (i + 1), xb, c->U + (size_t)(i + 1) * nu,
                  c->G + (size_t)(i + 1) * ng, c->GD + (size_t)(i + 1) * ng,
                  c->N + (size_t)(i + 1) * ng);
        for (j = 0; j < ng; j++)
            if (bo_candidate(c->G[(size_t)i * ng + j], c->GD[(size_t)i * ng + j],
                             c->G[(size_t)(i + 1) * ng + j], c->GD[(size_t)(i + 1) * ng + j],
                             dt, tol[j], c->herm, c->nherm))
                *stop = 1;
        if (!*stop && over) *stop = 3;
        if (*stop) break;
    }
    return n;
}
