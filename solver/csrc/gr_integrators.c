/* gr_integrators.c -- compiled integrators for any gr_model (see gr_model.h, gr_integrators.h).
 *
 * Methods
 *   GR_DOPRI5  Dormand-Prince 5(4), FSAL, PI step-size control and 4th-order dense output exactly
 *              as in Hairer's dopri5.f (safe 0.9, fac1 0.2, fac2 10, beta 0.04).
 *   GR_RODAS4  Hairer-Wanner RODAS (rodas.f, METH=1): 6-stage stiffly accurate Rosenbrock method
 *              of order 4(3), analytic Jacobian (forward-difference Jacobian if model->jac is NULL),
 *              df/dt by a forward difference in t, dense LU with partial pivoting, Gustafsson's
 *              predictive step-size controller, and RODAS's own 3rd-order continuous output
 *              (the D2x/D3x coefficients of rodas.f) for event location.
 *
 * Both methods step exactly onto every target time (gr_solve: every t_out[k]; advance(): its
 * target); outputs and the state derivative written there are evaluated at the integrated state.
 * gr_solve_dense steps onto the first and the last t_out only and takes every other row's state
 * from the dense output of the step that holds it (outputs, derivatives and modes the model's own
 * at that state); the indicators are checked at those rows too, so that an excursion between two
 * step ends that a row shows is located as an event (row_crossing).
 *
 * Events.  After every accepted step the indicators are evaluated at the step end; an indicator
 * whose sign differs strictly from its reference sign triggers root location on the dense output
 * (Illinois-modified regula falsi with the safeguards of SUNDIALS' cvRootfind) to
 * ttol = 100*eps*(|t| + |h|) in time.  Because the dense output of a step that crosses a kink of
 * the right-hand side is much less accurate than its endpoint, that root is refined once: the step
 * is recomputed from its start to the left end of the root's final bracket (where no indicator has
 * changed sign: none of its stages sees the right-hand side beyond the kink, whose jump would
 * otherwise enter the state with weight h*b6) and the root is located on that step's dense output
 * continued past its end by up to 2 % of the step, the smooth solution up to the kink (see
 * finish_refined: an earlier root inside the recomputed step is located on its dense output; none
 * within reach, the step is committed and the next one finds it).  A DOPRI5 step rejected by its error test that crosses an event is recomputed to
 * the root's first guess on its dense output instead of being retried at the controller's smaller
 * step; if that passes the error test it ends the search as a refined step does
 * (rejected_across_an_event).  The event time is the right end of the final bracket,
 * where the indicator has strictly changed sign; the state is set to the interpolated state there,
 * update_modes() is called and the method restarts (f re-evaluated, no FSAL reuse, new Jacobian)
 * whether or not update_modes() changed anything.  Reference signs after a restart are the signs
 * there, so the same root is not found again; an indicator that is exactly 0 at the restart point
 * takes the sign it has at t* - dlook at the same state if it has one (a time event on the restart
 * point, e.g. a step signal at a communication point), else (a slip speed set to 0 by update_modes)
 * the sign it has at t* + dlook (dlook = 10*ttol) from
 * the next step's dense output and is left out of the root search until then.  GR_ZENO_MAX events
 * in a row, each closer than 100*dlook to the previous one, stop the run with GR_ERR_ZENO.
 *
 * Statistics and budgets.  steps = accepted steps (a step truncated at an event counts once; the
 * recomputation that refines an event root is not a step, its evaluations are in n_rhs/n_lu; a
 * rejected step recomputed to an event root is a rejected attempt and, if it passes, a step);
 * rejected = rejected attempts, including retries after a singular iteration matrix; n_rhs counts
 * every call of model->rhs (initial step, df/dt, finite-difference Jacobian, dx at outputs);
 * events = located event instants (the event log has one record per indicator that changed sign
 * there); mode_switches = update_modes() calls that returned GR_MODES_CHANGED;
 * active_set_exhausted = those that returned GR_MODES_EXHAUSTED (a run-time friction group's
 * active-set iteration ran out and took the least violating modes), t_active_set_exhausted the
 * first such event (NaN if none).  max_steps bounds the step
 * attempts (accepted + rejected) of one API call; max_wall is checked every 1024 attempts and
 * *cancel (if given) before every attempt (GR_ERR_INTERRUPTED).  The stateful integrator's counters,
 * wall time and t_stiff accumulate from reset(); status, t_fail, worst_state, worst_output and
 * message describe the last call.  worst_state is the state whose derivative went non-finite first
 * (GR_ERR_NONFINITE), else the state with the largest scaled error in the last attempted step.
 * gr_solve also fails (GR_ERR_NONFINITE, worst_output) at a non-finite output: no row has NaN.
 *
 * Stiffness (DOPRI5).  Hairer's test of dopri5.f runs after every 1000th accepted step and after
 * every accepted step while it is counting: h*|lambda| ~ h*|k7 - k6| / |x_new - y_stage6|; 15
 * estimates above 3.25 without 6 below in between mean the step is held by stability, not
 * accuracy (stats->t_stiff records where).  The test only observes; while stiff, a call with a
 * step budget stops with GR_ERR_STIFF once the remaining attempts times the larger of the current
 * step and the mean step of the call cannot reach the end of the call (the last t_out, or
 * advance()'s target) -- a run that would end in GR_ERR_MAX_STEPS anyway, stopped early with the
 * reason.  The step sequence never changes.
 *
 * Inputs.  gr_solve holds u constant (NULL: zeros).  advance(t, p, u0, du) uses
 * u(t) = u0 + du*(t - t_start); u0 == NULL continues from the current value, du == NULL means
 * constant; with both NULL the previous ramp goes on.  A change of p or of the inputs restarts the
 * method (they may be discontinuous).
 *
 * Rules: C99, libm only, no global mutable state, no allocation after gr_integrator_new(),
 * no I/O (snprintf into stats->message only when a run stops).
 */
#if !defined(_WIN32) && !defined(_POSIX_C_SOURCE)
#define _POSIX_C_SOURCE 200112L  /* clock_gettime; and snprintf, which macOS hides below 200112 */
#endif
#include "gr_integrators.h"

#include <float.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#define GR_EPS DBL_EPSILON
#define GR_ZENO_MAX 100
#define GR_ROOT_MAXIT 200
#define GR_EVENT_REACH 0.02    /* how far past its end a refined step's dense output may place a root */
#define GR_SING_MAX 5
#define GR_NSTIFF 1000          /* dopri5.f NSTIFF: accepted steps between stiffness tests */
#define GR_STIFF_HLAMB 3.25     /* dopri5.f: h*|lambda| beyond which a step counts as stiff */
#define GR_STIFF_N 15           /* stiff estimates in a row that make the problem stiff */
#define GR_NONSTIFF_N 6         /* non-stiff estimates that clear the count */

/* ------------------------------------------------------------------------------------------ */
/* Dormand-Prince 5(4) coefficients (dopri5.f)                                                 */
/* ------------------------------------------------------------------------------------------ */
static const double DP_C2 = 0.2, DP_C3 = 0.3, DP_C4 = 0.8, DP_C5 = 8.0 / 9.0;
static const double DP_A21 = 0.2;
static const double DP_A31 = 3.0 / 40.0, DP_A32 = 9.0 / 40.0;
static const double DP_A41 = 44.0 / 45.0, DP_A42 = -56.0 / 15.0, DP_A43 = 32.0 / 9.0;
static const double DP_A51 = 19372.0 / 6561.0, DP_A52 = -25360.0 / 2187.0,
                    DP_A53 = 64448.0 / 6561.0, DP_A54 = -212.0 / 729.0;
static const double DP_A61 = 9017.0 / 3168.0, DP_A62 = -355.0 / 33.0, DP_A63 = 46732.0 / 5247.0,
                    DP_A64 = 49.0 / 176.0, DP_A65 = -5103.0 / 18656.0;
static const double DP_A71 = 35.0 / 384.0, DP_A73 = 500.0 / 1113.0, DP_A74 = 125.0 / 192.0,
                    DP_A75 = -2187.0 / 6784.0, DP_A76 = 11.0 / 84.0;
static const double DP_E1 = 71.0 / 57600.0, DP_E3 = -71.0 / 16695.0, DP_E4 = 71.0 / 1920.0,
                    DP_E5 = -17253.0 / 339200.0, DP_E6 = 22.0 / 525.0, DP_E7 = -1.0 / 40.0;
static const double DP_D1 = -12715105075.0 / 11282082432.0, DP_D3 = 87487479700.0 / 32700410799.0,
                    DP_D4 = -10690763975.0 / 1880347072.0, DP_D5 = 701980252875.0 / 199316789632.0,
                    DP_D6 = -1453857185.0 / 822651844.0, DP_D7 = 69997945.0 / 29380423.0;
/* step-size control (dopri5.f defaults) */
static const double DP_SAFE = 0.9, DP_FAC1 = 0.2, DP_FAC2 = 10.0, DP_BETA = 0.04;

/* ------------------------------------------------------------------------------------------ */
/* RODAS coefficients (rodas.f, ROCOE, METH = 1)                                               */
/* ------------------------------------------------------------------------------------------ */
static const double RO_C2 = 0.386, RO_C3 = 0.21, RO_C4 = 0.63;
static const double RO_D1 = 0.25, RO_D2 = -0.1043, RO_D3 = 0.1035, RO_D4 = -0.3620000000000023e-01;
static const double RO_A21 = 0.1544000000000000e+01;
static const double RO_A31 = 0.9466785280815826e+00, RO_A32 = 0.2557011698983284e+00;
static const double RO_A41 = 0.3314825187068521e+01, RO_A42 = 0.2896124015972201e+01,
                    RO_A43 = 0.9986419139977817e+00;
