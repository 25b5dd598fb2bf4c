"""Issue 22, parts 2 and 3: later passes as right as the first, and fits that converge (tests (b) and (c)).

(b) A noise-free two-pass ``run`` of a short-stop design (stops -81.7/46.1/140.6/278.3 deg, dwells 87/1445/1285/
121 s, the issue's) reaches eq. (15) to 1 % in every pass with the default ``slews: auto``. Before: pass 2's slew
test fired on residuals of 2e-8 rad (its floor relative to the now small corrections), the stops-only fit took over
and missed eq. (15) by 29 % in pitch.
"""

from __future__ import annotations

import numpy as np
import pytest

from calibopt import study_from_dict
from calibopt.calibration import run_study
from calibopt.units import ARCSEC

SHORT_STOPS = {"stops": [{"yaw_deg": y, "dwell_s": w} for y, w in zip([-81.7, 46.1, 140.6, 278.3],
                                                                      [87, 1445, 1285, 121])],
               "slew_rate_deg_s": 1.0}
#: misalignments that put eq. (15) at (-20, 35, -15) arcsec, with realistic_leo's loop and a point within its priors
ERRORS = {"ehs": {"bias_roll_deg": 0.1, "bias_pitch_deg": -0.08},
          "gyro": {"misalignment_x_arcsec": 20, "misalignment_y_arcsec": -35, "misalignment_z_arcsec": 15,
                   "drift_x_deg_h": 0.05, "drift_y_deg_h": -0.03, "drift_z_deg_h": 0.04}}


def _study(**extra):
    return study_from_dict({"name": "trust", "seed": 20261212, "orbit": {"w0_rad_s": 1.1068e-3},
                            "gyrocompass": {"gains": {"k1": 0.03, "k2": 0.2, "k3": 0.03}},
                            "noise": {"ehs_sample_period_s": 1.0}, "errors": ERRORS, "maneuver": SHORT_STOPS,
                            "calibration": {"method": "lsq", "passes": 2}, "simulation": {"dt_s": 0.2}, **extra})


def test_every_pass_of_a_noise_free_short_stop_run_reaches_eq15_to_one_percent():
    r = run_study(_study())
    eq15 = r["eq15_prediction_rad"]
    assert eq15["roll"] == pytest.approx(-20 * ARCSEC, rel=1e-6) and eq15["pitch"] == pytest.approx(-15 * ARCSEC)
    for p in r["passes"]:
        est = p["estimates"]["lsq"]
        assert est["slews"]["used"] == "model", est["slews"].get("note")
        for ax in ("roll", "yaw", "pitch"):
            assert p["post_calibration_error_rad"][ax] == pytest.approx(eq15[ax], rel=0.01), (p["pass"], ax)
        # said once: noise-free, the sigmas are the model's floor; not "correlated" nor "glitches"
        assert any("looks noise-free" in w for w in est["warnings"])
        assert not any("correlated" in w or "glitches" in w for w in est["warnings"]), est["warnings"]
        assert est["slews"]["test"] is None and "noise-free" in est["slews"]["note"]


def test_noisy_telemetry_is_not_taken_for_noise_free():
    from calibopt import estimate, simulate_telemetry

    st = _study(noise={"ehs_sample_period_s": 1.0, "ehs_white_deg": 0.002})
    est = estimate(simulate_telemetry(st)[0], st, "lsq")
    assert est.success
    assert not any("noise-free" in w for w in est["warnings"])
    assert est["slews"]["test"] is not None  # the slew model is tested
    assert est["noise"]["ehs_white_rad"] == pytest.approx(np.deg2rad(0.002), rel=0.1)


def _second_order_study(slews: str):
    """The issue's study of a new user: 550 km, a second-order attitude loop (0.15 rad/s, damping 0.8), EHS 0.03 deg
    at 2 Hz with a Gauss-Markov part, gyro ARW, four-position over an hour."""
    return study_from_dict({
        "name": "so", "seed": 11, "orbit": {"altitude_km": 550},
        "gyrocompass": {"gains": {"k1": 0.03, "k2": 0.2, "k3": 0.03},
                        "stabilisation": {"mode": "second_order", "natural_frequency_rad_s": 0.15, "damping": 0.8}},
        "noise": {"ehs_sample_period_s": 0.5, "ehs_white_deg": 0.03, "ehs_markov_deg": 0.01, "ehs_markov_time_s": 300,
                  "gyro_arw_deg_sqrt_h": 0.002},
        "errors": {"ehs": {"bias_roll_deg": 0.1, "bias_pitch_deg": -0.05},
                   "gyro": {"drift_x_deg_h": 0.05, "drift_y_deg_h": -0.03, "drift_z_deg_h": 0.02,
                            "misalignment_z_arcsec": 30}},
        "maneuver": {"stops_deg": [0, 90, 180, 270], "dwell_s": 832.5, "slew_rate_deg_s": 1.0},
        "estimation": {"slews": slews}, "simulation": {"dt_s": 0.1}})


def _converge_all(slews: str, n: int) -> np.ndarray:
    from calibopt import estimate, simulate_telemetry
    from calibopt.calibration import true_corrections

    st = _second_order_study(slews)
    truth = true_corrections(st.errors)
    z = []
    for tel in simulate_telemetry(st, n_draws=n):
        est = estimate(tel, st, "lsq")
        assert est.success, est.message
        assert len(est["iterations"]) < st.estimation.max_iterations
        # the cost fell to its minimum: no accepted step raised it
        costs = [h["chi2"] for h in est["iterations"] if not h.get("rejected_step")]
        assert all(b <= a * (1 + 1e-9) for a, b in zip(costs, costs[1:])), costs
        z.append([(est.corrections[k] - truth[k]) / est.sigma[k] for k in truth])
    return np.array(z)


@pytest.mark.slow  # 26-28 s: with the long studies (CI runs them), the default run stays under 10 min
def test_second_order_stops_only_fits_converge():
    """Test (c), short: 6 draws of the stops-only fit (the one that failed 3 in 24, issue 22) all converge."""
    z = _converge_all("reset", 6)
    assert np.all(np.abs(z) < 4.5), z


@pytest.mark.slow
@pytest.mark.parametrize("slews", ["model", "reset"])
def test_forty_second_order_draws_all_converge_and_are_honest(slews):
    """Test (c): 40 draws, modelled and stops-only: every fit converges (damped Gauss-Newton judged on the steps
    and the cost) and the errors are within their sigmas (RMS z within 0.7-1.4 per combination)."""
    z = _converge_all(slews, 40)
    rms = np.sqrt(np.mean(z**2, axis=0))
    assert np.all((rms > 0.7) & (rms < 1.4)), rms
