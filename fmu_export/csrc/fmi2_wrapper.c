/* fmi2_wrapper.c -- generic FMI 2.0 (Model Exchange + Co-Simulation) implementation for any
 * gearrattle model (see solver/csrc/gr_model.h).
 *
 * It is compiled together with
 *   - the generated model C file (defines `const gr_model GR_MODEL`),
 *   - solver/csrc/gr_integrators.c (used by fmi2DoStep),
 *   - fmu_layout.h, written by fmu_export/fmu.py from the variable metadata,
 * into binaries/<platform>/<modelIdentifier>.so.  Nothing here is model specific.
 *
 * Value references (all Real unless noted), in blocks, in the order of the model arrays:
 *
 *   FMU_VR_X    .. +nx   continuous states x            local,     continuous, initial="exact"
 *   FMU_VR_DX   .. +nx   state derivatives dx/dt        local,     continuous, initial="calculated"
 *   FMU_VR_Y    .. +ny   model outputs (gr_model.outputs) output,  continuous, initial="calculated"
 *   FMU_VR_U    .. +nu   inputs u                        input,    continuous
 *   FMU_VR_P    .. +np   parameters p                    parameter, fixed or tunable
 *   FMU_VR_MODE .. +nm   discrete modes (Integer)        local,     discrete,  initial="calculated"
 *
 * with FMU_VR_X = 0 and every block starting where the previous one ends (fmu_layout.h).
 *
 * Semantics worth knowing
 *  - Modes are set by gr_model.init_modes at fmi2ExitInitializationMode (and whenever a value is
 *    read during initialization).  In Model Exchange, gr_model.update_modes is called exactly
 *    once per event mode entered with fmi2EnterEventMode (not in the initial event mode), which is
 *    what the compiled integrators do at each located event; if it changed x or the modes,
 *    valuesOfContinuousStatesChanged is set.  newDiscreteStatesNeeded is always false.
 *  - Co-Simulation fmi2DoStep restarts the compiled integrator at the communication point from
 *    (t, x, modes, p, u) and advances it to t + h with u(t) = u + du*(t - tc), du from
 *    fmi2SetRealInputDerivatives (first order).  After a successful step each input is moved to
 *    its extrapolated value u + du*h and du is cleared (derivatives apply to one step).  Because
 *    every step restarts from the instance data only, fmi2GetFMUstate/fmi2SetFMUstate reproduce
 *    the continuation bit for bit.
 *  - Tolerance: fmi2SetupExperiment's tolerance (or FMU_DEFAULT_TOL) is the relative tolerance of
 *    doStep; the model's suggested atol is scaled by tolerance / FMU_DEFAULT_TOL.  The same scaled
 *    quantity, atol / FMU_DEFAULT_TOL, is reported as the state nominal in Model Exchange, so a
 *    Model Exchange solver using abstol = reltol * nominal gets the same absolute tolerances.
 *  - Misuse (wrong state, bad value reference, NULL pointer, NaN/Inf value, bad step size) is
 *    reported with fmi2Error and a message through the logger and has no effect; the instance
 *    stays usable.  Failures of the model itself (non-finite derivatives, integrator failure) give
 *    fmi2Discard (step failed / retry smaller step) or, when nothing can be continued, fmi2Error
 *    with the instance in the error state (only get*, fmi2Get/SetFMUstate, fmi2Reset,
 *    fmi2FreeInstance are then allowed).
 *  - A run-time friction group's active-set iteration that runs out without consistent modes
 *    (update_modes returns GR_MODES_EXHAUSTED; the Python path warns, System._active_set) is
 *    logged once per instance as fmi2Warning, at the first such event; fmi2Terminate logs how many
 *    there were in all if more than one.  The calls still return fmi2OK (the run goes on with the
 *    least inconsistent modes, as the Python path does).
 *  - No mutable globals: instances are independent and may live in different threads.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "gr_model.h"
#include "gr_integrators.h"
#include "fmu_layout.h"

extern const gr_model GR_MODEL;
#ifndef FMU_INIT_STATUS
#define FMU_INIT_STATUS 0
#endif
#if FMU_INIT_STATUS   /* the model's init_modes with its GR_MODES_* bits (run-time friction groups) */
int gr_model_init_modes(double t, const double *x, const double *p, const double *u, int *mode);
#endif

#ifndef FMU_MAX_STEPS
#define FMU_MAX_STEPS 10000000L   /* integrator step budget of one fmi2DoStep */
#endif

#define NX_ (FMU_NX > 0 ? FMU_NX : 1)
#define NY_ (FMU_NY > 0 ? FMU_NY : 1)
#define NU_ (FMU_NU > 0 ? FMU_NU : 1)
#define NP_ (FMU_NP > 0 ? FMU_NP : 1)
#define NG_ (FMU_NG > 0 ? FMU_NG : 1)
#define NM_ (FMU_NM > 0 ? FMU_NM : 1)

/* ------------------------------------------------------------------------------------------ */
/* instance state machine                                                                      */

enum {
    ST_INSTANTIATED  = 1 << 0,
    ST_INIT          = 1 << 1,
    ST_EVENT         = 1 << 2,   /* ME */
    ST_CONT          = 1 << 3,   /* ME */
    ST_STEP_COMPLETE = 1 << 4,   /* CS */
    ST_STEP_FAILED   = 1 << 5,   /* CS */
    ST_TERMINATED    = 1 << 6,
    ST_ERROR         = 1 << 7
};
#define ST_ANY (ST_INSTANTIATED | ST_INIT | ST_EVENT | ST_CONT | ST_STEP_COMPLETE | ST_STEP_FAILED \
                | ST_TERMINATED | ST_ERROR)

static const char *state_name(int s)
{
    switch (s) {
    case ST_INSTANTIATED: return "instantiated";
    case ST_INIT: return "initializationMode";
    case ST_EVENT: return "eventMode";
    case ST_CONT: return "continuousTimeMode";
    case ST_STEP_COMPLETE: return "stepComplete";
    case ST_STEP_FAILED: return "stepFailed";
    case ST_TERMINATED: return "terminated";
    case ST_ERROR: return "error";
    default: return "invalid";
    }
}

/* Everything that defines the simulation state: this is what an FMU state snapshot copies. */
typedef struct fmu_core {
    int state;                 /* one ST_* bit */
    int type;                  /* fmi2ModelExchange / fmi2CoSimulation */
    double t;                  /* current time */
    double t_start, t_stop;
    int stop_defined;
    int tol_defined;
    double tol;                /* relative tolerance of doStep */
    int first_event;           /* ME: in the event mode right after initialization */
    int event_pending;         /* ME: update_modes not yet called in this event mode */
    int modes_valid;           /* modes consistent with x/p/u (initialization) */
    int inputs_set;            /* CS: inputs or parameters set since the last doStep */
    int last_step_status;      /* CS: fmi2Status of the last doStep */
    double last_successful_time;
    double x[NX_];
    double u[NU_];
    double du[NU_];            /* CS: first derivatives of the inputs for the next doStep */
    double p[NP_];
    int mode[NM_];
} fmu_core;

#define INST_MAGIC  0x4752464d55324931ULL   /* "GRFMU2I1" */
#define STATE_MAGIC 0x4752464d55325331ULL   /* "GRFMU2S1" */
#define DEAD_MAGIC  0x6465616464656164ULL

