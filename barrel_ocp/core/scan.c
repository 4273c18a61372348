/* The RK4 chunk of the fast path, compiled with a mode's generated functions (appended to
   their CasADi CodeGenerator source: bo_step, one RK4 step, and bo_g, the guards with
   their time derivatives and noise levels; see barrel_ocp/core/hybrid.py, _RK4Fns.scan).

   bo_scan integrates up to M output intervals of dt from (t0, x0) with nsub RK4 steps
   each, and does on the way what the event loop asks of a chunk (`_RK4Fns.chunk_scan`
   computes the same in CasADi symbols, for the interpreter): the guards, their rates and
   noise levels at every grid point; every stride-th interval again with 2 nsub steps and
   the local-error estimate of its result (16/15 of the difference in the weighted RMS
   norm of the tolerances rtol, atol: 1 = at the tolerance); how many states are at or
   below their lower limit at each point. Unlike a CasADi map it stops after the first
   interval that holds a candidate crossing (the rule of `_Run._candidates`: a sign
   change from >= -tol to < 0, or a cubic Hermite interpolant that dips below zero between
   positive ends; tol from the guards' noise levels at the chunk's first point) or a
   state that is not finite: nothing is computed past an event.

   Returns the number of intervals computed (0 when out of memory); *stop = 1 when the
   last one holds a candidate crossing, 2 when its state is not finite, else 0.
   Layouts are column-major as CasADi's: U (nu, M + 1), X (nx, M) scaled states, G, GD,
   N (ng, M + 1), err (ceil(M / stride)), low (M).

   bo_piece: one interval between events, the same steps and checks. */
#include <math.h>
#include <stdlib.h>
#include <string.h>

typedef struct {
    const casadi_real **arg;
    casadi_real **res;
    casadi_int *iw;
    casadi_real *w;
} bo_work;

static int bo_work_new(bo_work *wk) {
    casadi_int a1, r1, i1, w1, a2, r2, i2, w2;
    bo_step_work(&a1, &r1, &i1, &w1);
    bo_g_work(&a2, &r2, &i2, &w2);
    if (a2 > a1) a1 = a2;
    if (r2 > r1) r1 = r2;
    if (i2 > i1) i1 = i2;
    if (w2 > w1) w1 = w2;
    wk->arg = calloc(a1 + 1, sizeof(*wk->arg));
    wk->res = calloc(r1 + 1, sizeof(*wk->res));
    wk->iw = calloc(i1 + 1, sizeof(*wk->iw));
    wk->w = calloc(w1 + 1, sizeof(*wk->w));
    return wk->arg && wk->res && wk->iw && wk->w;
}

static void bo_work_free(bo_work *wk) {
    free(wk->arg); free(wk->res); free(wk->iw); free(wk->w);
}

/* n RK4 steps of h / n from t (the pp buffer holds p; its last two entries are set) */
static void bo_steps(bo_work *wk, int n, double t, double h, const double *x0, double *pp,
                     int np, const double *u, double *xf, double *tmp, int nx) {
    double hh = h / n;
    int i;
    memcpy(tmp, x0, sizeof(double) * nx);
    for (i = 0; i < n; i++) {
        pp[np] = t + i * hh;
        pp[np + 1] = hh;
        wk->arg[0] = tmp; wk->arg[1] = pp; wk->arg[2] = u;
        wk->res[0] = xf;
        bo_step(wk->arg, wk->res, wk->iw, wk->w, 0);
        if (i + 1 < n) memcpy(tmp, xf, sizeof(double) * nx);
    }
}

