"""The real Earth in the product: J2 orbits, SGP4 (TLE, OMM), ephemerides (CSV, CCSDS OEM), what the flight
software knows of the orbit (constant / navigation / navigation_vector) and how it keeps its frame (small_angle /
rotation), checked against an independent simulator (tests/independent_sim.py) and against the libraries."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

import calibopt as co
from calibopt import ConfigError, study_from_dict
from calibopt.calibration import true_corrections
from calibopt.model import ephemeris, j2
from calibopt.model.names import COMBO_KEYS
from calibopt.model.orbit import orbit_from_tle
from calibopt.telemetry import Telemetry
from calibopt.units import ARCSEC, DEG, DEG_PER_H, MU_EARTH_KM3_S2, R_EARTH_KM

sys.path.insert(0, str(Path(__file__).parent))
import independent_sim as ind  # noqa: E402

A_500 = R_EARTH_KM + 500.0
N_500 = math.sqrt(MU_EARTH_KM3_S2 / A_500**3)
GAINS = {"k1": 0.03, "k2": 0.2, "k3": 0.03}
SO = {"mode": "second_order", "natural_frequency_rad_s": 0.2, "damping": 0.7}
ORBIT = {"altitude_km": 500, "inclination_deg": 51.6, "raan_rad": 0.3, "argument_of_latitude_at_t0_rad": 0.7}
#: ISS, 2019-12-09 (CelesTrak)
ISS = ("1 25544U 98067A   19343.69339541  .00001764  00000-0  38792-4 0  9991",
       "2 25544  51.6439 211.2001 0007417  17.6667  85.6398 15.50103472202482")
ERRORS = {"ehs": {"bias_roll_deg": 0.1, "bias_pitch_deg": -0.05},
          "gyro": {"misalignment_x_arcsec": 30, "misalignment_y_arcsec": -20, "misalignment_z_arcsec": 10,
                   "drift_x_deg_h": 0.05, "drift_y_deg_h": -0.03, "drift_z_deg_h": 0.02}}
IND_ERRORS = {"ehs_bias": np.array([[0.1, -0.05]]) * DEG, "misalignment": np.array([[30, -20, 10]]) * ARCSEC,
              "drift": np.array([[0.05, -0.03, 0.02]]) * DEG_PER_H}


def _config(orbit=None, rate="constant", kinematics="small_angle", loop="ideal", dwell=300.0, **extra):
    gc = {"gains": GAINS, "onboard_orbital_rate_mode": rate, "onboard_kinematics": kinematics}
    if loop != "ideal":
        gc["stabilisation"] = SO
    return {"orbit": dict(ORBIT if orbit is None else orbit), "gyrocompass": gc, "errors": ERRORS,
            "maneuver": {"stops_deg": [0, 90, 180, 270], "dwell_s": dwell, "slew_rate_deg_s": 1.0},
            "simulation": {"dt_s": 0.2, "telemetry_every": 5}, **extra}


def test_the_j2_path_reads_the_propagated_orbit_between_its_knots():
    r0, v0 = j2.state_from_elements(A_500, 0.001, 51.6 * DEG, 0.3, 0.5, 0.2)
    path = ephemeris.J2Path(r0, v0)
    t = np.arange(0.0, 7000.0, 7.3)
    ref = j2.propagate(r0, v0, t, max_step_s=1.0)
    r, v, a = path.state_km(t)
    assert np.abs(r - ref.r_km).max() < 5e-5  # 5 cm after two hours (RK4 at 10 s against 1 s)
    assert np.abs(v - ref.v_km_s).max() < 5e-8
    np.testing.assert_allclose(j2.frame_rate_rad_s(r, v, a), ref.frame_rate_rad_s(), atol=1e-12)
    back = path.state_km(np.array([-500.0, 0.0]))[0]  # before t = 0 as well
    assert np.array_equal(back[1], r0) and np.linalg.norm(back[0]) == pytest.approx(A_500, rel=2e-3)


def test_the_orbit_section_defaults_to_the_paper_and_says_j2_when_inclined():
    paper = study_from_dict(_config({"altitude_km": 500}))
    assert paper.loop.orbit.keplerian and paper.loop.orbit_rates is None
    rec = paper.loop.orbit_record((0.0, 6000.0))
    assert rec["gravity"] == "point_mass" and rec["max_out_of_plane_rate_deg_h"] == 0.0
    assert rec["description"].startswith("point mass")
    real = study_from_dict(_config())
    rec = real.loop.orbit_record((0.0, 6000.0))
    assert rec["gravity"] == "j2" and rec["inclination_deg"] == pytest.approx(51.6)
    assert rec["onboard_orbital_rate_mode"] == "constant" and rec["onboard_kinematics"] == "small_angle"
    # 3 J2 n (R/r)^2 sin i cos i over a whole orbit: 0.311 deg/h at 500 km, 51.6 deg
    assert rec["max_out_of_plane_rate_deg_h"] == pytest.approx(0.311, abs=0.002)
    assert "J2" in rec["description"] and "51.6 deg" in rec["description"]


def test_a_point_mass_circular_orbit_is_flown_bit_for_bit_as_the_paper_s():
    """The orbital-frame inputs of the paper's orbit are zero, and declaring it in full changes nothing."""
    a = co.simulate_telemetry(study_from_dict(_config({"altitude_km": 500})))[0]
    b = co.simulate_telemetry(study_from_dict(_config({"altitude_km": 500, "inclination_deg": 51.6,
                                                       "gravity": "point_mass"})))[0]
    assert np.array_equal(a.eps_rad, b.eps_rad) and np.array_equal(a.mu_rad, b.mu_rad)
    c = co.simulate_telemetry(study_from_dict(_config()))[0]
    assert np.abs(c.eps_rad - a.eps_rad).max() > 1 * ARCSEC  # J2 moves the signals


