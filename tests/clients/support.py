"""Test support shared by the client, dashboard and deployment tests.

:class:`ObjectFeeder` is a real Zenoh publisher of wire-contract read rounds: the objects of a
site move along circles in front of their fixed antenna and the feeder publishes the mean RSSI
of each tag (Saab & Msheik eq. 4, the site's own ``PathLossModel``). ``jam()`` switches to
RSSIs no object pose explains, so the matchers turn ``lost``; ``track()`` switches back.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import zenoh

from rfidloc import wire
from rfidloc.core.pathloss import PathLossModel
from rfidloc.ports import free_port
from rfidloc.procs import ChildProcess, wait_ready
from rfidloc.sites import Site, load_site
from rfidloc_client.local import serve_process
from rfidloc_client.zenoh_poses import client_config

DATA = Path(__file__).parent / "data"
YARD = DATA / "yard.yaml"


def object_pose(index: int, t: float) -> tuple[float, float, float]:
    """Where object ``index`` is at time ``t`` (slow circles 1.5-2.3 m in front of the gate)."""
    phase = 0.6 * t + 2.0 * index
    return 1.7 + 0.5 * index + 0.3 * math.cos(phase), 0.4 * math.sin(phase), 0.2 * index


def object_rssi(site: Site, object_id: str, pose: tuple[float, float, float]) -> dict[str, float]:
    """Mean RSSI (dBm) of each tag of the object at ``pose`` seen by its antenna (eq. 4)."""
    obj = site.object(object_id)
    assert obj is not None
    reader = site.reader(obj.observed_by.reader)
    assert reader is not None
    antenna = reader.antenna(obj.observed_by.antenna)
    assert antenna is not None
    model = obj.path_loss or PathLossModel()
    x, y, theta = pose
    out = {}
    for tag in obj.tags:
        tx = x + math.cos(theta) * tag.x - math.sin(theta) * tag.y - antenna.pose.x
        ty = y + math.sin(theta) * tag.x + math.cos(theta) * tag.y - antenna.pose.y
        phi = wire_angle(math.atan2(ty, tx) - antenna.pose.theta)
        out[tag.epc] = round(float(model.mean_rss_dbm(math.hypot(tx, ty), phi)), 1)
    return out


def wire_angle(a: float) -> float:
    """Wrap to (-pi, pi]."""
    return math.atan2(math.sin(a), math.cos(a))


@dataclass
class ObjectFeeder:
    """Publishes one read round per period for every fixed reader antenna of the site."""

    connect: list[str]
    site: Site
    period_s: float = 0.2
    pose_of: Callable[[int, float], tuple[float, float, float]] = object_pose
    """Where object ``index`` is ``t`` s after the start (world x, y, theta)."""
    jammed: bool = False
    rounds_sent: int = 0
    _stop: threading.Event = field(default_factory=threading.Event)
    _thread: threading.Thread | None = None

    def start(self) -> ObjectFeeder:
        self._thread = threading.Thread(target=self._run, name="object-feeder", daemon=True)
        self._thread.start()
        return self

    def jam(self) -> None:
        self.jammed = True

    def track(self) -> None:
        self.jammed = False

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(10.0)

    def _reads(self, t: float) -> list[wire.TagRead]:
        reads = []
        for i, obj in enumerate(self.site.objects):
            if self.jammed:
                levels = [-30.0, -95.0, -30.0]
                rssi = {tag.epc: levels[k % 3] for k, tag in enumerate(obj.tags)}
            else:
                rssi = object_rssi(self.site, obj.id, self.pose_of(i, t))
            reads += [wire.TagRead(epc=epc, rssi_dbm=v) for epc, v in rssi.items()]
        return reads

    def _run(self) -> None:
        session = zenoh.open(client_config(self.connect))
        publishers = {}
        try:
            for reader in self.site.readers:
                if reader.robot is None:
                    publishers[reader.id] = session.declare_publisher(
                        wire.reads_key(self.site.name, reader.id),
                        encoding=zenoh.Encoding.APPLICATION_JSON,
                        congestion_control=zenoh.CongestionControl.BLOCK,
                    )
            seq = int(time.time() * 1000)
            t0 = time.time()
            while not self._stop.wait(self.period_s):
                now = time.time()
                for reader_id, pub in publishers.items():
                    seq = max(seq + 1, int(now * 1000))  # the clock in ms, as the examples do
                    rnd = wire.ReadRound(
                        reader_id=reader_id,
                        seq=seq,
                        t=now,
                        antenna=1,
                        reads=self._reads(now - t0),
                    )
                    pub.put(wire.encode(rnd))
                    self.rounds_sent += 1
        finally:
            for pub in publishers.values():
                pub.undeclare()
            session.close()


@dataclass
class LiveService:
    """A real ``rfidloc serve`` (peer mode on its own Zenoh port) with its URL and endpoint."""

    proc: ChildProcess
    url: str
    zenoh_endpoint: str
    site: Site


@contextmanager
def live_service(
    tmp: Path, site_file: Path = YARD, extra_env: dict[str, str] | None = None
) -> Iterator[LiveService]:
    """Start the service on free ports with ``site_file``; stop it afterwards, even on error."""
    http_port, zenoh_port = free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{zenoh_port}"
    env = {
        "RFIDLOC_HOST": "127.0.0.1",
        "RFIDLOC_PORT": str(http_port),
        "RFIDLOC_DB_PATH": str(tmp / "rfidloc.sqlite3"),
        "RFIDLOC_SITE_FILES": json.dumps([str(site_file)]),
        "RFIDLOC_ZENOH_MODE": "peer",
        "RFIDLOC_ZENOH_LISTEN": json.dumps([endpoint]),
        "RFIDLOC_WS_KEEPALIVE_S": "1",
        **(extra_env or {}),
    }
    proc = serve_process(env, tmp / "serve.log", cwd=tmp)
    url = f"http://127.0.0.1:{http_port}"
    try:
        proc.start()
        wait_ready(url, 40.0, proc)
        yield LiveService(proc, url, endpoint, load_site(site_file))
    finally:
        proc.stop()


def poses_now(url: str, site: str) -> dict[str, dict]:  # type: ignore[type-arg]
    """The service's latest poses by entity id (plain REST, independent of the client)."""
    r = httpx.get(f"{url}/api/v1/sites/{site}/poses", timeout=5.0)
    r.raise_for_status()
    return {p["entity_id"]: p for p in r.json()}


