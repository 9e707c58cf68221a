"""A linear state-space plant as another tool exports it: pythonfmu3 (FMI 3.0 co-simulation).

x' = A x + B u, y = C x, with A (2 x 2), B (2) and C (2 x 2) FMI 3.0 array
parameters: the model is set entirely by the scenario.  Built by pythonfmu3's
own builder (plant_fmu.external.build).  Integrated exactly over each step
for a held u: x(t + h) = e^{Ah} x + A^-1 (e^{Ah} - I) B u, through the
augmented matrix exponential.
"""

import numpy as np
from pythonfmu3 import Dimension, Float64, Fmi3Causality, Fmi3Slave, Fmi3Variability
from scipy.linalg import expm


class PyStateSpace(Fmi3Slave):
    author = "cosim"
    description = "x' = A x + B u, y = C x with array parameters A, B, C (pythonfmu3)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.time = 0.0
        self.u = 0.0
        self.y = np.zeros(2)
        self.A = np.array([0.0, 1.0, -1.0, -0.5])  # row-major 2 x 2
        self.B = np.array([0.0, 1.0])
        self.C = np.array([1.0, 0.0, 0.0, 1.0])
        self.x0 = np.zeros(2)
        self._x = np.zeros(2)
        self._cache = None
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous))
        self.register_variable(Float64("u", causality=Fmi3Causality.input, start=0.0,
                                       variability=Fmi3Variability.continuous))
        self.register_variable(Float64("y", causality=Fmi3Causality.output,
                                       variability=Fmi3Variability.continuous,
                                       dimensions=[Dimension(start="2")]))
        for name, n in (("A", 4), ("B", 2), ("C", 4), ("x0", 2)):
            shape = [Dimension(start="2"), Dimension(start="2")] if n == 4 else \
                [Dimension(start="2")]
            # Own setter: pythonfmu3 0.3.4's default one calls np.reshape(newshape=...),
            # which numpy 2.4 no longer has. The values arrive flat, row-major.
            self.register_variable(Float64(name, causality=Fmi3Causality.parameter,
                                           variability=Fmi3Variability.fixed, dimensions=shape,
                                           setter=self._setter(name)))

    def _setter(self, name):
        def store(values):
            setattr(self, name, np.asarray(values, dtype=float).ravel())
            self._cache = None
        return store

    def exit_initialization_mode(self):
        self._x = np.array(self.x0, dtype=float)
        self.y = np.asarray(self.C, dtype=float).reshape(2, 2) @ self._x

    def _discrete(self, h):
        if self._cache is None or self._cache[0] != h:
            m = np.zeros((3, 3))
            m[:2, :2] = np.asarray(self.A, dtype=float).reshape(2, 2)
            m[:2, 2] = np.asarray(self.B, dtype=float)
            e = expm(m * h)
            self._cache = (h, e[:2, :2], e[:2, 2])
        return self._cache[1], self._cache[2]

    def do_step(self, current_time, step_size):
        ad, bd = self._discrete(step_size)
        self._x = ad @ self._x + bd * float(self.u)
        self.y = np.asarray(self.C, dtype=float).reshape(2, 2) @ self._x
        self.time = current_time + step_size
        return True
