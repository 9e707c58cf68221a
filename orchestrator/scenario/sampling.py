"""The sampling-period check and the "sampled" gains of a scenario (docs/PROTOCOL.md §7).

The maths is agents/sampling.py; this module measures each plant's (Φ_i, Γ_i)
by stepping its real FMU over one period h from its initial state (S2), and
turns ρ into the one line `cosim validate`, `run`, `reference` and `sweep` print
or refuse with.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from agents import usercode
from agents.protocol import basis_phi, make_basis
from agents.sampling import (
    LoopGains,
    NetworkModel,
    NotIdentifiable,
    SampledPlant,
    loop_radius,
    phi_norm2,
    plant_from_impulse_response,
    sampled_gains,
    stable_interval,
    starts_at_zero,
)
from orchestrator.errors import ScenarioError
from orchestrator.scenario.model import PlantConfig, Scenario

if TYPE_CHECKING:
    from plant_fmu.adapter import PlantFMU

# "sampled" gains (S7): c is half the largest stable c (a gain margin of 2, 6 dB), and the
# sliding surface's pole λ at most a tenth of the sampling rate 1/h
SAMPLED_GAIN_MARGIN = 2.0
SAMPLED_LAMBDA_FRACTION = 0.1
# the impulse of (S2) is scaled so that the state moves about this much [SI]: far above
# rounding, far below where the plant's nonlinearity shows (central differences cancel its
# second order)
IMPULSE_STATE_SIZE = 1e-6


# The protocols whose sampled loop (S4)-(S5) is: das-lewis, and das-lewis-age, which is the same
# law on lossless, undelayed links (docs/PROTOCOL.md §C2), the links the check assumes.
MODELLED_PROTOCOLS = frozenset({"das-lewis", "das-lewis-age"})
# The check finds ρ of a 3N×3N matrix some 300 times (the stable ranges of c and Π, bisected):
# O(N³) each, seconds at 64 followers, minutes at 300. Larger networks run unchecked, said so.
MAX_CHECKED_FOLLOWERS = 64
_NOTED: set[str] = set()  # the unmodelled protocols already said to run unchecked


def _stretch(interval: tuple[float, float]) -> str:
    low, high = interval
    if starts_at_zero(interval):
        return "for every value" if math.isinf(high) else f"up to {high:.4g}"
    return f"from {low:.4g} up" if math.isinf(high) else f"from {low:.4g} to {high:.4g}"


@dataclass(frozen=True)
class SamplingReport:
    """The check's verdict on one scenario at its period."""

    h: float
    lam: float
    c: float
    radius: float
    c_range: tuple[float, float] | None  # stable c at this λ, Π and h; None: no c is stable
    largest_h: float | None = None  # when no c is stable: the largest h for these gains
    adaptation_gain: float = 0.0  # Π in force
    pi_range: tuple[float, float] | None = None  # stable Π at this c, λ and h

    @property
    def stable(self) -> bool:
        return self.radius < 1.0

    @property
    def largest_c(self) -> float | None:
        return None if self.c_range is None else self.c_range[1]

    def line(self) -> str:
        verdict = "stable" if self.stable else "UNSTABLE"
        text = (f"sampled loop at h = {self.h:g} s: spectral radius {self.radius:.6g} ({verdict}; "
                f"c = {self.c:g}, lambda = {self.lam:g}, adaptation_gain = {self.adaptation_gain:g}")
        if self.c_range is None:
            period = ("" if self.largest_h is None
                      else f"; these gains are stable up to h = {self.largest_h:.3g} s")
            return text + f"; no c is stable at this h, lambda and adaptation_gain{period})"
        text += f"; at this h, lambda and adaptation_gain c is stable {_stretch(self.c_range)}"
        if self.adaptation_gain > 0.0:
            pis = ("no adaptation_gain is stable" if self.pi_range is None
                   else f"adaptation_gain is stable {_stretch(self.pi_range)}")
            text += f"; at c = {self.c:g} {pis}"
        return text + ")"


def _impulse_response(plant: PlantFMU, start: object | None, reopen: Callable[[], PlantFMU],
                      h: float, size: float) -> tuple[np.ndarray, PlantFMU]:
    """∂x_{k+1}/∂u_0, k = 0..2, by central differences of two runs of the FMU from its initial
    state: torque ±size over the first period, 0 over the next two (S2). The state is rewound
    with the FMU's own get/set state (``start``), or, for an FMU without it, by a fresh instance."""
    runs = []
    for sign in (1.0, -1.0):
        if start is not None:
            plant.set_state(start)
        elif plant.time != 0.0:
            plant.close()
            plant = reopen()
        runs.append(np.asarray(_steps(plant, (sign * size, 0.0, 0.0), h)))
    return (runs[0] - runs[1]) / (2.0 * size), plant


def _steps(plant: PlantFMU, torques: tuple[float, ...], h: float) -> list[tuple[float, float]]:
    return [(out.q, out.qd) for out in (plant.do_step(u, h) for u in torques)]


