"""Print every site's latest poses, then one entity's last minute of history as CSV.

    python clients/examples/rest_poses.py [--url http://127.0.0.1:8000] [--token T]

Uses RFIDLOC_URL / RFIDLOC_API_TOKEN when the options are not given.
"""

from __future__ import annotations

import argparse
import math
import time

from rfidloc_client import ApiError, RfidlocClient


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--url")
    p.add_argument("--token")
    args = p.parse_args()
    with RfidlocClient(args.url, args.token) as api:
        for summary in api.sites().sites:
            poses = api.poses(summary.name)
            print(f"site {summary.name}: {len(poses)} poses")
            for pose in poses:
                heading = (
                    "" if pose.theta is None else f" heading {math.degrees(pose.theta):6.1f} deg"
                )
                print(
                    f"  {pose.entity_id:<24} {pose.status:<12}"
                    f" x={pose.x:7.3f} y={pose.y:7.3f}{heading}"
                )
            if poses:
                first = poses[0]
                try:
                    csv_text = api.history_csv(
                        summary.name, first.entity_id, t_from=time.time() - 60
                    )
                except ApiError as exc:
                    print(f"  no history for {first.entity_id}: {exc.detail}")
                else:
                    print(
                        f"  last minute of {first.entity_id}: {len(csv_text.splitlines()) - 1} rows"
                    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
