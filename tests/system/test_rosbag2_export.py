"""cosim export --format rosbag2: a ROS 2 bag that two ROS 2 readers this project did not write,
rosbags' AnyReader and mcap-ros2-support, read back to the trace's numbers.

The expected messages are made here from the trace as read by the `mcap` package (json of each
message, its log time), not by the project's reader or its export code; every number is compared
exactly (a double goes through JSON and CDR unchanged).
"""

from __future__ import annotations

import json
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from orchestrator.cli import main

rosbags_highlevel = pytest.importorskip("rosbags.highlevel")
mcap_ros2_reader = pytest.importorskip("mcap_ros2.reader")

LEVELS = {"delivered": 0, "delayed": 1, "dropped": 2}  # diagnostic_msgs/DiagnosticStatus OK, WARN, ERROR
LOG_LEVELS = {"debug": 10, "info": 20, "warning": 30, "error": 40, "fatal": 50}  # rcl_interfaces/Log
Expected = dict[str, list[tuple[int, tuple[Any, ...]]]]  # topic -> (bag time, message as a tuple)


def _stamp(ns: int) -> tuple[int, int]:
    return divmod(ns, 1_000_000_000)


def _numbers(message: dict[str, Any], skip: set[str]) -> tuple[str, tuple[float, ...]]:
    names, values = [], []
    for key, value in message.items():
        if key in skip or key == "links" or isinstance(value, str | bool) or value is None:
            continue
        if isinstance(value, list):
            names += [f"{key}_{i}" for i in range(1, len(value) + 1)]
            values += value
        else:
            names.append(key)
            values.append(value)
    return ",".join(names), tuple(float(v) for v in values)


def _array(label: str, values: tuple[float, ...]) -> tuple[Any, ...]:
    return (((label, len(values), len(values)),), 0, values)


def expected_from_trace(trace: Path) -> tuple[Expected, dict[str, Any]]:
    """What the bag must hold, from the trace's own messages; and its `run` metadata."""
    expected: Expected = defaultdict(list)
    states: dict[tuple[int, int], tuple[int, dict[str, Any]]] = {}
    controls: dict[tuple[int, int], dict[str, Any]] = {}
    with open(trace, "rb") as stream:
        reader = make_reader(stream)
        run = json.loads(next(m for m in reader.iter_metadata() if m.name == "run").metadata["json"])
        stream.seek(0)
        for _schema, channel, record in make_reader(stream).iter_messages(log_time_order=False):
            if "cosim.foreign" in channel.metadata:
                continue
            parts = channel.topic.split("/")[2:]
            message, ns = json.loads(record.data), record.log_time
            if parts[0] == "plant" and parts[2] == "state":
                states[(int(parts[1]), message["step"])] = (ns, message)
            elif parts[0] == "plant" and parts[2] == "truth":
                expected[f"/cosim/arm_{parts[1]}/truth"].append((ns, _array("f", (message["f"],))))
            elif parts[0] == "agent" and parts[2] == "control":
                node = int(parts[1])
                controls[(node, message["step"])] = message
                expected[f"/cosim/arm_{node}/control"].append(
                    (ns, _array(*_numbers(message, {"step", "t"}))))
                statuses = tuple(
                    (LEVELS[link["fate"]], f"link {link['from']}->{node}", link["fate"], f"arm_{node}",
                     (("from", str(link["from"])), ("to", str(node)), ("fate", link["fate"]),
                      *((("age", str(link["age"])),) if link.get("age") is not None else ())))
                    for link in message["links"])
                expected[f"/cosim/arm_{node}/link_fates"].append((ns, (_stamp(ns), statuses)))
            elif parts == ["leader", "state"]:
                expected["/cosim/leader/joint_states"].append((ns, (
                    _stamp(ns), ("leader",), (message["q"],), (message["qd"],), (message["u0"],))))
                expected["/cosim/leader/signals"].append(
                    (ns, _array(*_numbers(message, {"step", "t", "q", "qd"}))))
            elif parts == ["clock"]:
                expected["/clock"].append((ns, (_stamp(ns),)))
            elif parts[0] == "events":
                where = f" (step {message['step']})" if isinstance(message.get("step"), int) else ""
                expected["/rosout"].append((ns, (_stamp(ns), LOG_LEVELS[message["level"]], message["source"],
                                                 f"{message['kind']}: {message['message']}{where}")))
    for (node, step), (ns, state) in states.items():
        control = controls.get((node, step))
        assert control is not None, f"arm {node} has no control at step {step}: pick another trace"
        assert state["t"] == control["t"] and abs(ns / 1e9 - state["t"]) < 1e-9
        expected[f"/cosim/arm_{node}/joint_states"].append((ns, (
            _stamp(ns), (f"arm_{node}",), (state["q"],), (state["qd"],), (control["u"],))))
    return {topic: sorted(rows) for topic, rows in expected.items()}, run


