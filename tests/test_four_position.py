"""Eq. (14) against the model, the recursive mean, recovery of injected errors, the paper's example."""

import numpy as np
import pytest

from calibopt import study_from_dict
from calibopt.calibration import run_study, true_corrections
from calibopt.estimation import four_position as fp
from calibopt.model.gyrocompass import ERROR_NAMES
from calibopt.model.linear import linearise
from calibopt.model.names import COMBO_KEYS
from calibopt.units import ARCMIN
from paper_values import K1, K2, K3, POST_CALIBRATION_RAD, W0_LEO_RAD_S

#: Small-error, long-dwell limit: relative recovery of the five combinations.
SMALL_ERROR_RECOVERY_REL = 1e-3
#: ... and post-calibration errors equal -delta to this relative tolerance.
EQ15_REL = 0.01
#: Paper example after two passes. Measured: roll 0.00 %, yaw 0.12 %, pitch 0.01 % of -delta.
#: The 0.12 % in yaw is second order in the arcmin-size misalignments and the degree-size
#: EHS errors (eq. 15 is linear); 0.5 % keeps a margin and still fails a wrong sign or axis.
PAPER_EQ15_REL = 5e-3


def _combination_map() -> np.ndarray:
    """Rows: ehs_roll = rho_x + e_gamma - dx, ehs_pitch = rho_z + e_theta - dz, Dx, Dy, Dz."""
    i = {n: j for j, n in enumerate(ERROR_NAMES)}
    T = np.zeros((5, len(ERROR_NAMES)))
    T[0, [i["ehs_mount_x_rad"], i["ehs_bias_roll_rad"]]] = 1
    T[0, i["gyro_misalignment_x_rad"]] = -1
    T[1, [i["ehs_mount_z_rad"], i["ehs_bias_pitch_rad"]]] = 1
    T[1, i["gyro_misalignment_z_rad"]] = -1
    for r, a in enumerate("xyz", start=2):
        T[r, i[f"gyro_drift_{a}_rad_s"]] = 1
    return T


@pytest.mark.parametrize("gains", [(K1, K2, K3, W0_LEO_RAD_S), (0.05, 0.08, 0.01, 1.2e-3), (0.01, 0.5, 0.1, 9e-4)])
def test_eq14_is_exact_on_the_model_steady_states(gains):
    """L14 G = T: eq. (14) applied to the model's steady signals returns exactly the combinations."""
    G = np.vstack([linearise(np.deg2rad(a), *gains).G for a in fp.FOUR_POSITION_ANGLES_DEG])
    L = fp.eq14_matrix(*gains)
    T = _combination_map()
    sf = [ERROR_NAMES.index(f"gyro_scale_factor_{a}") for a in "xyz"]
    keep = [j for j in range(len(ERROR_NAMES)) if j not in sf]
    LG = L @ G
    np.testing.assert_allclose(LG[:, keep], T[:, keep], rtol=0, atol=1e-9)


def test_eq14_function_matches_its_matrix():
    rng = np.random.default_rng(5)
    s = rng.normal(size=12) * 1e-4
    stops = {a: fp.StopAverage(a, *s[3 * i: 3 * i + 3], 10, 0, 1) for i, a in enumerate(fp.FOUR_POSITION_ANGLES_DEG)}
    got = fp.corrections(stops, K1, K2, K3, W0_LEO_RAD_S)
    np.testing.assert_allclose([got[k] for k in COMBO_KEYS], fp.eq14_matrix(K1, K2, K3, W0_LEO_RAD_S) @ s,
                               rtol=1e-13)


def test_recursive_mean_is_the_papers_recursion():
    z = np.random.default_rng(2).normal(size=(500, 3))
    x = np.zeros(3)
    for n, zn in enumerate(z, start=1):
        x = (x * (n - 1) + zn) / n
    np.testing.assert_allclose(fp.recursive_mean(z)[-1], x, rtol=1e-12)


def _study(scale: float, dwell: float, window: float, passes: int, **extra) -> dict:
    return {
        "name": "t", "orbit": {"w0_rad_s": W0_LEO_RAD_S},
        "gyrocompass": {"gains": {"k1": K1, "k2": K2, "k3": K3}},
        "errors": {"ehs": {"bias_roll_deg": 1.0 * scale, "bias_pitch_deg": 1.5 * scale,
                           "mount_roll_deg": 0.3 * scale, "mount_pitch_deg": -0.2 * scale},
                   "gyro": {"misalignment_x_arcmin": 3 * scale, "misalignment_y_arcmin": 5 * scale,
                            "misalignment_z_arcmin": 7 * scale, "drift_x_arcsec_s": 0.5 * scale,
                            "drift_y_arcsec_s": 1.0 * scale, "drift_z_arcsec_s": 1.5 * scale}},
        "maneuver": {"stops_deg": [0, 90, 180, 270], "dwell_s": dwell},
        "calibration": {"method": "four-position", "passes": passes, "window_s": window, "verify_s": 4000}, **extra,
    }