static const double RO_A51 = 0.1221224509226641e+01, RO_A52 = 0.6019134481288629e+01,
                    RO_A53 = 0.1253708332932087e+02, RO_A54 = -0.6878860361058950e+00;
static const double RO_C21 = -0.5668800000000000e+01;
static const double RO_C31 = -0.2430093356833875e+01, RO_C32 = -0.2063599157091915e+00;
static const double RO_C41 = -0.1073529058151375e+00, RO_C42 = -0.9594562251023355e+01,
                    RO_C43 = -0.2047028614809616e+02;
static const double RO_C51 = 0.7496443313967647e+01, RO_C52 = -0.1024680431464352e+02,
                    RO_C53 = -0.3399990352819905e+02, RO_C54 = 0.1170890893206160e+02;
static const double RO_C61 = 0.8083246795921522e+01, RO_C62 = -0.7981132988064893e+01,
                    RO_C63 = -0.3152159432874371e+02, RO_C64 = 0.1631930543123136e+02,
                    RO_C65 = -0.6058818238834054e+01;
static const double RO_GAMMA = 0.25;
static const double RO_D21 = 0.1012623508344586e+02, RO_D22 = -0.7487995877610167e+01,
                    RO_D23 = -0.3480091861555747e+02, RO_D24 = -0.7992771707568823e+01,
                    RO_D25 = 0.1025137723295662e+01;
static const double RO_D31 = -0.6762803392801253e+00, RO_D32 = 0.6087714651680015e+01,
                    RO_D33 = 0.1643084320892478e+02, RO_D34 = 0.2476722511418386e+02,
                    RO_D35 = -0.6594389125716872e+01;
/* step-size control (rodas.f defaults): 0.2 <= hnew/h <= 6 */
static const double RO_SAFE = 0.9, RO_FAC1 = 5.0, RO_FAC2 = 1.0 / 6.0;

/* ------------------------------------------------------------------------------------------ */
/* The integrator object                                                                       */
/* ------------------------------------------------------------------------------------------ */
struct gr_integrator {
    const gr_model *m;
    int nx, np, nu, ny, ng, nm;
    /* options */
    int method;
    double rtol, h0, hmax, max_wall;
    long max_steps;
    const volatile int *cancel;   /* NULL: never cancelled */
    double *atol;                 /* [nx] */
    /* current point */
    int ready;                    /* reset() succeeded */
    double t;
    double *x;                    /* [nx] */
    int *mode;                    /* [max(nm,1)] */
    double *p;                    /* [max(np,1)] copy of the parameters */
    double *u0, *du, *u;          /* inputs: u(t) = u0 + du*(t - tu) */
    double tu;
    int has_du;
    double *f0;                   /* f(t, x) */
    int f0_ok;
    /* step-size control */
    double h;                     /* proposal for the next step */
    int h_ok, last_rejected, n_sing;
    double facold;                /* DOPRI5 PI controller memory */
    double hacc, erracc;          /* RODAS Gustafsson controller memory */
    int have_acc;
    /* events */
    double *g0, *g1, *glook, *gbuf0, *gbuf1, *gbuf2, *gext;   /* [ng] */
    signed char *sgn;             /* reference signs, 0 = unknown */
    signed char *pend;            /* indicator was exactly 0 at the last restart */
    int look;                     /* some indicator waits for its sign at t_look */
    double t_look, t_last_ev;
    int zeno_n;
    /* work */
    double *xn, *xi, *ytmp, *dy;  /* [nx] */
    double *k[7];                 /* [nx] each; DOPRI5 uses k[1..6] (+f0 as k1), RODAS k[0..5] */
    double *cont[5];              /* dense output coefficients */
    int dense_ok;
    double h_step;                /* length of the step being processed */
    double *J, *E, *dfdt;         /* RODAS: [nx*nx], [nx*nx], [nx] */
    int *piv;
    int jac_ok;
    int worst;                    /* worst-error state of the last attempted step */
    int diag, nf_state;           /* diagnostic re-run: first non-finite rhs component */
    /* budget of the current API call */
    long attempts;
    double wall_t0;
    double t_begin, t_final;      /* span of the current call (stiffness budget projection) */
    /* DOPRI5 stiffness test (dopri5.f IASTI/NONSTI/HLAMB) */
    int iasti, nonsti;
    double hlamb;
    gr_stats st;
    /* optional event log */
    double *ev_t, *ev_x;
    int *ev_index, *ev_dir;
    long ev_cap, ev_n;
    /* gr_solve_dense: the rows still to write, filled from each step's dense output */
    const double *smp_t;
    double *smp_x, *smp_y, *smp_dx, *xs;   /* xs [nx]: the state of a row when x_out is NULL */
    int *smp_mode;
    int smp_k, smp_n;
};

/* ------------------------------------------------------------------------------------------ */
static double now_seconds(void)
{
#if defined(_WIN32)
    return (double)clock() / (double)CLOCKS_PER_SEC;
#else
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
#endif
}

static const double *u_at(gr_integrator *it, double t)
{
    int i;
    if (it->nu == 0) return NULL;
    if (!it->has_du) return it->u0;
    for (i = 0; i < it->nu; i++) it->u[i] = it->u0[i] + it->du[i] * (t - it->tu);
    return it->u;
}

static int first_nonfinite(const double *v, int n);

static void f_eval(gr_integrator *it, double t, const double *x, double *out)
{
    it->m->rhs(t, x, it->p, u_at(it, t), it->mode, out);
    it->st.n_rhs++;
    if (it->diag && it->nf_state < 0) it->nf_state = first_nonfinite(out, it->nx);
}

static void g_eval(gr_integrator *it, double t, const double *x, double *out)
{
    if (it->ng > 0) it->m->events(t, x, it->p, u_at(it, t), it->mode, out);
}

static int first_nonfinite(const double *v, int n)
{
    int i;
    for (i = 0; i < n; i++)
        if (!isfinite(v[i])) return i;
    return -1;
}

static int fail(gr_integrator *it, int status, int worst, const char *fmt, double a)
{
    it->st.status = status;
    it->st.t_fail = it->t;
    it->st.worst_state = worst;
    snprintf(it->st.message, sizeof it->st.message, fmt, a, it->t);
    return status;
}

static double dlook_at(double t, double h)
{
    return 1000.0 * GR_EPS * (fabs(t) + fabs(h));   /* = 10 * ttol */
}

/* ------------------------------------------------------------------------------------------ */
/* Dense LU with partial pivoting (row-major, in place)                                        */
/* ------------------------------------------------------------------------------------------ */
static int lu_factor(double *a, int n, int *piv)
{
    int i, j, k;
    for (k = 0; k < n; k++) {
        int p = k;
        double amax = fabs(a[k * n + k]);
        for (i = k + 1; i < n; i++) {
            double v = fabs(a[i * n + k]);
            if (v > amax) { amax = v; p = i; }
        }
        piv[k] = p;
        if (!(amax > 0.0) || !isfinite(amax)) return k + 1;
        if (p != k) {
            double *rk = a + k * n, *rp = a + p * n;
            for (j = 0; j < n; j++) { double tmp = rk[j]; rk[j] = rp[j]; rp[j] = tmp; }
        }
        {
            const double inv = 1.0 / a[k * n + k];
            const double *rk = a + k * n;
            for (i = k + 1; i < n; i++) {
                double *ri = a + i * n;
                const double l = ri[k] * inv;
                ri[k] = l;
                if (l != 0.0)
                    for (j = k + 1; j < n; j++) ri[j] -= l * rk[j];
            }
        }
    }
    return 0;
}

static void lu_solve(const double *a, int n, const int *piv, double *b)
{
    int i, j;
    for (i = 0; i < n; i++) {
        int p = piv[i];
        if (p != i) { double tmp = b[i]; b[i] = b[p]; b[p] = tmp; }
    }
    for (i = 1; i < n; i++) {
        const double *ri = a + i * n;
        double s = b[i];
        for (j = 0; j < i; j++) s -= ri[j] * b[j];
        b[i] = s;
    }
    for (i = n - 1; i >= 0; i--) {
        const double *ri = a + i * n;
        double s = b[i];
        for (j = i + 1; j < n; j++) s -= ri[j] * b[j];
        b[i] = s / ri[i];
    }
}

