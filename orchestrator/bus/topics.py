"""The topic contract: the only place a key of the bus is built or parsed.

Every message of run R is published under ``cosim/R/...``:

| key                          | kind            | owner (the only one who may publish it) |
|------------------------------|-----------------|------------------------------------------|
| ``cosim/R/clock``            | `clock`         | orchestrator |
| ``cosim/R/plant/<i>/state``  | `plant_state`   | orchestrator |
| ``cosim/R/plant/<i>/truth``  | `plant_truth`   | orchestrator (in the trace; on the bus as the bundle) |
| ``cosim/R/plant/truths``     | none: a bundle  | orchestrator (`orchestrator.bus.truths`) |
| ``cosim/R/leader/state``     | `leader_state`  | leader |
| ``cosim/R/agent/<i>/state``  | `agent_state`   | agent-<i> |
| ``cosim/R/agent/<i>/control``| `agent_control` | agent-<i> |
| ``cosim/R/plant/<i>/torque`` | `plant_torque`  | orchestrator: to plant i's device (docs/WIRE.md §8) |
| ``cosim/R/plant/<i>/latency``| `device_latency`| orchestrator: plant i's device, step by step |
| ``cosim/R/device/<i>/state`` | `device_state`  | plant-<i>: the device serving plant i |
| ``cosim/R/events/<process>`` | `event`         | <process> |
| ``cosim/R/count/<process>``  | `count`         | <process> |
| ``cosim/R/viz/<name>``       | none (derived)  | recorder: the trace writer makes them, never sent |

Liveliness tokens live apart, under ``cosim-alive/R/<process>/<nonce>``, and so
do the recorder's receipts of each process's counts, ``cosim-ack/R/<process>``
(owner: recorder), and the step −1 handshake, ``cosim-hello/R/<process>``
(owner: <process>); none is ever recorded. docs/ARCHITECTURE.md shows the step sequence.
Each key has one owner, so that the router can enforce who may publish it
(`orchestrator.bus.access`); that is why every process has its own events key.
Traces written before that have one ``cosim/R/events`` key; it still reads as
`event`, with no owner.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

ROOT = "cosim"
VIEWER = "viz"  # the viewer's channels: in traces and the live view, never on the bus
ALIVE_ROOT = "cosim-alive"
ACK_ROOT = "cosim-ack"  # the recorder's receipts of each publisher's counts (never recorded)
HELLO_ROOT = "cosim-hello"  # the step -1 handshake (orchestrator/bus/handshake.py; never recorded)

# (first part, last part) of a per-node key -> kind
_NODE_KINDS = {("plant", "state"): "plant_state", ("plant", "truth"): "plant_truth",
               ("agent", "state"): "agent_state", ("agent", "control"): "agent_control",
               ("plant", "torque"): "plant_torque", ("plant", "latency"): "device_latency",
               ("device", "state"): "device_state"}
_RUN_KINDS = {("clock",): "clock", ("events",): "event", ("leader", "state"): "leader_state"}


@dataclass(frozen=True, slots=True)
class TopicRef:
    """A parsed key of the contract."""

    run_id: str
    kind: str  # one of the kinds in the table above
    short: str  # the key without ``cosim/<run>/``, e.g. "agent/3/control"
    node: int | None = None  # the follower a per-node key is about
    process: str | None = None  # the publisher of a count key


@lru_cache(maxsize=8192)
def parse_topic(topic: str) -> TopicRef | None:
    """The contract's reading of ``topic``, or None for a key outside the contract."""
    parts = topic.split("/")
    if len(parts) < 3 or parts[0] != ROOT or not parts[1]:
        return None
    run_id, rest = parts[1], tuple(parts[2:])
    short = "/".join(rest)
    kind = _RUN_KINDS.get(rest)
    if kind is not None:
        return TopicRef(run_id, kind, short)
    if len(rest) == 3 and rest[1].isdecimal() and (rest[0], rest[2]) in _NODE_KINDS:
        return TopicRef(run_id, _NODE_KINDS[(rest[0], rest[2])], short, node=int(rest[1]))
    if len(rest) == 2 and rest[0] in ("count", "events") and rest[1]:
        return TopicRef(run_id, "count" if rest[0] == "count" else "event", short, process=rest[1])
    return None


def topic_kind(topic: str) -> str | None:
    """The message kind of a topic of the contract, or None for a foreign topic."""
    ref = parse_topic(topic)
    return None if ref is None else ref.kind


@lru_cache(maxsize=8192)  # asked of every sample the recorder takes: the run's keys are few
def is_viewer_topic(topic: str) -> bool:
    parts = topic.split("/")
    return len(parts) > 3 and parts[0] == ROOT and parts[2] == VIEWER


def short_topic(topic: str) -> str:
    """``topic`` without its ``cosim/<run>/`` prefix (unchanged if it has none)."""
    parts = topic.split("/", 2)
    return parts[2] if len(parts) == 3 and parts[0] == ROOT and parts[1] else topic


