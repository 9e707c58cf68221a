"""A plant that SIGKILLs its own process at its first step when ``die`` is 1: an FMU that crashes
the process it runs in (tests/system/test_sweep_bounds.py builds it with pythonfmu)."""

import os
import signal

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability
from pythonfmu.variables import Real


class KillerArm(Fmi2Slave):
    description = "q'' = tau; SIGKILLs its own process at its first step when die = 1"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.tau = 0.0
        self.q = 0.0
        self.qd = 0.0
        self.die = 0.0
        self.register_variable(Real("tau", causality=Fmi2Causality.input, start=0.0))
        self.register_variable(Real("q", causality=Fmi2Causality.output))
        self.register_variable(Real("qd", causality=Fmi2Causality.output))
        self.register_variable(Real("die", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.tunable, start=0.0))

    def do_step(self, current_time, step_size):
        if self.die == 1.0:
            os.kill(os.getpid(), signal.SIGKILL)
        self.qd += self.tau * step_size
        self.q += self.qd * step_size
        return True
