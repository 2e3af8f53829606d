"""rmw_zenoh's wire contract, as `swarmpath ros` speaks it to ROS 2 nodes running rmw_zenoh_cpp.

    data key    <domain>/<topic without its leading "/">/<pkg>::msg::dds_::<Type>_/<type hash>
    type hash   RIHS01_<64 hex digits> (Iron and later); Humble's rmw_zenoh has none and writes
                TypeHashNotSupported
    attachment  33 bytes on every sample: int64 LE sequence number (1, then +1 per put of that
                publisher), int64 LE source timestamp [ns since the epoch], the byte 0x10 (the GID's
                length), the publisher's 16-byte GID
    node token  @ros2_lv/<domain>/<zid>/<nid>/<nid>/NN/<enclave>/<namespace>/<node>
    pub token   @ros2_lv/<domain>/<zid>/<nid>/<eid>/MP/<enclave>/<namespace>/<node>/<topic>/<type>/
                <hash>/<qos>

In a token every name has its "/" turned into "%", and an empty one is "%" (a key expression has
no empty chunk): the root namespace "/" and the empty enclave are both "%", topic /chatter is
%chatter. The QoS is rmw_zenoh's text form, a field left empty where it is the default:
`<reliability>:<durability>:<history>,<depth>:<deadline s>,<ns>:<lifespan s>,<ns>:<liveliness>,<lease
s>,<ns>` with reliability 2 for best effort, durability 1 for transient local.

Pure: no Zenoh, no rosbags. It sits in agent/ because the ROS 2 sensors binding (agent/zenoh/ros_sensors.py)
subscribes by the same contract the gateway (deploy/ros/gateway.py) publishes by; tests/test_ros_keys.py holds rmw_zenoh's own strings against it.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

ADMIN_SPACE = "@ros2_lv"
NO_TYPE_HASH = "TypeHashNotSupported"  # Humble
GID_SIZE = 16
ATTACHMENT_SIZE = 8 + 8 + 1 + GID_SIZE
_ATTACHMENT = struct.Struct("<qqB")


def dds_type(msgtype: str) -> str:
    """pkg/msg/Type (or pkg/Type) as the DDS type name rmw_zenoh keys carry: pkg::msg::dds_::Type_."""
    parts = msgtype.split("/")
    if len(parts) == 2:
        parts.insert(1, "msg")
    if len(parts) != 3 or not all(parts):
        raise ValueError(f"not a ROS 2 message type: {msgtype!r} (pkg/msg/Type)")
    pkg, kind, name = parts
    return f"{pkg}::{kind}::dds_::{name}_"


def mangle(name: str) -> str:
    """A name as one chunk of a liveliness token."""
    return name.replace("/", "%") or "%"


def data_key(domain: int, topic: str, msgtype: str, type_hash: str) -> str:
    """The key expression a topic's samples are put on."""
    if not topic.startswith("/") or topic == "/":
        raise ValueError(f"not an absolute topic name: {topic!r}")
    return f"{domain}/{topic[1:]}/{dds_type(msgtype)}/{type_hash}"


@dataclass(frozen=True)
class Qos:
    reliable: bool = True
    transient_local: bool = False
    depth: int = 10  # keep last

    def text(self) -> str:
        reliability = "" if self.reliable else "2"
        durability = "1" if self.transient_local else ""
        return f"{reliability}:{durability}:,{self.depth}:,:,:,,"


@dataclass(frozen=True)
class Node:
    domain: int
    zid: str  # the Zenoh session's id, as hex
    nid: int  # the node's id within the session
    name: str
    namespace: str = "/"
    enclave: str = "/"

    def _prefix(self, eid: int, kind: str) -> str:
        ns, enclave = mangle(self.namespace), mangle(self.enclave)
        return f"{ADMIN_SPACE}/{self.domain}/{self.zid}/{self.nid}/{eid}/{kind}/{enclave}/{ns}/{mangle(self.name)}"

    def token(self) -> str:
        """The node's liveliness token (NN): `ros2 node list` shows it."""
        return self._prefix(self.nid, "NN")

    def publisher_token(self, eid: int, topic: str, msgtype: str, type_hash: str, qos: Qos = Qos()) -> str:
        """A publisher's liveliness token (MP): `ros2 topic list` and subscribers' matching see it."""
        return f"{self._prefix(eid, 'MP')}/{mangle(topic)}/{dds_type(msgtype)}/{type_hash}/{qos.text()}"

    def subscriber_token(self, eid: int, topic: str, msgtype: str, type_hash: str, qos: Qos = Qos()) -> str:
        """A subscription's liveliness token (MS): `ros2 topic info` counts it."""
        return f"{self._prefix(eid, 'MS')}/{mangle(topic)}/{dds_type(msgtype)}/{type_hash}/{qos.text()}"


class Attachments:
    """One publisher's attachments: sequence numbers from 1, one more per put."""

    def __init__(self, gid: bytes) -> None:
        if len(gid) != GID_SIZE:
            raise ValueError(f"a GID has {GID_SIZE} bytes, not {len(gid)}")
        self.gid = gid
        self.seq = 0

    def next(self, source_ns: int) -> bytes:
        self.seq += 1
        return _ATTACHMENT.pack(self.seq, source_ns, GID_SIZE) + self.gid


def parse_attachment(data: bytes) -> tuple[int, int, bytes]:
    """(sequence number, source timestamp [ns], GID) of a sample's attachment; ValueError if it is not
    one."""
    if len(data) != ATTACHMENT_SIZE:
        raise ValueError(f"an attachment has {ATTACHMENT_SIZE} bytes, not {len(data)}")
    seq, stamp, size = _ATTACHMENT.unpack_from(data)
    if size != GID_SIZE:
        raise ValueError(f"GID length byte {size}, expected {GID_SIZE}")
    return seq, stamp, bytes(data[_ATTACHMENT.size :])
