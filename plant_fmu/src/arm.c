/*
 * Single-link robot arm driven by a motor:
 *
 *     J q'' + friction(q') + m g l sin(q) = u
 *
 * Compiled twice per FMI version:
 *   - default:           friction(q') = damping q'                 (Pendulum)
 *   - -DARM_FRICTION:    viscous + Coulomb + Stribeck, smoothed    (FrictionPendulum)
 *
 * Output f is the torque-equivalent nonlinearity, f = -friction(q') - m g l sin(q),
 * so that J q'' = u + f.
 *
 * Integration: classical fixed-step RK4.  Each communication step h is split
 * into N = ceil(h / H_MAX) equal substeps.  RK4 rather than an adaptive scheme
 * because the result then depends only on (state, u, h) - bit-identical for
 * equal inputs, independent of wall clock or of step history - and with
 * H_MAX = 1e-4 s the local error ~ (omega H_MAX)^5 is far below 1e-8 relative
 * for these dynamics (omega ~ 3 rad/s; the tanh friction slope is at most
 * ~(coulomb+stribeck)/v_smooth/J = 50 1/s, giving |lambda H_MAX| = 5e-3).
 */
#include <math.h>
#include <string.h>
#include <stdio.h>

#include "model.h"

#define H_MAX 1.0e-4

/* Value references, kept in sync with plant_fmu/variables.py. */
enum {
    VR_TIME = 0,
    VR_U = 1,
    VR_Q = 2,
    VR_QD = 3,
    VR_F = 4,
    VR_J = 5,
    VR_DAMPING = 6,
    VR_M = 7,
    VR_L = 8,
    VR_G = 9,
    VR_Q_START = 10,
    VR_QD_START = 11,
    VR_COULOMB = 12,
    VR_STRIBECK = 13,
    VR_V_STRIBECK = 14,
    VR_V_SMOOTH = 15,
#ifdef ARM_FRICTION
    N_VR = 16,
#else
    N_VR = 12,
#endif
    VR_DER_QD = 16, /* der(qd), the second state derivative (model exchange) */
    N_STORAGE = 17
};

#ifdef ARM_FRICTION
const char MODEL_TOKEN[] = "{5b0e6c1e-7f39-4a59-9a53-frictionarm01}";
#else
const char MODEL_TOKEN[] = "{1f0c9d2a-3b8e-4c61-8d4f-pendulumarm01}";
#endif

/* All variables live in one array indexed by value reference. */
struct Model {
    double r[N_STORAGE];
};

size_t model_size(void) { return sizeof(Model); }

void model_defaults(Model *m) {
    memset(m, 0, sizeof(*m));
    m->r[VR_J] = 1.0;
    m->r[VR_DAMPING] = 0.5;
    m->r[VR_M] = 1.0;
    m->r[VR_L] = 1.0;
    m->r[VR_G] = 9.81;
#ifdef ARM_FRICTION
    m->r[VR_COULOMB] = 0.3;
    m->r[VR_STRIBECK] = 0.2;
    m->r[VR_V_STRIBECK] = 0.1;
    m->r[VR_V_SMOOTH] = 0.01;
#endif
}

static int known(unsigned vr) { return vr < N_VR || vr == VR_DER_QD; }

VarType model_var_type(unsigned vr, size_t *n, SetKind *kind) {
    if (!known(vr)) return VT_NONE;
    *n = 1;
    if (vr == VR_U) *kind = SET_INPUT;
    else if (vr >= VR_J && vr < N_VR) *kind = SET_PARAMETER;
    else *kind = SET_NEVER;
    return VT_FLOAT64;
}

double *model_float64(Model *m, unsigned vr) { return known(vr) ? &m->r[vr] : NULL; }

int64_t *model_int(Model *m, unsigned vr) { (void)m; (void)vr; return NULL; }

