"""Another user of the machine who found a run's TCP port (`ss -ltn`) and has no password.

``python -m tests.helpers.outsider PORT [FLOOD]``: as soon as 127.0.0.1:PORT listens, opens
FLOOD connections (default 1000) that each send random bytes, then one idle connection (that
sends nothing) every half second, holding every one of them open until killed. Real sockets,
no Zenoh: what the router sees is what such a user would send. It says what it did on stdout,
one line per stage, so that a test can tell that the attack really happened.
"""

from __future__ import annotations

import os
import resource
import socket
import sys
import time

IDLE_EVERY_S = 0.5
WAIT_FOR_LISTENER_S = 120.0


def listening(port: int) -> bool:
    """Whether a socket of this machine listens on ``port`` (as `ss -ltn` tells, from /proc)."""
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = open(table).read().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            if fields[3] == "0A" and int(fields[1].rsplit(":", 1)[1], 16) == port:  # 0A: LISTEN
                return True
    return False


def main(port: int, flood: int) -> None:
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    resource.setrlimit(resource.RLIMIT_NOFILE, (min(hard, max(soft, flood + 1024)), hard))
    deadline = time.monotonic() + WAIT_FOR_LISTENER_S
    while not listening(port):
        if time.monotonic() > deadline:
            print("no listener", flush=True)
            return
        time.sleep(0.005)
    held: list[socket.socket] = []
    for _ in range(flood):
        connection = socket.create_connection(("127.0.0.1", port), timeout=5)
        connection.sendall(os.urandom(64))
        held.append(connection)
    print(f"flooded {len(held)}", flush=True)
    idle = 0
    while True:
        time.sleep(IDLE_EVERY_S)
        try:
            held.append(socket.create_connection(("127.0.0.1", port), timeout=5))
        except OSError:
            continue  # the run is over: nobody listens any more
        idle += 1
        print(f"idle {idle}", flush=True)


OTHER_USER = "cosim-outsider"  # a local account of its own, made by the tests that need one


def other_user() -> str:
    """A second local user (useradd, no home, no password); the test is skipped where none can be made."""
    import pwd
    import subprocess

    import pytest

    if os.geteuid() != 0:
        pytest.skip("acting as another local user needs root (useradd, runuser)")
    try:
        pwd.getpwnam(OTHER_USER)
    except KeyError:
        made = subprocess.run(["useradd", "--no-create-home", "--shell", "/bin/sh", OTHER_USER],
                              capture_output=True, text=True)
        if made.returncode != 0 and "already exists" not in made.stderr:
            pytest.skip(f"cannot add a local user here: {made.stderr.strip()}")
    return OTHER_USER


def as_user(user: str, command: str, timeout: float = 120.0) -> str:
    """`command` run by ``sh`` as ``user`` (runuser); its stdout and stderr."""
    import subprocess

    done = subprocess.run(["runuser", "-u", user, "--", "sh", "-c", command], capture_output=True,
                          text=True, timeout=timeout, cwd="/")
    return done.stdout + done.stderr


if __name__ == "__main__":
    main(int(sys.argv[1]), int(sys.argv[2]) if len(sys.argv) > 2 else 1000)
