/* Toy model (a): linear oscillator  q'' + 2*zeta*omega*q' + omega^2*q = 0.
 * x = [q, v], p = [omega, zeta, t_nan]; y = [q, acceleration].
 * t_nan > 0 makes the right-hand side return NaN in state 1 for t > t_nan (failure-path tests). */
#include <math.h>
#include "gr_model.h"

static void rhs(double t, const double *x, const double *p, const double *u, const int *mode,
                double *dx)
{
    (void)u; (void)mode;
    dx[0] = x[1];
    dx[1] = -p[0] * p[0] * x[0] - 2.0 * p[1] * p[0] * x[1];
    if (p[2] > 0.0 && t > p[2]) dx[1] = NAN;
}

static void jac(double t, const double *x, const double *p, const double *u, const int *mode,
                double *J)
{
    (void)t; (void)x; (void)u; (void)mode;
    J[0] = 0.0;               J[1] = 1.0;
    J[2] = -p[0] * p[0];      J[3] = -2.0 * p[1] * p[0];
}

static void outputs(double t, const double *x, const double *p, const double *u, const int *mode,
                    double *y)
{
    double dx[2];
    rhs(t, x, p, u, mode, dx);
    y[0] = x[0];
    y[1] = dx[1];
}

static const double atol[2] = {1e-8, 1e-8};

const gr_model GR_MODEL = {2, 3, 0, 2, 0, 0, rhs, jac, outputs, 0, 0, 0, atol, "toy-oscillator-1", 0, 0};