typedef struct fmu_instance {
    unsigned long long magic;
    fmu_core c;
    fmi2CallbackFunctions cb;
    char *name;
    int log_events;            /* category logEvents enabled */
    int log_all;               /* category logAll enabled */
    gr_integrator *it;         /* CS only, created lazily */
    double it_tol;             /* tolerance the integrator was created with */
    gr_options opt;            /* kept alive as long as it (the integrator may keep the pointer) */
    long n_exhausted;          /* events whose active-set iteration ran out (see note_exhausted) */
    double t_exhausted;        /* the first of them */
} fmu_instance;

typedef struct fmu_snapshot {
    unsigned long long magic;
    char guid[64];
    fmu_core c;
} fmu_snapshot;

static const char *const LOG_CATEGORIES[] = {
    "logEvents", "logStatusWarning", "logStatusDiscard", "logStatusError", "logStatusFatal", "logAll"
};
#define N_LOG_CATEGORIES (sizeof(LOG_CATEGORIES) / sizeof(LOG_CATEGORIES[0]))

/* ------------------------------------------------------------------------------------------ */
/* logging                                                                                     */

static void vlog_msg(const fmi2CallbackFunctions *cb, const char *name, fmi2Status st,
                     const char *category, const char *fmt, va_list ap)
{
    char buf[1024], esc[2048];
    size_t i, j;
    if (!cb || !cb->logger) return;
    vsnprintf(buf, sizeof buf, fmt, ap);
    /* the logger treats the message as a printf format: escape '%' */
    for (i = 0, j = 0; buf[i] && j + 2 < sizeof esc; i++) {
        if (buf[i] == '%') esc[j++] = '%';
        esc[j++] = buf[i];
    }
    esc[j] = '\0';
    cb->logger(cb->componentEnvironment, name ? name : "?", st, category, esc);
}

static void log_raw(const fmi2CallbackFunctions *cb, const char *name, fmi2Status st,
                    const char *category, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vlog_msg(cb, name, st, category, fmt, ap);
    va_end(ap);
}

/* Warnings, discards and errors are always reported; debug messages only when enabled. */
static void flog(fmu_instance *in, fmi2Status st, const char *fmt, ...)
{
    const char *cat;
    va_list ap;
    switch (st) {
    case fmi2Warning: cat = "logStatusWarning"; break;
    case fmi2Discard: cat = "logStatusDiscard"; break;
    case fmi2Error: cat = "logStatusError"; break;
    case fmi2Fatal: cat = "logStatusFatal"; break;
    default: cat = "logEvents"; if (!in->log_events && !in->log_all) return; break;
    }
    va_start(ap, fmt);
    vlog_msg(&in->cb, in->name, st, cat, fmt, ap);
    va_end(ap);
}

/* ------------------------------------------------------------------------------------------ */
/* helpers                                                                                     */

static fmu_instance *get_inst(fmi2Component c)
{
    fmu_instance *in = (fmu_instance *)c;
    if (!in || in->magic != INST_MAGIC) return NULL;
    return in;
}

static int finite_all(const double *v, int n)
{
    int i;
    for (i = 0; i < n; i++)
        if (!isfinite(v[i])) return 0;
    return 1;
}

static const char *var_name(fmi2ValueReference vr)
{
    return vr < FMU_VR_END ? FMU_NAMES[vr] : "?";
}

static const double *u_ptr(const fmu_instance *in) { return FMU_NU > 0 ? in->c.u : NULL; }

#define GET_INST(c, fname, mask)                                                              \
    fmu_instance *in = get_inst(c);                                                           \
    if (!in) return fmi2Error;                                                                \
    if (!(in->c.state & (mask))) {                                                            \
        flog(in, fmi2Error, "%s: not allowed in state %s", fname, state_name(in->c.state));   \
        return fmi2Error;                                                                     \
    }

/* the same for functions of one interface type: the type is checked first */
#define GET_INST_TYPED(c, fname, mask, t)                                                     \
    fmu_instance *in = get_inst(c);                                                           \
    if (!in) return fmi2Error;                                                                \
    if (in->c.type != (t)) {                                                                  \
        flog(in, fmi2Error, "%s: only available for %s instances", fname,                    \
             (t) == fmi2ModelExchange ? "Model Exchange" : "Co-Simulation");                  \
        return fmi2Error;                                                                     \
    }                                                                                         \
    if (!(in->c.state & (mask))) {                                                            \
        flog(in, fmi2Error, "%s: not allowed in state %s", fname, state_name(in->c.state));   \
        return fmi2Error;                                                                     \
    }

static fmi2Status null_argument(fmu_instance *in, const char *fname, const char *arg)
{
    flog(in, fmi2Error, "%s: argument %s is NULL", fname, arg);
    return fmi2Error;
}

