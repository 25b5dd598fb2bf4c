"""Eccentric orbits: Kepler's rate, TLEs, the time-varying orbital rate in simulator and estimator."""

import copy
import json
import math

import numpy as np
import pytest
import yaml

from calibopt import ConfigError, estimate, simulate_telemetry, study_from_dict
from calibopt.calibration import true_corrections
from calibopt.cli import main
from calibopt.model.gyrocompass import build_model
from calibopt.model.names import COMBO_KEYS
from calibopt.model.orbit import Orbit, OrbitRates, orbit_from_tle
from calibopt.sim.program import Stop, YawProgram
from calibopt.sim.reference import solve_ivp_segments
from calibopt.sim.simulator import Simulator, initial_state
from calibopt.units import ARCSEC

W0 = 1.1068e-3
#: ISS, 2019-12-09 (CelesTrak); line 2 gives e = 0.0007417, argp 17.6667 deg, M 85.6398 deg, 15.50103472 rev/day
ISS = ("1 25544U 98067A   19343.69339541  .00001764  00000-0  38792-4 0  9991",
       "2 25544  51.6439 211.2001 0007417  17.6667  85.6398 15.50103472202482")
LOOP = {"gyrocompass": {"gains": {"k1": 0.03, "k2": 0.2, "k3": 0.03}},
        "maneuver": {"stops_deg": [0, 90], "dwell_s": 300}}
ECC = {"w0_rad_s": W0, "eccentricity": 0.01, "argument_of_perigee_deg": 30.0, "mean_anomaly_at_t0_deg": 45.0}


@pytest.mark.parametrize("e", [0.001, 0.01, 0.1])
def test_kepler_rate_is_the_derivative_of_the_true_anomaly(e):
    orb = Orbit(W0, e, 0.3, 1.2)
    t = np.linspace(0.0, 2.5 * 2 * math.pi / W0, 57)
    h = 1.0
    numeric = (orb.true_anomaly_rad(t + h) - orb.true_anomaly_rad(t - h)) / (2 * h)
    assert orb.rate_rad_s(t) == pytest.approx(numeric, rel=1e-7)
    period = 2 * math.pi / W0
    assert orb.true_anomaly_rad(t + period) - orb.true_anomaly_rad(t) == pytest.approx(2 * math.pi, abs=1e-9)
    # first order in e: n (1 + 2 e cos M) (module docstring)
    first = W0 * (1 + 2 * e * np.cos(orb.mean_anomaly_rad(t)))
    assert np.max(np.abs(orb.rate_rad_s(t) - first)) <= 5 * e * e * W0
    # Kepler's equation holds
    big_e = orb.eccentric_anomaly_rad(t)
    assert np.remainder(big_e - e * np.sin(big_e), 2 * math.pi) == pytest.approx(
        np.remainder(orb.mean_anomaly_rad(t), 2 * math.pi), abs=1e-12)


def test_a_circular_orbit_has_no_offsets_and_flies_as_before():
    orb = Orbit(W0)
    assert OrbitRates(orb, "navigation").offsets_rad_s(np.arange(5.0)).tolist() == [[0.0] * 6] * 5
    st = study_from_dict({**LOOP, "orbit": {"w0_rad_s": W0}})
    assert st.loop.orbit_rates is None and st.loop.orbit.circular


def test_a_tle_gives_its_two_body_elements():
    orb = orbit_from_tle(*ISS)
    assert orb.eccentricity == pytest.approx(0.0007417)
    assert orb.mean_motion_rad_s == pytest.approx(15.50103472 * 2 * math.pi / 86400, rel=1e-9)
    assert math.degrees(orb.argument_of_perigee_rad) == pytest.approx(17.6667)
    assert math.degrees(orb.mean_anomaly_at_t0_rad) == pytest.approx(85.6398)
    assert "25544" in orb.source and "2019-12-09T16:38:29Z" in orb.source
    assert 400 < orb.perigee_altitude_km < 430
    st = study_from_dict({**LOOP, "orbit": {"tle": list(ISS)}})
    assert st.loop.orbit == orb and st.loop.w0_rad_s == orb.mean_motion_rad_s


