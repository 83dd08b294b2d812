"""Is the map matcher's published covariance consistent? NEES on the service bench's objects.

For static objects of the bench site (their tags' modelled RSSI plus 1 dB Gaussian noise per
round), the normalised estimation error squared ``e' P^-1 e`` of every valid estimate, with
``e`` the error against the true pose (heading wrapped) and ``P`` the published covariance
(evaluated afresh each round). A consistent 3-dof covariance gives a mean of 3, and 95 % of
the estimates inside ``chi2_3(0.95) = 7.81``. ``python -m rfidloc.bench.map_match_nees``.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from rfidloc.bench import service_load as sl
from rfidloc.core.angles import angle_diff
from rfidloc.core.estimators.map_match import MapMatcher, PowerMapCache
from rfidloc.core.pathloss import polar_from_antenna
from rfidloc.estimation.map_match import PLUGIN as MAP_MATCH

CHI2_95 = {2: 5.991, 3: 7.815}


def nees(
    n_objects: int, rounds: int, seed: int, variant: str = "faithful", cov_of: str = "estimate"
) -> dict[str, float]:
    """Mean and median NEES (3 dof and position only) and the shares inside the 95 % regions."""
    plan = sl.make_plan(1)
    tags = np.asarray(sl.OBJECT_TAGS)
    cache = PowerMapCache(4)
    rng = np.random.default_rng(seed)
    full: list[float] = []
    xy: list[float] = []
    for a, x, y, th in plan.objects[:n_objects]:
        _, _, ax, ay, bore = plan.antennas[a]
        fields = {
            "tags_xy": sl.OBJECT_TAGS,
            "antenna_xy": (ax, ay),
            "antenna_boresight_rad": bore,
            "cov_refresh_valid": 1,
            "cov_of": cov_of,
        }
        cfg = MAP_MATCH.config(fields, variant)
        matcher = MapMatcher(cfg, cache=cache)
        c, s = math.cos(th), math.sin(th)
        world = np.column_stack(
            [x + c * tags[:, 0] - s * tags[:, 1], y + s * tags[:, 0] + c * tags[:, 1]]
        )
        mean_rss = cfg.path_loss.mean_rss_dbm(*polar_from_antenna(world, (ax, ay), bore))
        for r in range(rounds):
            matcher.update_observation(list(mean_rss + rng.normal(0.0, 1.0, 3)), t=float(r))
            if not matcher.estimate().quality["last_valid"]:
                continue
            est = matcher.estimate()
            assert est.theta is not None  # an object's pose has a heading
            err = np.array([est.x - x, est.y - y, float(angle_diff(est.theta, th))])
            full.append(float(err @ np.linalg.solve(est.cov, err)))
            xy.append(float(err[:2] @ np.linalg.solve(est.cov[:2, :2], err[:2])))
    f, p = np.asarray(full), np.asarray(xy)
    return {
        "valid_estimates": float(f.size),
        "nees_mean": float(f.mean()),
        "nees_median": float(np.median(f)),
        "inside_95": float(np.mean(f <= CHI2_95[3])),
        "position_nees_mean": float(p.mean()),
        "position_inside_95": float(np.mean(p <= CHI2_95[2])),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--objects", type=int, default=150)
    ap.add_argument("--rounds", type=int, default=20)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--variant", default="faithful", help="a named map_match variant")
    ap.add_argument("--cov-of", choices=["estimate", "set"], default="estimate")
    args = ap.parse_args(argv)
    res = nees(args.objects, args.rounds, args.seed, args.variant, args.cov_of)
    print(
        f"{res['valid_estimates']:.0f} valid estimates: NEES mean {res['nees_mean']:.2f} "
        f"(consistent: 3), median {res['nees_median']:.2f}, {100 * res['inside_95']:.1f} % "
        f"inside the 95 % region; position only: mean {res['position_nees_mean']:.2f} "
        f"(consistent: 2), {100 * res['position_inside_95']:.1f} % inside"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
