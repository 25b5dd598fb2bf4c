"""Issue 22, part 1: missing samples on independent telemetry (tests/independent_sim.py), test (a).

What a gap costs depends on what it takes away. The input-driven estimator knows the EHS reading that drove the loop
at every recorded sample (:mod:`calibopt.estimation.sample_map`). A row missing one of eps / mu with lam recorded still
fixes that reading (eq. 9: lam = eps cos psi_p + mu sin psi_p, the very signals the loop used): it is completed and
costs nothing. A whole missing row takes the reading away: the loop's response to that sample's sensor noise
(k2 lam T = 7 arcsec of yaw per sample for 0.01 deg at 1 Hz, k2 = 0.2 1/s) is then a random kick that the later
samples see only through the slow gyrocompass coupling. The filter carries it as process noise (the exact
likelihood), so the sigmas stay honest; the information lost is real: with the inputs known, deleting the same
measurements costs 0.04 % in sigma (measured on the issue's file).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import calibopt as co
from calibopt.calibration import true_corrections
from calibopt.model.names import COMBO_KEYS
from calibopt.telemetry import Telemetry
from calibopt.telemetry_csv import read_telemetry

sys.path.insert(0, str(Path(__file__).parent))
import independent_sim as ind  # noqa: E402

W0 = 1.1068e-3
DEG = math.pi / 180
STOPS_DEG, DWELL_S = (0, 90, 180, 270), 400.0
N_DRAWS = 8
CONFIG = {"orbit": {"w0_rad_s": W0}, "gyrocompass": {"gains": {"k1": 0.03, "k2": 0.2, "k3": 0.03}},
          "noise": {"ehs_sample_period_s": 1.0, "ehs_white_deg": 0.01},
          "maneuver": {"stops_deg": list(STOPS_DEG), "dwell_s": DWELL_S, "slew_rate_deg_s": 1.0}}


@pytest.fixture(scope="module")
def flights():
    errs = {"ehs_bias": np.array([[0.1, -0.05]] * N_DRAWS) * DEG,
            "misalignment": np.array([[30, 0, 0]] * N_DRAWS) * DEG / 3600,
            "drift": np.array([[0.0, 0.01, 0.0]] * N_DRAWS) * DEG / 3600}  # Dy 0.01 arcsec/s
    sc = ind.Spacecraft(n=N_DRAWS, mean_motion_rad_s=W0, ehs_white_rad=0.01 * DEG, seed=5, **errs)
    t, psi, eps, mu, lam = ind.fly(sc, [math.radians(s) for s in STOPS_DEG], [DWELL_S] * 4, DEG)
    truth = true_corrections({
        "ehs_mount_x_rad": 0.0, "ehs_mount_z_rad": 0.0, "ehs_bias_roll_rad": errs["ehs_bias"][0, 0],
        "ehs_bias_pitch_rad": errs["ehs_bias"][0, 1],
        **{f"gyro_misalignment_{a}_rad": errs["misalignment"][0, j] for j, a in enumerate("xyz")},
        **{f"gyro_drift_{a}_rad_s": errs["drift"][0, j] for j, a in enumerate("xyz")}})
    return (t, psi, eps, mu, lam), truth


def _fit(path: Path):
    st = co.study_from_dict(CONFIG)
    r = co.estimate(read_telemetry(path), st, "lsq")
    assert r.success, r.message
    return np.array([r.corrections[k] for k in COMBO_KEYS]), np.array([r.sigma[k] for k in COMBO_KEYS]), r


def _write(tmp: Path, name: str, t, psi, eps, mu, lam, blank: dict[str, np.ndarray] | None = None) -> Path:
    df = pd.DataFrame({"t_s": t, "psi_p_rad": psi, "eps_rad": eps, "mu_rad": mu, "lam_rad": lam})
    for col, rows in (blank or {}).items():
        df.loc[rows, col] = np.nan
    p = tmp / f"{name}.csv"
    df.to_csv(p, index=False, float_format="%.17g")
    return p


def _stop_rows(t, psi, k, rng):
    """``k`` random rows inside stops (not their first or last 5 samples)."""
    runs = Telemetry(t, psi, t * 0, t * 0, t * 0, 0, True).stop_segments()
    inside = np.concatenate([np.arange(a + 5, b - 5) for a, b in runs])
    return np.sort(rng.choice(inside, size=k, replace=False))


@pytest.mark.parametrize("k", [1, 3, 30])
def test_a_row_missing_eps_or_mu_with_lam_recorded_costs_nothing(flights, tmp_path, k):
    (t, psi, eps, mu, lam), _ = flights
    rng = np.random.default_rng(k)
    for d in range(2):
        c0, s0, _ = _fit(_write(tmp_path, f"full{d}", t, psi, eps[d], mu[d], lam[d]))
        rows = _stop_rows(t, psi, k, rng)
        # eps where cos psi_p is large, mu where sin psi_p is: each recovered from lam (at 0 / 180 deg lam = +-eps,
        # so a missing eps there is found from lam, a missing mu is not and the row is a gap)
        col = np.where(np.abs(np.cos(psi[rows])) > 0.5, "eps_rad", "mu_rad")
        blank = {c: rows[col == c] for c in ("eps_rad", "mu_rad")}
        c1, s1, r = _fit(_write(tmp_path, f"gap{d}", t, psi, eps[d], mu[d], lam[d], blank))
        assert r["n_recovered_from_lam"] == k and r["n_dropped_nan"] == 0 and r["n_missing_samples"] == 0
        assert np.all(s1 / s0 <= 1.01), s1 / s0
        assert np.all(np.abs(c1 - c0) / s0 <= 0.3), (c1 - c0) / s0


def test_whole_rows_missing_cost_the_loop_input_and_the_sigmas_stay_honest(flights, tmp_path):
    """Three whole rows deleted in stops (the issue's t = 500-like placement): the filter propagates the loop through
    each gap with the reading replaced by its prediction and its noise; the lost loop input costs precision (Dy
    2.6x on the issue's 757.5 s stops, measured) and the sigmas say so: over the draws the errors against the truth
    are within their sigmas (RMS z about 1)."""
    (t, psi, eps, mu, lam), truth = flights
    true = np.array([truth[k] for k in COMBO_KEYS])
    rng = np.random.default_rng(3)
    z_full, z_gap, ratio = [], [], []
    for d in range(N_DRAWS):
        c0, s0, _ = _fit(_write(tmp_path, f"full{d}", t, psi, eps[d], mu[d], lam[d]))
        keep = np.ones(t.size, bool)
        keep[_stop_rows(t, psi, 3, rng)] = False
        c1, s1, r = _fit(_write(tmp_path, f"gap{d}", t[keep], psi[keep], eps[d][keep], mu[d][keep], lam[d][keep]))
        assert r["n_missing_samples"] == 3
        z_full.append((c0 - true) / s0)
        z_gap.append((c1 - true) / s1)
        ratio.append(s1 / s0)
    ratio = np.array(ratio)
    assert np.all(ratio >= 1.0 - 1e-3)  # a gap never adds information
    for z in (np.array(z_full), np.array(z_gap)):
        rms = np.sqrt(np.mean(z**2))
        assert 0.6 < rms < 1.5, (rms, z)


def test_a_row_with_one_reading_and_no_lam_uses_that_reading_and_stays_honest(flights, tmp_path, k=30):
    """Without ``lam`` a row missing eps or mu cannot be completed: the recorded reading is a measurement and the
    loop's known input, the missing one a gap in its channel (its loop kick carried as process noise). Measured on
    these flights: one row's missing reading costs ``Dy`` 1.28-1.32x when it is the one in lam (eps at 0/180 deg),
    1.06x when it is not; the whole row 1.31-1.36x. So: the reading that is there is used (never worse than
    dropping the row, never better than the complete file), and over the draws the sigmas stay honest."""
    (t, psi, eps, mu, _), truth = flights
    true = np.array([truth[kk] for kk in COMBO_KEYS])
    rng = np.random.default_rng(10 + k)
    z = []
    for d in range(N_DRAWS):
        c0, s0, _ = _fit(_write_no_lam(tmp_path, f"full{d}", t, psi, eps[d], mu[d]))
        rows = _stop_rows(t, psi, k, rng)
        col = rng.choice(["eps_rad", "mu_rad"], size=k)
        blank = {c: rows[col == c] for c in ("eps_rad", "mu_rad")}
        c1, s1, r = _fit(_write_no_lam(tmp_path, f"one{d}", t, psi, eps[d], mu[d], blank))
        assert r["n_partial_rows"] == k and r["n_missing_samples"] == 0 and r["n_dropped_nan"] == 0
        assert r["n_samples_used"] == t.size
        assert np.all(s1 >= s0 * (1 - 1e-3))  # a missing reading never adds information
        if d < 3:  # the reading that is there is worth something: better than the whole row dropped
            _, s2, r2 = _fit(_write_no_lam(tmp_path, f"row{d}", t, psi, eps[d], mu[d],
                                           {"eps_rad": rows, "mu_rad": rows}))
            assert r2["n_missing_samples"] == k
            assert np.all(s1 <= s2 * (1 + 1e-3)), s1 / s2
            assert np.any(s1 < s2 * (1 - 1e-3)), s1 / s2
        z.append((c1 - true) / s1)
    rms = np.sqrt(np.mean(np.array(z) ** 2))
    assert 0.6 < rms < 1.5, (rms, z)


def _write_no_lam(tmp: Path, name: str, t, psi, eps, mu, blank: dict[str, np.ndarray] | None = None) -> Path:
    df = pd.DataFrame({"t_s": t, "psi_p_deg": np.rad2deg(psi), "eps_deg": np.rad2deg(eps), "mu_deg": np.rad2deg(mu)})
    for col, rows in (blank or {}).items():
        df.loc[rows, col.replace("_rad", "_deg")] = np.nan  # written as an empty cell
    p = tmp / f"{name}.csv"
    df.to_csv(p, index=False, float_format="%.17g")
    return p


def test_a_blind_window_over_a_slew_keeps_the_program_from_the_yaw_rows(flights, tmp_path):
    """An Earth-sensor blind window (sun in the field of view) over a whole slew: the readings are missing, the
    commanded yaw is not. Rows with ``psi_p`` and no reading give the program through the window (the slew is
    placed from them), so the estimate is the one made with the flown program given outright (as a command table
    gives it), and its errors stay within its sigmas. Rows dropped whole leave the slew with no sample: the estimator
    says it cannot place it (give the command table), rather than answering with a 200 s slew."""
    (t, psi, eps, mu, lam), truth = flights
    true = np.array([truth[k] for k in COMBO_KEYS])
    blind = (t >= 350.0) & (t < 550.0)  # the end of stop 1, the whole slew to 90 deg, the start of stop 2
    assert np.ptp(psi[blind]) > math.radians(80)
    st = co.study_from_dict(CONFIG)
    z = []
    for d in range(4):
        rows = np.flatnonzero(blind)
        c1, s1, r1 = _fit(_write(tmp_path, f"blind{d}", t, psi, eps[d], mu[d], lam[d],
                                 {"eps_rad": rows, "mu_rad": rows, "lam_rad": rows}))
        assert not [w for w in r1["warnings"] if "between samples" in w], r1["warnings"]
        assert r1["n_dropped_nan"] == rows.size
        tel = read_telemetry(_write(tmp_path, f"cut{d}", t[~blind], psi[~blind], eps[d][~blind], mu[d][~blind],
                                    lam[d][~blind]))
        given = co.estimate(Telemetry(tel.t_s, tel.psi_p_rad, tel.eps_rad, tel.mu_rad, tel.lam_rad, 0, True,
                                      program_knots=(t, np.unwrap(psi))), st, "lsq")
        c2 = np.array([given.corrections[k] for k in COMBO_KEYS])
        assert np.all(np.abs(c1 - c2) <= 1e-6 * s1), (c1 - c2) / s1
        z.append((c1 - true) / s1)
        if d == 0:  # the same rows dropped whole: the slew has no sample, and the estimator says so
            cut = co.estimate(tel, st, "lsq")
            assert [w for w in cut["warnings"] if "between samples" in w and "--maneuver" in w], cut["warnings"]
    assert 0.4 < float(np.sqrt(np.mean(np.array(z) ** 2))) < 1.7, z


def test_the_monte_carlo_across_a_gap_over_a_slew_matches_the_prediction():
    """The design's Monte Carlo (realistic_leo without the Gauss-Markov term, the four-position maneuver with lsq,
    gaps at 600-900 and 2000-2300 s over two of its slews): the spread of every combination's estimate over 120
    draws is the exact prediction's sigma (before the program was given through the gaps, 1.5-6x)."""
    from dataclasses import replace

    from calibopt.choices import Method
    from calibopt.design.campaign import Arm, run_campaign
    from calibopt.design.maneuvers import exact_information
    from calibopt.design.run import problem_from_study

    st = co.load_example("realistic_leo")
    st = replace(st, noise=replace(st.noise, ehs_markov_rad=0.0, ehs_markov_time_s=math.inf),
                 design=replace(st.design, data_gaps_s=((600.0, 900.0), (2000.0, 2300.0))))
    fpd = problem_from_study(st).four_position()
    sigma = np.sqrt(np.diag(np.linalg.inv(exact_information(fpd, st))))
    df = run_campaign(st, [Arm("four-position lsq", fpd, Method.LSQ)], 120)
    assert df.success.astype(bool).all()
    err = np.array([[r[f"est_{k}"] - r[f"true_{k}"] for k in COMBO_KEYS] for _, r in df.iterrows()])
    ratio = np.sqrt(np.mean(err**2, axis=0)) / sigma
    assert np.all((ratio > 0.75) & (ratio < 1.3)), dict(zip(COMBO_KEYS, ratio.round(2)))
