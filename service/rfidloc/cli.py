"""The ``rfidloc`` command line.

Each verb's work lives in its own module and is imported only when the verb runs, so
``rfidloc --help`` stays fast and the core stays free of CLI concerns.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rfidloc.procs import NotReady, Stopped, StopSignals

if TYPE_CHECKING:
    from rfidloc.service.settings import ServiceSettings


def _progress(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def cmd_reproduce(args: argparse.Namespace) -> int:
    from rfidloc.reproduce import runner

    papers = list(runner.PAPERS) if args.paper == "all" else [args.paper]
    if (args.repeats is not None or args.variants) and (args.paper != "deyle" or args.update):
        print(
            "rfidloc reproduce: --repeats and --variants are for deyle alone, and not with "
            "--update (the document holds every repeat and variant)",
            file=sys.stderr,
        )
        return 2
    if args.variants:
        from rfidloc.reproduce import deyle

        known = ("kld", *deyle.PHASE_VARIANTS)
        unknown = [v for v in args.variants.split(",") if v not in known]
        if unknown:
            print(
                f"rfidloc reproduce: --variants: {unknown[0]!r} is none of {', '.join(known)}",
                file=sys.stderr,
            )
            return 2
    old_doc: dict[str, Any] | None = None
    if args.update:
        try:
            old_doc = json.loads(Path(args.update).read_text())
            runner.check_update(old_doc, args.seed, args.quick)
        except (OSError, ValueError) as e:
            print(f"rfidloc reproduce: --update {args.update}: {e}", file=sys.stderr)
            return 2
    md_old = ""
    if old_doc is not None and args.markdown:
        md_path = Path(args.markdown)
        md_old = md_path.read_text() if md_path.exists() else ""
        try:  # before the run: a report that cannot be spliced fails now, not after it
            runner.stored_results(old_doc, md_old, set(papers))
        except ValueError as e:
            print(f"rfidloc reproduce: --markdown {args.markdown}: {e}", file=sys.stderr)
            return 2
    plots = Path(args.plots) if args.plots else None
    if plots:
        plots.mkdir(parents=True, exist_ok=True)
    results = runner.run_papers(
        papers,
        quick=args.quick,
        seed=args.seed,
        plots_dir=plots,
        progress=_progress,
        repeats=args.repeats,
        variants=tuple(args.variants.split(",")) if args.variants else None,
    )
    runner.print_results(results)
    cmd = "rfidloc " + " ".join(sys.argv[1:]) if sys.argv[1:] else "rfidloc reproduce"
    fresh = runner.to_json(results, seed=args.seed, quick=args.quick, command=cmd)
    docs: list[tuple[Path, dict[str, Any]]] = []
    if args.json:
        docs.append((Path(args.json), fresh))
    commands = fresh["commands"]
    if old_doc is not None:
        merged = runner.update_json(
            old_doc, results, seed=args.seed, quick=args.quick, command=cmd, old_md=md_old
        )
        docs.append((Path(args.update), merged))
        commands = merged["commands"]
    for path, doc in docs:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(doc, indent=2, default=str) + "\n")
        _progress(f"wrote {path}")
    if args.markdown:
        path = Path(args.markdown)
        path.parent.mkdir(parents=True, exist_ok=True)
        if old_doc is not None:
            kept = runner.stored_results(old_doc, md_old, set(papers))
            order = {p: i for i, p in enumerate(runner.PAPERS)}
            results = sorted([*results, *kept], key=lambda r: order[r.paper])
        text = runner.markdown_report(results, args.seed, args.quick, commands, md_path=path)
        path.write_text(text)
        _progress(f"wrote {path}")
    return 0


def _repeats(text: str) -> tuple[int, int]:
    """``FIRST-LAST`` repeats of a reproduction (``--repeats``)."""
    try:
        first, last = (int(v) for v in text.split("-"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not FIRST-LAST (e.g. 5-19)") from None
    if not 0 <= first <= last:
        raise argparse.ArgumentTypeError(f"{text!r}: need 0 <= FIRST <= LAST")
    return first, last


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
    """Run the service until SIGINT (Ctrl-C), SIGTERM or SIGHUP: a clean stop exits 0."""
    try:
        with StopSignals() as stop:
            return _serve(args, stop)
    except Stopped as stopped:
        print(f"rfidloc serve: stopped by {stopped.name}", flush=True)
        return 0


def _serve(args: argparse.Namespace, stop: StopSignals) -> int:
    import logging

    from pydantic import ValidationError

    from rfidloc.service.settings import ServiceSettings, settings_error
    from rfidloc.service.storage import DataDirInUse, DataDirLock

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
    try:
        settings = ServiceSettings(**overrides)  # type: ignore[arg-type]
    except ValidationError as exc:
        print(f"rfidloc serve: {settings_error(exc)}", file=sys.stderr)
        return 2
    from rfidloc.estimation import resolve_site
    from rfidloc.service.api.sites import floor_discs
    from rfidloc.site_budget import check_budget
    from rfidloc.sites import load_site
    from rfidloc.yamldoc import DocumentError

    for path in settings.site_files:
        try:
            site = load_site(path)
            resolved = resolve_site(site)
            check_budget(site, resolved, settings.site_max_bytes)
        except DocumentError as exc:  # names the file, and the line or the field
            print(f"rfidloc serve: {exc}", file=sys.stderr)
            return 2
        except OSError as exc:
            print(f"rfidloc serve: site file {path}: {exc.strerror or exc}", file=sys.stderr)
            return 2
        except ValueError as exc:
            print(f"rfidloc serve: site file {path}: {exc}", file=sys.stderr)
            return 2
        for line in [d.text() for d in floor_discs(resolved)] + site.deprecations():
            print(f"rfidloc serve: site file {path}: {line}", flush=True)
    if (taken := _port_taken(settings)) is not None:
        print(f"rfidloc serve: {taken}", file=sys.stderr)
        return 2
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s %(message)s")
    lock = DataDirLock(settings.db_path)  # one service per data directory, until it exits
    try:
        if str(settings.db_path) != ":memory:":
            settings.db_path.parent.mkdir(parents=True, exist_ok=True)
            lock.acquire()
    except (DataDirInUse, OSError) as exc:
        print(f"rfidloc serve: {exc}", file=sys.stderr)
        return 2
    try:
        return _run_server(settings, stop)
    finally:
        lock.release()


def _port_taken(settings: ServiceSettings) -> str | None:
    """What to tell a person when another process holds the HTTP port or a Zenoh listen
    endpoint (checked before anything starts), or None when both are free."""
    from rfidloc.ports import endpoint_in_use, in_use

    if in_use(settings.host, settings.port):
        return (
            f"HTTP port {settings.host}:{settings.port} is in use by another process: "
            "choose another with --port (or RFIDLOC_PORT)"
        )
    if not settings.zenoh_enabled:
        return None
    if settings.zenoh_config or settings.zenoh_json5:
        from rfidloc.zenoh_config import session_config

        try:
            conf = session_config(config_file=settings.zenoh_config, json5=settings.zenoh_json5)
            listen = json.loads(conf.get_json("listen/endpoints"))
        except Exception:  # a bad config: the session reports it as it opens
            return None
        if isinstance(listen, dict):  # per mode: {"router": [...], "peer": [...]}
            listen = listen.get(settings.zenoh_mode, [e for v in listen.values() for e in v])
        where = (
            f"listen/endpoints in {settings.zenoh_config}"
            if settings.zenoh_config
            else "listen/endpoints in RFIDLOC_ZENOH_JSON5"
        )
    else:
        listen = settings.zenoh_listen
        where = "RFIDLOC_ZENOH_LISTEN (e.g. '[\"tcp/127.0.0.1:7448\"]') or a --zenoh-config file"
    for endpoint in listen:
        if isinstance(endpoint, str) and endpoint_in_use(endpoint):
            return (
                f"Zenoh port {endpoint} is in use by another process: choose another with {where}"
            )
    return None


def _run_server(settings: ServiceSettings, stop: StopSignals) -> int:
    """uvicorn with the service app until it stops (``rfidloc serve``)."""
    import uvicorn

    from rfidloc.service.app import create_app

    config = uvicorn.Config(
        create_app(settings),
        host=settings.host,
        port=settings.port,
        log_level="warning",
        # pose streams are small JSON batches at a high rate: compressing each message for
        # each client cost more CPU than anything but decoding (py-spy under the bench load)
        ws_per_message_deflate=False,
        ws_max_size=settings.ws_max_message_bytes,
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
    # uvicorn takes SIGINT and SIGTERM while it runs (a graceful shutdown: the lifespan stops
    # the engine and writes the final snapshots), then raises the signal again, which lands
    # in ``stop`` and ends here as Stopped instead of killing the process (exit -15) or
    # raising KeyboardInterrupt through asyncio (Ctrl-C's double traceback). SIGHUP, which
    # uvicorn leaves alone, asks it to shut down the same way.
    stop.on_signal = lambda _signum: setattr(server, "should_exit", True)
    with stop.held():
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


def cmd_zenoh_acl(args: argparse.Namespace) -> int:
    from rfidloc.sites import load_site
    from rfidloc.zenoh_acl import identities, router_config

    try:
        sites = [load_site(p) for p in args.site]
        conf = router_config(args.template, sites, keep_role_publishers=args.keep_role_publishers)
    except (OSError, ValueError) as exc:
        print(f"rfidloc zenoh-acl: {exc}", file=sys.stderr)
        return 2
    text = json.dumps(conf, indent=2) + "\n"
    if args.output == "-":
        sys.stdout.write(text)
    else:
        Path(args.output).write_text(text, encoding="utf-8")
        _progress(f"wrote {args.output}")
    listing = sys.stderr if args.output == "-" else sys.stdout  # never mixed with the config
    for user, keys in identities(sites).items():
        print(f"{user}: {' '.join(keys)}", file=listing)
    return 0


def cmd_keys_derive(args: argparse.Namespace) -> int:
    """Print the input key of each source (``rfidloc.busauth.source_key``), derived from
    ``RFIDLOC_BUS_KEY``, which is read from the environment only and never printed, of
    ``--generation`` or else the source's generation in ``RFIDLOC_SOURCE_KEY_GENERATIONS``
    (default 1)."""
    from rfidloc.busauth import (
        GENERATIONS_ENV,
        GENERATIONS_FILE_ENV,
        bus_key,
        check_source,
        format_source_key,
        generations_from_env,
        is_source_key,
        source_key,
    )
    from rfidloc.sites import load_site

    secret = os.environ.get("RFIDLOC_BUS_KEY", "").strip()
    if len(secret) < 16 or is_source_key(secret):
        print(
            "rfidloc keys derive: set RFIDLOC_BUS_KEY to the service's bus key (at least 16 "
            "characters) in this command's environment",
            file=sys.stderr,
        )
        return 2
    sources = list(args.source)
    try:
        in_force = generations_from_env()
        for path in args.site or []:
            site = load_site(path)
            sources += [f"{site.name}/reader/{r.id}" for r in site.readers]
            sources += [f"{site.name}/robot/{r.id}" for r in site.robots]
        issue = {check_source(s): args.generation or in_force.get(s, 1) for s in sources}
        revoked = [s for s, generation in issue.items() if generation == 0]
        if revoked:
            raise ValueError(
                f"{', '.join(revoked)} revoked ({GENERATIONS_ENV}: generation 0): no key to "
                "issue (--generation N issues one of generation N)"
            )
    except (OSError, ValueError) as exc:
        print(f"rfidloc keys derive: {exc}", file=sys.stderr)
        return 2
    if not sources:
        print("rfidloc keys derive: name a SOURCE or a --site file", file=sys.stderr)
        return 2
    master = bus_key(secret)
    told = os.environ.get(GENERATIONS_ENV) is not None or bool(os.environ.get(GENERATIONS_FILE_ENV))
    for source, generation in issue.items():
        if told and in_force.get(source, 1) != generation:
            print(
                f"rfidloc keys derive: {source} is at generation {in_force.get(source, 1)} in "
                f"{GENERATIONS_ENV} (or its file): the service takes this key of generation "
                f"{generation} once it says {source}={generation}",
                file=sys.stderr,
            )
        print(format_source_key(source, source_key(master, source, generation), generation))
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

    return cli_verbs.run(args)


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


def _sweep_levels(text: str) -> list[float]:
    """An argparse ``type``: two or more distinct transmit powers, dBm, comma-separated."""
    try:
        levels = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of dBm") from None
    if len(levels) < 2 or len(set(levels)) != len(levels):
        raise argparse.ArgumentTypeError(f"{text!r}: a sweep needs two or more distinct levels")
    return levels


def _kinds_arg(text: str) -> list[str]:
    """An argparse ``type``: comma-separated entity kinds, each one of the wire contract's."""
    from typing import get_args

    from rfidloc.wire import EntityKind

    valid = get_args(EntityKind)
    kinds = [k.strip() for k in text.split(",") if k.strip()]
    unknown = [k for k in kinds if k not in valid]
    if unknown or not kinds:
        raise argparse.ArgumentTypeError(
            f"unknown kind {unknown[0] if unknown else text!r}: choose from {', '.join(valid)}"
        )
    return kinds