@lru_cache(maxsize=8192)  # asked of every sample the recorder takes: the run's keys are few
def topic_owner(topic: str) -> str | None:
    """The participant that alone may publish on a topic; None where any participant may.

    Decided from the key's first part alone, so that a malformed key under a
    participant's part (``plant/x/...``) still belongs to that participant.
    """
    parts = topic.split("/")
    if len(parts) < 3:
        return None
    rest = parts[2:]
    if rest[0] in ("plant", "clock"):
        return "orchestrator"
    if rest[0] == "leader":
        return "leader"
    if rest[0] == "agent" and len(rest) > 1:
        return f"agent-{rest[1]}"
    if rest[0] == "device" and len(rest) > 1:
        return f"plant-{rest[1]}"
    if rest[0] in ("count", "events") and len(rest) > 1:
        return rest[1]
    if rest[0] == VIEWER:
        return "recorder"
    return None


def participant_of_token(key: str) -> tuple[str, bytes | None]:
    """(name, nonce) of a liveliness key ``cosim-alive/<run>/<name>/<nonce>``."""
    parts = key.split("/")
    name = parts[2] if len(parts) > 2 else ""
    return name, (parts[3].encode() if len(parts) > 3 else None)


class Topics:
    """Key expressions of one run."""

    def __init__(self, run_id: str) -> None:
        self.run_id = run_id
        self.prefix = f"{ROOT}/{run_id}"
        self.all = f"{self.prefix}/**"
        self.clock = f"{self.prefix}/clock"
        self.leader_state = f"{self.prefix}/leader/state"
        self.all_events = f"{self.prefix}/events/*"
        self.end = self.events("orchestrator")  # where the end of the run is said
        self.all_controls = f"{self.prefix}/agent/*/control"
        self.all_device_states = f"{self.prefix}/device/*/state"
        # the bundle of every plant's truth of a step (`orchestrator.bus.truths`)
        self.plant_truths = f"{self.prefix}/plant/truths"
        # heads of keys tested on every sample the recorder takes (count and hello keys)
        self.count_head = f"{self.prefix}/count/"
        self.hello_head = f"{HELLO_ROOT}/{run_id}/"

    def plant_state(self, i: int) -> str:
        return f"{self.prefix}/plant/{i}/state"

    def plant_truth(self, i: int) -> str:
        return f"{self.prefix}/plant/{i}/truth"

    def plant_torque(self, i: int) -> str:
        """The orchestrator's torque of a step to plant i's device (docs/WIRE.md §8)."""
        return f"{self.prefix}/plant/{i}/torque"

    def device_latency(self, i: int) -> str:
        """The orchestrator's record of plant i's device at each step: its latency, its deadline."""
        return f"{self.prefix}/plant/{i}/latency"

    def device_state(self, i: int) -> str:
        """The state plant i's device answers each torque with."""
        return f"{self.prefix}/device/{i}/state"

    def agent_state(self, i: int) -> str:
        return f"{self.prefix}/agent/{i}/state"

    def agent_control(self, i: int) -> str:
        return f"{self.prefix}/agent/{i}/control"

    def events(self, process: str) -> str:
        """Where ``process`` publishes its warnings, faults and lifecycle events."""
        return f"{self.prefix}/events/{process}"

    def count(self, process: str) -> str:
        return f"{self.prefix}/count/{process}"

    def viewer(self, name: str) -> str:
        """A viewer's channel (orchestrator/trace/viewer.py): written by the trace writer, not sent."""
        return f"{self.prefix}/{VIEWER}/{name}"

    def is_count(self, topic: str) -> bool:
        return topic.startswith(self.count_head)

    @property
    def alive_all(self) -> str:
        """Liveliness tokens of every participant: cosim-alive/<run>/<name>/<nonce>."""
        return f"{ALIVE_ROOT}/{self.run_id}/**"

    def counts_ack(self, process: str) -> str:
        """The recorder's receipt of ``process``'s counts: outside the recorded prefix, so it is
        never part of the trace."""
        return f"{ACK_ROOT}/{self.run_id}/{process}"

    def hello(self, process: str) -> str:
        """``process``'s messages of the step −1 handshake: outside the recorded prefix."""
        return f"{HELLO_ROOT}/{self.run_id}/{process}"

    def hello_sender(self, key: str) -> str | None:
        """The process a handshake key is about, or None for any other key."""
        head = self.hello_head
        return key[len(head):] if key.startswith(head) else None

    def alive_of(self, process: str) -> str:
        """Every liveliness token ``process`` declares."""
        return f"{ALIVE_ROOT}/{self.run_id}/{process}/*"

    def alive(self, process: str, nonce: str) -> str:
        """Liveliness token of a participant (not a data topic, never recorded)."""
        return f"{ALIVE_ROOT}/{self.run_id}/{process}/{nonce}"
