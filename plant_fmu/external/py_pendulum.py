"""The pendulum as another tool exports it: pythonfmu (FMI 2.0 co-simulation), in degrees.

Not part of the project's own FMUs: built by pythonfmu's own builder
(plant_fmu.external.build), to show an FMU from an independent generator
swapped in as a plant.  Its angle and rate are in degrees (a scenario maps
them with scale = pi/180), and it has Integer, Boolean and String parameters.
"""

import math

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability
from pythonfmu.variables import Boolean, Integer, Real, String

DEG = math.pi / 180.0


class PyPendulum(Fmi2Slave):
    author = "cosim"
    description = "J*q'' + damping*q' + m*g*l*sin(q) = tau, q reported in degrees (pythonfmu)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.tau = 0.0
        self.phi = 0.0  # [deg]
        self.omega = 0.0  # [deg/s]
        self.J = 1.0
        self.damping = 0.5
        self.m = 1.0
        self.l = 1.0
        self.g = 9.81
        self.phi_start = 0.0  # [deg]
        self.substeps = 10
        self.gravity = True
        self.integrator = "rk4"
        self._q = 0.0  # [rad]
        self._qd = 0.0  # [rad/s]
        self.register_variable(Real("tau", causality=Fmi2Causality.input, start=0.0))
        for name in ("phi", "omega"):
            self.register_variable(Real(name, causality=Fmi2Causality.output))
        for name in ("J", "damping", "m", "l", "g", "phi_start"):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.fixed))
        self.register_variable(Integer("substeps", causality=Fmi2Causality.parameter,
                                       variability=Fmi2Variability.fixed))
        self.register_variable(Boolean("gravity", causality=Fmi2Causality.parameter,
                                       variability=Fmi2Variability.fixed))
        self.register_variable(String("integrator", causality=Fmi2Causality.parameter,
                                      variability=Fmi2Variability.fixed))

    def exit_initialization_mode(self):
        self._q, self._qd = self.phi_start * DEG, 0.0
        self._report()

    def _accel(self, q, qd):
        gravity = self.m * self.g * self.l * math.sin(q) if self.gravity else 0.0
        return (self.tau - self.damping * qd - gravity) / self.J

    def _report(self):
        self.phi, self.omega = self._q / DEG, self._qd / DEG

    def do_step(self, current_time, step_size):
        hs = step_size / self.substeps
        q, qd = self._q, self._qd
        for _ in range(self.substeps):
            if self.integrator == "euler":
                q, qd = q + hs * qd, qd + hs * self._accel(q, qd)
                continue
            k1q, k1v = qd, self._accel(q, qd)
            k2q, k2v = qd + 0.5 * hs * k1v, self._accel(q + 0.5 * hs * k1q, qd + 0.5 * hs * k1v)
            k3q, k3v = qd + 0.5 * hs * k2v, self._accel(q + 0.5 * hs * k2q, qd + 0.5 * hs * k2v)
            k4q, k4v = qd + hs * k3v, self._accel(q + hs * k3q, qd + hs * k3v)
            q += hs / 6.0 * (k1q + 2 * k2q + 2 * k3q + k4q)
            qd += hs / 6.0 * (k1v + 2 * k2v + 2 * k3v + k4v)
        self._q, self._qd = q, qd
        self._report()
        return True
