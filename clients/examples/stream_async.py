"""Follow live poses over the WebSocket (asyncio), reconnecting when the service restarts.

python clients/examples/stream_async.py --site warehouse [--kinds robot,object] [--seconds 30]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib

from rfidloc_client import PoseStream


async def follow(args: argparse.Namespace) -> None:
    kinds = args.kinds.split(",") if args.kinds else None
    stream = PoseStream(
        args.url, args.token, site=args.site, kinds=kinds, on_state=lambda s: print(f"[{s}]")
    )
    async for batch in stream.batches():
        for pose in batch.poses:
            print(
                f"{batch.type:<8} {pose.entity_id:<24} {pose.status:<12}"
                f" {pose.x:7.3f} {pose.y:7.3f}"
            )


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--url")
    p.add_argument("--token")
    p.add_argument("--site")
    p.add_argument("--kinds")
    p.add_argument("--seconds", type=float, default=30.0)
    args = p.parse_args()
    with contextlib.suppress(TimeoutError, KeyboardInterrupt):
        asyncio.run(asyncio.wait_for(follow(args), args.seconds))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
