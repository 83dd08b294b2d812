"""ROS 2 over Zenoh: the site's ``ros2:`` block as key expressions, CDR messages, rmw_zenoh
attachments and liveliness tokens.

Messages are serialised with rosbags' typestore of the site's distribution (CDR,
little-endian, with its 4-byte encapsulation header) and their RIHS01 type hashes are
rosbags' too. Two wire forms (rmw_zenoh's ``docs/design.md``):

- ``rmw_zenoh``: key ``<domain_id>/<topic>/<pkg>::msg::dds_::<Type>_/<RIHS01 hash>``
  (``TypeHashNotSupported`` on Humble); every sample carries a 33-byte attachment: the
  sequence number (int64 LE), the source timestamp (ns since the epoch, int64 LE), the
  length of the publisher gid (one byte, 16) and the gid; liveliness tokens under
  ``@ros2_lv`` declare the node and its publishers and subscriptions;
- ``zenoh_bridge_ros2dds``: key = the topic without its leading ``/`` (after the optional
  namespace prefix), CDR payload, no attachment.

Topics of an entity with ROS name ``N`` (inside the namespace): ``/N/pose``
(``geometry_msgs/msg/PoseWithCovarianceStamped``) for a robot, object or tag; a robot's
UHF tags on ``/N/tags/tag_<EPC>/pose`` in the robot's frame; in: ``/N/odom``
(``nav_msgs/msg/Odometry``) and ``/N/initialpose``.
"""

from __future__ import annotations

import functools
import hashlib
import math
import struct
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from rosbags.interfaces import Nodetype
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

from rfidloc import wire
from rfidloc.sites import Ros2Distro, Ros2Spec, Site, ros_name

POSE_COV = "geometry_msgs/msg/PoseWithCovarianceStamped"
ODOMETRY = "nav_msgs/msg/Odometry"
POSE_ARRAY = "geometry_msgs/msg/PoseArray"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
MARKER = "visualization_msgs/msg/Marker"
MARKER_SIGMAS = 2.0
"""A tag's marker is its covariance ellipse at this many standard deviations."""

COV_INDEX = (0, 1, 5, 6, 7, 11, 30, 31, 35)
"""Where the 3x3 (x, y, theta) covariance goes in ROS's 6x6 row-major pose covariance
(x, y, z, roll, pitch, yaw), row by row."""

NO_HASH = "TypeHashNotSupported"
"""rmw_zenoh's type-hash chunk on Humble, which has no type hashes."""

LIVELINESS_PREFIX = "@ros2_lv"
QOS = "::,10:,:,:,,"
"""rmw_zenoh's compact QoS of our endpoints: default reliability and durability,
KEEP_LAST 10, no deadline, lifespan or liveliness lease."""

GID_SIZE = 16
ATTACHMENT = struct.Struct("<qqB16s")
"""sequence number, source timestamp (ns), gid length (16), gid: 33 bytes."""

_STORES: dict[Ros2Distro, Stores] = {
    "humble": Stores.ROS2_HUMBLE,
    "iron": Stores.ROS2_IRON,
    "jazzy": Stores.ROS2_JAZZY,
    "kilted": Stores.ROS2_KILTED,
}


@functools.cache
def typestore(distro: Ros2Distro) -> Typestore:
    """rosbags' message types of ``distro``."""
    return get_typestore(_STORES[distro])


def dds_type(msgtype: str) -> str:
    """``geometry_msgs/msg/Pose`` -> ``geometry_msgs::msg::dds_::Pose_``."""
    pkg, kind, name = msgtype.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def type_hash(msgtype: str, distro: Ros2Distro) -> str:
    """The type-hash chunk of rmw_zenoh's keys: rosbags' RIHS01 hash, or
    :data:`NO_HASH` on Humble."""
    if distro == "humble":
        return NO_HASH
    return typestore(distro).hash_rihs01(msgtype)


def mangle(name: str) -> str:
    """rmw_zenoh's mangled name: every ``/`` becomes ``%`` (``%`` for an empty one)."""
    return name.replace("/", "%") or "%"


def data_key(spec: Ros2Spec, topic: str, msgtype: str) -> str:
    """The Zenoh key of ``topic`` (fully qualified, leading ``/``) in the site's wire form."""
    if spec.wire == "rmw_zenoh":
        return f"{spec.domain}/{topic.lstrip('/')}/{dds_type(msgtype)}/" + type_hash(
            msgtype, spec.ros_distro
        )
    return topic.lstrip("/")  # the bridge's namespace is already in ``topic``


