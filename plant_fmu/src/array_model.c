/*
 * Test model for the adapter's FMI 3.0 features (arrays, structural
 * parameters, non-real variables): a double integrator
 *
 *     mass y1'' = gain[1] tau[1] + gain[2] tau[2],   y = (position, velocity)
 *
 * integrated with n RK4 substeps per communication step, where n is a
 * structural parameter (settable in Configuration Mode only).  RK4 is exact
 * for this linear, polynomial-in-time solution, so tests can compare against
 * the closed form.  h_internal reports the substep actually used, so a test
 * can see that n was applied; count (Int32) gives the tests a non-real output.
 */
#include <math.h>
#include <string.h>
#include <stdio.h>

#include "model.h"

enum { VR_TIME = 0, VR_TAU = 1, VR_Y = 2, VR_H_INTERNAL = 3, VR_N = 4, VR_COUNT = 5, VR_MASS = 6,
       VR_GAIN = 7 };

const char MODEL_TOKEN[] = "{9c4b2f61-0d7e-4e2a-b8a1-arraytest0001}";

struct Model {
    double time;
    double tau[2];
    double y[2];
    double h_internal;
    double mass;
    double gain[2]; /* an array parameter */
    int64_t n;
    int64_t count;
};

size_t model_size(void) { return sizeof(Model); }

void model_defaults(Model *m) {
    memset(m, 0, sizeof(*m));
    m->n = 1;
    m->mass = 1.0;
    m->gain[0] = m->gain[1] = 1.0;
}

VarType model_var_type(unsigned vr, size_t *n, SetKind *kind) {
    *n = 1;
    *kind = SET_NEVER;
    switch (vr) {
    case VR_TIME: return VT_FLOAT64;
    case VR_TAU: *n = 2; *kind = SET_INPUT; return VT_FLOAT64;
    case VR_Y: *n = 2; return VT_FLOAT64;
    case VR_H_INTERNAL: return VT_FLOAT64;
    case VR_MASS: *kind = SET_PARAMETER; return VT_FLOAT64;
    case VR_GAIN: *n = 2; *kind = SET_PARAMETER; return VT_FLOAT64;
    case VR_N: *kind = SET_STRUCTURAL; return VT_UINT64;
    case VR_COUNT: return VT_INT32;
    default: return VT_NONE;
    }
}

double *model_float64(Model *m, unsigned vr) {
    switch (vr) {
    case VR_TIME: return &m->time;
    case VR_TAU: return m->tau;
    case VR_Y: return m->y;
    case VR_H_INTERNAL: return &m->h_internal;
    case VR_MASS: return &m->mass;
    case VR_GAIN: return m->gain;
    default: return NULL;
    }
}

int64_t *model_int(Model *m, unsigned vr) {
    switch (vr) {
    case VR_N: return &m->n;
    case VR_COUNT: return &m->count;
    default: return NULL;
    }
}

int model_initialize(Model *m, double start_time, char *msg) {
    if (m->n < 1 || m->n > 1000000) {
        snprintf(msg, MODEL_MSG_LEN, "structural parameter n must be in [1, 1e6], got %lld",
                 (long long)m->n);
        return M_ERROR;
    }
    if (!(m->mass > 0.0)) {
        snprintf(msg, MODEL_MSG_LEN, "parameter mass must be > 0, got %g", m->mass);
        return M_ERROR;
    }
    m->time = start_time;
    m->y[0] = m->y[1] = 0.0;
    m->count = 0;
    return M_OK;
}

int model_do_step(Model *m, double t, double h, char *msg) {
    if (!(h > 0.0)) {
        snprintf(msg, MODEL_MSG_LEN, "communication step size must be > 0, got %g", h);
        return M_ERROR;
    }
    const double a = (m->gain[0] * m->tau[0] + m->gain[1] * m->tau[1]) / m->mass;
    const double hs = h / (double)m->n;
    double p = m->y[0], v = m->y[1];
    for (int64_t i = 0; i < m->n; i++) {
        /* RK4 on p' = v, v' = a with constant a. */
        const double k1p = v, k2p = v + 0.5 * hs * a, k3p = k2p, k4p = v + hs * a;
        p += hs / 6.0 * (k1p + 2.0 * k2p + 2.0 * k3p + k4p);
        v += hs * a;
    }
    m->y[0] = p;
    m->y[1] = v;
    m->h_internal = hs;
    m->count += 1;
    m->time = t + h;
    return M_OK;
}

/* Co-simulation only. */
size_t model_n_states(void) { return 0; }
void model_get_states(const Model *m, double *x) { (void)m; (void)x; }
void model_set_states(Model *m, const double *x) { (void)m; (void)x; }
void model_set_time(Model *m, double t) { m->time = t; }
void model_derivatives(Model *m, double *dx) { (void)m; (void)dx; }
