"""Which call of user code this process is in: the record a supervisor reads.

User code is a controller plug-in (its import, ``__init__``, ``step()``, ``close()``) or a
plant FMU (its instantiation, ``doStep``, its release). Each such call writes one 64-bit word
into a small shared page before it starts and clears it when it returns: which call, of which
follower, at which step. Whoever watches the page (`orchestrator.run.supervision`: the parent
of `cosim reference`, `validate` and a sweep point, forked before the work; a watchdog thread
in `cosim run`'s orchestrator) sees a call that has not returned within
``simulation.step_deadline``, and, when the process dies inside a call (a segfault, an
``abort()``, an ``exit()`` in an FMU), which call it died in: the page outlives the process.

Writing the word is two stores into a memoryview per call (about 0.1 µs), so every call is
recorded, in every mode. The page is shared anonymous memory, inherited across ``fork``; with
``COSIM_CALL_RECORD`` set it is that file instead, for a watcher in another process.
"""

from __future__ import annotations

import atexit
import json
import mmap
import os
import threading
from dataclasses import dataclass

IMPORT, INIT, STEP, CLOSE, INSTANTIATE, DO_STEP, RELEASE = range(1, 8)
CALL_NAMES = {IMPORT: "import", INIT: "__init__", STEP: "step()", CLOSE: "close()",
              INSTANTIATE: "instantiation", DO_STEP: "doStep", RELEASE: "release (terminate/free)"}
AGENT, PLANT = 0, 1
BEFORE_START = -1  # the step of calls made before step 0 (import, __init__, instantiation)
SAMPLING = -2  # the step of the sampling check's calls (it steps each plant before the run)
AFTER_RUN = -3  # the step of close() and the plants' release

PAGE = 4096
_NOW, _DEADLINE_US, _DONE, _INFO_LEN, _HUNG = range(5)  # the words; the info JSON from byte 64
_INFO_AT = 64
DEFAULT_DEADLINE_S = 5.0  # simulation.step_deadline's default, until a scenario sets it

ENV_RECORD = "COSIM_CALL_RECORD"


def _open_page() -> mmap.mmap:
    path = os.environ.get(ENV_RECORD)
    if not path:
        return mmap.mmap(-1, PAGE)  # MAP_SHARED | MAP_ANONYMOUS: a forked child writes the same page
    fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o600)
    try:
        os.ftruncate(fd, PAGE)
        return mmap.mmap(fd, PAGE)
    finally:
        os.close(fd)


_page = _open_page()
WORDS = memoryview(_page).cast("q")  # the hot path writes WORDS[0] itself
WORDS[_DEADLINE_US] = int(DEFAULT_DEADLINE_S * 1e6)
if os.environ.get(ENV_RECORD):  # a normal end leaves no file: one left behind is a death's record
    atexit.register(lambda path=os.environ[ENV_RECORD]: os.path.exists(path) and os.unlink(path))


class Record:
    """One page of its own, for one supervised work (`new_record`): threads of one process that
    each supervise a child (a Dask worker's sweep points) must not read each other's calls."""

    def __init__(self, page: mmap.mmap) -> None:
        self.page = page
        self.words = memoryview(page).cast("q")


_local = threading.local()  # this thread's watched Record, if it watches one (`watch`)


def new_record() -> Record:
    """A fresh page for a child about to be forked, with the deadline in force."""
    record = Record(mmap.mmap(-1, PAGE))
    record.words[_DEADLINE_US] = _active()[1][_DEADLINE_US]
    return record


def watch(record: Record | None) -> Record | None:
    """In this thread, read and write ``record`` instead of the process's own page (the parent
    of a supervised child); returns the one watched before. None: the process's own again."""
    previous = getattr(_local, "record", None)
    _local.record = record
    return previous


def adopt(record: Record) -> None:
    """In the forked child: ``record`` becomes the process's own page, for every thread."""
    global _page, WORDS
    _page, WORDS = record.page, record.words
    _local.record = None


def _active() -> tuple[mmap.mmap, memoryview]:
    record = getattr(_local, "record", None)
    return (record.page, record.words) if record is not None else (_page, WORDS)