#define REQUIRE_PTR(p, fname)                                                                 \
    if (!(p)) return null_argument(in, fname, #p);

/* An array of `n` entries where the FMU has `have` of `what`: 1 (logged) on a mismatch. */
static int count_mismatch(fmu_instance *in, const char *fname, const char *n_name, size_t n, int have,
                          const char *what)
{
    if (n == (size_t)have) return 0;
    flog(in, fmi2Error, "%s: %s=%lu, the FMU has %d %s", fname, n_name, (unsigned long)n, have, what);
    return 1;
}

/* The array argument `p` of `n` entries: a count mismatch is an Error, and an empty array
 * (n = 0, then p may be NULL) is all done. */
#define REQUIRE_ARRAY(p, n, have, fname, what)                                                \
    if (count_mismatch(in, fname, #n, n, have, what)) return fmi2Error;                       \
    if ((n) == 0) return fmi2OK;                                                              \
    REQUIRE_PTR(p, fname)

static void set_defaults(fmu_instance *in, int type)
{
    int i;
    memset(&in->c, 0, sizeof in->c);
    in->c.state = ST_INSTANTIATED;
    in->c.type = type;
    in->c.t = 0.0;
    in->c.t_start = 0.0;
    in->c.tol = FMU_DEFAULT_TOL;
    in->c.last_step_status = fmi2OK;
    for (i = 0; i < FMU_NX; i++) in->c.x[i] = FMU_X_START[i];
    for (i = 0; i < FMU_NU; i++) in->c.u[i] = FMU_U_START[i];
    for (i = 0; i < FMU_NP; i++) in->c.p[i] = FMU_P_START[i];
}

/* n events (the first at t) whose active-set iteration ran out: one warning per instance, at the
 * first; the count is kept for fmi2Terminate */
static void note_exhausted(fmu_instance *in, long n, double t)
{
    if (n <= 0) return;
    if (in->n_exhausted == 0) {
        in->t_exhausted = t;
        flog(in, fmi2Warning, "%s: no consistent stick/slip modes for the coupled friction elements at "
             "t=%.17g in their active-set iterations; the least inconsistent modes were taken "
             "(logged once; fmi2Terminate gives the count)", FMU_MODEL_IDENTIFIER, t);
    }
    in->n_exhausted += n;
}

static void ensure_modes(fmu_instance *in)
{
    if (in->c.modes_valid) return;
#if FMU_INIT_STATUS
    if (gr_model_init_modes(in->c.t, in->c.x, in->c.p, u_ptr(in), in->c.mode) & GR_MODES_EXHAUSTED)
        note_exhausted(in, 1, in->c.t);
#else
    if (FMU_NM > 0 && GR_MODEL.init_modes)
        GR_MODEL.init_modes(in->c.t, in->c.x, in->c.p, u_ptr(in), in->c.mode);
#endif
    in->c.modes_valid = 1;
}

static void eval_dx(fmu_instance *in, double *dx)
{
    ensure_modes(in);
    GR_MODEL.rhs(in->c.t, in->c.x, in->c.p, u_ptr(in), in->c.mode, dx);
}

static void eval_y(fmu_instance *in, double *y)
{
    ensure_modes(in);
    if (FMU_NY > 0 && GR_MODEL.outputs)
        GR_MODEL.outputs(in->c.t, in->c.x, in->c.p, u_ptr(in), in->c.mode, y);
}

static void eval_g(fmu_instance *in, double *g)
{
    ensure_modes(in);
    if (FMU_NG > 0 && GR_MODEL.events)
        GR_MODEL.events(in->c.t, in->c.x, in->c.p, u_ptr(in), in->c.mode, g);
}

static void free_integrator(fmu_instance *in)
{
    if (in->it) gr_integrator_free(in->it);
    in->it = NULL;
}

static int ensure_integrator(fmu_instance *in)
{
    double tol = in->c.tol;
    if (in->it && in->it_tol == tol) return 1;
    free_integrator(in);
    memset(&in->opt, 0, sizeof in->opt);
    in->opt.method = FMU_CS_METHOD;
    in->opt.rtol = tol;
    in->opt.atol = NULL;
    in->opt.atol_scale = tol / FMU_DEFAULT_TOL;
    in->opt.h0 = 0.0;
    in->opt.hmax = 0.0;
    in->opt.max_steps = FMU_MAX_STEPS;
    in->opt.max_wall = 0.0;
    in->opt.cancel = NULL;          /* no asynchronous stop inside an FMU */
    in->it = gr_integrator_new(&GR_MODEL, &in->opt);
    if (!in->it) return 0;
    in->it_tol = tol;
    return 1;
}

/* ------------------------------------------------------------------------------------------ */
/* common functions                                                                            */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    size_t i, k;
    int ev, all;
    GET_INST(c, "fmi2SetDebugLogging", ST_ANY)
    if (nCategories == 0) {
        in->log_events = in->log_all = loggingOn ? 1 : 0;
        return fmi2OK;
    }
    REQUIRE_PTR(categories, "fmi2SetDebugLogging")
    ev = in->log_events;
    all = in->log_all;
    for (i = 0; i < nCategories; i++) {
        if (!categories[i]) {
            flog(in, fmi2Error, "fmi2SetDebugLogging: category %d is NULL", (int)i);
            return fmi2Error;
        }
        for (k = 0; k < N_LOG_CATEGORIES; k++)
            if (strcmp(categories[i], LOG_CATEGORIES[k]) == 0) break;
        if (k == N_LOG_CATEGORIES) {
            flog(in, fmi2Error, "fmi2SetDebugLogging: unknown log category \"%s\"", categories[i]);
            return fmi2Error;
        }
        if (strcmp(categories[i], "logEvents") == 0) ev = loggingOn ? 1 : 0;
        if (strcmp(categories[i], "logAll") == 0) all = loggingOn ? 1 : 0;
        /* status categories (warning/discard/error/fatal) are always reported */
    }
    in->log_events = ev;
    in->log_all = all;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn)
{
    fmu_instance *in;
    const char *nm = (instanceName && instanceName[0]) ? instanceName : "?";
    (void)fmuResourceLocation;
    (void)visible;
    if (!functions) return NULL;
    if (!instanceName || !instanceName[0]) {
        log_raw(functions, nm, fmi2Error, "logStatusError",
                "fmi2Instantiate: instanceName must be a non-empty string");
        return NULL;
    }
    if (fmuType != fmi2ModelExchange && fmuType != fmi2CoSimulation) {
        log_raw(functions, nm, fmi2Error, "logStatusError", "fmi2Instantiate: invalid fmuType %d",
                (int)fmuType);
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, FMU_GUID) != 0) {
        log_raw(functions, nm, fmi2Error, "logStatusError",
                "fmi2Instantiate: GUID \"%s\" does not match this FMU (%s)",
                fmuGUID ? fmuGUID : "(NULL)", FMU_GUID);
        return NULL;
    }
    if (GR_MODEL.nx != FMU_NX || GR_MODEL.np != FMU_NP || GR_MODEL.nu != FMU_NU ||
        GR_MODEL.ny != FMU_NY || GR_MODEL.ng != FMU_NG || GR_MODEL.nm != FMU_NM ||
        !GR_MODEL.rhs || (FMU_NG > 0 && !GR_MODEL.events) ||
        (FMU_NY > 0 && !GR_MODEL.outputs)) {
        log_raw(functions, nm, fmi2Error, "logStatusError",
                "fmi2Instantiate: the compiled model (nx=%d np=%d nu=%d ny=%d ng=%d nm=%d) does "
                "not match the FMU layout (nx=%d np=%d nu=%d ny=%d ng=%d nm=%d) or lacks functions",
                GR_MODEL.nx, GR_MODEL.np, GR_MODEL.nu, GR_MODEL.ny, GR_MODEL.ng, GR_MODEL.nm,
                FMU_NX, FMU_NP, FMU_NU, FMU_NY, FMU_NG, FMU_NM);
        return NULL;
    }
    in = (fmu_instance *)calloc(1, sizeof *in);
    if (!in) {
        log_raw(functions, nm, fmi2Error, "logStatusError", "fmi2Instantiate: out of memory");
        return NULL;
    }
    in->name = (char *)malloc(strlen(instanceName) + 1);
    if (!in->name) {
        free(in);
        log_raw(functions, nm, fmi2Error, "logStatusError", "fmi2Instantiate: out of memory");
        return NULL;
    }
    strcpy(in->name, instanceName);
    in->cb = *functions;
    in->log_events = in->log_all = loggingOn ? 1 : 0;
    set_defaults(in, (int)fmuType);
    in->magic = INST_MAGIC;
    flog(in, fmi2OK, "fmi2Instantiate: %s instance of %s (GUID %s)",
         fmuType == fmi2ModelExchange ? "Model Exchange" : "Co-Simulation",
         FMU_MODEL_IDENTIFIER, FMU_GUID);
    return (fmi2Component)in;
}

void fmi2FreeInstance(fmi2Component c)
{
    fmu_instance *in = get_inst(c);
    if (!in) return;   /* NULL, already freed or not an instance of this FMU */
    free_integrator(in);
    in->magic = DEAD_MAGIC;
    free(in->name);
    in->name = NULL;
    free(in);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    GET_INST(c, "fmi2SetupExperiment", ST_INSTANTIATED)
    if (!isfinite(startTime)) {
        flog(in, fmi2Error, "fmi2SetupExperiment: startTime is not finite");
        return fmi2Error;
    }
    if (toleranceDefined && !(isfinite(tolerance) && tolerance > 0.0 && tolerance < 1.0)) {
        flog(in, fmi2Error, "fmi2SetupExperiment: tolerance %g must be in (0, 1)", tolerance);
        return fmi2Error;
    }
    if (stopTimeDefined && !(isfinite(stopTime) && stopTime >= startTime)) {
        flog(in, fmi2Error, "fmi2SetupExperiment: stopTime %g must be finite and >= startTime %g",
             stopTime, startTime);
        return fmi2Error;
    }
    in->c.t_start = startTime;
    in->c.t = startTime;
    in->c.tol_defined = toleranceDefined ? 1 : 0;
    in->c.tol = toleranceDefined ? tolerance : FMU_DEFAULT_TOL;
    in->c.stop_defined = stopTimeDefined ? 1 : 0;
    in->c.t_stop = stopTimeDefined ? stopTime : 0.0;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    GET_INST(c, "fmi2EnterInitializationMode", ST_INSTANTIATED)
    in->c.t = in->c.t_start;
    in->c.modes_valid = 0;
    in->c.state = ST_INIT;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    double dx[NX_];
    GET_INST(c, "fmi2ExitInitializationMode", ST_INIT)
    in->c.modes_valid = 0;
    ensure_modes(in);
    eval_dx(in, dx);
    if (!finite_all(dx, FMU_NX)) {
        flog(in, fmi2Error, "fmi2ExitInitializationMode: the state derivatives are not finite at "
                            "the initial point t=%g (check parameters, start values and inputs)",
             in->c.t);
        in->c.state = ST_ERROR;
        return fmi2Error;
    }
    if (in->c.type == fmi2ModelExchange) {
        in->c.first_event = 1;
        in->c.event_pending = 0;
        in->c.state = ST_EVENT;
    } else {
        if (FMU_NX > 0 && !ensure_integrator(in)) {
            flog(in, fmi2Error, "fmi2ExitInitializationMode: could not create the integrator");
            in->c.state = ST_ERROR;
            return fmi2Error;
        }
        in->c.last_step_status = fmi2OK;
        in->c.last_successful_time = in->c.t;
        in->c.state = ST_STEP_COMPLETE;
    }
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    GET_INST(c, "fmi2Terminate", ST_EVENT | ST_CONT | ST_STEP_COMPLETE | ST_STEP_FAILED)
    if (in->n_exhausted > 1)
        flog(in, fmi2Warning, "%s: %ld events in all without consistent stick/slip modes in their "
             "active-set iterations (the first at t=%.17g)", FMU_MODEL_IDENTIFIER, in->n_exhausted,
             in->t_exhausted);
    in->c.state = ST_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c)
{
    GET_INST(c, "fmi2Reset", ST_ANY)
    free_integrator(in);
    in->n_exhausted = 0;
    in->t_exhausted = 0.0;
    set_defaults(in, in->c.type);
    return fmi2OK;
}

/* ------------------------------------------------------------------------------------------ */
/* get / set values                                                                            */

static int in_block(fmi2ValueReference vr, unsigned base, unsigned n)
{
    return vr >= base && vr - base < n;
}
#define IN_BLOCK(vr, base, n) in_block((vr), (unsigned)(base), (unsigned)(n))

#define GET_STATES (ST_ANY & ~ST_INSTANTIATED)
#define SET_STATES (ST_INSTANTIATED | ST_INIT | ST_EVENT | ST_CONT | ST_STEP_COMPLETE)

/* fmi2Get<Type>/fmi2Set<Type> of a type the FMU has: the instance, and the vr and value arrays
 * (an empty call, nvr = 0, is all done) */
#define GET_VALUES_INST(c, fname, mask)                                                       \
    GET_INST(c, fname, mask)                                                                  \
    if (nvr == 0) return fmi2OK;                                                              \
    REQUIRE_PTR(vr, fname)                                                                    \
    REQUIRE_PTR(value, fname)

/* Every requested value is written; a non-finite one (the model evaluated outside its domain) makes
 * the call fmi2Discard (FMI 2.0.2, 2.1.3: the master retries with a smaller step), and the log
 * names the first such variable and how many there are.  Finite values in the same call are
 * exact, and a non-finite variable that was not requested does not change the status. */
fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    double dx[NX_], y[NY_];
    int have_dx = 0, have_y = 0;
    size_t k, n_bad = 0, first_bad = 0;
    GET_VALUES_INST(c, "fmi2GetReal", GET_STATES)
    for (k = 0; k < nvr; k++) {
        fmi2ValueReference r = vr[k];
        if (IN_BLOCK(r, FMU_VR_X, FMU_NX)) value[k] = in->c.x[r - FMU_VR_X];
        else if (IN_BLOCK(r, FMU_VR_DX, FMU_NX)) {
            if (!have_dx) { eval_dx(in, dx); have_dx = 1; }
            value[k] = dx[r - FMU_VR_DX];
        } else if (IN_BLOCK(r, FMU_VR_Y, FMU_NY)) {
            if (!have_y) { eval_y(in, y); have_y = 1; }
            value[k] = y[r - FMU_VR_Y];
        } else if (IN_BLOCK(r, FMU_VR_U, FMU_NU)) value[k] = in->c.u[r - FMU_VR_U];
        else if (IN_BLOCK(r, FMU_VR_P, FMU_NP)) value[k] = in->c.p[r - FMU_VR_P];
        else {
            flog(in, fmi2Error, "fmi2GetReal: %u is not the value reference of a Real variable",
                 (unsigned)r);
            return fmi2Error;
        }
        if (!isfinite(value[k]) && n_bad++ == 0) first_bad = k;
    }
    if (n_bad) {
        flog(in, fmi2Discard, "fmi2GetReal: %s is non-finite at t=%g (%lu of the %lu values requested)",
             var_name(vr[first_bad]), in->c.t, (unsigned long)n_bad, (unsigned long)nvr);
        return fmi2Discard;
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Integer value[])
{
    size_t k;
    GET_VALUES_INST(c, "fmi2GetInteger", GET_STATES)
    for (k = 0; k < nvr; k++) {
        if (!IN_BLOCK(vr[k], FMU_VR_MODE, FMU_NM)) {
            flog(in, fmi2Error, "fmi2GetInteger: %u is not the value reference of an Integer variable",
                 (unsigned)vr[k]);
            return fmi2Error;
        }
    }
    ensure_modes(in);
    for (k = 0; k < nvr; k++) value[k] = in->c.mode[vr[k] - FMU_VR_MODE];
    return fmi2OK;
}

static fmi2Status no_such_type(fmu_instance *in, const char *fname, const char *type, size_t nvr,
                               const void *vr, const void *value)
{
    if (nvr == 0) return fmi2OK;
    if (!vr || !value) {
        flog(in, fmi2Error, "%s: NULL argument", fname);
        return fmi2Error;
    }
    flog(in, fmi2Error, "%s: this FMU has no %s variables (value reference %u)", fname, type,
         (unsigned)((const fmi2ValueReference *)vr)[0]);
    return fmi2Error;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Boolean value[])
{
    GET_INST(c, "fmi2GetBoolean", GET_STATES)
    return no_such_type(in, "fmi2GetBoolean", "Boolean", nvr, vr, value);
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         fmi2String value[])
{
    GET_INST(c, "fmi2GetString", GET_STATES)
    return no_such_type(in, "fmi2GetString", "String", nvr, vr, value);
}

/* May the variable vr be set in the current state?  Returns NULL if yes, else the reason. */
static const char *settable(const fmu_instance *in, fmi2ValueReference r)
{
    int s = in->c.state;
    if (IN_BLOCK(r, FMU_VR_X, FMU_NX))
        return (s & (ST_INSTANTIATED | ST_INIT)) ? NULL
               : "states can only be set before/during initialization (Model Exchange: use fmi2SetContinuousStates)";
    if (IN_BLOCK(r, FMU_VR_DX, FMU_NX) || IN_BLOCK(r, FMU_VR_Y, FMU_NY))
        return "calculated variables cannot be set";
    if (IN_BLOCK(r, FMU_VR_U, FMU_NU))
        return (s & (ST_INSTANTIATED | ST_INIT | ST_EVENT | ST_CONT | ST_STEP_COMPLETE)) ? NULL
               : "inputs cannot be set in this state";
    if (IN_BLOCK(r, FMU_VR_P, FMU_NP)) {
        if (s & (ST_INSTANTIATED | ST_INIT)) return NULL;
        if (FMU_P_TUNABLE[r - FMU_VR_P] && (s & (ST_EVENT | ST_STEP_COMPLETE))) return NULL;
        return FMU_P_TUNABLE[r - FMU_VR_P]
               ? "tunable parameters can only be set before/during initialization, in event mode or between steps"
               : "fixed parameters can only be set before/during initialization";
    }
    return "not the value reference of a Real variable";
}

/* CS, between steps: input k jumps by du; the states the model's rebase table ties to it take up
 * the jump (gr_model.h, gr_rebase). */
static void rebase(fmu_instance *in, int k, double du)
{
    int i;
    if (in->c.type != fmi2CoSimulation || in->c.state != ST_STEP_COMPLETE || du == 0.0) return;
    for (i = 0; i < GR_MODEL.n_rebase; i++) {
        const gr_rebase *r = &GR_MODEL.rebase[i];
        if (r->input == k && (r->mode < 0 || in->c.mode[r->mode] != 0))
            in->c.x[r->state] += r->coef * du;
    }
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real value[])
{
    size_t k;
    GET_VALUES_INST(c, "fmi2SetReal", SET_STATES)
    /* validate everything first: a rejected call changes nothing */
    for (k = 0; k < nvr; k++) {
        const char *why = settable(in, vr[k]);
        if (why) {
            flog(in, fmi2Error, "fmi2SetReal: cannot set value reference %u (%s) in state %s: %s",
                 (unsigned)vr[k], var_name(vr[k]), state_name(in->c.state), why);
            return fmi2Error;
        }
        if (!isfinite(value[k])) {
            flog(in, fmi2Error, "fmi2SetReal: value %g for %s (value reference %u) is not finite",
                 value[k], var_name(vr[k]), (unsigned)vr[k]);
            return fmi2Error;
        }
    }
    for (k = 0; k < nvr; k++) {
        fmi2ValueReference r = vr[k];
        if (IN_BLOCK(r, FMU_VR_X, FMU_NX)) in->c.x[r - FMU_VR_X] = value[k];
        else if (IN_BLOCK(r, FMU_VR_U, FMU_NU)) {
            rebase(in, (int)(r - FMU_VR_U), value[k] - in->c.u[r - FMU_VR_U]);
            in->c.u[r - FMU_VR_U] = value[k];
        }
        else in->c.p[r - FMU_VR_P] = value[k];
    }
    if (in->c.state & (ST_INSTANTIATED | ST_INIT)) in->c.modes_valid = 0;
    in->c.inputs_set = 1;
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[])
{
    GET_VALUES_INST(c, "fmi2SetInteger", SET_STATES)
    if (IN_BLOCK(vr[0], FMU_VR_MODE, FMU_NM))
        flog(in, fmi2Error, "fmi2SetInteger: %s (value reference %u) is calculated and cannot be set",
             var_name(vr[0]), (unsigned)vr[0]);
    else
        flog(in, fmi2Error, "fmi2SetInteger: %u is not the value reference of an Integer variable",
             (unsigned)vr[0]);
    return fmi2Error;
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[])
{
    GET_INST(c, "fmi2SetBoolean", SET_STATES)
    return no_such_type(in, "fmi2SetBoolean", "Boolean", nvr, vr, value);
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[])
{
    GET_INST(c, "fmi2SetString", SET_STATES)
    return no_such_type(in, "fmi2SetString", "String", nvr, vr, value);
}

/* ------------------------------------------------------------------------------------------ */
/* FMU state                                                                                   */

static int core_valid(const fmu_instance *in, const fmu_core *c)
{
    int s = c->state;
    if (c->type != in->c.type) return 0;
    if (s == 0 || (s & (s - 1)) != 0 || (s & ~ST_ANY)) return 0;
    if (c->type == fmi2ModelExchange && (s & (ST_STEP_COMPLETE | ST_STEP_FAILED))) return 0;
    if (c->type == fmi2CoSimulation && (s & (ST_EVENT | ST_CONT))) return 0;
    if (!isfinite(c->t) || !isfinite(c->t_start) || !isfinite(c->t_stop)) return 0;
    if (!(isfinite(c->tol) && c->tol > 0.0 && c->tol < 1.0)) return 0;
    if (!finite_all(c->x, FMU_NX) || !finite_all(c->u, FMU_NU) || !finite_all(c->du, FMU_NU) ||
        !finite_all(c->p, FMU_NP))
        return 0;
    return 1;
}

static fmu_snapshot *get_snapshot(fmi2FMUstate s)
{
    fmu_snapshot *sn = (fmu_snapshot *)s;
    if (!sn || sn->magic != STATE_MAGIC || strcmp(sn->guid, FMU_GUID) != 0) return NULL;
    return sn;
}

/* The snapshot a state is written into: the caller's own (`given`, one of this FMU's states)
 * or, where `given` is NULL, a new one; NULL after logging why. */
static fmu_snapshot *snapshot_to_fill(fmu_instance *in, const char *fname, fmi2FMUstate given)
{
    fmu_snapshot *sn;
    if (given) {
        sn = get_snapshot(given);
        if (!sn) flog(in, fmi2Error, "%s: *FMUstate is neither NULL nor a state of this FMU", fname);
        return sn;
    }
    sn = (fmu_snapshot *)calloc(1, sizeof *sn);
    if (!sn) {
        flog(in, fmi2Error, "%s: out of memory", fname);
        return NULL;
    }
    sn->magic = STATE_MAGIC;
    strncpy(sn->guid, FMU_GUID, sizeof sn->guid - 1);
    return sn;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    fmu_snapshot *sn;
    GET_INST(c, "fmi2GetFMUstate", ST_ANY)
    REQUIRE_PTR(FMUstate, "fmi2GetFMUstate")
    sn = snapshot_to_fill(in, "fmi2GetFMUstate", *FMUstate);
    if (!sn) return fmi2Error;
    sn->c = in->c;
    *FMUstate = (fmi2FMUstate)sn;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    fmu_snapshot *sn;
    GET_INST(c, "fmi2SetFMUstate", ST_ANY)
    sn = get_snapshot(FMUstate);
    if (!sn) {
        flog(in, fmi2Error, "fmi2SetFMUstate: not a state of this FMU");
        return fmi2Error;
    }
    if (!core_valid(in, &sn->c)) {
        flog(in, fmi2Error, "fmi2SetFMUstate: the state is inconsistent or of another interface type");
        return fmi2Error;
    }
    in->c = sn->c;
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    fmu_snapshot *sn;
    GET_INST(c, "fmi2FreeFMUstate", ST_ANY)
    REQUIRE_PTR(FMUstate, "fmi2FreeFMUstate")
    if (!*FMUstate) return fmi2OK;
    sn = get_snapshot(*FMUstate);
    if (!sn) {
        flog(in, fmi2Error, "fmi2FreeFMUstate: not a state of this FMU (already freed?)");
        return fmi2Error;
    }
    sn->magic = DEAD_MAGIC;
    free(sn);
    *FMUstate = NULL;
    return fmi2OK;
}

/* serialized layout: 8-byte tag, 64-byte GUID, 8-byte core size, core (same platform only) */
static const char SER_TAG[8] = {'G', 'R', 'F', 'M', 'U', 'S', 'T', '1'};
#define SER_SIZE (8 + 64 + 8 + sizeof(fmu_core))

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size)
{
    GET_INST(c, "fmi2SerializedFMUstateSize", ST_ANY)
    REQUIRE_PTR(size, "fmi2SerializedFMUstateSize")
    if (!get_snapshot(FMUstate)) {
        flog(in, fmi2Error, "fmi2SerializedFMUstateSize: not a state of this FMU");
        return fmi2Error;
    }
    *size = SER_SIZE;
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[],
                                 size_t size)
{
    fmu_snapshot *sn;
    unsigned long long n = sizeof(fmu_core);
    GET_INST(c, "fmi2SerializeFMUstate", ST_ANY)
    REQUIRE_PTR(serializedState, "fmi2SerializeFMUstate")
    sn = get_snapshot(FMUstate);
    if (!sn) {
        flog(in, fmi2Error, "fmi2SerializeFMUstate: not a state of this FMU");
        return fmi2Error;
    }
    if (size < SER_SIZE) {
        flog(in, fmi2Error, "fmi2SerializeFMUstate: buffer of %lu bytes is too small (%lu needed)",
             (unsigned long)size, (unsigned long)SER_SIZE);
        return fmi2Error;
    }
    memcpy(serializedState, SER_TAG, 8);
    memcpy(serializedState + 8, sn->guid, 64);
    memcpy(serializedState + 72, &n, 8);
    memcpy(serializedState + 80, &sn->c, sizeof(fmu_core));
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate)
{
    fmu_snapshot *sn;
    fmu_core core;
    char guid[64];
    unsigned long long n;
    GET_INST(c, "fmi2DeSerializeFMUstate", ST_ANY)
    REQUIRE_PTR(serializedState, "fmi2DeSerializeFMUstate")
    REQUIRE_PTR(FMUstate, "fmi2DeSerializeFMUstate")
    if (size != SER_SIZE || memcmp(serializedState, SER_TAG, 8) != 0) {
        flog(in, fmi2Error, "fmi2DeSerializeFMUstate: not a serialized state of this FMU");
        return fmi2Error;
    }
    memcpy(guid, serializedState + 8, 64);
    guid[63] = '\0';
    memcpy(&n, serializedState + 72, 8);
    if (strcmp(guid, FMU_GUID) != 0 || n != sizeof(fmu_core)) {
        flog(in, fmi2Error, "fmi2DeSerializeFMUstate: the state belongs to another FMU or build");
        return fmi2Error;
    }
    memcpy(&core, serializedState + 80, sizeof core);
    if (!core_valid(in, &core)) {
        flog(in, fmi2Error, "fmi2DeSerializeFMUstate: the serialized state is inconsistent");
        return fmi2Error;
    }
    sn = snapshot_to_fill(in, "fmi2DeSerializeFMUstate", *FMUstate);
    if (!sn) return fmi2Error;
    sn->c = core;
    *FMUstate = (fmi2FMUstate)sn;
    return fmi2OK;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[],
                                        size_t nKnown, const fmi2Real dvKnown[], fmi2Real dvUnknown[])
{
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    GET_INST(c, "fmi2GetDirectionalDerivative", ST_ANY)
    flog(in, fmi2Error, "fmi2GetDirectionalDerivative: not supported (providesDirectionalDerivative=false)");
    return fmi2Error;
}