@pytest.mark.parametrize("orbit, gc, path", [
    ({"tle": [ISS[0], ISS[1][:-1] + "0"]}, {}, "orbit.tle"),  # checksum
    ({"tle": [ISS[0], ISS[1][:20] + "x" + ISS[1][21:]]}, {}, "orbit.tle"),
    ({"tle": [ISS[0]]}, {}, "orbit.tle"),
    ({"tle": list(ISS), "altitude_km": 400}, {}, "orbit.altitude_km"),
    ({"altitude_km": 300, "eccentricity": 0.1}, {}, "orbit.eccentricity"),  # perigee below the Earth
    ({"altitude_km": 500, "eccentricity": 0.6}, {}, "orbit.eccentricity"),
    ({"altitude_km": 500, "argument_of_perigee_deg": 10}, {}, "orbit.argument_of_perigee"),
    ({"altitude_km": 500, "eccentricity": 0.001},
     {"onboard_orbital_rate_mode": "navigation", "onboard_orbital_rate_rad_s": W0}, "gyrocompass.onboard_orbital_rate"),
    ({"altitude_km": 500}, {"onboard_orbital_rate_mode": "kalman"}, "gyrocompass.onboard_orbital_rate_mode"),
    # a rate whose square underflows (found by the property test: a ZeroDivisionError traceback)
    ({"w0_rad_s": 1.4603839585973035e-201}, {}, "orbit.w0_rad_s"),
])
def test_bad_orbits_are_refused_naming_the_field(orbit, gc, path):
    with pytest.raises(ConfigError, match=path.replace(".", r"\.")):
        study_from_dict({"orbit": orbit, "gyrocompass": {**LOOP["gyrocompass"], **gc}})


@pytest.mark.parametrize("navigation", [False, True])
def test_the_compiled_rk4_flies_the_true_anomaly_rate(navigation):
    """RK4 with the time-varying rates at its nodes against scipy's DOP853 on the same ODE (e = 0.05)."""
    st = study_from_dict({**LOOP, "orbit": {**ECC, "eccentricity": 0.05},
                          "gyrocompass": {**LOOP["gyrocompass"],
                                          "onboard_orbital_rate_mode": "navigation" if navigation else "constant"},
                          "errors": {"ehs": {"bias_roll_deg": 0.1}, "gyro": {"drift_z_deg_h": 0.5}}})
    prog = YawProgram.build([Stop(0.0, 400.0), Stop(math.pi / 2, 400.0)], math.radians(1.0), 0.5)
    prog = prog.on_orbit(st.loop.orbit_rates, 1234.0)
    u = prog.step_inputs()
    w = u[:, 6:].reshape(-1, 3, 6)  # three RK4 nodes x (true xyz, on-board xyz) offsets
    assert np.abs(w[..., 2]).max() > 1e-5 and not w[..., [0, 1, 3, 4]].any()
    assert np.array_equal(w[..., 5], w[..., 2]) == navigation and (navigation or not w[..., 5].any())
    model = build_model("ideal")
    p = np.array(st.params())
    x0 = initial_state(model, 0.0)
    ref = solve_ivp_segments(model, prog, p, x0)[-1]
    res = Simulator("ideal", "compiled").run(prog, p, x0)
    assert res.x_final == pytest.approx(ref, abs=1e-10)
    circular = Simulator("ideal", "compiled").run(prog.on_orbit(None), p, x0)
    assert np.abs(circular.x_final - res.x_final).max() > 1e-4  # the orbit matters at e = 0.05


