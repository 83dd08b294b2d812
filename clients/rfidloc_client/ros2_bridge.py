"""A robot's ROS 2 inputs, signed: ``rfidloc bridge ros2 SITE.yaml --robot ID``.

With ``RFIDLOC_REQUIRE_SIGNED_INPUTS`` the service takes a ROS 2 input (a robot's
``nav_msgs/msg/Odometry`` on ``/<name>/odom``, its ``initialpose``; docs/ros2.md) only when
its attachment is the stamp of that robot's key (:class:`rfidloc.busauth.InputSigner`), and
neither rmw_zenoh nor zenoh-bridge-ros2dds signs. This bridge, run beside the robot's ROS
graph, subscribes to the robot's input keys there (a Zenoh client of its ``rmw_zenohd`` or
``zenoh-bridge-ros2dds``) and puts every sample, its CDR bytes unchanged, on the same key
on the service's bus, with the stamp in place of rmw_zenoh's attachment. It trusts whatever
the ROS side delivers on those topics: any node of that graph may publish them (SROS2, or
the access control of the ROS side's Zenoh router, is what restricts that).
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import zenoh

from rfidloc.busauth import InputSigner, robot_source
from rfidloc.ros2 import SiteRos2
from rfidloc.sites import Site

QUEUE_MAX = 1024
"""Samples waiting to be forwarded; more are dropped, counted (the ROS side runs ahead)."""


def robot_inputs(site: Site, robots: Sequence[str] = ()) -> dict[str, str]:
    """ROS input key -> the robot source (``S/robot/B``) of each ROS 2 input the site's
    ``ros2:`` block declares, for ``robots`` (default every robot with one); ``ValueError``
    names a robot that has none."""
    ros = SiteRos2.of(site, "")
    inputs = {} if ros is None else ros.inputs()
    wanted = set(robots) or {inp.robot_id for inp in inputs.values()}
    missing = sorted(wanted - {inp.robot_id for inp in inputs.values()})
    if missing:
        raise ValueError(f"site {site.name!r} declares no ROS 2 input of {', '.join(missing)}")
    return {
        key: robot_source(site.name, inp.robot_id)
        for key, inp in inputs.items()
        if inp.robot_id in wanted
    }


@dataclass
class Ros2Bridge:
    """Forwards ``inputs`` (:func:`robot_inputs`) from the ROS side's session to the bus's,
    signed by ``signer``; ``counts``: forwarded, dropped (queue full), skipped (already
    signed: this bridge's own puts when both sides are one Zenoh network)."""

    inputs: dict[str, str]
    ros_config: zenoh.Config
    bus_config: zenoh.Config
    signer: InputSigner
    counts: dict[str, int] = field(
        default_factory=lambda: {"forwarded": 0, "dropped": 0, "skipped": 0}
    )
    _queue: queue.Queue[tuple[str, bytes] | None] = field(
        default_factory=lambda: queue.Queue(QUEUE_MAX)
    )
    _held: list[Any] = field(default_factory=list)

    def unsigned(self) -> list[str]:
        """The robots this signer holds no key for (their inputs would go unsigned)."""
        return sorted({s for k, s in self.inputs.items() if self.signer.sign(k, b"", s) is None})

    def open(self) -> None:
        """Open both sessions, subscribe on the ROS side and start forwarding."""
        ros = zenoh.open(self.ros_config)
        self._held.append(ros)
        bus = zenoh.open(self.bus_config)
        self._held.append(bus)
        thread = threading.Thread(target=self._forward, args=(bus,), name="ros2-bridge")
        thread.start()
        self._held.append(thread)
        for key in self.inputs:
            self._held.append(ros.declare_subscriber(key, self._on_sample))

    def _on_sample(self, sample: zenoh.Sample) -> None:  # a Zenoh thread: only queues
        if sample.kind != zenoh.SampleKind.PUT:
            return
        extra = sample.attachment
        if extra is not None and extra.to_bytes()[:1] == b"{":  # a stamp: forwarded already
            self.counts["skipped"] += 1
            return
        try:
            self._queue.put_nowait((str(sample.key_expr), sample.payload.to_bytes()))
        except queue.Full:
            self.counts["dropped"] += 1

    def _forward(self, bus: zenoh.Session) -> None:
        while (item := self._queue.get()) is not None:
            key, payload = item
            stamp = self.signer.sign(key, payload, self.inputs[key])
            bus.put(key, payload, encoding=zenoh.Encoding.APPLICATION_CDR, attachment=stamp)
            self.counts["forwarded"] += 1

    def close(self) -> None:
        """Undeclare, drain what was queued, close both sessions."""
        held, self._held = self._held, []
        sessions = [h for h in held if isinstance(h, zenoh.Session)]
        for sub in [h for h in held if not isinstance(h, zenoh.Session | threading.Thread)]:
            sub.undeclare()
        self._queue.put(None)
        for thread in [h for h in held if isinstance(h, threading.Thread)]:
            thread.join(timeout=5)
        for session in sessions:
            session.close()
