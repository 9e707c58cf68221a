"""ren-beard's law (docs/PROTOCOL.md §C3, RB1) as a controller FMU exported by pythonfmu (FMI 2.0).

Built by tests/system/test_fmu_controller.py with pythonfmu's own builder, to show a
controller from another tool driving the followers. Its inputs are the agent's local
errors and own state; its output is the torque, computed when it steps.
"""

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability
from pythonfmu.variables import Real


class PyRenBeard(Fmi2Slave):
    author = "cosim tests"
    description = "u = k (e1 + gamma e2), second-order consensus in PD form"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.e1 = 0.0
        self.e2 = 0.0
        self.q = 0.0
        self.qd = 0.0
        self.u = 0.0
        self.k = 1000.0
        self.gamma = 0.1
        for name in ("e1", "e2", "q", "qd"):
            self.register_variable(Real(name, causality=Fmi2Causality.input, start=0.0))
        self.register_variable(Real("u", causality=Fmi2Causality.output))
        for name in ("k", "gamma"):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.fixed))

    def do_step(self, current_time, step_size):
        self.u = self.k * (self.e1 + self.gamma * self.e2)
        return True
