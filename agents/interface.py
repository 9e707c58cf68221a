"""The controller interface: what a follower's control law receives and returns (docs/PROTOCOL.md §C1).

A protocol is a class built once per follower from a `ControllerSetup` and asked,
at each step, for the control of an `Observation`. It returns a mapping with the
torque ``"u"`` and any named signals to record in the follower's
``agent/<i>/control`` messages (numbers, or lists of numbers). The same object
runs in the agent process and in `cosim reference`, so both compute the same
bits from the same inputs.

`controller_class` resolves ``control.protocol``: a built-in name, or
``"package.module:Class"`` importable from the scenario's folder or the
environment. Everything wrong with it is a `ControllerSpecError`, one line.
"""

from __future__ import annotations

import importlib
import inspect
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple, Protocol

from agents import usercode
from agents.protocol import State

Signals = Mapping[str, Any]  # "u" and the named signals, numbers or lists of numbers
# keys of the control message that are not the controller's to set, and "node", a column of
# every exported table (orchestrator/trace/export.py)
RESERVED_SIGNALS = frozenset({"step", "t", "links", "node"})
# the signals the trace contract types (orchestrator/trace/contract.py, agent_control): a value
# of another type would make the message malformed, and a reader skip it
NUMBER_SIGNALS = frozenset({"u", "e1", "e2", "r", "f_hat"})
LIST_SIGNALS = frozenset({"W"})


class Held(NamedTuple):
    """A value node i holds from one source: a_ij (or b_i for the leader), x_j and its age."""

    source: int  # j, or 0 for the leader
    weight: float  # a_ij, or b_i
    state: State  # the value as it was sent
    age: int  # steps since it was sent (0: sent this step)


class Observation(NamedTuple):
    """What follower i knows at step k: its own plant, what it holds, the period.

    Named tuples, not dataclasses: a node makes one Observation and a Held per input
    every step, and a frozen dataclass costs several times as much to build."""

    step: int
    t: float
    h: float  # the control period [s]
    own: State  # its own plant's measured state x_i at t_k
    neighbours: tuple[Held, ...]  # the in-neighbours whose value it holds, in edge order
    leader: Held | None  # the leader's value if pinned and one has arrived


@dataclass(frozen=True)
class ControllerSetup:
    """What a controller is built from: node i's place in the graph and the scenario's [control]."""

    node: int
    h: float  # the control period [s]
    seed: int  # simulation.seed, for anything a controller draws
    in_edges: tuple[tuple[int, float], ...]  # (j, a_ij)
    pinning_gain: float  # b_i (0: not pinned)
    control: Mapping[str, Any]  # the resolved [control] table (control.options: the user's own)
    folder: Path | None = None  # the scenario file's folder, for files a controller names
    # what the built-ins take from the scenario beyond the table: λ, c in force; p_i
    derived: Mapping[str, float] = field(default_factory=dict)

    @property
    def in_degree(self) -> float:
        """d_i = Σ_j a_ij."""
        return float(sum(a for _, a in self.in_edges))


class Controller(Protocol):
    """The interface: built from a setup, one `step` per control period."""

    def __init__(self, setup: ControllerSetup) -> None: ...

    def step(self, observation: Observation) -> Signals: ...


class ControllerSpecError(ValueError):
    """control.protocol names nothing usable; the message is one line."""


def check_settings(cls: Any, control: Mapping[str, Any], folder: Path | None) -> None:
    """A class may check its own settings before anything starts: an optional static
    ``check_settings(control, folder)`` raising ValueError (one line)."""
    check = getattr(cls, "check_settings", None)
    if callable(check):
        try:
            check(control, folder)
        except ControllerSpecError:
            raise
        except ValueError as exc:
            raise ControllerSpecError(str(exc).splitlines()[0] if str(exc) else type(exc).__name__) from None
        except Exception as exc:  # noqa: BLE001 - a user's check may raise anything
            raise ControllerSpecError(f"check_settings failed: {type(exc).__name__}: {exc}"
                                      .splitlines()[0]) from None


Factory = Callable[[ControllerSetup], Controller]


# name -> (module, class); imported when named, so an agent loads only its own protocol
BUILTINS: dict[str, tuple[str, str]] = {
    "das-lewis": ("agents.controller", "DasLewis"),
    "das-lewis-age": ("agents.das_lewis_age", "AgeAwareController"),
    "ren-beard": ("agents.ren_beard", "RenBeardController"),
    "fmu": ("agents.fmu_controller", "FMUController"),
}
BUILTIN_NAMES = tuple(BUILTINS)


def controller_class(spec: str, folder: Path | None) -> Factory:
    """The class ``control.protocol`` names, checked to have the interface."""
    if ":" not in spec:
        if spec not in BUILTINS:
            raise ControllerSpecError(
                f"{spec!r} is not a built-in protocol ({', '.join(BUILTIN_NAMES)}) nor "
                "'package.module:Class'")
        module_name, class_name = BUILTINS[spec]
        return getattr(importlib.import_module(module_name), class_name)
    module_name, _, class_name = spec.partition(":")
    if not module_name or not class_name:
        raise ControllerSpecError(f"{spec!r}: expected 'package.module:Class'")
    if folder is not None and str(folder) not in sys.path:
        sys.path.append(str(folder))  # after the environment's: a scenario folder shadows nothing
    usercode.enter(usercode.AGENT, 0, usercode.IMPORT, usercode.BEFORE_START)  # timed: it may hang
    try:
        module = importlib.import_module(module_name)
    except (Exception, SystemExit) as exc:  # noqa: BLE001 - a user's module may raise anything on import
        raise ControllerSpecError(f"{spec!r}: module {module_name} does not import: "
                                  f"{type(exc).__name__}: {exc}".splitlines()[0]) from None
    finally:
        usercode.leave()
    cls = getattr(module, class_name, None)
    if cls is None:
        raise ControllerSpecError(f"{spec!r}: module {module_name} has no {class_name}")
    check_interface(spec, cls)
    return cls


def check_interface(spec: str, cls: Any) -> None:
    """A class whose instances are built from one setup and have a step(observation)."""
    if not inspect.isclass(cls):
        raise ControllerSpecError(f"{spec!r} is not a class")
    step = getattr(cls, "step", None)
    if not callable(step):
        raise ControllerSpecError(f"{spec!r} has no method step(observation) (docs/PROTOCOL.md §C1)")
    for what, function, arguments in (("step(observation)", step, (None, None)),
                                      ("__init__(setup)", cls.__init__, (None, None))):
        try:
            inspect.signature(function).bind(*arguments)
        except TypeError:
            raise ControllerSpecError(f"{spec!r}: {what} does not take one argument "
                                      "(docs/PROTOCOL.md §C1)") from None
        except ValueError:  # no signature to inspect (a builtin): leave it to the first call
            pass
