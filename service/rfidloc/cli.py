"""The ``rfidloc`` command line.

Each verb's work lives in its own module and is imported only when the verb runs, so
``rfidloc --help`` stays fast and the core stays free of CLI concerns.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable
from pathlib import Path


def _progress(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def cmd_reproduce(args: argparse.Namespace) -> int:
    from rfidloc.reproduce import runner

    papers = list(runner.PAPERS) if args.paper == "all" else [args.paper]
    plots = Path(args.plots) if args.plots else None
    if plots:
        plots.mkdir(parents=True, exist_ok=True)
    results = runner.run_papers(
        papers, quick=args.quick, seed=args.seed, plots_dir=plots, progress=_progress
    )
    runner.print_results(results)
    if args.json:
        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        doc = runner.to_json(results, seed=args.seed, quick=args.quick)
        path.write_text(json.dumps(doc, indent=2, default=str) + "\n")
        _progress(f"wrote {path}")
    if args.markdown:
        path = Path(args.markdown)
        path.parent.mkdir(parents=True, exist_ok=True)
        cmd = "rfidloc " + " ".join(sys.argv[1:]) if sys.argv[1:] else "rfidloc reproduce"
        path.write_text(runner.markdown_report(results, args.seed, args.quick, cmd, md_path=path))
        _progress(f"wrote {path}")
    return 0


def _xy(text: str) -> tuple[float, float]:
    """One ``X,Y`` position in metres (``--layout``)."""
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not X,Y in metres (e.g. 0.4,0)") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise argparse.ArgumentTypeError(f"{text!r}: X and Y must be finite")
    return x, y


def cmd_plan(args: argparse.Namespace) -> int:
    from rfidloc.core import planning

    layout = args.layout
    if layout is not None and args.tags is not None and args.tags != len(layout):
        print(f"rfidloc plan: -M {args.tags} but --layout has {len(layout)} tags", file=sys.stderr)
        return 2
    try:
        report = planning.plan(
            sigma_db=args.sigma,
            q=args.q,
            delta_p_db=args.delta_p,
            d_max_m=args.d_max,
            d_min_m=args.d_min,
            phi_max_deg=args.phi_max,
            n_tags=args.tags if args.tags is not None else 3,
            sampling_rate_hz=args.sampling_rate,
            window_s=args.window,
            tags_xy=layout,
        )
    except ValueError as exc:
        print(f"rfidloc plan: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(report.as_dict(), indent=2))
    else:
        print(report.text())
    return 0


def cmd_serve(args: argparse.Namespace) -> int:
    import logging

    import uvicorn

    from rfidloc.service.app import create_app
    from rfidloc.service.settings import ServiceSettings

    overrides: dict[str, object] = {}
    if args.site:
        overrides["site_files"] = [Path(p) for p in args.site]
    if args.host:
        overrides["host"] = args.host
    if args.port is not None:
        overrides["port"] = args.port
    if args.zenoh_config:
        overrides["zenoh_config"] = Path(args.zenoh_config)
    if args.db:
        overrides["db_path"] = Path(args.db)
    settings = ServiceSettings(**overrides)  # type: ignore[arg-type]
    from rfidloc.service.adapters import resolve_site
    from rfidloc.sites import load_site

    for path in settings.site_files:
        try:
            resolve_site(load_site(path))
        except (OSError, ValueError) as exc:
            print(f"rfidloc serve: site file {path}: {exc}", file=sys.stderr)
            return 2
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s %(message)s")
    config = uvicorn.Config(
        create_app(settings),
        host=settings.host,
        port=settings.port,
        log_level="warning",
        # pose streams are small JSON batches at a high rate: compressing each message for
        # each client cost more CPU than anything but decoding (py-spy under the bench load)
        ws_per_message_deflate=False,
    )
    server = uvicorn.Server(config)
    zenoh_where = (
        f"zenoh config {settings.zenoh_config or 'from RFIDLOC_ZENOH_JSON5'}"
        if settings.zenoh_config or settings.zenoh_json5
        else f"zenoh {settings.zenoh_mode} listen={settings.zenoh_listen} "
        f"connect={settings.zenoh_connect}"
        if settings.zenoh_enabled
        else "zenoh disabled"
    )
    print(
        f"rfidloc serve: http://{settings.host}:{settings.port}/api/v1 ; {zenoh_where} ; "
        f"db {settings.db_path}",
        flush=True,
    )
    server.run()
    return 0


def cmd_openapi(args: argparse.Namespace) -> int:
    import yaml

    from rfidloc.service.app import openapi_document

    text = yaml.safe_dump(openapi_document(), sort_keys=False, allow_unicode=True)
    if args.output == "-":
        sys.stdout.write(text)
    else:
        Path(args.output).write_text(text, encoding="utf-8")
        _progress(f"wrote {args.output}")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from rfidloc.bench import runner

    suites = list(runner.SUITES) if args.suite == "all" else [args.suite]
    plots = Path(args.plots) if args.plots else None
    doc = runner.run_suites(
        suites,
        quick=args.quick,
        seed=args.seed,
        plots_dir=plots,
        progress=_progress,
        scale=args.scale,
        hf_readout=args.hf_readout,
        shards=args.shards,
        api_alone=args.api_alone,
    )
    print(doc.pop("_table"))
    if args.json:
        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(doc, indent=2, default=str) + "\n")
        _progress(f"wrote {path}")
    return 0


def cmd_client(args: argparse.Namespace) -> int:
    """The client verbs (poses, sites, history, bridge) live in ``rfidloc_client.cli_verbs``."""
    from rfidloc_client import cli_verbs

    return int(getattr(cli_verbs, args.client_verb)(args) or 0)


def _positive_list(
    kind: type[int] | type[float], what: str
) -> Callable[[str], list[int] | list[float]]:
    """An argparse ``type``: a comma-separated list of positive ``kind`` values."""

    def parse(text: str) -> list[int] | list[float]:
        try:
            values = [kind(v) for v in text.split(",")]
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{text!r} is not a comma-separated list of {what}"
            ) from None
        if any(v <= 0 for v in values):
            raise argparse.ArgumentTypeError(f"{text!r}: every {what[:-1]} must be positive")
        return values

    return parse


def add_client_verbs(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """``poses``, ``sites``, ``history`` and ``bridge llrp``; ``--url``/``--token`` on each."""
    conn = argparse.ArgumentParser(add_help=False)
    conn.add_argument("--url", help="service URL (default $RFIDLOC_URL or http://127.0.0.1:8000)")
    conn.add_argument("--token", help="bearer token (default $RFIDLOC_API_TOKEN)")

    po = sub.add_parser("poses", parents=[conn], help="latest poses as a table (--watch: live)")
    po.add_argument("--site", help="only this site (default: every site)")
    po.add_argument("--kinds", help="comma-separated robot,object,tag")
    po.add_argument("--watch", action="store_true", help="live table from the WebSocket")
    po.add_argument("--refresh", type=float, default=0.5, help="--watch redraw period, s")
    po.add_argument("--idle-exit", type=float, default=None, help="--watch: stop after S idle")
    po.set_defaults(func=cmd_client, client_verb="cmd_poses")

    si = sub.add_parser("sites", help="list, get or apply site documents")
    si_sub = si.add_subparsers(dest="sites_verb", required=True, metavar="ACTION")
    si_sub.add_parser("list", parents=[conn], help="every loaded site")
    sg = si_sub.add_parser("get", parents=[conn], help="print a site document")
    sg.add_argument("name")
    sg.add_argument("--format", choices=["yaml", "json"], default="yaml")
    sa = si_sub.add_parser("apply", parents=[conn], help="create or replace a site from a file")
    sa.add_argument("file", help="site YAML or JSON (validated before it is sent)")
    si.set_defaults(func=cmd_client, client_verb="cmd_sites")

    hi = sub.add_parser("history", parents=[conn], help="stored poses of one entity")
    hi.add_argument("entity")
    hi.add_argument("--site", required=True)
    hi.add_argument("--from", dest="t_from", help="unix seconds or ISO 8601")
    hi.add_argument("--to", dest="t_to", help="unix seconds or ISO 8601")
    hi.add_argument("--limit", type=int, default=1000)
    hi.add_argument("--format", choices=["csv", "json"], default="csv")
    hi.set_defaults(func=cmd_client, client_verb="cmd_history")

    br = sub.add_parser("bridge", help="forward a real reader's reports to the wire contract")
    br_sub = br.add_subparsers(dest="bridge_kind", required=True, metavar="KIND")
    ll = br_sub.add_parser("llrp", parents=[conn], help="LLRP reader via sllurp")
    ll.add_argument("host")
    ll.add_argument("--port", type=int, default=5084)
    ll.add_argument("--site", required=True)
    ll.add_argument("--reader-id", required=True, help="reader id in the site document")
    ll.add_argument(
        "--antennas",
        type=_positive_list(int, "AntennaIDs"),
        default=[1],
        help="comma-separated AntennaIDs",
    )
    ll.add_argument("--tx-power-dbm", type=float, help="default: the ROSpec's power table")
    ll.add_argument("--region", choices=["fcc", "etsi"], default="fcc", help="channel plan")
    ll.add_argument(
        "--channels-mhz",
        type=_positive_list(float, "frequencies"),
        help="comma-separated channel table, MHz (wins over --region)",
    )
    ll.add_argument("--zenoh-connect", action="append", help="publish on Zenoh (else REST)")
    ll.add_argument(
        "--zenoh-config", metavar="FILE", help="Zenoh JSON5 config file (TLS, user/password; wins)"
    )
    ll.add_argument("--duration", type=float, help="stop after S seconds")
    br.set_defaults(func=cmd_client, client_verb="cmd_bridge")


def cmd_scenarios(args: argparse.Namespace) -> int:
    from rfidloc.scenarios.schema import bundled_names, load_scenario

    rows = []
    for name in bundled_names():
        sc = load_scenario(name)
        rows.append((name, ",".join(sc.kinds()), f"{sc.duration_s:g} s", sc.description))
    if args.json:
        keys = ("name", "kinds", "duration", "description")
        print(json.dumps([dict(zip(keys, r, strict=True)) for r in rows], indent=2))
        return 0
    widths = [max(len(r[i]) for r in rows) for i in range(3)]
    for r in rows:
        print(f"{r[0]:<{widths[0]}}  {r[1]:<{widths[1]}}  {r[2]:>{widths[2]}}  {r[3]}")
    return 0


def cmd_emulate(args: argparse.Namespace) -> int:
    from rfidloc.emulate.options import kidnap_from_args
    from rfidloc.emulate.supervisor import emulate
    from rfidloc.scenarios.schema import ScenarioError

    try:
        return emulate(
            args.scenario,
            speed=args.speed,
            duration_s=args.duration,
            seed=args.seed,
            connect=args.connect,
            epoch=args.epoch,
            zenoh_config=args.zenoh_config,
            kidnap=kidnap_from_args(args),
        )
    except (ScenarioError, ValueError) as exc:
        print(f"rfidloc emulate: {exc}", file=sys.stderr)
        return 2


def cmd_demo(args: argparse.Namespace) -> int:
    from rfidloc.demo import run_demo

    return run_demo(
        args.scenario,
        http_port=args.port,
        zenoh_port=args.zenoh_port,
        seed=args.seed,
        speed=args.speed,
        duration_s=args.duration,
    )


def cmd_eval(args: argparse.Namespace) -> int:
    from rfidloc.evaluate import run_eval
    from rfidloc.scenarios.schema import ScenarioError

    try:
        return run_eval(
            args.scenario,
            duration_s=args.duration,
            speed=args.speed,
            seed=args.seed,
            json_path=Path(args.json) if args.json else None,
            plots_dir=Path(args.plots) if args.plots else None,
            offline=not args.no_offline,
            live=not args.offline_only,
            progress=_progress,
        )
    except ScenarioError as exc:
        print(f"rfidloc eval: {exc}", file=sys.stderr)
        return 2


def add_emulation_verbs(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Verbs of issue 4: scenarios, emulate, demo, eval."""
    sc = sub.add_parser("scenarios", help="list the bundled scenarios")
    sc.add_argument("--json", action="store_true", help="print JSON")
    sc.set_defaults(func=cmd_scenarios)

    em = sub.add_parser("emulate", help="run a scenario's reader emulators over Zenoh")
    em.add_argument("scenario", help="bundled scenario name or YAML path")
    em.add_argument("--speed", type=float, default=1.0, help="time factor (default 1: real time)")
    em.add_argument("--duration", type=float, help="simulated seconds (default: the scenario's)")
    em.add_argument("--seed", type=int, default=1, help="random seed (default 1)")
    em.add_argument(
        "--connect", action="append", metavar="ENDPOINT", help="Zenoh endpoint (tcp/127.0.0.1:7447)"
    )
    em.add_argument(
        "--zenoh-config", metavar="FILE", help="Zenoh JSON5 config file (TLS, user/password; wins)"
    )
    em.add_argument("--epoch", type=float, help=argparse.SUPPRESS)
    from rfidloc.emulate.options import add_kidnap_args

    add_kidnap_args(em)
    em.set_defaults(func=cmd_emulate)

    de = sub.add_parser("demo", help="the service plus the warehouse-demo emulators until Ctrl-C")
    de.add_argument("--scenario", default="warehouse-demo", help=argparse.SUPPRESS)
    de.add_argument("--port", type=int, default=8000, help="HTTP port (default 8000)")
    de.add_argument("--zenoh-port", type=int, default=7447, help="Zenoh port (default 7447)")
    de.add_argument("--seed", type=int, default=1, help=argparse.SUPPRESS)
    de.add_argument("--speed", type=float, default=1.0, help=argparse.SUPPRESS)
    de.add_argument("--duration", type=float, help=argparse.SUPPRESS)
    de.set_defaults(func=cmd_demo)

    ev = sub.add_parser("eval", help="end-to-end evaluation: emulators + service over Zenoh")
    ev.add_argument("scenario", help="bundled scenario name or YAML path")
    ev.add_argument("--duration", type=float, help="simulated seconds (default: the scenario's)")
    ev.add_argument("--speed", type=float, default=1.0, help="time factor (default 1)")
    ev.add_argument("--seed", type=int, default=1, help="random seed (default 1)")
    ev.add_argument("--json", metavar="PATH", help="write rows as JSON")
    ev.add_argument("--plots", metavar="DIR", help="write PNG plots into DIR")
    ev.add_argument("--no-offline", action="store_true", help="skip the offline comparison run")
    ev.add_argument(
        "--offline-only",
        action="store_true",
        help="only the in-process run of the same estimators on the same messages "
        "(no service, no network; a fixed epoch, so it repeats exactly)",
    )
    ev.set_defaults(func=cmd_eval)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rfidloc", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="verb", required=True, metavar="VERB")

    r = sub.add_parser("reproduce", help="run the papers' experiments and print their tables")
    r.add_argument("paper", choices=["deyle", "saab", "mi", "all"])
    r.add_argument("--quick", action="store_true", help="small run (under 3 minutes for all)")
    r.add_argument("--seed", type=int, default=1, help="random seed (default 1)")
    r.add_argument("--json", metavar="PATH", help="write rows as JSON")
    r.add_argument("--plots", metavar="DIR", help="write PNG plots into DIR")
    r.add_argument("--markdown", metavar="PATH", help="write the Markdown report")
    r.set_defaults(func=cmd_reproduce)

    pl = sub.add_parser(
        "plan", help="Saab & Msheik design formulas: Q, C, tag separation, error bounds"
    )
    pl.add_argument("--sigma", type=float, required=True, help="shadowing std, dB")
    pl.add_argument("--q", type=float, required=True, help="path-loss exponent")
    pl.add_argument("--delta-p", type=float, required=True, help="reader RSSI resolution, dB")
    pl.add_argument("--d-max", type=float, required=True, help="antenna range, m")
    pl.add_argument("--d-min", type=float, default=0.0, help="far-field start, m (default 0)")
    pl.add_argument("--phi-max", type=float, default=70.0, help="main-lobe half width, deg")
    pl.add_argument(
        "-M", "--tags", type=int, help="tags per object (default 3, or --layout's count)"
    )
    pl.add_argument("--sampling-rate", type=float, default=1.0, help="RSSI samples/s per tag")
    pl.add_argument("--window", type=float, default=0.0, help="moving-average window, s")
    pl.add_argument(
        "--layout",
        nargs="+",
        type=_xy,
        metavar="X,Y",
        help="the object's tag positions in its own frame, m (sets -M; warns when collinear)",
    )
    pl.add_argument("--json", action="store_true", help="print JSON")
    pl.set_defaults(func=cmd_plan)

    sv = sub.add_parser("serve", help="run the localisation service (REST, WebSocket, Zenoh)")
    sv.add_argument("--site", action="append", metavar="FILE", help="site YAML (repeatable)")
    sv.add_argument("--host", help="HTTP host (default 127.0.0.1, or RFIDLOC_HOST)")
    sv.add_argument("--port", type=int, help="HTTP port (default 8000, or RFIDLOC_PORT)")
    sv.add_argument("--zenoh-config", metavar="FILE", help="Zenoh JSON5 config file")
    sv.add_argument("--db", metavar="PATH", help="SQLite file (default var/rfidloc.sqlite3)")
    sv.set_defaults(func=cmd_serve)

    oa = sub.add_parser("openapi", help="write the service's OpenAPI document (YAML)")
    oa.add_argument("-o", "--output", default="openapi.yaml", help="path, or - for stdout")
    oa.set_defaults(func=cmd_openapi)

    be = sub.add_parser("bench", help="benchmarks: estimators vs baselines, service under load")
    be.add_argument("suite", choices=["estimators", "service", "all"])
    be.add_argument("--quick", action="store_true", help="short run (CI keeps it working)")
    be.add_argument("--json", metavar="PATH", help="write the rows and machine as JSON")
    be.add_argument("--plots", metavar="DIR", help="write the scaling plots (PNG) into DIR")
    be.add_argument("--seed", type=int, default=1, help="random seed (default 1)")
    be.add_argument(
        "--scale",
        type=float,
        default=1.0,
        help="service bench: fraction of the issue's robots and objects (default 1)",
    )
    be.add_argument(
        "--hf-readout",
        choices=["reader", "robot"],
        default="reader",
        help="service bench: an HF robot's 8 readers publish one payload each (reader) or "
        "one 8-round batch per period (robot); default reader",
    )
    be.add_argument(
        "--shards",
        action="store_true",
        help="service bench: run the service as 4 shards (RFIDLOC_SHARD_READERS: HF robots, "
        "each half of the fixed readers, UHF robots) plus an API instance (mirror_poses)",
    )
    be.add_argument(
        "--api-alone",
        action="store_true",
        help="service bench: only the API instance, with the shards' pose streams at the full "
        "load replayed to it, and the REST and WebSocket probes (no reads, no estimators)",
    )
    be.set_defaults(func=cmd_bench)

    add_client_verbs(sub)
    add_emulation_verbs(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
