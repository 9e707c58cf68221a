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
#include <stdlib.h>
#include <string.h>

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

/* Advance from t to t + h with the inputs held constant (co-simulation). */
int model_do_step(Model *m, double t, double h, char *msg);

/*
 * Model exchange: the importer integrates the continuous states x.  A model
 * with model_n_states() == 0 is co-simulation only.  The same equations serve
 * model_do_step and model_derivatives, so both interfaces are one model.
 */
size_t model_n_states(void);
void model_get_states(const Model *m, double *x);
void model_set_states(Model *m, const double *x);  /* also updates the outputs */
void model_set_time(Model *m, double t);
void model_derivatives(Model *m, double *dx);

/*
 * FMU state, the same for both wrappers: the wrapper's mode and time and a
 * copy of the Model.  Serialized, it is these bytes as they are (the FMU
 * state is only restored into the same binary).
 */
typedef struct {
    Mode mode;
    double time;
    size_t size;
    unsigned char data[];
} Snapshot;

static inline size_t snapshot_bytes(void) { return sizeof(Snapshot) + model_size(); }

/* Saves into `reuse` when given, else into a new allocation; NULL when out of memory. */
static inline Snapshot *snapshot_save(void *reuse, Mode mode, double time, const Model *m) {
    Snapshot *s = reuse ? (Snapshot *)reuse : malloc(snapshot_bytes());
    if (!s) return NULL;
    s->mode = mode;
    s->time = time;
    s->size = model_size();
    memcpy(s->data, m, s->size);
    return s;
}

/* 0 if `state` is no snapshot of this model. */
static inline int snapshot_restore(const void *state, Mode *mode, double *time, Model *m) {
    const Snapshot *s = (const Snapshot *)state;
    if (!s || s->size != model_size()) return 0;
    *mode = s->mode;
    *time = s->time;
    memcpy(m, s->data, s->size);
    return 1;
}

/* A snapshot from serialized bytes of snapshot_bytes() length; NULL when out of memory. */
static inline Snapshot *snapshot_copy(const void *bytes) {
    Snapshot *s = malloc(snapshot_bytes());
    if (s) memcpy(s, bytes, snapshot_bytes());
    return s;
}

#endif
