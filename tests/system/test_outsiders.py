"""Another user of the machine, without a password, cannot stop or spoil a run.

`cosim run` on one machine listens on a Unix socket in a folder only its user may enter: no
other user can connect to it at all. With `--mesh` the peers also listen on loopback TCP,
mutual TLS: a connection without a certificate of the run's own CA gets nothing. With
`--port` it listens on loopback TCP, which every user can reach: there connections that never
log in (a flood of random bytes at the start, idle ones all through the run and its end) may
cost it time, never its result. Real sockets, real runs.
"""

from __future__ import annotations

import os
import socket
import ssl
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

from orchestrator.bus.session import free_loopback_port
from orchestrator.trace.reader import read_metadata
from tests.helpers.cosim import REPO, summary
from tests.helpers.runs import finish, pids_of, start_run, wait_until_stepping

NOBODY = 65534  # a user other than the run's


def _outsider(port: int) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "tests.helpers.outsider", str(port)], cwd=REPO,
                            stdout=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)


def _assert_complete(out: Path, steps: int) -> None:
    done = summary(out)
    assert done["error"] is None
    assert done["steps"] == steps
    recording = done["recording"]
    assert recording["complete"] is True and recording["published"] == recording["recorded"] > 0
    assert read_metadata(out / "trace.mcap")["end"]["steps"] == steps


def test_a_flood_and_idle_connections_on_the_tcp_port_leave_the_run_whole(tmp_path: Path,
                                                                        fmus: Path) -> None:
    port, out, run_id = free_loopback_port(), tmp_path / "run", f"outsiders{os.getpid()}"
    outsider = _outsider(port)
    try:
        proc = start_run(out, run_id, "--port", str(port), duration="2")
        code, err = finish(proc, timeout=300)
    finally:
        outsider.kill()
        said = outsider.communicate(timeout=30)[0].splitlines()
    # the attack happened: 1000 random-byte connections before anyone logged in, then idle ones
    assert said[:1] == ["flooded 1000"], said
    assert any(line.startswith("idle ") for line in said), said
    assert code == 0, err
    assert "Traceback" not in err
    _assert_complete(out, 2000)


def _option_of(pid: int, option: str = "--endpoint") -> str:
    argv = Path(f"/proc/{pid}/cmdline").read_bytes().decode().split("\0")
    return argv[argv.index(option) + 1]


