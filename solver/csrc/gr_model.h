/* gr_model.h -- the contract between a generated gearrattle model and the C code that runs it
 * (the compiled integrators in solver/csrc and the FMI 2.0 wrapper in fmu_export/csrc).
 *
 * system/codegen.py writes one C file per assembled system.  That file includes this header and
 * defines exactly one global `const gr_model GR_MODEL`.  Everything model-specific (the physics,
 * the event indicators, the mode logic of stick/slip friction) lives behind these function
 * pointers; the integrators and the FMU wrapper are generic.
 *
 * Conventions
 *  - x[nx]    continuous states (SI). Root bodies are stored as deviations from a reference
 *             rotation (angle - w_ref*t, speed - w_ref) and compliant elements by relative
 *             coordinates, so every state is small and the backlash stays resolvable.
 *  - p[np]    parameters (SI), may change between runs without recompiling.
 *  - u[nu]    inputs (for cut subsystems / FMU inputs); NULL allowed when nu == 0.
 *  - mode[nm] discrete modes (stick/slip friction: -1 slip negative, 0 stick, +1 slip positive).
 *  - g[ng]    event indicators: an event happens where some g_i changes sign.  After locating it
 *             the integrator calls update_modes(); if its result has GR_MODES_CHANGED set the modes
 *             and/or x changed (x may be changed in place by a momentum-conserving jump) and the
 *             method must restart (drop FSAL stage / Jacobian reuse).  Indicators that only mark a
 *             discontinuity of the right-hand side (contact entry/exit, clutch stage change)
 *             return 0 from update_modes but still deserve a step restart at the event.
 *             GR_MODES_EXHAUSTED set: the active-set iteration of a run-time friction group ran
 *             out of iterations without a consistent set and took the least violating one (the
 *             Python path warns there, System._active_set); the caller counts and reports it.
 *  - jac      dense row-major: J[i*nx + j] = d(dx_i)/d(x_j), with the modes held fixed.
 *  - atol[nx] suggested absolute tolerances per state (rad, rad/s), scaled to what each state
 *             must resolve (backlash, clutch slip speed ~ 1/sigma).
 */
#ifndef GR_MODEL_H
#define GR_MODEL_H

/* The constants the generated C names (system/codegen.py prints GR_PI for M_PI, ...): M_PI and its
 * kin are POSIX, not C99, and MSVC hides them behind _USE_MATH_DEFINES.  Same digits as glibc's. */
#define GR_E        2.718281828459045235360287471352662498
#define GR_LOG2E    1.442695040888963407359924681001892137
#define GR_LN2      0.693147180559945309417232121458176568
#define GR_LN10     2.302585092994045684017991454684364208
#define GR_PI       3.141592653589793238462643383279502884
#define GR_PI_2     1.570796326794896619231321691639751442
#define GR_PI_4     0.785398163397448309615660845819875721
#define GR_1_PI     0.318309886183790671537767526745028724
#define GR_2_PI     0.636619772367581343075535053490057448
#define GR_2_SQRTPI 1.128379167095512573896158903121545172
#define GR_SQRT2    1.414213562373095048801688724209698079
#define GR_SQRT1_2  0.707106781186547524400844362104849039

/* the bits update_modes returns (0: nothing changed, all modes consistent) */
#define GR_MODES_CHANGED   1
#define GR_MODES_EXHAUSTED 2

typedef void (*gr_fun_t)(double t, const double *x, const double *p, const double *u,
                         const int *mode, double *out);
typedef int (*gr_update_t)(double t, double *x, const double *p, const double *u, int *mode);
typedef void (*gr_init_t)(double t, const double *x, const double *p, const double *u, int *mode);

/* A co-simulation step's start: when the master sets input u[input], x[state] += coef * its jump,
 * unless mode[mode] is 0 (stuck; mode -1: always).  The relative states of the bodies hanging from
 * a joined cut boundary take up the jump of its motion, so that those bodies keep their own motion
 * (assembler._rebase_table); a stuck element's body follows the input. */
typedef struct gr_rebase {
    int input, state, mode;
    double coef;
} gr_rebase;

typedef struct gr_model {
    int nx, np, nu, ny, ng, nm;
    gr_fun_t rhs;          /* out[nx]     = dx/dt                                   */
    gr_fun_t jac;          /* out[nx*nx]  = d rhs / d x, row-major                  */
    gr_fun_t outputs;      /* out[ny]     = named outputs (see system metadata)     */
    gr_fun_t events;       /* out[ng]     = event indicators                        */
    gr_update_t update_modes; /* called at each located event; returns GR_MODES_* bits */
    gr_init_t init_modes;  /* sets consistent modes at the start of a run              */
    const double *atol;    /* [nx] suggested absolute tolerances                      */
    const char *content_hash; /* hash of the symbolic system, for caching / FMU GUID   */
    int n_rebase;             /* rows of rebase (0: none)                              */
    const gr_rebase *rebase;  /* applied by the FMU when a co-simulation master sets inputs */
} gr_model;

#endif