/* ------------------------------------------------------------------------------------------ */
/* Model Exchange                                                                              */

fmi2Status fmi2EnterEventMode(fmi2Component c)
{
    GET_INST_TYPED(c, "fmi2EnterEventMode", ST_EVENT | ST_CONT, fmi2ModelExchange)
    if (in->c.state == ST_CONT) {
        in->c.event_pending = 1;
        in->c.first_event = 0;
    }
    in->c.state = ST_EVENT;
    return fmi2OK;
}

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *eventInfo)
{
    double x_old[NX_];
    int changed = 0, ret, k;
    GET_INST_TYPED(c, "fmi2NewDiscreteStates", ST_EVENT, fmi2ModelExchange)
    REQUIRE_PTR(eventInfo, "fmi2NewDiscreteStates")
    ensure_modes(in);
    if (in->c.event_pending && GR_MODEL.update_modes) {
        memcpy(x_old, in->c.x, sizeof x_old);
        ret = GR_MODEL.update_modes(in->c.t, in->c.x, in->c.p, u_ptr(in), in->c.mode);
        changed = (ret & GR_MODES_CHANGED) != 0;
        if (!finite_all(in->c.x, FMU_NX)) {
            memcpy(in->c.x, x_old, sizeof x_old);
            flog(in, fmi2Error, "fmi2NewDiscreteStates: update_modes produced non-finite states at t=%g",
                 in->c.t);
            in->c.state = ST_ERROR;
            return fmi2Error;
        }
        if (ret & GR_MODES_EXHAUSTED) note_exhausted(in, 1, in->c.t);
        for (k = 0; k < FMU_NX; k++)
            if (x_old[k] != in->c.x[k]) changed = 1;
        if (in->log_events || in->log_all) {
            char buf[512];
            int pos = 0;
            buf[0] = '\0';
            for (k = 0; k < FMU_NM && pos < (int)sizeof buf - 16; k++)
                pos += snprintf(buf + pos, sizeof buf - (size_t)pos, " %d", in->c.mode[k]);
            flog(in, fmi2OK, "event at t=%.17g: update_modes %s, modes:%s", in->c.t,
                 changed ? "changed x/modes" : "no change", buf);
        }
    }
    in->c.event_pending = 0;
    eventInfo->newDiscreteStatesNeeded = fmi2False;
    eventInfo->terminateSimulation = fmi2False;
    eventInfo->nominalsOfContinuousStatesChanged = fmi2False;
    eventInfo->valuesOfContinuousStatesChanged = changed ? fmi2True : fmi2False;
    eventInfo->nextEventTimeDefined = fmi2False;
    eventInfo->nextEventTime = 0.0;
    return fmi2OK;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c)
{
    GET_INST_TYPED(c, "fmi2EnterContinuousTimeMode", ST_EVENT, fmi2ModelExchange)
    in->c.first_event = 0;
    in->c.event_pending = 0;
    in->c.state = ST_CONT;
    return fmi2OK;
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation)
{
    (void)noSetFMUStatePriorToCurrentPoint;
    GET_INST_TYPED(c, "fmi2CompletedIntegratorStep", ST_CONT, fmi2ModelExchange)
    REQUIRE_PTR(enterEventMode, "fmi2CompletedIntegratorStep")
    REQUIRE_PTR(terminateSimulation, "fmi2CompletedIntegratorStep")
    *enterEventMode = fmi2False;
    *terminateSimulation = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time)
{
    GET_INST_TYPED(c, "fmi2SetTime", ST_EVENT | ST_CONT, fmi2ModelExchange)
    if (!isfinite(time)) {
        flog(in, fmi2Error, "fmi2SetTime: time is not finite");
        return fmi2Error;
    }
    in->c.t = time;
    return fmi2OK;
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx)
{
    GET_INST_TYPED(c, "fmi2SetContinuousStates", ST_CONT, fmi2ModelExchange)
    REQUIRE_ARRAY(x, nx, FMU_NX, "fmi2SetContinuousStates", "states")
    if (!finite_all(x, FMU_NX)) {
        flog(in, fmi2Error, "fmi2SetContinuousStates: non-finite state values");
        return fmi2Error;
    }
    memcpy(in->c.x, x, sizeof(double) * (size_t)FMU_NX);
    return fmi2OK;
}