def _fly_independent(rate, kinematics, loop, noise=False, n=1, seed=5, dwell=250.0, dt_s=0.2):
    errs = IND_ERRORS if n == 1 else {k: np.repeat(v, n, axis=0) for k, v in IND_ERRORS.items()}
    sc = ind.Spacecraft(n=n, mean_motion_rad_s=N_500, loop=loop, inclination_rad=51.6 * DEG, raan_rad=0.3, j2=True,
                        onboard_rate=rate, kinematics=kinematics, mean_anomaly_rad=0.7,
                        extra={"start_at_rest": True}, seed=seed,
                        ehs_white_rad=0.02 * DEG if noise else 0.0, arw_rad_sqrt_s=0.002 * DEG / 60 if noise else 0.0,
                        **errs)
    return ind.fly(sc, [0, math.pi / 2, math.pi, 1.5 * math.pi], [dwell] * 4, DEG, dt_s=dt_s, exact_slews=True)


@pytest.mark.parametrize("rate, kinematics, loop", [
    ("constant", "small_angle", "ideal"),
    pytest.param("navigation_vector", "small_angle", "ideal", marks=pytest.mark.slow),
    pytest.param("constant", "small_angle", "second_order", marks=pytest.mark.slow),
    ("navigation", "rotation", "second_order")])
def test_an_independent_j2_flight_is_reproduced_within_0_05_arcsec(rate, kinematics, loop):
    """J2 integrated in inertial axes, the orbital frame from r and v at every instant, the flight software's frame
    as a DCM: calibopt's simulator reproduces the correction signals noise-free to 0.05"."""
    t, psi, eps, mu, _ = _fly_independent(rate, kinematics, loop, dt_s=0.5)
    cfg = _config(rate=rate, kinematics=kinematics, loop=loop, dwell=250.0)
    cfg["simulation"] = {"dt_s": 0.5, "telemetry_every": 2}
    tel = co.simulate_telemetry(study_from_dict(cfg))[0]
    m = min(t.size, tel.t_s.size)
    assert np.allclose(tel.psi_p_rad[:m], psi[:m])
    assert np.abs(tel.eps_rad[:m] - eps[0, :m]).max() < 0.05 * ARCSEC
    assert np.abs(tel.mu_rad[:m] - mu[0, :m]).max() < 0.05 * ARCSEC