def _floats(values: Any) -> tuple[float, ...]:
    return tuple(float(v) for v in values)


def _level(level: Any) -> int:
    """A `byte` field: an int in rosbags, bytes in some readers."""
    return level[0] if isinstance(level, bytes) else int(level)


def as_tuple(msgtype: str, msg: Any) -> tuple[Any, ...]:
    """A deserialised message, from either reader, as the tuples of expected_from_trace."""
    def stamp(s: Any) -> tuple[int, int]:
        return (s.sec, s.nanosec)

    short = msgtype.replace("/msg/", "/")
    if short == "sensor_msgs/JointState":
        return (stamp(msg.header.stamp), tuple(msg.name), _floats(msg.position), _floats(msg.velocity),
                _floats(msg.effort))
    if short == "std_msgs/Float64MultiArray":
        return (tuple((d.label, d.size, d.stride) for d in msg.layout.dim), msg.layout.data_offset,
                _floats(msg.data))
    if short == "diagnostic_msgs/DiagnosticArray":
        return (stamp(msg.header.stamp), tuple(
            (_level(s.level), s.name, s.message, s.hardware_id, tuple((v.key, v.value) for v in s.values))
            for s in msg.status))
    if short == "rosgraph_msgs/Clock":
        return (stamp(msg.clock),)
    if short == "rcl_interfaces/Log":
        return (stamp(msg.stamp), _level(msg.level), msg.name, msg.msg)
    raise AssertionError(f"a type the export does not write: {msgtype}")


def read_with_rosbags(bag: Path) -> tuple[Expected, dict[str, str]]:
    from rosbags.typesys import Stores, get_typestore

    got: Expected = defaultdict(list)
    with rosbags_highlevel.AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        for connection, ns, raw in reader.messages():
            got[connection.topic].append((ns, as_tuple(connection.msgtype,
                                                       reader.deserialize(raw, connection.msgtype))))
    return {topic: sorted(rows) for topic, rows in got.items()}, types


def read_with_mcap_ros2(bag: Path) -> Expected:
    got: Expected = defaultdict(list)
    (mcap_file,) = bag.glob("*.mcap")
    for message in mcap_ros2_reader.read_ros2_messages(str(mcap_file)):
        got[message.channel.topic].append(
            (message.log_time_ns, as_tuple(message.schema.name, message.ros_msg)))
    return {topic: sorted(rows) for topic, rows in got.items()}


