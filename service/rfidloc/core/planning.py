"""Saab & Msheik's design formulas (Sections III-IV) and the ``rfidloc plan`` report.

Error budgets: random shadowing error (RSE, eqs. 5-7), power quantisation error (PQE,
eq. 8), map quantisation error (MQE, eqs. 9-10); minimum mutual tag separation (eqs. 11-13
and Remark 1); match-validity threshold ``C`` (eqs. 17-19); Remark 1's moving average.

**Eq. 12's limits.** The paper prints ``E(gamma^j) = 1/dP * int_{dP/2}^{dP} e^{j a x} dx``,
but Sections III-B and IV-B define the PQE as zero-mean and uniform on ``±dP/2``. Taken
literally the printed integral is not an expectation (it integrates a density of total mass
1/2), which makes ``E(gamma) ~ 0.55`` and ``f`` in eq. 13 negative. We read it as a typo and
use the zero-mean uniform on ``±dP/2``: ``E(gamma^j) = sinh(j a dP/2) / (j a dP/2)`` with
``a = ln(10) / (10 q)``. For Section VI (sigma=1, q=2, dP=1, d_max=3.5 m) that gives 0.66 m;
the paper's "separation >= 70 cm" matches Remark 1's approximation
``d_max * 3 sigma / (10 q - 5) = 0.70 m`` (a uniform on ``±dP`` would give 0.74 m).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

LN10 = math.log(10.0)


def _a(q: float) -> float:
    """``ln(10) / (10 q)``: dB-to-natural-log scale of a log-distance exponent."""
    return LN10 / (10.0 * q)


def rse_mu(sigma_db: float, q: float) -> float:
    """``mu = exp[(ln10 sigma / (10 q))^2 / 2]`` (defined after eq. 6)."""
    return math.exp(0.5 * (_a(q) * sigma_db) ** 2)


def rse_mean(d_m: float, sigma_db: float, q: float) -> float:
    """Eq. 5: mean distance error due to shadowing at distance d, ``d (mu - 1)``."""
    return d_m * (rse_mu(sigma_db, q) - 1.0)


def rse_std(d_m: float, sigma_db: float, q: float) -> float:
    """Eq. 6: standard deviation of the shadowing distance error, ``d mu sqrt(mu^2 - 1)``."""
    mu = rse_mu(sigma_db, q)
    return d_m * mu * math.sqrt(mu * mu - 1.0)


def rse_bound(d_max_m: float, sigma_db: float, q: float) -> float:
    """Eq. 7: statistical RSE bound, mean + std at ``d_max``."""
    return rse_mean(d_max_m, sigma_db, q) + rse_std(d_max_m, sigma_db, q)


def pqe_radius(d_max_m: float, delta_p_db: float, q: float) -> float:
    """Eq. 8: radius mapped to one RSSI level at ``d_max``, ``d_max (10^(dP/20q) - 1)``."""
    return d_max_m * (10.0 ** (delta_p_db / (20.0 * q)) - 1.0)


def quantising_levels(phi_max_rad: float, delta_p_db: float, q: float) -> int:
    """Eq. 9: ``Q = round(5 sqrt(2) phi_max / (10^(dP/20q) - 1))`` (angle levels Q_2).

    Chosen so that the MQE is a tenth of the PQE; undefined (raises) without PQE.
    """
    step = 10.0 ** (delta_p_db / (20.0 * q)) - 1.0
    if step <= 0.0:
        raise ValueError("eq. 9 needs delta_p_db > 0 (with no PQE, MQE cannot be a tenth of it)")
    return round(5.0 * math.sqrt(2.0) * phi_max_rad / step)


def distance_levels(q_phi: int, d_min_m: float, d_max_m: float, phi_max_rad: float) -> int:
    """Q_1 = (d_max - d_min) / (d_max phi_max) * Q_2 (Section III-C), at least 1."""
    return max(1, round((d_max_m - d_min_m) / (d_max_m * phi_max_rad) * q_phi))


def mqe_design_radius(d_max_m: float, delta_p_db: float, q: float) -> float:
    """Eq. 10: MQE radius when Q follows eq. 9, a tenth of the PQE radius."""
    return pqe_radius(d_max_m, delta_p_db, q) / 10.0


def mqe_grid_radius(
    d_min_m: float, d_max_m: float, phi_span_rad: float, q_d: int, q_phi: int
) -> float:
    """Largest distance from a point to its nearest map cell (Section III-C bounds).

    ``sqrt((phi_span d_max / 2 Q_phi)^2 + ((d_max - d_min) / 2 Q_d)^2)``; with Example 1's
    grid (1-10 m, 70 deg, Q = 100) this is the paper's "MQE bounded by ±7.6 cm".
    """
    dx = phi_span_rad * d_max_m / (2.0 * q_phi)
    dy = (d_max_m - d_min_m) / (2.0 * q_d)
    return math.hypot(dx, dy)


def rho_moment(j: int, sigma_db: float, q: float) -> float:
    """Eq. 11: ``E(rho^j) = exp[(j ln10 / 10q)^2 sigma^2]``."""
    return math.exp((j * _a(q)) ** 2 * sigma_db**2)


def gamma_moment(j: int, q: float, lower_db: float, upper_db: float) -> float:
    """Eq. 12: ``E(gamma^j)`` for a PQE uniform on [lower, upper] dB.

    ``gamma = exp(a X)`` with ``a = ln10 / 10q``; the mean of ``exp(j a x)`` over the interval.
    """
    width = upper_db - lower_db
    if width < 0:
        raise ValueError("upper_db must be >= lower_db")
    k = j * _a(q)
    if width == 0.0 or k == 0.0:
        return math.exp(k * lower_db)
    return (math.exp(k * upper_db) - math.exp(k * lower_db)) / (k * width)


def separation_factor(
    sigma_db: float, q: float, delta_p_db: float, pqe_interval: tuple[float, float] | None = None
) -> float:
    """``f(sigma, q, dP)`` of eq. 13 (mean + std of ``rho gamma_n gamma_m - 1``).

    ``pqe_interval`` defaults to the zero-mean uniform ``(-dP/2, dP/2)`` (see module doc).
    """
    lo, hi = pqe_interval if pqe_interval is not None else (-delta_p_db / 2, delta_p_db / 2)
    r1, r2 = rho_moment(1, sigma_db, q), rho_moment(2, sigma_db, q)
    g1, g2 = gamma_moment(1, q, lo, hi), gamma_moment(2, q, lo, hi)
    mean = r1 * g1**2 - 1.0
    var = r2 * g2**2 - r1**2 * g1**4
    return mean + math.sqrt(max(var, 0.0))


def min_tag_separation(
    d_max_m: float,
    sigma_db: float,
    q: float,
    delta_p_db: float,
    pqe_interval: tuple[float, float] | None = None,
) -> float:
    """Eq. 13: recommended mutual tag separation ``d_max f(sigma, q, dP)`` [m]."""
    return d_max_m * separation_factor(sigma_db, q, delta_p_db, pqe_interval)


def separation_remark1(d_max_m: float, sigma_db: float, q: float) -> float:
    """Remark 1's approximation of eq. 13: ``d_max * 3 sigma / (10 q - 5)`` [m]."""
    return d_max_m * 3.0 * sigma_db / (10.0 * q - 5.0)


