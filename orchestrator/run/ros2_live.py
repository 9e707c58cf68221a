"""`cosim run --ros2 ENDPOINT`: each arm's and the leader's JointState, live, as rmw_zenoh sends it.

What ROS 2 with rmw_zenoh expects on the wire, from its design document
(ros2/rmw_zenoh, docs/design.md), for a publisher of node `cosim`:

- the data key ``<domain>/<topic without its leading />/<DDS type name>/<RIHS01 type hash>``,
  e.g. ``0/cosim/arm_1/joint_states/sensor_msgs::msg::dds_::JointState_/RIHS01_a13e...``;
- the payload: the message in CDR (rosbags' serializer, the bag export's messages);
- the attachment: sequence number (int64, little-endian, from 1 per publisher), source
  timestamp (int64 ns since the Unix epoch, the wall clock), then the publisher's GID (its
  length, 16, in one byte, and 16 bytes: rmw_zenoh's XXH3-128 of its liveliness key);
- liveliness tokens: the node's ``@ros2_lv/<domain>/<zid>/0/0/NN/%/%/cosim`` and each
  publisher's ``@ros2_lv/<domain>/<zid>/0/<id>/MP/%/%/cosim/<topic, / as %>/<type>/<hash>/<qos>``,
  held while the run lasts, so that the ROS graph (`ros2 topic list`) knows them.

The messages go to a Zenoh router of ROS's own (rmw_zenohd, tcp/localhost:7447 by default),
through a client session of their own: nothing is added to the run's bus, whose router admits
only the run's participants, each with its password and its own keys (orchestrator/bus/access.py),
so the run's security is unchanged. The endpoint obeys the bus policy (loopback or TLS).
This was not tried against ROS 2 itself (there is none here): docs/TRACES.md, "ROS 2 live".
"""

from __future__ import annotations

import queue
import struct
import threading
import time
from dataclasses import dataclass
from typing import Any

import xxhash
import zenoh

from orchestrator.bus.codec import decode
from orchestrator.bus.session import session_config
from orchestrator.bus.topics import Topics, parse_topic
from orchestrator.errors import UsageError
from orchestrator.scenario import Scenario
from orchestrator.trace.contract import conforms
from orchestrator.trace.rosbag2 import (
    JOINT_STATE,
    LEADER_JOINTS,
    TYPESTORE,
    ArmSteps,
    arm_topic,
    leader_joint_state,
)
from orchestrator.trace.writer import SimulatedTime

ADMIN_SPACE = "@ros2_lv"
NODE_NAME = "cosim"
NODE_ID = 0
GID_SIZE = 16
# rmw_zenoh's QoS in a token: reliability:durability:history,depth:deadline:lifespan:liveliness,
# each left empty where it is rmw_zenoh's default (reliable, volatile, keep last 42, ...). Ours
# is KEEP_ALL (2): every step, and a put that waits rather than drops (CongestionControl.BLOCK,
# as rmw_zenoh does for reliable keep-all publishers).
QOS = "::2,:,:,:,,"
_ATTACHMENT = struct.Struct("<qqB")  # sequence number, source timestamp, GID length; GID follows


def dds_type_name(msgtype: str) -> str:
    """sensor_msgs/msg/JointState -> sensor_msgs::msg::dds_::JointState_ (its name in DDS, and in
    rmw_zenoh's keys)."""
    package, kind, name = msgtype.split("/")
    return f"{package}::{kind}::dds_::{name}_"


def mangled(name: str) -> str:
    """A ROS name in a liveliness key: every / as %."""
    return name.replace("/", "%")


def data_key(domain: int, topic: str, msgtype: str, type_hash: str) -> str:
    return f"{domain}/{topic.strip('/')}/{dds_type_name(msgtype)}/{type_hash}"


def node_token(domain: int, zid: str) -> str:
    return f"{ADMIN_SPACE}/{domain}/{zid}/{NODE_ID}/{NODE_ID}/NN/%/%/{NODE_NAME}"


def publisher_token(domain: int, zid: str, entity: int, topic: str, msgtype: str,
                    type_hash: str) -> str:
    return (f"{ADMIN_SPACE}/{domain}/{zid}/{NODE_ID}/{entity}/MP/%/%/{NODE_NAME}/{mangled(topic)}/"
            f"{dds_type_name(msgtype)}/{type_hash}/{QOS}")