/* ------------------------------------------------------------------------------------------ */
/* Initial step (Hairer's HINIT)                                                                */
/* ------------------------------------------------------------------------------------------ */
static double hinit(gr_integrator *it, int iord, double tend)
{
    const int n = it->nx;
    const double *x = it->x, *f0 = it->f0;
    double dnf = 0.0, dny = 0.0, der2 = 0.0, der12, h, h1, hmax;
    int i;
    hmax = tend - it->t;
    if (it->hmax > 0.0 && it->hmax < hmax) hmax = it->hmax;
    for (i = 0; i < n; i++) {
        const double sk = it->atol[i] + it->rtol * fabs(x[i]);
        dnf += (f0[i] / sk) * (f0[i] / sk);
        dny += (x[i] / sk) * (x[i] / sk);
    }
    if (dnf <= 1e-10 || dny <= 1e-10) h = 1e-6;
    else h = sqrt(dny / dnf) * 0.01;
    if (h > hmax) h = hmax;
    for (i = 0; i < n; i++) it->ytmp[i] = x[i] + h * f0[i];
    f_eval(it, it->t + h, it->ytmp, it->dy);
    for (i = 0; i < n; i++) {
        const double sk = it->atol[i] + it->rtol * fabs(x[i]);
        const double d = (it->dy[i] - f0[i]) / sk;
        der2 += d * d;
    }
    der2 = sqrt(der2) / h;
    der12 = der2 > sqrt(dnf) ? der2 : sqrt(dnf);
    if (!isfinite(der12)) h1 = h * 1e-3;
    else if (der12 <= 1e-15) h1 = (1e-6 > h * 1e-3) ? 1e-6 : h * 1e-3;
    else h1 = pow(0.01 / der12, 1.0 / (double)iord);
    h = 100.0 * h;
    if (h1 < h) h = h1;
    if (h > hmax) h = hmax;
    if (!(h > 0.0)) h = 1e-6 * (fabs(it->t) + 1.0);
    return h;
}

/* RMS of the local error estimate delta scaled by atol + rtol*max(|x|, |xn|) over the states;  */
/* records the state with the largest share in it->worst.  NaN if xn or the error is not finite. */
static double error_norm(gr_integrator *it, const double *delta)
{
    const int n = it->nx;
    const double *x = it->x, *xn = it->xn;
    double err = 0.0, emax = -1.0;
    int i, worst = -1;
    for (i = 0; i < n; i++) {
        const double ax = fabs(x[i]), axn = fabs(xn[i]);
        const double sk = it->atol[i] + it->rtol * (ax > axn ? ax : axn);
        const double e = delta[i] / sk;
        const double e2 = e * e;
        if (!isfinite(xn[i]) || !isfinite(e2)) {
            it->worst = i;
            return NAN;
        }
        err += e2;
        if (e2 > emax) { emax = e2; worst = i; }
    }
    it->worst = worst;
    return sqrt(err / (double)n);
}

/* ------------------------------------------------------------------------------------------ */
/* One DOPRI5 step from (it->t, it->x) with f0 = f(t, x): writes it->xn, k[1..6], dy and returns*/
/* the error norm (NaN if anything is not finite).                                              */
/* ------------------------------------------------------------------------------------------ */
static double dp5_step(gr_integrator *it, double h, double tn)
{
    const int n = it->nx;
    const double t = it->t;
    const double *x = it->x, *k1 = it->f0;
    double *y = it->ytmp, *xn = it->xn, *dy = it->dy;
    double *k2 = it->k[1], *k3 = it->k[2], *k4 = it->k[3], *k5 = it->k[4], *k6 = it->k[5],
           *k7 = it->k[6];
    int i;

    for (i = 0; i < n; i++) y[i] = x[i] + h * (DP_A21 * k1[i]);
    f_eval(it, t + DP_C2 * h, y, k2);
    for (i = 0; i < n; i++) y[i] = x[i] + h * (DP_A31 * k1[i] + DP_A32 * k2[i]);
    f_eval(it, t + DP_C3 * h, y, k3);
    for (i = 0; i < n; i++) y[i] = x[i] + h * (DP_A41 * k1[i] + DP_A42 * k2[i] + DP_A43 * k3[i]);
    f_eval(it, t + DP_C4 * h, y, k4);
    for (i = 0; i < n; i++)
        y[i] = x[i] + h * (DP_A51 * k1[i] + DP_A52 * k2[i] + DP_A53 * k3[i] + DP_A54 * k4[i]);
    f_eval(it, t + DP_C5 * h, y, k5);
    for (i = 0; i < n; i++)
        y[i] = x[i] + h * (DP_A61 * k1[i] + DP_A62 * k2[i] + DP_A63 * k3[i] + DP_A64 * k4[i] +
                           DP_A65 * k5[i]);
    f_eval(it, tn, y, k6);
    for (i = 0; i < n; i++)
        xn[i] = x[i] + h * (DP_A71 * k1[i] + DP_A73 * k3[i] + DP_A74 * k4[i] + DP_A75 * k5[i] +
                            DP_A76 * k6[i]);
    f_eval(it, tn, xn, k7);
    for (i = 0; i < n; i++)    /* dy is free during a DOPRI5 step */
        dy[i] = h * (DP_E1 * k1[i] + DP_E3 * k3[i] + DP_E4 * k4[i] + DP_E5 * k5[i] +
                     DP_E6 * k6[i] + DP_E7 * k7[i]);
    return error_norm(it, dy);
}

static void dp5_dense_prepare(gr_integrator *it)
{
    const int n = it->nx;
    const double h = it->h_step;
    const double *x = it->x, *xn = it->xn, *k1 = it->f0;
    const double *k3 = it->k[2], *k4 = it->k[3], *k5 = it->k[4], *k6 = it->k[5], *k7 = it->k[6];
    double *c0 = it->cont[0], *c1 = it->cont[1], *c2 = it->cont[2], *c3 = it->cont[3],
           *c4 = it->cont[4];
    int i;
    for (i = 0; i < n; i++) {
        const double ydiff = xn[i] - x[i];
        const double bspl = h * k1[i] - ydiff;
        c0[i] = x[i];
        c1[i] = ydiff;
        c2[i] = bspl;
        c3[i] = ydiff - h * k7[i] - bspl;
        c4[i] = h * (DP_D1 * k1[i] + DP_D3 * k3[i] + DP_D4 * k4[i] + DP_D5 * k5[i] +
                     DP_D6 * k6[i] + DP_D7 * k7[i]);
    }
}

/* ------------------------------------------------------------------------------------------ */
/* One RODAS step.  Returns the error norm, NaN for non-finite values, -1 for a singular matrix */
/* ------------------------------------------------------------------------------------------ */
static void jac_eval(gr_integrator *it)
{
    const int n = it->nx;
    const double t = it->t;
    int i, j;
    if (it->m->jac) {
        it->m->jac(t, it->x, it->p, u_at(it, t), it->mode, it->J);
    } else {   /* forward differences, column by column (rodas.f) */
        for (j = 0; j < n; j++) {
            const double xs = it->x[j];
            const double delt = sqrt(GR_EPS * (fabs(xs) > 1e-5 ? fabs(xs) : 1e-5));
            it->x[j] = xs + delt;
            f_eval(it, t, it->x, it->dy);
            it->x[j] = xs;
            for (i = 0; i < n; i++) it->J[i * n + j] = (it->dy[i] - it->f0[i]) / delt;
        }
    }
    it->st.n_jac++;
    {   /* df/dt by a forward difference; the step is made exactly representable */
        const double delt0 = sqrt(GR_EPS * (fabs(t) > 1e-5 ? fabs(t) : 1e-5));
        const double tt = t + delt0;
        const double delt = tt - t;
        f_eval(it, tt, it->x, it->dy);
        for (i = 0; i < n; i++) it->dfdt[i] = (it->dy[i] - it->f0[i]) / delt;
    }
    it->jac_ok = 1;
}

static double ros_step(gr_integrator *it, double h, double tn)
{
    const int n = it->nx;
    const double t = it->t;
    const double *x = it->x, *f0 = it->f0, *fx = it->dfdt;
    double *y = it->ytmp, *dy = it->dy, *xn = it->xn, *E = it->E;
    double *k1 = it->k[0], *k2 = it->k[1], *k3 = it->k[2], *k4 = it->k[3], *k5 = it->k[4],
           *k6 = it->k[5];
    const double fac = 1.0 / (h * RO_GAMMA);
    const double hc21 = RO_C21 / h, hc31 = RO_C31 / h, hc32 = RO_C32 / h, hc41 = RO_C41 / h,
                 hc42 = RO_C42 / h, hc43 = RO_C43 / h, hc51 = RO_C51 / h, hc52 = RO_C52 / h,
                 hc53 = RO_C53 / h, hc54 = RO_C54 / h, hc61 = RO_C61 / h, hc62 = RO_C62 / h,
                 hc63 = RO_C63 / h, hc64 = RO_C64 / h, hc65 = RO_C65 / h;
    const double hd1 = h * RO_D1, hd2 = h * RO_D2, hd3 = h * RO_D3, hd4 = h * RO_D4;
    int i;

    if (!it->jac_ok) {
        jac_eval(it);
        i = first_nonfinite(it->J, n * n);
        if (i >= 0) { it->worst = i / n; return NAN; }
        i = first_nonfinite(it->dfdt, n);
        if (i >= 0) { it->worst = i; return NAN; }
    }
    for (i = 0; i < n * n; i++) E[i] = -it->J[i];
    for (i = 0; i < n; i++) E[i * n + i] += fac;
    it->st.n_lu++;
    if (lu_factor(E, n, it->piv) != 0) return -1.0;

    for (i = 0; i < n; i++) k1[i] = f0[i] + hd1 * fx[i];
    lu_solve(E, n, it->piv, k1);
    for (i = 0; i < n; i++) y[i] = x[i] + RO_A21 * k1[i];
    f_eval(it, t + RO_C2 * h, y, dy);
    for (i = 0; i < n; i++) k2[i] = dy[i] + hd2 * fx[i] + hc21 * k1[i];
    lu_solve(E, n, it->piv, k2);
    for (i = 0; i < n; i++) y[i] = x[i] + RO_A31 * k1[i] + RO_A32 * k2[i];
    f_eval(it, t + RO_C3 * h, y, dy);
    for (i = 0; i < n; i++) k3[i] = dy[i] + hd3 * fx[i] + (hc31 * k1[i] + hc32 * k2[i]);
    lu_solve(E, n, it->piv, k3);
    for (i = 0; i < n; i++) y[i] = x[i] + RO_A41 * k1[i] + RO_A42 * k2[i] + RO_A43 * k3[i];
    f_eval(it, t + RO_C4 * h, y, dy);
    for (i = 0; i < n; i++)
        k4[i] = dy[i] + hd4 * fx[i] + (hc41 * k1[i] + hc42 * k2[i] + hc43 * k3[i]);
    lu_solve(E, n, it->piv, k4);
    for (i = 0; i < n; i++)
        y[i] = x[i] + RO_A51 * k1[i] + RO_A52 * k2[i] + RO_A53 * k3[i] + RO_A54 * k4[i];
    f_eval(it, tn, y, dy);
    for (i = 0; i < n; i++)
        k5[i] = dy[i] + (hc51 * k1[i] + hc52 * k2[i] + hc53 * k3[i] + hc54 * k4[i]);
    lu_solve(E, n, it->piv, k5);
    for (i = 0; i < n; i++) y[i] += k5[i];          /* embedded solution */
    f_eval(it, tn, y, dy);
    for (i = 0; i < n; i++)
        k6[i] = dy[i] + (hc61 * k1[i] + hc62 * k2[i] + hc63 * k3[i] + hc64 * k4[i] +
                         hc65 * k5[i]);
    lu_solve(E, n, it->piv, k6);
    for (i = 0; i < n; i++) xn[i] = y[i] + k6[i];   /* new solution */
    return error_norm(it, k6);
}

