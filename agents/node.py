"""A follower node: its controller, its in-links and the values it holds.

`FollowerNode.step` is the whole of step 3 of the lockstep (docs/ARCHITECTURE.md) for one
node: decide each in-link's fate for this step, fetch any newly usable value,
and ask the node's controller (agents/interface.py) for the control of what it
holds. The agent process fetches from the bus, the reference from memory; the
arithmetic is this one function for both. The scenario builds nodes
(`orchestrator.scenario.model.Scenario.follower_node`).
"""

from __future__ import annotations

import math
import numbers
import re
import reprlib
from collections.abc import Callable, Mapping
from typing import Any

from agents.divergence import Diverged, nonfinite_control
from agents.interface import LIST_SIGNALS, NUMBER_SIGNALS, RESERVED_SIGNALS, Controller, Held, Observation
from agents.links import LEADER, HeldInput
from agents.protocol import State

# (source node, send step) -> the state sent then, or None if it will never come (source lost)
Fetch = Callable[[int, int], State | None]


class NumericalFault(Diverged):
    """A NaN or inf in a control or a signal: the run diverged (agents/divergence.py); the line
    names the agent and the step."""


class ControllerFault(RuntimeError):
    """A controller that raised, or returned something that is not a torque and its signals;
    the message names the agent, the protocol and the step."""


class FollowerNode:
    def __init__(
        self,
        controller: Controller,
        in_edges: list[tuple[int, float]],
        inputs: dict[int, HeldInput],
        node: int,
        h: float,
        pinning_gain: float = 0.0,
        protocol: str = "das-lewis",
    ) -> None:
        self.controller = controller
        self.node = node
        self.h = h
        self.pinning_gain = pinning_gain
        self.protocol = protocol  # control.protocol as written, for messages
        self.in_edges = in_edges  # (j, a_ij)
        self.inputs = inputs  # source -> receiver-side link, the leader under key 0
        self.held: dict[int, State] = {}
        self.held_step: dict[int, int] = {}  # source -> send step of the value held
        self.signal_names: set[str] = set()  # the names already shown allowed (`_check_names`)

    def step(self, k: int, t: float, own: State, fetch: Fetch) -> dict[str, Any]:
        """The control message of step k."""
        decisions = []
        for source, held_input in self.inputs.items():
            fate, _age, changed = held_input.advance(k)
            if changed and (value := fetch(source, held_input.used_step)) is not None:  # type: ignore[arg-type]
                self.held[source] = value
                self.held_step[source] = held_input.used_step  # type: ignore[assignment]
            # the age of the value actually held: it differs from the model's once a source is lost
            held_step = self.held_step.get(source)
            decision: dict[str, Any] = {"from": source, "fate": fate}
            if held_step is not None:  # no value held from that source yet: no age (absent, not null)
                decision["age"] = k - held_step
            decisions.append(decision)
        observation = self._observation(k, t, own)
        try:
            control = self.controller.step(observation)
        except Exception as exc:  # noqa: BLE001 - a user's controller may raise anything
            raise ControllerFault(f"agent {self.node}: protocol {self.protocol} failed at step {k} "
                                 f"(t = {t:g} s): {type(exc).__name__}: {exc}".splitlines()[0]) from None
        return {"step": k, "t": t, **self._checked(control, k, t), "links": decisions}

    def close(self) -> None:
        """Release what the controller holds (an FMU's instance), if it has a close()."""
        close = getattr(self.controller, "close", None)
        if callable(close):
            close()

    def _observation(self, k: int, t: float, own: State) -> Observation:
        """What the node holds at step k, each value with its age."""
        held, held_step = self.held, self.held_step
        # Before a neighbour's first value arrives it is left out (its term as if x_j = x_i).
        neighbours = tuple([Held(j, a_ij, held[j], k - held_step[j])
                            for j, a_ij in self.in_edges if j in held])
        leader = None
        if LEADER in held:
            leader = Held(LEADER, self.pinning_gain, held[LEADER], k - held_step[LEADER])
        return Observation(k, t, self.h, own, neighbours, leader)

    def _checked(self, control: Any, k: int, t: float) -> dict[str, Any]:
        """The controller's torque and signals as plain finite floats (or lists of them); else a
        fault naming the step. Plain floats pass through untouched (the bits are the controller's)."""
        where = f"agent {self.node}: protocol {self.protocol}"
        when = f"at step {k} (t = {t:g} s)"
        if not isinstance(control, Mapping) or "u" not in control:
            raise ControllerFault(f"{where}: step() returned {type(control).__name__} without a "
                                 f"torque 'u' {when}")
        if not self.signal_names.issuperset(control):
            self._check_names(control, where, when)
        if _plain_and_finite(control):  # the built-ins' case: passed on as it is
            return control  # type: ignore[return-value]
        out: dict[str, Any] = {}
        for name, value in control.items():
            plain = _plain_signal(value)
            if plain is None and _not_finite(value):  # a NaN or an inf: the run diverged
                what = (nonfinite_control(self.node, value, self.protocol) if name == "u" else
                        f"agent {self.node}'s signal {name} = {value!r} is not finite "
                        f"(protocol {self.protocol})")
                raise NumericalFault(k, t, what)
            if plain is None:
                raise ControllerFault(f"{where}: {'control' if name == 'u' else 'signal'} {name} is "
                                      f"{_shown(value)} {when}: not a number or a list of numbers")
            listed = isinstance(plain, list)
            if (listed and name != "u" and name in NUMBER_SIGNALS) or (
                    not listed and name in LIST_SIGNALS):
                raise ControllerFault(
                    f"{where}: signal {name} is {_shown(value)} {when}: the trace types {name} as "
                    f"{'a list of numbers' if name in LIST_SIGNALS else 'one number'} "
                    "(docs/PROTOCOL.md §C1); name another signal otherwise")
            if name == "u" and type(plain) is not float:
                plain = None if isinstance(plain, list) else float(plain)
                if plain is None:
                    raise ControllerFault(f"{where}: control u is a list {when}; u is one torque")
            out[name] = plain
        return out

    def _check_names(self, control: Mapping[Any, Any], where: str, when: str) -> None:
        """Each new signal name a string that is not the message's own (step, t, links), not
        an exported table's column (node, link_<j>_fate, link_<j>_age), and not the column of
        an element of a list signal (W_1 for W); once per name, so at the first step in every
        mode. A fault names it."""
        for name in control:
            if name in self.signal_names:
                continue
            if not isinstance(name, str) or name in RESERVED_SIGNALS or name.startswith("link_"):
                raise ControllerFault(
                    f"{where}: signal name {_shown(name)} {when}: a signal is named by a string "
                    "other than step, t, links, node and link_*, which the trace and its export use")
            if (element := _ELEMENT_COLUMN.fullmatch(name)) and element[1] in control:
                raise ControllerFault(
                    f"{where}: signal name {_shown(name)} {when}: it is the export's column of "
                    f"element {element[2]} of signal {element[1]}")
        self.signal_names.update(control)


