"""Several machines, simulated: network namespaces joined by veth links, a mutual-TLS bus.

One namespace per "host", each with its own network stack and address, joined
by a bridge in the hub:

    cosim-hub-PID  10.77.0.1  router (tls/10.77.0.1:7447), recorder, orchestrator
    cosim-h1-PID   10.77.0.2  leader, agents 1-2
    cosim-h2-PID   10.77.0.3  agents 3-5

Every process is started by hand (`ip netns exec NS python -m orchestrator.cli ...`,
as docs/MULTIHOST.md says), with a certificate per host signed by a
CA made for the test. The hostnames are the same in every namespace, so where
each process ran is recorded from `ip netns pids` while the run is going.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from orchestrator.trace.reader import read_metadata
from tests.helpers.certs import HostCert, have_openssl, make_ca, make_host_cert
from tests.helpers.cosim import REPO, cosim, plant_states

PYTHON = sys.executable
PORT = 7447  # inside the hub namespace: nothing else listens there
HUB_IP, H1_IP, H2_IP = "10.77.0.1", "10.77.0.2", "10.77.0.3"
ENDPOINT = f"tls/{HUB_IP}:{PORT}"
DURATION = "0.5"


def _netns_unavailable() -> str | None:
    if sys.platform != "linux":
        return "network namespaces are Linux only"
    if os.geteuid() != 0:
        return "needs root to create network namespaces (ip netns)"
    if shutil.which("ip") is None:
        return "the ip command (iproute2) is not installed"
    if not have_openssl():
        return "the openssl command is not installed"
    probe = f"cosim-probe-{os.getpid()}"
    made = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if made.returncode != 0:
        return f"ip netns add failed: {made.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


NETNS_UNAVAILABLE = _netns_unavailable()
needs_netns = pytest.mark.skipif(NETNS_UNAVAILABLE is not None, reason=NETNS_UNAVAILABLE or "")


def ip(*args: str) -> None:
    proc = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)
    if proc.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {proc.stderr.strip()}")


def netns_pids(ns: str) -> set[int]:
    out = subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True, timeout=30).stdout
    return {int(word) for word in out.split()}


@dataclass
class Network:
    hub: str
    h1: str
    h2: str
    certs: dict[str, HostCert]  # hub, h1, h2 (signed by the run's CA), intruder (another CA)
    ca: Path
    procs: list[subprocess.Popen[bytes]] = field(default_factory=list)

    @property
    def namespaces(self) -> list[str]:
        return [self.hub, self.h1, self.h2]

    def start(self, ns: str, argv: list[str], log: Path) -> subprocess.Popen[bytes]:
        """`ip netns exec NS ARGV` (ip execs ARGV in place: the pid is the process's own)."""
        with open(log, "wb") as stream:
            proc = subprocess.Popen(["ip", "netns", "exec", ns, *argv], cwd=REPO, stdout=stream,
                                    stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        self.procs.append(proc)
        return proc

    def cosim(self, ns: str, args: list[str], log: Path) -> subprocess.Popen[bytes]:
        return self.start(ns, [PYTHON, "-m", "orchestrator.cli", *args], log)

    def stop_all(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                proc.terminate()
        deadline = time.monotonic() + 10
        for proc in self.procs:
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)
        self.procs.clear()


def _wait_reachable(ns: str, host: str, port: int, timeout: float = 20.0) -> None:
    """A TCP connection from namespace NS to HOST:PORT succeeds (the link and the listener are up)."""
    probe = ("import socket,sys,time\n"
             f"end = time.monotonic() + {timeout}\n"
             "while True:\n"
             f"    try:\n        socket.create_connection(('{host}', {port}), 1).close(); break\n"
             "    except OSError:\n"
             "        if time.monotonic() > end: sys.exit(1)\n"
             "        time.sleep(0.1)\n")
    proc = subprocess.run(["ip", "netns", "exec", ns, PYTHON, "-c", probe], capture_output=True,
                          timeout=timeout + 10)
    assert proc.returncode == 0, f"{host}:{port} not reachable from {ns}"


@pytest.fixture(scope="module")
def network(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Network]:
    if NETNS_UNAVAILABLE is not None:
        pytest.skip(NETNS_UNAVAILABLE)
    tmp = tmp_path_factory.mktemp("certs")
    ca = make_ca(tmp / "ca")
    certs = {"hub": make_host_cert(ca, tmp / "hosts", "hub", [HUB_IP]),
             "h1": make_host_cert(ca, tmp / "hosts", "h1", [H1_IP]),
             "h2": make_host_cert(ca, tmp / "hosts", "h2", [H2_IP])}
    foreign = make_ca(tmp / "foreign", "not-the-run-ca")
    certs["intruder"] = make_host_cert(foreign, tmp / "foreign", "h1", [H1_IP])
    pid = os.getpid()
    net = Network(f"cosim-hub-{pid}", f"cosim-h1-{pid}", f"cosim-h2-{pid}", certs, ca[0])
    made: list[str] = []
    try:
        for ns in net.namespaces:
            ip("netns", "add", ns)
            made.append(ns)
            ip("-n", ns, "link", "set", "lo", "up")
        ip("-n", net.hub, "link", "add", "br0", "type", "bridge")
        ip("-n", net.hub, "addr", "add", f"{HUB_IP}/24", "dev", "br0")
        ip("-n", net.hub, "link", "set", "br0", "up")
        for index, (ns, address) in enumerate([(net.h1, H1_IP), (net.h2, H2_IP)], start=1):
            ip("-n", net.hub, "link", "add", f"port{index}", "type", "veth", "peer", "name", "eth0",
               "netns", ns)
            ip("-n", net.hub, "link", "set", f"port{index}", "master", "br0")
            ip("-n", net.hub, "link", "set", f"port{index}", "up")
            ip("-n", ns, "addr", "add", f"{address}/24", "dev", "eth0")
            ip("-n", ns, "link", "set", "eth0", "up")
        yield net
    finally:
        net.stop_all()
        for ns in made:
            for leftover in netns_pids(ns):  # only ever our own processes: the namespace is ours
                try:
                    os.kill(leftover, 9)
                except ProcessLookupError:
                    pass
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=30)


@pytest.fixture
def hosts(network: Network) -> Iterator[Network]:
    """The namespaces, with whatever a test started there stopped after it, even when it failed."""
    try:
        yield network
    finally:
        network.stop_all()


def start_router(net: Network, log: Path, record: list[str] | None = None) -> subprocess.Popen[bytes]:
    """`cosim router` on the hub; ``record``: the options that make it record a run as well."""
    router = net.cosim(net.hub, ["router", "--listen", ENDPOINT, *(record or []),
                                 *net.certs["hub"].options()], log)
    for ns in (net.h1, net.h2):
        _wait_reachable(ns, HUB_IP, PORT)
    assert router.poll() is None, log.read_text()
    return router


def wait_for(proc: subprocess.Popen[bytes], timeout: float, log: Path) -> int:
    try:
        return proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        raise AssertionError(f"{proc.args} still running after {timeout} s:\n"
                             f"{log.read_text()[-3000:]}") from None


@needs_netns
def test_tls_run_across_namespaces_equals_reference(hosts: Network, tmp_path: Path) -> None:
    net, logs, out = hosts, tmp_path / "logs", tmp_path / "run"
    logs.mkdir()
    run_id = f"mh{os.getpid()}"
    common = ["default", "--run-id", run_id, "--endpoint", ENDPOINT, "--duration", DURATION]
    # every process logs in with its own password (docs/MULTIHOST.md, "Passwords")
    credentials = tmp_path / "credentials"
    cosim("credentials", "default", "--out", str(credentials))
    # the recorder runs in the router's process, on its session (no socket crossing per message)
    router = start_router(net, logs / "router.log", record=["--record", str(out), "default", "--run-id",
                                                            run_id, "--duration", DURATION,
                                                            "--users", str(credentials / "users")])
    placement = {"leader": net.h1, "agent-1": net.h1, "agent-2": net.h1,
                 "agent-3": net.h2, "agent-4": net.h2, "agent-5": net.h2, "orchestrator": net.hub}
    host_of = {net.hub: "hub", net.h1: "h1", net.h2: "h2"}
    procs: dict[str, subprocess.Popen[bytes]] = {}
    for name, ns in placement.items():
        command = {"leader": ["leader", *common], "orchestrator": ["orchestrator", *common]}.get(
            name, ["agent", *common, "--id", name.removeprefix("agent-")])
        login = ["--password-file", str(credentials / f"{name}.password")]
        procs[name] = net.cosim(ns, [*command, *net.certs[host_of[ns]].options(), *login],
                                logs / f"{name}.log")

    # where every process runs, seen from the namespaces while the run is going
    seen: dict[str, set[int]] = {ns: set() for ns in net.namespaces}
    orchestrator = procs["orchestrator"]
    deadline = time.monotonic() + 120
    while orchestrator.poll() is None and time.monotonic() < deadline:
        for ns in net.namespaces:
            seen[ns] |= netns_pids(ns)
        time.sleep(0.3)
    code = wait_for(orchestrator, 1, logs / "orchestrator.log")
    assert code == 0, (logs / "orchestrator.log").read_text()[-3000:]
    for name, proc in procs.items():  # every process of the run exits by itself
        assert wait_for(proc, 30, logs / f"{name}.log") == 0, (logs / f"{name}.log").read_text()[-3000:]
    deadline = time.monotonic() + 30  # the recorder finishes once everyone's counts are in
    while "recorded:" not in (logs / "router.log").read_text() and time.monotonic() < deadline:
        time.sleep(0.2)
    router.terminate()
    assert wait_for(router, 10, logs / "router.log") in (0, 143)

    for name, proc in procs.items():
        assert proc.pid in seen[placement[name]], f"{name} was not seen in {placement[name]}"
        others = [ns for ns in net.namespaces if ns != placement[name] and proc.pid in seen[ns]]
        assert others == [], f"{name} seen in {others}"
    assert router.pid in seen[net.hub]

    trace = out / "trace.mcap"
    participants = read_metadata(trace)["participants"]
    assert {p["name"]: p["pid"] for p in participants} == {**{n: p.pid for n, p in procs.items()},
                                                            "recorder": router.pid}
    assert json.loads((out / "recording.json").read_text())["complete"] is True

    cosim("reference", "default", "--duration", DURATION, "--out", str(tmp_path / "ref"))
    reference = plant_states(tmp_path / "ref" / "trace.mcap")
    assert len(reference) == 5 * round(float(DURATION) / 0.001)
    assert plant_states(trace) == reference  # bit for bit, every node and step

    for ns in net.namespaces:  # every process is gone
        assert netns_pids(ns) == set(), f"{ns} still holds {netns_pids(ns)}"


ENTRIES = {"module": [PYTHON, "-m", "orchestrator.cli"],  # as the namespaced processes are started
           "script": [str(Path(PYTHON).parent / "cosim")]}


def refused_line(argv: list[str], capsys: pytest.CaptureFixture[str], entry: str = "in-process") -> str:
    """Run `cosim ARGV` (a subprocess per ENTRIES, or in this process); assert exit 2 and one line."""
    if entry in ENTRIES:
        proc = subprocess.run([*ENTRIES[entry], *argv], cwd=REPO, capture_output=True, text=True,
                              timeout=60, stdin=subprocess.DEVNULL)
        code, stderr = proc.returncode, proc.stderr
    else:
        from orchestrator.cli import main

        handler = signal.getsignal(signal.SIGTERM)  # the process commands install their own
        try:
            code = main(argv)
        finally:
            signal.signal(signal.SIGTERM, handler)
        stderr = capsys.readouterr().err
    assert code == 2, stderr
    assert "Traceback" not in stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    return lines[0]


LEADER_TCP = ["leader", "default", "--endpoint", f"tcp/{HUB_IP}:{PORT}"]
ROUTER_TCP = ["router", "--listen", f"tcp/{HUB_IP}:{PORT}"]


@pytest.mark.parametrize("argv, entry", [
    (LEADER_TCP, "module"), (LEADER_TCP, "script"), (ROUTER_TCP, "module"), (ROUTER_TCP, "script"),
    (["agent", "default", "--id", "2", "--endpoint", f"tcp/{HUB_IP}:{PORT}"], "in-process"),
    (["orchestrator", "default", "--endpoint", f"tcp/{HUB_IP}:{PORT}"], "in-process"),
    (["record", "default", "--out", "/nonexistent/out", "--endpoint", f"tcp/{HUB_IP}:{PORT}"], "in-process"),
    (["router", "--listen", f"tcp/0.0.0.0:{PORT}"], "in-process"),
], ids=["leader-module", "leader-script", "router-module", "router-script", "agent", "orchestrator",
        "record", "router-any"])
def test_plain_tcp_off_loopback_is_refused(argv: list[str], entry: str,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    # refused before any session opens or anything is loaded: nothing is dialled or bound
    line = refused_line(argv, capsys, entry)
    assert f"tcp/{argv[-1].split('/', 1)[1]}" in line and "--insecure" in line and "tls/" in line


@pytest.mark.parametrize("argv, problem", [
    (["leader", "default", "--endpoint", f"tls/{HUB_IP}:{PORT}"], "needs --tls-ca, --tls-cert and --tls-key"),
    (["router", "--listen", f"tls/{HUB_IP}:{PORT}", "--tls-ca", "ca.pem"], "--tls-cert, --tls-key missing"),
    (["leader", "default", "--endpoint", f"tls/{HUB_IP}:{PORT}", "--tls-ca", "/nonexistent/ca.pem",
      "--tls-cert", "/nonexistent/c.pem", "--tls-key", "/nonexistent/k.pem"],
     "--tls-ca /nonexistent/ca.pem: cannot read it"),
], ids=["no-certs", "some-certs", "unreadable"])
def test_tls_endpoint_without_usable_certificates_is_refused(argv: list[str], problem: str,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    assert problem in refused_line(argv, capsys)


def test_key_that_does_not_fit_its_certificate_is_refused(tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    if not have_openssl():
        pytest.skip("the openssl command is not installed")
    ca = make_ca(tmp_path / "ca")
    one = make_host_cert(ca, tmp_path, "one", [H1_IP])
    two = make_host_cert(ca, tmp_path, "two", [H2_IP])
    line = refused_line(["leader", "default", "--endpoint", f"tls/{HUB_IP}:{PORT}", "--tls-ca", str(one.ca),
                         "--tls-cert", str(one.cert), "--tls-key", str(two.key)], capsys)
    assert "does not fit" in line


@needs_netns
def test_insecure_lets_plain_tcp_through(hosts: Network, tmp_path: Path) -> None:
    log = tmp_path / "router.log"
    network = hosts
    router = network.cosim(network.hub, ["router", "--listen", f"tcp/{HUB_IP}:{PORT + 1}", "--insecure"], log)
    try:
        _wait_reachable(network.h1, HUB_IP, PORT + 1)
        assert router.poll() is None
    finally:
        router.terminate()
        wait_for(router, 10, log)
    assert "unauthenticated" in log.read_text()


WATCHER = """
import sys, time, zenoh
from pathlib import Path
from orchestrator.bus.session import open_session
from orchestrator.bus.policy import TlsFiles
endpoint, ca, cert, key = sys.argv[1:5]
session = open_session(endpoint, tls=TlsFiles(Path(ca), Path(cert), Path(key)))
def seen(sample):
    print(("alive " if sample.kind == zenoh.SampleKind.PUT else "gone ") + str(sample.key_expr), flush=True)
sub = session.liveliness().declare_subscriber("cosim-alive/**", seen, history=True)
print("ready", flush=True)
sys.stdin.read()  # until the test closes our stdin
sub.undeclare()
session.close()
"""


@needs_netns
def test_client_with_a_foreign_certificate_cannot_join(hosts: Network, tmp_path: Path) -> None:
    net = hosts
    router = start_router(net, tmp_path / "router.log")
    hub = net.certs["hub"]
    watcher = subprocess.Popen(["ip", "netns", "exec", net.hub, PYTHON, "-c", WATCHER, ENDPOINT,
                                str(hub.ca), str(hub.cert), str(hub.key)], cwd=REPO, stdin=subprocess.PIPE,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    net.procs.append(watcher)  # type: ignore[arg-type]
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(watcher.stdout.readline, "")), daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + 30
        while "ready\n" not in lines and time.monotonic() < deadline and watcher.poll() is None:
            time.sleep(0.05)
        assert "ready\n" in lines, watcher.stderr.read() if watcher.poll() is not None else "not ready"
        # the intruder trusts the run's CA (so it would accept the router) but its own
        # certificate is signed by another CA: the router's mutual TLS check must refuse it
        intruder = net.certs["intruder"]
        bad_options = ["--tls-ca", str(net.ca), "--tls-cert", str(intruder.cert),
                       "--tls-key", str(intruder.key)]
        bad = net.cosim(net.h1, ["leader", "default", "--run-id", "intruder", "--endpoint", ENDPOINT,
                                 *bad_options], tmp_path / "intruder.log")
        # the control: the same command with the host's proper certificate joins
        good = net.cosim(net.h2, ["leader", "default", "--run-id", "control", "--endpoint", ENDPOINT,
                                  *net.certs["h2"].options()], tmp_path / "control.log")
        assert wait_for(bad, 30, tmp_path / "intruder.log") == 1
        bad_lines = (tmp_path / "intruder.log").read_text().strip().splitlines()
        assert len(bad_lines) == 1 and "cannot open a Zenoh session" in bad_lines[0], bad_lines
        deadline = time.monotonic() + 30
        while not any("cosim-alive/control/" in line for line in lines) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert any(line.startswith("alive cosim-alive/control/") for line in lines), lines
        assert not any("intruder" in line for line in lines), lines
        good.terminate()
        wait_for(good, 15, tmp_path / "control.log")
    finally:
        watcher.stdin.close()
        try:
            watcher.wait(timeout=10)
        except subprocess.TimeoutExpired:
            watcher.kill()
        router.terminate()
        wait_for(router, 10, tmp_path / "router.log")
