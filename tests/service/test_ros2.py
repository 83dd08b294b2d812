"""ROS 2 over Zenoh at the byte level (no ROS is installable here): the keys, hashes and
tokens of rmw_zenoh's design document, the 33-byte attachment, and a real service whose
poses decode with rosbags' deserialiser and whose robot takes rosbags-serialised Odometry
and initial poses from its ROS keys."""

from __future__ import annotations

import math
import struct
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
import yaml
import zenoh
from service_support import LAB, READ, SEQ, WRITE, Server, box_round, hf_round, uhf_sweep

from rfidloc import ros2, wire
from rfidloc.ports import free_port
from rfidloc.procs import wait_for
from rfidloc.sites import Ros2Spec, Site, load_site, ros_name
from rfidloc.yamldoc import DocumentError, validate_document

STRING = "std_msgs/msg/String"
STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
"""std_msgs/msg/String's hash in rmw_zenoh's docs/design.md examples."""


def spec(**fields: Any) -> Ros2Spec:
    return Ros2Spec.model_validate({"entities": [{"id": "r1"}]} | fields)


# ---------------------------------------------------------------- the documented examples


def test_data_keys_equal_the_design_documents_examples() -> None:
    assert ros2.type_hash(STRING, "jazzy") == STRING_HASH  # rosbags' RIHS01 = rmw_zenoh's
    assert ros2.data_key(spec(), "/chatter", STRING) == (
        f"0/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
    )
    assert ros2.data_key(spec(), "/robot1/chatter", STRING) == (
        f"0/robot1/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
    )
    assert ros2.data_key(spec(distro="humble", domain_id=3), "/chatter", STRING) == (
        "3/chatter/std_msgs::msg::dds_::String_/TypeHashNotSupported"
    )
    bridge = spec(wire="zenoh_bridge_ros2dds")
    assert ros2.data_key(bridge, "/fleet/r1/pose", ros2.POSE_COV) == "fleet/r1/pose"


def test_liveliness_tokens_equal_the_design_documents_examples() -> None:
    listener = spec(domain_id=2, node="listener")
    assert ros2.node_token(listener, "aac3178e146ba6f1fc6e6a4085e77f21") == (
        "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
    )
    talker = spec(domain_id=2, node="talker")
    token = ros2.endpoint_token(
        talker, "8b20917502ee955ac4476e0266340d5c", 10, "MP", "/chatter", STRING, qos="::,7:,:,:,,"
    )
    assert token == (
        "@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/"
        f"std_msgs::msg::dds_::String_/{STRING_HASH}/::,7:,:,:,,"
    )


def test_attachment_layout() -> None:
    gid = bytes(range(16))
    raw = ros2.attachment(7, 1_700_000_000_123_456_789, gid)
    assert len(raw) == 33
    assert struct.unpack_from("<q", raw, 0)[0] == 7
    assert struct.unpack_from("<q", raw, 8)[0] == 1_700_000_000_123_456_789
    assert raw[16] == 16 and raw[17:] == gid
    assert ros2.parse_attachment(raw) == (7, 1_700_000_000_123_456_789, gid)


def test_pose_round_trips_through_rosbags() -> None:
    cov = [[0.04, 0.01, 0.002], [0.01, 0.09, -0.003], [0.002, -0.003, 0.25]]
    raw = ros2.pose_with_covariance("jazzy", "map", 1234.5, 1.5, -2.0, 2.5, cov)
    assert raw[:4] == b"\x00\x01\x00\x00"  # CDR little-endian encapsulation header
    msg: Any = ros2.typestore("jazzy").deserialize_cdr(raw, ros2.POSE_COV)
    assert msg.header.frame_id == "map"
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (1234, 500_000_000)
    c = np.asarray(msg.pose.covariance).reshape(6, 6)
    assert c[np.ix_([0, 1, 5], [0, 1, 5])].tolist() == cov
    assert np.count_nonzero(c) == 9
    q = msg.pose.pose.orientation
    assert ros2.quaternion_yaw(q.x, q.y, q.z, q.w) == pytest.approx(2.5)
    assert math.hypot(q.z, q.w) == pytest.approx(1.0)


