"""`cosim export --format rosbag2`: a trace as a ROS 2 bag, written with `rosbags`.

The bag is a rosbag2 folder: `metadata.yaml` and one MCAP file named after the
folder (profile `ros2`, `ros2msg` schemas, `cdr` messages), what `ros2 bag
info`/`play`, PlotJuggler, Foxglove and Rerun open. Only standard message
types, so that no tool needs a package of ours (docs/TRACES.md, "As a ROS 2 bag"):

| topic                         | type                                  | from the trace |
|-------------------------------|---------------------------------------|----------------|
| `/cosim/arm_<i>/joint_states` | `sensor_msgs/msg/JointState`          | plant/<i>/state q, qd; control u |
| `/cosim/leader/joint_states`  | `sensor_msgs/msg/JointState`          | leader/state's q, qd, u0 |
| `/cosim/arm_<i>/control`      | `std_msgs/msg/Float64MultiArray`      | agent/<i>/control's numbers |
| `/cosim/arm_<i>/link_fates`   | `diagnostic_msgs/msg/DiagnosticArray` | agent/<i>/control's links |
| `/cosim/arm_<i>/truth`        | `std_msgs/msg/Float64MultiArray`      | plant/<i>/truth's f |
| `/cosim/leader/signals`       | `std_msgs/msg/Float64MultiArray`      | leader/state's u0, reference |
| `/clock`                      | `rosgraph_msgs/msg/Clock`             | clock |
| `/rosout`                     | `rcl_interfaces/msg/Log`              | events/<process> |

Every message's bag time is its MCAP log time in the trace, simulated time
(docs/TRACES.md, "One timeline"), and so is every header stamp.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from orchestrator.bus.topics import is_viewer_topic, parse_topic
from orchestrator.trace.reader import TraceContents, checked_message, iter_records

# Jazzy, the LTS of rmw_zenoh's first release: these five types are the same in every distro
# since Iron, which is when the RIHS01 type hashes in metadata.yaml began.
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
BAG_VERSION = 9  # rosbag2's metadata.yaml version since Jazzy
JOINT_STATE = "sensor_msgs/msg/JointState"
SIGNALS = "std_msgs/msg/Float64MultiArray"
DIAGNOSTICS = "diagnostic_msgs/msg/DiagnosticArray"
CLOCK = "rosgraph_msgs/msg/Clock"
LOG = "rcl_interfaces/msg/Log"
ROOT = "/cosim"
LEADER = "leader"
LEADER_JOINTS = f"{ROOT}/{LEADER}/joint_states"
LEADER_SIGNALS = f"{ROOT}/{LEADER}/signals"
CLOCK_TOPIC = "/clock"
LOG_TOPIC = "/rosout"
LABEL_SEPARATOR = ","  # between the names of a Float64MultiArray's values in its layout label

_T = TYPESTORE.types
_STATUS = _T["diagnostic_msgs/msg/DiagnosticStatus"]
# a link's fate as a diagnostic level, so that a diagnostics viewer colours it: a value that
# arrived in time is OK, a stale one a warning, none an error; anything else is STALE
FATE_LEVELS = {"delivered": _STATUS.OK, "delayed": _STATUS.WARN, "dropped": _STATUS.ERROR}
_LOG = _T[LOG]
LOG_LEVELS = {"debug": _LOG.DEBUG, "info": _LOG.INFO, "warning": _LOG.WARN, "error": _LOG.ERROR,
              "fatal": _LOG.FATAL}
# the fields of a leader's state that its JointState carries; its other numbers are signals
_STEP_FIELDS = ("step", "t")
_JOINT_FIELDS = ("step", "t", "q", "qd")

# why a message read from the trace is not in the bag, as `cosim export` says it
LEFT_OUT = {
    "viewer": "on the viewer's viz/* topics (drawn for Foxglove from the states and link fates, "
              "which are in the bag)",
    "agent_state": "on agent/<i>/state (what each agent sends its neighbours: the plant's state "
                   "of that step, whose fate is in link_fates)",
    "count": "on count/<process> (publish counts: the recording's bookkeeping)",
    "foreign": "foreign (on the run's keys, not from the key's owner: see cosim inspect)",
    "other": "on topics that are not the run's",
    "unreadable": "that are not JSON objects or do not fit their schema",
}


def arm_name(node: int) -> str:
    """The arm's joint and frame name, as the viewer's channels name it (orchestrator/trace/viewer.py)."""
    return f"arm_{node}"


def arm_topic(node: int, what: str) -> str:
    return f"{ROOT}/{arm_name(node)}/{what}"


@dataclass
class BagResult:
    folder: Path
    files: list[Path]  # the bag's MCAP file and its metadata.yaml
    topics: dict[str, int]  # messages written, per topic
    messages: int  # messages read from the trace
    truncated: bool
    error: str | None
    damage: str | None  # what failed the reader's checks and was skipped, in one line
    left_out: dict[str, int] = field(default_factory=dict)  # read, not in the bag: per LEFT_OUT reason

    def left_out_note(self) -> str:
        return "; ".join(f"{n} messages {LEFT_OUT[why]}" for why, n in self.left_out.items() if n)


def stamp(ns: int) -> Any:
    """builtin_interfaces/msg/Time of a time in nanoseconds."""
    sec, nanosec = divmod(ns, 1_000_000_000)
    return _T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)


def header(ns: int) -> Any:
    return _T["std_msgs/msg/Header"](stamp=stamp(ns), frame_id="")


def _floats(values: list[float]) -> np.ndarray:
    return np.array(values, dtype=np.float64)


def joint_state(ns: int, name: str, q: float | None, qd: float | None, effort: float | None) -> Any:
    """One joint's state; a value the trace does not hold for that step is an empty array (as
    sensor_msgs/msg/JointState allows)."""
    def one(value: float | None) -> np.ndarray:
        return _floats([] if value is None else [value])

    return _T[JOINT_STATE](header=header(ns), name=[name], position=one(q), velocity=one(qd),
                           effort=one(effort))


def numbered(message: dict[str, Any], skip: tuple[str, ...]) -> tuple[list[str], list[float]]:
    """(names, values) of a message's numbers in field order, arrays as W_1..W_n; `skip`, text,
    and the link decisions (their own topic) are left out."""
    names: list[str] = []
    values: list[float] = []
    for key, value in message.items():
        if key in skip:
            continue
        if isinstance(value, int | float) and not isinstance(value, bool):
            names.append(key)
            values.append(float(value))
        elif isinstance(value, list) and all(
                isinstance(v, int | float) and not isinstance(v, bool) for v in value):
            names += [f"{key}_{i}" for i in range(1, len(value) + 1)]
            values += [float(v) for v in value]
    return names, values


def signals(names: list[str], values: list[float]) -> Any:
    """A Float64MultiArray of one dimension whose label names its values in order
    (`u,e1,e2,r,f_hat,W_1,...`): std_msgs has no stamped, named array, and a label is what a
    reader of the bag sees next to the numbers."""
    dim = _T["std_msgs/msg/MultiArrayDimension"](
        label=LABEL_SEPARATOR.join(names), size=len(values), stride=len(values))
    layout = _T["std_msgs/msg/MultiArrayLayout"](dim=[dim], data_offset=0)
    return _T[SIGNALS](layout=layout, data=_floats(values))


def link_fates(ns: int, node: int, links: list[dict[str, Any]]) -> Any:
    """One DiagnosticStatus per in-link of arm `node` at one step: what a diagnostics viewer
    (rqt_robot_monitor, Foxglove's Diagnostics panel) lists and colours by level, with the fate
    as its message and from, to, fate and age as key-values (age left out where the trace has none;
    `from` 0 is the leader)."""
    key_value = _T["diagnostic_msgs/msg/KeyValue"]
    statuses = []
    for link in links:
        source, fate, age = link.get("from"), str(link.get("fate", "")), link.get("age")
        values = [key_value(key="from", value=str(source)), key_value(key="to", value=str(node)),
                  key_value(key="fate", value=fate)]
        if age is not None:
            values.append(key_value(key="age", value=str(age)))
        statuses.append(_STATUS(level=FATE_LEVELS.get(fate, _STATUS.STALE),
                                name=f"link {source}->{node}", message=fate,
                                hardware_id=arm_name(node), values=values))
    return _T[DIAGNOSTICS](header=header(ns), status=statuses)


def log_line(ns: int, event: dict[str, Any]) -> Any:
    """An event as a ROS log line: the process as the logger's name, `kind: message (step k)`."""
    step = event.get("step")
    where = f" (step {step})" if isinstance(step, int) else ""
    return _LOG(stamp=stamp(ns), level=LOG_LEVELS.get(str(event.get("level", "")), _LOG.INFO),
                name=str(event.get("source", "")), msg=f"{event.get('kind', '')}: "
                f"{event.get('message', '')}{where}", file="", function="", line=0)


@dataclass
class _Step:
    """One arm's step while its state or its control is still to come."""

    ns: int
    q: float | None = None
    qd: float | None = None
    u: float | None = None


class _Bag:
    """The rosbags Writer with a connection per topic, made on the topic's first message."""

    def __init__(self, writer: Writer) -> None:
        self.writer = writer
        self.connections: dict[str, Any] = {}
        self.counts: dict[str, int] = {}

    def write(self, topic: str, msgtype: str, ns: int, message: Any) -> None:
        connection = self.connections.get(topic)
        if connection is None:
            connection = self.connections[topic] = self.writer.add_connection(
                topic, msgtype, typestore=TYPESTORE)
            self.counts[topic] = 0
        self.writer.write(connection, ns, TYPESTORE.serialize_cdr(message, msgtype))
        self.counts[topic] += 1


class ArmSteps:
    """Each arm's JointState of a step, made once its plant state and its control are both read
    (they arrive in either order); at the end, what is still half is made as it is. `emit` gets
    (topic, ns, JointState)."""

    def __init__(self, emit: Callable[[str, int, Any], None]) -> None:
        self.emit = emit
        self.pending: dict[tuple[int, int], _Step] = {}

    def state(self, node: int, ns: int, message: dict[str, Any]) -> None:
        step = self._step(node, ns, message)
        step.q, step.qd = float(message["q"]), float(message["qd"])
        self._ready(node, message["step"], step)

    def control(self, node: int, ns: int, message: dict[str, Any]) -> None:
        step = self._step(node, ns, message)
        step.u = float(message["u"])
        self._ready(node, message["step"], step)

    def _step(self, node: int, ns: int, message: dict[str, Any]) -> _Step:
        key = (node, message["step"])
        pending = self.pending.get(key)
        if pending is None:
            pending = self.pending[key] = _Step(ns)
        return pending

    def _ready(self, node: int, step: int, pending: _Step) -> None:
        if pending.q is not None and pending.u is not None:
            del self.pending[(node, step)]
            self._emit(node, pending)

    def _emit(self, node: int, step: _Step) -> None:
        self.emit(arm_topic(node, "joint_states"), step.ns,
                  joint_state(step.ns, arm_name(node), step.q, step.qd, step.u))

    def flush(self) -> None:
        for (node, _step), pending in sorted(self.pending.items(), key=lambda kv: kv[0][::-1]):
            self._emit(node, pending)
        self.pending.clear()


def leader_joint_state(ns: int, message: dict[str, Any]) -> Any:
    u0 = message.get("u0")
    return joint_state(ns, LEADER, float(message["q"]), float(message["qd"]),
                       float(u0) if isinstance(u0, int | float) else None)


def _write_message(bag: _Bag, arms: ArmSteps, kind: str, node: int | None, ns: int,
                   message: dict[str, Any]) -> bool:
    """Write one message of the trace into the bag; False if its kind has no place there."""
    if kind == "plant_state" and node is not None:
        arms.state(node, ns, message)
    elif kind == "agent_control" and node is not None:
        arms.control(node, ns, message)
        bag.write(arm_topic(node, "control"), SIGNALS, ns, signals(*numbered(message, _STEP_FIELDS)))
        if isinstance(message.get("links"), list):
            bag.write(arm_topic(node, "link_fates"), DIAGNOSTICS, ns,
                      link_fates(ns, node, message["links"]))
    elif kind == "plant_truth" and node is not None:
        bag.write(arm_topic(node, "truth"), SIGNALS, ns, signals(["f"], [float(message["f"])]))
    elif kind == "leader_state":
        bag.write(LEADER_JOINTS, JOINT_STATE, ns, leader_joint_state(ns, message))
        names, values = numbered(message, _JOINT_FIELDS)
        if names:
            bag.write(LEADER_SIGNALS, SIGNALS, ns, signals(names, values))
    elif kind == "clock":
        bag.write(CLOCK_TOPIC, CLOCK, ns, _T[CLOCK](clock=stamp(ns)))
    elif kind == "event":
        bag.write(LOG_TOPIC, LOG, ns, log_line(ns, message))
    else:
        return False
    return True


def _write_trace(trace: Path, bag: _Bag, contents: TraceContents) -> dict[str, int]:
    """Every message of the trace that has a place in the bag, in one pass; what was left out."""
    arms = ArmSteps(lambda topic, ns, message: bag.write(topic, JOINT_STATE, ns, message))
    left_out = dict.fromkeys(LEFT_OUT, 0)
    kept = 0
    for topic, record in iter_records(trace, contents):
        ref = parse_topic(topic)
        if ref is None:
            left_out["viewer" if is_viewer_topic(topic) else "other"] += 1
            continue
        if ref.kind in ("agent_state", "count"):
            left_out[ref.kind] += 1
            continue
        message = checked_message(topic, record.data, contents)
        if message is None:
            left_out["unreadable"] += 1
        elif _write_message(bag, arms, ref.kind, ref.node, record.log_time, message):
            kept += 1
        else:
            left_out["other"] += 1
    arms.flush()
    # read (and counted in contents.messages) but left out by iter_records
    left_out["foreign"] = contents.messages - kept - sum(left_out.values())
    return left_out


def custom_data(metadata: dict[str, Any], trace: Path) -> dict[str, str]:
    """What metadata.yaml's custom_data says of the run (rosbag2 keeps strings only)."""
    run = metadata.get("run") if isinstance(metadata.get("run"), dict) else {}
    versions = metadata.get("versions") if isinstance(metadata.get("versions"), dict) else {}
    data = {"cosim.trace": trace.name, "cosim.version": str(versions.get("cosim", ""))}
    for key in ("run_id", "mode", "step", "steps"):
        if key in run:
            data[f"cosim.{key}"] = str(run[key])
    return data


STAGING = ".rosbag2-partial"  # the bag is written here, then moved into --out whole


def bag_files(out: Path) -> list[Path]:
    """The files a bag in folder `out` consists of: its MCAP (named after the folder, as rosbags
    names it) and metadata.yaml."""
    name = out.resolve().name or "rosbag2"
    return [out / f"{name}.mcap", out / "metadata.yaml"]


def export_rosbag2(trace: Path, out: Path) -> BagResult:
    """The trace as a rosbag2 folder `out` (which exists): written under a staging folder in it,
    then moved in, so that a bag already there is replaced only by a whole one."""
    mcap_file, metadata_file = bag_files(out)
    staging = out / STAGING
    shutil.rmtree(staging, ignore_errors=True)  # left by an export that was killed
    staging.mkdir()
    bag_folder = staging / mcap_file.stem
    contents = TraceContents()
    try:
        writer = Writer(bag_folder, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP)
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)  # zstd chunks
        with writer:  # closed (metadata.yaml written) if the pass ends, aborted if it raises
            bag = _Bag(writer)
            left_out = _write_trace(trace, bag, contents)
            for key, value in custom_data(contents.metadata, trace).items():
                writer.set_custom_data(key, value)
        metadata_file.unlink(missing_ok=True)  # no metadata.yaml beside a new MCAP, even for a moment
        (bag_folder / mcap_file.name).replace(mcap_file)
        (bag_folder / metadata_file.name).replace(metadata_file)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return BagResult(out, [mcap_file, metadata_file], dict(bag.counts), contents.messages,
                     contents.truncated, contents.error, contents.damage_note(), left_out)
