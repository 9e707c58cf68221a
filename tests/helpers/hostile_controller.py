"""A controller plug-in that misbehaves as its options say (tests/system/test_user_code.py).

``options = { do = "...", at = K }``: at step K, ``step()`` raises, hangs in Python or in C,
segfaults, returns a NaN, an array, a list or a huge int...; ``__init__`` and ``close()`` fail
when ``do`` names them. A PD law otherwise, so the steps before K are a run like any other.
"""

import ctypes
import os
import threading
import time

import numpy as np

LIBC = ctypes.CDLL(None)


def _spin_in_c() -> None:
    # inside C for good: usleep of 1000 s per call, the interpreter never runs in between
    while True:
        LIBC.usleep(1_000_000_000)


def _segfault() -> None:
    ctypes.string_at(0)


class Hostile:
    def __init__(self, setup):
        options = setup.control["options"]
        self.do, self.at, self.mark = options["do"], int(options.get("at", 0)), options.get("mark")
        if self.do == "init_raise":
            raise KeyError("k")
        if self.do == "init_hang":
            while True:
                pass
        if self.do == "thread":
            threading.Thread(target=time.sleep, args=(3600,), daemon=False).start()

    def step(self, obs):
        q, qd = obs.own
        held = [*obs.neighbours, *([obs.leader] if obs.leader else [])]
        e1 = sum(n.weight * (n.state[0] - q) for n in held)
        e2 = sum(n.weight * (n.state[1] - qd) for n in held)
        u = 10.0 * (e1 + 0.1 * e2)
        if obs.step == self.at:
            do = self.do
            if do == "raise":
                raise ValueError("boom")
            if do == "sysexit":
                raise SystemExit(3)
            if do == "hang":
                while True:
                    pass
            if do == "spin":
                _spin_in_c()
            if do == "segv":
                _segfault()
            if do == "exit":
                os._exit(0)
            if do == "mark":  # say that step K has run, then go on as a PD law
                open(self.mark, "w").close()
            if do == "nan":
                u = float("nan")
            if do == "array":
                return {"u": np.array([u])}
            if do == "list":
                return {"u": [u]}
            if do == "bigint_u":
                return {"u": 10 ** 400}
            if do == "bigint_signal":
                return {"u": u, "s": 10 ** 30}
            if do == "hugeint_signal":
                return {"u": u, "s": 10 ** 400}
        return {"u": u, "e1": e1, "e2": e2}

    def close(self):
        if self.do == "close_raise":
            raise RuntimeError("cannot close")
        if self.do == "close_hang":
            while True:
                pass