def test_rotation_kinematics_differ_from_eq_9_after_the_slews():
    """wn 0.2 rad/s, zeta 0.7: the body lags a slew by degrees, and the flight software's rotation differs from
    eq. (9)'s small-angle vector by arcseconds in eps and mu after each slew (the issue measured up to 7")."""
    out = {k: co.simulate_telemetry(study_from_dict(_config(kinematics=k, loop="second_order")))[0]
           for k in ("small_angle", "rotation")}
    d = np.abs(out["rotation"].eps_rad - out["small_angle"].eps_rad) / ARCSEC
    assert 1.0 < d.max() < 20.0
    ideal = {k: co.simulate_telemetry(study_from_dict(_config(kinematics=k)))[0] for k in ("small_angle", "rotation")}
    assert np.array_equal(ideal["rotation"].eps_rad, ideal["small_angle"].eps_rad)  # no frame state: one model


def test_four_position_removes_the_orbit_s_own_signal():
    """Noise-free, calibopt's own J2 flight: eq. (14) less the orbit's signal gives what it gives on the paper's
    orbit (its own errors: transients), and says how much the orbit alone would have put into each combination."""
    cfg = _config(dwell=750.0)
    fp = co.estimate(co.simulate_telemetry(study_from_dict(cfg))[0], study_from_dict(cfg), "four-position")
    cfg_pm = _config({"altitude_km": 500}, dwell=750.0)
    ref = co.estimate(co.simulate_telemetry(study_from_dict(cfg_pm))[0], study_from_dict(cfg_pm), "four-position")
    unit = {k: ARCSEC if k.endswith("_rad") else DEG_PER_H for k in COMBO_KEYS}
    diff = {k: abs(fp["corrections"][k] - ref["corrections"][k]) / unit[k] for k in COMBO_KEYS}
    effect = {k: abs(v) / unit[k] for k, v in fp["orbit_signal"]["effect_on_corrections"].items()}
    assert max(diff[k] for k in ("ehs_roll_rad", "ehs_pitch_rad")) < 3.0, diff
    assert max(diff[k] for k in COMBO_KEYS if not k.endswith("_rad")) < 0.01, diff
    assert effect["gyro_drift_y_rad_s"] > 0.02  # the vertical rate, read as a yaw drift, is removed
    assert "less the orbit's own signal" in fp["message"]
    sa = co.estimate(co.simulate_telemetry(study_from_dict(cfg))[0], study_from_dict(cfg), "stop-average")
    assert sa["orbit_signal"]["removed"] and "less the orbit" in sa["message"]


def test_sgp4_frame_rates_match_finite_differences_of_the_library():
    """The orbital frame of the ISS TLE: the rates calibopt flies against central differences of the frame built
    from sgp4's own r, v (the vertical part from J2 gravity at the SGP4 position: J3, J4 and drag move it < 2 %)."""
    from sgp4.api import Satrec

    orb = orbit_from_tle(*ISS)
    assert orb.gravity_label == "sgp4" and "SGP4" in orb.describe()
    sat = Satrec.twoline2rv(*ISS)
    t = np.arange(0.0, 5600.0, 40.0)
    h = 1.0

    def frame(tt):
        jd = np.full(tt.size, sat.jdsatepoch)
        _, r, v = sat.sgp4_array(jd, sat.jdsatepochF + tt / 86400.0)
        return j2.orbital_frame(np.asarray(r), np.asarray(v))

    C, Cp, Cm = frame(t), frame(t + h), frame(t - h)
    W = -((Cp - Cm) / (2 * h)) @ np.transpose(C, (0, 2, 1))
    w_fd = np.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], axis=1)
    w = orb.frame_rate_rad_s(t)
    np.testing.assert_allclose(w[:, 2], w_fd[:, 2], rtol=1e-5)  # SGP4's v is its r's derivative to 3e-6
    peak = np.abs(w_fd[:, 1]).max()
    assert peak == pytest.approx(3 * j2.J2_EARTH * orb.mean_motion_rad_s * math.sin(2 * 51.6439 * DEG) / 2
                                 * (R_EARTH_KM / orb.semi_major_axis_km) ** 2, rel=0.05)
    assert np.abs(w[:, 1] - w_fd[:, 1]).max() < 0.02 * peak


