"""The kidnapped robot: an HF-MCL robot teleported mid-run; how fast it says ``lost`` and
how fast it converges again, against its cold start in the same run.

``python -m rfidloc.reliability.kidnap [--seeds 1,2,3] [--variants faithful,recovery]
[--live] [--speed 2] [--json out.json]``

The kidnap is a ``world.kidnaps`` entry of the scenario (:class:`rfidloc.scenarios.Kidnap`):
the truth jumps, the odometry does not. The same scenario feeds the offline run (the service's
adapters in process, :func:`rfidloc.evaluate.offline_run`) and the live one (``rfidloc serve``
and ``rfidloc emulate`` as processes over Zenoh, :func:`rfidloc.evaluate.collect_live`).

Times are simulated seconds read from the pose stamps ``t`` (the newest observation used), so
they do not depend on ``--speed`` or on the machine's load:

- ``cold_s``: from t = 0 to the start of the first *settled* stretch (status converged and
  position error below ``threshold_m`` for ``hold_s`` of poses);
- ``lost_s``: from the jump to the first pose whose status is ``lost``;
- ``reconverged_s``: from the jump to the start of the first settled stretch after it;
- ``stale_s``: how long after the jump the poses still said converged while wrong (error
  above the threshold), until the first pose that did not: the window in which a consumer
  trusting the status is misled (the faithful filter skips its update while no tag is read);
- ``wrong_share_before``/``_after``: share of the converged poses that were wrong (above
  the threshold) between the cold fix and the jump, and after the fix again: false fixes.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rfidloc.evaluate import Recorder, collect_live, offline_run
from rfidloc.scenarios.schema import (
    Scenario,
    ScenarioError,
    floor_bounds,
    load_scenario,
    parse_scenario,
    with_kidnap,
)

#: The bundled scenario kidnapped by default (Mi & Takahashi's 8-reader robot).
SCENARIO = "mi-8reader"
#: Simulated time of the jump: the robot is then driving up the square's right side at
#: (2.21, 1.10) heading +y.
AT_S = 20.0
#: Where it is put down unless a seed draws the place (:func:`kidnap_target`): 1.1 m away and
#: turned by -90 degrees; the rest of its (moved) route stays on the 3 m x 3 m lattice.
TO = (1.21, 1.52, 0.0)
#: Simulated seconds of each run (the jump at 20 s leaves 15 s to converge again).
DURATION_S = 35.0
#: A fix counts as settled once it has been converged and within the threshold this long.
HOLD_S = 1.0
#: Position error (m) below which a converged pose is "near the truth". mi-8reader's normal
#: accuracy (faithful, converged poses between the cold fix and the jump, 10 seeds offline)
#: is 1.2 cm median of the means and at most 3.4 cm at the 99th percentile
#: (docs/reliability.md); 5 cm is above every normal pose and far below a kidnap's jump.
THRESHOLD_M = 0.05


@dataclass(frozen=True)
class KidnapResult:
    """The figures of one run (simulated seconds; None: it never happened in the run)."""

    mode: str
    variant: str
    seed: int
    to: tuple[float, float, float]
    cold_s: float | None
    lost_s: float | None
    reconverged_s: float | None
    stale_s: float
    wrong_share_before: float
    wrong_share_after: float
    normal_mean_error_m: float
    normal_p99_error_m: float
    poses: int


def kidnap_target(
    seed: int, base: str = SCENARIO, *, at_s: float = AT_S
) -> tuple[float, float, float]:
    """A kidnap pose drawn uniformly (position over the floor map's tags, heading in
    [-pi, pi)) among those that keep the rest of the robot's route on the map."""
    scenario = load_scenario(base)
    lo, hi = floor_bounds(scenario.site.floor_maps[0])
    rng = np.random.default_rng([seed, 0x6B1D])
    for _ in range(1000):
        x, y = rng.uniform(lo, hi)
        to = (round(float(x), 3), round(float(y), 3), round(float(rng.uniform(-np.pi, np.pi)), 3))
        try:
            with_kidnap(scenario, at_s=at_s, to=to)
        except ScenarioError:
            continue
        return to
    raise ScenarioError(f"{base}: no kidnap pose keeps the route on the floor map")


