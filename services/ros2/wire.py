"""rmw_zenoh's wire format, as far as a bridge needs it: keys, tokens, attachments, CDR.

What a ROS 2 node running rmw_zenoh (Jazzy) puts on Zenoh, from its design
document (github.com/ros2/rmw_zenoh docs/design.md) and its
attachment_helpers.cpp; learnt from, not copied:

- **Data keys** `<domain>/<topic>/<dds type>/<type hash>`: the topic name
  without its leading slash, the DDS-mangled type (`geometry_msgs/msg/Twist` ->
  `geometry_msgs::msg::dds_::Twist_`) and its RIHS01 type hash. A subscriber
  matches the exact key, so the hash must be the one ROS 2 computes.
- **Payload**: the message in CDR, little-endian, with its 4-byte encapsulation
  header (`00 01 00 00`), as rosbags serialises it.
- **Attachment** on every sample, in zenoh-ext's serialisation: the publisher's
  sequence number (int64), the source timestamp (int64 ns since the epoch) and
  its 16-byte GID as a sequence (length byte 0x10, then the bytes): 33 bytes.
- **Liveliness tokens** for the ROS graph (`ros2 node list`, `ros2 topic
  info`): `@ros2_lv/<domain>/<zid>/<node id>/<entity id>/<kind>/<enclave>/
  <namespace>/<node>[/<topic>/<dds type>/<hash>/<qos>]`, kinds NN (node), MP
  (publisher), MS (subscription), names with `/` written as `%` (empty: `%`).

The GID here is the first 16 bytes of the SHA-256 of the entity's token key:
rmw_zenoh hashes the token too, with another hash; a receiver only compares
GIDs for equality, so any stable 16 bytes per publisher do.
"""

from __future__ import annotations

import hashlib
import struct
from dataclasses import dataclass
from functools import cache
from typing import Any

from rosbags.typesys import Stores, get_typestore

from telesocial.errors import TelesocialError

#: The QoS part of a token for rmw's default profile (reliable, volatile, keep last 10).
DEFAULT_QOS = "::,10:,:,:,,"
GID_SIZE = 16
_ATTACHMENT = struct.Struct("<qqB16s")


class WireError(TelesocialError, ValueError):
    """A sample that is not what rmw_zenoh sends: bad CDR, a short attachment."""


@cache
def typestore() -> Any:
    """ROS 2 Jazzy's message definitions (rosbags); Humble's are the same for these types."""
    return get_typestore(Stores.ROS2_JAZZY)


@dataclass(frozen=True)
class RosTopic:
    name: str  # "/cmd_vel"
    type: str  # "geometry_msgs/msg/Twist"

    def __post_init__(self) -> None:
        if not self.name.startswith("/") or self.name.endswith("/") or "//" in self.name:
            raise WireError(f"ROS topic {self.name!r} must be absolute, e.g. /cmd_vel")

    @property
    def dds_type(self) -> str:
        package, kind, name = self.type.split("/")
        return f"{package}::{kind}::dds_::{name}_"

    @property
    def type_hash(self) -> str:
        """RIHS01 hash of the type description, computed as ROS 2 does (rosbags)."""
        return typestore().hash_rihs01(self.type)

    def data_key(self, domain: int) -> str:
        return f"{domain}/{self.name[1:]}/{self.dds_type}/{self.type_hash}"


def mangle(name: str) -> str:
    """A ROS name in one key chunk: `/` -> `%`; the empty name (no namespace) is `%`."""
    return name.replace("/", "%") or "%"


@dataclass(frozen=True)
class RosNode:
    domain: int
    zid: str
    name: str
    namespace: str = "/"
    node_id: int = 0

    def _prefix(self, entity_id: int, kind: str) -> str:
        namespace = "" if self.namespace == "/" else self.namespace
        return (
            f"@ros2_lv/{self.domain}/{self.zid}/{self.node_id}/{entity_id}/{kind}/%/"
            f"{mangle(namespace)}/{self.name}"
        )

    def node_token(self) -> str:
        return self._prefix(self.node_id, "NN")

    def entity_token(self, entity_id: int, kind: str, topic: RosTopic) -> str:
        if kind not in ("MP", "MS"):
            raise WireError(f"entity kind {kind!r}: MP (publisher) or MS (subscription)")
        return (
            f"{self._prefix(entity_id, kind)}/{mangle(topic.name)}/{topic.dds_type}/"
            f"{topic.type_hash}/{DEFAULT_QOS}"
        )


def gid_of(token: str) -> bytes:
    return hashlib.sha256(token.encode()).digest()[:GID_SIZE]


@dataclass(frozen=True)
class Attachment:
    sequence_number: int
    source_timestamp: int  # ns since the epoch
    gid: bytes

    def encode(self) -> bytes:
        if len(self.gid) != GID_SIZE:
            raise WireError(f"a GID is {GID_SIZE} bytes, not {len(self.gid)}")
        return _ATTACHMENT.pack(self.sequence_number, self.source_timestamp, GID_SIZE, self.gid)

    @classmethod
    def decode(cls, data: bytes) -> Attachment:
        if len(data) != _ATTACHMENT.size:
            raise WireError(f"an rmw_zenoh attachment is {_ATTACHMENT.size} bytes, not {len(data)}")
        seq, stamp, size, gid = _ATTACHMENT.unpack(data)
        if size != GID_SIZE:
            raise WireError(f"attachment GID length {size}, not {GID_SIZE}")
        return cls(seq, stamp, gid)


def to_cdr(message: Any, ros_type: str) -> bytes:
    return bytes(typestore().serialize_cdr(message, ros_type))


def from_cdr(data: bytes, ros_type: str) -> Any:
    """A ROS message from CDR bytes; WireError for anything that does not parse."""
    try:
        return typestore().deserialize_cdr(data, ros_type)
    except Exception as exc:  # rosbags raises assorted errors on bad bytes: one type here
        raise WireError(f"bad {ros_type} CDR ({len(data)} bytes): {exc}") from None
