"""Small synthetic logs in each format the readers take (made up here, never real rows)."""

from __future__ import annotations

import io
import json
import math
import tarfile
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

BOM = "\ufeff"
EPCS = [f"AB{i:022X}" for i in range(3)]


def write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path


def tar_xz(folder: Path, out: Path) -> Path:
    """``folder`` packed as ``out`` (a .tar.xz with the folder as its top entry)."""
    with tarfile.open(out, "w:xz") as tar:
        tar.add(folder, arcname=folder.name)
    return out


def tar_bytes(members: dict[str, bytes], out: Path) -> Path:
    """A .tar.xz with exactly these members (names as given)."""
    with tarfile.open(out, "w:xz") as tar:
        for name, data in members.items():
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
    return out


def iso_local(t: float) -> str:
    """ISO 8601 without a zone (as a logging computer writes it), UTC wall time."""
    return datetime.fromtimestamp(t, UTC).replace(tzinfo=None).isoformat()


def rfid_locate_test(folder: Path, *, t0: float = 1_750_000_000.0) -> dict[str, tuple]:
    """A Test6-like folder: 3 position files (named out of time order), 4 antennas, rows
    of a run out of time order, a BOM on one file; returns file -> (x, y, first t)."""
    positions = {"(1,1).csv": (0.3, 0.3, 2), "(1,2).csv": (0.3, 0.6, 0), "(2,1).csv": (0.6, 0.3, 1)}
    out = {}
    for name, (x, y, slot) in positions.items():
        start = t0 + 100.0 * slot
        rows = []
        for run in range(3):
            for ant in (3, 1, 4, 2):  # a run's rows out of time order
                t = start + 2.0 * run + 0.1 * ant
                phase = (512 * ant + run) % 4096
                rows.append(
                    f"{iso_local(t)},{ant},{-40 - ant},{EPCS[0].lower()},{phase},{ant + 10},7"
                )
        head = "timestamp,antenna,rssi,epc,phase_angle,channel_index,doppler_frequency\n"
        text = (BOM if slot == 0 else "") + head + "\n".join(rows) + "\n"
        write(folder / name, text)
        out[name] = (x, y, start + 0.1)
    write(folder / "readme.md", "# a synthetic test\n")
    return out


def rfid_locate_distances(folder: Path, *, t0: float = 1_760_000_000.0) -> None:
    """A Test12-like folder: one antenna, a reader column, EPCs as bytes literals, Unix times."""
    for n in (1, 2):
        rows = [
            f"{t0 + 50 * n + 0.02 * i:.6f},10.0.0.9:5084,1,{-40 - 3 * n},b'{EPCS[1].lower()}',"
            f"{(100 * i) % 4096},{1 + i % 50},0"
            for i in range(20)
        ]
        head = "timestamp,reader,antenna,rssi,epc,phase_angle,channel_index,doppler_frequency\n"
        write(folder / f"{n}ft.csv", head + "\n".join(rows) + "\n")


ADARF_COLUMNS = (
    "epc",
    "antennaIndex",
    "frequency",
    "time",
    "RSSI",
    "phase",
    "dopplerShift",
    "velocity",
    "x",
    "y",
    "z",
    "angle",
)
"""The AdaRF CSV header, column by column."""


def adarf_experiment(folder: Path, *, apertures: int = 3, rows: int = 6) -> None:
    """An AdaRF-like experiment: k.csv per aperture, BOM, invalid columns, no time."""
    head = ",".join(ADARF_COLUMNS)
    for k in range(apertures):
        x = 0.02 * (k + 1)
        lines = [
            f"{EPCS[i % 3]},1,{920625000 + 500000 * (i % 8)},0,{-50 - i % 3 - 0.5 * k},"
            f"{(0.7 * i + k) % (2 * math.pi) + 1e-3},0,0,{x},1.63,0,-5400.2"
            for i in range(rows)
        ]
        write(folder / f"{k}.csv", BOM + head + "\n" + "\n".join(lines) + "\n")


