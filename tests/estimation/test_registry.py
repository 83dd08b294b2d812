"""The estimator registry: a toy estimator added in one module runs offline and in a live
service; the layer and the client import light."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
import toy_estimator
import zenoh
from pydantic import ValidationError

from rfidloc import wire
from rfidloc.estimation import ESTIMATORS, offline, registered, resolve_site
from rfidloc.ports import free_port
from rfidloc.sites import Site
from rfidloc.zenoh_config import client_config

HERE = Path(__file__).parent


def _toy_site(variant: str = "faithful", floor_map: str | None = "floor") -> dict[str, Any]:
    return {
        "name": "toyland",
        "readers": [
            {"id": "hf9", "band": "hf", "robot": "r9", "antennas": [{"port": 1}]},
        ],
        "robots": [
            {
                "id": "r9",
                "floor_map": floor_map,
                "estimators": [{"kind": "toy_mean", "variant": variant}],
            }
        ],
        "floor_maps": [{"id": "floor", "lattice": {"nx": 4, "ny": 4, "spacing_m": 0.5}}],
    }


def _round(seq: int, epcs: list[str], t: float) -> wire.ReadRound:
    return wire.ReadRound(
        reader_id="hf9", seq=seq, t=t, antenna=1, reads=[wire.TagRead(epc=e) for e in epcs]
    )


# lattice EPCs are the prefix + row-major index: F1000000 at (0, 0), F1000005 at (0.5, 0.5),
# F100000F at (1.5, 1.5)
READS = [["F1000000"], ["F1000005", "F100000F"]]
MEAN = ((0.0 + 0.5 + 1.5) / 3, (0.0 + 0.5 + 1.5) / 3)


def test_an_unregistered_kind_is_refused_by_name() -> None:
    assert "toy_mean" not in ESTIMATORS
    with pytest.raises(ValidationError, match="unknown estimator 'toy_mean'; known: hf_mcl"):
        Site.model_validate(_toy_site())


def test_a_toy_estimator_registered_in_one_line_runs_offline() -> None:
    with registered(toy_estimator.PLUGIN):
        site = Site.model_validate(_toy_site())
        outputs = list(offline.run(site, [_round(i, e, float(i)) for i, e in enumerate(READS)]))
        assert [o.estimator for o in outputs] == ["toy_mean", "toy_mean"]
        last = outputs[-1]
        assert (last.entity_id, last.kind, last.frame) == ("r9", "robot", "world")
        assert (last.estimate.x, last.estimate.y) == pytest.approx(MEAN)
        assert last.estimate.status == "converged" and last.estimate.t == 1.0
        # its variant is an overlay like any other, its site check names the field
        patient = resolve_site(Site.model_validate(_toy_site("patient")))
        assert patient[0].config.min_reads == 3  # type: ignore[attr-defined]
        with pytest.raises(ValidationError, match=r"robots\[0\]\.floor_map: required by"):
            Site.model_validate(_toy_site(floor_map=None))
    assert "toy_mean" not in ESTIMATORS  # gone with the block


LAUNCH = """
import sys
sys.path.insert(0, sys.argv.pop(1))
import toy_estimator
from rfidloc.estimation import register
register(toy_estimator.PLUGIN)
from rfidloc.cli import main
raise SystemExit(main(sys.argv[1:]))
"""


@pytest.fixture
def toy_service(tmp_path: Path) -> Iterator[tuple[str, str]]:
    """``rfidloc serve`` with the toy estimator registered and the toy site loaded."""
    http_port, zenoh_port = free_port(), free_port()
    site_file = tmp_path / "toy.json"
    site_file.write_text(json.dumps(_toy_site()))
    env = {
        **os.environ,
        "RFIDLOC_ZENOH_LISTEN": json.dumps([f"tcp/127.0.0.1:{zenoh_port}"]),
        "RFIDLOC_MAX_AGE_S": "0",
        "RFIDLOC_MAX_FUTURE_S": "0",
    }
    cmd = [sys.executable, "-c", LAUNCH, str(HERE), "serve", "--port", str(http_port)]
    cmd += ["--db", str(tmp_path / "db.sqlite3"), "--site", str(site_file)]
    log = (tmp_path / "server.log").open("wb")
    proc = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{http_port}"
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            assert proc.poll() is None, (tmp_path / "server.log").read_text()[-2000:]
            with contextlib.suppress(httpx.HTTPError):
                if httpx.get(f"{url}/api/v1/ready", timeout=1).status_code == 200:
                    break
            time.sleep(0.1)
        yield url, f"tcp/127.0.0.1:{zenoh_port}"
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5)
        log.close()


def test_a_toy_estimator_runs_in_a_live_service(toy_service: tuple[str, str]) -> None:
    url, endpoint = toy_service
    session = zenoh.open(client_config([endpoint]))
    try:
        for i, epcs in enumerate(READS):
            session.put(wire.reads_key("toyland", "hf9"), wire.encode(_round(i, epcs, float(i))))
        deadline, pose = time.monotonic() + 20, None
        while time.monotonic() < deadline:
            r = httpx.get(f"{url}/api/v1/sites/toyland/entities/r9/pose", timeout=5)
            if r.status_code == 200 and r.json()["t"] == 1.0:
                pose = r.json()
                break
            time.sleep(0.1)
    finally:
        session.close()
    assert pose is not None, "no pose of the toy estimator"
    assert (pose["estimator"], pose["status"]) == ("toy_mean", "converged")
    assert (pose["x"], pose["y"]) == pytest.approx(MEAN)
    entities = httpx.get(f"{url}/api/v1/sites/toyland/entities", timeout=5).json()["entities"]
    assert [(e["entity_id"], e["estimator"], e["updates"]) for e in entities] == [
        ("r9", "toy_mean", 2)
    ]


def _modules_after(statement: str) -> set[str]:
    code = f"import sys\n{statement}\nprint('\\n'.join(sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return set(out.stdout.split())


def test_the_estimation_layer_imports_no_service_bus_or_http() -> None:
    loaded = _modules_after("import rfidloc.estimation, rfidloc.estimation.offline")
    assert "rfidloc.estimation.offline" in loaded
    assert not {m for m in loaded if m.split(".")[0] in ("zenoh", "fastapi", "starlette")}
    assert not {m for m in loaded if m.startswith("rfidloc.service")}


def test_the_client_imports_neither_scipy_nor_the_core() -> None:
    loaded = _modules_after("import rfidloc_client")
    assert "rfidloc_client.rest" in loaded and "rfidloc.api_models" in loaded
    assert not {m for m in loaded if m == "scipy" or m.startswith(("scipy.", "rfidloc.core"))}