def match_error_mean(sigma_db: float, delta_p_db: float, n_tags: int) -> float:
    """Eq. 17: ``E[E(k)] ~ sqrt(mu_sigma,M^2 + mu_PQE,M^2)`` for a true match."""
    mu_sigma = sigma_db * (n_tags + 5) / 5.0
    mu_pqe = delta_p_db * (0.06 * n_tags + 0.3)
    return math.hypot(mu_sigma, mu_pqe)


def match_error_std(sigma_db: float, delta_p_db: float) -> float:
    """Eq. 18: ``std[E(k)] ~ sqrt((0.68 sigma)^2 + (0.136 dP)^2)``."""
    return math.hypot(0.68 * sigma_db, 0.136 * delta_p_db)


def match_threshold(sigma_db: float, delta_p_db: float, n_tags: int) -> float:
    """Eq. 19: match-validity threshold ``C = E[E(k)] + std[E(k)]`` [dB]."""
    return match_error_mean(sigma_db, delta_p_db, n_tags) + match_error_std(sigma_db, delta_p_db)


def averaging_samples(sampling_rate_hz: float, window_s: float) -> int:
    """Remark 1: samples in the moving average, ``N = floor(rate * window)``, at least 1."""
    return max(1, math.floor(sampling_rate_hz * window_s + 1e-9))


