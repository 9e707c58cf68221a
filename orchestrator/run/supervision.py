"""User code under a deadline, in the modes that run it in one process: `cosim reference`,
`cosim validate` and a sweep point run their work in a forked child and watch it from here.

In one process, a plug-in that spins in C, an FMU that segfaults, calls ``exit(0)`` in its
``doStep`` or sleeps for ever cannot be stopped or survived; a parent can do both. The child
is the same program (fork: no Zenoh session exists in these modes, and no import is repeated),
so its numbers are those of the process itself, bit for bit. It records each call of user code
it makes (`agents.usercode`); here the parent wakes every `POLL_S` and reads the record:

- a call that has not returned within ``simulation.step_deadline``: its stacks are dumped
  (faulthandler, to the child's log), the child is killed, and the failure is one line;
- a child that dies inside a call: the line names the call, the step and how it died;
- a child that exits without having finished (an FMU's ``exit(0)``): the same, never a success.

SIGTERM and SIGINT are passed on to the child, which stops as the command does in-process
(its `finally` blocks finish the trace); a second one kills it at once.
"""

from __future__ import annotations

import codecs
import faulthandler
import io
import os
import pickle
import select
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any, TypeVar

from agents import usercode
from orchestrator.errors import Terminated, signals_deferred

T = TypeVar("T")
POLL_S = 0.05  # how often the record is read: a hang is seen within this of its deadline
PARENT_GRACE_S = 3.0  # the parent kills a hung child only if the child's own watchdog could not act
DUMP_GRACE_S = 0.5  # after asking the child for its stacks, before killing it
# what the child's watchdog runs on a hang, before it ends the child: finish the trace (the main
# thread is inside the user's call, so the writer is idle); (line, call) -> None
_hang_hooks: list[Callable[[str, usercode.Call], None]] = []
# the pipe ends of every supervised child of this process (threads supervise at once): a child
# closes those of the others, or a reader would wait for an end another child holds open
_supervision_fds: set[int] = set()
_fds_lock = threading.Lock()


@contextmanager
def on_hang(hook: Callable[[str, usercode.Call], None]) -> Iterator[None]:
    """While the block runs, ``hook(line, call)`` finishes what it can if a call hangs."""
    _hang_hooks.append(hook)
    try:
        yield
    finally:
        _hang_hooks.remove(hook)


class UserCodeFailed(Exception):
    """User code hung past its deadline or ended the process it ran in; the message is the line."""

    def __init__(self, line: str, call: usercode.Call | None) -> None:
        super().__init__(line)
        self.call = call
        self.interrupted = False  # by SIGTERM or SIGINT, passed on to the child, which then died
        self.elapsed_s = 0.0  # wall seconds from the child's start to its end


class _RemoteTraceback(Exception):
    def __init__(self, text: str) -> None:
        super().__init__(text)

    def __str__(self) -> str:
        return self.args[0]


def _signal_name(number: int) -> str:
    try:
        return signal.Signals(number).name
    except ValueError:
        return f"signal {number}"


def _stack_file() -> Any:
    """Where faulthandler writes stacks: stderr, or the process's real stderr when stderr is
    not a file (the command called in-process, its output captured: faulthandler needs a file
    descriptor, and without one the work would end before it began)."""
    try:
        sys.stderr.fileno()
        return sys.stderr
    except (AttributeError, OSError, ValueError):
        return sys.__stderr__