static void ros_dense_prepare(gr_integrator *it)
{
    const int n = it->nx;
    const double *k1 = it->k[0], *k2 = it->k[1], *k3 = it->k[2], *k4 = it->k[3], *k5 = it->k[4];
    int i;
    for (i = 0; i < n; i++) {
        it->cont[0][i] = it->x[i];
        it->cont[1][i] = it->xn[i];
        it->cont[2][i] = RO_D21 * k1[i] + RO_D22 * k2[i] + RO_D23 * k3[i] + RO_D24 * k4[i] +
                         RO_D25 * k5[i];
        it->cont[3][i] = RO_D31 * k1[i] + RO_D32 * k2[i] + RO_D33 * k3[i] + RO_D34 * k4[i] +
                         RO_D35 * k5[i];
    }
}

/* ------------------------------------------------------------------------------------------ */
/* Dense output of the step being processed: [it->t, it->t + it->h_step]                        */
/* ------------------------------------------------------------------------------------------ */
static void dense_eval(gr_integrator *it, double t, double *out)
{
    const int n = it->nx;
    const double s = (t - it->t) / it->h_step, s1 = 1.0 - s;
    const double *c0 = it->cont[0], *c1 = it->cont[1], *c2 = it->cont[2], *c3 = it->cont[3];
    int i;
    if (!it->dense_ok) {
        if (it->method == GR_RODAS4) ros_dense_prepare(it);
        else dp5_dense_prepare(it);
        it->dense_ok = 1;
    }
    if (it->method == GR_RODAS4) {
        for (i = 0; i < n; i++) out[i] = c0[i] * s1 + s * (c1[i] + s1 * (c2[i] + s * c3[i]));
    } else {
        const double *c4 = it->cont[4];
        for (i = 0; i < n; i++)
            out[i] = c0[i] + s * (c1[i] + s1 * (c2[i] + s * (c3[i] + s1 * c4[i])));
    }
}

/* ------------------------------------------------------------------------------------------ */
/* Events                                                                                       */
/* ------------------------------------------------------------------------------------------ */
/* Reference signs at a restart point t (values g there).  An indicator that is exactly 0 has no
 * sign yet: it takes the sign it has at t + dlook (on the next step's dense output) and is left
 * out of the root search until then.  Every other indicator keeps the sign it has at t; since an
 * event time is the right end of the final bracket, where the indicator has strictly changed
 * sign, the root just located is never found again. */
static void restart_signs(gr_integrator *it, const double *g, double t, double h)
{
    int i, zero = 0;
    it->look = 0;
    for (i = 0; i < it->ng; i++) zero |= g[i] == 0.0;
    /* an indicator exactly 0 that depends on time (a step signal switching here: a restart on
     * its root, as at a communication point) takes the sign it has just before t, at the same
     * state, so the crossing that follows is an event; a state indicator set to 0 (a slip speed
     * by update_modes) is 0 there too and stays pending */
    if (zero) g_eval(it, t - fmax(dlook_at(t, h), 1e-300), it->x, it->glook);   /* dlook is 0 at t = h = 0 */
    for (i = 0; i < it->ng; i++) {
        const double gi = g[i] != 0.0 ? g[i] : it->glook[i];
        it->sgn[i] = (signed char)(gi > 0.0 ? 1 : (gi < 0.0 ? -1 : 0));
        it->pend[i] = (signed char)(it->sgn[i] == 0);
        if (it->pend[i]) it->look = 1;
    }
    it->t_look = t + dlook_at(t, h);
}

/* Restart at the current point: new f, new Jacobian, new indicator reference signs. */
static void restart(gr_integrator *it)
{
    it->f0_ok = 0;
    it->jac_ok = 0;
    if (it->ng > 0) {
        g_eval(it, it->t, it->x, it->g0);
        restart_signs(it, it->g0, it->t, it->h_ok ? it->h : 0.0);
    }
}

static void log_event(gr_integrator *it, double t, int index, int dir, const double *x)
{
    if (it->ev_n < it->ev_cap) {
        const long k = it->ev_n;
        if (it->ev_t) it->ev_t[k] = t;
        if (it->ev_index) it->ev_index[k] = index;
        if (it->ev_dir) it->ev_dir[k] = dir;
        if (it->ev_x) memcpy(it->ev_x + k * (long)it->nx, x, sizeof(double) * (size_t)it->nx);
    }
    it->ev_n++;
}

/* Earliest root of the indicators on the dense output of the current step, in [tl, tr] where
 * the reference signs hold at tl (values gl) and some indicator has changed sign at tr (it->g1).
 * Returns the right end of the final bracket; *ghi_out points at the indicator values there, and
 * *tlo_out (if not NULL) is the bracket's left end, where no indicator has changed sign yet. */
static double locate_root(gr_integrator *it, double tl, const double *gl, double tr,
                          const double **ghi_out, double *tlo_out)
{
    const int ng = it->ng;
    const double ttol = 100.0 * GR_EPS * (fabs(tr) + it->h_step);
    double *glo = it->gbuf0, *ghi = it->gbuf1, *gmid = it->gbuf2, *tmp;
    double tlo = tl, thi = tr, alpha = 1.0, maxfrac = 0.0;
    int i, imax = -1, side = 0, sideprev = -1, iter;

    memcpy(glo, gl, sizeof(double) * (size_t)ng);
    memcpy(ghi, it->g1, sizeof(double) * (size_t)ng);
    for (i = 0; i < ng; i++) {
        if (it->sgn[i] != 0 && it->sgn[i] * ghi[i] < 0.0) {
            const double d = ghi[i] - glo[i];
            const double frac = d != 0.0 ? fabs(ghi[i] / d) : 1.0;
            if (frac > maxfrac || imax < 0) { maxfrac = frac; imax = i; }
        }
    }
    for (iter = 0; iter < GR_ROOT_MAXIT && thi - tlo > ttol; iter++) {
        double tmid, denom;
        int sgnchg = 0;
        if (sideprev == side) alpha = (side == 2) ? alpha * 2.0 : alpha * 0.5;
        else alpha = 1.0;
        denom = ghi[imax] - alpha * glo[imax];
        if (glo[imax] * ghi[imax] >= 0.0 || denom == 0.0) tmid = 0.5 * (tlo + thi);
        else tmid = thi - (thi - tlo) * ghi[imax] / denom;
        if (!(tmid - tlo >= 0.5 * ttol)) {
            const double fracint = (thi - tlo) / ttol;
            const double fracsub = fracint > 5.0 ? 0.1 : 0.5 / fracint;
            tmid = tlo + fracsub * (thi - tlo);
        }
        if (!(thi - tmid >= 0.5 * ttol)) {
            const double fracint = (thi - tlo) / ttol;
            const double fracsub = fracint > 5.0 ? 0.1 : 0.5 / fracint;
            tmid = thi - fracsub * (thi - tlo);
        }
        dense_eval(it, tmid, it->xi);
        g_eval(it, tmid, it->xi, gmid);
        sideprev = side;
        maxfrac = 0.0;
        /* only a strict sign change counts: an indicator exactly 0 has not crossed yet, so the
         * final right end is a point where the indicator has strictly changed sign and the
         * model's mode logic sees the new side */
        for (i = 0; i < ng; i++) {
            if (it->sgn[i] != 0 && it->sgn[i] * gmid[i] < 0.0) {
                const double d = gmid[i] - glo[i];
                const double frac = d != 0.0 ? fabs(gmid[i] / d) : 1.0;
                if (!sgnchg || frac > maxfrac) { maxfrac = frac; imax = i; }
                sgnchg = 1;
            }
        }
        if (sgnchg) {
            thi = tmid; tmp = ghi; ghi = gmid; gmid = tmp;
            side = 1;
        } else {
            tlo = tmid; tmp = glo; glo = gmid; gmid = tmp;
            side = 2;
        }
    }
    *ghi_out = ghi;
    if (tlo_out) *tlo_out = tlo;
    return thi;
}