#define ME_EVAL_STATES (ST_INIT | ST_EVENT | ST_CONT | ST_TERMINATED | ST_ERROR)

/* What fmi2GetDerivatives and fmi2GetEventIndicators hand out: the `have` values `eval` computes,
 * `label` in messages; the names of the caller's array and its length argument. */
typedef struct {
    const char *fname, *out_name, *n_name, *what, *label;
    int have;
    void (*eval)(fmu_instance *, double *);
} model_values;

static const model_values DERIVATIVES = {
    "fmi2GetDerivatives", "derivatives", "nx", "states", "derivatives", FMU_NX, eval_dx};
static const model_values EVENT_INDICATORS = {
    "fmi2GetEventIndicators", "eventIndicators", "ni", "event indicators", "event indicators", FMU_NG, eval_g};

/* Copies the values to the caller's array (`n` entries): Discard where one is not finite. */
static fmi2Status get_model_values(fmi2Component c, const model_values *q, fmi2Real out[], size_t n)
{
    double v[NX_ > NG_ ? NX_ : NG_];
    GET_INST_TYPED(c, q->fname, ME_EVAL_STATES, fmi2ModelExchange)
    if (count_mismatch(in, q->fname, q->n_name, n, q->have, q->what)) return fmi2Error;
    if (n == 0) return fmi2OK;
    if (!out) return null_argument(in, q->fname, q->out_name);
    q->eval(in, v);
    memcpy(out, v, sizeof(double) * (size_t)q->have);
    if (finite_all(v, q->have)) return fmi2OK;
    flog(in, fmi2Discard, "%s: non-finite %s at t=%g", q->fname, q->label, in->c.t);
    return fmi2Discard;
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx)
{
    return get_model_values(c, &DERIVATIVES, derivatives, nx);
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni)
{
    return get_model_values(c, &EVENT_INDICATORS, eventIndicators, ni);
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx)
{
    GET_INST_TYPED(c, "fmi2GetContinuousStates", ME_EVAL_STATES, fmi2ModelExchange)
    REQUIRE_ARRAY(x, nx, FMU_NX, "fmi2GetContinuousStates", "states")
    memcpy(x, in->c.x, sizeof(double) * (size_t)FMU_NX);
    return fmi2OK;
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx)
{
    GET_INST_TYPED(c, "fmi2GetNominalsOfContinuousStates", ST_INSTANTIATED | ME_EVAL_STATES, fmi2ModelExchange)
    REQUIRE_ARRAY(x_nominal, nx, FMU_NX, "fmi2GetNominalsOfContinuousStates", "states")
    memcpy(x_nominal, FMU_X_NOMINAL, sizeof(double) * (size_t)FMU_NX);
    return fmi2OK;
}