# ---------------------------------------------------------------- the site document


def _lab(ros2_block: dict[str, Any]) -> dict[str, Any]:
    return yaml.safe_load(LAB.read_text()) | {"ros2": ros2_block}


@pytest.mark.parametrize(
    ("block", "field"),
    [
        ({"entities": [{"id": "r1", "name": "r-1"}]}, "ros2.entities.0.name"),
        ({"entities": [{"id": "r1", "name": "1r"}]}, "ros2.entities.0.name"),
        ({"entities": [{"id": "nobody"}]}, "ros2.entities[0].id"),
        ({"entities": [{"id": "r1"}, {"id": "box", "name": "r1"}]}, "entities[1].name"),
        ({"wire": "zenoh_bridge_ros2dds", "domain_id": 1, "entities": [{"id": "r1"}]}, "domain_id"),
        ({"distro": "noetic", "entities": [{"id": "r1"}]}, "ros2.distro"),
        ({"entities": [{"id": "box", "odometry": True}]}, "ros2.entities[0].odometry"),
    ],
)
def test_ros2_block_errors_name_the_field(block: dict[str, Any], field: str) -> None:
    with pytest.raises(DocumentError) as err:
        validate_document(Site, _lab(block), "lab.yaml", "a site")
    assert field in str(err.value) and "\n" not in str(err.value)


def test_default_ros_names() -> None:
    assert ros_name("agv-a") == "agv_a"
    assert ros_name("7up") == "id_7up"
    assert ros_name("a..b-") == "a_b"
    site = validate_document(Site, _lab({"entities": [{"id": "r1"}]}), "lab.yaml", "a site")
    assert site.ros2 is not None and site.ros2.entities[0].ros_name == "r1"


def test_warehouse_ros2_example_is_the_warehouse_site_with_ros2() -> None:
    examples = Path(__file__).parents[2] / "examples" / "sites"
    with_ros2 = load_site(examples / "warehouse-ros2.yaml")
    plain = load_site(examples / "warehouse.yaml")
    assert with_ros2.model_copy(update={"ros2": None}) == plain
    assert with_ros2.ros2 is not None and with_ros2.ros2.wire == "rmw_zenoh"
    assert with_ros2.ros2.domain == 0
    published = {e.id for e in with_ros2.ros2.entities}
    assert published == {r.id for r in plain.robots} | {o.id for o in plain.objects}


def test_bridge_samples_have_no_attachment() -> None:
    doc = _lab({"wire": "zenoh_bridge_ros2dds", "namespace": "/fleet", "entities": [{"id": "box"}]})
    site = validate_document(Site, doc, "lab.yaml", "a site")
    side = ros2.SiteRos2.of(site, "0" * 32)
    assert side is not None and side.tokens() == []
    pose = wire.PoseMessage(
        site="lab",
        entity_id="box",
        kind="object",
        frame="world",
        t=10.0,
        t_update=10.5,
        x=1.0,
        y=2.0,
        theta=0.5,
        cov=[[0.1, 0, 0], [0, 0.1, 0], [0, 0, 0.2]],
        estimator="map_match",
        variant="faithful",
        status="converged",
    )
    (sample,) = side.samples([pose])
    assert sample.key == "fleet/box/pose" and sample.attachment is None
    assert ros2.decode_pose("jazzy", sample.payload).x == 1.0


# ---------------------------------------------------------------- a real service


@pytest.fixture(scope="module")
def ros_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """The lab site publishing r1 (with its tags, taking ROS odometry) and box to ROS 2."""
    tmp = tmp_path_factory.mktemp("ros2")
    site = tmp / "lab-ros2.yaml"
    block = {"entities": [{"id": "r1", "odometry": True, "particles": 50}, {"id": "box"}]}
    site.write_text(yaml.safe_dump(_lab(block)))
    srv = Server(db=tmp / "db.sqlite3", log=tmp / "server.log", sites=[site])
    try:
        srv.start()
        yield srv
    finally:
        srv.stop()


