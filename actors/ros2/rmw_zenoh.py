"""How ROS 2's Zenoh middleware (rmw_zenoh, Jazzy 0.2.4 and later) names and frames a topic.

No I/O: the strings and bytes a session needs to be a ROS 2 node's publisher and
subscriber on Zenoh, from rmw_zenoh's design document:
- a topic's data key `<domain>/<name without its leading />/<DDS type name>/<RIHS01 hash>`;
- a sample's attachment: the publisher's sequence number (int64), the source time (int64
  ns) and its 16-byte gid, in zenoh-ext's serialization (33 bytes: the gid is a sequence
  with a one-byte length);
- the liveliness tokens that make the entities visible to `ros2 node/topic list`:
  `@ros2_lv/<domain>/<zid>/<node id>/<entity id>/<kind>/<enclave>/<namespace>/<node>`
  and, for a publisher (MP) or subscriber (MS), `/<topic>/<type>/<hash>/<qos>` after it,
  every `/` inside a name written `%` and an empty name `%`.
"""

from __future__ import annotations

from dataclasses import dataclass

import zenoh.ext

from .rosbag import JOINT_STATE

__all__ = [
    "ATTACHMENT_SIZE",
    "JOINT_STATE",
    "RIHS01",
    "Attachment",
    "Entity",
    "data_key",
    "dds_type",
    "liveliness_token",
]

# RIHS01 type hashes (REP 2011) as ROS 2 Jazzy's generated code publishes them
RIHS01 = {
    JOINT_STATE: "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e",
    "std_msgs/msg/String": (
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
    ),
}
ATTACHMENT_SIZE = 33
# reliable, volatile, keep last 10, no deadline, lifespan or liveliness lease: rmw_zenoh
# writes a field only where it differs from its default, and always the depth
DEFAULT_QOS = "::,10:,:,:,,"
ADMIN_SPACE = "@ros2_lv"


def dds_type(type_name: str) -> str:
    """`pkg/msg/Type` as rmw_zenoh's keys spell it: `pkg::msg::dds_::Type_`."""
    package, kind, name = type_name.split("/")
    return f"{package}::{kind}::dds_::{name}_"


def _mangled(name: str) -> str:
    return name.replace("/", "%") or "%"


def data_key(domain: int, topic: str, type_name: str) -> str:
    """The key a topic's samples are put on (the type hash from `RIHS01`)."""
    return f"{domain}/{topic.strip('/')}/{dds_type(type_name)}/{RIHS01[type_name]}"


@dataclass(frozen=True)
class Entity:
    """One liveliness token's subject: a node (`NN`), or its publisher (`MP`) or subscriber
    (`MS`) of `topic`."""

    kind: str
    entity_id: int
    topic: str = ""
    type_name: str = ""


def liveliness_token(
    domain: int, zid: str, node_id: int, node: str, namespace: str, entity: Entity
) -> str:
    """The liveliness key of `entity` of node `node` (namespace `""` for the root one)."""
    head = (
        f"{ADMIN_SPACE}/{domain}/{zid}/{node_id}/{entity.entity_id}/{entity.kind}/%/"
        f"{_mangled(namespace.strip('/'))}/{node}"
    )
    if entity.kind == "NN":
        return head
    type_name = entity.type_name
    return (
        f"{head}/{_mangled(entity.topic)}/{dds_type(type_name)}/{RIHS01[type_name]}/{DEFAULT_QOS}"
    )


@dataclass(frozen=True)
class Attachment:
    """What rmw_zenoh attaches to every sample."""

    sequence_number: int
    source_timestamp_ns: int
    gid: bytes  # 16 bytes

    def encode(self) -> bytes:
        values = (
            zenoh.ext.Int64(self.sequence_number),
            zenoh.ext.Int64(self.source_timestamp_ns),
            self.gid,
        )
        return zenoh.ext.z_serialize(values).to_bytes()

    @classmethod
    def decode(cls, raw: bytes) -> Attachment:
        """An attachment's fields; ValueError for bytes of another layout."""
        if len(raw) != ATTACHMENT_SIZE:
            msg = f"an rmw_zenoh attachment has {ATTACHMENT_SIZE} bytes, this one {len(raw)}"
            raise ValueError(msg)
        try:
            seq, stamp, gid = zenoh.ext.z_deserialize(
                tuple[zenoh.ext.Int64, zenoh.ext.Int64, bytes], zenoh.ZBytes(raw)
            )
        except zenoh.ext.ZDeserializeError as exc:
            raise ValueError(str(exc)) from None
        return cls(int(seq), int(stamp), bytes(gid))