def gid_of(token: str) -> bytes:
    """rmw_zenoh's GID of an entity: XXH3-128 of its liveliness key, low 64 bits first, each
    little-endian (its memcpy of the hash's low64 then high64)."""
    value = xxhash.xxh3_128_intdigest(token.encode())
    return (value & (2**64 - 1)).to_bytes(8, "little") + (value >> 64).to_bytes(8, "little")


def attachment(sequence: int, source_ns: int, gid: bytes) -> bytes:
    return _ATTACHMENT.pack(sequence, source_ns, len(gid)) + gid


@dataclass
class _Publisher:
    publisher: Any
    token: Any
    gid: bytes
    sequence: int = 0


class Ros2Bridge:
    """Subscribes to the run on the router's session (as the live view does), joins each arm's
    state and control, and publishes them to ROS on a session of its own; the Zenoh callback only
    queues, a thread of ours serialises and sends."""

    def __init__(self, run_session: zenoh.Session, scenario: Scenario, topics: Topics,
                 endpoint: str, domain: int = 0) -> None:
        self.domain = domain
        try:
            self.ros = zenoh.open(session_config(connect=[endpoint], mode="client"))
        except zenoh.ZError:  # it answered when cosim run checked, and has gone since
            raise UsageError(f"--ros2 {endpoint}: no Zenoh router answers there") from None
        self.zid = str(self.ros.zid())
        self.type_hash = TYPESTORE.hash_rihs01(JOINT_STATE)
        liveliness = self.ros.liveliness()
        self.node = liveliness.declare_token(node_token(domain, self.zid))
        self.publishers: dict[str, _Publisher] = {}
        names = [arm_topic(i, "joint_states") for i in scenario.followers] + [LEADER_JOINTS]
        for entity, topic in enumerate(names, 1):
            token = publisher_token(domain, self.zid, entity, topic, JOINT_STATE, self.type_hash)
            publisher = self.ros.declare_publisher(
                data_key(domain, topic, JOINT_STATE, self.type_hash),
                congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE)
            self.publishers[topic] = _Publisher(publisher, liveliness.declare_token(token), gid_of(token))
        self.topics = topics
        self.timeline = SimulatedTime(scenario)
        self.arms = ArmSteps(self._publish)
        self.sent = 0
        self.failed = 0  # puts Zenoh refused
        self._queue: queue.SimpleQueue[tuple[str, bytes] | None] = queue.SimpleQueue()
        put = self._queue.put

        def on_sample(sample: zenoh.Sample) -> None:
            put((str(sample.key_expr), sample.payload.to_bytes()))

        self._subscribers = [run_session.declare_subscriber(key, on_sample) for key in (
            f"{topics.prefix}/plant/*/state", f"{topics.prefix}/agent/*/control", topics.leader_state)]
        self._thread = threading.Thread(target=self._forward, name="cosim-ros2", daemon=True)
        self._thread.start()

    def _forward(self) -> None:
        while (item := self._queue.get()) is not None:
            topic, payload = item
            ref, message = parse_topic(topic), decode(payload)
            # what does not fit its schema the recorder reports; the bridge leaves it out
            if ref is None or message is None or not conforms(ref.kind, message):
                continue
            ns = self.timeline.of(message)
            if ref.kind == "plant_state" and ref.node is not None:
                self.arms.state(ref.node, ns, message)
            elif ref.kind == "agent_control" and ref.node is not None:
                self.arms.control(ref.node, ns, message)
            elif ref.kind == "leader_state":
                self._publish(LEADER_JOINTS, ns, leader_joint_state(ns, message))
        self.arms.flush()

    def _publish(self, topic: str, _ns: int, message: Any) -> None:
        target = self.publishers.get(topic)
        if target is None:  # an arm the scenario does not have: never ours to announce
            return
        target.sequence += 1
        try:
            target.publisher.put(bytes(TYPESTORE.serialize_cdr(message, JOINT_STATE)),
                                 attachment=attachment(target.sequence, time.time_ns(), target.gid))
            self.sent += 1
        except zenoh.ZError:  # the ROS router went away: the run goes on, the end says how many
            self.failed += 1

    def close(self) -> str | None:
        """After the run: what is queued is sent, then the tokens go (ROS sees the node leave).
        A warning in one line if some JointStates could not be sent."""
        for subscriber in self._subscribers:
            subscriber.undeclare()
        self._queue.put(None)
        self._thread.join(timeout=30.0)
        for target in self.publishers.values():
            target.token.undeclare()
            target.publisher.undeclare()
        self.node.undeclare()
        self.ros.close()
        if self.failed:
            return f"--ros2: {self.failed} of {self.sent + self.failed} JointStates could not be sent"
        return None