/* Torque-equivalent nonlinearity f(q, q'); J q'' = u + f. */
static double nonlinearity(const double *r, double q, double qd) {
    double friction = r[VR_DAMPING] * qd;
#ifdef ARM_FRICTION
    /* Stribeck curve times tanh instead of sign(q'): smooth, so RK4 keeps its order. */
    double s = qd / r[VR_V_STRIBECK];
    friction += (r[VR_COULOMB] + r[VR_STRIBECK] * exp(-s * s)) * tanh(qd / r[VR_V_SMOOTH]);
#endif
    return -friction - r[VR_M] * r[VR_G] * r[VR_L] * sin(q);
}

int model_initialize(Model *m, double start_time, char *msg) {
    double *r = m->r;
    if (!(r[VR_J] > 0.0)) {
        snprintf(msg, MODEL_MSG_LEN, "parameter J must be > 0, got %g", r[VR_J]);
        return M_ERROR;
    }
#ifdef ARM_FRICTION
    if (!(r[VR_V_STRIBECK] > 0.0) || !(r[VR_V_SMOOTH] > 0.0)) {
        snprintf(msg, MODEL_MSG_LEN, "parameters v_stribeck and v_smooth must be > 0");
        return M_ERROR;
    }
#endif
    r[VR_TIME] = start_time;
    r[VR_Q] = r[VR_Q_START];
    r[VR_QD] = r[VR_QD_START];
    r[VR_F] = nonlinearity(r, r[VR_Q], r[VR_QD]);
    return M_OK;
}

int model_do_step(Model *m, double t, double h, char *msg) {
    double *r = m->r;
    const double u = r[VR_U];
    const double inv_j = 1.0 / r[VR_J];
    if (!(h > 0.0) || !isfinite(h)) {
        snprintf(msg, MODEL_MSG_LEN, "communication step size must be finite and > 0, got %g", h);
        return M_ERROR;
    }
    if (!isfinite(u)) {
        snprintf(msg, MODEL_MSG_LEN, "input u is not finite (%g) at t=%.17g", u, t);
        return M_ERROR;
    }
    const double steps = ceil(h / H_MAX);
    const long n = (long)steps;
    const double hs = h / steps;
    double q = r[VR_Q], qd = r[VR_QD];
    for (long i = 0; i < n; i++) {
        const double k1q = qd;
        const double k1v = (u + nonlinearity(r, q, qd)) * inv_j;
        const double q2 = q + 0.5 * hs * k1q, v2 = qd + 0.5 * hs * k1v;
        const double k2q = v2;
        const double k2v = (u + nonlinearity(r, q2, v2)) * inv_j;
        const double q3 = q + 0.5 * hs * k2q, v3 = qd + 0.5 * hs * k2v;
        const double k3q = v3;
        const double k3v = (u + nonlinearity(r, q3, v3)) * inv_j;
        const double q4 = q + hs * k3q, v4 = qd + hs * k3v;
        const double k4q = v4;
        const double k4v = (u + nonlinearity(r, q4, v4)) * inv_j;
        q += hs / 6.0 * (k1q + 2.0 * k2q + 2.0 * k3q + k4q);
        qd += hs / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v);
    }
    r[VR_Q] = q;
    r[VR_QD] = qd;
    r[VR_F] = nonlinearity(r, q, qd);
    r[VR_TIME] = t + h;
    return M_OK;
}

/* ------------------------------------------------------------ model exchange */

size_t model_n_states(void) { return 2; }

void model_get_states(const Model *m, double *x) {
    x[0] = m->r[VR_Q];
    x[1] = m->r[VR_QD];
}

void model_set_states(Model *m, const double *x) {
    double *r = m->r;
    r[VR_Q] = x[0];
    r[VR_QD] = x[1];
    r[VR_F] = nonlinearity(r, x[0], x[1]);
}

void model_set_time(Model *m, double t) { m->r[VR_TIME] = t; }

/* q' = qd, J qd' = u + f(q, qd): the right-hand side RK4 integrates in model_do_step. */
void model_derivatives(Model *m, double *dx) {
    double *r = m->r;
    dx[0] = r[VR_QD];
    dx[1] = (r[VR_U] + nonlinearity(r, r[VR_Q], r[VR_QD])) * (1.0 / r[VR_J]);
    r[VR_DER_QD] = dx[1];
}
