"""Scoring poses against the truth: does a status mean what it says?

A pose whose status is ``converged`` claims that its covariance describes its error. The
claim is checked per pose: the true position error lies inside the pose's 2-sigma (95 %)
ellipse when its squared Mahalanobis distance under the covariance's x-y block is at most
the chi-square 95 % quantile with 2 degrees of freedom (5.991); a heading error lies inside
its 95 % interval when ``dtheta^2 / var_theta`` is at most the 1-degree quantile (3.841, i.e.
``|dtheta| <= 1.96 sigma_theta``). Heading is scored on its own because tags have none and
because position and heading fail for different reasons (a pose may place an object well and
still not know which way it faces).

One definition used by ``rfidloc reproduce`` (the papers' runs), ``rfidloc eval`` and the
replay of recorded logs: :class:`StatusScore` collects poses and gives the rows
``converged_in_2sigma`` (share of converged poses inside their position ellipse),
``converged_heading_in_2sigma`` (the same for heading, where there is one),
``mean_pos_error_converged`` and ``mean_pos_error_not_converged``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike
from scipy.stats import chi2

#: Squared Mahalanobis radius of the 95 % ellipse of a 2-D Gaussian (x, y).
POSITION_CHI2_95 = float(chi2.ppf(0.95, 2))
#: Squared Mahalanobis radius of the 95 % interval of a 1-D Gaussian (heading).
HEADING_CHI2_95 = float(chi2.ppf(0.95, 1))


def position_mahalanobis2(err_xy: ArrayLike, cov: ArrayLike) -> float:
    """``e^T S^-1 e`` for the position error ``e`` and the x-y block ``S`` of ``cov``.

    A singular or non-positive block claims certainty: the distance is 0 for a zero error
    and infinite otherwise.
    """
    e = np.asarray(err_xy, dtype=float).reshape(2)
    s = np.asarray(cov, dtype=float).reshape(3, 3)[:2, :2]
    try:
        lower = np.linalg.cholesky(s)
    except np.linalg.LinAlgError:
        return 0.0 if not np.any(e) else math.inf
    z = np.linalg.solve(lower, e)
    return float(z @ z)


def heading_mahalanobis2(dtheta: float, cov: ArrayLike) -> float:
    """``dtheta^2 / var_theta`` (infinite for a non-positive variance and a non-zero error)."""
    var = float(np.asarray(cov, dtype=float).reshape(3, 3)[2, 2])
    if not var > 0.0:
        return 0.0 if dtheta == 0.0 else math.inf
    return dtheta * dtheta / var


@dataclass
class StatusScore:
    """Poses of one estimator kind (or entity) against the truth, split by status."""

    n_converged: int = 0
    n_converged_inside: int = 0
    n_heading: int = 0
    n_heading_inside: int = 0
    error_converged: list[float] = field(default_factory=list)
    error_not_converged: list[float] = field(default_factory=list)

    def add(
        self, status: str, err_xy: ArrayLike, cov: ArrayLike, dtheta: float | None = None
    ) -> None:
        """One pose: its status, true position error (x, y), covariance, heading error."""
        e = np.asarray(err_xy, dtype=float).reshape(2)
        dist = float(math.hypot(e[0], e[1]))
        if status != "converged":
            self.error_not_converged.append(dist)
            return
        self.error_converged.append(dist)
        self.n_converged += 1
        self.n_converged_inside += position_mahalanobis2(e, cov) <= POSITION_CHI2_95
        if dtheta is not None and math.isfinite(dtheta):
            self.n_heading += 1
            self.n_heading_inside += heading_mahalanobis2(dtheta, cov) <= HEADING_CHI2_95

    def merge(self, other: StatusScore) -> None:
        """Pool another score into this one."""
        self.n_converged += other.n_converged
        self.n_converged_inside += other.n_converged_inside
        self.n_heading += other.n_heading
        self.n_heading_inside += other.n_heading_inside
        self.error_converged += other.error_converged
        self.error_not_converged += other.error_not_converged

    @property
    def converged_share(self) -> float:
        """Share of the scored poses whose status was converged."""
        n = self.n_converged + len(self.error_not_converged)
        return self.n_converged / n if n else math.nan

    @property
    def converged_in_2sigma(self) -> float:
        """Share of converged poses whose position error is inside their 95 % ellipse."""
        return self.n_converged_inside / self.n_converged if self.n_converged else math.nan

    @property
    def converged_heading_in_2sigma(self) -> float:
        """Share of converged poses with a heading whose error is inside its 95 % interval."""
        return self.n_heading_inside / self.n_heading if self.n_heading else math.nan

    def rows(self, scale: float = 1.0) -> list[tuple[str, float]]:
        """(metric, value): the shares, then the mean position errors times ``scale``."""

        def mean(v: list[float]) -> float:
            return scale * float(np.mean(v)) if v else math.nan

        out = [("converged_in_2sigma", self.converged_in_2sigma)]
        if self.n_heading:
            out.append(("converged_heading_in_2sigma", self.converged_heading_in_2sigma))
        out += [
            ("mean_pos_error_converged", mean(self.error_converged)),
            ("mean_pos_error_not_converged", mean(self.error_not_converged)),
        ]
        return out
