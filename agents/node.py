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
import traceback
from collections.abc import Callable, Mapping
from typing import Any

from agents import usercode
from agents.divergence import Diverged, nonfinite_control
from agents.interface import LIST_SIGNALS, NUMBER_SIGNALS, RESERVED_SIGNALS, Controller, Held, Observation
from agents.links import LEADER, HeldInput
from agents.protocol import State

# (source node, send step) -> the state sent then, or None if it will never come (source lost)
Fetch = Callable[[int, int], State | None]


# the protocols whose sampled loop `cosim validate` checks (orchestrator/scenario/sampling.py):
# only for them is a NaN torque likely the gains' fault
SAMPLING_CHECKED = frozenset({"das-lewis", "das-lewis-age"})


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
        self._call = usercode.word(usercode.AGENT, node, usercode.STEP, 0)  # + k << 17: the step's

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
        calls = usercode.WORDS
        calls[0] = self._call + (k << 17)  # in step(): a supervisor times it (agents/usercode.py)
        try:
            control = self.controller.step(observation)
        except (Exception, SystemExit) as exc:  # noqa: BLE001 - a user's controller may raise anything
            # the cause is kept: whoever prints the line logs its traceback (the user's file and line)
            raise ControllerFault(f"agent {self.node}: protocol {self.protocol} failed at step {k} "
                                  f"(t = {t:g} s): {exception_line(exc)}") from exc
        finally:
            calls[0] = 0
        return {"step": k, "t": t, **self._checked(control, k, t), "links": decisions}

    def close(self) -> None:
        """Release what the controller holds (an FMU's instance), if it has a close()."""
        close = getattr(self.controller, "close", None)
        if not callable(close):
            return
        usercode.enter(usercode.AGENT, self.node, usercode.CLOSE, usercode.AFTER_RUN)
        try:
            close()
        except (Exception, SystemExit) as exc:  # noqa: BLE001 - a user's close() may raise anything
            raise ControllerFault(f"agent {self.node}: protocol {self.protocol} failed in close(): "
                                  f"{exception_line(exc)}") from exc
        finally:
            usercode.leave()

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
                what = (nonfinite_control(self.node, value, self.protocol,
                                          sampled=self.protocol in SAMPLING_CHECKED) if name == "u" else
                        f"agent {self.node}'s signal {name} = {value!r} is not finite "
                        f"(protocol {self.protocol})")
                raise NumericalFault(k, t, what)
            if name == "u":
                if plain is None or isinstance(plain, list):  # one message, whatever the container
                    raise ControllerFault(f"{where}: control u is {_shown(value)} {when}: u is one "
                                          "torque, a finite number (a float or an int)")
                plain = float(plain)
            elif plain is None:
                raise ControllerFault(f"{where}: signal {name} is {_shown(value)} {when}: not a "
                                      "finite number (within a float's range) or a list of them")
            elif (isinstance(plain, list) and name in NUMBER_SIGNALS) or (
                    not isinstance(plain, list) and name in LIST_SIGNALS):
                raise ControllerFault(
                    f"{where}: signal {name} is {_shown(value)} {when}: the trace types {name} as "
                    f"{'a list of numbers' if name in LIST_SIGNALS else 'one number'} "
                    "(docs/PROTOCOL.md §C1); name another signal otherwise")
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
                    f"{where}: signal name {_name(name)} {when}: a signal is named by a string "
                    "other than step, t, links, node and link_*, which the trace and its export use")
            if (element := _ELEMENT_COLUMN.fullmatch(name)) and element[1] in control:
                raise ControllerFault(
                    f"{where}: signal name {_name(name)} {when}: it is the export's column of "
                    f"element {element[2]} of signal {element[1]}")
        self.signal_names.update(control)


# the export's column of element i of a list signal: W_3 (orchestrator/trace/export.py)
_ELEMENT_COLUMN = re.compile(r"(.+)_([0-9]+)")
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
            except (TypeError, OverflowError):  # OverflowError: an int beyond a float's range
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
    if not isinstance(value, numbers.Real) or isinstance(value, bool):
        return False
    try:
        return not math.isfinite(value)
    except OverflowError:  # an int beyond a float's range is finite, just not a float
        return False


INT_LIMIT = 2 ** 63  # a signal's int must fit the trace's 64-bit integers (and a float's range)


def _plain_number(value: Any) -> float | int | None:
    """A finite int or float (numpy's scalars included) as a plain one; bools are not numbers,
    nor ints beyond 64 bits (a float holds no 10**400, and the trace no int beyond 2**63)."""
    if type(value) is float:
        return value if math.isfinite(value) else None
    if type(value) is int:
        return value if -INT_LIMIT <= value < INT_LIMIT else None
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        return None
    try:
        plain = int(value) if isinstance(value, numbers.Integral) else float(value)
    except (OverflowError, ValueError, TypeError):
        return None
    if type(plain) is int:
        return plain if -INT_LIMIT <= plain < INT_LIMIT else None
    return plain if math.isfinite(plain) else None


def exception_line(exc: BaseException) -> str:
    """"KeyError: 'k' (pd.py:3)": the exception's type, the first line of its message and
    where it was raised (the innermost frame: the user's file and line)."""
    text = str(exc).strip()
    line = f"{type(exc).__name__}: {text.splitlines()[0]}" if text else type(exc).__name__
    frames = traceback.extract_tb(exc.__traceback__)
    return f"{line} ({frames[-1].filename}:{frames[-1].lineno})" if frames else line


def _name(name: Any) -> str:
    """A signal's name as a line shows it: its repr (cut); its type only when not a string."""
    return _shown(name) if not isinstance(name, str) else _shown(name).rsplit(" (type ", 1)[0]


def _shown(value: Any) -> str:
    """A value as a line shows it: its type, and its repr cut to 60 characters (a 10 MiB string
    must not be a 10 MiB line)."""
    text = repr(value)
    if len(text) > 60:
        text = text[:57] + "..."
    kind = type(value)
    module = "" if kind.__module__ == "builtins" else f"{kind.__module__}."
    return f"{text} (type {module}{kind.__name__})"