def _rewind_point(plant: PlantFMU, h: float) -> object | None:
    """The FMU's initial state, if it can be rewound to it: the same three steps after
    set_state must give the same states bit for bit (some FMUs return a state they cannot
    take back, or take it back only in part). None: open a fresh instance for every run."""
    from plant_fmu.adapter import FMUError

    try:
        start = plant.get_state()
        first = _steps(plant, (1.0, 0.0, 0.0), h)
        plant.set_state(start)
        again = _steps(plant, (1.0, 0.0, 0.0), h)
        plant.set_state(start)
    except FMUError:
        return None
    return start if first == again else None


def _measure(config: PlantConfig, h: float) -> tuple[SampledPlant, tuple[float, float]]:
    """(Φ, Γ) of one plant at h and its initial state (q, qd), from its FMU (S2)."""
    from plant_fmu.plant import Plant, open_plant

    def reopen() -> Plant:
        return open_plant(config.fmu, config.mapping, config.parameters,
                          config.structural_parameters, config.solver, config.algorithm,
                          instance_name="sampling-check")

    plant = reopen()
    try:
        initial = plant.outputs()
        start = _rewind_point(plant, h)
        if start is None:
            plant.close()
            plant = reopen()
        probe, plant = _impulse_response(plant, start, reopen, h, 1.0)
        moved = float(np.max(np.abs(probe)))
        size = IMPULSE_STATE_SIZE / moved if moved > 0 and math.isfinite(moved) else 1.0
        response, plant = _impulse_response(plant, start, reopen, h, size)
    finally:
        plant.close()
    return plant_from_impulse_response(response), (initial.q, initial.qd)


# a sweep's points share their plants: measured once per plant and period in a process
_MEASURED: dict[tuple[str, float], tuple[SampledPlant, tuple[float, float]]] = {}


def measure_plant(config: PlantConfig, h: float) -> tuple[SampledPlant, tuple[float, float]]:
    """Follower's (Φ, Γ) at its initial state over one period h, measured on its FMU (S2), and
    that initial state."""
    key = (repr((str(config.fmu), config.mapping, config.parameters, config.structural_parameters,
                 config.solver)), h)
    if key not in _MEASURED:
        _MEASURED[key] = _measure(config, h)
    return _MEASURED[key]


def network_model(scenario: Scenario, h: float | None = None) -> NetworkModel:
    """The network of (S5) for this scenario at period h (default: its own)."""
    from plant_fmu.adapter import FMUError

    h = scenario.h if h is None else h
    plants = []
    norms = []
    for i in scenario.followers:
        config = scenario.plant(i)
        # the check steps the FMU: timed like the run's doStep (agents/usercode.py)
        usercode.enter(usercode.PLANT, i, usercode.DO_STEP, usercode.SAMPLING)
        try:
            plant, start = measure_plant(config, h)
        except (FMUError, NotIdentifiable) as exc:
            raise ScenarioError(f"{scenario.source}: simulation.sampling_check: plant of follower "
                                f"{i} cannot be linearised at h = {h:g} s: {exc} (set "
                                f"simulation.sampling_check = \"off\" to run unchecked)") from None
        finally:
            usercode.leave()
        basis = make_basis(scenario.control.neurons, scenario.control.slope, scenario.seed, i,
                           scenario.control.input_scale)
        plants.append(plant)
        norms.append(phi_norm2(basis_phi(basis, start)))
    return NetworkModel(adjacency=scenario.graph.A, pinning=np.asarray(scenario.graph.pinning),
                        lyapunov_weights=scenario.lyapunov_weights(), phi_norm2=np.asarray(norms),
                        plants=tuple(plants))


def loop_gains(scenario: Scenario, lam: float, c: float, h: float | None = None) -> LoopGains:
    return LoopGains(c=c, lam=lam, kappa=scenario.control.kappa,
                     adaptation_gain=scenario.control.adaptation_gain, h=scenario.h if h is None else h)


def largest_period(scenario: Scenario, lam: float, c: float) -> float | None:
    """The largest h below the scenario's at which these gains are stable, each plant measured
    again at every h tried (halving, then bisecting to 2 %). None if none down to h/2¹⁰."""
    def stable(h: float) -> bool:
        return loop_radius(network_model(scenario, h), loop_gains(scenario, lam, c, h)) < 1.0

    low = scenario.h
    for _ in range(10):
        low /= 2.0
        if stable(low):
            break
    else:
        return None
    high = 2.0 * low
    while high - low > 0.02 * low:
        middle = 0.5 * (low + high)
        low, high = (middle, high) if stable(middle) else (low, middle)
    return low


