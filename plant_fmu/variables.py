"""Variable tables of the FMUs built from plant_fmu/src.

Value references and instantiation tokens must match the C sources
(``arm.c``, ``array_model.c``); the tests catch a mismatch because the FMUs
then fail to instantiate or return wrong values.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace


@dataclass(frozen=True)
class Variable:
    name: str
    vr: int
    causality: str  # independent, input, output, parameter, structuralParameter
    variability: str
    description: str
    unit: str | None = None
    start: str | None = None
    initial: str | None = None
    type: str = "Float64"  # FMI 3 type name; FMI 2 maps Float64 -> Real, Int32 -> Integer
    shape: tuple[int, ...] = ()  # FMI 3 array dimensions, () for scalars
    fmi2: bool = True  # FMI 2 has no independent variable element or arrays
    derivative_of: str | None = None  # model exchange: the state this is the derivative of
    # outputs: the inputs this output depends on directly (ModelStructure's dependencies);
    # None leaves them undeclared, which FMI reads as "depends on every known"
    depends_on: tuple[str, ...] | None = None


@dataclass(frozen=True)
class ModelSpec:
    name: str  # modelName and modelIdentifier
    token: str  # GUID (FMI 2) / instantiationToken (FMI 3), equals MODEL_TOKEN in C
    description: str
    main_source: str  # the model's translation unit in plant_fmu/src
    variables: tuple[Variable, ...]
    fmi_versions: tuple[int, ...] = (2, 3)
    stop_time: float = 5.0
    step_size: float = 1e-3
    extra_sources: tuple[str, ...] = field(default=())  # files #included by main_source
    model_exchange: bool = False  # a ModelExchange interface only, instead of CoSimulation


def _param(name: str, vr: int, start: float, unit: str | None, description: str) -> Variable:
    return Variable(name, vr, "parameter", "fixed", description, unit, repr(float(start)),
                    "exact")


_TIME = Variable("time", 0, "independent", "continuous", "Simulation time", "s", fmi2=False)

_ARM_COMMON: tuple[Variable, ...] = (
    _TIME,
    Variable("u", 1, "input", "continuous", "Motor torque applied to the link", "N.m", "0.0"),
    Variable("q", 2, "output", "continuous", "Link angle from the downward vertical", "rad",
             initial="calculated"),
    Variable("qd", 3, "output", "continuous", "Link angular velocity", "rad/s",
             initial="calculated"),
    Variable("f", 4, "output", "continuous",
             "Torque-equivalent nonlinearity: J*der(qd) = u + f", "N.m", initial="calculated"),
    _param("J", 5, 1.0, "kg.m2", "Moment of inertia about the joint (must be > 0)"),
    _param("damping", 6, 0.5, "N.m.s/rad", "Viscous friction coefficient"),
    _param("m", 7, 1.0, "kg", "Link mass"),
    _param("l", 8, 1.0, "m", "Distance from joint to centre of mass"),
    _param("g", 9, 9.81, "m/s2", "Gravitational acceleration"),
    _param("q_start", 10, 0.0, "rad", "Initial angle"),
    _param("qd_start", 11, 0.0, "rad/s", "Initial angular velocity"),
)

# In co-simulation no output of the arm follows its input within a step (they are states and
# a function of them): declared, so that an SSP system may close a loop through the arm.
_CS_ARM = tuple(replace(v, depends_on=()) if v.causality == "output" else v for v in _ARM_COMMON)

PENDULUM = ModelSpec(
    name="Pendulum",
    token="{1f0c9d2a-3b8e-4c61-8d4f-pendulumarm01}",
    description="Single-link robot arm: J*q'' + damping*q' + m*g*l*sin(q) = u",
    main_source="arm.c",
    variables=_CS_ARM,
)

FRICTION_PENDULUM = ModelSpec(
    name="FrictionPendulum",
    token="{5b0e6c1e-7f39-4a59-9a53-frictionarm01}",
    description=(
        "Single-link robot arm with viscous + Coulomb + Stribeck friction: J*q'' + "
        "damping*q' + (coulomb + stribeck*exp(-(q'/v_stribeck)^2))*tanh(q'/v_smooth) "
        "+ m*g*l*sin(q) = u"
    ),
    main_source="friction_arm.c",
    extra_sources=("arm.c",),
    variables=_CS_ARM + (
        _param("coulomb", 12, 0.3, "N.m", "Coulomb friction torque"),
        _param("stribeck", 13, 0.2, "N.m", "Static friction in excess of Coulomb friction"),
        _param("v_stribeck", 14, 0.1, "rad/s", "Stribeck velocity (must be > 0)"),
        _param("v_smooth", 15, 0.01, "rad/s",
               "tanh regularisation velocity replacing sign(q') (must be > 0)"),
    ),
)

# The pendulum of arm.c, the same binary, exported as model exchange only: fmpy's
# solvers integrate q' = qd, qd' = der(qd) instead of the FMU's own RK4.
PENDULUM_ME = ModelSpec(
    name="PendulumME",
    token=PENDULUM.token,
    description=PENDULUM.description + " (model exchange)",
    main_source="arm.c",
    model_exchange=True,
    variables=tuple(replace(v, derivative_of="q") if v.name == "qd" else v
                    for v in _ARM_COMMON) + (
        Variable("der(qd)", 16, "local", "continuous", "Angular acceleration", "rad/s2",
                 initial="calculated", derivative_of="qd"),
    ),
)

ARRAY_TEST = ModelSpec(
    name="ArrayTest",
    token="{9c4b2f61-0d7e-4e2a-b8a1-arraytest0001}",
    description="Double integrator mass*y1'' = gain[1]*tau[1] + gain[2]*tau[2] with array "
                "variables (test FMU)",
    main_source="array_model.c",
    fmi_versions=(3,),
    stop_time=1.0,
    variables=(
        _TIME,
        Variable("tau", 1, "input", "continuous", "Two actuator forces", "N", "0.0 0.0",
                 shape=(2,)),
        Variable("y", 2, "output", "continuous", "Position and velocity", initial="calculated",
                 shape=(2,)),
        Variable("h_internal", 3, "output", "discrete", "Internal substep of the last step",
                 "s", initial="calculated"),
        Variable("n", 4, "structuralParameter", "fixed", "RK4 substeps per communication step",
                 start="1", initial="exact", type="UInt64"),
        Variable("count", 5, "output", "discrete", "Number of communication steps taken",
                 initial="calculated", type="Int32"),
        _param("mass", 6, 1.0, "kg", "Moved mass (must be > 0)"),
        Variable("gain", 7, "parameter", "fixed", "Gain of each actuator force", None, "1.0 1.0",
                 "exact", shape=(2,)),
    ),
)

# A motor's gearbox, a component of the two-FMU arm of an SSP plant (scenarios/geared.toml):
# no state, its output follows its input within the step (declared as direct feedthrough).
GEAR = ModelSpec(
    name="Gear",
    token="{3d7a51c2-8e44-4f0b-a2c6-gearmotor0001}",
    description="Gearbox of a motor: tau_out = ratio*efficiency*tau_in (no state)",
    main_source="gear.c",
    variables=(
        _TIME,
        Variable("tau_in", 1, "input", "continuous", "Motor-side torque", "N.m", "0.0"),
        Variable("tau_out", 2, "output", "continuous", "Load-side torque", "N.m",
                 initial="calculated", depends_on=("tau_in",)),
        _param("ratio", 3, 1.0, None, "Gear ratio, load torque over motor torque (non-zero)"),
        _param("efficiency", 4, 1.0, None, "Efficiency of the gear, in (0, 1]"),
    ),
)

ALL_PLANTS: tuple[ModelSpec, ...] = (PENDULUM, FRICTION_PENDULUM, PENDULUM_ME)
# FMUs that are parts of a plant, not plants of their own (no torque/position/velocity)
SYSTEM_PARTS: tuple[ModelSpec, ...] = (GEAR,)

# SI base-unit exponents for UnitDefinitions.
UNITS: dict[str, dict[str, int]] = {
    "s": {"s": 1},
    "rad": {"rad": 1},
    "rad/s": {"rad": 1, "s": -1},
    "rad/s2": {"rad": 1, "s": -2},
    "N": {"kg": 1, "m": 1, "s": -2},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1},
    "kg.m2": {"kg": 1, "m": 2},
    "kg": {"kg": 1},
    "m": {"m": 1},
    "m/s2": {"m": 1, "s": -2},
}
