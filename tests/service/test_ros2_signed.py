"""ROS 2 inputs when the service requires signed inputs: the signing bridge is the way in.

Real parts: `rfidloc serve` (the lab site with a ``ros2:`` block, r1 taking odometry and
initialpose) with ``RFIDLOC_REQUIRE_SIGNED_INPUTS``; a Zenoh peer of ours standing for the
robot's ROS graph (its own network, not connected to the service); the bridge
(:class:`rfidloc_client.ros2_bridge.Ros2Bridge`, and ``rfidloc bridge ros2``) between them;
and a rogue peer on the service's bus.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
import yaml
import zenoh
from service_support import LAB, READ, Server, metric

from rfidloc import ros2
from rfidloc.busauth import InputSigner, bus_key, format_source_key, source_key
from rfidloc.ports import free_port
from rfidloc.procs import wait_for
from rfidloc.sites import load_site
from rfidloc.zenoh_config import client_config, session_config
from rfidloc_client.ros2_bridge import Ros2Bridge, robot_inputs

pytestmark = pytest.mark.timeout(180)

KEY = "ros2-signed-inputs-key-of-the-test"
COV = [[0.0004, 0, 0], [0, 0.0004, 0], [0, 0, 0.0025]]


def _issued(source: str) -> str:
    return format_source_key(source, source_key(bus_key(KEY), source))


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Server, Path]]:
    tmp = tmp_path_factory.mktemp("ros2signed")
    site = tmp / "lab-ros2.yaml"
    doc = yaml.safe_load(LAB.read_text()) | {"ros2": {"entities": [{"id": "r1", "odometry": True}]}}
    site.write_text(yaml.safe_dump(doc))
    env = {"RFIDLOC_BUS_KEY": KEY, "RFIDLOC_REQUIRE_SIGNED_INPUTS": "true"}
    srv = Server(db=tmp / "db.sqlite3", log=tmp / "server.log", sites=[site], env=env)
    try:
        srv.start()
        yield srv, site
    finally:
        srv.stop()


def _peer(listen: str, connect: list[str]) -> zenoh.Session:
    return zenoh.open(session_config(listen=[listen], connect=connect))


def _drops(http: httpx.Client) -> dict[str, float]:
    return {
        r: metric(http, "rfidloc_dropped_total", channel="ros2", reason=r)
        for r in ("unauthenticated", "wrong_signer")
    }


def test_unsigned_ros_inputs_are_dropped_and_the_bridge_signs_them_in(
    setup: tuple[Server, Path],
) -> None:
    """A rogue peer on the service's bus puts r1's ``initialpose`` unsigned (as rmw_zenoh
    does) and signed with reader fix0's key: dropped, counted on channel ``ros2``
    (``unauthenticated``, ``wrong_signer``), the robot not placed. The same message put on
    the robot's ROS graph, which only the bridge (holding r1's issued key) connects to the
    bus, places the robot."""
    srv, site_file = setup
    inputs = robot_inputs(load_site(site_file), ["r1"])
    initialpose = next(k for k in inputs if "initialpose" in k)
    ros_ep = f"tcp/127.0.0.1:{free_port()}"
    ros_graph = _peer(ros_ep, [])
    rogue = _peer(f"tcp/127.0.0.1:{free_port()}", [srv.zenoh_endpoint])
    signer = InputSigner.of_issued("bridge", [_issued("lab/robot/r1")])
    bridge = Ros2Bridge(
        inputs, client_config([ros_ep]), client_config([srv.zenoh_endpoint]), signer
    )
    try:
        with httpx.Client(base_url=srv.url, headers=READ, timeout=10) as http:

            def robot() -> dict[str, Any] | None:
                r = http.get("/api/v1/sites/lab/entities/r1/pose")
                return r.json() if r.status_code == 200 else None

            wait_for(lambda: list(rogue.info.peers_zid()), timeout=10, what="the service")
            time.sleep(0.3)
            start = _drops(http)
            fix0 = InputSigner.of_issued("rogue", [_issued("lab/reader/fix0")])
            for _ in range(3):
                msg = ros2.pose_with_covariance("jazzy", "map", time.time(), 0.3, 0.4, 0.5, COV)
                rogue.put(initialpose, msg)
                forged = fix0.sign(initialpose, msg, "lab/reader/fix0")
                rogue.put(initialpose, msg, attachment=forged)
                time.sleep(0.05)
            wait_for(
                lambda: all(_drops(http)[r] - start[r] >= 3 for r in start),
                timeout=20,
                what="the rogue's inputs counted",
            )
            time.sleep(0.3)
            dropped = {r: v - start[r] for r, v in _drops(http).items()}
            before = robot()
            assert before is None or abs(before["x"] - 0.3) > 0.05 or abs(before["y"] - 0.4) > 0.05
            bridge.open()
            pub = ros_graph.declare_publisher(initialpose)
            wait_for(lambda: pub.matching_status.matching, timeout=10, what="the bridge")
            msg = ros2.pose_with_covariance("jazzy", "map", time.time(), 0.3, 0.4, 0.5, COV)
            pub.put(msg)
            placed = wait_for(
                lambda: (
                    (p := robot()) and abs(p["x"] - 0.3) < 0.05 and abs(p["y"] - 0.4) < 0.05 and p
                ),
                timeout=20,
                what="the robot placed through the bridge",
            )
            after = {r: v - start[r] for r, v in _drops(http).items()}
    finally:
        bridge.close()
        rogue.close()
        ros_graph.close()
    print({"rogue dropped": dropped, "bridge": bridge.counts})
    assert dropped == {"unauthenticated": 3, "wrong_signer": 3}
    assert after == dropped  # the bridge's message was taken
    assert placed and bridge.counts["forwarded"] == 1


def test_the_bridge_cli_refuses_to_start_without_its_robots_key(
    setup: tuple[Server, Path],
) -> None:
    """``rfidloc bridge ros2`` given another source's key only: exit 2, one line naming
    the robot, no key in it."""
    srv, site_file = setup
    env = {k: v for k, v in os.environ.items() if k not in ("RFIDLOC_BUS_KEY",)}
    env["RFIDLOC_SOURCE_KEY"] = _issued("lab/reader/fix0")
    cmd = [sys.executable, "-m", "rfidloc.cli", "bridge", "ros2", str(site_file), "--robot",
           "r1", "--zenoh-connect", srv.zenoh_endpoint, "--duration", "1"]  # fmt: skip
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2, done.stderr
    assert "lab/robot/r1" in done.stderr and "rfidloc-sk" not in done.stderr


def test_the_bridge_cli_forwards_with_the_key_it_derives(setup: tuple[Server, Path]) -> None:
    """``rfidloc bridge ros2 SITE --robot r1 --ros-connect ROS --zenoh-connect BUS`` given
    the bus key derives r1's key and forwards the ROS graph's ``initialpose``: the robot is
    placed; it prints what it forwarded on stopping, and never the key."""
    srv, site_file = setup
    inputs = robot_inputs(load_site(site_file), ["r1"])
    initialpose = next(k for k in inputs if "initialpose" in k)
    ros_ep = f"tcp/127.0.0.1:{free_port()}"
    ros_graph = _peer(ros_ep, [])
    env = {k: v for k, v in os.environ.items() if k != "RFIDLOC_SOURCE_KEY"}
    env["RFIDLOC_BUS_KEY"] = KEY
    cmd = [sys.executable, "-m", "rfidloc.cli", "bridge", "ros2", str(site_file), "--robot",
           "r1", "--ros-connect", ros_ep, "--zenoh-connect", srv.zenoh_endpoint,
           "--duration", "20"]  # fmt: skip
    proc = subprocess.Popen(
        cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    try:
        pub = ros_graph.declare_publisher(initialpose)
        wait_for(lambda: pub.matching_status.matching, timeout=60, what="the bridge's subscriber")
        with httpx.Client(base_url=srv.url, headers=READ, timeout=10) as http:

            def placed() -> bool:
                r = http.get("/api/v1/sites/lab/entities/r1/pose")
                p = r.json() if r.status_code == 200 else None
                return bool(p and abs(p["x"] - 0.6) < 0.05 and abs(p["y"] - 0.7) < 0.05)

            def put_and_check() -> bool:
                pub.put(ros2.pose_with_covariance("jazzy", "map", time.time(), 0.6, 0.7, 0.0, COV))
                return wait_for(placed, timeout=3, what="placed") if not placed() else True

            ok = False
            for _ in range(5):  # the bridge's bus session may come up after its ROS side
                try:
                    ok = put_and_check()
                    break
                except TimeoutError:
                    continue
        proc.terminate()
        out = proc.communicate(timeout=30)[0]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        ros_graph.close()
    print(out)
    assert ok
    assert "'forwarded': " in out and "'forwarded': 0" not in out
    assert KEY not in out
