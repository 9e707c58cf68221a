"""cosim run --ros2: each arm's JointState on the wire as rmw_zenoh's design document says.

A Zenoh router of the test's own stands for ROS 2's (rmw_zenohd). What arrives there is checked
with tools that are not the project's: the key's type hash against rosbags' RIHS01 of
sensor_msgs/msg/JointState, the payload with rosbags' CDR deserializer, the attachment by the
design document's byte layout, the GID with the xxhash package (rmw_zenoh's XXH3-128 of the
publisher's liveliness key), and every number against the trace as the `mcap` package reads it.
Not tried against ROS 2 itself: there is none here.
"""

from __future__ import annotations

import json
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh
from mcap.reader import make_reader

from tests.helpers.cosim import REPO

typesys = pytest.importorskip("rosbags.typesys")
xxhash = pytest.importorskip("xxhash")

JOINT_STATE = "sensor_msgs/msg/JointState"
DDS_NAME = "sensor_msgs::msg::dds_::JointState_"
STEPS = 60
WAIT_S = 120.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class RosRouter:
    """A plain Zenoh router on loopback with a subscriber to domain 0's data and its liveliness."""

    def __init__(self) -> None:
        self.port = _free_port()
        config = zenoh.Config()
        config.insert_json5("mode", '"router"')
        config.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{self.port}"]))
        config.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(config)
        self.lock = threading.Lock()
        self.samples: list[tuple[str, bytes, bytes | None]] = []
        self.tokens: list[tuple[str, str]] = []  # (PUT or DELETE, key) in arrival order

        def on_data(sample: zenoh.Sample) -> None:
            attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
            with self.lock:
                self.samples.append((str(sample.key_expr), sample.payload.to_bytes(), attachment))

        def on_token(sample: zenoh.Sample) -> None:
            with self.lock:
                kind = "PUT" if sample.kind == zenoh.SampleKind.PUT else "DELETE"
                self.tokens.append((kind, str(sample.key_expr)))

        self.data = self.session.declare_subscriber("0/**", on_data)
        self.alive = self.session.liveliness().declare_subscriber("@ros2_lv/0/**", on_token, history=True)

    def close(self) -> None:
        self.session.close()


@pytest.fixture
def ros_router() -> RosRouter:
    router = RosRouter()
    yield router
    router.close()


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "orchestrator.cli", "run", "default", *args],
                          cwd=REPO, capture_output=True, text=True, stdin=subprocess.DEVNULL, timeout=600)


def _trace_joints(trace: Path) -> dict[str, dict[int, tuple[float, float, float]]]:
    """ROS topic -> log time -> (q, qd, effort) from the trace's own messages."""
    states: dict[tuple[str, int], tuple[float, float]] = {}
    efforts: dict[tuple[str, int], float] = {}
    with open(trace, "rb") as stream:
        for _schema, channel, record in make_reader(stream).iter_messages(log_time_order=False):
            parts = channel.topic.split("/")[2:]
            message = json.loads(record.data)
            if parts[0] == "plant" and parts[2] == "state":
                topic = f"/cosim/arm_{parts[1]}/joint_states"
                states[(topic, record.log_time)] = (message["q"], message["qd"])
            elif parts[0] == "agent" and parts[2] == "control":
                efforts[(f"/cosim/arm_{parts[1]}/joint_states", record.log_time)] = message["u"]
            elif parts == ["leader", "state"]:
                states[("/cosim/leader/joint_states", record.log_time)] = (message["q"], message["qd"])
                efforts[("/cosim/leader/joint_states", record.log_time)] = message["u0"]
    joints: dict[str, dict[int, tuple[float, float, float]]] = {}
    for (topic, ns), (q, qd) in states.items():
        joints.setdefault(topic, {})[ns] = (q, qd, efforts[(topic, ns)])
    return joints