@pytest.fixture(scope="module")
def peer(ros_server: Server) -> Iterator[zenoh.Session]:
    conf = ros2_conf(ros_server)
    session = zenoh.open(conf)
    try:
        wait_for(lambda: list(session.info.peers_zid()), timeout=10, what="the service's peer")
        yield session
    finally:
        session.close()


def ros2_conf(server: Server) -> zenoh.Config:
    from rfidloc.zenoh_config import session_config

    return session_config(listen=[f"tcp/127.0.0.1:{free_port()}"], connect=[server.zenoh_endpoint])


def _key(topic: str, msgtype: str = ros2.POSE_COV) -> str:
    return ros2.data_key(spec(), topic, msgtype)


def test_published_poses_decode_with_rosbags(ros_server: Server, peer: zenoh.Session) -> None:
    ros: dict[str, list[tuple[bytes, bytes]]] = {}
    json_poses: dict[tuple[str, float], wire.PoseMessage] = {}
    lock = threading.Lock()

    def on_ros(sample: zenoh.Sample) -> None:
        extra = sample.attachment
        with lock:
            ros.setdefault(str(sample.key_expr), []).append(
                (sample.payload.to_bytes(), b"" if extra is None else extra.to_bytes())
            )

    def on_json(sample: zenoh.Sample) -> None:
        pose = wire.decode_pose(sample.payload.to_bytes())
        if pose.t is not None:
            with lock:
                json_poses[(pose.entity_id, pose.t)] = pose

    subs = [
        peer.declare_subscriber("0/**", on_ros),
        peer.declare_subscriber("rfid/v1/lab/poses/**", on_json),
    ]
    robot_key = _key("/r1/pose")
    tag_key = _key(f"/r1/tags/tag_{uhf_sweep(0)[0].reads[0].epc}/pose")
    box_key = _key("/box/pose")
    markers_key = _key("/r1/tag_markers", ros2.MARKER_ARRAY)
    cloud_key = _key("/r1/particle_cloud", ros2.POSE_ARRAY)
    wanted = {robot_key, tag_key, box_key, markers_key, cloud_key}
    try:
        for _ in range(4):
            t = time.time()
            peer.put(wire.reads_key("lab", "uhf0"), wire.encode(uhf_sweep(t)))
            peer.put(wire.reads_key("lab", "hf0"), wire.encode(hf_round(t)))
            peer.put(wire.reads_key("lab", "fix0"), wire.encode(box_round(t)))
            time.sleep(0.1)
        wait_for(lambda: wanted <= set(ros), timeout=15, what="ROS poses")
        time.sleep(0.3)
    finally:
        for sub in subs:
            sub.undeclare()
    store = ros2.typestore("jazzy")
    epc = uhf_sweep(0)[0].reads[0].epc
    expected = [(robot_key, "r1", "map"), (box_key, "box", "map")]
    for key, entity, frame in [*expected, (tag_key, f"r1/tags/{epc}", "base_link")]:
        seqs, gids = [], set()
        for payload, extra in ros[key]:
            msg: Any = store.deserialize_cdr(payload, ros2.POSE_COV)
            assert msg.header.frame_id == frame
            t = ros2.stamp_seconds(msg.header.stamp)
            match = [p for (e, pt), p in json_poses.items() if e == entity and abs(pt - t) < 1e-6]
            assert match, f"{key}: no JSON pose stamped {t}"
            pose = match[0]
            assert msg.pose.pose.position.x == pytest.approx(pose.x)
            assert msg.pose.pose.position.y == pytest.approx(pose.y)
            q = msg.pose.pose.orientation
            assert ros2.quaternion_yaw(q.x, q.y, q.z, q.w) == pytest.approx(
                math.atan2(math.sin(pose.theta or 0.0), math.cos(pose.theta or 0.0))
            )
            cov = ros2.covariance_3x3(msg.pose.covariance)
            np.testing.assert_allclose(cov, pose.cov, rtol=1e-9)
            seq, stamp_ns, gid = ros2.parse_attachment(extra)
            assert abs(stamp_ns - t * 1e9) < 1e3
            seqs.append(seq)
            gids.add(gid)
        assert seqs == list(range(1, len(seqs) + 1))  # one publisher, numbered from 1
        assert len(gids) == 1
    tag_poses = [p for (e, _), p in json_poses.items() if e == f"r1/tags/{epc}"]
    for payload, extra in ros[markers_key]:  # RViz's markers: the tag's 2-sigma ellipse
        markers: Any = store.deserialize_cdr(payload, ros2.MARKER_ARRAY)
        (marker,) = markers.markers  # r1 tracks one tag
        assert marker.ns == "rfidloc_tags" and marker.header.frame_id == "base_link"
        assert marker.type == 3 and marker.action == 0
        t = ros2.stamp_seconds(marker.header.stamp)
        (pose,) = [p for p in tag_poses if abs((p.t or 0.0) - t) < 1e-6]
        assert (marker.pose.position.x, marker.pose.position.y) == pytest.approx((pose.x, pose.y))
        a, b, _ = ros2.ellipse(pose.cov)
        assert (marker.scale.x, marker.scale.y) == pytest.approx((2 * a, 2 * b))
        ros2.parse_attachment(extra)
    for payload, _ in ros[cloud_key]:  # AMCL's particle_cloud: at most the 50 asked for
        cloud: Any = store.deserialize_cdr(payload, ros2.POSE_ARRAY)
        assert cloud.header.frame_id == "map" and 0 < len(cloud.poses) <= 50
        t = ros2.stamp_seconds(cloud.header.stamp)
        (pose,) = [p for (e, pt), p in json_poses.items() if e == "r1" and abs(pt - t) < 1e-6]
        xy = np.array([(q.position.x, q.position.y) for q in cloud.poses])
        # the particles are the filter's (weighted, so their plain mean is near the pose's)
        spread = np.sqrt(np.diag(np.asarray(pose.cov)[:2, :2]))
        assert np.all(np.abs(xy.mean(axis=0) - (pose.x, pose.y)) <= 3 * spread + 0.05)
        assert len({(round(x, 6), round(y, 6)) for x, y in xy}) > 1  # not one point repeated
    tokens = [
        str(r.ok.key_expr)
        for r in peer.liveliness().get("@ros2_lv/0/**", timeout=5)
        if r.ok is not None
    ]
    publishers = [t for t in tokens if "/MP/" in t]
    assert any(
        "/%r1%pose/geometry_msgs::msg::dds_::PoseWithCovarianceStamped_/RIHS01_" in t
        for t in publishers
    )
    assert any(t.endswith("/NN/%/%/rfidloc") for t in tokens)
    assert any("/MS/" in t and "%r1%odom/nav_msgs::msg::dds_::Odometry_" in t for t in tokens)