class _Relay:
    """A stream of this process that a caller replaced (pytest's capture, a notebook's cell
    output, ``redirect_stdout``): the child's writes to it come back through a pipe and are
    written to it here. Without it they would go to the child's copy of the object, and be
    lost. A stream left as the process's own (a terminal, a file) needs none: the child
    writes to the same file descriptor."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.read_fd, self.write_fd = os.pipe()
        self._decoder = codecs.getincrementaldecoder("utf-8")(errors="replace")

    @staticmethod
    def needed() -> list[_Relay]:
        return [_Relay(name) for name in ("stdout", "stderr")
                if getattr(sys, name) is not getattr(sys, f"__{name}__")]

    def attach_in_child(self) -> None:
        stream = io.TextIOWrapper(os.fdopen(self.write_fd, "wb"), encoding="utf-8",
                                  errors="backslashreplace", line_buffering=True)
        setattr(sys, self.name, stream)

    def pass_on(self, data: bytes) -> None:
        target = getattr(sys, self.name)
        target.write(self._decoder.decode(data, final=not data))
        target.flush()

    def drain(self) -> None:
        """What the child left in the pipe, without waiting for an end that a grandchild
        holding the pipe could delay for ever."""
        os.set_blocking(self.read_fd, False)
        try:
            while data := os.read(self.read_fd, 1 << 16):
                self.pass_on(data)
        except BlockingIOError:
            pass
        self.pass_on(b"")


def _release(held: set[signal.Signals] | None) -> None:
    """The signal mask as it was before `_supervise` held SIGTERM and SIGINT back (None: it did not)."""
    if held is not None:
        signal.pthread_sigmask(signal.SIG_SETMASK, held)


def _child(work: Callable[[], Any], write_fd: int, ignore_sigint: bool,
           held: set[signal.Signals] | None = None) -> None:
    """Run ``work`` and send what it returned or raised; never returns. ``held``: the signal
    mask to go back to once its own handlers are in place (the parent held SIGTERM and SIGINT
    back across the fork)."""
    status = 1
    raised = [False]

    def once(signum: int, _frame: Any) -> None:  # the first SIGTERM/SIGINT stops the work, in order
        if signals_deferred.defer(signum) or raised[0]:
            return
        raised[0] = True
        raise KeyboardInterrupt if signum == signal.SIGINT else Terminated(f"signal {signum}")

    try:
        signal.signal(signal.SIGTERM, once)
        signal.signal(signal.SIGINT, signal.SIG_IGN if ignore_sigint else once)  # a pool's worker
        _release(held)
        stacks = _stack_file()
        faulthandler.enable(file=stacks, all_threads=True)
        faulthandler.register(signal.SIGUSR1, file=stacks, all_threads=True)
        start_watchdog()
        try:
            payload = pickle.dumps(("ok", work()))
        except BaseException as exc:  # noqa: BLE001 - every ending goes back to the parent
            text = "".join(traceback.format_exception(exc))
            try:
                payload = pickle.dumps(("raised", exc, text))
                pickle.loads(payload)  # an exception whose __init__ takes other arguments fails here
            except Exception:  # noqa: BLE001 - an exception that does not pickle
                payload = pickle.dumps(("raised", RuntimeError(f"{type(exc).__name__}: {exc}"), text))
        usercode.mark_done()
        view = memoryview(payload)
        while view:
            view = view[os.write(write_fd, view):]
        status = 0
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(status)  # no atexit, no wait for threads a plug-in left running


@contextmanager
def user_code_log(path: Path, keep_empty: bool = True) -> Iterator[IO[str]]:
    """PATH (appended to) as where the stacks of user code that hangs or crashes go
    (faulthandler) and where the caller writes tracebacks; removed at the end if nothing was
    written to it and not ``keep_empty``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND | os.O_NOFOLLOW, 0o644)
    log = os.fdopen(fd, "a", buffering=1)
    faulthandler.enable(file=log, all_threads=True)
    faulthandler.register(signal.SIGUSR1, file=log, all_threads=True)
    usercode.set_info(log=str(path))
    try:
        yield log
    finally:
        stacks = _stack_file()
        faulthandler.enable(file=stacks, all_threads=True)
        faulthandler.register(signal.SIGUSR1, file=stacks, all_threads=True)
        empty = log.tell() == 0
        log.close()
        if empty and not keep_empty:
            path.unlink(missing_ok=True)


def _hang_line(call: usercode.Call, info: dict) -> str:
    log = info.get("log")
    kept = f" (its stack is in {log})" if log else " (its stack is above)"
    return (f"{usercode.describe(call, info)} did not return within the {usercode.deadline():g} s "
            f"deadline (simulation.step_deadline); stopped{kept}")