def averaged_sigma(sigma_db: float, sampling_rate_hz: float, window_s: float) -> float:
    """Remark 1: shadowing std after an N-sample moving average, ``sigma / sqrt(N)``."""
    return sigma_db / math.sqrt(averaging_samples(sampling_rate_hz, window_s))


#: A tag layout is (nearly) collinear when the smallest singular value of its centred
#: positions is below this fraction of the largest: the tags lie in a strip less than a
#: tenth as wide as it is long (for three tags at the corners of a right isosceles triangle,
#: Section VI's shape, the ratio is 0.58; for a square, 1).
COLLINEAR_RATIO = 0.1


def collinearity(tags_xy: Sequence[Sequence[float]]) -> float:
    """Smallest over largest singular value of the centred tag positions: 0 for tags on a
    line, 1 for a layout as wide as it is long (a square, an equilateral triangle)."""
    pts = np.asarray(tags_xy, dtype=float).reshape(-1, 2)
    sv = np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False)
    return float(sv[-1] / sv[0]) if sv[0] > 0.0 else 0.0


def collinear_warning(tags_xy: Sequence[Sequence[float]], ratio: float = COLLINEAR_RATIO) -> str:
    """One line when the layout is (nearly) collinear, else an empty string."""
    c = collinearity(tags_xy)
    if c >= ratio:
        return ""
    return (
        f"warning: the tags are {'collinear' if c < 1e-9 else 'nearly collinear'} "
        f"(width/length {c:.3g} < {ratio:g}): the mirror image of a line about the antenna's "
        "ray gives every tag the same distance, so one antenna's RSSI cannot tell the heading "
        "from its mirror (off by pi when the line faces the antenna); add a tag off the line"
    )


@dataclass(frozen=True)
class PlanReport:
    """The design numbers for one deployment (all lengths in metres, powers in dB)."""

    sigma_db: float
    q: float
    delta_p_db: float
    d_max_m: float
    d_min_m: float
    phi_max_deg: float
    n_tags: int
    sampling_rate_hz: float
    window_s: float
    averaging_samples: int
    sigma_eff_db: float
    q_levels: int | None
    q_distance_levels: int | None
    match_threshold_db: float
    match_threshold_raw_db: float
    separation_eq13_m: float
    separation_remark1_m: float
    rse_mean_m: float
    rse_std_m: float
    rse_bound_m: float
    pqe_radius_m: float
    mqe_radius_m: float | None
    #: :func:`collinearity` of the tag layout, when one was given.
    layout_collinearity: float | None = None
    #: One line each: what the design will not deliver (a collinear layout's heading).
    warnings: tuple[str, ...] = ()

    def as_dict(self) -> dict[str, float | int | list[str] | None]:
        """Every field, JSON-ready."""
        out: dict[str, float | int | list[str] | None] = asdict(self)
        out["warnings"] = list(self.warnings)
        return out

    def text(self) -> str:
        """A readable multi-line report."""

        def cm(v: float | None) -> str:
            return "n/a" if v is None else f"{100 * v:.1f} cm"

        avg = (
            f"{self.averaging_samples}-sample moving average "
            f"({self.sampling_rate_hz:g} Hz x {self.window_s:g} s): "
            f"sigma {self.sigma_db:g} -> {self.sigma_eff_db:.3g} dB"
            if self.averaging_samples > 1
            else "no RSS averaging (sigma_eff = sigma)"
        )
        q_line = (
            f"Q = {self.q_levels} angle levels (eq. 9), Q_d = {self.q_distance_levels}"
            if self.q_levels is not None
            else "Q: eq. 9 undefined without PQE (delta_p = 0); choose Q from the MQE bound"
        )
        lines = [
            "Saab & Msheik single-antenna pose: design report",
            f"inputs: sigma={self.sigma_db:g} dB, q={self.q:g}, delta_p={self.delta_p_db:g} dB, "
            f"d={self.d_min_m:g}..{self.d_max_m:g} m, phi_max={self.phi_max_deg:g} deg, "
            f"M={self.n_tags} tags",
            f"averaging (Remark 1): {avg}",
            q_line,
            f"C = {self.match_threshold_db:.3f} dB match-validity threshold (eqs. 17-19, "
            f"sigma_eff; {self.match_threshold_raw_db:.3f} dB at raw sigma)",
            f"recommended tag separation: {cm(self.separation_eq13_m)} (eq. 13), "
            f"{cm(self.separation_remark1_m)} (Remark 1 approximation)",
            "error bounds at d_max:",
            f"  RSE mean {cm(self.rse_mean_m)}, std {cm(self.rse_std_m)}, "
            f"bound {cm(self.rse_bound_m)} (eqs. 5-7, sigma_eff)",
            f"  PQE radius {cm(self.pqe_radius_m)} (eq. 8)",
            f"  MQE radius {cm(self.mqe_radius_m)} (eq. 10)",
            *self.warnings,
        ]
        return "\n".join(lines)


