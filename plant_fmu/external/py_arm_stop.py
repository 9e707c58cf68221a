"""The arm against an end stop, as model exchange from another tool: pythonfmu3 (FMI 3.0).

J q'' + damping q' + m g l sin(q) = u while q < q_max; at q = q_max (a state
event: the indicator q_max - q crosses zero) the link bounces,
qd -> -restitution * qd.  The importer must find the crossing, enter event
mode, take the new continuous states and restart its solver: what FMI
requires of model exchange.  Built by pythonfmu3's own builder.
"""

import math

from pythonfmu3 import (
    Float64,
    Fmi3Causality,
    Fmi3Initial,
    Fmi3SlaveBase,
    Fmi3Variability,
    ModelExchange,
)
from pythonfmu3.modelexchange import Fmi3UpdateDiscreteStatesResult


class PyArmStop(Fmi3SlaveBase, ModelExchange):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.author = "cosim"
        self.description = "Pendulum arm with an end stop at q_max (model exchange, pythonfmu3)"
        self.time = 0.0
        self.u = 0.0
        self.q = 0.0
        self.qd = 0.0
        self.der_qd = 0.0
        self.gap = 1.0
        self.J = 1.0
        self.damping = 0.5
        self.m = 1.0
        self.l = 1.0
        self.g = 9.81
        self.q_max = 1.0
        self.restitution = 0.5
        self.bounces = 0.0
        continuous = Fmi3Variability.continuous
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=continuous))  # vr 0
        self.register_variable(Float64("u", causality=Fmi3Causality.input, start=0.0,
                                       variability=continuous))  # vr 1
        self.register_variable(Float64("q", causality=Fmi3Causality.output, start=0.0,
                                       variability=continuous, initial=Fmi3Initial.exact))  # 2
        self.register_variable(Float64("qd", causality=Fmi3Causality.output, start=0.0,
                                       variability=continuous, initial=Fmi3Initial.exact,
                                       derivative=2))  # vr 3 = der(q)
        self.register_variable(Float64("der_qd", causality=Fmi3Causality.local,
                                       variability=continuous, derivative=3))  # vr 4
        self.register_variable(Float64("gap", causality=Fmi3Causality.local,
                                       variability=continuous), has_event_indicator=True)
        for name in ("J", "damping", "m", "l", "g", "q_max", "restitution"):
            self.register_variable(Float64(name, causality=Fmi3Causality.parameter,
                                           variability=Fmi3Variability.fixed))
        self.register_variable(Float64("bounces", causality=Fmi3Causality.output,
                                       variability=Fmi3Variability.discrete,
                                       initial=Fmi3Initial.exact, start=0.0))

    def get_continuous_state_derivatives(self):
        self.der_qd = (self.u - self.damping * self.qd
                       - self.m * self.g * self.l * math.sin(self.q)) / self.J
        return [self.qd, self.der_qd]

    def get_event_indicators(self):
        self.gap = self.q_max - self.q
        return [self.gap]

    def update_discrete_states(self):
        if self.q >= self.q_max - 1e-12 and self.qd > 0.0:
            self.qd = -self.restitution * self.qd
            self.bounces += 1.0
            return Fmi3UpdateDiscreteStatesResult(valuesOfContinuousStatesChanged=True)
        return Fmi3UpdateDiscreteStatesResult()