def _time_arg(text: str) -> str:
    """An argparse ``type``: unix seconds or an ISO 8601 time (what the history endpoint takes)."""
    from datetime import datetime

    try:
        float(text)
    except ValueError:
        try:
            datetime.fromisoformat(text.replace("Z", "+00:00"))
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{text!r} is neither unix seconds nor ISO 8601 (e.g. 2025-06-01T08:00:00Z)"
            ) from None
    return text


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"{text} must be a positive number")
    return value


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} must be at least 1")
    return value


def _generation(text: str) -> int:
    from rfidloc.busauth import MAX_GENERATION

    value = _positive_int(text)
    if value > MAX_GENERATION:
        raise argparse.ArgumentTypeError(f"{value} is over {MAX_GENERATION}")
    return value


def add_client_verbs(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """``poses``, ``sites``, ``history``, ``bridge llrp|impinj-iot``; ``--url``/``--token`` on
    each."""
    conn = argparse.ArgumentParser(add_help=False)
    conn.add_argument("--url", help="service URL (default $RFIDLOC_URL or http://127.0.0.1:8000)")
    conn.add_argument("--token", help="bearer token (default $RFIDLOC_API_TOKEN)")

    po = sub.add_parser("poses", parents=[conn], help="latest poses as a table (--watch: live)")
    po.add_argument("--site", help="only this site (default: every site)")
    po.add_argument("--kinds", type=_kinds_arg, help="comma-separated robot,object,tag")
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
    hi.add_argument("--from", dest="t_from", type=_time_arg, help="unix seconds or ISO 8601")
    hi.add_argument("--to", dest="t_to", type=_time_arg, help="unix seconds or ISO 8601")
    hi.add_argument("--limit", type=_positive_int, default=1000, help="at most N poses")
    hi.add_argument("--format", choices=["csv", "json"], default="csv")
    hi.set_defaults(func=cmd_client, client_verb="cmd_history")

    ev = sub.add_parser("events", parents=[conn], help="zone and entity events of a site")
    ev.add_argument("--site", required=True)
    ev.add_argument("--from", dest="t_from", type=_time_arg, help="unix seconds or ISO 8601")
    ev.add_argument("--to", dest="t_to", type=_time_arg, help="unix seconds or ISO 8601")
    ev.add_argument("--type", help="comma-separated: entered,exited,dwell,moved,appeared,lost")
    ev.add_argument("--entity", help="one entity's events")
    ev.add_argument("--zone", help="one zone's events")
    ev.add_argument("--limit", type=_positive_int, default=1000, help="the newest N events")
    ev.add_argument("--format", choices=["csv", "json"], default="csv")
    ev.set_defaults(func=cmd_client, client_verb="cmd_events")
    fw = sub.add_parser(
        "forward", help="deliver a site's poses and events to webhooks and MQTT (a process)"
    )
    fw.add_argument("config", metavar="CONFIG.yaml", help="targets (docs/integrations.md)")
    fw.set_defaults(func=cmd_client, client_verb="cmd_forward")

    br = sub.add_parser("bridge", help="forward a real reader's reports to the wire contract")
    br_sub = br.add_subparsers(dest="bridge_kind", required=True, metavar="KIND")
    ll = br_sub.add_parser("llrp", parents=[conn], help="LLRP reader via sllurp")
    ll.add_argument(
        "hosts", nargs="+", metavar="HOST", help="reader address, HOST or HOST:PORT; several"
    )
    ll.add_argument("--port", type=int, default=5084, help="LLRP port of a HOST without one")
    ll.add_argument("--site", required=True)
    ll.add_argument(
        "--reader-id",
        action="append",
        required=True,
        help="reader id in the site document, once per HOST in the same order",
    )
    ll.add_argument(
        "--antennas",
        type=_positive_list(int, "AntennaIDs"),
        default=[1],
        help="comma-separated AntennaIDs",
    )
    power = ll.add_mutually_exclusive_group()
    power.add_argument("--tx-power-dbm", type=float, help="default: the ROSpec's power table")
    power.add_argument(
        "--sweep-dbm",
        type=_sweep_levels,
        metavar="DBM,DBM,...",
        help="sweep the transmit power through these levels; each pass is one batch (a sweep)",
    )
    ll.add_argument(
        "--dwell", type=_positive_float, default=0.25, help="seconds at each sweep level"
    )
    ll.add_argument(
        "--region",
        choices=["fcc", "etsi"],
        default="fcc",
        help="channel plan when the reader reports no frequency table",
    )
    ll.add_argument(
        "--channels-mhz",
        type=_positive_list(float, "frequencies"),
        help="comma-separated channel table, MHz, in ChannelIndex order (wins over the reader's)",
    )
    ll.add_argument("--zenoh-connect", action="append", help="publish on Zenoh (else REST)")
    ll.add_argument(
        "--zenoh-config", metavar="FILE", help="Zenoh JSON5 config file (TLS, user/password; wins)"
    )
    ll.add_argument("--duration", type=float, help="stop after S seconds")
    io = br_sub.add_parser(
        "impinj-iot", parents=[conn], help="Impinj IoT Device Interface HTTP event stream"
    )
    io.add_argument(
        "stream_urls",
        nargs="+",
        metavar="URL",
        help="reader address or stream URL (https://HOST/api/v1/data/stream); several: one each",
    )
    io.add_argument("--site", required=True)
    io.add_argument(
        "--reader-id",
        action="append",
        required=True,
        help="reader id in the site document, once per URL in the same order",
    )
    io.add_argument("--user", default="root", help="reader login (HTTP basic auth)")
    io.add_argument("--password", default="impinj", help="reader password")
    io.add_argument(
        "--insecure", action="store_true", help="accept the reader's self-signed certificate"
    )
    io.add_argument("--retry", type=float, default=1.0, help="reconnect delay after a drop, s")
    io.add_argument("--zenoh-connect", action="append", help="publish on Zenoh (else REST)")
    io.add_argument(
        "--zenoh-config", metavar="FILE", help="Zenoh JSON5 config file (TLS, user/password; wins)"
    )
    io.add_argument("--duration", type=float, help="stop after S seconds")
    receivers = (
        ("speedway-connect", "receive Impinj Speedway Connect's HTTP POST JSON", "reader_name"),
        ("impinj-iot-webhook", "receive the Impinj IoT Device Interface's webhook", "hostname"),
        (
            "impinj-iot-mqtt",
            "subscribe to the Impinj IoT Device Interface's MQTT output",
            "hostname",
        ),
    )
    for kind, what, name_field in receivers:
        sc = br_sub.add_parser(kind, parents=[conn], help=what)
        if kind == "impinj-iot-mqtt":
            sc.add_argument("broker", metavar="BROKER", help="MQTT broker, HOST or HOST:PORT")
            sc.add_argument("--topic", required=True, help="the reader's MQTT topic (filter)")
            sc.add_argument("--username", help="broker user")
            sc.add_argument(
                "--password-env",
                metavar="VAR",
                help="environment variable holding the broker password (kept off the command line)",
            )
        else:
            sc.add_argument(
                "--listen",
                default="127.0.0.1:8081",
                metavar="HOST:PORT",
                help="where to receive POSTs",
            )
        sc.add_argument("--site", required=True)
        sc.add_argument("--reader-id", required=True, help="id of reports of no named reader")
        sc.add_argument(
            "--reader-name",
            action="append",
            default=[],
            metavar="NAME=ID",
            help=f"a reader's {name_field} and its reader id (several readers)",
        )
        sc.add_argument("--zenoh-connect", action="append", help="publish on Zenoh (else REST)")
        sc.add_argument(
            "--zenoh-config",
            metavar="FILE",
            help="Zenoh JSON5 config file (TLS, user/password; wins)",
        )
        sc.add_argument("--duration", type=float, help="stop after S seconds")
    r2 = br_sub.add_parser(
        "ros2", help="a robot's ROS 2 inputs (odometry, initialpose) to the bus, signed"
    )
    r2.add_argument("site_file", metavar="SITE.yaml", help="the site document (its ros2: block)")
    r2.add_argument("--robot", action="append", help="robot id (default: every robot with inputs)")
    r2.add_argument("--ros-connect", action="append", help="the ROS side's Zenoh router")
    r2.add_argument("--ros-config", metavar="FILE", help="Zenoh JSON5 of the ROS side (wins)")
    r2.add_argument("--zenoh-connect", action="append", help="the service's bus")
    r2.add_argument("--zenoh-config", metavar="FILE", help="Zenoh JSON5 of the bus side (wins)")
    r2.add_argument("--duration", type=float, help="stop after S seconds")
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
        if args.log is not None:
            from rfidloc.replay import record_scenario

            summary = record_scenario(
                args.scenario, args.log, seed=args.seed, duration_s=args.duration
            )
            print(json.dumps(summary))
            return 0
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
        with StopSignals():  # a stop signal anywhere in the run ends it with one line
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
    except NotReady as exc:  # the service it started did not come up
        print(f"rfidloc eval: {exc}", file=sys.stderr)
        return 1
    except Stopped as stopped:  # before the emulators started, or while it wrote the results
        print(f"rfidloc eval: stopped by {stopped.name}; no results", file=sys.stderr)
        return 128 + stopped.signum


def cmd_calibrate(args: argparse.Namespace) -> int:
    from rfidloc.calibrate import CalibrationError, LogError, run_calibrate

    try:
        return run_calibrate(
            args.logs,
            truth=args.truth,
            site_path=args.site,
            fmt=args.format,
            out=args.out,
            json_path=args.json,
            offsets_only=args.offsets_only,
            folds=args.folds,
            phase_offsets=args.phase_offsets,
            truncated=args.truncated,
            fold_order=args.fold_order,
            refit=args.refit.split(",") if args.refit else (),
            localise_heldout=args.localise_heldout,
            reflectors=() if args.reflectors == "none" else tuple(args.reflectors.split(",")),
            reflector_stage=args.reflector_stage,
            selection=args.selection,
            geometry=() if args.geometry == "none" else tuple(args.geometry.split(",")),
            tag_angle=() if args.tag_angle == "none" else tuple(args.tag_angle.split(",")),
            residual_field=args.residual_field,
            read_model_fit=args.read_model_fit,
            progress=_progress,
        )
    except (CalibrationError, LogError, OSError) as exc:
        print(f"rfidloc calibrate: {exc}", file=sys.stderr)
        return 2


def add_calibrate_verb(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """``rfidloc calibrate LOG... --truth T --site S``: the site's RF model from reads at
    known positions."""
    ca = sub.add_parser(
        "calibrate", help="fit a site's RSSI model (and phase offsets) from logs with truth"
    )
    ca.add_argument("logs", nargs="+", metavar="LOG", help="log file, folder or .tar.xz archive")
    ca.add_argument("--truth", required=True, metavar="TRUTH.json", help="ground truth file")
    ca.add_argument("--site", required=True, metavar="SITE.yaml", help="the site document")
    ca.add_argument("--format", help="log format (guessed when omitted)")
    ca.add_argument("--out", metavar="CALIBRATED.yaml", help="write the site with the model")
    ca.add_argument("--json", metavar="OUT", help="write the rows as JSON")
    ca.add_argument(
        "--offsets-only",
        action="store_true",
        help="refit only the antenna, tag and channel offsets, keeping the site's model",
    )
    ca.add_argument(
        "--refit",
        metavar="GROUPS",
        help="--offsets-only: also let these change besides the antennas (tag, channel; "
        "comma-separated), kept if their k-fold error is lower",
    )
    ca.add_argument("--folds", type=int, default=5, help="k of the k-fold over positions")
    ca.add_argument(
        "--fold-order",
        choices=["blocks", "interleaved"],
        default="blocks",
        help="positions (in log order) into folds as contiguous blocks (default) or one by one",
    )
    ca.add_argument(
        "--reflectors",
        default="floor,wall",
        metavar="KINDS",
        help="multipath forms tried on the best linear form, one plane each (floor, wall; "
        "comma-separated; 'none': log-distance forms only)",
    )
    ca.add_argument(
        "--reflector-stage",
        choices=["last", "first"],
        default="last",
        help="try the reflectors on the best form without them (last, default), or put the "
        "first in every form and try the others (and none) in its place (first)",
    )
    ca.add_argument(
        "--geometry",
        default="tag-dipole",
        metavar="TERMS",
        help="geometry terms tried on the best form after the per-tag stage, each alone and "
        "together: tag-dipole (the tags' dipole pattern, its axis fitted; the default), "
        "antenna-yaw (each antenna's aim fitted); comma-separated, 'none': neither",
    )
    ca.add_argument(
        "--tag-angle",
        default="symmetric,signed",
        metavar="SIDES",
        help="per-tag angle-loss tables tried on the best linear form (several tags only): "
        "symmetric (in |phi|), signed (in phi, each side its own); comma-separated (default "
        "both), 'none': no per-tag angle loss",
    )
    ca.add_argument(
        "--selection",
        choices=["stack", "best"],
        default="stack",
        help="predict held-out reads with every candidate's prediction combined by stacking "
        "weights fitted on the k-fold (stack, default) or with the form of lowest k-fold "
        "error alone (best); --out writes the best form either way",
    )
    ca.add_argument(
        "--phase-offsets", action="store_true", help="also fit phase offsets per antenna/channel"
    )
    ca.add_argument(
        "--read-model-fit",
        choices=["disagreements", "likelihood"],
        default="disagreements",
        help="UHF tag filter's read/no-read model: fewest disagreements with one threshold "
        "(default) or the probit likelihood with a threshold per survey tag (the reflection "
        "loss every 0.5 dB; the threshold written is the tags' mean)",
    )
    ca.add_argument(
        "--truncated",
        action="store_true",
        help="also fit a Gaussian truncated at the lowest RSSI logged (logs that keep "
        "successful reads only)",
    )
    ca.add_argument(
        "--localise-heldout",
        action="store_true",
        help="also, per position, calibrate on the other positions and localise the site's "
        "fixed_tag tags from the held-out position's reads (leave-one-position-out errors)",
    )
    ca.add_argument(
        "--residual-field",
        action="store_true",
        help="also fit each fixed antenna's residual field (a Gaussian process of the model's "
        "mean residuals at the surveyed positions) and write it with --out (used by "
        "fixed_tag's residual_field variants)",
    )
    ca.set_defaults(func=cmd_calibrate)


def add_emulation_verbs(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """The simulation verbs: scenarios, emulate, demo, eval."""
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
    em.add_argument(
        "--log",
        metavar="OUT.jsonl",
        help="no bus: write what the emulators would publish to a JSON-lines log, as "
        "'rfidloc record' writes it (a fixed epoch, as fast as it is simulated)",
    )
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

    ev = sub.add_parser(
        "eval",
        help="end-to-end evaluation: emulators + service over Zenoh",
        description="Start 'rfidloc serve' with the scenario's site and 'rfidloc emulate' "
        "SCENARIO connected to it (loopback, free ports, a temporary database), score every "
        "published pose against the scenario's truth, then run the same estimators in process "
        "on the same messages and compare. Prints a table of accuracy and read-to-pose latency "
        "per entity and kind; --json writes the rows. Ctrl-C or SIGTERM stops the service and "
        "the emulators and prints (and writes) the results so far, marked partial.",
    )
    ev.add_argument("scenario", help="bundled scenario name (see 'rfidloc scenarios') or YAML")
    ev.add_argument(
        "--duration",
        type=float,
        help="simulated seconds (default: the scenario's, at most 120)",
    )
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


def cmd_replay(args: argparse.Namespace) -> int:
    from rfidloc.logs import LogError
    from rfidloc.replay import LiveTarget, format_report, run_replay

    target = LiveTarget(args.url, args.token, args.connect or (), args.zenoh_config)
    try:
        with StopSignals():  # a stop signal ends the replay, its sessions closed, one line
            doc = run_replay(
                args.logs,
                args.site,
                fmt=args.format,
                truth_path=args.truth,
                speed=None if args.fast else args.speed,
                offline=args.offline,
                seed=args.seed,
                reader_id=args.reader_id,
                target=target,
                json_path=args.json,
                compare=args.compare_offline,
                progress=_progress,
            )
    except (LogError, ValueError, OSError) as exc:
        print(f"rfidloc replay: {exc}", file=sys.stderr)
        return 2
    except Stopped as stopped:
        print(f"rfidloc replay: stopped by {stopped.name}; no results", file=sys.stderr)
        return 128 + stopped.signum
    print(format_report(doc))
    return 0


def cmd_record(args: argparse.Namespace) -> int:
    import threading

    from rfidloc.replay import record

    stop = threading.Event()  # a stop signal ends the recording, which is then complete
    summary: dict[str, object] = {}
    bag: dict[str, object] = {}
    bag_errors: list[BaseException] = []
    bag_thread = None
    if args.ros2_bag:
        from rfidloc.ros2bag import record_bag

        def run_bag() -> None:
            try:
                bag.update(
                    record_bag(
                        args.ros2_bag,
                        domain_id=args.ros2_domain,
                        connect=args.connect or (),
                        zenoh_config=args.zenoh_config,
                        duration_s=args.duration,
                        stop=stop,
                    )
                )
            except BaseException as exc:  # reported below, once the recording ends
                bag_errors.append(exc)
                stop.set()

        bag_thread = threading.Thread(target=run_bag, name="rfidloc-ros2-bag")
        bag_thread.start()
    try:
        with StopSignals(on_signal=lambda _sig: stop.set()) as signals, signals.held():
            summary = record(
                args.site,
                args.out,
                connect=args.connect or (),
                zenoh_config=args.zenoh_config,
                duration_s=args.duration,
                stop=stop,
            )
    except Stopped:
        pass
    except (ValueError, OSError) as exc:
        print(f"rfidloc record: {exc}", file=sys.stderr)
        return 2
    finally:
        if bag_thread is not None:
            stop.set()
            bag_thread.join()
    if bag_errors:
        print(f"rfidloc record: --ros2-bag: {bag_errors[0]}", file=sys.stderr)
        return 2
    print(json.dumps(summary | ({"ros2_bag": bag} if bag else {})))
    return 0


def add_log_verbs(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """``record`` and ``replay`` (docs/replay.md)."""
    zen = argparse.ArgumentParser(add_help=False)
    zen.add_argument(
        "--connect", action="append", metavar="ENDPOINT", help="Zenoh endpoint (tcp/127.0.0.1:7447)"
    )
    zen.add_argument(
        "--zenoh-config", metavar="FILE", help="Zenoh JSON5 config file (TLS, user/password; wins)"
    )
    rec = sub.add_parser("record", parents=[zen], help="write a site's reads, odometry, truth")
    rec.add_argument("site", help="site name")
    rec.add_argument("out", help="JSON-lines file to write")
    rec.add_argument("--duration", type=float, help="stop after S seconds (default: Ctrl-C)")
    rec.add_argument(
        "--ros2-bag",
        metavar="DIR",
        help="also write what rmw_zenoh's keys of --ros2-domain carry to a new ROS 2 bag "
        "(MCAP) in DIR (docs/ros2.md)",
    )
    rec.add_argument(
        "--ros2-domain", type=int, default=0, metavar="N", help="ROS domain id (default 0)"
    )
    rec.set_defaults(func=cmd_record)

    rp = sub.add_parser("replay", parents=[zen], help="feed recorded logs to the estimators")
    rp.add_argument("logs", nargs="+", metavar="LOG", help="file, folder or .tar.xz archive")
    rp.add_argument("--site", required=True, metavar="SITE.yaml", help="the site document")
    rp.add_argument(
        "--format",
        help="jsonl, csv, sllurp-csv, rfid-locate, adarf, speedway-connect, impinj-iot, or a "
        "CSV format YAML file (default: guessed from the file names and headers)",
    )
    rp.add_argument("--truth", metavar="TRUTH.json", help="ground truth: score the poses")
    pace = rp.add_mutually_exclusive_group()
    pace.add_argument("--speed", type=float, default=1.0, help="time factor (default 1)")
    pace.add_argument("--fast", action="store_true", help="as fast as the service takes it")
    rp.add_argument("--offline", action="store_true", help="the estimators in process")
    rp.add_argument("--json", metavar="OUT", help="write the report and rows as JSON")
    rp.add_argument(
        "--compare-offline",
        action="store_true",
        help="live: also run the log offline and report whether the poses are the same",
    )
    rp.add_argument("--seed", type=int, default=0, help="offline estimators' seed (default 0)")
    rp.add_argument(
        "--reader-id",
        help="replace every round's reader id by this one (default: the site's reader when "
        "it has exactly one UHF reader)",
    )
    rp.add_argument("--url", help="service URL (default $RFIDLOC_URL or http://127.0.0.1:8000)")
    rp.add_argument("--token", help="write token (default $RFIDLOC_API_TOKEN)")
    rp.set_defaults(func=cmd_replay)


DESCRIPTION = "rfidloc: networked RFID localisation (service, emulators, clients, the papers)."
EPILOG = "Run 'rfidloc VERB --help' for a verb's options; README.md lists every verb."


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rfidloc", description=DESCRIPTION, epilog=EPILOG)
    sub = p.add_subparsers(dest="verb", required=True, metavar="VERB")

    r = sub.add_parser("reproduce", help="run the papers' experiments and print their tables")
    r.add_argument("paper", choices=["deyle", "saab", "mi", "all"])
    r.add_argument("--quick", action="store_true", help="small run (under 3 minutes for all)")
    r.add_argument("--seed", type=int, default=1, help="random seed (default 1)")
    r.add_argument("--json", metavar="PATH", help="write rows as JSON")
    r.add_argument("--plots", metavar="DIR", help="write PNG plots into DIR")
    r.add_argument("--markdown", metavar="PATH", help="write the Markdown report")
    r.add_argument(
        "--update",
        metavar="PATH",
        help="replace only these papers' rows in the JSON document at PATH (an earlier full "
        "run with the same --seed and --quick), keeping the others'; with --markdown, the "
        "report there keeps the other papers' sections and its summary is recomputed",
    )
    r.add_argument(
        "--repeats",
        type=_repeats,
        metavar="FIRST-LAST",
        help="deyle only: run only these repeats of the full run (0-19), with the same seeds, "
        "e.g. 5-19 for the repeats no variant setting was chosen on",
    )
    r.add_argument(
        "--variants",
        metavar="NAMES",
        help="deyle only: run only these variants besides the faithful filters "
        "(comma-separated, e.g. phase+sensitivity+disc,phase+sensitivity+disc+calibrated)",
    )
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

    za = sub.add_parser(
        "zenoh-acl", help="a router config with one Zenoh user per reader and robot of the sites"
    )
    za.add_argument("site", nargs="+", help="site YAML files")
    za.add_argument("--template", required=True, help="router JSON5 to start from")
    za.add_argument("-o", "--output", default="-", help="path, or - for stdout (default)")
    za.add_argument(
        "--keep-role-publishers",
        action="store_true",
        help="keep the template's users that may publish every input (a demo's emulator)",
    )
    za.set_defaults(func=cmd_zenoh_acl)

    ke = sub.add_parser("keys", help="issue the signing keys of readers and robots")
    ke_sub = ke.add_subparsers(dest="keys_verb", required=True, metavar="ACTION")
    kd = ke_sub.add_parser(
        "derive",
        help="print each source's key (RFIDLOC_SOURCE_KEY of its reader or robot), derived "
        "from RFIDLOC_BUS_KEY in the environment",
    )
    kd.add_argument("source", nargs="*", help="SITE/reader/ID or SITE/robot/ID")
    kd.add_argument(
        "--site", action="append", metavar="FILE", help="every reader and robot of a site YAML"
    )
    kd.add_argument(
        "--generation",
        type=_generation,
        metavar="N",
        help="the key's generation (1 to 1000000; default: the source's in "
        "RFIDLOC_SOURCE_KEY_GENERATIONS, else 1): bump it to revoke the source's earlier keys",
    )
    kd.set_defaults(func=cmd_keys_derive)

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
    add_log_verbs(sub)
    add_calibrate_verb(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
