"""A reader without Zenoh: post one inventory round over REST (the wire contract's ReadRound).

python clients/examples/post_reads.py --site lab --reader fix0 --epc B0B0001:-45 --epc B0B0002:-50
"""

from __future__ import annotations

import argparse
import time

from rfidloc import wire
from rfidloc_client import RfidlocClient


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--url")
    p.add_argument("--token")
    p.add_argument("--site", required=True)
    p.add_argument("--reader", required=True)
    p.add_argument("--antenna", type=int, default=1)
    p.add_argument("--epc", action="append", default=[], help="EPC:RSSI_DBM")
    args = p.parse_args()
    reads = [
        wire.TagRead(epc=epc, rssi_dbm=float(rssi))
        for epc, rssi in (item.split(":") for item in args.epc)
    ]
    round_ = wire.ReadRound(
        reader_id=args.reader,
        seq=int(time.time() * 1000),
        t=time.time(),
        antenna=args.antenna,
        reads=reads,
    )
    with RfidlocClient(args.url, args.token) as api:
        result = api.post_reads(args.site, round_)
    print(f"accepted {result.accepted}, dropped {[d.reason for d in result.dropped]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