def attachment(seq: int, stamp_ns: int, gid: bytes) -> bytes:
    """rmw_zenoh's 33-byte publication attachment."""
    return ATTACHMENT.pack(seq, stamp_ns, GID_SIZE, gid)


def parse_attachment(raw: bytes) -> tuple[int, int, bytes]:
    """(sequence number, source timestamp ns, gid) of an rmw_zenoh attachment."""
    if len(raw) != ATTACHMENT.size:
        raise ValueError(f"attachment of {len(raw)} bytes, not {ATTACHMENT.size}")
    seq, stamp, n, gid = ATTACHMENT.unpack(raw)
    if n != GID_SIZE:
        raise ValueError(f"gid length {n}, not {GID_SIZE}")
    return seq, stamp, gid


def node_token(spec: Ros2Spec, session_id: str, node_id: int = 0, node: str = "") -> str:
    """The liveliness token of the site's node (``node_id``: its number in the session;
    ``node``: its name, default the spec's)."""
    ns = mangle(spec.namespace)
    name = node or spec.node
    return f"{LIVELINESS_PREFIX}/{spec.domain}/{session_id}/{node_id}/{node_id}/NN/%/{ns}/{name}"


def shard_node(node: str, instance: str) -> str:
    """The node name of one instance of a sharded site: ``node``, ``_`` and the instance
    id's ROS name (``rfidloc`` + ``shard-a`` -> ``rfidloc_shard_a``), or the instance's ROS
    name alone when it already starts with ``node`` and ``_`` (``rfidloc-shard-a`` ->
    ``rfidloc_shard_a``). Distinct instance ids whose ROS names differ give distinct nodes."""
    name = ros_name(instance)
    return name if name.startswith(f"{node}_") else f"{node}_{name}"


def endpoint_token(
    spec: Ros2Spec,
    session_id: str,
    entity_id: int,
    kind: Literal["MP", "MS"],
    topic: str,
    msgtype: str,
    qos: str = QOS,
    node_id: int = 0,
    node: str = "",
) -> str:
    """The liveliness token of a publisher (``MP``) or subscription (``MS``) of the node
    (``node``: its name, default the spec's)."""
    ns = mangle(spec.namespace)
    return (
        f"{LIVELINESS_PREFIX}/{spec.domain}/{session_id}/{node_id}/{entity_id}/{kind}/%/{ns}/"
        f"{node or spec.node}/{mangle(topic)}/{dds_type(msgtype)}/"
        f"{type_hash(msgtype, spec.ros_distro)}/{qos}"
    )