def many_objects_site(path: Path, n: int) -> Path:
    """The yard site with ``n`` copies of its first object (distinct ids and EPCs)."""
    import yaml

    doc = yaml.safe_load(YARD.read_text())
    template = doc["objects"][0]
    doc["objects"] = [
        template
        | {
            "id": f"box-{i:03d}",
            "tags": [t | {"epc": f"E{i:03d}{k:04d}"} for k, t in enumerate(template["tags"])],
        }
        for i in range(n)
    ]
    path.write_text(yaml.safe_dump(doc))
    return path


def two_reader_site(path: Path) -> Path:
    """The yard site with a second fixed UHF reader, ``gate2``."""
    import yaml

    doc = yaml.safe_load(YARD.read_text())
    gate2 = {"id": "gate2", "band": "uhf", "antennas": [{"port": 1, "pose": {"x": 3.0}}]}
    doc["readers"].insert(1, gate2)
    path.write_text(yaml.safe_dump(doc))
    return path


def rounds_received(url: str, site: str = "yard") -> float:
    """The service's ``rfidloc_rounds_received_total`` of ``site``."""
    import re

    text = httpx.get(f"{url}/metrics", timeout=5.0).text
    m = re.search(rf'^rfidloc_rounds_received_total\{{site="{site}"\}} (\S+)$', text, re.M)
    return float(m.group(1)) if m else 0.0


CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def chromium_path() -> str:
    import shutil

    return shutil.which("chromium") or "/usr/bin/chromium"


def browser_missing() -> list[str]:
    """What the browser tests need and this machine lacks."""
    missing = []
    if not Path(chromium_path()).exists():
        missing.append("chromium (apt-get install chromium)")
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        missing.append("playwright (pip install playwright)")
    return missing


@contextmanager
def chromium_page(profile: Path) -> Iterator[object]:
    """A page of Debian's headless Chromium driven by Playwright (fresh profile)."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        context = pw.chromium.launch_persistent_context(
            str(profile),
            executable_path=chromium_path(),
            headless=True,
            args=CHROMIUM_ARGS,
            viewport={"width": 1280, "height": 900},
        )
        try:
            yield context.pages[0] if context.pages else context.new_page()
        finally:
            context.close()


#: JS run in the page: animation frames, canvas draws and stream messages over 2 s.
FRAME_STATS_JS = """async () => {
  const s = window.rfidlocDashboard, d0 = s.draws, m0 = s.messages, t0 = performance.now();
  let frames = 0;
  await new Promise((done) => {
    const tick = () => { frames++; if (performance.now() - t0 < 2000) requestAnimationFrame(tick);
                         else done(); };
    requestAnimationFrame(tick);
  });
  return {draws: s.draws - d0, messages: s.messages - m0, frames,
          seconds: (performance.now() - t0) / 1000};
}"""