def died_in(path: str | os.PathLike[str], returncode: int | None) -> str | None:
    """What the process that kept its record in ``path`` died in, as the end of a line
    ("plant of agent 1 (Pendulum.fmu), doStep at step 3 (t = 0.003 s): died of SIGSEGV"),
    or None if it died outside user code (or the file is not such a record)."""
    try:
        with open(path, "rb") as stream:
            data = stream.read(PAGE)
    except OSError:
        return None
    if len(data) != PAGE:
        return None
    words = memoryview(data).cast("q")
    call = decode(words[_HUNG] or words[_NOW])
    if call is None:
        return None
    n = words[_INFO_LEN]
    try:
        info = json.loads(data[_INFO_AT:_INFO_AT + n]) if 0 < n <= PAGE - _INFO_AT else {}
    except ValueError:
        info = {}
    if words[_HUNG]:
        how = (f"did not return within the {words[_DEADLINE_US] / 1e6:g} s deadline "
               "(simulation.step_deadline); stopped (its stack is in its log)")
    elif returncode is not None and returncode < 0:
        import signal

        try:
            how = f"died of {signal.Signals(-returncode).name}"
        except ValueError:
            how = f"died of signal {-returncode}"
    else:
        how = f"ended the process (exit code {returncode}): a failure, not an end"
    return f"{describe(call, info if isinstance(info, dict) else {})}{'' if words[_HUNG] else ':'} {how}"


def word(kind: int, node: int, call: int, step: int) -> int:
    """The word of one call: its step (from -3), follower (< 4096), kind and call."""
    return ((step + 3) << 17) | (kind << 16) | (node << 4) | call


@dataclass(frozen=True)
class Call:
    kind: int
    node: int
    call: int
    step: int

    @property
    def name(self) -> str:
        return CALL_NAMES.get(self.call, f"call {self.call}")


def decode(value: int) -> Call | None:
    if value <= 0:
        return None
    return Call((value >> 16) & 1, (value >> 4) & 0xFFF, value & 0xF, (value >> 17) - 3)


def enter(kind: int, node: int, call: int, step: int) -> None:
    # the process's own page: calls of user code happen in the process that owns the record
    WORDS[_NOW] = word(kind, node, call, step)


def leave() -> None:
    WORDS[_NOW] = 0


def current() -> int:
    return _active()[1][_NOW]


def set_deadline(seconds: float) -> None:
    _active()[1][_DEADLINE_US] = max(1, int(seconds * 1e6))


def deadline() -> float:
    return _active()[1][_DEADLINE_US] / 1e6


def set_info(**info: object) -> None:
    """What a watcher needs to name a call (protocol, FMU names, h, the log): merged, as JSON."""
    page, words = _active()
    merged = {**read_info(), **info}
    data = json.dumps(merged, default=str).encode()[: PAGE - _INFO_AT]
    page[_INFO_AT:_INFO_AT + len(data)] = data
    words[_INFO_LEN] = len(data)


def read_info() -> dict:
    page, words = _active()
    n = words[_INFO_LEN]
    if not 0 < n <= PAGE - _INFO_AT:
        return {}
    try:
        info = json.loads(bytes(page[_INFO_AT:_INFO_AT + n]))
    except ValueError:
        return {}
    return info if isinstance(info, dict) else {}


def mark_done() -> None:
    _active()[1][_DONE] = 1


def done() -> bool:
    return _active()[1][_DONE] == 1


def mark_hung(value: int) -> None:
    """The process's own watchdog stopped it in this call (after finishing what it could)."""
    _active()[1][_HUNG] = value


def hung() -> int:
    return _active()[1][_HUNG]


def reset() -> None:
    """A fresh record for the next supervised work (its deadline kept)."""
    words = _active()[1]
    for index in (_NOW, _DONE, _INFO_LEN, _HUNG):
        words[index] = 0


def describe(call: Call, info: dict | None = None) -> str:
    """'agent 2: protocol x:Y, step() at step 300 (t = 0.3 s)' and the like."""
    info = read_info() if info is None else info
    if call.call == IMPORT:
        return f"protocol {info.get('protocol', '?')}, the import of its module {when(call.step)}"
    if call.kind == AGENT:
        who = f"agent {call.node}: protocol {info.get('protocol', '?')}"
    else:
        plants = info.get("plants") or {}
        fmu = plants.get(str(call.node)) if isinstance(plants, dict) else None
        who = f"plant of agent {call.node}" + (f" ({fmu})" if fmu else "")
    return f"{who}, {call.name} {when(call.step, info.get('h'))}"


def when(step: int, h: object = None) -> str:
    if step == BEFORE_START:
        return "before step 0"
    if step == SAMPLING:
        return "in the sampling check (before the run)"
    if step == AFTER_RUN:
        return "after the run"
    at = f" (t = {step * h:g} s)" if isinstance(h, int | float) else ""
    return f"at step {step}{at}"
