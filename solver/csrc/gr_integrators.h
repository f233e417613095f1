/* gr_integrators.h -- compiled integrators for any gr_model (see gr_model.h).
 * Used in-process through ctypes (solver/compiled.py) and inside FMUs (Co-Simulation doStep).
 */
#ifndef GR_INTEGRATORS_H
#define GR_INTEGRATORS_H
#include "gr_model.h"

enum { GR_DOPRI5 = 0, GR_RODAS4 = 1 };

enum {                       /* return / status codes */
    GR_OK = 0,
    GR_ERR_STEP_UNDERFLOW = 1,
    GR_ERR_NONFINITE = 2,    /* NaN or Inf in the state or the right-hand side */
    GR_ERR_MAX_STEPS = 3,
    GR_ERR_WALL_TIME = 4,
    GR_ERR_SINGULAR = 5,     /* singular iteration matrix (RODAS4) */
    GR_ERR_ARGS = 6,         /* bad arguments (t_out not increasing, NULL, ...) */
    GR_ERR_ZENO = 7,         /* too many events without progress in time */
    GR_ERR_INTERRUPTED = 8,  /* *opt->cancel became nonzero (e.g. Ctrl-C in the caller) */
    GR_ERR_STIFF = 9         /* DOPRI5: stiff, and the step budget cannot reach the end at this h */
};

typedef struct gr_options {
    int method;              /* GR_DOPRI5 or GR_RODAS4 */
    double rtol;             /* relative tolerance */
    const double *atol;      /* [nx] absolute tolerances; NULL -> model->atol scaled by atol_scale */
    double atol_scale;       /* multiplies model->atol when atol == NULL (1.0 = as suggested) */
    double h0;               /* first step (0 -> automatic) */
    double hmax;             /* largest step (0 -> unlimited) */
    long max_steps;          /* step budget for one call (0 -> unlimited) */
    double max_wall;         /* wall-time budget in seconds for one call (0 -> unlimited) */
    const volatile int *cancel; /* polled before every step attempt; nonzero stops the call with
                                 * GR_ERR_INTERRUPTED (NULL -> never).  Another thread may set it. */
} gr_options;

typedef struct gr_stats {
    long steps, rejected, n_rhs, n_jac, n_lu, events, mode_switches;
    double wall;             /* seconds */
    int status;              /* GR_OK or an error code */
    double t_fail;           /* time reached when status != GR_OK */
    int worst_state;         /* index of the state with the largest scaled error / non-finite value, -1 if none */
    char message[256];
    double t_stiff;          /* DOPRI5: where the stiffness test first fired (NaN if never) */
    int worst_output;        /* gr_solve: index of the first non-finite output, -1 if none */
    long active_set_exhausted;    /* update_modes() calls that returned GR_MODES_EXHAUSTED */
    double t_active_set_exhausted; /* the first of them (NaN if none) */
} gr_stats;

/* Integrate from t0 and write the state, outputs, state derivatives and modes at every t_out[k]
 * (strictly increasing, t_out[0] >= t0).  The method steps exactly onto every output instant, so
 * outputs and accelerations are the model's own at accurately integrated states (no interpolation).
 * Any of x_out/y_out/dx_out/mode_out may be NULL.  On failure the rows before the failure are valid,
 * stats->status says why, and the return value is the number of rows written. */
int gr_solve(const gr_model *m, double t0, const double *x0, const double *p, const double *u,
             const int *mode0, const double *t_out, int n_out, const gr_options *opt,
             double *x_out, double *y_out, double *dx_out, int *mode_out, gr_stats *stats);

/* Stateful interface (FMU Co-Simulation).  Inputs may be given with derivatives:
 * u(t) = u0[i] + du[i] * (t - t_start) during one advance() call (du may be NULL). */
typedef struct gr_integrator gr_integrator;
gr_integrator *gr_integrator_new(const gr_model *m, const gr_options *opt);
void gr_integrator_free(gr_integrator *it);
int gr_integrator_reset(gr_integrator *it, double t, const double *x, const double *p,
                        const double *u, const int *mode /* NULL -> init_modes */);
int gr_integrator_advance(gr_integrator *it, double t_target, const double *p,
                          const double *u0, const double *du);
double gr_integrator_time(const gr_integrator *it);
const double *gr_integrator_state(const gr_integrator *it);   /* [nx] */
const int *gr_integrator_modes(const gr_integrator *it);      /* [nm] */
const gr_stats *gr_integrator_stats(const gr_integrator *it);

/* ---- Extension (backward compatible; added with gr_integrators.c): event log --------------
 * Every located event appends one record per indicator whose sign changed there: the event time,
 * the indicator index, the direction (+1: from negative to positive, -1: from positive to
 * negative) and, if ev_x != NULL, the state at the event before update_modes() (ev_x[k*nx + i]).
 * Records beyond cap are counted but not stored; any of the buffers may be NULL.
 * gr_solve_ev() is gr_solve() plus such a log (*ev_count = number of records, may exceed cap). */
int gr_solve_ev(const gr_model *m, double t0, const double *x0, const double *p, const double *u,
                const int *mode0, const double *t_out, int n_out, const gr_options *opt,
                double *x_out, double *y_out, double *dx_out, int *mode_out, gr_stats *stats,
                double *ev_t, int *ev_index, int *ev_dir, double *ev_x, long ev_cap, long *ev_count);
/* gr_solve_dense() is gr_solve_ev() with rows from the dense output: the method steps onto t_out[0]
 * and the last t_out only, the state of every row in between is the dense output of the step that
 * holds it (the step's own end state where the row is a step end), and its outputs, derivatives
 * (dx_out, an rhs evaluation each: pass NULL if not needed) and modes are the model's own at that
 * state.  No step is longer than the sample interval it is in (as when stepping onto every
 * sample).  About 10 % fewer steps than stepping onto a fine grid; a row is not the state
 * advance() reaches at that time. */
int gr_solve_dense(const gr_model *m, double t0, const double *x0, const double *p, const double *u,
                   const int *mode0, const double *t_out, int n_out, const gr_options *opt,
                   double *x_out, double *y_out, double *dx_out, int *mode_out, gr_stats *stats,
                   double *ev_t, int *ev_index, int *ev_dir, double *ev_x, long ev_cap, long *ev_count);
/* The log buffers must stay valid while the integrator runs; the count restarts at 0 here and at
 * every reset(). */
void gr_integrator_set_event_log(gr_integrator *it, double *ev_t, int *ev_index, int *ev_dir,
                                 double *ev_x, long cap);
long gr_integrator_event_count(const gr_integrator *it);

#endif