def adarf_truth(name: str, apertures: int = 3) -> dict:
    return {
        "experiments": {
            name: {
                "archive": f"{name}.tar.xz",
                "tags": [{"epc": e, "x": 0.2 * i + 0.1, "y": 0.5} for i, e in enumerate(EPCS)],
                "antenna": {
                    "port": 1,
                    "apertures": [
                        {"file": f"{k}.csv", "x": 0.02 * (k + 1), "y": 0.0}
                        for k in range(apertures)
                    ],
                },
            }
        }
    }


def sllurp_log(path: Path, *, t0: float = 1_770_000_000.0, n: int = 5) -> Path:
    rows = [
        f"{t0 + 0.5 * i},192.0.2.7:5084,{1 + i % 2},-6{i},b'{EPCS[2].lower()}'" for i in range(n)
    ]
    return write(path, "timestamp,reader,antenna,rssi,epc\n" + "\n".join(rows) + "\n")


def speedway_connect(path: Path) -> Path:
    values = [
        {
            "antennaPort": 2,
            "epc": EPCS[0],
            "firstSeenTimestamp": "2025-06-14T00:15:54.5Z",
            "peakRssi": -51,
            "isHeartBeat": False,
        },
        {"isHeartBeat": True},
        {
            "antennaPort": 1,
            "epc": EPCS[1],
            "firstSeenTimestamp": "2025-06-14T00:15:54.25Z",
            "peakRssi": -50,
            "isHeartBeat": False,
        },
    ]
    wrapped = {
        "reader_name": "SpeedwayR-1",
        "mac_address": "00:16:25:00:00:01",
        "tag_reads": [
            {
                "antennaPort": 3,
                "epc": EPCS[2],
                "firstSeenTimestamp": 1749860155000000,
                "peakRssi": -60,
            }
        ],
    }
    text = "\n".join(json.dumps(v) for v in values) + "\n" + json.dumps(wrapped, indent=2) + "\n"
    return write(path, text)


def impinj_iot(path: Path) -> Path:
    import base64

    events = [
        {
            "timestamp": "2025-06-14T00:00:01Z",
            "hostname": "impinj-1",
            "eventType": "tagInventory",
            "tagInventoryEvent": {
                "epcHex": EPCS[0],
                "antennaPort": 1,
                "peakRssiCdbm": -5650,
                "frequency": 915250,
                "phaseAngle": 90.0,
                "transmitPowerCdbm": 3000,
                "lastSeenTime": "2025-06-14T00:00:00.750Z",
            },
        },
        {
            "timestamp": "2025-06-14T00:00:02Z",
            "eventType": "inventoryStatus",
            "inventoryStatusEvent": {"inventoryStatus": "running"},
        },
        {
            "timestamp": "2025-06-14T00:00:03Z",
            "hostname": "impinj-1",
            "eventType": "tagInventory",
            "tagInventoryEvent": {
                "epc": base64.b64encode(bytes.fromhex(EPCS[1])).decode(),
                "antennaPort": 2,
                "peakRssiCdbm": -6000,
                "phaseAngle": 450.0,
            },
        },
    ]
    return write(path, "\n".join(json.dumps(e) for e in events) + "\n")


# ---------------------------------------------------------------- other experiments, same layouts

FT = 0.3048
ADARF_EPCS = [f"1000000000000000000000{i:02d}" for i in range(5)]
"""The EPCs the example AdaRF site tracks (its five tags)."""
ADARF_CHANNELS_HZ = [920_625_000 + 500_000 * i for i in range(8)]
LOCATE_EPC = "303435fc8803d056d15b963f"
"""The tag the example RFID-Locate site declares."""
LOCATE_CORNERS = {1: (0.0, 7 * FT), 2: (7 * FT, 7 * FT), 3: (7 * FT, 0.0), 4: (0.0, 0.0)}
"""The example RFID-Locate site's antennas by port (a 7 ft square)."""