def start_watchdog() -> None:
    """This process's own watch of its calls of user code (`_watchdog`), in a daemon thread."""
    threading.Thread(target=_watchdog, name="user-code deadline", daemon=True).start()


def _watchdog() -> None:
    """At a call's deadline: dump every thread's stack, let the hooks finish what they can (the
    trace, the run's end), say the line on stderr and end the process (the hung call cannot be
    unwound). A call of C code that releases the GIL (ctypes, fmpy) leaves this thread free."""
    last, since = 0, time.monotonic()
    while True:
        time.sleep(POLL_S)
        now, value = time.monotonic(), usercode.current()
        if value != last:
            last, since = value, now
            continue
        if not value or now - since <= usercode.deadline():
            continue
        call = usercode.decode(value)
        assert call is not None
        info = usercode.read_info()
        try:
            log_path = info.get("log")
            with open(log_path, "a") if log_path else open(os.dup(2), "w") as log:  # noqa: SIM115
                faulthandler.dump_traceback(file=log, all_threads=True)
            line = _hang_line(call, info)
            for hook in list(_hang_hooks):
                hook(line, call)
            if not _hang_hooks or info.get("say"):
                print(f"cosim {info.get('say') or 'process'}: {line}", file=sys.stderr, flush=True)
        finally:
            usercode.mark_hung(value)
            os._exit(1)


def run_supervised(work: Callable[[], T], on_failure: Callable[[UserCodeFailed], None] | None = None) -> T:
    """``work()`` in a forked child under the user-code deadline: what it returns, or what it
    raises, raised here; UserCodeFailed if it hung or died (``on_failure`` sees it first, with
    the record as the child left it: its out folder, its log).

    Threads may call it at once (a Dask worker runs sweep points in threads): each call has its
    own record page and pipes, and each child closes the pipes of the others."""
    record = usercode.new_record()
    watched = usercode.watch(record)
    try:
        return _supervise(work, record, on_failure)
    finally:
        usercode.watch(watched)


def _supervise(work: Callable[[], T], record: usercode.Record,
               on_failure: Callable[[UserCodeFailed], None] | None) -> T:
    sys.stdout.flush()
    sys.stderr.flush()
    with _fds_lock:
        read_fd, write_fd = os.pipe()
        relays = _Relay.needed()
        own = {read_fd, write_fd, *(fd for r in relays for fd in (r.read_fd, r.write_fd))}
        _supervision_fds.update(own)
        started = time.perf_counter()
        previous = {signum: signal.getsignal(signum) for signum in (signal.SIGTERM, signal.SIGINT)}
        # signals are forwarded from the main thread only: elsewhere (a Dask worker's thread runs
        # a sweep point) Python may not set handlers, and the interpreter's own take the signal
        forwarding = threading.current_thread() is threading.main_thread()
        # SIGTERM and SIGINT held back from the fork until each side has its handler: one that
        # came in between ended the parent alone and left the child stepping, holding the
        # caller's pipes (seen once in the suite: a Ctrl-C at `cosim reference`'s step 3)
        held = signal.pthread_sigmask(signal.SIG_BLOCK, set(previous)) if forwarding else None
        try:
            pid = os.fork()  # under the lock: no other thread is between its pipe() and its update
        except BaseException:
            _release(held)
            raise
    if pid == 0:  # the child: it never returns into the caller's code, whatever happens here
        try:
            usercode.adopt(record)
            for fd in _supervision_fds - {write_fd, *(r.write_fd for r in relays)}:
                os.close(fd)  # its own read ends, and every pipe of another thread's child
            for relay in relays:
                relay.attach_in_child()
        except BaseException:  # noqa: BLE001 - the parent names the exit
            os._exit(1)
        _child(work, write_fd, ignore_sigint=previous[signal.SIGINT] is signal.SIG_IGN, held=held)
    signals: list[int] = []

    def forward(signum: int, _frame: Any) -> None:
        if previous[signum] is signal.SIG_IGN:
            return  # this process ignores it (a sweep's pool worker): so does its child
        signals.append(signum)
        try:
            os.kill(pid, signum if len(signals) == 1 else signal.SIGKILL)
        except ProcessLookupError:
            pass

    if forwarding:
        for signum in previous:
            signal.signal(signum, forward)
    _release(held)  # one that came since the fork is forwarded now
    try:
        with _fds_lock:
            _supervision_fds.difference_update({write_fd, *(r.write_fd for r in relays)})
            os.close(write_fd)
            for relay in relays:
                os.close(relay.write_fd)
        payload, hung = _watch(pid, read_fd, relays)
        _, status = os.waitpid(pid, 0)
    finally:
        for relay in relays:
            relay.drain()
        with _fds_lock:
            _supervision_fds.difference_update({read_fd, *(r.read_fd for r in relays)})
            os.close(read_fd)
            for relay in relays:
                os.close(relay.read_fd)
        if forwarding:
            for signum, handler in previous.items():
                signal.signal(signum, handler)
    if payload and usercode.done():
        answer = pickle.loads(payload)
        if answer[0] == "ok":
            return answer[1]
        exc = answer[1]
        exc.__cause__ = _RemoteTraceback(f"\n\nin the supervised child:\n{answer[2]}")
        raise exc
    failure = _failure(status, hung, signals)
    failure.interrupted = bool(signals)
    failure.elapsed_s = time.perf_counter() - started
    if on_failure is not None:
        on_failure(failure)
    if signals:
        raise Terminated("signal") if signals[0] == signal.SIGTERM else KeyboardInterrupt
    raise failure


