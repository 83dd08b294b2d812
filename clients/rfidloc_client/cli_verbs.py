"""The client verbs of the ``rfidloc`` command: ``poses``, ``sites``, ``history``, ``bridge``.

``rfidloc.cli`` defines the arguments and calls these handlers; the handlers import the
client only when they run, so ``rfidloc --help`` stays fast.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Iterable
from typing import TextIO

from rfidloc import wire

CLEAR = "\x1b[H\x1b[2J"


def _sigma_xy(pose: wire.PoseMessage) -> float:
    """sqrt of the largest eigenvalue of the x-y covariance block (1-sigma major axis, m)."""
    a, b, d = pose.cov[0][0], pose.cov[0][1], pose.cov[1][1]
    half_trace, det = (a + d) / 2.0, a * d - b * b
    return math.sqrt(max(half_trace + math.sqrt(max(half_trace**2 - det, 0.0)), 0.0))


def pose_table(poses: Iterable[wire.PoseMessage], now: float) -> str:
    """A fixed-width table of poses, one row per entity, sorted by site and id."""
    header = (
        f"{'site':<12} {'entity':<28} {'kind':<6} {'status':<12} "
        f"{'x m':>8} {'y m':>8} {'theta deg':>9} {'sigma m':>8} {'age s':>7}"
    )
    rows = [header, "-" * len(header)]
    for p in sorted(poses, key=lambda q: (q.site, q.entity_id)):
        theta = "" if p.theta is None else f"{math.degrees(p.theta):9.1f}"
        rows.append(
            f"{p.site:<12} {p.entity_id:<28} {p.kind:<6} {p.status:<12} "
            f"{p.x:8.3f} {p.y:8.3f} {theta:>9} {_sigma_xy(p):8.3f} {now - p.t_update:7.1f}"
        )
    return "\n".join(rows)


def cmd_poses(args: argparse.Namespace, out: TextIO = sys.stdout) -> int:
    """Print the latest poses once, or keep a live table (``--watch``) from the WebSocket."""
    from rfidloc_client import RfidlocClient, SyncPoseStream

    kinds = args.kinds.split(",") if args.kinds else None
    if not args.watch:
        with RfidlocClient(args.url, args.token) as api:
            names = [args.site] if args.site else [s.name for s in api.sites().sites]
            poses = [p for name in names for p in api.poses(name, kinds)]
        print(pose_table(poses, time.time()), file=out)
        return 0
    latest: dict[tuple[str, str], wire.PoseMessage] = {}
    last_draw = 0.0
    try:
        stream = SyncPoseStream(args.url, args.token, site=args.site, kinds=kinds)
        for batch in stream.batches(idle_timeout_s=args.idle_exit):
            if batch.type == "snapshot":
                latest.clear()
            for p in batch.poses:
                latest[(p.site, p.entity_id)] = p
            now = time.time()
            if now - last_draw >= args.refresh:
                last_draw = now
                print(CLEAR + pose_table(latest.values(), now), file=out, flush=True)
    except KeyboardInterrupt:
        pass
    print(pose_table(latest.values(), time.time()), file=out, flush=True)
    return 0


def cmd_sites(args: argparse.Namespace, out: TextIO = sys.stdout) -> int:
    """``sites list``, ``sites get S`` (YAML or JSON) and ``sites apply FILE``."""
    from rfidloc.sites import dump_site
    from rfidloc_client import RfidlocClient

    with RfidlocClient(args.url, args.token) as api:
        if args.sites_verb == "apply":
            result = api.put_site(args.file)
            verb = "created" if result.created else "updated"
            print(f"site {result.name} {verb} ({result.entities} estimators)", file=out)
            for line in [d.text() for d in result.floor_discs] + result.notes:
                print(f"  {line}", file=out)
        elif args.sites_verb == "get":
            site = api.site(args.name)
            text = site.model_dump_json(indent=2) if args.format == "json" else dump_site(site)
            print(text.rstrip("\n"), file=out)
        else:
            for s in api.sites().sites:
                print(
                    f"{s.name:<16} readers={s.readers} robots={s.robots} objects={s.objects} "
                    f"estimators={s.entities}  {s.description}",
                    file=out,
                )
    return 0


def cmd_history(args: argparse.Namespace, out: TextIO = sys.stdout) -> int:
    """Stored poses of one entity between ``--from`` and ``--to`` as CSV or JSON lines."""
    from rfidloc_client import RfidlocClient

    with RfidlocClient(args.url, args.token) as api:
        if args.format == "csv":
            out.write(api.history_csv(args.site, args.entity, args.t_from, args.t_to, args.limit))
        else:
            for p in api.history(args.site, args.entity, args.t_from, args.t_to, args.limit):
                print(p.model_dump_json(), file=out)
    return 0


def cmd_bridge(args: argparse.Namespace) -> int:
    """``bridge llrp HOST``: an LLRP reader's tag reports as wire-contract read rounds."""
    from rfidloc_client import llrp_bridge

    antennas = args.antennas or [1]  # lists: checked by the parser (rfidloc.cli)
    channels = args.channels_mhz or llrp_bridge.REGION_CHANNELS_MHZ.get(args.region)
    config = llrp_bridge.BridgeConfig(
        host=args.host,
        port=args.port,
        site=args.site,
        reader_id=args.reader_id,
        antennas=antennas,
        tx_power_dbm=args.tx_power_dbm,
        channels_mhz=channels,
        zenoh_connect=args.zenoh_connect or [],
        zenoh_config=args.zenoh_config,
        url=args.url,
        token=args.token,
        duration_s=args.duration,
    )
    if config.zenoh_config is not None:
        from rfidloc.zenoh_config import client_config

        try:
            client_config([], config_file=config.zenoh_config)  # a bad file fails here, once
        except ValueError as exc:
            print(f"rfidloc bridge llrp: {exc}", file=sys.stderr)
            return 2
    import zenoh

    try:
        return llrp_bridge.run_bridge(config)
    except zenoh.ZError as exc:  # e.g. the router refused the credentials
        print(f"rfidloc bridge llrp: zenoh: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:  # the reader refused or is unreachable
        print(f"rfidloc bridge llrp: reader {args.host}:{args.port}: {exc}", file=sys.stderr)
        return 1


def dump_json(obj: object, out: TextIO = sys.stdout) -> None:
    """Pretty JSON on ``out``."""
    print(json.dumps(obj, indent=2, default=str), file=out)