def test_small_errors_long_dwell_recover_injected_errors():
    """Errors 1/100 of the paper's: one pass recovers them to 1e-3 and eq. (15) holds to 1 %."""
    res = run_study(study_from_dict(_study(0.01, 6000, 3000, 1)))
    truth = res["truth"]
    for key in COMBO_KEYS:
        assert res["corrections"][key] == pytest.approx(truth[key], rel=SMALL_ERROR_RECOVERY_REL), key
    for ax in ("roll", "yaw", "pitch"):
        pred = res["eq15_prediction_rad"][ax]
        assert res["post_calibration_error_rad"][ax] == pytest.approx(pred, rel=EQ15_REL), ax
        # and calibration made a real difference
        assert abs(res["uncalibrated_error_rad"][ax] - pred) > 10 * abs(res["post_calibration_error_rad"][ax] - pred)


def test_true_corrections_are_the_eq14_combinations():
    s = study_from_dict(_study(1.0, 1800, 600, 1))
    t = true_corrections(s.errors)
    assert t["ehs_roll_rad"] == pytest.approx(np.deg2rad(1.3) - 3 * ARCMIN)
    assert t["ehs_pitch_rad"] == pytest.approx(np.deg2rad(1.3) - 7 * ARCMIN)


@pytest.fixture(scope="module")
def paper_run(paper_results):
    return paper_results  # the session's one flight of the paper study (conftest.py)


def test_paper_example_reproduces_eq15(paper_run):
    """Fig. 3: after calibration the errors settle at -3', -5', -7' (two passes)."""
    post = paper_run["post_calibration_error_rad"]
    for ax, want in POST_CALIBRATION_RAD.items():
        assert post[ax] == pytest.approx(want, rel=PAPER_EQ15_REL), (ax, post[ax] / ARCMIN)


def test_paper_example_second_pass_removes_the_linear_formulas_error(paper_run):
    """With degree-size errors pass 1 leaves a visible error (> 1 % of -delta on some axis); pass 2 removes it."""
    p1, p2 = paper_run["passes"]
    dev1 = max(abs(p1["post_calibration_error_rad"][a] / w - 1) for a, w in POST_CALIBRATION_RAD.items())
    dev2 = max(abs(p2["post_calibration_error_rad"][a] / w - 1) for a, w in POST_CALIBRATION_RAD.items())
    assert dev1 > 0.01
    assert dev2 < dev1 / 5
    err1 = abs(p1["correction_error"]["ehs_roll_rad"])
    err2 = abs(p2["correction_error"]["ehs_roll_rad"])
    assert err2 < err1 / 100


def test_stop_averages_of_an_unsettled_loop_are_warned():
    """Issue 14: 300 s dwells averaged over their second half start 150 s (2 time constants of the slowest mode,
    74 s at k = 0.03 / 0.2 / 0.03) after each slew; eq. (14) then carries the transient (tens of arcmin of roll
    here) and says so, applied or only compared; 1800 s dwells with the last 600 s averaged do not warn."""
    base = {"name": "w", "orbit": {"w0_rad_s": W0_LEO_RAD_S}, "gyrocompass": {"gains": {"k1": K1, "k2": K2, "k3": K3}},
            "errors": {"ehs": {"bias_roll_deg": 0.1, "bias_pitch_deg": -0.05},
                       "gyro": {"drift_x_deg_h": 1.0, "drift_y_deg_h": 1.0, "drift_z_deg_h": 1.0}},
            "calibration": {"passes": 1, "verify_s": 300}}
    short = run_study(study_from_dict({**base, "maneuver": {"stops_deg": [0, 90, 180, 270], "dwell_s": 300}}))
    fp_short = short["passes"][0]["estimates"]["four-position"]
    assert abs(fp_short["corrections"]["ehs_roll_rad"] - short["truth"]["ehs_roll_rad"]) > 10 * ARCMIN
    (w,) = fp_short["warnings"]
    assert "starts 150 s after the stop begins, 2.0 time constants" in w and "(74 s)" in w
    assert any(x.startswith("pass 1: four-position (compared, not applied): the averaging window") for x in
               short["warnings"])
    long = run_study(study_from_dict({**base, "maneuver": {"stops_deg": [0, 90, 180, 270], "dwell_s": 1800},
                                      "calibration": {"passes": 1, "verify_s": 300, "window_s": 600}}))
    assert long["passes"][0]["estimates"]["four-position"]["warnings"] == []
    assert abs(long["passes"][0]["estimates"]["four-position"]["corrections"]["ehs_roll_rad"]
               - long["truth"]["ehs_roll_rad"]) < 0.1 * ARCMIN