def adarf_like(
    folder: Path,
    *,
    apertures: int = 50,
    y: float = 0.7,
    x_center: float = 0.5,
    channels_hz: list[int] | None = None,
    unread: tuple[str, ...] = (),
    bom: bool = True,
    newline: str = "\n",
    rows: int = 1,
    seed: int = 0,
    xs: list[float] | None = None,
) -> dict[str, Any]:
    """An AdaRF dataset 1 experiment: ``k.csv`` per aperture 0.02 m apart (or at ``xs``),
    the five tags on the line ``y`` centred on ``x_center`` 0.20 m apart, round-trip phase
    and log-distance RSSI (made up, noisy); tags in ``unread`` are never read. Returns its
    truth entry."""
    import numpy as np

    rng = np.random.default_rng(seed)
    tags = [(e, x_center + 0.2 * (i - 2), y) for i, e in enumerate(ADARF_EPCS)]
    head = ",".join(ADARF_COLUMNS)
    ap = []
    for k, x in enumerate(xs or [0.02 * (k + 1) for k in range(apertures)]):
        lines = []
        for epc, tx, ty in tags:
            if epc in unread:
                continue
            d = math.hypot(tx - x, ty)
            for f in channels_hz or ADARF_CHANNELS_HZ:
                for _ in range(rows):
                    phase = (4 * math.pi * d * f / 299_792_458.0 + 1.0 + rng.normal(0, 0.05)) % (
                        2 * math.pi
                    )
                    rssi = round(2 * (-45 - 20 * math.log10(d) + rng.normal(0, 1))) / 2
                    lines.append(f"{epc},1,{f},0,{rssi},{phase:.4f},0,0,{x:.4f},1.63,0,-5400.2")
        text = (BOM if bom else "") + head + newline + newline.join(lines) + newline
        (folder / f"{k}.csv").parent.mkdir(parents=True, exist_ok=True)
        (folder / f"{k}.csv").write_bytes(text.encode("utf-8"))
        ap.append({"file": f"{k}.csv", "index": k, "x": x, "y": 0.0, "z": 0.0})
    return {
        "archive": f"{folder.name}.tar.xz",
        "tags": [
            {"epc": e, "index": i, "x": tx, "y": ty, "z": 0.0} for i, (e, tx, ty) in enumerate(tags)
        ],
        "antenna": {"port": 1, "apertures": ap},
    }


def locate_like(
    folder: Path,
    grid: list[tuple[int, int]],
    *,
    ports: tuple[int, ...] = (1, 2, 3, 4),
    corners: dict[int, tuple[float, float]] | None = None,
    epc: str = LOCATE_EPC,
    name: str = "({x},{y}).csv",
    unix: bool = False,
    per_antenna: int = 6,
    seed: int = 1,
) -> dict[str, Any]:
    """An RFID-Locate static test: one file per tag position (``grid`` in ft, file named by
    ``name``), every antenna of ``ports`` read ``per_antenna`` times (log-distance RSSI, made
    up), the Test6 layout (ISO local time) or, ``unix``, the Test12 one (Unix time, reader
    column, EPC as ``b'...'``). Returns its truth entry (layout ``tests``)."""
    import numpy as np

    rng = np.random.default_rng(seed)
    corners = corners or LOCATE_CORNERS
    t = 1_750_000_000.0
    head = "timestamp,antenna,rssi,epc,phase_angle,channel_index,doppler_frequency"
    if unix:
        head = "timestamp,reader,antenna,rssi,epc,phase_angle,channel_index,doppler_frequency"
    files = []
    for k, (gx, gy) in enumerate(grid):
        x, y = gx * FT, gy * FT
        rows = []
        for _ in range(per_antenna):
            for port in ports:
                ax, ay = corners[port]
                d = max(0.1, math.hypot(x - ax, y - ay))
                rssi = round(-40 - 20 * math.log10(d) + rng.normal(0, 1))
                t += 0.05
                phase, ch = int(rng.integers(0, 4096)), int(rng.integers(1, 51))
                if unix:
                    rows.append(f"{t:.6f},10.0.0.9:5084,{port},{rssi},b'{epc}',{phase},{ch},0")
                else:
                    rows.append(f"{iso_local(t)},{port},{rssi},{epc},{phase},{ch},0")
        file = name.format(x=gx, y=gy, k=k + 1)
        write(folder / file, head + "\n" + "\n".join(rows) + "\n")
        files.append({"file": file, "x_ft": gx, "y_ft": gy, "x": x, "y": y, "z": 0.0762})
        t += 30.0
    write(folder / "readme.md", "# a synthetic test\n")
    return {
        "archive": f"{folder.name}.tar.xz",
        "tag": {"epc": epc.upper()},
        "files": files,
        "antennas": {str(p): {"x": corners[p][0], "y": corners[p][1]} for p in ports},
    }
