"""The client verbs of the ``rfidloc`` command: ``poses``, ``sites``, ``history``, ``events``,
``bridge``.

``rfidloc.cli`` defines the arguments and calls :func:`run`; the handlers import the client
only when they run, so ``rfidloc --help`` stays fast.

Every expected failure is one line on stderr and an exit status (:data:`EXIT_STATUSES`),
never a stack trace: no service at the URL, a refused token, an unknown site or entity, an
invalid value, a site file that does not validate.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterable
from typing import Any, TextIO

from rfidloc import wire
from rfidloc_client._common import MQTT_PORT, host_port

CLEAR = "\x1b[H\x1b[2J"

# The exit statuses of the client verbs (README, "First steps against the demo").
EXIT_OK = 0
EXIT_REFUSED = 1
"""The service refused the request: unknown site or entity, bad token, invalid value."""
EXIT_USAGE = 2
"""Bad arguments or an invalid input file; nothing was sent (argparse's own status too)."""
EXIT_UNREACHABLE = 3
"""No service answered at the URL."""

NAMES_SHOWN = 8
"""An unknown site or entity error lists at most this many of the valid ones."""


class CliError(Exception):
    """An expected failure: one line for the person at the terminal, and the exit status."""

    def __init__(self, message: str, status: int) -> None:
        super().__init__(message)
        self.status = status


def _command(args: argparse.Namespace) -> str:
    """``rfidloc poses``, ``rfidloc sites get``, ... as the person typed it."""
    verb = args.client_verb.removeprefix("cmd_")
    sub = getattr(args, "sites_verb", None) or getattr(args, "bridge_kind", None)
    return f"rfidloc {verb} {sub}" if sub else f"rfidloc {verb}"


def no_service(url: str, reason: str = "") -> CliError:
    """The error of a URL nothing answers on, with what to do about it."""
    why = f" ({reason})" if reason else ""
    return CliError(
        f"no service at {url}{why}: is `rfidloc serve` or `make demo` running? pass --url",
        EXIT_UNREACHABLE,
    )


def _names(names: list[str]) -> str:
    shown = ", ".join(names[:NAMES_SHOWN]) or "none"
    return shown + (f", ... ({len(names)} in all)" if len(names) > NAMES_SHOWN else "")


def _refusal(exc: Any, args: argparse.Namespace) -> CliError:
    """One line for an :class:`ApiError`; an unknown site or entity lists the valid ones."""
    detail = exc.detail
    if isinstance(detail, list):  # 422: [{"loc": [...], "msg": ...}]
        detail = "; ".join(
            f"{'.'.join(str(p) for p in d.get('loc', [])[1:])}: {d.get('msg')}"
            if isinstance(d, dict)
            else str(d)
            for d in detail
        )
    text = str(detail)
    if exc.status in (401, 403):
        text = f"{text}: pass --token or set RFIDLOC_API_TOKEN"
    elif exc.status == 404 and text.startswith("unknown site"):
        text += f" (sites: {_names(_site_names(args))})"
    elif exc.status == 404 and text.startswith("unknown entity"):
        site = getattr(args, "site", None)
        text += f" (entities: {_names(_entity_names(args, site))})" if site else ""
    return CliError(f"{text} [HTTP {exc.status}]", EXIT_REFUSED)


def _site_names(args: argparse.Namespace) -> list[str]:
    from rfidloc_client import RfidlocClient

    try:
        with RfidlocClient(args.url, args.token) as api:
            return sorted(s.name for s in api.sites().sites)
    except Exception:  # only a hint: the error line is printed either way
        return []


def _entity_names(args: argparse.Namespace, site: str) -> list[str]:
    from rfidloc_client import RfidlocClient

    try:
        with RfidlocClient(args.url, args.token) as api:
            return sorted(e.entity_id for e in api.entities(site).entities)
    except Exception:  # only a hint, as above
        return []


def run(args: argparse.Namespace) -> int:
    """Run the client verb ``args.client_verb``; an expected failure is one stderr line."""
    import httpx
    from pydantic import ValidationError

    from rfidloc_client import ApiError, Endpoint, StreamUnauthorised

    verbs: dict[str, Callable[[argparse.Namespace], int]] = {
        "cmd_poses": cmd_poses,
        "cmd_sites": cmd_sites,
        "cmd_history": cmd_history,
        "cmd_events": cmd_events,
        "cmd_bridge": cmd_bridge,
        "cmd_forward": cmd_forward,
    }
    url = Endpoint.resolve(getattr(args, "url", None)).base_url
    try:
        try:
            return verbs[args.client_verb](args)
        except httpx.TimeoutException:
            raise CliError(
                f"the service at {url} did not answer in time; is it overloaded? pass --url",
                EXIT_UNREACHABLE,
            ) from None
        except httpx.TransportError as exc:
            raise no_service(url, _reason(exc)) from None
        except ApiError as exc:
            raise _refusal(exc, args) from None
        except StreamUnauthorised:
            raise CliError(
                f"the service at {url} refused the stream: pass --token or set RFIDLOC_API_TOKEN",
                EXIT_REFUSED,
            ) from None
        except ValidationError as exc:  # a site document built in memory
            from rfidloc.yamldoc import validation_summary

            raise CliError(validation_summary(exc), EXIT_USAGE) from None
        except ValueError as exc:  # a site file (rfidloc.yamldoc.DocumentError) and the like
            raise CliError(str(exc), EXIT_USAGE) from None
        except BrokenPipeError:
            raise  # (handled below: not a file problem)
        except OSError as exc:  # a file that cannot be read
            where = f"{exc.filename}: " if exc.filename else ""
            raise CliError(f"{where}{exc.strerror or exc}", EXIT_USAGE) from None
    except CliError as exc:
        print(f"{_command(args)}: {exc}", file=sys.stderr)
        return exc.status
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `rfidloc ... | head`: the reader has what it wanted
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_OK


def _reason(exc: BaseException) -> str:
    """``connection refused``, ``name or service not known``: the OS's words, lower case."""
    text = str(exc) or type(exc).__name__
    if "] " in text:  # "[Errno 111] Connection refused"
        text = text.split("] ", 1)[1]
    return text[:1].lower() + text[1:]


def _sigma_xy(pose: wire.PoseMessage) -> float:
    """sqrt of the largest eigenvalue of the x-y covariance block (1-sigma major axis, m)."""
    a, b, d = pose.cov[0][0], pose.cov[0][1], pose.cov[1][1]
    half_trace, det = (a + d) / 2.0, a * d - b * b
    return math.sqrt(max(half_trace + math.sqrt(max(half_trace**2 - det, 0.0)), 0.0))


def pose_table(poses: Iterable[wire.PoseMessage], now: float) -> str:
    """A fixed-width table of poses, one row per entity, sorted by site and id.

    x and y are in the row's ``frame``: ``world``, or ``robot/{id}`` for a tag estimated
    relative to its robot; the entity column is as wide as the longest id.
    """
    ordered = sorted(poses, key=lambda q: (q.site, q.entity_id))
    wide = max([28, *(len(p.entity_id) for p in ordered)])
    frame_w = max([12, *(len(p.frame) for p in ordered)])
    header = (
        f"{'site':<12} {'entity':<{wide}} {'kind':<6} {'status':<12} {'frame':<{frame_w}} "
        f"{'x m':>8} {'y m':>8} {'theta deg':>9} {'sigma m':>8} {'age s':>7}"
    )
    rows = [header, "-" * len(header)]
    for p in ordered:
        theta = "" if p.theta is None else f"{math.degrees(p.theta):9.1f}"
        rows.append(
            f"{p.site:<12} {p.entity_id:<{wide}} {p.kind:<6} {p.status:<12} {p.frame:<{frame_w}} "
            f"{p.x:8.3f} {p.y:8.3f} {theta:>9} {_sigma_xy(p):8.3f} {now - p.t_update:7.1f}"
        )
    return "\n".join(rows)


def cmd_poses(args: argparse.Namespace, out: TextIO | None = None) -> int:
    """Print the latest poses once, or keep a live table (``--watch``) from the WebSocket."""
    out = out or sys.stdout  # looked up at call time (tests capture it)
    from rfidloc_client import RfidlocClient, SyncPoseStream

    kinds = args.kinds or None  # a list, checked by the parser (rfidloc.cli)
    if not args.watch:
        with RfidlocClient(args.url, args.token) as api:
            names = [args.site] if args.site else [s.name for s in api.sites().sites]
            poses = [p for name in names for p in api.poses(name, kinds)]
        print(pose_table(poses, time.time()), file=out)
        return 0
    latest: dict[tuple[str, str], wire.PoseMessage] = {}
    last_draw = 0.0
    last_heard = time.monotonic()
    stream = SyncPoseStream(args.url, args.token, site=args.site, kinds=kinds)
    where = stream.endpoint.ws_url(args.site, None, kinds)

    def on_state(state: str) -> None:
        if state == "connecting" and stream.connects == 0:
            print(CLEAR + f"connecting to {where} ... (Ctrl-C stops)", file=out, flush=True)

    def on_retry(failures: int, delay: float, exc: BaseException) -> None:
        """Say why the table is not there; with ``--idle-exit``, give up after that long."""
        if args.idle_exit is not None and time.monotonic() - last_heard > args.idle_exit:
            raise no_service(stream.endpoint.base_url, _reason(exc))
        print(
            CLEAR + f"connecting to {where}: attempt {failures} failed ({_reason(exc)}); "
            f"retrying in {delay:.1f} s (Ctrl-C stops)",
            file=out,
            flush=True,
        )

    stream.on_state, stream.on_retry = on_state, on_retry
    try:
        for batch in stream.batches(idle_timeout_s=args.idle_exit):
            last_heard = time.monotonic()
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


def cmd_sites(args: argparse.Namespace, out: TextIO | None = None) -> int:
    """``sites list``, ``sites get S`` (YAML or JSON) and ``sites apply FILE``."""
    out = out or sys.stdout  # looked up at call time (tests capture it)
    from rfidloc.sites import dump_site
    from rfidloc_client import RfidlocClient
    from rfidloc_client.rest import DEFAULT_TIMEOUT_S

    timeout = SITE_APPLY_TIMEOUT_S if args.sites_verb == "apply" else DEFAULT_TIMEOUT_S
    with RfidlocClient(args.url, args.token, timeout_s=timeout) as api:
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


SITE_APPLY_TIMEOUT_S = 120.0
"""``sites apply`` waits this long: the service builds the site's estimators (a map
matcher's power map, a floor map's index) before it answers."""


def cmd_events(args: argparse.Namespace, out: TextIO | None = None) -> int:
    """A site's zone and entity events between ``--from`` and ``--to`` (on ``t``), oldest
    first, as CSV or JSON lines (the newest ``--limit``; one request)."""
    out = out or sys.stdout
    from rfidloc_client import RfidlocClient

    types = [t for t in (args.type or "").split(",") if t] or None
    query = (args.t_from, args.t_to, types, args.entity, args.zone, args.limit)
    with RfidlocClient(args.url, args.token) as api:
        if args.format == "csv":
            out.write(api.events_csv(args.site, *query))
        else:
            for event in api.events(args.site, *query):
                out.write(event.model_dump_json() + "\n")
    return 0


def cmd_history(args: argparse.Namespace, out: TextIO | None = None) -> int:
    """Stored poses of one entity between ``--from`` and ``--to`` as CSV or JSON lines;
    a ``--limit`` beyond one request's page is fetched page by page (by time)."""
    out = out or sys.stdout  # looked up at call time (tests capture it)
    from rfidloc_client import RfidlocClient

    csv = args.format == "csv"
    printed = 0
    t_from = args.t_from
    last: float | None = None
    at_last = 0  # rows already printed whose t_update is ``last`` (the next page repeats them)
    more = False
    with RfidlocClient(args.url, args.token) as api:
        while True:
            # one pose more than asked for tells whether the answer was cut at --limit
            ask = min(args.limit - printed + at_last + 1, HISTORY_PAGE)
            if csv:
                header, *lines = api.history_csv(
                    args.site, args.entity, t_from, args.t_to, ask
                ).splitlines(keepends=True)
                rows = [(float(line.split(",", 1)[0]), line) for line in lines]
                if printed == 0:
                    out.write(header)
            else:
                poses = api.history(args.site, args.entity, t_from, args.t_to, ask)
                rows = [(p.t_update, p.model_dump_json() + "\n") for p in poses]
            full_page = len(rows) == ask
            fresh = rows[at_last:] if last is not None else rows
            for t_update, line in fresh:
                if printed == args.limit:
                    more = True
                    break
                out.write(line)
                printed += 1
                at_last = at_last + 1 if t_update == last else 1
                last = t_update
            if more or not full_page or not fresh:
                break
            t_from = last
    if more:
        print(
            f"{_command(args)}: the first {args.limit} poses only (oldest first); more are "
            f"stored after t_update {last!r}: pass --from {last!r} or a larger --limit",
            file=sys.stderr,
        )
    return 0


HISTORY_PAGE = 10_000
"""Poses asked for per request (the service's default ``RFIDLOC_HISTORY_LIMIT_MAX``)."""


def _zenoh_config_ok(path: str | None, verb: str) -> bool:
    """A bad ``--zenoh-config`` file is named on one line, once, before anything connects."""
    if path is None:
        return True
    from rfidloc.zenoh_config import client_config

    try:
        client_config([], config_file=path)
    except ValueError as exc:
        print(f"rfidloc bridge {verb}: {exc}", file=sys.stderr)
        return False
    return True


def cmd_forward(args: argparse.Namespace) -> int:
    """``forward CONFIG.yaml``: a site's poses and events to webhooks and MQTT."""
    import logging

    import zenoh

    from rfidloc_client import forward

    try:
        config = forward.load_config(args.config)
        logging.basicConfig(level=logging.INFO, format="%(message)s")
        return forward.run(config)
    except ValueError as exc:  # the config, or a secret's variable not set
        print(f"rfidloc forward: {exc}", file=sys.stderr)
        return 2
    except zenoh.ZError as exc:
        print(f"rfidloc forward: zenoh: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:  # the metrics port is taken, the queue file cannot be opened
        print(f"rfidloc forward: {exc}", file=sys.stderr)
        return 1


def cmd_bridge(args: argparse.Namespace) -> int:
    """``bridge llrp HOST`` / ``bridge impinj-iot URL...``: a reader's reports as read rounds."""
    if args.bridge_kind == "impinj-iot":
        return cmd_bridge_impinj_iot(args)
    if args.bridge_kind in ("speedway-connect", "impinj-iot-webhook", "impinj-iot-mqtt"):
        return cmd_bridge_receiver(args)
    if args.bridge_kind == "ros2":
        return cmd_bridge_ros2(args)
    from rfidloc_client import llrp_bridge

    antennas = args.antennas or [1]  # lists: checked by the parser (rfidloc.cli)
    try:
        readers = _llrp_readers(args.hosts, args.reader_id, args.port)
    except ValueError as exc:
        print(f"rfidloc bridge llrp: {exc}", file=sys.stderr)
        return 2
    first, more = readers[0], readers[1:]
    config = llrp_bridge.BridgeConfig(
        host=first.host,
        port=first.port,
        site=args.site,
        reader_id=first.reader_id,
        more_readers=more,
        antennas=antennas,
        tx_power_dbm=args.tx_power_dbm,
        sweep_dbm=args.sweep_dbm,
        dwell_s=args.dwell,
        channels_mhz=args.channels_mhz,
        fallback_channels_mhz=llrp_bridge.REGION_CHANNELS_MHZ.get(args.region),
        zenoh_connect=args.zenoh_connect or [],
        zenoh_config=args.zenoh_config,
        url=args.url,
        token=args.token,
        duration_s=args.duration,
    )
    if not _zenoh_config_ok(config.zenoh_config, "llrp"):
        return 2
    import zenoh

    try:
        return llrp_bridge.run_bridge(config)
    except zenoh.ZError as exc:  # e.g. the router refused the credentials
        print(f"rfidloc bridge llrp: zenoh: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:  # a reader refused or is unreachable (ReaderUnreachable names it)
        print(f"rfidloc bridge llrp: {exc}", file=sys.stderr)
        return 1


def cmd_bridge_ros2(args: argparse.Namespace) -> int:
    """``bridge ros2 SITE.yaml --robot ID``: a robot's ROS 2 inputs to the bus, signed with
    its key (:mod:`rfidloc_client.ros2_bridge`) until stopped or ``--duration``."""
    import time

    import zenoh

    from rfidloc.busauth import InputSigner
    from rfidloc.procs import Stopped, StopSignals
    from rfidloc.sites import load_site
    from rfidloc.zenoh_config import client_config
    from rfidloc_client.ros2_bridge import Ros2Bridge, robot_inputs

    verb = "rfidloc bridge ros2"
    try:
        site = load_site(args.site_file)
        inputs = robot_inputs(site, args.robot or [])
        signer = InputSigner.from_env(f"ros2-bridge-{site.name}")
        ros_conf = client_config(  # default: the ROS graph is on the bus's network
            args.ros_connect or args.zenoh_connect or [],
            config_file=args.ros_config or (None if args.ros_connect else args.zenoh_config),
        )
        bus_conf = client_config(args.zenoh_connect or [], config_file=args.zenoh_config)
    except (OSError, ValueError) as exc:
        print(f"{verb}: {exc}", file=sys.stderr)
        return 2
    bridge = Ros2Bridge(inputs, ros_conf, bus_conf, signer)
    unsigned = bridge.unsigned()
    if signer.enabled and unsigned:
        print(f"{verb}: no key for {', '.join(unsigned)} (RFIDLOC_SOURCE_KEY)", file=sys.stderr)
        return 2
    if not signer.enabled:
        print(f"{verb}: RFIDLOC_SOURCE_KEY and RFIDLOC_BUS_KEY unset: forwarding unsigned")
    try:
        bridge.open()
    except zenoh.ZError as exc:
        bridge.close()
        print(f"{verb}: zenoh: {exc}", file=sys.stderr)
        return 1
    print(f"{verb}: forwarding {len(inputs)} inputs of {site.name}", flush=True)
    try:
        with StopSignals():
            end = None if args.duration is None else time.monotonic() + args.duration
            while end is None or time.monotonic() < end:
                time.sleep(0.2)
    except Stopped:
        pass
    finally:
        bridge.close()
        print(f"{verb}: {bridge.counts}", flush=True)
    return 0


def _llrp_readers(hosts: list[str], reader_ids: list[str], port: int) -> list[Any]:
    """``HOST`` or ``HOST:PORT`` paired with ``--reader-id``; ``ValueError`` names a mismatch."""
    from rfidloc_client.llrp_bridge import LlrpReader

    if len(hosts) != len(reader_ids):
        raise ValueError(f"{len(hosts)} HOSTs but {len(reader_ids)} --reader-id: give one per HOST")
    out = []
    for host, reader_id in zip(hosts, reader_ids, strict=True):
        name, sep, tail = host.rpartition(":")
        bare_ipv6 = host.count(":") > 1 and not host.startswith("[")
        if sep and tail.isdigit() and not bare_ipv6:
            out.append(LlrpReader(name.strip("[]"), int(tail), reader_id))
        else:
            out.append(LlrpReader(host, port, reader_id))
    return out


def cmd_bridge_impinj_iot(args: argparse.Namespace) -> int:
    """``bridge impinj-iot URL...``: IoT Device Interface event streams as read rounds."""
    import logging

    from rfidloc_client import impinj_bridge

    try:
        readers = impinj_bridge.readers_from(args.stream_urls, args.reader_id)
    except ValueError as exc:
        print(f"rfidloc bridge impinj-iot: {exc}", file=sys.stderr)
        return 2
    if not _zenoh_config_ok(args.zenoh_config, "impinj-iot"):
        return 2
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    config = impinj_bridge.IotBridgeConfig(
        site=args.site,
        readers=readers,
        username=args.user,
        password=args.password,
        verify_tls=not args.insecure,
        retry_s=args.retry,
        zenoh_connect=args.zenoh_connect or [],
        zenoh_config=args.zenoh_config,
        url=args.url,
        token=args.token,
        duration_s=args.duration,
    )
    import zenoh

    try:
        return impinj_bridge.run_bridge(config)
    except zenoh.ZError as exc:
        print(f"rfidloc bridge impinj-iot: zenoh: {exc}", file=sys.stderr)
        return 1
    except impinj_bridge.ReaderRefused as exc:
        print(f"rfidloc bridge impinj-iot: {exc}", file=sys.stderr)
        return 1


def cmd_bridge_receiver(args: argparse.Namespace) -> int:
    """``bridge speedway-connect`` / ``impinj-iot-webhook`` / ``impinj-iot-mqtt``: a reader's
    pushed JSON (HTTP POSTs, or MQTT messages) as read rounds."""
    import logging

    from rfidloc_client import impinj_bridge

    verb = f"rfidloc bridge {args.bridge_kind}"
    mqtt = args.bridge_kind == "impinj-iot-mqtt"
    address = args.broker if mqtt else args.listen
    where = host_port(address, MQTT_PORT if mqtt else None)
    names = dict(item.partition("=")[::2] for item in args.reader_name)
    if where is None:
        what = "BROKER" if mqtt else "--listen"
        print(f"{verb}: {what} {address!r} is not HOST:PORT", file=sys.stderr)
        return 2
    host, port = where
    if any(not k or not v for k, v in names.items()) or any("=" not in i for i in args.reader_name):
        print(f"{verb}: --reader-name takes NAME=ID", file=sys.stderr)
        return 2
    password = None
    if mqtt and args.password_env:
        password = os.environ.get(args.password_env)
        if password is None:
            print(f"{verb}: --password-env: ${args.password_env} is not set", file=sys.stderr)
            return 2
    if not _zenoh_config_ok(args.zenoh_config, args.bridge_kind):
        return 2
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    common: dict[str, Any] = {
        "site": args.site,
        "reader_id": args.reader_id,
        "names": names,
        "zenoh_connect": args.zenoh_connect or [],
        "zenoh_config": args.zenoh_config,
        "url": args.url,
        "token": args.token,
        "duration_s": args.duration,
    }
    import zenoh

    try:
        if mqtt:
            return impinj_bridge.run_mqtt_subscriber(
                impinj_bridge.MqttConfig(
                    broker_host=host,
                    broker_port=port,
                    topic=args.topic,
                    username=args.username,
                    password=password,
                    **common,
                )
            )
        kind = "impinj-iot" if args.bridge_kind == "impinj-iot-webhook" else "speedway-connect"
        return impinj_bridge.run_receiver(
            impinj_bridge.ReceiverConfig(kind=kind, listen_host=host, listen_port=port, **common)
        )
    except zenoh.ZError as exc:
        print(f"{verb}: zenoh: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:  # the port is taken, or the broker is unreachable
        print(f"{verb}: {'broker' if mqtt else 'listen'} {address}: {exc}", file=sys.stderr)
        return 1


def dump_json(obj: object, out: TextIO | None = None) -> None:
    """Pretty JSON on ``out``."""
    out = out or sys.stdout  # looked up at call time (tests capture it)
    print(json.dumps(obj, indent=2, default=str), file=out)
