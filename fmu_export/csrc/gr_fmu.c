/* gr_fmu.c -- the FMU's solver and FMI interface in one translation unit: gr_integrators.c and
 * fmi2_wrapper.c.  With gr_fmu_model.c (the model) it is all of <SourceFiles>:
 *     cc -shared -fPIC gr_fmu.c gr_fmu_model.c -lm        (C99)
 *
 * Only the fmi2* functions leave the binary.  GR_MODEL and the gr_* functions have external
 * linkage in their own files (the compiled solver loads them through ctypes); here they get hidden
 * visibility, so an importer that loads two gearrattle FMUs with RTLD_GLOBAL cannot bind one FMU's
 * wrapper to the other's model.  MSVC exports only __declspec(dllexport) (the fmi2 functions,
 * fmi2Functions.h) anyway.
 */
#if !defined(_WIN32) && !defined(_POSIX_C_SOURCE)
#define _POSIX_C_SOURCE 200112L   /* clock_gettime; 200112: macOS hides snprintf below it */
#endif
/* every system header before the hidden region: a library function declared hidden would not link */
#include <float.h>
#include <math.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#if defined(__GNUC__)
#pragma GCC visibility push(hidden)
#endif
#include "gr_integrators.c"
extern const gr_model GR_MODEL;   /* defined in gr_fmu_model.c, hidden there too */
#if defined(__GNUC__)
#pragma GCC visibility pop
#endif

#include "fmi2_wrapper.c"
