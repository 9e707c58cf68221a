/*
 * A motor's gearbox as a component of a multi-FMU plant (SSP):
 *
 *     tau_out = ratio * efficiency * tau_in
 *
 * No state: the output follows the input at once (direct feedthrough,
 * declared in the model description's ModelStructure), so a master that
 * steps the gear before the link it drives (Gauss-Seidel) hands the link
 * this step's torque, and one that steps every component first and then
 * transfers (Jacobi) hands it the previous step's.
 */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "model.h"

/* Value references, kept in sync with plant_fmu/variables.py. */
enum { VR_TIME = 0, VR_TAU_IN = 1, VR_TAU_OUT = 2, VR_RATIO = 3, VR_EFFICIENCY = 4, N_VR = 5 };

const char MODEL_TOKEN[] = "{3d7a51c2-8e44-4f0b-a2c6-gearmotor0001}";

struct Model {
    double r[N_VR];
};

size_t model_size(void) { return sizeof(Model); }

void model_defaults(Model *m) {
    memset(m, 0, sizeof(*m));
    m->r[VR_RATIO] = 1.0;
    m->r[VR_EFFICIENCY] = 1.0;
}

VarType model_var_type(unsigned vr, size_t *n, SetKind *kind) {
    if (vr >= N_VR) return VT_NONE;
    *n = 1;
    if (vr == VR_TAU_IN) *kind = SET_INPUT;
    else if (vr >= VR_RATIO) *kind = SET_PARAMETER;
    else *kind = SET_NEVER;
    return VT_FLOAT64;
}

double *model_float64(Model *m, unsigned vr) { return vr < N_VR ? &m->r[vr] : NULL; }

int64_t *model_int(Model *m, unsigned vr) { (void)m; (void)vr; return NULL; }

static void update(double *r) { r[VR_TAU_OUT] = r[VR_RATIO] * r[VR_EFFICIENCY] * r[VR_TAU_IN]; }

int model_initialize(Model *m, double start_time, char *msg) {
    double *r = m->r;
    if (!isfinite(r[VR_RATIO]) || r[VR_RATIO] == 0.0) {
        snprintf(msg, MODEL_MSG_LEN, "parameter ratio must be finite and non-zero, got %g",
                 r[VR_RATIO]);
        return M_ERROR;
    }
    if (!(r[VR_EFFICIENCY] > 0.0 && r[VR_EFFICIENCY] <= 1.0)) {
        snprintf(msg, MODEL_MSG_LEN, "parameter efficiency must be in (0, 1], got %g",
                 r[VR_EFFICIENCY]);
        return M_ERROR;
    }
    r[VR_TIME] = start_time;
    update(r);
    return M_OK;
}

int model_do_step(Model *m, double t, double h, char *msg) {
    double *r = m->r;
    if (!(h > 0.0) || !isfinite(h)) {
        snprintf(msg, MODEL_MSG_LEN, "communication step size must be finite and > 0, got %g", h);
        return M_ERROR;
    }
    if (!isfinite(r[VR_TAU_IN])) {
        snprintf(msg, MODEL_MSG_LEN, "input tau_in is not finite (%g) at t=%.17g", r[VR_TAU_IN], t);
        return M_ERROR;
    }
    update(r);
    r[VR_TIME] = t + h;
    return M_OK;
}

/* Co-simulation only: no continuous states. */
size_t model_n_states(void) { return 0; }
void model_get_states(const Model *m, double *x) { (void)m; (void)x; }
void model_set_states(Model *m, const double *x) { (void)m; (void)x; }
void model_set_time(Model *m, double t) { m->r[VR_TIME] = t; }
void model_derivatives(Model *m, double *dx) { (void)m; (void)dx; }