def yaw_quaternion(theta: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by ``theta`` about z."""
    return 0.0, 0.0, math.sin(theta / 2.0), math.cos(theta / 2.0)


def quaternion_yaw(x: float, y: float, z: float, w: float) -> float:
    """The yaw of a quaternion (rotation about z; roll and pitch ignored)."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def covariance_6x6(cov: Sequence[Sequence[float]]) -> list[float]:
    """The 3x3 (x, y, theta) covariance in ROS's 6x6 row-major form (the rest 0)."""
    out = [0.0] * 36
    for k, index in enumerate(COV_INDEX):
        out[index] = float(cov[k // 3][k % 3])
    return out


def covariance_3x3(cov36: Sequence[float]) -> list[list[float]]:
    """The (x, y, yaw) block of a 6x6 row-major covariance."""
    flat = [float(cov36[i]) for i in COV_INDEX]
    return [flat[0:3], flat[3:6], flat[6:9]]


def _stamp(ts: Typestore, t: float) -> Any:
    sec = math.floor(t)
    nanosec = min(round((t - sec) * 1e9), 999_999_999)
    return ts.types["builtin_interfaces/msg/Time"](sec=int(sec), nanosec=nanosec)


def stamp_seconds(stamp: Any) -> float:
    """A ``builtin_interfaces/msg/Time`` in seconds."""
    return float(stamp.sec) + float(stamp.nanosec) * 1e-9


def pose_with_covariance(
    distro: Ros2Distro,
    frame: str,
    t: float,
    x: float,
    y: float,
    theta: float,
    cov: Sequence[Sequence[float]],
) -> bytes:
    """A serialised ``geometry_msgs/msg/PoseWithCovarianceStamped``."""
    msg = new_message(
        distro,
        POSE_COV,
        header=_header(distro, frame, t),
        pose=new_message(
            distro,
            "geometry_msgs/msg/PoseWithCovariance",
            pose=_pose(distro, x, y, theta),
            covariance=_f64(covariance_6x6(cov)),
        ),
    )
    return _serialise(distro, msg, POSE_COV)


def _f64(values: list[float]) -> Any:
    return np.asarray(values, dtype=np.float64)


_NUMPY = {
    "bool": np.bool_, "byte": np.uint8, "char": np.uint8, "octet": np.uint8,
    "int8": np.int8, "uint8": np.uint8, "int16": np.int16, "uint16": np.uint16,
    "int32": np.int32, "uint32": np.uint32, "int64": np.int64, "uint64": np.uint64,
    "float32": np.float32, "float64": np.float64,
}  # fmt: skip


def new_message(distro: Ros2Distro, msgtype: str, **given: Any) -> Any:
    """A message of ``msgtype`` with ``given`` fields and every other field at its zero
    (empty string, False, 0, empty sequence, nested messages likewise), from the fields
    rosbags' typestore declares for ``distro`` (so fields a distribution adds are filled)."""
    ts = typestore(distro)
    _, fields = ts.fielddefs[msgtype]
    values: dict[str, Any] = {}
    for name, (node, field_desc) in fields:
        desc: Any = field_desc  # rosbags' union of descriptor shapes, told apart by node
        if name in given:
            values[name] = given[name]
        elif node == Nodetype.NAME:
            values[name] = new_message(distro, desc)
        elif node == Nodetype.BASE:
            base = desc[0]
            values[name] = "" if base in ("string", "wstring") else _NUMPY[base](0).item()
        else:  # an ARRAY (fixed length) or a SEQUENCE
            (inner, inner_desc), length = desc
            if inner == Nodetype.BASE and inner_desc[0] not in ("string", "wstring"):
                n = length if node == Nodetype.ARRAY else 0
                values[name] = np.zeros(n, dtype=_NUMPY[inner_desc[0]])
            elif node == Nodetype.ARRAY:
                blank = "" if inner == Nodetype.BASE else None
                values[name] = [
                    blank if inner == Nodetype.BASE else new_message(distro, inner_desc)
                    for _ in range(length)
                ]
            else:
                values[name] = []
    return ts.types[msgtype](**values)


def _header(distro: Ros2Distro, frame: str, t: float) -> Any:
    return new_message(
        distro, "std_msgs/msg/Header", stamp=_stamp(typestore(distro), t), frame_id=frame
    )


def _pose(distro: Ros2Distro, x: float, y: float, theta: float) -> Any:
    qx, qy, qz, qw = yaw_quaternion(theta)
    return new_message(
        distro,
        "geometry_msgs/msg/Pose",
        position=new_message(distro, "geometry_msgs/msg/Point", x=float(x), y=float(y), z=0.0),
        orientation=new_message(distro, "geometry_msgs/msg/Quaternion", x=qx, y=qy, z=qz, w=qw),
    )


def _serialise(distro: Ros2Distro, msg: Any, msgtype: str) -> bytes:
    return bytes(typestore(distro).serialize_cdr(msg, msgtype, little_endian=True))


def pose_array(distro: Ros2Distro, frame: str, t: float, xy: Any, theta: Any | None) -> bytes:
    """A serialised ``geometry_msgs/msg/PoseArray`` of particles (yaw 0 where the filter
    has no heading)."""
    yaws = np.zeros(len(xy)) if theta is None else theta
    poses = [_pose(distro, p[0], p[1], float(a)) for p, a in zip(xy, yaws, strict=True)]
    msg = new_message(distro, POSE_ARRAY, header=_header(distro, frame, t), poses=poses)
    return _serialise(distro, msg, POSE_ARRAY)


def ellipse(cov: Sequence[Sequence[float]]) -> tuple[float, float, float]:
    """Semi-axes (major, minor) and the major axis's direction of the x, y covariance's
    :data:`MARKER_SIGMAS`-sigma ellipse."""
    values, vectors = np.linalg.eigh(np.asarray(cov, dtype=float)[:2, :2])
    values = np.clip(values, 0.0, None)
    major = vectors[:, 1]
    return (
        MARKER_SIGMAS * math.sqrt(values[1]),
        MARKER_SIGMAS * math.sqrt(values[0]),
        math.atan2(major[1], major[0]),
    )


def marker_array(
    distro: Ros2Distro, frame: str, tags: Sequence[tuple[int, str, wire.PoseMessage]]
) -> bytes:
    """A serialised ``visualization_msgs/msg/MarkerArray``: per tag (marker id, EPC, pose)
    a flat cylinder, its covariance ellipse (namespace ``rfidloc_tags``)."""
    markers = []
    for marker_id, _, pose in tags:
        t = pose.t if pose.t is not None else pose.t_update
        a, b, angle = ellipse(pose.cov)
        markers.append(
            new_message(
                distro,
                MARKER,
                header=_header(distro, frame, t),
                ns="rfidloc_tags",
                id=marker_id,
                type=3,  # CYLINDER
                action=0,  # ADD
                pose=_pose(distro, pose.x, pose.y, angle),
                scale=new_message(
                    distro,
                    "geometry_msgs/msg/Vector3",
                    x=max(2 * a, 0.01),
                    y=max(2 * b, 0.01),
                    z=0.02,
                ),
                color=new_message(distro, "std_msgs/msg/ColorRGBA", r=1.0, g=0.6, b=0.0, a=0.5),
            )
        )
    msg = new_message(distro, MARKER_ARRAY, markers=markers)
    return _serialise(distro, msg, MARKER_ARRAY)


@dataclass(frozen=True)
class RosPose:
    """A decoded planar pose: stamp (s), frame, x, y, yaw and the 3x3 covariance."""

    t: float
    frame: str
    x: float
    y: float
    theta: float
    cov: list[list[float]]


def decode_pose(distro: Ros2Distro, payload: bytes, msgtype: str = POSE_COV) -> RosPose:
    """The planar pose of a serialised ``PoseWithCovarianceStamped`` or ``Odometry``
    (raises ValueError on a payload that is not one)."""
    try:
        msg: Any = typestore(distro).deserialize_cdr(payload, msgtype)
    except Exception as exc:  # rosbags' SerdeError, struct errors
        raise ValueError(f"not a {msgtype}: {exc}") from None
    pose = msg.pose.pose
    q = pose.orientation
    values = (pose.position.x, pose.position.y, q.x, q.y, q.z, q.w)
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"{msgtype}: a non-finite pose")
    return RosPose(
        stamp_seconds(msg.header.stamp),
        str(msg.header.frame_id),
        float(pose.position.x),
        float(pose.position.y),
        quaternion_yaw(q.x, q.y, q.z, q.w),
        covariance_3x3(msg.pose.covariance),
    )


# ---------------------------------------------------------------- a site's publishers


@dataclass
class _Publisher:
    topic: str
    msgtype: str
    key: str
    gid: bytes
    entity_id: int
    seq: int = 0


@dataclass(frozen=True)
class Sample:
    """One Zenoh put of a ROS message: key, CDR payload, attachment (rmw_zenoh) and the
    liveliness token of its publisher (rmw_zenoh; None: none, or declared already)."""

    key: str
    payload: bytes
    attachment: bytes | None
    token: str | None


@dataclass(frozen=True)
class Input:
    """A ROS topic the service takes: whose (robot id) and what (``odom`` or
    ``initialpose``)."""

    robot_id: str
    what: Literal["odom", "initialpose"]
    topic: str
    msgtype: str


@dataclass
class SiteRos2:
    """One site's ROS 2 side: its publishers (made as poses come), inputs and tokens.
    Thread-safe (poses of one site may come from several workers).

    ``node``: the node's name (default the spec's; one per instance of a sharded site,
    :func:`shard_node`); ``owned``: the ``ros2:`` entities this instance estimates (None:
    all). Inputs are those of the owned robots only, and an instance that owns none
    declares no node."""

    site: Site
    spec: Ros2Spec
    session_id: str
    node_id: int = 0
    node: str = ""
    owned: frozenset[str] | None = None
    _publishers: dict[str, _Publisher] = field(default_factory=dict)
    _marker_ids: dict[str, int] = field(default_factory=dict)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def __post_init__(self) -> None:
        self.node = self.node or self.spec.node

    @classmethod
    def of(
        cls,
        site: Site,
        session_id: str,
        node_id: int = 0,
        node: str = "",
        owned: frozenset[str] | None = None,
    ) -> SiteRos2 | None:
        """The site's ROS 2 side (its node ``node_id`` of the session), or None when it has
        no ``ros2:`` block."""
        if site.ros2 is None:
            return None
        return cls(site, site.ros2, session_id, node_id, node, owned)

    @property
    def rmw_zenoh(self) -> bool:
        return self.spec.wire == "rmw_zenoh"

    def topic(self, *parts: str) -> str:
        """A fully qualified topic in the site's namespace."""
        return "/".join((self.spec.namespace, *parts))

    def _owns(self, entity_id: str) -> bool:
        return self.owned is None or entity_id in self.owned

    def inputs(self) -> dict[str, Input]:
        """Zenoh key -> the input it carries."""
        out: dict[str, Input] = {}
        for ent in self.spec.entities:
            if self.site.robot(ent.id) is None or not self._owns(ent.id):
                continue
            wanted = [("odom", ODOMETRY)] if ent.odometry else []
            wanted += [("initialpose", POSE_COV)] if ent.initial_pose else []
            for what, msgtype in wanted:
                topic = self.topic(ent.ros_name, what)
                key = data_key(self.spec, topic, msgtype)
                out[key] = Input(ent.id, what, topic, msgtype)  # type: ignore[arg-type]
        return out

    @property
    def token_prefix(self) -> str:
        """What every liveliness token of the site's node starts with (rmw_zenoh)."""
        return f"{LIVELINESS_PREFIX}/{self.spec.domain}/{self.session_id}/{self.node_id}/"

    def tokens(self) -> list[str]:
        """The node's and its subscriptions' liveliness tokens (rmw_zenoh, and some entity
        estimated here; else none); publishers' come with their first sample."""
        if not self.rmw_zenoh or not any(self._owns(e.id) for e in self.spec.entities):
            return []
        subs = [
            endpoint_token(
                self.spec, self.session_id, 1 + i, "MS", inp.topic, inp.msgtype,
                node_id=self.node_id, node=self.node,
            )
            for i, inp in enumerate(self.inputs().values())
        ]  # fmt: skip
        return [node_token(self.spec, self.session_id, self.node_id, self.node), *subs]

    def _publisher(self, topic: str, msgtype: str) -> tuple[_Publisher, bool]:
        pub = self._publishers.get(topic)
        if pub is not None:
            return pub, False
        gid = hashlib.blake2b(
            f"{self.session_id}/{self.site.name}/{topic}".encode(), digest_size=GID_SIZE
        ).digest()
        pub = _Publisher(
            topic, msgtype, data_key(self.spec, topic, msgtype), gid, 1000 + len(self._publishers)
        )
        self._publishers[topic] = pub
        return pub, True

    def samples(
        self,
        poses: Sequence[wire.PoseMessage],
        clouds: dict[str, tuple[Any, Any | None]] | None = None,
    ) -> list[Sample]:
        """What to put for a batch of poses (one CDR encode each; nothing for an entity
        not published), a MarkerArray per robot whose tags are among them, and the
        particle clouds ``clouds`` holds (entity -> (xy, theta or None))."""
        distro = self.spec.ros_distro
        out: list[Sample] = []
        tags: dict[str, list[tuple[int, str, wire.PoseMessage]]] = {}
        for pose in poses:
            target = self._target(pose)
            if target is None:
                continue
            topic, frame = target
            t = pose.t if pose.t is not None else pose.t_update
            payload = pose_with_covariance(
                distro, frame, t, pose.x, pose.y, pose.theta or 0.0, pose.cov
            )
            out.append(self._sample(topic, POSE_COV, payload, t))
            if pose.kind == "tag" and "/tags/" in pose.entity_id:
                robot_id, epc = pose.entity_id.split("/tags/", 1)
                with self._lock:
                    marker_id = self._marker_ids.setdefault(pose.entity_id, len(self._marker_ids))
                tags.setdefault(robot_id, []).append((marker_id, epc, pose))
        for robot_id, robot_tags in tags.items():
            ent = self.spec.entity(robot_id)
            assert ent is not None  # its tags had a target
            payload = marker_array(distro, ent.frame, robot_tags)
            t = max(p.t if p.t is not None else p.t_update for _, _, p in robot_tags)
            out.append(self._sample(self.topic(ent.ros_name, "tag_markers"), MARKER_ARRAY,
                                    payload, t))  # fmt: skip
        by_id = {p.entity_id: p for p in poses}
        for entity_id, (xy, theta) in (clouds or {}).items():
            ent, held = self.spec.entity(entity_id), by_id.get(entity_id)
            if ent is None or held is None:
                continue
            t = held.t if held.t is not None else held.t_update
            payload = pose_array(distro, self.spec.map_frame, t, xy, theta)
            out.append(self._sample(self.topic(ent.ros_name, "particle_cloud"), POSE_ARRAY,
                                    payload, t))  # fmt: skip
        return out

    def cloud_sizes(self) -> dict[str, int]:
        """Entity -> how many particles to publish with its poses (those that asked)."""
        return {e.id: e.particles for e in self.spec.entities if e.particles}

    def _sample(self, topic: str, msgtype: str, payload: bytes, t: float) -> Sample:
        with self._lock:
            pub, new = self._publisher(topic, msgtype)
            pub.seq += 1
            seq = pub.seq
        if not self.rmw_zenoh:
            return Sample(pub.key, payload, None, None)
        token = (
            endpoint_token(
                self.spec,
                self.session_id,
                pub.entity_id,
                "MP",
                topic,
                msgtype,
                node_id=self.node_id,
                node=self.node,
            )
            if new
            else None
        )
        return Sample(pub.key, payload, attachment(seq, int(t * 1e9), pub.gid), token)

    def _target(self, pose: wire.PoseMessage) -> tuple[str, str] | None:
        """(topic, frame) of a pose, or None when its entity is not published."""
        if pose.kind == "tag" and "/tags/" in pose.entity_id:
            robot_id, epc = pose.entity_id.split("/tags/", 1)
            ent = self.spec.entity(robot_id)
            if ent is None or not ent.tags:
                return None
            return self.topic(ent.ros_name, "tags", ros_name(f"tag_{epc}"), "pose"), ent.frame
        ent = self.spec.entity(pose.entity_id)
        if ent is None:
            return None
        return self.topic(ent.ros_name, "pose"), self.spec.map_frame


class OdomTrack:
    """Turns a robot's ``nav_msgs/msg/Odometry`` (a pose in its odom frame) into the
    project's odometry: the motion since the previous message, in the robot frame at the
    previous pose, numbered from 0. The first message only sets the reference."""

    def __init__(self, robot_id: str) -> None:
        self.robot_id = robot_id
        self._last: RosPose | None = None
        self._seq = 0

    def step(self, pose: RosPose) -> wire.Odometry | None:
        """The motion since the previous pose (None for the first)."""
        last, self._last = self._last, pose
        if last is None:
            return None
        dxw, dyw = pose.x - last.x, pose.y - last.y
        c, s = math.cos(last.theta), math.sin(last.theta)
        dtheta = math.atan2(math.sin(pose.theta - last.theta), math.cos(pose.theta - last.theta))
        msg = wire.Odometry(
            robot_id=self.robot_id,
            seq=self._seq,
            t=pose.t,
            dx=c * dxw + s * dyw,
            dy=-s * dxw + c * dyw,
            dtheta=dtheta,
        )
        self._seq += 1
        return msg


def parse_data_key(key: str) -> tuple[int, str, str, str] | None:
    """(domain id, topic, message type, type-hash chunk) of an rmw_zenoh data key, or None
    for a key that is not one (``0/a/b/geometry_msgs::msg::dds_::Pose_/RIHS01_..`` ->
    ``(0, "/a/b", "geometry_msgs/msg/Pose", "RIHS01_..")``)."""
    parts = key.split("/")
    if len(parts) < 4 or not parts[0].isdigit():
        return None
    dds, hash_chunk = parts[-2], parts[-1]
    names = dds.split("::")
    if len(names) != 4 or names[2] != "dds_" or not names[3].endswith("_"):
        return None
    msgtype = f"{names[0]}/{names[1]}/{names[3][:-1]}"
    return int(parts[0]), "/" + "/".join(parts[1:-2]), msgtype, hash_chunk