def _omm_fields():
    return {"OBJECT_NAME": "ISS (ZARYA)", "OBJECT_ID": "1998-067A", "EPOCH": "2019-12-09T16:38:29.363424",
            "MEAN_MOTION": "15.50103472", "ECCENTRICITY": ".0007417", "INCLINATION": "51.6439",
            "RA_OF_ASC_NODE": "211.2001", "ARG_OF_PERICENTER": "17.6667", "MEAN_ANOMALY": "85.6398",
            "EPHEMERIS_TYPE": "0", "CLASSIFICATION_TYPE": "U", "NORAD_CAT_ID": "25544", "ELEMENT_SET_NO": "999",
            "REV_AT_EPOCH": "20248", "BSTAR": ".38792E-4", "MEAN_MOTION_DOT": ".00001764", "MEAN_MOTION_DDOT": "0"}


@pytest.mark.parametrize("fmt", ["json", "kvn", "xml", "csv"])
def test_an_omm_in_any_format_flies_like_its_tle(tmp_path, fmt):
    f = _omm_fields()
    p = tmp_path / f"iss.{fmt}"
    if fmt == "json":
        p.write_text(json.dumps([f]))
    elif fmt == "kvn":
        p.write_text("CCSDS_OMM_VERS = 2.0\n" + "".join(f"{k} = {v}\n" for k, v in f.items()))
    elif fmt == "csv":
        p.write_text(",".join(f) + "\n" + ",".join(f.values()) + "\n")
    else:
        meta = ("OBJECT_NAME", "OBJECT_ID")
        mean = ("EPOCH", "MEAN_MOTION", "ECCENTRICITY", "INCLINATION", "RA_OF_ASC_NODE", "ARG_OF_PERICENTER",
                "MEAN_ANOMALY")
        tle = [k for k in f if k not in meta + mean]
        tag = "".join
        p.write_text(
            "<ndm><omm><body><segment><metadata>" + tag(f"<{k}>{f[k]}</{k}>" for k in meta) + "</metadata><data>"
            "<meanElements>" + tag(f"<{k}>{f[k]}</{k}>" for k in mean) + "</meanElements><tleParameters>"
            + tag(f"<{k}>{f[k]}</{k}>" for k in tle) + "</tleParameters></data></segment></body></omm></ndm>")
    st = study_from_dict(_config({"omm": str(p)}))
    ref = study_from_dict(_config({"tle": list(ISS)}))
    t = np.array([0.0, 600.0, 3000.0])
    np.testing.assert_allclose(st.loop.orbit.frame_rate_rad_s(t), ref.loop.orbit.frame_rate_rad_s(t), rtol=1e-6,
                               atol=1e-12)
    assert st.loop.orbit.source.startswith("OMM 25544")


def _ephemeris_csv(path: Path, t_s, every=30.0):
    r0, v0 = j2.state_from_elements(A_500, 0.0, 51.6 * DEG, 0.3, 0.0, 0.7)
    tr = j2.propagate(r0, v0, np.arange(t_s[0], t_s[1] + 1e-9, every), max_step_s=5.0)
    rows = np.column_stack([tr.t_s, tr.r_km * 1e3, tr.v_km_s * 1e3])
    np.savetxt(path, rows, delimiter=",", header=",".join(ephemeris.EPHEMERIS_COLUMNS), comments="")
    return tr