def _watch(pid: int, read_fd: int, relays: list[_Relay]) -> tuple[bytes, usercode.Call | None]:
    """Read the child's answer until it ends, passing on what it prints; kill it if a call
    overruns the deadline."""
    chunks: list[bytes] = []
    last, since = 0, time.monotonic()
    by_fd = {relay.read_fd: relay for relay in relays}
    while True:
        try:
            ready, _, _ = select.select([read_fd, *by_fd], [], [], POLL_S)
        except InterruptedError:
            ready = []
        for fd in [fd for fd in ready if fd in by_fd]:
            if data := os.read(fd, 1 << 16):
                by_fd[fd].pass_on(data)
            else:
                del by_fd[fd]  # its end: the rest of the relay is drained after the child
        if read_fd in ready:
            chunk = os.read(read_fd, 1 << 16)
            if not chunk:
                return b"".join(chunks), None
            chunks.append(chunk)
        now, value = time.monotonic(), usercode.current()
        if value != last:
            last, since = value, now
        elif value and now - since > usercode.deadline() + PARENT_GRACE_S:
            os.kill(pid, signal.SIGUSR1)  # faulthandler: every thread's stack, to its log
            time.sleep(DUMP_GRACE_S)
            os.kill(pid, signal.SIGKILL)
            return b"", usercode.decode(value)


def _failure(status: int, hung: usercode.Call | None, signals: list[int]) -> UserCodeFailed:
    info = usercode.read_info()
    log = info.get("log")
    kept = f" (its stack is in {log})" if log else " (its stack is above)"
    hung = hung or usercode.decode(usercode.hung())  # by the parent, or by the child's watchdog
    if hung is not None:
        return UserCodeFailed(_hang_line(hung, info), hung)
    call = usercode.decode(usercode.current())
    if signals:
        return UserCodeFailed(f"interrupted ({_signal_name(signals[0])}), then killed by a second "
                              "signal" + (f" in {usercode.describe(call, info)}" if call else ""), call)
    if os.WIFSIGNALED(status):
        how = f"died of {_signal_name(os.WTERMSIG(status))}{kept}"
    else:
        how = f"ended the process (exit code {os.WEXITSTATUS(status)}): a failure, not an end"
    if call is not None:
        return UserCodeFailed(f"{usercode.describe(call, info)}: {how}", call)
    return UserCodeFailed(f"the work process {how} outside user code", None)