/* ------------------------------------------------------------------------------------------ */
/* Co-Simulation                                                                               */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[])
{
    size_t k;
    int ignored = 0;
    GET_INST_TYPED(c, "fmi2SetRealInputDerivatives", ST_INSTANTIATED | ST_INIT | ST_STEP_COMPLETE, fmi2CoSimulation)
    if (nvr == 0) return fmi2OK;
    REQUIRE_PTR(vr, "fmi2SetRealInputDerivatives")
    REQUIRE_PTR(order, "fmi2SetRealInputDerivatives")
    REQUIRE_PTR(value, "fmi2SetRealInputDerivatives")
    for (k = 0; k < nvr; k++) {
        if (!IN_BLOCK(vr[k], FMU_VR_U, FMU_NU)) {
            flog(in, fmi2Error, "fmi2SetRealInputDerivatives: %u (%s) is not an input",
                 (unsigned)vr[k], var_name(vr[k]));
            return fmi2Error;
        }
        if (order[k] < 1) {
            flog(in, fmi2Error, "fmi2SetRealInputDerivatives: derivative order %d must be >= 1", order[k]);
            return fmi2Error;
        }
        if (!isfinite(value[k])) {
            flog(in, fmi2Error, "fmi2SetRealInputDerivatives: derivative of %s is not finite",
                 var_name(vr[k]));
            return fmi2Error;
        }
    }
    for (k = 0; k < nvr; k++) {
        if (order[k] == 1) in->c.du[vr[k] - FMU_VR_U] = value[k];
        else ignored = 1;
    }
    if (ignored) {
        flog(in, fmi2Warning, "fmi2SetRealInputDerivatives: only first derivatives are used, "
                              "higher orders are ignored");
        return fmi2Warning;
    }
    return fmi2OK;
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[])
{
    (void)vr; (void)order; (void)value;
    GET_INST_TYPED(c, "fmi2GetRealOutputDerivatives", ST_STEP_COMPLETE | ST_STEP_FAILED | ST_TERMINATED | ST_ERROR, fmi2CoSimulation)
    if (nvr == 0) return fmi2OK;
    flog(in, fmi2Error, "fmi2GetRealOutputDerivatives: not supported (maxOutputDerivativeOrder=0)");
    return fmi2Error;
}