def test_an_ephemeris_csv_and_an_oem_give_the_j2_orbit_they_sample(tmp_path):
    tr = _ephemeris_csv(tmp_path / "eph.csv", (0.0, 4000.0))
    st = study_from_dict(_config({"ephemeris": "eph.csv"}), base_dir=tmp_path)  # relative to the study file
    ref = study_from_dict(_config())
    t = np.arange(5.0, 3990.0, 13.7)
    np.testing.assert_allclose(st.loop.orbit.frame_rate_rad_s(t), ref.loop.orbit.frame_rate_rad_s(t), atol=2e-11)
    assert st.loop.orbit.inclination_rad == pytest.approx(51.6 * DEG, abs=1e-3)
    assert st.loop.orbit.mean_motion_rad_s == pytest.approx(N_500, rel=2e-3)
    # the same samples as a CCSDS OEM (KVN), read by the oem library, t = 0 at the first epoch
    lines = ["CCSDS_OEM_VERS = 2.0", "CREATION_DATE = 2026-12-18T00:00:00", "ORIGINATOR = calibopt-test", "",
             "META_START", "OBJECT_NAME = TEST", "OBJECT_ID = 2026-001A", "CENTER_NAME = EARTH",
             "REF_FRAME = EME2000", "TIME_SYSTEM = UTC", "START_TIME = 2026-12-18T00:00:00.000",
             "STOP_TIME = 2026-12-18T01:06:30.000", "META_STOP", ""]
    for tk, r, v in zip(tr.t_s, tr.r_km, tr.v_km_s):
        stamp = (np.datetime64("2026-12-18T00:00:00") + np.timedelta64(int(round(tk * 1000)), "ms"))
        lines.append(f"{str(stamp)} " + " ".join(f"{x:.9f}" for x in (*r, *v)))
    oem_path = tmp_path / "eph.oem"
    oem_path.write_text("\n".join(lines) + "\n")
    so = study_from_dict(_config({"ephemeris": str(oem_path)}))
    np.testing.assert_allclose(so.loop.orbit.frame_rate_rad_s(t), ref.loop.orbit.frame_rate_rad_s(t), atol=2e-11)
    assert so.loop.orbit.gravity_label == "ephemeris" and so.loop.orbit.field == "orbit.ephemeris"


def test_an_ephemeris_ending_at_the_last_sample_is_enough(tmp_path):
    """It was a ValueError from deep inside: the step after the last sample asked for the orbit beyond it."""
    tel = co.simulate_telemetry(study_from_dict(_config()))[0]
    _ephemeris_csv(tmp_path / "exact.csv", (0.0, float(tel.t_s[-1])), every=1.0)
    r = co.estimate(tel, study_from_dict(_config({"ephemeris": str(tmp_path / "exact.csv")})), "lsq")
    ref = co.estimate(tel, study_from_dict(_config()), "lsq")
    unit = {k: ARCSEC if k.endswith("_rad") else DEG_PER_H for k in COMBO_KEYS}
    diff = {k: abs(r["corrections"][k] - ref["corrections"][k]) / unit[k] for k in COMBO_KEYS}
    assert r.success and max(diff.values()) < 1e-3, diff  # 0.001" and 0.001 deg/h: the same orbit (1e-5 measured)


def test_an_ephemeris_that_does_not_cover_the_record_is_a_one_line_error(tmp_path):
    _ephemeris_csv(tmp_path / "short.csv", (0.0, 600.0))
    st = study_from_dict(_config({"ephemeris": str(tmp_path / "short.csv")}))
    with pytest.raises(ConfigError, match=r"orbit\.ephemeris.*covers t = 0 to 600 s"):
        co.simulate_telemetry(st)
    tel = co.simulate_telemetry(study_from_dict(_config()))[0]
    with pytest.raises(ConfigError, match=r"orbit\.ephemeris"):
        co.estimate(tel, st, "lsq")


