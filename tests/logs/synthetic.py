"""Small synthetic logs in each format the readers take (made up here, never real rows)."""

from __future__ import annotations

import io
import json
import math
import tarfile
from datetime import UTC, datetime
from pathlib import Path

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