/* A step that reached t_end (of size h): the inputs move on along their derivatives, which are
 * used up. */
static void step_completed(fmu_instance *in, double t_end, double h)
{
    int k;
    in->c.t = t_end;
    for (k = 0; k < FMU_NU; k++) {
        in->c.u[k] += in->c.du[k] * h;
        in->c.du[k] = 0.0;
    }
    in->c.last_step_status = fmi2OK;
    in->c.last_successful_time = t_end;
}

/* CS: inputs (or parameters) set at a communication point are an event there: a stuck friction
 * element whose constraint torque the new inputs put beyond its limit starts slipping now (the
 * integrator only sees indicators change sign within a step).  update_modes changes nothing
 * where the modes still hold.  Returns 0 (and the error state) if it produced non-finite states. */
static int step_start_event(fmu_instance *in)
{
    double x_old[NX_];
    int set = in->c.inputs_set;
    in->c.inputs_set = 0;
    if (!set || FMU_NM == 0 || !GR_MODEL.update_modes) return 1;
    memcpy(x_old, in->c.x, sizeof x_old);
    if (GR_MODEL.update_modes(in->c.t, in->c.x, in->c.p, u_ptr(in), in->c.mode) & GR_MODES_EXHAUSTED)
        note_exhausted(in, 1, in->c.t);
    if (finite_all(in->c.x, FMU_NX)) return 1;
    memcpy(in->c.x, x_old, sizeof x_old);
    flog(in, fmi2Error, "fmi2DoStep: update_modes produced non-finite states at t=%g", in->c.t);
    in->c.state = ST_ERROR;
    return 0;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    double tc = currentCommunicationPoint, h = communicationStepSize, t_end, slack;
    const double *xs;
    const int *ms;
    const gr_stats *st;
    int rc, k, any_du = 0;
    (void)noSetFMUStatePriorToCurrentPoint;
    GET_INST_TYPED(c, "fmi2DoStep", ST_STEP_COMPLETE, fmi2CoSimulation)
    if (!isfinite(tc) || !isfinite(h) || !(h > 0.0)) {
        flog(in, fmi2Error, "fmi2DoStep: invalid communication point %g / step size %g (must be finite, h > 0)",
             tc, h);
        return fmi2Error;
    }
    slack = 1e-9 * fmax(1.0, fabs(in->c.t));
    if (fabs(tc - in->c.t) > slack) {
        flog(in, fmi2Error, "fmi2DoStep: currentCommunicationPoint %.17g differs from the FMU time %.17g",
             tc, in->c.t);
        return fmi2Error;
    }
    t_end = tc + h;
    if (!(t_end > tc) || !isfinite(t_end)) {
        flog(in, fmi2Error, "fmi2DoStep: step size %g is too small to advance the time %.17g", h, tc);
        return fmi2Error;
    }
    if (in->c.stop_defined && t_end > in->c.t_stop + 1e-9 * fmax(1.0, fabs(in->c.t_stop))) {
        flog(in, fmi2Error, "fmi2DoStep: step to %.17g goes past the stop time %.17g", t_end, in->c.t_stop);
        return fmi2Error;
    }
    if (FMU_NX == 0) {   /* nothing to integrate (the integrators need nx > 0) */
        step_completed(in, t_end, h);
        return fmi2OK;
    }
    if (!ensure_integrator(in)) {
        flog(in, fmi2Error, "fmi2DoStep: could not create the integrator");
        in->c.state = ST_ERROR;
        return fmi2Error;
    }
    for (k = 0; k < FMU_NU; k++)
        if (in->c.du[k] != 0.0) any_du = 1;
    ensure_modes(in);
    if (!step_start_event(in)) return fmi2Error;
    rc = gr_integrator_reset(in->it, tc, in->c.x, in->c.p, u_ptr(in), FMU_NM > 0 ? in->c.mode : NULL);
    if (rc == GR_OK)
        rc = gr_integrator_advance(in->it, t_end, in->c.p, u_ptr(in), any_du ? in->c.du : NULL);
    st = gr_integrator_stats(in->it);
    if (st) note_exhausted(in, st->active_set_exhausted, st->t_active_set_exhausted);
    xs = gr_integrator_state(in->it);
    ms = gr_integrator_modes(in->it);
    if (rc == GR_OK) {
        if (xs && finite_all(xs, FMU_NX)) {
            memcpy(in->c.x, xs, sizeof(double) * (size_t)FMU_NX);
            if (ms && FMU_NM > 0) memcpy(in->c.mode, ms, sizeof(int) * (size_t)FMU_NM);
            step_completed(in, t_end, h);
            if (in->log_all)
                flog(in, fmi2OK, "fmi2DoStep: t=%.17g, %ld steps, %ld rejected, %ld events",
                     t_end, st ? st->steps : -1L, st ? st->rejected : -1L, st ? st->events : -1L);
            return fmi2OK;
        }
        rc = GR_ERR_NONFINITE;
    }
    if (rc == GR_ERR_ARGS) {
        flog(in, fmi2Error, "fmi2DoStep: the integrator rejected its arguments at t=%.17g: %s", tc,
             st && st->message[0] ? st->message : "(no message)");
        in->c.state = ST_ERROR;
        in->c.last_step_status = fmi2Error;
        return fmi2Error;
    }
    /* The step failed: keep the last accepted integrator state if it is usable. */
    {
        double tf = gr_integrator_time(in->it);
        if (xs && finite_all(xs, FMU_NX) && isfinite(tf) && tf >= tc && tf <= t_end) {
            memcpy(in->c.x, xs, sizeof(double) * (size_t)FMU_NX);
            if (ms && FMU_NM > 0) memcpy(in->c.mode, ms, sizeof(int) * (size_t)FMU_NM);
            for (k = 0; k < FMU_NU; k++) in->c.u[k] += in->c.du[k] * (tf - tc);
            in->c.t = tf;
        }
    }
    in->c.last_successful_time = in->c.t;
    in->c.last_step_status = fmi2Discard;
    in->c.state = ST_STEP_FAILED;
    flog(in, fmi2Discard, "fmi2DoStep: integration from %.17g to %.17g failed at t=%.17g (code %d%s%s)",
         tc, t_end, in->c.t, rc, st && st->message[0] ? ": " : "", st && st->message[0] ? st->message : "");
    return fmi2Discard;
}