@pytest.mark.parametrize("kind", ["reference", "distributed"])
def test_bag_reads_back_as_the_trace(kind: str, request: pytest.FixtureRequest, tmp_path: Path,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    trace: Path = request.getfixturevalue(kind)
    bag = tmp_path / "bag"
    assert main(["export", str(trace), "--format", "rosbag2", "--out", str(bag)]) == 0
    out = capsys.readouterr().out
    assert sorted(p.name for p in bag.iterdir()) == ["bag.mcap", "metadata.yaml"], out
    expected, run = expected_from_trace(trace)
    steps = run["steps"]
    arms = [t for t in expected if t.endswith("/joint_states") and "arm_" in t]
    assert len(arms) == 5 and all(len(expected[t]) == steps for t in arms)
    if kind == "distributed":  # the run's losses are in the bag, and its events
        fates = {s[2] for _ns, (_stamp, statuses) in expected["/cosim/arm_1/link_fates"] for s in statuses}
        assert "dropped" in fates and expected["/rosout"], fates

    by_rosbags, types = read_with_rosbags(bag)
    assert {t: types[t] for t in arms} == dict.fromkeys(arms, "sensor_msgs/msg/JointState")
    assert types["/cosim/arm_1/link_fates"] == "diagnostic_msgs/msg/DiagnosticArray"
    assert types["/cosim/arm_1/control"] == "std_msgs/msg/Float64MultiArray"
    for topic in expected:  # one topic at a time, so that a failure names it
        assert by_rosbags.get(topic) == expected[topic], f"rosbags: {topic}"
    assert set(by_rosbags) == set(expected)
    by_mcap_ros2 = read_with_mcap_ros2(bag)
    for topic in expected:
        assert by_mcap_ros2.get(topic) == expected[topic], f"mcap-ros2-support: {topic}"
    assert set(by_mcap_ros2) == set(expected)
    for topic in arms:
        assert f"{topic}: {steps} messages" in out


def test_bag_metadata(reference: Path, tmp_path: Path) -> None:
    """metadata.yaml as rosbag2 writes it: MCAP storage, the type hashes ROS 2 computes (rosbags'
    RIHS01), and the run in custom_data."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore
    from ruamel.yaml import YAML

    bag = tmp_path / "run_bag"
    assert main(["export", str(reference), "--format", "rosbag2", "--out", str(bag)]) == 0
    info = YAML(typ="safe").load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["storage_identifier"] == "mcap" and info["relative_file_paths"] == ["run_bag.mcap"]
    assert info["custom_data"]["cosim.run_id"] == "default"
    assert info["custom_data"]["cosim.mode"] == "reference"
    typestore = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as reader:
        hashes = {c.msgtype: c.digest for c in reader.connections}
        assert reader.message_count == info["message_count"] == 23 * 1000
    assert hashes == {t: typestore.hash_rihs01(t) for t in hashes}
    assert "sensor_msgs/msg/JointState" in hashes


def _refused(capsys: pytest.CaptureFixture[str], words: str, *args: str) -> None:
    """`cosim export ... --format rosbag2 ARGS` exits 2 with one line that says `words`."""
    capsys.readouterr()
    assert main(["export", *args[:1], "--format", "rosbag2", *args[1:]]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and words in err, err


def test_export_refuses_in_one_line(reference: Path, distributed: Path, tmp_path: Path,
                                    capsys: pytest.CaptureFixture[str],
                                    monkeypatch: pytest.MonkeyPatch) -> None:
    bag = tmp_path / "bag"
    assert main(["export", str(distributed), "--format", "rosbag2", "--out", str(bag)]) == 0
    before = {p.name: p.read_bytes() for p in bag.iterdir()}
    # a bag already there: kept, unless --force
    _refused(capsys, "already holds a bag (bag.mcap); use --force", str(reference), "--out", str(bag))
    assert {p.name: p.read_bytes() for p in bag.iterdir()} == before
    # a folder whose bag would be the trace itself, even with --force
    folder = tmp_path / "trace"
    folder.mkdir()
    (folder / "trace.mcap").write_bytes(reference.read_bytes())
    _refused(capsys, "would replace the trace itself", str(folder / "trace.mcap"), "--out", str(folder),
             "--force")
    assert (folder / "trace.mcap").read_bytes() == reference.read_bytes()
    # --out a file, and a trace that is not one
    _refused(capsys, "cannot write into this folder", str(reference), "--out", str(reference))
    _refused(capsys, "/dev/zero", "/dev/zero", "--out", str(tmp_path / "z"))
    # no rosbags installed: what to install, not a traceback
    monkeypatch.delitem(sys.modules, "orchestrator.trace.rosbag2", raising=False)
    for name in [n for n in sys.modules if n == "rosbags" or n.startswith("rosbags.")]:
        monkeypatch.setitem(sys.modules, name, None)
    monkeypatch.setitem(sys.modules, "rosbags", None)
    _refused(capsys, "pip install 'cosim[ros2]'", str(reference), "--out", str(tmp_path / "n"))
    assert not (tmp_path / "n").exists()
    monkeypatch.undo()
    # --force replaces the bag, whole: the reference's counts, no staging folder left
    assert main(["export", str(reference), "--format", "rosbag2", "--out", str(bag), "--force"]) == 0
    assert sorted(p.name for p in bag.iterdir()) == ["bag.mcap", "metadata.yaml"]
    from ruamel.yaml import YAML

    info = YAML(typ="safe").load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["message_count"] == 23 * 1000 and info["custom_data"]["cosim.mode"] == "reference"