def _base():
    base = {**copy.deepcopy(LOOP), "seed": 3,
            "noise": {"ehs_sample_period_s": 1.0, "ehs_white_deg": 0.02, "ehs_markov_deg": 0.01,
                      "ehs_markov_time_s": 300.0, "gyro_arw_deg_sqrt_h": 0.002},
            "errors": {"ehs": {"bias_roll_deg": 0.08, "bias_pitch_deg": -0.06},
                       "gyro": {"drift_x_deg_h": 0.03, "drift_y_deg_h": -0.04, "drift_z_deg_h": 0.05}},
            "maneuver": {"stops_deg": [0, 90, 180, 270], "dwell_s": 757.5, "slew_rate_deg_s": 1.0},
            "calibration": {"method": "lsq", "passes": 1, "window_s": 300.0, "verify_s": 600.0}}
    return base


def test_the_signals_move_with_a_constant_onboard_rate_not_with_navigation():
    """Noise-free, e = 0.001: a constant on-board w0 moves the correction signals by about 15 arcsec (an
    independent simulator: 15"); the navigation rate by about 0.1" (0.07")."""
    base = _base()
    base.pop("noise")
    circ = simulate_telemetry(study_from_dict({**base, "orbit": {"w0_rad_s": W0}}))[0]
    moved = {}
    for mode in ("constant", "navigation"):
        st = study_from_dict({**base, "orbit": {**ECC, "eccentricity": 0.001},
                              "gyrocompass": {**base["gyrocompass"], "onboard_orbital_rate_mode": mode}})
        t = simulate_telemetry(st)[0]
        moved[mode] = max(np.abs(t.eps_rad - circ.eps_rad).max(), np.abs(t.mu_rad - circ.mu_rad).max()) / ARCSEC
    assert 10 < moved["constant"] < 20
    assert moved["navigation"] < 0.3


@pytest.mark.parametrize("mode", ["constant", "navigation"])
def test_the_estimator_is_honest_on_an_eccentric_orbit(mode):
    st = study_from_dict({**_base(), "orbit": ECC,
                          "gyrocompass": {**LOOP["gyrocompass"], "onboard_orbital_rate_mode": mode}})
    truth = true_corrections(st.errors)
    for tel in simulate_telemetry(st, n_draws=2, seed=11):
        r = estimate(tel, st, "lsq")
        assert r.success and r["orbit"]["eccentricity"] == 0.01
        z = [(r["corrections"][k] - truth[k]) / r["sigma"][k] for k in COMBO_KEYS]
        assert max(map(abs, z)) < 4, z


def test_a_circular_config_on_eccentric_telemetry_exits_4_and_writes_nothing(tmp_path, capsys):
    ecc = {**_base(), "name": "ecc", "orbit": ECC}
    (tmp_path / "ecc.yaml").write_text(yaml.safe_dump(ecc))
    (tmp_path / "circ.yaml").write_text(yaml.safe_dump({**ecc, "orbit": {"w0_rad_s": W0}}))
    assert main(["run", str(tmp_path / "ecc.yaml"), "--out", str(tmp_path / "run")]) == 0
    res = json.loads((tmp_path / "run" / "results.json").read_text())
    assert res["orbit"]["eccentricity"] == 0.01 and "e = 0.01" in res["orbit"]["description"]
    assert "e = 0.01" in (tmp_path / "run" / "report.html").read_text()
    tel = str(tmp_path / "run" / "telemetry_pass1.csv")
    capsys.readouterr()
    assert main(["estimate", tel, "--config", str(tmp_path / "ecc.yaml"), "--json", str(tmp_path / "ok.json")]) == 0
    assert json.loads((tmp_path / "ok.json").read_text())["status"] == "ok"
    capsys.readouterr()
    assert main(["estimate", tel, "--config", str(tmp_path / "circ.yaml"), "--json", str(tmp_path / "bad.json")]) == 4
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("calibopt: error:") and "orbit" in err
    assert not (tmp_path / "bad.json").exists()
