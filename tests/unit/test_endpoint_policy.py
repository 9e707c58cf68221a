"""Which endpoints stay on this machine (orchestrator/bus/policy.py): by address, not by spelling.

`is_loopback` used to be a prefix match: 'tcp/127.evil.example:7447' and 'ws/127.x.y' passed
as loopback, and 'vsock/' (a link between a virtual machine and its host) counted as local,
so plain, unauthenticated TCP to another machine was let through without --insecure.
"""

from __future__ import annotations

import signal

import pytest

from orchestrator.bus.policy import EndpointRefused, check_endpoint, is_local, is_loopback

LOOPBACK = ["tcp/127.0.0.1:7447", "tcp/127.255.3.4:7447", "udp/127.0.0.1:7447", "tcp/[::1]:7447",
            "tcp/::1", "tcp/[::ffff:127.0.0.1]:7447", "tcp/localhost:7447", "tcp/LocalHost:7447",
            "tcp/127.0.0.1:7447?iface=lo", "ws/127.0.0.1:8080", "tcp/[::1%lo]:7447"]
REMOTE = ["tcp/127.evil.example:7447", "ws/127.x.y", "tcp/127.0.0.1.nip.io:7447", "tcp/localhost.evil:7447",
          "tcp/10.0.0.1:7447", "tcp/0.0.0.0:7447", "tcp/[::]:7447", "tcp/192.168.1.2:7447",
          "tcp/evil-127.0.0.1:7447", "quic/example.org:7447", "tcp/[::ffff:10.0.0.1]:7447"]


@pytest.mark.parametrize("endpoint", LOOPBACK)
def test_loopback_addresses(endpoint: str) -> None:
    assert is_loopback(endpoint) and is_local(endpoint)
    check_endpoint(endpoint, None)  # plain tcp on loopback is allowed


@pytest.mark.parametrize("endpoint", REMOTE)
def test_anything_else_is_another_machine(endpoint: str) -> None:
    assert not is_loopback(endpoint) and not is_local(endpoint)
    with pytest.raises(EndpointRefused, match="refusing unauthenticated"):
        check_endpoint(endpoint, None)
    check_endpoint(endpoint, None, insecure=True)  # what --insecure is for


def test_unix_sockets_are_local_vsock_is_not() -> None:
    assert is_local("unixsock-stream//tmp/cosim.sock")
    assert is_local("unixpipe/cosim")
    assert not is_local("vsock/2:7447")  # VMADDR_CID_HOST: the virtual machine's host
    with pytest.raises(EndpointRefused):
        check_endpoint("vsock/2:7447", None)


@pytest.mark.parametrize("endpoint", ["tcp/127.evil.example:7447", "ws/127.x.y"])
def test_a_lookalike_endpoint_is_refused_by_the_command_line(endpoint: str,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    from orchestrator.cli import main

    handler = signal.getsignal(signal.SIGTERM)  # the process commands install their own
    try:
        assert main(["leader", "default", "--endpoint", endpoint]) == 2  # before any session opens
    finally:
        signal.signal(signal.SIGTERM, handler)
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and f"--endpoint {endpoint}: refusing unauthenticated" in lines[0]