@pytest.mark.parametrize("orbit, gc, field", [
    ({"altitude_km": 500, "inclination_deg": 200}, {}, "orbit.inclination"),
    ({"altitude_km": 500, "inclination_deg": -1}, {}, "orbit.inclination"),
    ({"altitude_km": 500, "raan_deg": 10}, {}, "orbit.raan"),
    ({"altitude_km": 500, "gravity": "j2"}, {}, "orbit.gravity"),
    ({"altitude_km": 500, "gravity": "J2"}, {}, "orbit.gravity"),
    ({"altitude_km": 500, "inclination_deg": 51.6, "eccentricity": 0.01, "argument_of_latitude_at_t0_deg": 5},
     {}, "orbit.argument_of_latitude_at_t0"),
    ({"tle": list(ISS), "omm": "x.json"}, {}, "orbit.omm"),
    ({"tle": list(ISS), "inclination_deg": 51.6}, {}, "orbit.inclination"),
    ({"omm": "missing.json"}, {}, "orbit.omm"),
    ({"ephemeris": "missing.csv"}, {}, "orbit.ephemeris"),
    ({"tle": list(ISS), "t0_utc": "yesterday"}, {}, "orbit.t0_utc"),
    (None, {"onboard_kinematics": "rotate"}, "gyrocompass.onboard_kinematics"),
    (None, {"onboard_orbital_rate_mode": "navigation_vectors"}, "gyrocompass.onboard_orbital_rate_mode"),
    (None, {"onboard_orbital_rate_mode": "navigation_vector", "onboard_orbital_rate_rad_s": 1e-3},
     "gyrocompass.onboard_orbital_rate"),
])
def test_bad_real_earth_input_is_one_line_naming_the_field(orbit, gc, field):
    cfg = _config(orbit)
    cfg["gyrocompass"].update(gc)
    with pytest.raises(ConfigError) as exc:
        study_from_dict(cfg)
    assert str(exc.value).startswith(field) and "\n" not in str(exc.value)


@pytest.mark.parametrize("content, says", [
    ("t_s,x_m,y_m\n0,1,2\n", "has no column z_m"),
    ("t_s,x_m,y_m,z_m,vx_m_s,vy_m_s,vz_m_s\n0,7e6,0,0,0,7600,0\n0,7e6,0,0,0,7600,0\n", "not increasing"),
    ("t_s,x_m,y_m,z_m,vx_m_s,vy_m_s,vz_m_s\n0,7000,0,0,0,7.6,0\n10,7000,76,0,0,7.6,0\n", "in metres"),
    ("t_s,x_m,y_m,z_m,vx_m_s,vy_m_s,vz_m_s\n0,7e6,0,0,0,7600,0\n10,x,0,0,0,7600,0\n", "not a number"),
])
def test_bad_ephemeris_files_are_refused(tmp_path, content, says):
    (tmp_path / "e.csv").write_text(content)
    with pytest.raises(ConfigError, match=says) as exc:
        study_from_dict(_config({"ephemeris": str(tmp_path / "e.csv")}))
    assert str(exc.value).startswith("orbit.ephemeris")


def test_an_omm_that_does_not_parse_is_refused(tmp_path):
    (tmp_path / "bad.json").write_text('{"EPOCH": "2019-12-09T16:38:29"}')
    with pytest.raises(ConfigError, match=r"orbit\.omm.*no MEAN_MOTION"):
        study_from_dict(_config({"omm": str(tmp_path / "bad.json")}))
    (tmp_path / "bad.xml").write_text("<ndm><omm>")
    with pytest.raises(ConfigError, match=r"orbit\.omm"):
        study_from_dict(_config({"omm": str(tmp_path / "bad.xml")}))


def _honesty(rate, kinematics, loop, n=20, seed=7):
    rng = np.random.default_rng(seed)
    errs = {"ehs_bias": rng.normal(0, 0.1 * DEG, (n, 2)), "misalignment": rng.normal(0, 30 * ARCSEC, (n, 3)),
            "drift": rng.normal(0, 0.05 * DEG_PER_H, (n, 3))}
    sc = ind.Spacecraft(n=n, mean_motion_rad_s=N_500, loop=loop, inclination_rad=51.6 * DEG, raan_rad=0.3, j2=True,
                        onboard_rate=rate, kinematics=kinematics, mean_anomaly_rad=0.7, seed=seed + 1,
                        ehs_white_rad=0.02 * DEG, arw_rad_sqrt_s=0.002 * DEG / 60, **errs)
    t, psi, eps, mu, lam = ind.fly(sc, [0, math.pi / 2, math.pi, 1.5 * math.pi], [750.0] * 4, DEG, exact_slews=True)
    cfg = _config(rate=rate, kinematics=kinematics, loop=loop,
                  noise={"ehs_sample_period_s": 1.0, "ehs_white_deg": 0.02, "gyro_arw_deg_sqrt_h": 0.002})
    st = study_from_dict(cfg, need_maneuver=False)
    z = []
    for i in range(n):
        truth = true_corrections({
            "ehs_mount_x_rad": 0.0, "ehs_mount_z_rad": 0.0, "ehs_bias_roll_rad": errs["ehs_bias"][i, 0],
            "ehs_bias_pitch_rad": errs["ehs_bias"][i, 1],
            **{f"gyro_misalignment_{a}_rad": errs["misalignment"][i, j] for j, a in enumerate("xyz")},
            **{f"gyro_drift_{a}_rad_s": errs["drift"][i, j] for j, a in enumerate("xyz")}})
        r = co.estimate(Telemetry(t, psi, eps[i], mu[i], lam[i], 0, True), st, "lsq")
        assert r["status"] == "ok", r["message"]
        z.append([(r["corrections"][k] - truth[k]) / r["sigma"][k] for k in COMBO_KEYS])
    return np.array(z)