def kidnap_scenario(
    base: str = SCENARIO,
    *,
    at_s: float = AT_S,
    to: tuple[float, float, float] = TO,
    variant: str = "faithful",
    duration_s: float = DURATION_S,
) -> Scenario:
    """``base`` shortened to ``duration_s`` with one kidnap of its (only) robot, and every
    HF-MCL estimator set to ``variant``; validated like a scenario file."""
    scenario = with_kidnap(load_scenario(base), at_s=at_s, to=to)
    doc = scenario.model_dump(mode="json")
    doc["duration_s"] = duration_s
    for robot in doc["site"]["robots"]:
        for est in robot["estimators"]:
            if est["kind"] == "hf_mcl":
                est["variant"] = variant
    return parse_scenario(doc, source=f"{base} kidnapped ({variant})")


def scenario_file(scenario: Scenario, directory: Path) -> Path:
    """The scenario as a YAML file ``rfidloc emulate`` can load."""
    import yaml

    path = directory / f"{scenario.name}-kidnap.yaml"
    path.write_text(yaml.safe_dump(scenario.model_dump(mode="json"), sort_keys=False))
    return path


def _settled_start(rows: list[tuple[float, str, float]], since: float) -> float | None:
    """Stamp of the first pose at or after ``since`` that starts a stretch of ``HOLD_S``
    in which every pose is converged and within ``THRESHOLD_M``."""
    start: float | None = None
    for t, status, err in rows:
        if t < since:
            continue
        if status == "converged" and err < THRESHOLD_M:
            if start is None:
                start = t
            if t - start >= HOLD_S:
                return start
        else:
            start = None
    return None


def analyse(
    rec: Recorder, scenario: Scenario, *, epoch: float, mode: str, seed: int
) -> KidnapResult:
    """The figures of one recorded run of a :func:`kidnap_scenario` (poses aligned with the
    truth at each pose's ``t``)."""
    kidnap = scenario.world.kidnaps[0]
    robot, at_s = kidnap.robot, kidnap.at_s
    variant = next(e.variant for e in scenario.site.robots[0].estimators if e.kind == "hf_mcl")
    rows: list[tuple[float, str, float]] = []
    for p in sorted((p for p in rec.poses if p.entity == robot), key=lambda p: p.t):
        truth = rec.truth_at(robot, p.t) if math.isfinite(p.t) else None
        if truth is not None:
            rows.append((p.t - epoch, p.status, math.hypot(p.x - truth[0], p.y - truth[1])))
    cold = _settled_start(rows, 0.0)
    normal = [e for t, s, e in rows if s == "converged" and cold is not None and cold <= t < at_s]
    after = [(t, s, e) for t, s, e in rows if t >= at_s - 1e-9]
    lost = next((t - at_s for t, s, _ in after if s == "lost"), None)
    reconverged = _settled_start(after, at_s)
    stale = next((t - at_s for t, s, e in after if s != "converged" or e < THRESHOLD_M), None)
    again = [] if reconverged is None else [(t, s, e) for t, s, e in after if t >= reconverged]
    return KidnapResult(
        mode=mode,
        variant=variant,
        seed=seed,
        to=(kidnap.to.x, kidnap.to.y, kidnap.to.theta),
        cold_s=cold,
        lost_s=lost,
        reconverged_s=None if reconverged is None else reconverged - at_s,
        stale_s=math.nan if stale is None else stale,
        wrong_share_before=_wrong_share(
            [(s, e) for t, s, e in rows if cold is not None and cold <= t < at_s]
        ),
        wrong_share_after=_wrong_share([(s, e) for _, s, e in again]),
        normal_mean_error_m=statistics.fmean(normal) if normal else math.nan,
        normal_p99_error_m=_quantile(normal, 0.99),
        poses=len(rows),
    )


def _wrong_share(rows: list[tuple[str, float]]) -> float:
    """Share of the converged poses whose error is above the threshold."""
    errs = [e for s, e in rows if s == "converged"]
    return sum(e >= THRESHOLD_M for e in errs) / len(errs) if errs else math.nan


def _quantile(values: list[float], q: float) -> float:
    if not values:
        return math.nan
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))]


