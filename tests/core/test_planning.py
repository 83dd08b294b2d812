"""Saab & Msheik's design formulas against the paper's worked numbers and Monte Carlo."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from rfidloc.core import planning as pl


def test_section_vi_quantising_levels_about_105() -> None:
    """Main lobe ±50°: eq. 9 with phi_max = 50° (the half width) gives Q ~ 105."""
    q = pl.quantising_levels(math.radians(50.0), 1.0, 2.0)
    assert 103 <= q <= 106
    assert q == 104  # the formula exactly


def test_section_vi_match_threshold() -> None:
    c3 = pl.match_threshold(1.0, 1.0, 3)
    assert c3 == pytest.approx(2.33, abs=0.05)  # the paper prints 2.33
    assert c3 == pytest.approx(2.364, abs=1e-3)  # eqs. 17-19 exactly
    assert pl.match_threshold(1.0, 1.0, 4) == pytest.approx(2.57, abs=0.005)


def test_section_vi_separation_and_eq12_reading() -> None:
    sep = pl.min_tag_separation(3.5, 1.0, 2.0, 1.0)  # zero-mean PQE on ±dP/2
    assert sep == pytest.approx(0.657, abs=0.005)
    assert sep == pytest.approx(0.70, rel=0.1)
    assert pl.separation_remark1(3.5, 1.0, 2.0) == pytest.approx(0.70)
    assert pl.min_tag_separation(3.5, 1.0, 2.0, 1.0, (-1.0, 1.0)) >= 0.70
    # the printed eq. 12 (1/dP * int_{dP/2}^{dP}) is not an expectation: f's mean term < 0
    g1 = 0.5 * pl.gamma_moment(1, 2.0, 0.5, 1.0)
    assert pl.rho_moment(1, 1.0, 2.0) * g1**2 - 1.0 < 0


def test_example1_numbers() -> None:
    """q = 3, sigma = 1, no PQE, d_max = 10 m: separation ~120 cm; Q = 100: MQE ±7.6 cm."""
    assert pl.min_tag_separation(10.0, 1.0, 3.0, 0.0) == pytest.approx(1.2, rel=0.05)
    assert pl.separation_remark1(10.0, 1.0, 3.0) == pytest.approx(1.2)
    mqe = pl.mqe_grid_radius(1.0, 10.0, math.radians(70.0), 100, 100)
    assert mqe == pytest.approx(0.076, abs=0.001)


def test_remark1_moving_average_example() -> None:
    """1 s window at 100 Hz, sigma = 1.2, q = 4, d_max = 100 m: separation ~1 m."""
    assert pl.averaging_samples(100.0, 1.0) == 100
    s = pl.averaged_sigma(1.2, 100.0, 1.0)
    assert s == pytest.approx(0.12)
    assert pl.min_tag_separation(100.0, s, 4.0, 0.0) == pytest.approx(1.0, rel=0.05)
    assert pl.separation_remark1(100.0, s, 4.0) == pytest.approx(1.0, rel=0.05)
    assert pl.averaging_samples(1.0, 0.0) == 1


def test_rse_eqs_5_6_match_monte_carlo() -> None:
    """Distance from a shadowed RSSI: d_hat = d 10^(X / 10q); its error has eqs. 5-6's moments."""
    rng = np.random.default_rng(0)
    d, sigma, q = 5.0, 2.0, 2.5
    x = sigma * rng.standard_normal(2_000_000)
    err = d * 10 ** (x / (10 * q)) - d
    assert np.mean(err) == pytest.approx(pl.rse_mean(d, sigma, q), rel=0.05)
    assert np.std(err) == pytest.approx(pl.rse_std(d, sigma, q), rel=0.01)
    assert pl.rse_bound(d, sigma, q) == pytest.approx(
        pl.rse_mean(d, sigma, q) + pl.rse_std(d, sigma, q)
    )


def test_pqe_radius_solves_its_definition() -> None:
    d_max, dp, q = 3.5, 1.0, 2.0
    r = pl.pqe_radius(d_max, dp, q)
    # P_min - dP/2 = P(d0) - 10 q log10((d_max + r) / d0), with P_min at d_max
    assert 10 * q * math.log10((d_max + r) / d_max) == pytest.approx(dp / 2)
    assert pl.mqe_design_radius(d_max, dp, q) == pytest.approx(r / 10)


def test_eq9_gives_mqe_a_tenth_of_pqe() -> None:
    phi_max, dp, q, d_max = math.radians(70.0), 1.0, 2.5, 10.0
    q2 = pl.quantising_levels(phi_max, dp, q)
    mqe = math.sqrt(2) * phi_max * d_max / (2 * q2)
    assert mqe == pytest.approx(pl.pqe_radius(d_max, dp, q) / 10, rel=0.01)
    with pytest.raises(ValueError):
        pl.quantising_levels(phi_max, 0.0, q)


def test_separation_factor_matches_monte_carlo() -> None:
    """f of eq. 13 is mean + std of rho gamma_n gamma_m - 1 with the paper's variables."""
    rng = np.random.default_rng(1)
    sigma, q, dp = 1.0, 2.0, 1.0
    n = 2_000_000
    a = math.log(10) / (10 * q)
    xs = sigma * (rng.standard_normal(n) - rng.standard_normal(n))
    xn, xm = rng.uniform(-dp / 2, dp / 2, n), rng.uniform(-dp / 2, dp / 2, n)
    xi = np.exp(a * xs) * np.exp(a * xn) * np.exp(-a * xm) - 1.0
    assert pl.separation_factor(sigma, q, dp) == pytest.approx(np.mean(xi) + np.std(xi), rel=0.01)


