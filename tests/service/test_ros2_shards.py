"""ROS 2 output of a sharded site: each `rfidloc serve` instance is a ROS node of its own
(named after its instance id), declares the publishers of the entities it estimates and the
subscriptions of the robots it estimates, and an API instance that estimates nothing
declares no node. Real processes on loopback: two shards and an API instance, and a peer
reading their rmw_zenoh liveliness tokens and samples."""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Iterator
from typing import Any

import httpx
import numpy as np
import pytest
import yaml
import zenoh
from service_support import LAB, READ, Server, metric, publish_everything

from rfidloc import ros2
from rfidloc.ports import free_port
from rfidloc.procs import unique_instance, wait_for
from rfidloc.sites import Ros2Spec, Site
from rfidloc.yamldoc import validate_document
from rfidloc.zenoh_config import session_config

pytestmark = pytest.mark.timeout(240)

BLOCK = {"entities": [{"id": "r1", "odometry": True}, {"id": "box"}]}
SHARDS = {"objects": ["fix*"], "robots": ["hf*", "uhf*"]}  # box's reader; r1's readers


def _lab_site() -> Site:
    doc = yaml.safe_load(LAB.read_text()) | {"ros2": BLOCK}
    return validate_document(Site, doc, "lab.yaml", "a site")


def test_shard_node_names() -> None:
    assert ros2.shard_node("rfidloc", "shard-a") == "rfidloc_shard_a"
    assert ros2.shard_node("rfidloc", "rfidloc-shard-robots") == "rfidloc_shard_robots"
    assert ros2.shard_node("rfidloc", "rfidloc") == "rfidloc_rfidloc"
    assert ros2.shard_node("fleet", "7") == "fleet_id_7"
    assert ros2.shard_node("rfidloc", "a.1") != ros2.shard_node("rfidloc", "a.2")


def test_an_instance_declares_only_what_it_owns() -> None:
    site = _lab_site()
    spec = site.ros2
    assert isinstance(spec, Ros2Spec)
    objects = ros2.SiteRos2.of(site, "z1", node="rfidloc_objects", owned=frozenset({"box"}))
    robots = ros2.SiteRos2.of(site, "z2", node="rfidloc_robots", owned=frozenset({"r1"}))
    api = ros2.SiteRos2.of(site, "z3", node="rfidloc_api", owned=frozenset())
    whole = ros2.SiteRos2.of(site, "z4")
    assert objects and robots and api and whole
    assert objects.inputs() == {} and api.inputs() == {} and api.tokens() == []
    assert objects.tokens() == [ros2.node_token(spec, "z1", 0, "rfidloc_objects")]
    assert {i.what for i in robots.inputs().values()} == {"odom", "initialpose"}
    assert robots.inputs() == whole.inputs()
    assert all(t.split("/")[8] == "rfidloc_robots" for t in robots.tokens())
    assert whole.tokens()[0].endswith("/NN/%/%/rfidloc")  # unsharded: the spec's node


# ---------------------------------------------------------------- real processes


@pytest.fixture(scope="module")
def deployment(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Server]]:
    """The lab site with ROS 2 output, split over two shards, and an API instance."""
    tmp = tmp_path_factory.mktemp("ros2-shards")
    site = tmp / "lab-ros2.yaml"
    site.write_text(yaml.safe_dump(yaml.safe_load(LAB.read_text()) | {"ros2": BLOCK}))
    servers: dict[str, Server] = {}
    try:
        for name, readers in SHARDS.items():
            servers[name] = Server(
                db=tmp / f"{name}.sqlite3",
                log=tmp / f"{name}.log",
                sites=[site],
                instance=unique_instance(f"shard-{name}"),
                env={"RFIDLOC_SHARD_READERS": json.dumps(readers)},
            )
            servers[name].start()
        servers["api"] = Server(
            db=tmp / "api.sqlite3",
            log=tmp / "api.log",
            sites=[site],
            instance=unique_instance("api"),
            zenoh_connect=[servers[n].zenoh_endpoint for n in SHARDS],
            env={"RFIDLOC_SHARD_READERS": "[]", "RFIDLOC_MIRROR_POSES": "true"},
        )
        servers["api"].start()
        yield servers
    finally:
        for srv in reversed(servers.values()):
            srv.stop()


def _zenoh_id(srv: Server) -> str:
    with httpx.Client(base_url=srv.url, timeout=10) as http:
        zid = http.get("/api/v1/ready").json()["zenoh_id"]
    assert isinstance(zid, str) and zid
    return zid


def _odom_cdr(t: float, x: float) -> bytes:
    store = ros2.typestore("jazzy")
    msg: Any = ros2.new_message(
        "jazzy",
        ros2.ODOMETRY,
        header=ros2.new_message(
            "jazzy",
            "std_msgs/msg/Header",
            stamp=store.types["builtin_interfaces/msg/Time"](
                sec=math.floor(t), nanosec=int((t - math.floor(t)) * 1e9)
            ),
            frame_id="odom",
        ),
    )
    msg.pose.pose.position.x = x
    msg.pose.pose.orientation.w = 1.0
    msg.pose.covariance = np.zeros(36)
    return bytes(store.serialize_cdr(msg, ros2.ODOMETRY, little_endian=True))


