"""ren-beard's law (docs/PROTOCOL.md §C3, RB1) as a controller FMU exported by pythonfmu3 (FMI 3.0).

The same law as PyRenBeard.py from the other generator: inputs e1, e2 and the own state,
output the torque.
"""

from pythonfmu3 import Float64, Fmi3Causality, Fmi3Slave, Fmi3Variability


class PyRenBeard3(Fmi3Slave):
    author = "cosim tests"
    description = "u = k (e1 + gamma e2), second-order consensus in PD form"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.time = 0.0
        self.e1 = 0.0
        self.e2 = 0.0
        self.q = 0.0
        self.qd = 0.0
        self.u = 0.0
        self.k = 1000.0
        self.gamma = 0.1
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous))
        for name in ("e1", "e2", "q", "qd"):
            self.register_variable(Float64(name, causality=Fmi3Causality.input, start=0.0))
        self.register_variable(Float64("u", causality=Fmi3Causality.output))
        for name in ("k", "gamma"):
            self.register_variable(Float64(name, causality=Fmi3Causality.parameter,
                                           variability=Fmi3Variability.fixed))

    def do_step(self, current_time, step_size):
        self.u = self.k * (self.e1 + self.gamma * self.e2)
        return True