# the export's column of element i of a list signal: W_3 (orchestrator/trace/export.py)
_ELEMENT_COLUMN = re.compile(r"(.+)_([0-9]+)")
# a value in a fault's line, cut (stdlib reprlib): a 10 MiB string must not be a 10 MiB line
_SHOWN = reprlib.Repr()  # keywords only from Python 3.12
_SHOWN.maxstring = _SHOWN.maxother = 60


def _shown(value: Any) -> str:
    return _SHOWN.repr(value)


_FLOATS = {float}


def _plain_and_finite(control: Mapping[str, Any]) -> bool:
    """Every value a plain finite float (u included) or a list of them, every name allowed."""
    if type(control) is not dict:
        return False
    isfinite = math.isfinite
    for name, value in control.items():
        if name in RESERVED_SIGNALS or type(name) is not str:
            return False
        if type(value) is float:
            if not isfinite(value) or name in LIST_SIGNALS:
                return False
        elif type(value) is list and name not in NUMBER_SIGNALS:
            # one C-level pass: a NaN, an inf or an overflow makes the sum non-finite; a
            # non-number raises or is not a float (the slow path then says which)
            try:
                if not isfinite(sum(value, 0.0)) or (value and set(map(type, value)) != _FLOATS):
                    return False
            except TypeError:
                return False
        else:
            return False
    return True


def _plain_signal(value: Any) -> float | int | list[float | int] | None:
    """A finite number or a list of finite numbers, as plain Python numbers; None if not one."""
    if type(value) is float:
        return value if math.isfinite(value) else None
    if type(value) is list:
        items = [_plain_number(v) for v in value]
        return None if any(v is None for v in items) else items  # type: ignore[return-value]
    if isinstance(value, list | tuple):
        return _plain_signal(list(value))
    return _plain_number(value)


def _not_finite(value: Any) -> bool:
    """A number, or a list or tuple holding one, that is NaN or inf."""
    if isinstance(value, list | tuple):
        return any(_not_finite(v) for v in value)
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and not math.isfinite(value)


def _plain_number(value: Any) -> float | int | None:
    """A finite int or float (numpy's scalars included) as a plain one; bools are not numbers."""
    if type(value) is float or type(value) is int:
        return value if math.isfinite(value) else None
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        return None
    plain = int(value) if isinstance(value, numbers.Integral) else float(value)
    return plain if math.isfinite(plain) else None