/* The event at tev (indicator values ghi there, state it->xi) ends the step: log it, move the
 * state there, call update_modes and restart. */
static int apply_event(gr_integrator *it, double tev, const double *ghi)
{
    const int ng = it->ng, n = it->nx;
    int i, ret = 0;
    /* log the indicators that changed sign, with the state before update_modes */
    for (i = 0; i < ng; i++)
        if (it->sgn[i] != 0 && it->sgn[i] * ghi[i] < 0.0)
            log_event(it, tev, i, -it->sgn[i], it->xi);
    it->t = tev;
    memcpy(it->x, it->xi, sizeof(double) * (size_t)n);
    it->st.events++;
    {
        const double dl = dlook_at(tev, it->h_step);
        if (tev - it->t_last_ev <= 100.0 * dl) it->zeno_n++;
        else it->zeno_n = 0;
        it->t_last_ev = tev;
        if (it->zeno_n >= GR_ZENO_MAX)
            return fail(it, GR_ERR_ZENO, -1,
                        "Zeno: %.0f events in a row without progress in time (t=%.17g)",
                        (double)GR_ZENO_MAX);
    }
    if (it->m->update_modes)
        ret = it->m->update_modes(tev, it->x, it->p, u_at(it, tev), it->mode);
    if (ret & GR_MODES_CHANGED) it->st.mode_switches++;
    if ((ret & GR_MODES_EXHAUSTED) && it->st.active_set_exhausted++ == 0) it->st.t_active_set_exhausted = tev;
    i = first_nonfinite(it->x, n);
    if (i >= 0)
        return fail(it, GR_ERR_NONFINITE, i,
                    "update_modes produced a non-finite state %.0f at t=%.17g", (double)i);
    it->f0_ok = 0;
    it->jac_ok = 0;
    if (ret & GR_MODES_CHANGED) g_eval(it, tev, it->x, it->g0);
    else memcpy(it->g0, ghi, sizeof(double) * (size_t)ng);
    restart_signs(it, it->g0, tev, it->h_step);
    return GR_OK;
}

static int any_crossing(const gr_integrator *it)
{
    int i;
    for (i = 0; i < it->ng; i++)
        if (it->sgn[i] != 0 && it->sgn[i] * it->g1[i] < 0.0) return 1;
    return 0;
}

static double method_step(gr_integrator *it, double h, double tn)
{
    double err;
    it->h_step = h;
    it->dense_ok = 0;
    err = it->method == GR_RODAS4 ? ros_step(it, h, tn) : dp5_step(it, h, tn);
    if (err != err) {
        /* Non-finite: the values spread through the stages, so recompute the step once, noting
         * the first right-hand-side component that goes non-finite (the origin). */
        const int worst = it->worst;
        it->diag = 1;
        it->nf_state = -1;
        if (it->method == GR_RODAS4) it->jac_ok = 0;
        (void)(it->method == GR_RODAS4 ? ros_step(it, h, tn) : dp5_step(it, h, tn));
        it->diag = 0;
        it->worst = it->nf_state >= 0 ? it->nf_state : worst;
        err = NAN;
    }
    return err;
}

/* Commit the step just computed: (t, x) <- (tn, xn), g0 <- g1. */
static void commit_state(gr_integrator *it, double tn)
{
    const int n = it->nx;
    if (it->ng > 0) memcpy(it->g0, it->g1, sizeof(double) * (size_t)it->ng);
    it->t = tn;
    memcpy(it->x, it->xn, sizeof(double) * (size_t)n);
    if (it->method == GR_DOPRI5) {
        memcpy(it->f0, it->k[6], sizeof(double) * (size_t)n);   /* FSAL */
        it->f0_ok = 1;
    } else {
        it->f0_ok = 0;
        it->jac_ok = 0;
    }
}

/* Commit with the reference signs updated from the indicators at tn (no sign change there);
 * indicators still waiting for their lookahead sign stay unsigned. */
static void commit(gr_integrator *it, double tn)
{
    int i;
    for (i = 0; i < it->ng; i++)
        if (it->g1[i] != 0.0 && !(it->look && it->pend[i]))
            it->sgn[i] = (signed char)(it->g1[i] > 0.0 ? 1 : -1);
    commit_state(it, tn);
}

/* Give the indicators that were exactly 0 at the last restart the sign they have at t_look. */
static void resolve_pending(gr_integrator *it)
{
    int i;
    dense_eval(it, it->t_look, it->xi);
    g_eval(it, it->t_look, it->xi, it->glook);
    for (i = 0; i < it->ng; i++) {
        if (it->pend[i]) {
            it->sgn[i] = (signed char)(it->glook[i] > 0.0 ? 1 : (it->glook[i] < 0.0 ? -1 : 0));
            it->pend[i] = 0;
        }
    }
    it->look = 0;
}

/* Row k's outputs (the model's at (t, x), checked finite) and modes, where asked for. */
static int row_outputs(gr_integrator *it, int k, double t, const double *x, double *y_out, int *mode_out)
{
    if (y_out && it->ny > 0 && it->m->outputs) {
        double *yk = y_out + (size_t)k * (size_t)it->ny;
        int i;
        it->m->outputs(t, x, it->p, u_at(it, t), it->mode, yk);
        i = first_nonfinite(yk, it->ny);
        if (i >= 0) {
            it->st.worst_output = i;
            return fail(it, GR_ERR_NONFINITE, -1, "non-finite output %.0f at t=%.17g", (double)i);
        }
    }
    if (mode_out && it->nm > 0)
        memcpy(mode_out + (size_t)k * (size_t)it->nm, it->mode, sizeof(int) * (size_t)it->nm);
    return GR_OK;
}

/* gr_solve_dense: write the rows t_out[k] <= t_hi of the step being finished, the state from its
 * dense output (xn itself at its end tn), with the outputs, derivatives and modes the model gives
 * there; called before the step is committed or ends at an event (the modes are the step's). */
static int emit_rows(gr_integrator *it, double t_hi, double tn)
{
    const int n = it->nx;
    int rc;
    while (it->smp_t && it->smp_k < it->smp_n && it->smp_t[it->smp_k] <= t_hi) {
        const int k = it->smp_k;
        const double tk = it->smp_t[k];
        double *xk = it->smp_x ? it->smp_x + (size_t)k * (size_t)n : it->xs;
        if (tk == tn) memcpy(xk, it->xn, sizeof(double) * (size_t)n);
        else dense_eval(it, tk, xk);
        if (it->smp_dx) {
            double *dk = it->smp_dx + (size_t)k * (size_t)n;
            int i;
            f_eval(it, tk, xk, dk);
            i = first_nonfinite(dk, n);
            if (i >= 0)
                return fail(it, GR_ERR_NONFINITE, i, "non-finite right-hand side in state %.0f at t=%.17g",
                            (double)i);
        }
        if ((rc = row_outputs(it, k, tk, xk, it->smp_y, it->smp_mode)) != GR_OK) return rc;
        it->smp_k++;
    }
    return GR_OK;
}

/* The event search's end on a refined step, just computed from it->t to t0 (kink-free, or crossing
 * the kink by a tiny fraction): a root inside it is located on its dense output.  None: the root is
 * just beyond t0 (in runs of paper_idle: within 1e-3 of the step in 85-95 % of these, within 2e-2
 * in all but ~0.4 %); up to the root the solution is the smooth one this step integrates, so its
 * dense output continued past t0 by up to GR_EVENT_REACH of the step holds the root and the state
 * there: located on it, the event costs no further step.  Farther (or no root there): the step is
 * committed at t0 and the next one finds the root close to its start. */
static int finish_refined(gr_integrator *it, double t0)
{
    const double *ghi;
    double tev, te;
    int rc;
    g_eval(it, t0, it->xn, it->g1);
    if (any_crossing(it)) {
        tev = locate_root(it, it->t, it->g0, t0, &ghi, NULL);
        if (tev == t0) memcpy(it->xi, it->xn, sizeof(double) * (size_t)it->nx);
        else dense_eval(it, tev, it->xi);
        if ((rc = emit_rows(it, tev, t0)) != GR_OK) return rc;
        return apply_event(it, tev, ghi);
    }
    te = t0 + GR_EVENT_REACH * (t0 - it->t);
    memcpy(it->gext, it->g1, sizeof(double) * (size_t)it->ng);
    dense_eval(it, te, it->xi);
    g_eval(it, te, it->xi, it->g1);
    if (!any_crossing(it)) {
        memcpy(it->g1, it->gext, sizeof(double) * (size_t)it->ng);
        if ((rc = emit_rows(it, t0, t0)) != GR_OK) return rc;
        commit(it, t0);
        return GR_OK;
    }
    tev = locate_root(it, t0, it->gext, te, &ghi, NULL);
    dense_eval(it, tev, it->xi);
    if ((rc = emit_rows(it, tev, t0)) != GR_OK) return rc;
    return apply_event(it, tev, ghi);
}

/* The step from it->t to t0 < tn, recomputed: the refinement of a root found on the dense output
 * of a step to tn.  Returns its error estimate (NaN, or < 0 for a singular RODAS matrix: the run
 * has failed, with the reason in the stats). */
static double refine_step(gr_integrator *it, double t0)
{
    const double err = method_step(it, t0 - it->t, t0);
    if (err != err)
        (void)fail(it, GR_ERR_NONFINITE, it->worst,
                   "non-finite state or right-hand side (state %.0f) in the step from t=%.17g",
                   (double)it->worst);
    else if (err < 0.0)
        (void)fail(it, GR_ERR_SINGULAR, -1, "iteration matrix singular (%.0f) at t=%.17g", 1.0);
    return err;
}

