"""Poses straight from the Zenoh bus: query the latest, then print live ones.

    python clients/examples/zenoh_subscriber.py --connect tcp/127.0.0.1:7447 --site warehouse

Connect to the router (docker-compose: tcp/<host>:7447) or to a service running in peer mode.
With the deployment's bus key in ``RFIDLOC_BUS_KEY`` only poses the service signed are shown.
"""

from __future__ import annotations

import argparse
import os

from rfidloc_client.zenoh_poses import ZenohPoses


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--connect", action="append", required=True, help="Zenoh endpoint")
    p.add_argument("--site", default="*")
    p.add_argument("--entity", default="**", help="e.g. agv-a or scout/tags/*")
    p.add_argument("--count", type=int, default=20, help="live poses to print")
    args = p.parse_args()
    with ZenohPoses(connect=args.connect, bus_key=os.environ.get("RFIDLOC_BUS_KEY")) as bus:
        for pose in bus.latest(args.site, args.entity):
            print(
                f"latest {pose.site}/{pose.entity_id}: {pose.status} ({pose.x:.3f}, {pose.y:.3f})"
            )
        for n, pose in enumerate(bus.subscribe(args.site, args.entity, timeout_s=10.0), 1):
            print(
                f"live   {pose.site}/{pose.entity_id}: {pose.status} ({pose.x:.3f}, {pose.y:.3f})"
            )
            if n >= args.count:
                break
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