def sampling_report(scenario: Scenario) -> SamplingReport:
    """ρ of the scenario's sampled loop with the gains in force, the stable range of c with
    everything else held, and the stable range of Π at this c: a loop can be unstable because
    c is too large, or too small for Π, and the line says which."""
    network = network_model(scenario)
    lam, c = scenario.gains()
    gains = loop_gains(scenario, lam, c)
    radius = loop_radius(network, gains)
    c_range = stable_interval(
        lambda c_try: loop_radius(network, dataclasses.replace(gains, c=c_try)), max(c, 1.0))
    pi_range = None
    if gains.adaptation_gain > 0.0:
        pi_range = stable_interval(
            lambda pi: loop_radius(network, dataclasses.replace(gains, adaptation_gain=pi)),
            gains.adaptation_gain)
    period = None
    if radius >= 1.0 and c_range is None:  # no c helps: say which period these gains need
        period = largest_period(scenario, lam, c)
    return SamplingReport(h=scenario.h, lam=lam, c=c, radius=radius, c_range=c_range,
                          largest_h=period, adaptation_gain=gains.adaptation_gain,
                          pi_range=pi_range)


def unchecked_reason(scenario: Scenario) -> str | None:
    """Why the sampling check does not judge this scenario, in a few words; None if it does."""
    if scenario.simulation.sampling_check == "off":
        return "simulation.sampling_check = off"
    if scenario.control.protocol not in MODELLED_PROTOCOLS:
        return (f"the check models the law (28), (30) of {', '.join(sorted(MODELLED_PROTOCOLS))}, "
                f"not control.protocol = \"{scenario.control.protocol}\"")
    if len(scenario.followers) > MAX_CHECKED_FOLLOWERS:
        return (f"the check linearises at most {MAX_CHECKED_FOLLOWERS} followers, this network "
                f"has {len(scenario.followers)}")
    return None


def check_sampling(scenario: Scenario) -> SamplingReport | None:
    """simulation.sampling_check: "refuse" raises a ScenarioError (exit 2) when the sampled loop
    is unstable; "warn" prints the line on stderr and goes on; "off" computes nothing. A
    scenario the check does not model (`unchecked_reason`) runs unchecked, with a note."""
    if scenario.simulation.sampling_check == "off":
        return None
    if (reason := unchecked_reason(scenario)) is not None:
        if reason in _NOTED:  # once per process: a sweep checks every point
            return None
        _NOTED.add(reason)
        print(f"cosim: note: {scenario.source}: not sampling-checked: {reason}; it runs unchecked",
              file=sys.stderr, flush=True)
        return None
    mode = scenario.simulation.sampling_check
    report = sampling_report(scenario)
    if report.stable:
        return report
    advice = ('control.gains = "sampled" chooses gains for this period; '
              if scenario.control.gains != "sampled" else "a shorter simulation.step helps; ")
    advice += 'simulation.sampling_check = "warn" runs it anyway'

    if mode == "refuse":
        raise ScenarioError(f"{scenario.source}: simulation.sampling_check: {report.line()}; {advice}")
    print(f"cosim: warning: {scenario.source}: {report.line()}; running anyway "
          "(simulation.sampling_check = \"warn\")", file=sys.stderr, flush=True)
    return report


def resolve_sampled_gains(scenario: Scenario,
                          chosen_before: tuple[float, float, float] | None = None) -> Scenario:
    """The scenario with control.gains = "sampled" resolved for its h (S7): λ, c and Π replaced
    by the chosen ones, in every process alike (the FMUs step deterministically).
    ``chosen_before``: (c, λ, Π) chosen by the process that started this one (`cosim run`
    hands them to its children), taken as they are instead of searched for again."""
    control = scenario.control
    if control.protocol not in MODELLED_PROTOCOLS:
        raise ScenarioError(
            f"{scenario.source}: control.gains = \"sampled\" chooses c, lambda and the adaptation "
            f"gain of the law (28), (30), which control.protocol = \"{control.protocol}\" does not use")
    if chosen_before is None and len(scenario.followers) > MAX_CHECKED_FOLLOWERS:
        raise ScenarioError(
            f"{scenario.source}: control.gains = \"sampled\": the search linearises at most "
            f"{MAX_CHECKED_FOLLOWERS} followers, this network has {len(scenario.followers)}; give "
            "control.c, control.lambda and control.adaptation_gain instead")
    if chosen_before is not None:
        c, lam, pi = chosen_before
        chosen: LoopGains | None = LoopGains(c, lam, control.kappa, pi, scenario.h)
    else:
        chosen = sampled_gains(network_model(scenario), loop_gains(scenario, control.lam, control.c),
                               SAMPLED_GAIN_MARGIN, SAMPLED_LAMBDA_FRACTION)
    if chosen is None:
        raise ScenarioError(
            f"{scenario.source}: control.gains = \"sampled\": no c is stable at h = {scenario.h:g} s "
            f"with lambda = {min(control.lam, SAMPLED_LAMBDA_FRACTION / scenario.h):g} even without "
            "adaptation: shorten the period")
    # the table too: a controller is built from it (docs/PROTOCOL.md §C1), Π included
    table = {**control.table, "c": chosen.c, "lambda": chosen.lam,
             "adaptation_gain": chosen.adaptation_gain}
    resolved = dataclasses.replace(control, c=chosen.c, lam=chosen.lam,
                                   adaptation_gain=chosen.adaptation_gain, table=table)
    return dataclasses.replace(scenario, control=resolved)