@pytest.mark.slow
@pytest.mark.parametrize("rate, kinematics, loop", [
    ("constant", "small_angle", "ideal"), ("navigation", "small_angle", "ideal"),
    ("navigation_vector", "small_angle", "ideal"), ("constant", "rotation", "second_order"),
    ("navigation_vector", "rotation", "second_order")])
def test_the_estimator_is_honest_on_an_independent_j2_orbit(rate, kinematics, loop):
    """20 spacecraft with realistic_leo's priors flown by the independent simulator on a J2 orbit: RMS z of every
    combination in [0.6, 1.45] (20 draws: 1 +- 0.16 each) and every bias within 3 standard errors."""
    z = _honesty(rate, kinematics, loop)
    rms = np.sqrt((z**2).mean(0))
    bias_se = z.mean(0) / (z.std(0, ddof=1) / math.sqrt(len(z)))
    assert np.all((rms > 0.6) & (rms < 1.45)), rms
    assert np.all(np.abs(bias_se) < 3.0), bias_se


def test_a_run_on_a_j2_orbit_says_what_the_orbit_alone_holds(tmp_path, capsys):
    """A constant on-board rate cannot know J2's turning about the vertical: the loop holds a yaw error no
    correction removes (up to r a_h / h / w0 over the orbit); with navigation_vector the flight software knows it."""
    from calibopt.cli import main

    cfg = _config(dwell=400.0)
    cfg["calibration"] = {"passes": 1, "verify_s": 600.0}
    held = {}
    for mode in ("constant", "navigation_vector"):
        cfg["gyrocompass"]["onboard_orbital_rate_mode"] = mode
        (tmp_path / f"{mode}.yaml").write_text(json.dumps(cfg))
        assert main(["run", str(tmp_path / f"{mode}.yaml"), "--out", str(tmp_path / mode)]) == 0
        res = json.loads((tmp_path / mode / "results.json").read_text())
        held[mode] = res["orbit_attitude_error_rad"]
        assert res["orbit"]["max_out_of_plane_rate_deg_h"] > 0.05
    assert capsys.readouterr().out.count("the orbit alone holds") == 1
    assert abs(held["constant"]["yaw"]) > 5 * ARCSEC  # 0.1-0.3 deg/h read as yaw drift: arcminutes of yaw
    assert max(map(abs, held["navigation_vector"].values())) < 0.01 * ARCSEC


def test_the_frame_rates_of_a_dense_request_are_the_exact_ones():
    """Many times at once are read from a cubic spline through exact rates every 10 s (OrbitRates._frame_rate):
    against the exact rates one at a time, to 1e-13 rad/s (5e-15 measured; the vertical part is 1.5e-6 rad/s)."""
    rates = study_from_dict(_config()).loop.orbit_rates
    t = np.linspace(3.3, 7990.1, 40001)
    dense = rates.offsets_rad_s(t)[::997]
    exact = np.array([rates.offsets_rad_s(np.array([x]))[0] for x in t[::997]])
    assert np.abs(dense - exact).max() < 1e-13 and np.abs(exact[:, 1]).max() > 1e-7