def run_offline(scenario: Scenario, seed: int) -> KidnapResult:
    """One kidnap run in process (the emulators' streams into the service's adapters)."""
    rec = offline_run(
        scenario, seed=seed, epoch=0.0, duration_s=scenario.duration_s, service_seed=seed
    )
    return analyse(rec, scenario, epoch=0.0, mode="offline", seed=seed)


def live_record(
    scenario: Scenario, seed: int, *, speed: float = 2.0, workdir: Path
) -> tuple[Recorder, float]:
    """Run ``rfidloc serve`` and ``rfidloc emulate`` (the scenario written to ``workdir``) as
    processes over Zenoh on loopback; the poses and truth they published, and the epoch."""
    path = scenario_file(scenario, workdir)
    rec, epoch, _facts = collect_live(
        str(path),
        scenario,
        duration_s=scenario.duration_s,
        speed=speed,
        seed=seed,
        service_seed=seed,
        workdir=workdir,
        progress=lambda _m: None,
    )
    return rec, epoch


def run_live(scenario: Scenario, seed: int, *, speed: float = 2.0, workdir: Path) -> KidnapResult:
    """One kidnap run with real processes (:func:`live_record`)."""
    rec, epoch = live_record(scenario, seed, speed=speed, workdir=workdir)
    return analyse(rec, scenario, epoch=epoch, mode="live", seed=seed)


def summary(results: list[KidnapResult]) -> list[dict[str, Any]]:
    """Per (mode, variant): runs, median and max of each time, how many never happened."""
    out = []
    for mode, variant in sorted({(r.mode, r.variant) for r in results}):
        group = [r for r in results if r.mode == mode and r.variant == variant]
        row: dict[str, Any] = {"mode": mode, "variant": variant, "runs": len(group)}
        for name in ("cold_s", "lost_s", "reconverged_s", "stale_s"):
            vals = [getattr(r, name) for r in group if getattr(r, name) is not None]
            row[f"{name}_median"] = round(statistics.median(vals), 3) if vals else None
            row[f"{name}_max"] = round(max(vals), 3) if vals else None
            row[f"{name}_missing"] = len(group) - len(vals)
        for name in ("wrong_share_before", "wrong_share_after"):
            row[f"{name}_mean"] = round(statistics.fmean(getattr(r, name) for r in group), 4)
        row["normal_p99_error_m_max"] = round(max(r.normal_p99_error_m for r in group), 4)
        row["normal_mean_error_m_median"] = round(
            statistics.median(r.normal_mean_error_m for r in group), 4
        )
        out.append(row)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1,2,3,4,5", help="comma-separated seeds")
    ap.add_argument("--variants", default="faithful,recovery", help="hf_mcl variants")
    ap.add_argument("--live", action="store_true", help="also run each with real processes")
    ap.add_argument("--speed", type=float, default=2.0, help="emulator speed of the live runs")
    ap.add_argument("--json", type=Path, default=None, help="every run and the summary")
    ap.add_argument(
        "--fixed-target", action="store_true", help=f"kidnap to {TO} (default: drawn per seed)"
    )
    args = ap.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",") if s]
    variants = [v for v in args.variants.split(",") if v]
    results: list[KidnapResult] = []
    for seed in seeds:
        to = TO if args.fixed_target else kidnap_target(seed)
        for variant in variants:
            scenario = kidnap_scenario(to=to, variant=variant)
            results.append(run_offline(scenario, seed))
            print(json.dumps(asdict(results[-1])), flush=True)
            if args.live:
                with tempfile.TemporaryDirectory(prefix="rfidloc-kidnap-") as tmp:
                    results.append(run_live(scenario, seed, speed=args.speed, workdir=Path(tmp)))
                print(json.dumps(asdict(results[-1])), flush=True)
    rows = summary(results)
    for row in rows:
        print(json.dumps(row), flush=True)
    if args.json is not None:
        doc: dict[str, Any] = {
            "command": "python -m rfidloc.reliability.kidnap " + " ".join(argv or sys.argv[1:]),
            "runs": [asdict(r) for r in results],
            "summary": rows,
        }
        args.json.write_text(json.dumps(doc, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