@pytest.mark.long  # about 60 s: three services; the quick form is the test above (run with -m long)
def test_each_shard_is_a_node_of_its_own_declaring_what_it_estimates(
    deployment: dict[str, Server],
) -> None:
    spec = _lab_site().ros2
    assert spec is not None
    zids = {name: _zenoh_id(srv) for name, srv in deployment.items()}
    nodes = {name: ros2.shard_node("rfidloc", deployment[name].instance or "") for name in SHARDS}
    assert nodes["objects"] != nodes["robots"]
    conf = session_config(
        listen=[f"tcp/127.0.0.1:{free_port()}"],
        connect=[srv.zenoh_endpoint for srv in deployment.values()],
    )
    peer = zenoh.open(conf)
    samples: dict[str, list[bytes]] = {}
    lock = threading.Lock()

    def on_ros(sample: zenoh.Sample) -> None:
        extra = sample.attachment
        with lock:
            samples.setdefault(str(sample.key_expr), []).append(
                b"" if extra is None else extra.to_bytes()
            )

    def tokens() -> list[str]:
        replies = peer.liveliness().get("@ros2_lv/0/**", timeout=3)
        return sorted(str(r.ok.key_expr) for r in replies if r.ok is not None)

    sub = peer.declare_subscriber("0/**", on_ros)
    robot_key = ros2.data_key(spec, "/r1/pose", ros2.POSE_COV)
    box_key = ros2.data_key(spec, "/box/pose", ros2.POSE_COV)
    try:
        wait_for(lambda: len(list(peer.info.peers_zid())) >= 3, timeout=20, what="3 peers")
        wait_for(
            lambda: sum("/NN/" in t for t in tokens()) >= 2, timeout=20, what="the node tokens"
        )

        def fed() -> bool:
            publish_everything(peer, steps=2)
            with lock:
                return {robot_key, box_key} <= set(samples)

        wait_for(fed, timeout=40, interval=0.1, what="ROS poses of both shards")
        time.sleep(0.5)  # the publishers' tokens and any duplicate would be in by now
        held = tokens()
    finally:
        sub.undeclare()

    # token: @ros2_lv/<domain>/<zid>/<node id>/<entity id>/<kind>/%/<ns>/<node>/<topic>/...
    by_kind: dict[str, list[list[str]]] = {}
    for token in held:
        parts = token.split("/")
        by_kind.setdefault(parts[5], []).append(parts)
    node_of = {p[2]: p[8] for p in by_kind["NN"]}
    assert node_of == {zids["objects"]: nodes["objects"], zids["robots"]: nodes["robots"]}
    assert zids["api"] not in {p[2] for kind in by_kind.values() for p in kind}
    pubs = [(p[2], p[8], p[9]) for p in by_kind["MP"]]
    topics = [topic for _, _, topic in pubs]
    assert len(topics) == len(set(topics)), f"a topic declared twice: {pubs}"
    assert (zids["objects"], nodes["objects"], "%box%pose") in pubs
    assert (zids["robots"], nodes["robots"], "%r1%pose") in pubs
    assert all(z == zids["robots"] for z, _, t in pubs if t.startswith("%r1%"))
    subs = sorted((p[2], p[8], p[9]) for p in by_kind["MS"])
    assert subs == [
        (zids["robots"], nodes["robots"], "%r1%initialpose"),
        (zids["robots"], nodes["robots"], "%r1%odom"),
    ]
    for key in (robot_key, box_key):  # one publisher each: one gid, seq from 1 without gaps
        parsed = [ros2.parse_attachment(a) for a in samples[key]]
        assert len({gid for _, _, gid in parsed}) == 1
        assert [s for s, _, _ in parsed] == list(range(1, len(parsed) + 1))

    # a ROS odometry message reaches the shard that estimates the robot, and no other
    odom_key = ros2.data_key(spec, "/r1/odom", ros2.ODOMETRY)
    clients = {
        n: httpx.Client(base_url=s.url, headers=READ, timeout=10) for n, s in deployment.items()
    }
    try:
        t = time.time()
        for i in range(3):
            peer.put(odom_key, _odom_cdr(t + 0.1 * i, 0.05 * i))
        wait_for(
            lambda: (
                metric(clients["robots"], "rfidloc_payloads_received_total", channel="ros2") >= 3
            ),
            timeout=15,
            what="the robots shard's ROS odometry",
        )
        time.sleep(0.5)
        for name in ("objects", "api"):
            assert metric(clients[name], "rfidloc_payloads_received_total", channel="ros2") == 0
        assert metric(clients["robots"], "rfidloc_payloads_received_total", channel="ros2") == 3
    finally:
        for c in clients.values():
            c.close()
        peer.close()
