/*
 * Interface between a model (the physics, one C file per plant) and the FMI
 * wrappers (fmi2_wrapper.c, fmi3_wrapper.c).  The wrappers own the FMI state
 * machine, logging and FMU-state handling; a model owns only its variables and
 * its integration step.  The Model struct must be plain old data: the
 * wrappers checkpoint it with memcpy (FMU get/set/serialize state).
 */
#ifndef PLANT_MODEL_H
#define PLANT_MODEL_H

#include <stddef.h>
#include <stdint.h>

/* Status values are numerically identical to fmi2Status and fmi3Status. */
enum { M_OK = 0, M_WARNING = 1, M_DISCARD = 2, M_ERROR = 3, M_FATAL = 4 };

typedef enum {
    MODE_INSTANTIATED,
    MODE_CONFIGURATION,
    MODE_INITIALIZATION,
    MODE_STEP,
    MODE_TERMINATED
} Mode;

typedef enum { VT_NONE, VT_FLOAT64, VT_INT32, VT_UINT64 } VarType;

/* What a variable may be set in, checked by the model's setters. */
typedef enum { SET_NEVER, SET_INPUT, SET_PARAMETER, SET_STRUCTURAL } SetKind;

#define MODEL_MSG_LEN 256

typedef struct Model Model;

extern const char MODEL_TOKEN[];      /* GUID / instantiationToken */
size_t model_size(void);
void model_defaults(Model *m);         /* start values of all variables */

/* Type and element count of a value reference; VT_NONE if unknown. */
VarType model_var_type(unsigned vr, size_t *n_elements, SetKind *set_kind);

/* Pointers to storage; the wrappers do bounds and mode checks generically. */
double *model_float64(Model *m, unsigned vr);
int64_t *model_int(Model *m, unsigned vr);

/* Called by exitInitializationMode: validate parameters, set the states
 * from their start values and compute the outputs. */
int model_initialize(Model *m, double start_time, char *msg);

/* Advance from t to t + h with the inputs held constant. */
int model_do_step(Model *m, double t, double h, char *msg);

#endif