def _odometry(t: float, x: float, y: float, yaw: float) -> bytes:
    store = ros2.typestore("jazzy")
    ty = store.types
    qx, qy, qz, qw = ros2.yaw_quaternion(yaw)
    sec = math.floor(t)
    msg = ty[ros2.ODOMETRY](
        header=ty["std_msgs/msg/Header"](
            stamp=ty["builtin_interfaces/msg/Time"](sec=sec, nanosec=int((t - sec) * 1e9)),
            frame_id="odom",
        ),
        child_frame_id="base_link",
        pose=ty["geometry_msgs/msg/PoseWithCovariance"](
            pose=ty["geometry_msgs/msg/Pose"](
                position=ty["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
                orientation=ty["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
            ),
            covariance=np.zeros(36),
        ),
        twist=ty["geometry_msgs/msg/TwistWithCovariance"](
            twist=ty["geometry_msgs/msg/Twist"](
                linear=ty["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                angular=ty["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
            ),
            covariance=np.zeros(36),
        ),
    )
    return bytes(store.serialize_cdr(msg, ros2.ODOMETRY, little_endian=True))


def test_ros_initial_pose_and_odometry_move_the_robot(
    ros_server: Server, peer: zenoh.Session
) -> None:
    with httpx.Client(base_url=ros_server.url, headers=READ, timeout=10) as http:

        def robot() -> dict[str, Any] | None:
            r = http.get("/api/v1/sites/lab/entities/r1/pose")
            return r.json() if r.status_code == 200 else None

        before = robot()
        cov = [[0.0004, 0, 0], [0, 0.0004, 0], [0, 0, 0.0025]]
        t0 = time.time()
        peer.put(
            _key("/r1/initialpose"),
            ros2.pose_with_covariance("jazzy", "map", t0, 0.3, 0.4, 0.5, cov),
        )
        placed = wait_for(
            lambda: (
                (p := robot())
                and (before is None or p["t_update"] > before["t_update"])
                and abs(p["x"] - 0.3) < 0.05
                and abs(p["y"] - 0.4) < 0.05
                and p
            ),
            timeout=15,
            what="the initial pose",
        )
        odom_key = _key("/r1/odom", ros2.ODOMETRY)
        t = time.time()
        peer.put(odom_key, _odometry(t, 5.0, 7.0, 1.0))  # the reference: no motion yet
        time.sleep(0.05)
        # 0.2 m along the robot's heading at the reference (yaw 1.0 in the odom frame),
        # i.e. 0.2 m forward: in the map the robot (heading 0.5) moves by 0.2 along 0.5
        peer.put(
            odom_key, _odometry(t + 0.1, 5.0 + 0.2 * math.cos(1.0), 7.0 + 0.2 * math.sin(1.0), 1.0)
        )
        time.sleep(0.05)  # the MCL publishes at its next round: one that reads nothing
        empty = wire.ReadRound(reader_id="hf0", seq=next(SEQ), t=t + 0.15, antenna=1, reads=[])
        peer.put(wire.reads_key("lab", "hf0"), wire.encode(empty))
        moved = wait_for(
            # the pose of the empty round, after both odometry messages (an earlier update
            # may publish between them)
            lambda: (p := robot()) and p["t"] is not None and p["t"] >= empty.t - 1e-6 and p,
            timeout=15,
            what="a pose after the odometry",
        )
    step = (moved["x"] - placed["x"], moved["y"] - placed["y"])
    assert math.hypot(*step) == pytest.approx(0.2, abs=0.06)
    assert math.atan2(step[1], step[0]) == pytest.approx(placed["theta"], abs=0.3)


def test_client_of_a_router_as_beside_rmw_zenohd(tmp_path: Path) -> None:
    """docs/ros2.md's set-up: rfidloc a Zenoh client of the router (a Python router stands
    in for rmw_zenohd), the ROS side another client: poses and tokens reach it."""
    from rfidloc.zenoh_config import router_config, session_config

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = zenoh.open(router_config([endpoint]))
    site = tmp_path / "lab-ros2.yaml"
    site.write_text(yaml.safe_dump(_lab({"entities": [{"id": "box"}]})))
    env = {
        "RFIDLOC_ZENOH_MODE": "client",
        "RFIDLOC_ZENOH_LISTEN": "[]",
        "RFIDLOC_ZENOH_CONNECT": f'["{endpoint}"]',
    }
    srv = Server(db=tmp_path / "db.sqlite3", log=tmp_path / "server.log", sites=[site], env=env)
    ros_side = None
    sub = None
    try:
        srv.start()
        ros_side = zenoh.open(session_config(mode="client", connect=[endpoint]))
        got: list[bytes] = []
        sub = ros_side.declare_subscriber(
            _key("/box/pose"), lambda s: got.append(s.payload.to_bytes())
        )

        def tokens() -> list[str]:
            assert ros_side is not None
            replies = ros_side.liveliness().get("@ros2_lv/0/**", timeout=2)
            return [str(r.ok.key_expr) for r in replies if r.ok is not None]

        wait_for(lambda: any("/NN/" in t for t in tokens()), timeout=15, what="the node token")

        def feed() -> bool:
            assert ros_side is not None
            ros_side.put(wire.reads_key("lab", "fix0"), wire.encode(box_round(time.time())))
            return bool(got)

        wait_for(feed, timeout=15, interval=0.2, what="a ROS pose through the router")
        assert ros2.decode_pose("jazzy", got[0]).frame == "map"
        assert any("%box%pose" in t and "/MP/" in t for t in tokens())
        with httpx.Client(base_url=srv.url, headers=WRITE, timeout=10) as http:
            assert http.delete("/api/v1/sites/lab").status_code in (200, 204)
        wait_for(lambda: not tokens(), timeout=10, what="the deleted site's tokens to go")
    finally:
        if sub is not None:
            sub.undeclare()
        if ros_side is not None:
            ros_side.close()
        srv.stop()
        router.close()


def test_record_writes_a_ros2_bag(ros_server: Server, peer: zenoh.Session, tmp_path: Path) -> None:
    """`rfidloc record --ros2-bag` (a real process) writes an MCAP bag rosbags reads back."""
    import subprocess
    import sys

    from rosbags.rosbag2 import Reader

    bag = tmp_path / "bag"
    cmd = [
        sys.executable,
        "-m",
        "rfidloc.cli",
        "record",
        "lab",
        str(tmp_path / "lab.jsonl"),
        "--ros2-bag",
        str(bag),
        "--duration",
        "6",
        "--connect",
        ros_server.zenoh_endpoint,
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        while proc.poll() is None:  # rounds until it stops (it starts in its own time)
            peer.put(wire.reads_key("lab", "fix0"), wire.encode(box_round(time.time())))
            time.sleep(0.2)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    with Reader(bag) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        assert topics.get("/box/pose") == ros2.POSE_COV, (out, err)
        poses = [
            ros2.typestore("jazzy").deserialize_cdr(raw, c.msgtype)
            for c, _, raw in reader.messages()
            if c.topic == "/box/pose"
        ]
    assert poses and all(p.header.frame_id == "map" for p in poses)  # type: ignore[attr-defined]
    assert '"ros2_bag"' in out


def test_engine_takes_initial_poses_in_the_map_frame_only(tmp_path: Path) -> None:
    """In process (no bus): an ``initialpose`` in another frame, or bytes that are no
    message, are dropped and counted; one in ``map`` places the robot."""
    from rfidloc.service.engine import Engine, EngineSettings
    from rfidloc.service.metrics import Metrics
    from rfidloc.service.storage import Store

    store, metrics = Store(tmp_path / "db.sqlite3"), Metrics()
    engine = Engine(EngineSettings(workers=1), store, metrics)  # type: ignore[call-arg]
    samples: list[ros2.Sample] = []
    engine.publication.set_ros2_publisher(lambda s: samples.append(s) or True, "ab" * 16)
    site = validate_document(Site, _lab({"entities": [{"id": "r1"}]}), "lab.yaml", "a site")
    key = _key("/r1/initialpose")
    cov = [[0.0004, 0, 0], [0, 0.0004, 0], [0, 0, 0.0025]]

    def dropped() -> float:
        value = metrics.registry.get_sample_value(
            "rfidloc_dropped_total", {"channel": "ros2", "reason": "invalid_field"}
        )
        return value or 0.0

    try:
        engine.start([site])
        for frame in ("odom", None):
            payload = (
                ros2.pose_with_covariance("jazzy", frame, time.time(), 0.6, 0.2, 0.0, cov)
                if frame
                else b"\x00\x01\x00\x00garbage"
            )
            with pytest.raises(wire.WireError) as err:
                engine.ingest("ros2", key, payload)
            assert err.value.reason == wire.DropReason.INVALID_FIELD
        engine.submit("ros2", key, b"\x00\x01\x00\x00garbage")
        wait_for(lambda: dropped() >= 1, timeout=5, what="the garbage counted")
        engine.ingest(
            "ros2", key, ros2.pose_with_covariance("jazzy", "map", time.time(), 0.6, 0.2, 0.0, cov)
        )
        pose = engine.latest("lab")["r1"]
        assert abs(pose["x"] - 0.6) < 0.05 and abs(pose["y"] - 0.2) < 0.05
        assert any(s.key == _key("/r1/pose") and s.attachment for s in samples)
    finally:
        engine.stop()
        store.close()


def _documented_setup(heading: str) -> tuple[dict[str, str], list[str]]:
    """A "Beside ..." block of docs/ros2.md: the environment and the ``rfidloc serve``
    command it gives (the ``ros2`` lines need ROS 2, which the test stands in for)."""
    import re
    import shlex

    text = (Path(__file__).parents[2] / "docs" / "ros2.md").read_text(encoding="utf-8")
    block = re.search(rf"## {re.escape(heading)}\n.*?```sh\n(.*?)```", text, re.S)
    assert block is not None, heading
    for line in block.group(1).replace("\\\n", " ").splitlines():
        words = shlex.split(line, comments=True)
        env = {}
        while words and "=" in words[0]:
            key, _, value = words.pop(0).partition("=")
            env[key] = value
        if words[:2] == ["rfidloc", "serve"]:
            return env, [w for w in words if w != "&"]
    raise AssertionError(f"docs/ros2.md's {heading!r} block has no rfidloc serve line")


def _documented_on_loopback(heading: str, tmp_path: Path) -> tuple[dict[str, str], list[str], str]:
    """:func:`_documented_setup`, its client mode checked and its port 7447 (rmw_zenohd's,
    or the bridge's) moved to a free one on loopback, with a free HTTP port and a database
    in ``tmp_path``: the environment, the command and the Zenoh endpoint to listen on."""
    env, argv = _documented_setup(heading)
    assert env["RFIDLOC_ZENOH_MODE"] == "client" and "7447" in env["RFIDLOC_ZENOH_CONNECT"]
    port = free_port()
    env = {k: v.replace("7447", str(port)) for k, v in env.items()}
    env |= {"RFIDLOC_PORT": str(free_port()), "RFIDLOC_DB_PATH": str(tmp_path / "db.sqlite3")}
    return env, argv, f"tcp/127.0.0.1:{port}"


def test_the_documented_bridge_setup_puts_bare_cdr_on_the_topic_keys(tmp_path: Path) -> None:
    """docs/ros2.md's "Beside zenoh-bridge-ros2dds" commands as written, with a Zenoh router
    on a free port in the bridge's place and the site file it names holding the lab site in
    the bridge's form (namespace ``fleet``): a client of the router gets each pose's CDR on
    ``fleet/box/pose`` with no attachment, and no ROS liveliness token is declared."""
    import sys

    from rfidloc.procs import ChildProcess
    from rfidloc.zenoh_config import router_config, session_config

    env, argv, endpoint = _documented_on_loopback("Beside zenoh-bridge-ros2dds", tmp_path)
    (site_file,) = [argv[i + 1] for i, w in enumerate(argv) if w == "--site"]
    block = {"wire": "zenoh_bridge_ros2dds", "namespace": "/fleet", "entities": [{"id": "box"}]}
    (tmp_path / site_file).write_text(yaml.safe_dump(_lab(block)))
    router = zenoh.open(router_config([endpoint]))
    serve = ChildProcess(
        [sys.executable, "-m", "rfidloc.cli", *argv[1:]],
        log=tmp_path / "serve.log",
        env=env,
        cwd=tmp_path,
    )
    ros_side = None
    got: list[tuple[bytes, object, str]] = []
    try:
        serve.start()
        ros_side = zenoh.open(session_config(mode="client", connect=[endpoint]))
        sub = ros_side.declare_subscriber(
            "fleet/**", lambda s: got.append((s.payload.to_bytes(), s.attachment, str(s.key_expr)))
        )

        def feed() -> bool:
            assert ros_side is not None
            ros_side.put(wire.reads_key("lab", "fix0"), wire.encode(box_round(time.time())))
            return len(got) >= 3

        wait_for(feed, timeout=60, interval=0.3, what="poses on the bridge's keys")
        sub.undeclare()
        replies = ros_side.liveliness().get("@ros2_lv/**", timeout=2)
        tokens = [str(r.ok.key_expr) for r in replies if r.ok is not None]
    finally:
        if ros_side is not None:
            ros_side.close()
        code = serve.stop()
        router.close()
    assert tokens == []
    assert {key for _, _, key in got} == {"fleet/box/pose"}
    assert all(extra is None for _, extra, _ in got)
    for payload, _, _ in got:
        assert ros2.decode_pose("jazzy", payload).frame == "map"
    assert code == 0, (tmp_path / "serve.log").read_text()[-2000:]


@pytest.mark.slow  # about 20-40 s: the documented service and the demo's emulators
def test_the_documented_rmw_zenoh_setup_publishes_the_demo_poses(tmp_path: Path) -> None:
    """docs/ros2.md's commands beside rmw_zenohd, run as written with a Zenoh router on a
    free port in the router's place: the documented ``rfidloc serve`` and the demo's
    emulators as clients of it; what ``ros2 topic list`` and ``ros2 topic echo /agv_a/pose``
    would show is there (the publisher's liveliness token, a pose rosbags decodes)."""
    import sys

    from rfidloc.procs import ChildProcess
    from rfidloc.zenoh_config import router_config, session_config

    env, argv, endpoint = _documented_on_loopback("Beside rmw_zenoh", tmp_path)
    root = Path(__file__).parents[2]
    router = zenoh.open(router_config([endpoint]))
    serve = ChildProcess(
        [sys.executable, "-m", "rfidloc.cli", *argv[1:]],
        log=tmp_path / "serve.log",
        env=env,
        cwd=root,
    )
    emulate = ChildProcess(
        [sys.executable, "-m", "rfidloc.cli", "emulate", "warehouse-demo", "--connect", endpoint],
        log=tmp_path / "emulate.log",
    )
    ros_side = None
    ros_spec = None
    got: dict[str, list[bytes]] = {}
    try:
        serve.start()
        emulate.start()
        ros_side = zenoh.open(session_config(mode="client", connect=[endpoint]))
        ros_spec = load_site(root / "examples" / "sites" / "warehouse-ros2.yaml").ros2
        assert ros_spec is not None
        # the topics docs/ros2.md says the demo's service carries
        poses = [f"/{n}/pose" for n in ("agv_a", "agv_b", "pallet_a", "pallet_b", "cart_c")]
        poses += [f"/scout/tags/tag_AA0{i}/pose" for i in range(1, 5)]
        wanted = {ros2.data_key(ros_spec, t, ros2.POSE_COV): t for t in poses}
        wanted[ros2.data_key(ros_spec, "/scout/tag_markers", ros2.MARKER_ARRAY)] = (
            "/scout/tag_markers"
        )
        sub = ros_side.declare_subscriber(
            "0/**", lambda s: got.setdefault(str(s.key_expr), []).append(s.payload.to_bytes())
        )

        def publishers() -> set[str]:
            assert ros_side is not None
            replies = ros_side.liveliness().get("@ros2_lv/0/**", timeout=2)
            keys = [str(r.ok.key_expr) for r in replies if r.ok is not None]
            return {k.split("/")[9] for k in keys if "/MP/" in k}

        wait_for(
            lambda: (
                set(wanted) <= set(got)
                and {ros2.mangle(t) for t in wanted.values()} <= publishers()
            ),
            90.0,
            interval=0.5,
            what="the demo's topics over ROS",
        )
        sub.undeclare()
    finally:
        if ros_side is not None:
            ros_side.close()
        emulate.stop()
        code = serve.stop()
        router.close()
    assert ros_spec is not None
    for key, topic in wanted.items():
        if topic.endswith("/pose"):
            frame = "scout/base_link" if "/tags/" in topic else "map"
            assert ros2.decode_pose(ros_spec.distro, got[key][-1]).frame == frame, topic
    assert code == 0, (tmp_path / "serve.log").read_text()[-2000:]