/* gr_solve_dense: a row inside the step (t, tn) shows the model at a state the steps never ended on.
 * An indicator that changed sign there and back by tn (a short excursion between two step ends:
 * a stuck torque past its limit for less than a step) would show a row in the wrong mode; the
 * earliest such row becomes the right end of the root search instead of tn.  Returns its time
 * (it->g1 the indicators there), or tn (it->g1 unchanged). */
static double row_crossing(gr_integrator *it, double tn)
{
    int k;
    if (!it->smp_t) return tn;
    memcpy(it->gext, it->g1, sizeof(double) * (size_t)it->ng);
    for (k = it->smp_k; k < it->smp_n && it->smp_t[k] < tn; k++) {
        const double tk = it->smp_t[k];
        if (!(tk > it->t)) continue;
        dense_eval(it, tk, it->xi);
        g_eval(it, tk, it->xi, it->g1);
        if (any_crossing(it)) return tk;
    }
    memcpy(it->g1, it->gext, sizeof(double) * (size_t)it->ng);
    return tn;
}

/* After an accepted step to (tn, xn): event check, then commit or truncate at the event.
 *
 * A step that crosses an event usually crosses a kink of the right-hand side too (contact
 * entry/exit): its endpoint passed the error test, but its dense output inside can be off by
 * O(h^3 * jump), far more than the tolerance.  So the root found on that dense output is only a
 * first guess: the step is recomputed from its start to the left end of the guess's bracket and
 * the search ends on that step (finish_refined). */
static int finish_step(gr_integrator *it, double tn)
{
    const double *ghi;
    double t0, tlo, tr;
    int rc;
    if (it->ng == 0) {
        if ((rc = emit_rows(it, tn, tn)) != GR_OK) return rc;
        commit(it, tn);
        return GR_OK;
    }
    g_eval(it, tn, it->xn, it->g1);
    if (it->look && tn > it->t_look) resolve_pending(it);
    tr = any_crossing(it) ? tn : row_crossing(it, tn);
    if (!any_crossing(it)) {
        if ((rc = emit_rows(it, tn, tn)) != GR_OK) return rc;
        commit(it, tn);
        return GR_OK;
    }
    t0 = locate_root(it, it->t, it->g0, tr, &ghi, &tlo);
    if (t0 == tr || !(tlo > it->t)) {
        /* the root at the step's end (or the row's), or within the root tolerance of its start
         * (where the dense output is its start state to the tolerance): no refinement */
        if (t0 == tn) memcpy(it->xi, it->xn, sizeof(double) * (size_t)it->nx);
        else dense_eval(it, t0, it->xi);
        if ((rc = emit_rows(it, t0, tn)) != GR_OK) return rc;
        return apply_event(it, t0, ghi);
    }
    if (!(refine_step(it, tlo) >= 0.0)) return it->st.status;
    return finish_refined(it, tlo);
}

/* A DOPRI5 step to tn rejected by its error test: most of those (75-95 % on paper_idle) cross an
 * event, and the error is the kink's.  The root's first guess on the rejected step's dense output
 * gives the step to try instead: recomputed to it, a step that passes the error test ends the event
 * search as an accepted one does (no second rejection, no step across the kink).  Returns 1 if it
 * took the step (or failed: it->st.status), 0 to reject as usual. */
static int rejected_across_an_event(gr_integrator *it, double tn, int *rc)
{
    const double *ghi;
    double t0, tlo, err;
    *rc = GR_OK;
    if (it->method != GR_DOPRI5 || it->ng == 0 || it->look) return 0;
    g_eval(it, tn, it->xn, it->g1);
    if (!any_crossing(it)) return 0;
    t0 = locate_root(it, it->t, it->g0, tn, &ghi, &tlo);
    if (!(tlo > it->t && t0 < tn)) return 0;
    it->attempts++;
    err = refine_step(it, tlo);
    if (!(err >= 0.0)) { *rc = it->st.status; return 1; }
    if (err > 1.0) { it->st.rejected++; return 0; }
    it->st.steps++;
    it->facold = err > 1e-4 ? err : 1e-4;
    *rc = finish_refined(it, tlo);
    return 1;
}

static int ensure_f0(gr_integrator *it)
{
    if (!it->f0_ok) {
        int i;
        f_eval(it, it->t, it->x, it->f0);
        i = first_nonfinite(it->f0, it->nx);
        if (i >= 0)
            return fail(it, GR_ERR_NONFINITE, i, "non-finite right-hand side in state %.0f at t=%.17g",
                        (double)i);
        it->f0_ok = 1;
    }
    return GR_OK;
}

/* Hairer's stiffness test on the DOPRI5 step of size h just accepted (before finish_step, which
 * may recompute the step): k[5] = f(tn, y_stage6), k[6] = f(tn, xn), ytmp = y_stage6.  Observes
 * only; while stiff it stops the call when the step budget cannot reach t_final at this step. */
static int dp5_stiffness(gr_integrator *it, double h)
{
    const int n = it->nx;
    const double *k6 = it->k[5], *k7 = it->k[6], *xn = it->xn, *ysti = it->ytmp;
    double stnum = 0.0, stden = 0.0;
    int i;
    if (it->st.steps % GR_NSTIFF != 0 && it->iasti == 0) return GR_OK;
    for (i = 0; i < n; i++) {
        const double a = k7[i] - k6[i], b = xn[i] - ysti[i];
        stnum += a * a;
        stden += b * b;
    }
    if (stden > 0.0) it->hlamb = h * sqrt(stnum / stden);
    if (!(it->hlamb > GR_STIFF_HLAMB)) {
        if (++it->nonsti >= GR_NONSTIFF_N) it->iasti = 0;
        return GR_OK;
    }
    it->nonsti = 0;
    if (++it->iasti < GR_STIFF_N) return GR_OK;
    if (it->st.t_stiff != it->st.t_stiff) it->st.t_stiff = it->t;
    if (it->max_steps > 0) {
        /* the more optimistic of the current step and the mean step of this call: a stiff phase
         * that passes (a clutch sticking for a while) must not stop a run that would finish */
        const double havg = (it->t - it->t_begin) / (double)it->attempts;
        const double hh = it->h > havg ? it->h : havg;
        const double left = (double)(it->max_steps - it->attempts);
        if (it->t_final - it->t > left * hh)
            return fail(it, GR_ERR_STIFF, it->worst,
                        "stiff: DOPRI5 is held at h=%g by stability and the step budget cannot reach "
                        "the end (t=%.17g)", it->h);
    }
    return GR_OK;
}

/* ------------------------------------------------------------------------------------------ */
/* Integrate exactly to tend (events inside handled).                                           */
/* ------------------------------------------------------------------------------------------ */
static int run_to(gr_integrator *it, double tend)
{
    const int rodas = (it->method == GR_RODAS4);
    while (it->t < tend) {
        double h, hs, tn, err, hnew;
        int clamped = 0, rc;
        if (it->cancel && *it->cancel)
            return fail(it, GR_ERR_INTERRUPTED, it->worst, "interrupted after %.0f step attempts at t=%.17g",
                        (double)it->attempts);
        if (it->max_steps > 0 && it->attempts >= it->max_steps)
            return fail(it, GR_ERR_MAX_STEPS, it->worst, "step budget of %.0f steps exhausted at t=%.17g",
                        (double)it->max_steps);
        if (it->max_wall > 0.0 && (it->attempts & 1023) == 1023 &&
            now_seconds() - it->wall_t0 > it->max_wall)
            return fail(it, GR_ERR_WALL_TIME, it->worst, "wall-time budget of %g s exhausted at t=%.17g",
                        it->max_wall);
        rc = ensure_f0(it);
        if (rc) return rc;
        if (!it->h_ok) {
            it->h = it->h0 > 0.0 ? it->h0 : hinit(it, rodas ? 4 : 5, tend);
            it->h_ok = 1;
        }
        h = it->h;
        if (it->hmax > 0.0 && h > it->hmax) h = it->hmax;
        if (it->smp_t && it->smp_k > 0 && it->smp_k < it->smp_n) {
            /* gr_solve_dense: no step longer than the sample interval it is in, as when stepping
             * onto every sample: an indicator that changes sign and back within one step is not
             * seen, and a smooth stretch would otherwise be crossed in a few long steps */
            const double gap = it->smp_t[it->smp_k] - it->smp_t[it->smp_k - 1];
            if (h > gap) h = gap;
        }
        if (!(h > 0.0) || 0.1 * h <= fabs(it->t) * GR_EPS)
            return fail(it, GR_ERR_STEP_UNDERFLOW, it->worst, "step size underflow (h=%g) at t=%.17g", h);
        if (it->t + 1.0001 * h >= tend) {
            hs = tend - it->t;
            tn = tend;
            clamped = 1;
        } else {
            hs = h;
            tn = it->t + h;
        }
        it->attempts++;
        err = method_step(it, hs, tn);
        if (err != err)
            return fail(it, GR_ERR_NONFINITE, it->worst,
                        "non-finite state or right-hand side (state %.0f) in the step from t=%.17g",
                        (double)it->worst);
        if (err < 0.0) {   /* singular iteration matrix (RODAS) */
            it->st.rejected++;
            if (++it->n_sing >= GR_SING_MAX)
                return fail(it, GR_ERR_SINGULAR, -1, "iteration matrix singular %.0f times at t=%.17g",
                            (double)it->n_sing);
            it->h = 0.5 * hs;
            it->last_rejected = 1;
            continue;
        }
        it->n_sing = 0;
        if (!rodas) {
            const double fac11 = pow(err, 0.2 - DP_BETA * 0.75);
            if (err <= 1.0) {
                double fac = fac11 / pow(it->facold, DP_BETA);
                fac = fac / DP_SAFE;
                if (fac > 1.0 / DP_FAC1) fac = 1.0 / DP_FAC1;
                if (fac < 1.0 / DP_FAC2) fac = 1.0 / DP_FAC2;
                hnew = hs / fac;
                it->facold = err > 1e-4 ? err : 1e-4;
            } else {
                double fac = fac11 / DP_SAFE;
                if (fac > 1.0 / DP_FAC1) fac = 1.0 / DP_FAC1;
                hnew = hs / fac;
            }
        } else {
            double fac = pow(err, 0.25) / RO_SAFE;
            if (fac > RO_FAC1) fac = RO_FAC1;
            if (fac < RO_FAC2) fac = RO_FAC2;
            hnew = hs / fac;
            if (err <= 1.0) {
                if (it->have_acc) {   /* predictive controller of Gustafsson */
                    double facgus = (it->hacc / hs) * pow(err * err / it->erracc, 0.25) / RO_SAFE;
                    if (facgus > RO_FAC1) facgus = RO_FAC1;
                    if (facgus < RO_FAC2) facgus = RO_FAC2;
                    if (facgus > fac) fac = facgus;
                    hnew = hs / fac;
                }
                it->hacc = hs;
                it->erracc = err > 1e-2 ? err : 1e-2;
                it->have_acc = 1;
            }
        }
        if (err <= 1.0) {
            if (it->last_rejected && hnew > hs) hnew = hs;
            if (clamped && hnew < h && !it->last_rejected) hnew = h;   /* keep the unclamped proposal */
            if (it->hmax > 0.0 && hnew > it->hmax) hnew = it->hmax;
            it->last_rejected = 0;
            it->h = hnew;
            it->st.steps++;
            if (!rodas) {
                rc = dp5_stiffness(it, hs);
                if (rc) return rc;
            }
            rc = finish_step(it, tn);
            if (rc) return rc;
        } else {
            it->st.rejected++;
            it->h = hnew;
            if (rejected_across_an_event(it, tn, &rc)) {
                if (rc) return rc;
                it->last_rejected = 0;
                continue;
            }
            it->last_rejected = 1;
        }
    }
    return GR_OK;
}

