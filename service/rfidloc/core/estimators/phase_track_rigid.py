"""Tags of known relative layout located jointly from their phase along the path.

The ``rigid`` variant of :mod:`rfidloc.core.estimators.phase_track`. When several tags are
fixed to one rigid body whose layout is known (a tag strip, a labelled carrier: tag ``j``
at ``p_j = t + o_j``, the offsets ``o_j`` in the frame the apertures are dead-reckoned in,
the orientation known), their holograms (eq. 3 of the core module) share one unknown, the
translation ``t``. Each tag's reads are independent of the others' given ``t``, so the
log-likelihood of the body is the sum of the tags' own, each at its fitted concentration::

    l(t) = sum_j kappa_j sum_ch |H_j,ch(t + o_j)|                                  (R1)

``kappa_j`` (the tag's ``kappa_eff``, from its own fit) weighs a tag by how well the
round-trip model fits it, so a tag whose residuals are large (a fade, multipath) counts
less. What limits a single tag on a straight path is its range off the path, which comes
from the phase's curvature alone and takes up the tag's own smooth model mismatch
(multipath, coupling, phase patterns); the mismatches of different tags are not the same,
so in the sum they partly cancel.

**Search.** On the grid of the reference tag (the member with the most apertures): its
search region and step ``lambda / 8``, refined 8 times finer, as for one tag.

**Covariance.** The posterior ``exp(l(t) - l(t_hat))`` on a local grid, widened by the
model-error floor of eq. 5 (with ``M`` the apertures of all members and ``kappa`` their
mean: a conservative floor that assumes the members' mismatches do not average), plus the
**delete-one-tag jackknife** (Quenouille-Tukey over the members): the spread of the fit
when each tag is left out in turn, ``(J - 1) / J sum (t_(j) - t_bar)^2``, which measures
how much the tags disagree, the mismatch that the fit's residuals understate. The status
rules are the single tag's (``initialising`` until at least two members have the aperture
and extent a single tag needs, ``ambiguous`` when the posterior's mass lies away from the
peak, ``converged`` when the largest standard deviation is under ``converged_std_m``).
With ``phase_model: steps`` (the ``rigid+steps`` variant) each member's log-likelihood is
eq. 8 of the core module, and the floor is eq. 8's, ``sigma_sys^2 M (sum_j sum_m g_jm
g_jm^T)^-1`` over every member's apertures (as conservative: no averaging over members).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rfidloc.core.estimators.phase_track import (
    PhaseTagLocator,
    PhaseTrackConfig,
    floor_cov,
    pose_status,
)
from rfidloc.core.types import FloatArray, Status


@dataclass(frozen=True)
class RigidFit:
    """The body's fit: the translation applied to each member's offset."""

    t: FloatArray  # (2,) translation: tag j at t + o_j
    cov: FloatArray  # (2, 2) covariance of t (and of every member's position)
    status: Status
    quality: dict[str, float]


def rigid_fit(
    members: list[tuple[PhaseTagLocator, FloatArray]], config: PhaseTrackConfig
) -> RigidFit | None:
    """Eq. R1 over ``members`` (locator, offset ``o_j``); None when fewer than two members
    have three apertures."""
    members = [(loc, np.asarray(o, dtype=float)) for loc, o in members if loc.n_apertures >= 3]
    if len(members) < 2:
        return None
    locs = [loc for loc, _ in members]
    offs = np.array([o for _, o in members])
    weights = np.array([_kappa(loc) for loc in locs])
    ref = int(np.argmax([loc.n_apertures for loc in locs]))
    origin, u, v, s0, s1 = locs[ref]._frame()
    step = locs[ref]._wavelength() / 8.0
    cfg = config
    rel = offs - offs[ref]

    def loglik(p_ref: FloatArray, skip: int | None = None) -> FloatArray:
        total = np.zeros(p_ref.shape[0])
        for j, loc in enumerate(locs):
            if j != skip:
                total += weights[j] * loc._loglik_sum(p_ref + rel[j])
        return total

    def grid(s_c: float, r_c: float, offsets: FloatArray) -> FloatArray:
        gs, gr = np.meshgrid(offsets, offsets, indexing="ij")
        rr = np.maximum(cfg.min_range_m, r_c + gr.reshape(-1))
        return origin + (s_c + gs.reshape(-1))[:, None] * u + rr[:, None] * v

    ss = np.arange(s0 - cfg.max_range_m, s1 + cfg.max_range_m + step / 2, step)
    rr = np.arange(cfg.min_range_m, cfg.max_range_m + step / 2, step)
    sg, rg = np.meshgrid(ss, rr, indexing="ij")
    coarse = origin + sg.reshape(-1, 1) * u + rg.reshape(-1, 1) * v
    ll = loglik(coarse)
    best = int(np.argmax(ll))
    fine = np.arange(-1.0, 1.0 + 1e-9, 1.0 / 8.0) * step
    local = grid(float(sg.reshape(-1)[best]), float(rg.reshape(-1)[best]), fine)
    ll_local = loglik(local)
    p_hat = local[int(np.argmax(ll_local))]
    peak = float(ll_local.max())
    s_hat, r_hat = float((p_hat - origin) @ u), float((p_hat - origin) @ v)
    # the posterior on the search grid (ambiguity) and on a local grid (covariance)
    post = np.exp(ll - peak)
    post /= post.sum()
    dg = coarse - p_hat
    cov_g = (dg * post[:, None]).T @ dg
    sd_g = math.sqrt(max(float(np.linalg.eigvalsh(cov_g).max()), step**2 / 12.0))
    half = min(max(4.0 * sd_g, 2.0 * step), cfg.max_range_m)
    n_loc = 41
    pts = grid(s_hat, r_hat, np.linspace(-half, half, n_loc))
    pl = np.exp(loglik(pts) - peak)
    pl /= pl.sum()
    dl = pts - p_hat
    cell = (2.0 * half / (n_loc - 1)) ** 2 / 12.0
    m_total = sum(loc.n_apertures for loc in locs)
    lam = locs[ref]._wavelength()
    sigma_sys = 4.0 * math.pi * cfg.model_error_m / lam
    if cfg.phase_model == "steps":  # eq. 8's floor: every member's gradients
        inflate = 1.0
        gram = sum(
            (loc.gradient_gram(p_hat + rel[j]) for j, loc in enumerate(locs)), np.zeros((2, 2))
        )
        floor = floor_cov(gram, m_total, sigma_sys, cfg)
    else:
        inflate = 1.0 + m_total * float(weights.mean()) * sigma_sys**2  # eq. 5
        floor = np.zeros((2, 2))
    cov = inflate * ((dl * pl[:, None]).T @ dl + cell * np.eye(2)) + floor
    # delete-one-tag jackknife: each member left out, the peak searched near the full fit
    fits = []
    for j in range(len(locs)):
        s_c, r_c = s_hat, r_hat
        for offsets in (np.arange(-4.0, 4.0 + 1e-9, 0.5) * step, fine / 2.0):
            pts_j = grid(s_c, r_c, offsets)
            q = pts_j[int(np.argmax(loglik(pts_j, skip=j)))]
            s_c, r_c = float((q - origin) @ u), float((q - origin) @ v)
        fits.append(origin + s_c * u + r_c * v)
    dp = np.array(fits) - np.mean(fits, axis=0)
    jack = (len(locs) - 1.0) / len(locs) * (dp.T @ dp)
    cov = cov + jack
    sd = math.sqrt(float(np.linalg.eigvalsh(cov).max()))
    inv = np.linalg.inv(cov + step**2 * np.eye(2))
    maha = np.einsum("gi,ij,gj->g", dg, inv, dg)
    away = float(post[maha > 9.0].sum())
    ready = sum(
        1
        for loc in locs
        if loc.n_apertures >= cfg.min_apertures and _extent(loc) >= cfg.min_extent_m
    )
    status = pose_status(cfg, ready=ready >= 2, away=away, sd=sd)
    quality = {
        "rigid_members": float(len(locs)),
        "rigid_ready": float(ready),
        "rigid_kappa_mean": float(weights.mean()),
        "rigid_jackknife_std_m": math.sqrt(max(float(np.linalg.eigvalsh(jack).max()), 0.0)),
        "model_error_inflation": inflate,
        "mass_away": away,
        "std_m": sd,
    }
    return RigidFit(p_hat - offs[ref], cov, status, quality)


def _kappa(loc: PhaseTagLocator) -> float:
    """The member's fitted concentration ``kappa_eff`` (its own solve)."""
    return max(float(loc.world_estimate()[4].get("kappa_eff", 0.0)), 1e-6)


def _extent(loc: PhaseTagLocator) -> float:
    return float(loc.world_estimate()[4].get("extent_m", 0.0))