def _tcp_listeners_of(pid: int, addresses: bool = False) -> list[int] | list[tuple[str, int]]:
    """The TCP ports process ``pid`` listens on (matching its sockets' inodes in /proc/net);
    ``addresses``: (address as /proc/net writes it, port) pairs."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    ports = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            fields = line.split()
            if fields[3] == "0A" and fields[9] in inodes:
                address, port = fields[1].rsplit(":", 1)
                ports.append((address, int(port, 16)) if addresses else int(port, 16))
    return ports  # type: ignore[return-value]


def _tls_without_a_certificate(port: int) -> str:
    """What an outsider gets that connects to a loopback port and shows no certificate (as
    anyone could; a certificate of the run's CA it cannot have): the handshake's error."""
    context = ssl.create_default_context()
    context.check_hostname = False
    context.verify_mode = ssl.CERT_NONE  # an outsider takes whatever it is shown
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=30) as raw, \
                context.wrap_socket(raw, server_hostname="localhost") as tls:
            tls.sendall(b"hello")
            answer = tls.recv(1)  # a TLS 1.3 server refuses a missing certificate after the handshake
            return "answered" if answer else "closed"
    except (ssl.SSLError, ConnectionError, TimeoutError) as exc:
        return type(exc).__name__


def _runnable_by_others(program: Path) -> bool:
    """Whether a user other than the owner may execute ``program`` (and enter every folder on its way)."""
    real = program.resolve()
    return all(folder.stat().st_mode & stat.S_IXOTH for folder in real.parents) and bool(
        real.stat().st_mode & stat.S_IXOTH)


def _interpreter_for_others() -> str | None:
    for candidate in (sys.executable, "/usr/bin/python3"):
        if Path(candidate).exists() and _runnable_by_others(Path(candidate)):
            return candidate
    return None


def _connect_as(uid: int, path: str, python: str) -> str:
    """What another user gets when connecting to the Unix socket at ``path``."""
    probe = ("import socket, sys\n"
             "s = socket.socket(socket.AF_UNIX)\n"
             "try:\n"
             "    s.connect(sys.argv[1]); print('connected')\n"
             "except OSError as exc:\n"
             "    print(type(exc).__name__)\n")
    done = subprocess.run([python, "-I", "-c", probe, path], capture_output=True, text=True,
                          timeout=60, user=uid, group=uid, extra_groups=[], cwd="/")
    return done.stdout.strip() or done.stderr.strip()


@pytest.mark.parametrize("mesh", [False, True], ids=["router", "mesh"])
def test_a_run_on_one_machine_listens_where_no_other_user_can_connect(
        tmp_path: Path, fmus: Path, mesh: bool) -> None:
    out, run_id = tmp_path / "run", f"private{os.getpid()}{int(mesh)}"
    proc = start_run(out, run_id, *(["--mesh"] if mesh else []), duration="2")
    try:
        pids = wait_until_stepping(out, run_id, timeout=120)
        endpoint = _option_of(pids["orchestrator"])
        scheme = endpoint.split("/", 1)[0]
        if mesh:  # the peers link to the router by TLS too; its socket is in their keys' folder
            assert scheme == "tls", endpoint
            folder = Path(_option_of(pids["orchestrator"], "--tls-key")).parent
        else:
            assert scheme == "unixsock-stream", endpoint
            folder = Path(endpoint.split("/", 1)[1]).parent
        path = str(folder / "router.sock")
        info = folder.stat()
        assert stat.S_IMODE(info.st_mode) == 0o700 and info.st_uid == os.getuid()
        files = sorted(p.name for p in folder.iterdir())
        assert "router.sock" in files
        assert "run" in pids
        if mesh:
            # each peer and the router (in the launcher, "run") listen on a loopback port of their
            # own, mutual TLS: the run's CA, whose key no file holds, signed a certificate for
            # each, kept in the same folder
            assert {"ca.pem", "router.pem", "orchestrator.key", "agent-1.key"} <= set(files), files
            assert stat.S_IMODE((folder / "agent-1.key").stat().st_mode) == 0o600
            for name, pid in pids.items():
                listening = _tcp_listeners_of(pid, addresses=True)
                assert len(listening) == 1, (name, listening)
                for address, port in listening:  # type: ignore[misc]
                    assert address == "0100007F", (name, address)  # 127.0.0.1
                    assert _tls_without_a_certificate(port) != "answered", name
        else:  # no process of the run, the launcher ("run") included, listens on a TCP port:
            # `ss -ltn` shows an outsider nothing
            for name, pid in pids.items():
                assert _tcp_listeners_of(pid) == [], name
        python = _interpreter_for_others()
        if os.getuid() == 0 and python is not None:  # another user cannot even connect
            assert _connect_as(NOBODY, path, python) == "PermissionError"
            with socket.socket(socket.AF_UNIX) as ours:  # while the run's own user can
                ours.connect(path)
    finally:
        code, err = finish(proc, timeout=300)
    assert code == 0, err
    _assert_complete(out, 2000)
    assert not folder.exists()  # removed with the run


def test_idle_connections_at_the_mesh_s_ports_from_their_first_moment_leave_the_run_whole(
        tmp_path: Path, fmus: Path) -> None:
    """An outsider who connects to each peer's TLS port as soon as it listens, and then says
    nothing (no TLS handshake, ever): the peers' own links are dialled beside those idle
    connections, and the run starts and ends whole."""
    out, run_id = tmp_path / "run", f"idlemesh{os.getpid()}"
    proc = start_run(out, run_id, "--mesh", duration="1")
    held: dict[int, socket.socket] = {}
    try:
        while proc.poll() is None:  # every listener of every process of the run, as it appears
            for pid in pids_of(run_id).values():
                try:
                    ports = _tcp_listeners_of(pid)
                except OSError:  # the process ended meanwhile
                    continue
                for port in ports:
                    if port not in held:  # type: ignore[operator]
                        held[port] = socket.create_connection(("127.0.0.1", port))  # type: ignore[index]
            time.sleep(0.01)  # looking again soon, not spinning: the run needs the cores
        code, err = finish(proc, timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
        for connection in held.values():
            connection.close()
    # the attack happened: the seven processes' ports and the router's (in the launcher)
    assert len(held) == 8, sorted(held)
    assert code == 0, err
    assert "Traceback" not in err
    _assert_complete(out, 1000)