/* ------------------------------------------------------------------------------------------ */
/* Public API                                                                                   */
/* ------------------------------------------------------------------------------------------ */
static void *xcalloc(size_t n, size_t size, int *bad)
{
    void *p = calloc(n > 0 ? n : 1, size);
    if (!p) *bad = 1;
    return p;
}

gr_integrator *gr_integrator_new(const gr_model *m, const gr_options *opt)
{
    gr_integrator *it;
    int bad = 0, i, nx, ng;
    if (!m || !m->rhs || m->nx <= 0 || m->np < 0 || m->nu < 0 || m->ny < 0 || m->ng < 0 || m->nm < 0)
        return NULL;
    if (m->ng > 0 && !m->events) return NULL;
    if (opt && opt->method != GR_DOPRI5 && opt->method != GR_RODAS4) return NULL;
    it = (gr_integrator *)calloc(1, sizeof *it);
    if (!it) return NULL;
    it->m = m;
    nx = it->nx = m->nx;
    it->np = m->np;
    it->nu = m->nu;
    it->ny = m->ny;
    ng = it->ng = m->ng;
    it->nm = m->nm;
    it->method = opt ? opt->method : GR_DOPRI5;
    it->rtol = (opt && opt->rtol > 0.0) ? opt->rtol : 1e-6;
    it->h0 = opt ? opt->h0 : 0.0;
    it->hmax = opt ? opt->hmax : 0.0;
    it->max_steps = opt ? opt->max_steps : 0;
    it->max_wall = opt ? opt->max_wall : 0.0;
    it->cancel = opt ? opt->cancel : NULL;

    it->atol = (double *)xcalloc((size_t)nx, sizeof(double), &bad);
    it->x = (double *)xcalloc((size_t)nx, sizeof(double), &bad);
    it->mode = (int *)xcalloc((size_t)m->nm, sizeof(int), &bad);
    it->p = (double *)xcalloc((size_t)m->np, sizeof(double), &bad);
    it->u0 = (double *)xcalloc((size_t)m->nu, sizeof(double), &bad);
    it->du = (double *)xcalloc((size_t)m->nu, sizeof(double), &bad);
    it->u = (double *)xcalloc((size_t)m->nu, sizeof(double), &bad);
    it->f0 = (double *)xcalloc((size_t)nx, sizeof(double), &bad);
    it->g0 = (double *)xcalloc((size_t)ng, sizeof(double), &bad);
    it->g1 = (double *)xcalloc((size_t)ng, sizeof(double), &bad);
    it->glook = (double *)xcalloc((size_t)ng, sizeof(double), &bad);
    it->gbuf0 = (double *)xcalloc((size_t)ng, sizeof(double), &bad);
    it->gbuf1 = (double *)xcalloc((size_t)ng, sizeof(double), &bad);
    it->gbuf2 = (double *)xcalloc((size_t)ng, sizeof(double), &bad);
    it->gext = (double *)xcalloc((size_t)ng, sizeof(double), &bad);
    it->xs = (double *)xcalloc((size_t)nx, sizeof(double), &bad);
    it->sgn = (signed char *)xcalloc((size_t)ng, sizeof(signed char), &bad);
    it->pend = (signed char *)xcalloc((size_t)ng, sizeof(signed char), &bad);
    it->xn = (double *)xcalloc((size_t)nx, sizeof(double), &bad);
    it->xi = (double *)xcalloc((size_t)nx, sizeof(double), &bad);
    it->ytmp = (double *)xcalloc((size_t)nx, sizeof(double), &bad);
    it->dy = (double *)xcalloc((size_t)nx, sizeof(double), &bad);
    for (i = 0; i < 7; i++) it->k[i] = (double *)xcalloc((size_t)nx, sizeof(double), &bad);
    for (i = 0; i < 5; i++) it->cont[i] = (double *)xcalloc((size_t)nx, sizeof(double), &bad);
    if (it->method == GR_RODAS4) {
        it->J = (double *)xcalloc((size_t)nx * (size_t)nx, sizeof(double), &bad);
        it->E = (double *)xcalloc((size_t)nx * (size_t)nx, sizeof(double), &bad);
        it->dfdt = (double *)xcalloc((size_t)nx, sizeof(double), &bad);
        it->piv = (int *)xcalloc((size_t)nx, sizeof(int), &bad);
    }
    if (bad) { gr_integrator_free(it); return NULL; }
    {
        const double scale = (opt && opt->atol_scale > 0.0) ? opt->atol_scale : 1.0;
        for (i = 0; i < nx; i++) {
            double a;
            if (opt && opt->atol) a = opt->atol[i];
            else if (m->atol) a = m->atol[i] * scale;
            else a = 1e-6 * scale;
            if (!(a > 0.0)) { gr_integrator_free(it); return NULL; }
            it->atol[i] = a;
        }
    }
    it->st.worst_state = -1;
    it->st.status = GR_ERR_ARGS;
    snprintf(it->st.message, sizeof it->st.message, "not reset");
    return it;
}

void gr_integrator_free(gr_integrator *it)
{
    int i;
    if (!it) return;
    free(it->atol); free(it->x); free(it->mode); free(it->p); free(it->u0); free(it->du);
    free(it->u); free(it->f0); free(it->g0); free(it->g1); free(it->glook); free(it->gbuf0); free(it->gbuf1);
    free(it->gbuf2); free(it->gext); free(it->xs); free(it->sgn); free(it->pend); free(it->xn); free(it->xi); free(it->ytmp); free(it->dy);
    for (i = 0; i < 7; i++) free(it->k[i]);
    for (i = 0; i < 5; i++) free(it->cont[i]);
    free(it->J); free(it->E); free(it->dfdt); free(it->piv);
    free(it);
}

void gr_integrator_set_event_log(gr_integrator *it, double *ev_t, int *ev_index, int *ev_dir,
                                 double *ev_x, long cap)
{
    if (!it) return;
    it->ev_t = ev_t;
    it->ev_index = ev_index;
    it->ev_dir = ev_dir;
    it->ev_x = ev_x;
    it->ev_cap = cap > 0 ? cap : 0;
    it->ev_n = 0;
}

long gr_integrator_event_count(const gr_integrator *it)
{
    return it ? it->ev_n : 0;
}

static void stats_clear(gr_stats *st)
{
    memset(st, 0, sizeof *st);
    st->status = GR_OK;
    st->worst_state = -1;
    st->t_fail = 0.0;
    st->t_stiff = NAN;
    st->worst_output = -1;
    st->t_active_set_exhausted = NAN;
    snprintf(st->message, sizeof st->message, "ok");
}

