"""The ``minimum_phase`` variant of the phase tag locator: one tag in front of a straight
track, its channel the direct path plus one via a point scatterer beside it (a two-path
channel, round trip squared), so the phase carries a smooth multipath error along the track
and the RSSI the matching fades; the variant reads the error off the RSSI (eq. 7)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rfidloc.core.estimators.phase_track import C_M_S, PhaseTagLocator, PhaseTrackConfig
from rfidloc.sim.phase import offsets_rad, reported_phase

CHANNELS_MHZ = [920.625 + 0.5 * i for i in range(8)]


def _two_path(
    tag: tuple[float, float],
    scatterer: tuple[float, float],
    gamma: float,
    seed: int,
    cfg: PhaseTrackConfig,
) -> PhaseTagLocator:
    """A locator fed from 50 apertures 0.02 m apart on y = 0: one-way channel
    ``exp(-j k d) / d + gamma exp(-j k d_s) / d_s`` (d_s the path via the scatterer, its
    amplitude relative to the direct path's at the track's mean range), the round trip its
    square; phase through the reader model, RSSI 20 log10 of the round trip's magnitude."""
    rng = np.random.default_rng(seed)
    offs = offsets_rad(rng, len(CHANNELS_MHZ))
    ax = 0.02 * np.arange(1, 51)
    d = np.hypot(tag[0] - ax, tag[1])
    ds = np.hypot(scatterer[0] - ax, scatterer[1]) + math.dist(scatterer, tag)
    loc = PhaseTagLocator(cfg, seed)
    kw = 2.0 * math.pi * np.array(CHANNELS_MHZ)[:, None] * 1e6 / C_M_S  # (channels, 1)
    h = (np.exp(-1j * kw * d) / d + gamma * d.mean() * np.exp(-1j * kw * ds) / ds) ** 2
    for k in range(50):
        pose = (float(ax[k]), 0.0, math.pi / 2)
        for c, f in enumerate(CHANNELS_MHZ):
            phases = reported_phase(rng, np.full(3, -float(np.angle(h[c, k]))), offs[c])
            rssi = [20.0 * math.log10(abs(h[c, k])) - 30.0] * 3
            loc.add_reads(pose, 0, f, phases.tolist(), t=float(k), rssi_dbm=rssi)
    return loc


def _scene(seed: int) -> tuple[tuple[float, float], tuple[float, float]]:
    """A tag 0.6-0.9 m in front of the track, a scatterer 0.5-1.0 m to one side of it."""
    rng = np.random.default_rng(1000 + seed)
    tag = (rng.uniform(0.3, 0.7), rng.uniform(0.6, 0.9))
    side = 1.0 if rng.uniform() < 0.5 else -1.0
    return tag, (tag[0] + side * rng.uniform(0.5, 1.0), rng.uniform(0.0, 1.5))


def _errors(variant: str, seeds: range) -> np.ndarray:
    cfg = PhaseTrackConfig(max_range_m=2.0, multipath=variant)  # type: ignore[arg-type]
    out = []
    for seed in seeds:
        tag, scatterer = _scene(seed)
        loc = _two_path(tag, scatterer, 0.7, seed, cfg)
        x, y = loc.world_estimate()[:2]
        out.append(math.hypot(x - tag[0], y - tag[1]))
    return np.array(out)


def test_eq7_reads_the_multipath_phase_off_the_rssi() -> None:
    """The Hilbert transform of the detrended log-amplitude follows the true multipath
    phase of the round trip (its sign aside, which eq. 7 takes from the fit)."""
    cfg = PhaseTrackConfig(max_range_m=2.0, kernel="numpy")
    for seed in range(3):
        tag, scatterer = _scene(seed)
        loc = _two_path(tag, scatterer, 0.7, seed, cfg)
        ax = 0.02 * np.arange(1, 51)
        d = np.hypot(tag[0] - ax, tag[1])
        ds = np.hypot(scatterer[0] - ax, scatterer[1]) + math.dist(scatterer, tag)
        kw = 2.0 * math.pi * 922.375e6 / C_M_S
        # the multipath phase of the reported (round-trip) phase: -2 arg(1 + a exp(-j psi))
        ratio = 0.7 * d.mean() * d / ds * np.exp(-1j * kw * (ds - d))
        truth = -2.0 * np.angle(1.0 + ratio)
        est = loc._multipath_phase()
        assert est is not None
        assert abs(float(np.corrcoef(est, truth - truth.mean())[0, 1])) > 0.7


@pytest.mark.slow
def test_minimum_phase_recovers_the_position_better_than_the_default() -> None:
    seeds = range(12)
    default = _errors("none", seeds)
    corrected = _errors("minimum_phase", seeds)
    # the scatterer leaves the default centimetres off; the correction removes much of it
    # where it is large (measured: mean 0.045 -> 0.032 m, the four worst 0.06-0.15 m ->
    # 0.01-0.03 m, while fits already within 0.03 m get worse, by up to 0.05 m); it could
    # fail: a wrong sign or gain adds the error instead
    assert float(np.mean(default)) > 0.02
    assert float(np.mean(corrected)) < 0.9 * float(np.mean(default))
    worst = np.argsort(default)[-4:]
    assert float(corrected[worst].mean()) < 0.7 * float(default[worst].mean())


def test_minimum_phase_without_rssi_is_the_default() -> None:
    """No RSSI, no correction: the same peak as the default, sign 0 reported."""
    cfg = PhaseTrackConfig(max_range_m=1.5, multipath="minimum_phase", kernel="numpy")
    base = PhaseTagLocator(PhaseTrackConfig(max_range_m=1.5, kernel="numpy"))
    loc = PhaseTagLocator(cfg)
    rng = np.random.default_rng(3)
    offs = offsets_rad(rng, len(CHANNELS_MHZ))
    for k in range(30):
        ax = 0.03 * k
        d = math.hypot(0.4 - ax, 0.8)
        for c, f in enumerate(CHANNELS_MHZ):
            phases = reported_phase(rng, np.full(2, 4.0 * math.pi * d * f * 1e6 / C_M_S), offs[c])
            for target in (base, loc):
                target.add_reads((ax, 0.0, math.pi / 2), 0, f, phases.tolist())
    assert loc.world_estimate()[:2] == base.world_estimate()[:2]
    assert loc.world_estimate()[4]["multipath_sign"] == 0.0
    snap = PhaseTagLocator.restore(loc.snapshot())
    assert snap.world_estimate()[:2] == loc.world_estimate()[:2]
