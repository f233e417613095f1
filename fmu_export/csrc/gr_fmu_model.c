/* gr_fmu_model.c -- the generated model (FMU_MODEL_SOURCE, named in fmu_layout.h) in its own
 * translation unit, so its names meet no header but the ones it includes itself, with GR_MODEL
 * and its other external functions hidden (see gr_fmu.c).  A model includes <math.h> and
 * gr_model.h only: a C library function it declared inside the hidden region would not link. */
#include <math.h>

#define FMU_LAYOUT_NAMES_ONLY     /* the file name, not the tables */
#include "fmu_layout.h"

#if defined(__GNUC__)
#pragma GCC visibility push(hidden)
#endif
#include FMU_MODEL_SOURCE
#if defined(__GNUC__)
#pragma GCC visibility pop
#endif