int gr_integrator_reset(gr_integrator *it, double t, const double *x, const double *p,
                        const double *u, const int *mode)
{
    int i;
    if (!it) return GR_ERR_ARGS;
    stats_clear(&it->st);
    it->ready = 0;
    it->t = t;
    it->ev_n = 0;
    if (!x || !isfinite(t) || (it->np > 0 && !p)) {
        it->st.status = GR_ERR_ARGS;
        snprintf(it->st.message, sizeof it->st.message, "reset: NULL x/p or non-finite t");
        return GR_ERR_ARGS;
    }
    memcpy(it->x, x, sizeof(double) * (size_t)it->nx);
    if (it->np > 0) memcpy(it->p, p, sizeof(double) * (size_t)it->np);
    for (i = 0; i < it->nu; i++) { it->u0[i] = u ? u[i] : 0.0; it->du[i] = 0.0; }
    it->tu = t;
    it->has_du = 0;
    i = first_nonfinite(it->x, it->nx);
    if (i >= 0) return fail(it, GR_ERR_NONFINITE, i, "non-finite initial state %.0f (t=%.17g)", (double)i);
    if (mode) {
        if (it->nm > 0) memcpy(it->mode, mode, sizeof(int) * (size_t)it->nm);
    } else {
        if (it->nm > 0) memset(it->mode, 0, sizeof(int) * (size_t)it->nm);
        if (it->m->init_modes) it->m->init_modes(t, it->x, it->p, u_at(it, t), it->mode);
    }
    it->h_ok = 0;
    it->h = 0.0;
    it->last_rejected = 0;
    it->n_sing = 0;
    it->facold = 1e-4;
    it->have_acc = 0;
    it->t_last_ev = -INFINITY;
    it->zeno_n = 0;
    it->worst = -1;
    it->iasti = 0;
    it->nonsti = 0;
    it->hlamb = 0.0;
    restart(it);
    it->ready = 1;
    return GR_OK;
}

static void call_begin(gr_integrator *it)
{
    it->attempts = 0;
    it->t_begin = it->t;
    it->wall_t0 = now_seconds();
    it->st.status = GR_OK;
    it->st.worst_state = -1;
    it->st.worst_output = -1;
    it->st.t_fail = 0.0;
    snprintf(it->st.message, sizeof it->st.message, "ok");
}

static void call_end(gr_integrator *it)
{
    it->st.wall += now_seconds() - it->wall_t0;
}

int gr_integrator_advance(gr_integrator *it, double t_target, const double *p, const double *u0,
                          const double *du)
{
    int i, changed = 0, rc;
    if (!it) return GR_ERR_ARGS;
    if (!it->ready || !(t_target >= it->t) || !isfinite(t_target)) {
        it->st.status = GR_ERR_ARGS;
        it->st.t_fail = it->t;
        if (it->ready)
            snprintf(it->st.message, sizeof it->st.message,
                     "advance: t_target %.17g is not finite or before the current time", t_target);
        else
            snprintf(it->st.message, sizeof it->st.message, "advance before a successful reset");
        return GR_ERR_ARGS;
    }
    call_begin(it);
    if (p && it->np > 0 && memcmp(p, it->p, sizeof(double) * (size_t)it->np) != 0) {
        memcpy(it->p, p, sizeof(double) * (size_t)it->np);
        changed = 1;
    }
    if (it->nu > 0 && (u0 || du)) {
        const double *ucur = u_at(it, it->t);
        int any_du = 0;
        for (i = 0; i < it->nu; i++) {
            const double unew = u0 ? u0[i] : ucur[i];
            const double dnew = du ? du[i] : 0.0;
            if (unew != ucur[i] || dnew != it->du[i]) changed = 1;
            it->u[i] = unew;    /* ucur may alias it->u: read it before writing u0 */
            if (dnew != 0.0) any_du = 1;
            it->du[i] = dnew;
        }
        memcpy(it->u0, it->u, sizeof(double) * (size_t)it->nu);
        it->tu = it->t;
        it->has_du = any_du;
    } else if (it->nu > 0 && it->has_du) {
        /* no new inputs: keep the current ramp going */
    }
    if (changed) restart(it);
    it->t_final = t_target;
    rc = run_to(it, t_target);
    call_end(it);
    return rc;
}

double gr_integrator_time(const gr_integrator *it) { return it ? it->t : NAN; }
const double *gr_integrator_state(const gr_integrator *it) { return it ? it->x : NULL; }
const int *gr_integrator_modes(const gr_integrator *it) { return it ? it->mode : NULL; }
const gr_stats *gr_integrator_stats(const gr_integrator *it) { return it ? &it->st : NULL; }

/* A row at the integrator's current point (it->t, it->x): the batch solve's row k. */
static int write_row(gr_integrator *it, int k, double *x_out, double *y_out, double *dx_out, int *mode_out)
{
    int rc = ensure_f0(it);
    if (rc) return rc;
    if (x_out) memcpy(x_out + (size_t)k * (size_t)it->nx, it->x, sizeof(double) * (size_t)it->nx);
    if (dx_out) memcpy(dx_out + (size_t)k * (size_t)it->nx, it->f0, sizeof(double) * (size_t)it->nx);
    return row_outputs(it, k, it->t, it->x, y_out, mode_out);
}

static int solve_rows(const gr_model *m, double t0, const double *x0, const double *p, const double *u,
                      const int *mode0, const double *t_out, int n_out, const gr_options *opt,
                      double *x_out, double *y_out, double *dx_out, int *mode_out, gr_stats *stats,
                      double *ev_t, int *ev_index, int *ev_dir, double *ev_x, long ev_cap, long *ev_count,
                      int dense)
{
    gr_integrator *it;
    gr_stats local;
    gr_stats *st = stats ? stats : &local;
    int k, rows = 0, rc;

    stats_clear(st);
    if (ev_count) *ev_count = 0;
    if (!m || !x0 || n_out < 0 || (n_out > 0 && !t_out) || !isfinite(t0)) {
        st->status = GR_ERR_ARGS;
        snprintf(st->message, sizeof st->message, "gr_solve: bad arguments");
        return 0;
    }
    for (k = 0; k < n_out; k++) {
        if (!isfinite(t_out[k]) || (k == 0 ? t_out[0] < t0 : t_out[k] <= t_out[k - 1])) {
            st->status = GR_ERR_ARGS;
            snprintf(st->message, sizeof st->message,
                     "gr_solve: t_out must be finite, strictly increasing and >= t0 (index %d)", k);
            return 0;
        }
    }
    it = gr_integrator_new(m, opt);
    if (!it) {
        st->status = GR_ERR_ARGS;
        snprintf(st->message, sizeof st->message, "gr_solve: invalid model/options or out of memory");
        return 0;
    }
    gr_integrator_set_event_log(it, ev_t, ev_index, ev_dir, ev_x, ev_cap);
    rc = gr_integrator_reset(it, t0, x0, p, u, mode0);
    if (rc == GR_OK) {
        call_begin(it);
        it->t_final = n_out > 0 ? t_out[n_out - 1] : t0;
        if (dense && n_out > 0) {
            /* the first row stepped onto, the rest from the dense output of the steps to the last */
            rc = run_to(it, t_out[0]);
            if (!rc) rc = write_row(it, 0, x_out, y_out, dx_out, mode_out);
            if (!rc) {
                it->smp_t = t_out; it->smp_n = n_out; it->smp_k = 1;
                it->smp_x = x_out; it->smp_y = y_out; it->smp_dx = dx_out; it->smp_mode = mode_out;
                rc = run_to(it, t_out[n_out - 1]);
            }
            rows = rc ? (it->smp_t ? it->smp_k : 0) : n_out;      /* rows written before a failure */
            it->smp_t = NULL;
        } else {
            for (k = 0; k < n_out; k++) {
                rc = run_to(it, t_out[k]);
                if (!rc) rc = write_row(it, k, x_out, y_out, dx_out, mode_out);
                if (rc) break;
                rows++;
            }
        }
        call_end(it);
    }
    *st = it->st;
    if (ev_count) *ev_count = it->ev_n;
    gr_integrator_free(it);
    return rows;
}

int gr_solve_ev(const gr_model *m, double t0, const double *x0, const double *p, const double *u,
                const int *mode0, const double *t_out, int n_out, const gr_options *opt,
                double *x_out, double *y_out, double *dx_out, int *mode_out, gr_stats *stats,
                double *ev_t, int *ev_index, int *ev_dir, double *ev_x, long ev_cap, long *ev_count)
{
    return solve_rows(m, t0, x0, p, u, mode0, t_out, n_out, opt, x_out, y_out, dx_out, mode_out, stats,
                      ev_t, ev_index, ev_dir, ev_x, ev_cap, ev_count, 0);
}

int gr_solve_dense(const gr_model *m, double t0, const double *x0, const double *p, const double *u,
                   const int *mode0, const double *t_out, int n_out, const gr_options *opt,
                   double *x_out, double *y_out, double *dx_out, int *mode_out, gr_stats *stats,
                   double *ev_t, int *ev_index, int *ev_dir, double *ev_x, long ev_cap, long *ev_count)
{
    return solve_rows(m, t0, x0, p, u, mode0, t_out, n_out, opt, x_out, y_out, dx_out, mode_out, stats,
                      ev_t, ev_index, ev_dir, ev_x, ev_cap, ev_count, 1);
}

int gr_solve(const gr_model *m, double t0, const double *x0, const double *p, const double *u,
             const int *mode0, const double *t_out, int n_out, const gr_options *opt,
             double *x_out, double *y_out, double *dx_out, int *mode_out, gr_stats *stats)
{
    return gr_solve_ev(m, t0, x0, p, u, mode0, t_out, n_out, opt, x_out, y_out, dx_out, mode_out,
                       stats, NULL, NULL, NULL, NULL, 0, NULL);
}
