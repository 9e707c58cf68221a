"""What the project's skeleton costs against the minimal pattern (orchestrator/bench/minimal.py).

Two measures, both in CPU per step:

- `skeleton_pairs`: the bare run (orchestrator/bench/bare.py) and the minimal pattern's variants,
  interleaved, with every process's CPU per step from /proc (orchestrator/bench/cpu.py); the
  ratio of steps/s bare / minimal, and each part as the difference of two variants' totals;
- `part_costs`: each part of a message's path through our code, timed in this process alone
  with `time.process_time` over many repetitions (the least of several tries: what the CPU
  needs, not what a loaded machine adds), times the messages a step at N followers has.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import orjson
import zenoh

from orchestrator.bench.minimal import minimal_lockstep
from orchestrator.bench.pairs import interleaved, median, median_cpu
from orchestrator.bench.runs import lockstep

# (name, the minimal pattern's options); "bare" is the project's bare run
VARIANTS: dict[str, dict[str, Any]] = {
    "minimal": {},
    "minimal_attachment": {"attachment": True},
    "minimal_no_codec": {"codec": False},
    "minimal_recorder_counts": {"recorder": "count"},
    "minimal_no_recorder": {"recorder": None},
}
# a part's cost: the first variant's total CPU per step less the second's
PARTS = {
    "attachment (a nonce on every put, checked on every take)": ("minimal_attachment", "minimal"),
    "codec (orjson out and in)": ("minimal", "minimal_no_codec"),
    "the recorder's decoding of every message": ("minimal", "minimal_recorder_counts"),
    "the recorder's copy of every message (subscription, channel)": ("minimal_recorder_counts",
                                                                      "minimal_no_recorder"),
    "the rest of the project's skeleton (mailbox, participant, nonce checks, counts, its recorder)":
        ("bare", "minimal_attachment"),
}


def skeleton_pairs(scenario: Path, steps: int, work: Path, rounds: int) -> dict[str, Any]:
    """The bare run against the minimal pattern and its variants, ``rounds`` interleaved rounds."""
    runs: dict[str, Callable[[], dict[str, Any]]] = {
        "bare": lambda: lockstep(scenario, steps, work, "router", bare=True)}
    for name, options in VARIANTS.items():
        runs[name] = lambda options=options: minimal_lockstep(scenario, steps, work, **options)
    results = interleaved(runs, rounds)
    ratios = [b["steps_per_s"] / m["steps_per_s"] for b, m in zip(results["bare"], results["minimal"],
                                                                   strict=True)]
    summary: dict[str, Any] = {
        "rounds": rounds, "steps": steps,
        "bare_over_minimal": median(ratios), "ratios": ratios,
        "steps_per_s": {name: median([r["steps_per_s"] for r in rs]) for name, rs in results.items()},
        "cpu_us_per_step": {name: median_cpu([r["cpu_us_per_step"] for r in rs])
                            for name, rs in results.items()},
    }
    totals = {name: [r["cpu_us_per_step"].get("total") for r in rs] for name, rs in results.items()}
    parts = {}
    for part, (more, less) in PARTS.items():
        differences = [a - b for a, b in zip(totals[more], totals[less], strict=True)
                       if a is not None and b is not None]
        parts[part] = median(differences) if differences else None
    summary["parts_us_per_step"] = parts
    return summary


def _least_us(body: Callable[[], None], repeat: int, tries: int = 5) -> float:
    """CPU µs of one ``body()``: the least over ``tries`` of ``repeat`` calls."""
    best = float("inf")
    for _ in range(tries):
        began = time.process_time()
        for _ in range(repeat):
            body()
        best = min(best, (time.process_time() - began) / repeat)
    return 1e6 * best


def part_costs(followers: int = 5, samples: int = 20_000) -> dict[str, Any]:
    """µs of CPU each part of our per-message path takes, alone in this process, and per step."""
    from orchestrator.bench.bare import _F, _Q, _QD, _U
    from orchestrator.bus.codec import control_message, encode, state_message
    from orchestrator.bus.mailbox import Inbox, Outbox
    from orchestrator.errors import signals_deferred

    control = {"step": 7, "t": 0.007, "u": _U, "e1": _Q, "e2": _QD, "r": _F, "f_hat": _U, "W": [_U] * 10,
               "links": [{"from": 2, "fate": "delivered", "age": 0}]}
    state = {"step": 7, "t": 0.007, "q": _Q, "qd": _QD}
    control_bytes, state_bytes = encode(control), encode(state)
    counts = {"k": 0}

    def counted() -> None:
        with signals_deferred:
            counts["k"] += 1

    costs = {
        "encode_state_us": _least_us(lambda: encode(state), samples),
        "encode_control_us": _least_us(lambda: encode(control), samples),
        "decode_state_checked_us": _least_us(lambda: state_message(state_bytes), samples),
        "decode_control_checked_us": _least_us(lambda: control_message(control_bytes), samples),
        "decode_control_plain_us": _least_us(lambda: orjson.loads(control_bytes), samples),
        "count_us": _least_us(counted, samples),
    }
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(config)
    try:
        costs.update(_session_costs(session, Inbox, Outbox, state_bytes, samples))
    finally:
        session.close()
    # a step at N followers: N + 2 puts and N controls taken (orchestrator), 1 put and 1 take
    # (leader), 2 puts and 1 + in-links + pinning takes per agent (2 in-links on the bench's ring)
    puts, takes = 3 * followers + 3, 4 * followers + 1 + 1
    costs["puts_per_step"], costs["takes_per_step"] = puts, takes
    costs["mailbox_per_step_us"] = takes * (costs["inbox_take_us"] - costs["channel_take_us"])
    costs["attachment_per_step_us"] = (puts * (costs["put_attachment_us"] - costs["put_plain_us"])
                                       + takes * costs["read_attachment_us"])
    costs["counts_per_step_us"] = puts * costs["count_us"]
    return costs


def _session_costs(session: zenoh.Session, inbox_class: Any, outbox_class: Any, payload: bytes,
                   samples: int) -> dict[str, float]:
    """Puts (with and without an attachment) and takes (a raw FIFO channel against our Inbox),
    on one session's local delivery: no socket, only the code either side of it."""
    key = "bench/skeleton/state"
    publisher = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    nonce = b"0123456789abcdef"
    costs = {"put_plain_us": _least_us(lambda: publisher.put(payload), samples),
             "put_attachment_us": _least_us(lambda: publisher.put(payload, attachment=nonce), samples)}
    subscriber = session.declare_subscriber(key, zenoh.handlers.FifoChannel(1 << 17))
    for _ in range(samples):
        publisher.put(payload, attachment=nonce)
    began = time.process_time()
    taken = 0
    while (sample := subscriber.try_recv()) is not None:
        sample.payload.to_bytes()
        taken += 1
    costs["channel_take_us"] = 1e6 * (time.process_time() - began) / max(1, taken)
    for _ in range(samples):
        publisher.put(payload, attachment=nonce)
    began = time.process_time()
    read = 0
    while (sample := subscriber.try_recv()) is not None:
        sample.payload.to_bytes()
        attachment = sample.attachment
        if attachment is not None:
            attachment.to_bytes()
        read += 1
    with_attachment = 1e6 * (time.process_time() - began) / max(1, read)
    costs["read_attachment_us"] = with_attachment - costs["channel_take_us"]
    subscriber.undeclare()
    inbox = inbox_class(session)
    inbox.subscribe(key, hot=True)
    outbox = outbox_class(session, nonce)
    for _ in range(samples):
        outbox.put(key, payload)
    began = time.process_time()
    got = 0
    while inbox.get(timeout=0.0, expect=key) is not None:
        got += 1
    costs["inbox_take_us"] = 1e6 * (time.process_time() - began) / max(1, got)
    costs["outbox_put_us"] = _least_us(lambda: outbox.put(key + "x", payload), samples)
    inbox.close()
    outbox.close()
    publisher.undeclare()
    return costs
