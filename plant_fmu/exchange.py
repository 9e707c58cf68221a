"""Model-exchange FMUs as plants: fmpy's solvers over each control period.

A co-simulation FMU integrates itself in doStep; a model-exchange FMU only
gives derivatives, event indicators and event iteration, and the importer
integrates.  ``ExchangeStepper.advance`` does that over [t, t + h] with the
torque held, the way FMI 2.0 / 3.0 require: time events cut the interval,
state events (CVode's root finding on the event indicators) and step events
(completedIntegratorStep) enter event mode, the discrete states are iterated
to a fixed point, and the solver restarts after every event.

The solver also restarts at every period's start, where the held torque
jumps: the result then depends only on (state, torque, h), as with our own
co-simulation FMUs, so a run is deterministic and an FMU-state restore is
exact.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from plant_fmu.errors import FMUError

METHODS = ("cvode", "euler")
EULER_SUBSTEPS = 10  # per control period when max_step is 0


@dataclass(frozen=True)
class SolverSettings:
    """How a model-exchange FMU is integrated (scenario `plants.*.solver`)."""

    method: str = "cvode"
    relative_tolerance: float = 1e-8
    max_step: float = 0.0  # [s], 0: cvode chooses, euler takes h / EULER_SUBSTEPS

    @staticmethod
    def from_table(where: str, table: dict[str, Any] | None) -> SolverSettings:
        table = dict(table or {})
        unknown = sorted(set(table) - {"method", "relative_tolerance", "max_step"})
        if unknown:
            raise FMUError(f"{where}: solver: unknown key(s) {', '.join(unknown)}; keys are "
                           f"method, relative_tolerance, max_step")
        method = table.get("method", "cvode")
        if method not in METHODS:
            raise FMUError(f"{where}: solver.method: {method!r} is not one of {', '.join(METHODS)}")
        rtol = table.get("relative_tolerance", 1e-8)
        if isinstance(rtol, bool) or not isinstance(rtol, int | float) or not 0 < rtol < 1:
            raise FMUError(f"{where}: solver.relative_tolerance: must be in (0, 1), got {rtol!r}")
        max_step = table.get("max_step", 0.0)
        if isinstance(max_step, bool) or not isinstance(max_step, int | float) \
                or not (math.isfinite(max_step) and max_step >= 0):
            raise FMUError(f"{where}: solver.max_step: must be a finite number >= 0, "
                           f"got {max_step!r}")
        return SolverSettings(method, float(rtol), float(max_step))


class _HeldInput:
    """fmpy's solvers re-apply inputs in their callbacks; ours is set once per period."""

    def apply(self, time: float, continuous: bool = True, discrete: bool = True,
              after_event: bool = False) -> None:
        pass


class ExchangeStepper:
    """Integrates one model-exchange FMU instance, already out of initialization mode."""

    def __init__(self, fmu: Any, md: Any, fmi3: bool, settings: SolverSettings,
                 start_time: float) -> None:
        self._fmu = fmu
        self._fmi3 = fmi3
        self._settings = settings
        self._needs_completed = bool(md.modelExchange.needsCompletedIntegratorStep)
        self._nx = md.numberOfContinuousStates
        self._nz = md.numberOfEventIndicators
        self._next_event: float | None = None
        self._solver: Any = None
        self._iterate_events()
        fmu.enterContinuousTimeMode()
        self._solver = self._make_solver(start_time)

    def _make_solver(self, start_time: float) -> Any:
        fmu = self._fmu
        args = dict(nx=self._nx, nz=self._nz, get_x=fmu.getContinuousStates,
                    set_x=fmu.setContinuousStates,
                    get_dx=fmu.getContinuousStateDerivatives if self._fmi3 else fmu.getDerivatives,
                    get_z=fmu.getEventIndicators, input=_HeldInput())
        if self._settings.method == "euler":
            from fmpy.simulation import ForwardEuler

            return ForwardEuler(**args)
        from fmpy.sundials import CVodeSolver

        return CVodeSolver(**args, get_nominals=fmu.getNominalsOfContinuousStates, set_time=fmu.setTime,
                           startTime=start_time,
                           maxStep=self._settings.max_step or float("inf"),
                           relativeTolerance=self._settings.relative_tolerance,
                           maxNumSteps=100_000)

    def _iterate_events(self) -> None:
        """Event iteration to a fixed point (FMI 2 newDiscreteStates, FMI 3 updateDiscreteStates)."""
        update = self._fmu.updateDiscreteStates if self._fmi3 else self._fmu.newDiscreteStates
        for _ in range(1000):
            needed, terminate, _nominals, _values, defined, next_time = update()
            if terminate:
                raise FMUError("the FMU asked to terminate the simulation")
            if not needed:
                self._next_event = float(next_time) if defined else None
                return
        raise FMUError("event iteration did not converge in 1000 iterations")

    def _event(self, time: float) -> None:
        self._fmu.enterEventMode()
        self._iterate_events()
        self._fmu.enterContinuousTimeMode()
        self._solver.reset(time)

    def restart(self, time: float) -> None:
        """After the inputs jumped or an FMU state was restored: nothing of the past carries over."""
        self._fmu.setTime(time)
        self._solver.reset(time)

    def advance(self, t: float, h: float) -> None:
        """Integrate from t to t + h with the inputs as set; the FMU ends at t + h."""
        end = t + h
        self.restart(t)
        time = t
        euler = self._settings.method == "euler"
        substep = (self._settings.max_step or h / EULER_SUBSTEPS) if euler else 0.0
        while time < end:
            target = end
            if self._next_event is not None and time <= self._next_event < end:
                target = self._next_event
            if euler:
                target = min(target, time + substep)
                if end - target < 1e-12 * max(1.0, abs(end)):
                    target = end  # no sliver step left by rounding
            state_event, _roots, time = self._solver.step(time, target)
            self._fmu.setTime(time)
            step_event = False
            if self._needs_completed:
                step_event, terminate = self._fmu.completedIntegratorStep()
                if terminate:
                    raise FMUError(f"the FMU asked to terminate the simulation at t={time!r}")
            time_event = self._next_event is not None and time >= self._next_event
            if state_event or step_event or time_event:
                self._event(time)
        if time != end:  # CVode returns tNext exactly; guard against any solver that does not
            self._fmu.setTime(end)