fmi2Status fmi2CancelStep(fmi2Component c)
{
    GET_INST_TYPED(c, "fmi2CancelStep", ST_ANY, fmi2CoSimulation)
    flog(in, fmi2Error, "fmi2CancelStep: fmi2DoStep never runs asynchronously (canRunAsynchronuously=false)");
    return fmi2Error;
}

#define CS_STATUS_STATES (ST_STEP_COMPLETE | ST_STEP_FAILED | ST_TERMINATED | ST_ERROR)

/* One body for the fmi2Get<Type>Status functions: a status kind is answered (`answer`) where
 * `known` holds for it, else Discard. */
#define STATUS_GETTER(fname, T, known, answer)                                                \
    fmi2Status fname(fmi2Component c, const fmi2StatusKind s, T *value)                      \
    {                                                                                         \
        GET_INST_TYPED(c, #fname, CS_STATUS_STATES, fmi2CoSimulation)                         \
        REQUIRE_PTR(value, #fname)                                                            \
        if (known) {                                                                          \
            *value = (answer);                                                                \
            return fmi2OK;                                                                    \
        }                                                                                     \
        return status_unavailable(in, #fname, s);                                             \
    }

static fmi2Status status_unavailable(fmu_instance *in, const char *fname, fmi2StatusKind s)
{
    flog(in, fmi2Discard, "%s: status kind %d is not available", fname, (int)s);
    return fmi2Discard;
}

STATUS_GETTER(fmi2GetStatus, fmi2Status, s == fmi2DoStepStatus, (fmi2Status)in->c.last_step_status)
STATUS_GETTER(fmi2GetRealStatus, fmi2Real, s == fmi2LastSuccessfulTime, in->c.last_successful_time)
/* after a failed step the slave cannot go on from where it is (the master may still restore an
 * earlier FMU state) */
STATUS_GETTER(fmi2GetBooleanStatus, fmi2Boolean, s == fmi2Terminated,
              (in->c.state & (ST_STEP_FAILED | ST_TERMINATED | ST_ERROR)) ? fmi2True : fmi2False)
STATUS_GETTER(fmi2GetIntegerStatus, fmi2Integer, 0, 0)   /* no integer status kind */

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value)
{
    GET_INST_TYPED(c, "fmi2GetStringStatus", CS_STATUS_STATES, fmi2CoSimulation)
    REQUIRE_PTR(value, "fmi2GetStringStatus")
    *value = "";   /* no string status kind; an empty string, never a dangling pointer */
    return status_unavailable(in, "fmi2GetStringStatus", s);
}