def test_joint_states_reach_a_ros_router_as_rmw_zenoh_sends_them(ros_router: RosRouter,
                                                                  tmp_path: Path) -> None:
    typestore = typesys.get_typestore(typesys.Stores.ROS2_JAZZY)
    type_hash = typestore.hash_rihs01(JOINT_STATE)
    before = time.time_ns()
    result = _run("--duration", str(STEPS / 1000), "--out", str(tmp_path / "run"),
                  "--ros2", f"tcp/127.0.0.1:{ros_router.port}")
    after = time.time_ns()
    assert result.returncode == 0, result.stderr
    expected = _trace_joints(tmp_path / "run" / "trace.mcap")
    topics = sorted(expected)
    assert len(topics) == 6 and all(len(expected[t]) == STEPS for t in topics)

    # the publishers' tokens: the node's and one per topic, announced, then withdrawn at the end
    deadline = time.monotonic() + WAIT_S
    while sum(kind == "DELETE" for kind, _k in ros_router.tokens) < 7:
        assert time.monotonic() < deadline, f"tokens never withdrawn: {ros_router.tokens}"
        time.sleep(0.1)
    with ros_router.lock:
        tokens, samples = list(ros_router.tokens), list(ros_router.samples)
    put = [key for kind, key in tokens if kind == "PUT"]
    assert sorted(put) == sorted(key for kind, key in tokens if kind == "DELETE")
    nodes = [key.split("/") for key in put if key.split("/")[5] == "NN"]
    assert len(nodes) == 1 and nodes[0][6:] == ["%", "%", "cosim"], nodes
    zid = nodes[0][2]
    publishers: dict[str, str] = {}  # ROS topic -> its liveliness key
    for key in put:
        parts = key.split("/")
        if parts[5] != "MP":
            continue
        # @ros2_lv/<domain>/<zid>/<node id>/<entity id>/MP/<enclave>/<namespace>/<node>/<topic>/
        # <type>/<hash>/<qos>
        assert parts[:4] == ["@ros2_lv", "0", zid, "0"] and parts[6:9] == ["%", "%", "cosim"], key
        assert parts[10:12] == [DDS_NAME, type_hash], key
        assert len(parts[12].split(":")) == 6, key  # rmw_zenoh's QoS: six fields
        publishers[parts[9].replace("%", "/")] = key
    assert sorted(publishers) == topics

    # the data: rmw_zenoh's key, CDR that rosbags decodes to the trace's numbers, the attachment
    by_topic: dict[str, list[tuple[bytes, bytes | None]]] = {}
    for key, payload, attachment in samples:
        domain, rest = key.split("/", 1)
        name, dds_name, key_hash = rest.rsplit("/", 2)
        assert (domain, dds_name, key_hash) == ("0", DDS_NAME, type_hash), key
        by_topic.setdefault(f"/{name}", []).append((payload, attachment))
    assert sorted(by_topic) == topics
    for topic in topics:
        received = by_topic[topic]
        assert len(received) == STEPS, f"{topic}: {len(received)} of {STEPS} JointStates"
        low_high = xxhash.xxh3_128_intdigest(publishers[topic].encode())
        gid = (low_high & (2**64 - 1)).to_bytes(8, "little") + (low_high >> 64).to_bytes(8, "little")
        got = {}
        for sequence, (payload, attachment) in enumerate(received, 1):
            assert attachment is not None and len(attachment) == 8 + 8 + 1 + 16, topic
            number, stamp_ns, gid_length = struct.unpack_from("<qqB", attachment)
            assert (number, gid_length, attachment[17:]) == (sequence, 16, gid), topic
            assert before <= stamp_ns <= after, topic  # the source timestamp: the wall clock
            msg = typestore.deserialize_cdr(payload, JOINT_STATE)
            ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec  # simulated time
            assert list(msg.name) == [topic.split("/")[2]], topic  # arm_<i> or leader
            got[ns] = (float(msg.position[0]), float(msg.velocity[0]), float(msg.effort[0]))
        assert got == expected[topic], topic


def test_ros2_refuses_in_one_line(tmp_path: Path) -> None:
    """Nothing listening there, or plain TCP off loopback (the bus policy): one line, exit 2,
    before any process starts."""
    for endpoint, words in [(f"tcp/127.0.0.1:{_free_port()}", "no Zenoh router answers there"),
                            ("tcp/192.0.2.1:7447", "refusing unauthenticated tcp/ off loopback")]:
        result = _run("--duration", "0.01", "--out", str(tmp_path / "run"), "--ros2", endpoint)
        assert result.returncode == 2, result.stderr
        assert result.stderr.count("\n") == 1 and words in result.stderr, result.stderr
        assert not (tmp_path / "run" / "trace.mcap").exists()