def plan(
    *,
    sigma_db: float,
    q: float,
    delta_p_db: float,
    d_max_m: float,
    d_min_m: float = 0.0,
    phi_max_deg: float = 70.0,
    n_tags: int = 3,
    sampling_rate_hz: float = 1.0,
    window_s: float = 0.0,
    tags_xy: Sequence[Sequence[float]] | None = None,
) -> PlanReport:
    """All design numbers of Sections III-IV for one deployment.

    Averaging (Remark 1) lowers sigma to ``sigma / sqrt(N)``; C, the separations and the RSE
    use that effective sigma (C at the raw sigma is reported beside it). ``tags_xy``, the
    object's tag layout, sets M and is checked for collinearity (:func:`collinear_warning`).
    """
    if tags_xy is not None:
        if len(tags_xy) < 3 or any(len(t) != 2 for t in tags_xy):
            raise ValueError("the tag layout needs at least 3 (x, y) positions")
        n_tags = len(tags_xy)
    if sigma_db < 0 or q <= 0 or delta_p_db < 0 or d_max_m <= 0:
        raise ValueError("need sigma_db >= 0, q > 0, delta_p_db >= 0, d_max_m > 0")
    if not 0 <= d_min_m < d_max_m:
        raise ValueError("need 0 <= d_min_m < d_max_m")
    if n_tags < 3:
        raise ValueError("n_tags must be >= 3")
    if not 0 < phi_max_deg <= 180:
        raise ValueError("phi_max_deg must be in (0, 180]")
    n_avg = averaging_samples(sampling_rate_hz, window_s)
    sigma_eff = sigma_db / math.sqrt(n_avg)
    phi_max = math.radians(phi_max_deg)
    q_levels = quantising_levels(phi_max, delta_p_db, q) if delta_p_db > 0 else None
    q_d = distance_levels(q_levels, d_min_m, d_max_m, phi_max) if q_levels else None
    return PlanReport(
        sigma_db=sigma_db,
        q=q,
        delta_p_db=delta_p_db,
        d_max_m=d_max_m,
        d_min_m=d_min_m,
        phi_max_deg=phi_max_deg,
        n_tags=n_tags,
        sampling_rate_hz=sampling_rate_hz,
        window_s=window_s,
        averaging_samples=n_avg,
        sigma_eff_db=sigma_eff,
        q_levels=q_levels,
        q_distance_levels=q_d,
        match_threshold_db=match_threshold(sigma_eff, delta_p_db, n_tags),
        match_threshold_raw_db=match_threshold(sigma_db, delta_p_db, n_tags),
        separation_eq13_m=min_tag_separation(d_max_m, sigma_eff, q, delta_p_db),
        separation_remark1_m=separation_remark1(d_max_m, sigma_eff, q),
        rse_mean_m=rse_mean(d_max_m, sigma_eff, q),
        rse_std_m=rse_std(d_max_m, sigma_eff, q),
        rse_bound_m=rse_bound(d_max_m, sigma_eff, q),
        pqe_radius_m=pqe_radius(d_max_m, delta_p_db, q),
        mqe_radius_m=mqe_design_radius(d_max_m, delta_p_db, q) if delta_p_db > 0 else None,
        layout_collinearity=None if tags_xy is None else collinearity(tags_xy),
        warnings=() if tags_xy is None else tuple(w for w in [collinear_warning(tags_xy)] if w),
    )