def test_gamma_moment_is_uniform_mean() -> None:
    xs = np.linspace(-0.5, 0.5, 200_001)
    a = math.log(10) / 20
    for j in (1, 2):
        assert pl.gamma_moment(j, 2.0, -0.5, 0.5) == pytest.approx(np.mean(np.exp(j * a * xs)))
    assert pl.gamma_moment(1, 2.0, 0.0, 0.0) == 1.0


def test_match_threshold_mean_tracks_monte_carlo() -> None:
    """Eq. 17's mean of E(k) at the true cell, within 10 % of simulation for M = 3..6."""
    rng = np.random.default_rng(2)
    for m in (3, 4, 6):
        x = rng.standard_normal((200_000, m)) + rng.uniform(-0.5, 0.5, (200_000, m))
        e = np.sqrt(np.sum(x**2, axis=1))
        assert pl.match_error_mean(1.0, 1.0, m) == pytest.approx(np.mean(e), rel=0.1)


def test_plan_report() -> None:
    rep = pl.plan(sigma_db=1.0, q=2.0, delta_p_db=1.0, d_max_m=3.5, phi_max_deg=50.0, n_tags=3)
    d = rep.as_dict()
    assert d["q_levels"] == 104
    assert d["match_threshold_db"] == pytest.approx(2.364, abs=1e-3)
    assert d["separation_remark1_m"] == pytest.approx(0.70)
    text = rep.text()
    for needle in ("Q = 104", "C = 2.364", "65.7 cm", "70.0 cm", "PQE radius", "MQE", "RSE"):
        assert needle in text
    avg = pl.plan(
        sigma_db=1.2, q=4.0, delta_p_db=0.0, d_max_m=100.0, sampling_rate_hz=100, window_s=1
    )
    assert avg.sigma_eff_db == pytest.approx(0.12)
    assert avg.q_levels is None and avg.mqe_radius_m is None
    assert avg.separation_eq13_m == pytest.approx(1.0, rel=0.05)
    assert avg.match_threshold_db < avg.match_threshold_raw_db
    json.dumps(avg.as_dict())
    with pytest.raises(ValueError):
        pl.plan(sigma_db=1.0, q=2.0, delta_p_db=1.0, d_max_m=3.5, d_min_m=4.0)
    with pytest.raises(ValueError):
        pl.plan(sigma_db=1.0, q=2.0, delta_p_db=1.0, d_max_m=3.5, n_tags=2)


def test_plan_cli_end_to_end() -> None:
    base = [sys.executable, "-m", "rfidloc.cli", "plan", "--sigma", "1", "--q", "2"]
    args = [*base, "--delta-p", "1", "--d-max", "3.5", "--phi-max", "50"]
    out = subprocess.run([*args, "-M", "3"], capture_output=True, text=True, check=True).stdout
    assert "Q = 104" in out
    assert "C = 2.364" in out
    out4 = subprocess.run([*args, "-M", "4", "--json"], capture_output=True, text=True, check=True)
    doc = json.loads(out4.stdout)
    assert doc["q_levels"] == 104
    assert doc["match_threshold_db"] == pytest.approx(2.573, abs=1e-3)


def test_collinearity_of_lines_triangles_and_squares() -> None:
    assert pl.collinearity([(0, 0), (0.4, 0), (0.8, 0)]) == pytest.approx(0.0, abs=1e-12)
    assert pl.collinearity([(0, 0), (0.8, 0), (0, 0.8)]) == pytest.approx(1 / math.sqrt(3))
    assert pl.collinearity([(0, 0), (1, 0), (1, 1), (0, 1)]) == pytest.approx(1.0)
    # rotated and shifted: the same
    rot = [(2 + math.cos(0.3) * x - math.sin(0.3) * y, 1 + math.sin(0.3) * x + math.cos(0.3) * y)
           for x, y in [(0, 0), (0.8, 0), (0, 0.8)]]  # fmt: skip
    assert pl.collinearity(rot) == pytest.approx(1 / math.sqrt(3))
    assert pl.collinear_warning([(0, 0), (0.8, 0), (0, 0.8)]) == ""
    nearly = pl.collinear_warning([(0, 0), (0.5, 0.01), (1.0, -0.01)])
    assert nearly.startswith("warning: the tags are nearly collinear") and "\n" not in nearly
    assert "heading" in nearly and "mirror" in nearly


def test_plan_cli_warns_about_a_collinear_layout_in_one_line() -> None:
    base = [sys.executable, "-m", "rfidloc.cli", "plan", "--sigma", "1", "--q", "2"]
    args = [*base, "--delta-p", "1", "--d-max", "3.5"]
    line = [*args, "--layout", "0,0", "0.4,0", "0.8,0", "1.2,0"]
    out = subprocess.run(line, capture_output=True, text=True, check=True).stdout
    warnings = [ln for ln in out.splitlines() if ln.startswith("warning:")]
    assert len(warnings) == 1 and "collinear" in warnings[0] and "heading" in warnings[0]
    assert "M=4 tags" in out  # the layout sets M
    tri = subprocess.run([*args, "--layout", "0,0", "0.8,0", "0,0.8", "--json"],
                         capture_output=True, text=True, check=True)  # fmt: skip
    doc = json.loads(tri.stdout)
    assert doc["warnings"] == [] and doc["layout_collinearity"] == pytest.approx(0.577, abs=1e-3)
    bad = subprocess.run([*args, "--layout", "0,0", "x,0", "1,1"], capture_output=True, text=True)
    assert bad.returncode == 2 and "--layout" in bad.stderr and "'x,0'" in bad.stderr
    clash = subprocess.run([*args, "-M", "4", "--layout", "0,0", "1,0", "0,1"],
                           capture_output=True, text=True)  # fmt: skip
    assert clash.returncode == 2 and "-M 4" in clash.stderr