/* the guards at (t, x scaled) */
static void bo_guards(bo_work *wk, double t, const double *xs, const double *nominal,
                      const double *p, const double *u, double *g, double *gd, double *noise,
                      double *xu, int nx) {
    int i;
    for (i = 0; i < nx; i++) xu[i] = xs[i] * nominal[i];
    wk->arg[0] = &t; wk->arg[1] = xu; wk->arg[2] = p; wk->arg[3] = u;
    wk->res[0] = g; wk->res[1] = gd; wk->res[2] = noise;
    bo_g(wk->arg, wk->res, wk->iw, wk->w, 0);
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
static double bo_error(const double *xb, const double *fine, double rtol, double atol,
                       int nx) {
    double s = 0;
    int j;
    for (j = 0; j < nx; j++) {
        double d = (xb[j] - fine[j]) * (16.0 / 15.0) / (rtol * fabs(fine[j]) + atol);
        s += d * d;
    }
    return sqrt(s / nx);
}

/* One piece between events (`_RK4Fns.piece`): nsub RK4 steps over h from (t0, x0 scaled)
   to xf; with check, also xfine (2 nsub steps) and err, xf's local-error estimate; the
   guards, their rates, noise levels and tolerances (`_Run.gtol`) at (t0 + h, xf).
   Returns 0 when out of memory. */
int bo_piece(int nx, int np, int ng, const double *x0, const double *p, double t0, double h,
             const double *u, int nsub, int check, const double *nominal, double rtol,
             double atol, double abstol, double event_tol, double *xf, double *xfine,
             double *err, double *g, double *gd, double *noise, double *tol) {
    bo_work wk;
    double *pp = malloc(sizeof(double) * (np + 2)), *tmp = malloc(sizeof(double) * 2 * nx);
    int j;
    if (!pp || !tmp || !bo_work_new(&wk)) {
        free(pp); free(tmp);
        return 0;
    }
    memcpy(pp, p, sizeof(double) * np);
    bo_steps(&wk, nsub, t0, h, x0, pp, np, u, xf, tmp, nx);
    if (check) {
        bo_steps(&wk, 2 * nsub, t0, h, x0, pp, np, u, xfine, tmp, nx);
        *err = bo_error(xf, xfine, rtol, atol, nx);
    }
    if (ng) bo_guards(&wk, t0 + h, xf, nominal, p, u, g, gd, noise, tmp + nx, nx);
    for (j = 0; j < ng; j++) tol[j] = abstol * noise[j] + 4 * event_tol * fabs(gd[j]);
    bo_work_free(&wk);
    free(pp); free(tmp);
    return 1;
}

int bo_scan(int nx, int np, int nu, int ng, const double *x0, const double *p, double t0,
            const double *U, int M, double dt, int nsub, const double *nominal,
            const double *lower, double rtol, double atol, double abstol, double event_tol,
            int stride, const double *herm, int nherm, double *X, double *G, double *GD,
            double *N, double *err, double *low, int *stop) {
    bo_work wk;
    double *pp, *tmp, *xu, *fine, *tol;
    int i, j, n = 0;
    *stop = 0;
    pp = malloc(sizeof(double) * (np + 2));
    tmp = malloc(sizeof(double) * (3 * nx + ng + 1));
    if (!pp || !tmp || !bo_work_new(&wk)) {
        free(pp); free(tmp);
        return 0;
    }
    memcpy(pp, p, sizeof(double) * np);
    xu = tmp + nx; fine = xu + nx; tol = fine + nx;
    bo_guards(&wk, t0, x0, nominal, p, U, G, GD, N, xu, nx);
    for (j = 0; j < ng; j++) tol[j] = abstol * N[j] + 4 * event_tol * fabs(GD[j]);
    for (i = 0; i < M; i++) {
        const double *xa = i ? X + (size_t)(i - 1) * nx : x0, *u = U + (size_t)i * nu;
        double *xb = X + (size_t)i * nx, t = t0 + dt * i, lowc = 0;
        int bad = 0;
        bo_steps(&wk, nsub, t, dt, xa, pp, np, u, xb, tmp, nx);
        n = i + 1;
        for (j = 0; j < nx; j++) {
            if (!isfinite(xb[j])) bad = 1;
            if (xb[j] * nominal[j] <= lower[j]) lowc += 1;
        }
        low[i] = lowc;
        if (i % stride == 0) {     /* the error sample: the half steps */
            bo_steps(&wk, 2 * nsub, t, dt, xa, pp, np, u, fine, tmp, nx);
            err[i / stride] = bo_error(xb, fine, rtol, atol, nx);
        }
        if (bad) { *stop = 2; break; }
        bo_guards(&wk, t0 + dt * (i + 1), xb, nominal, p, U + (size_t)(i + 1) * nu,
                  G + (size_t)(i + 1) * ng, GD + (size_t)(i + 1) * ng,
                  N + (size_t)(i + 1) * ng, xu, nx);
        for (j = 0; j < ng; j++)
            if (bo_candidate(G[(size_t)i * ng + j], GD[(size_t)i * ng + j],
                             G[(size_t)(i + 1) * ng + j], GD[(size_t)(i + 1) * ng + j],
                             dt, tol[j], herm, nherm))
                *stop = 1;
        if (*stop) break;
    }
    bo_work_free(&wk);
    free(pp); free(tmp);
    return n;
}
