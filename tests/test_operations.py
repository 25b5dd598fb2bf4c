"""From the design to the operations desk: the command table (entry and exit slews in the budget, UTC, quaternions,
rounding with the prediction recomputed) and the CCSDS AEM, read back by a reader calibopt did not write
(``ccsds-ndm``)."""

from __future__ import annotations

import json
import math
from datetime import datetime, timedelta, timezone

import casadi as ca
import numpy as np
import pandas as pd
import pytest
import yaml

from calibopt.cli import main
from calibopt.config import study_from_dict
from calibopt.design.export import design_from_mapping
from calibopt.model import frames
from calibopt.ops import attitude as att
from calibopt.ops import commands as oc
from calibopt.ops.maneuver import export_design

STUDY = {
    "name": "ops", "seed": 3,
    "orbit": {"altitude_km": 550.0, "inclination_deg": 97.6, "raan_deg": 30.0, "gravity": "point_mass",
              "t0_utc": "2026-12-18T10:00:00Z"},
    "gyrocompass": {"gains": {"k1": 0.03, "k2": 0.2, "k3": 0.03}},
    "noise": {"ehs_sample_period_s": 1.0, "ehs_white_deg": 0.02},
    "maneuver": {"slew_rate_deg_s": 0.5, "start_yaw_deg": 0.0, "end_yaw_deg": 10.0},
    "simulation": {"dt_s": 0.25},
}
#: the issue's realistic_leo design: fractional slews, the last stop back at the first attitude (+360 deg)
DESIGN = {"stops": [{"yaw_deg": -115.7, "dwell_s": 698.0}, {"yaw_deg": 32.6, "dwell_s": 980.0},
                    {"yaw_deg": 124.3, "dwell_s": 1201.0}, {"yaw_deg": 244.3, "dwell_s": 60.0}],
          "gains": {"k1": 0.03, "k2": 0.2, "k3": 0.03}, "slew_rate_deg_s": 0.5, "total_time_s": 4000.0,
          "start_yaw_deg": 0.0, "end_yaw_deg": 10.0, "dt_s": 0.25, "ehs_sample_period_s": 1.0}


def test_numpy_quaternions_agree_with_the_casadi_frames():
    rng = np.random.default_rng(7)
    q = rng.normal(size=(50, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    f = ca.Function("f", [s := ca.SX.sym("q", 4)], [frames.dcm_from_quat(s)])
    for qi in q:  # frames.dcm_from_quat is scalar first
        np.testing.assert_allclose(att.dcm_from_quat(qi)[0], np.array(f(np.r_[qi[3], qi[:3]])), atol=1e-14)
    back = att.quat_from_dcm(att.dcm_from_quat(q))
    np.testing.assert_allclose(back, np.where(q[:, 3:] < 0, -q, q), atol=1e-13)
    y = ca.Function("y", [a := ca.SX.sym("a")], [frames.rot_y(a)])
    for psi in np.linspace(-3.1, 3.1, 9):
        np.testing.assert_allclose(att.dcm_yaw(psi)[0], np.array(y(psi)), atol=1e-15)
        np.testing.assert_allclose(att.quat_from_dcm(att.dcm_yaw(psi))[0],
                                   np.sign(math.cos(psi / 2)) * np.array([0, math.sin(psi / 2), 0, math.cos(psi / 2)]),
                                   atol=1e-15)


def test_inertial_attitude_points_the_body_axes_where_the_paper_says():
    """Y body = up (r / |r|) at every yaw; X body = cos(psi) T + sin(psi) N (the passive R_y(psi) of the orbital
    frame X0 = T, Y0 = R, Z0 = -N)."""
    st = study_from_dict(STUDY, need_maneuver=False)
    orbit = st.loop.orbit
    t = np.array([-50.0, 0.0, 1234.5, 3000.0])
    psi = np.radians([0.0, 30.0, -120.0, 181.0])
    r, v = orbit.inertial_state_km(t)
    _, _, q_in = att.body_quaternions(psi, r, v)
    C = att.dcm_from_quat(q_in)  # rows: the body axes in inertial components
    R = r / np.linalg.norm(r, axis=1, keepdims=True)
    N = np.cross(r, v)
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    T = np.cross(N, R)
    np.testing.assert_allclose(C[:, 1], R, atol=1e-12)
    np.testing.assert_allclose(C[:, 0], np.cos(psi)[:, None] * T + np.sin(psi)[:, None] * N, atol=1e-12)
    assert orbit.inertial_frame == "EME2000" and orbit.epoch_utc == datetime(2026, 12, 18, 10, tzinfo=timezone.utc)


def _export(**kw):
    st = study_from_dict(STUDY, need_maneuver=False)
    return export_design(design_from_mapping(DESIGN, "design.json"), st, "study.yaml", **kw)


def test_command_table_holds_the_whole_window_with_utc_and_quaternions():
    out = _export(start_utc="2026-12-18T09:58:00Z")
    tab = out.table
    assert list(tab.columns[:11]) == [*oc.BASE_COLUMNS, *oc.UTC_COLUMNS]
    # the entry slew from start_yaw 0 (115.7 deg at 0.5 deg/s) and the exit slew to end_yaw 10 deg
    first, last = tab.iloc[0], tab.iloc[-1]
    assert first["kind"] == "slew" and first["yaw_start_deg"] == 0.0 and first["yaw_end_deg"] == pytest.approx(-115.7)
    assert first["t_end_s"] - first["t_start_s"] == pytest.approx(115.7 / 0.5) and first["t_end_s"] == 0.0
    assert last["kind"] == "slew" and last["yaw_end_deg"] == pytest.approx(10.0)
    assert last["t_end_s"] - last["t_start_s"] == pytest.approx((360 - 244.3 + 10) / 0.5)
    # contiguous rows, every slew at the rate limit, yaws in [-180, 180)
    np.testing.assert_allclose(tab["t_start_s"].to_numpy()[1:], tab["t_end_s"].to_numpy()[:-1])
    slews = tab[tab["kind"] == "slew"]
    np.testing.assert_allclose(np.abs(slews["rate_deg_s"]), 0.5, rtol=1e-12)
    assert tab[["yaw_start_deg", "yaw_end_deg"]].to_numpy().min() >= -180
    assert tab[["yaw_start_deg", "yaw_end_deg"]].to_numpy().max() < 180
    # UTC: the first command at --start-utc, every row on the record's clock from there
    t0 = datetime(2026, 12, 18, 9, 58, tzinfo=timezone.utc)
    assert first["t_start_utc"] == "2026-12-18T09:58:00.000Z"
    for _, row in tab.iterrows():
        at = datetime.fromisoformat(row["t_end_utc"].replace("Z", "+00:00"))
        assert abs((at - t0).total_seconds() - (row["t_end_s"] - first["t_start_s"])) < 1e-3
    # the commanded attitude at each row's end, w.r.t. the orbital frame and the orbit's inertial frame
    for _, row in tab.iterrows():
        psi = math.radians(row["yaw_end_deg"])
        q = row[list(oc.ORBITAL_Q_COLUMNS)].to_numpy(float)
        np.testing.assert_allclose(q, np.sign(math.cos(psi / 2)) * np.array([0, math.sin(psi / 2), 0,
                                                                             math.cos(psi / 2)]), atol=1e-12)
    assert set(tab["inertial_frame"]) == {"EME2000"}
    np.testing.assert_allclose(np.linalg.norm(tab[list(oc.INERTIAL_Q_COLUMNS[:4])].to_numpy(float), axis=1), 1.0)
    rec = out.record
    assert rec["window_s"] == pytest.approx(tab["t_end_s"].iloc[-1] - tab["t_start_s"].iloc[0])
    assert rec["epoch"]["first_command_utc"] == "2026-12-18T09:58:00.000Z"
    assert "first stop's attitude again" in rec["repeated_attitude"]  # 244.3 deg = -115.7 + 360: said


def test_without_an_epoch_the_orbit_gives_it_and_the_table_starts_before_it():
    out = _export()
    assert out.record["epoch"]["source"].startswith("the orbit's epoch")
    assert out.record["epoch"]["first_stop_utc"] == "2026-12-18T10:00:00.000Z"
    assert out.table["t_start_utc"].iloc[0] == (datetime(2026, 12, 18, 10, tzinfo=timezone.utc)
                                                - timedelta(seconds=231.4)).strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"


def test_rounded_commands_recompute_the_prediction():
    out = _export(time_resolution_s=1.0, angle_resolution_deg=1.0)
    tab = out.table
    stops = tab[tab["kind"] == "stop"]
    np.testing.assert_allclose(stops["yaw_start_deg"], np.round(stops["yaw_start_deg"]), atol=1e-9)
    # every slew command (a stop's end) on the 1 s grid from the first command
    t_cmd = tab.loc[tab["kind"] == "slew", "t_start_s"].to_numpy() - tab["t_start_s"].iloc[0]
    np.testing.assert_allclose(t_cmd, np.round(t_cmd), atol=1e-6)
    pred = out.record["prediction"]
    for ax, r in pred["ratio_commanded_to_designed"].items():
        assert 0.9 < r < 1.1, ax  # a 0.3 deg / sub-second change moves the prediction by little, but it is computed
    assert pred["as_commanded"]["predicted_excess_rms_rad"] != pred["as_designed"]["predicted_excess_rms_rad"]
    assert "prediction recomputed" in pred["statement"]


def test_cli_writes_csv_json_and_an_aem_an_independent_reader_reads(tmp_path):
    from ccsds_ndm.ndm_kvn_io import NdmKvnIo

    (tmp_path / "design.json").write_text(json.dumps(DESIGN))
    (tmp_path / "designed_study.yaml").write_text(yaml.safe_dump(STUDY))
    csv, js, aem = tmp_path / "m.csv", tmp_path / "m.json", tmp_path / "m.aem"
    assert main(["maneuver", str(tmp_path / "design.json"), "--csv", str(csv), "--json", str(js), "--aem", str(aem),
                 "--start-utc", "2026-12-18T09:58:00Z"]) == 0
    tab = pd.read_csv(csv)
    rec = json.loads(js.read_text())
    assert rec["rows"][0]["kind"] == "slew" and len(rec["rows"]) == len(tab)
    msg = NdmKvnIo().from_path(aem)
    segs = msg.body.segment
    assert [s.metadata.ref_frame_a for s in segs] == ["RTN", "EME2000"]
    for seg in segs:
        md = seg.metadata
        assert md.ref_frame_b == "SC_BODY_1" and getattr(md.time_system, "value", md.time_system) == "UTC"
        assert str(md.start_time).startswith("2026-12-18T09:58:00.000")
        states = seg.data.attitude_state
        epochs = [datetime.fromisoformat(s.quaternion_state.epoch).replace(tzinfo=timezone.utc) for s in states]
        span = (epochs[-1] - epochs[0]).total_seconds()
        assert span == pytest.approx(rec["window_s"], abs=1e-3)  # the whole table
        assert len(states) == math.floor(rec["window_s"]) + 2  # every 1 s, and the last instant
        q = np.array([[s.quaternion_state.quaternion.q1, s.quaternion_state.quaternion.q2,
                       s.quaternion_state.quaternion.q3, s.quaternion_state.quaternion.qc] for s in states])
        np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-11)
        assert np.all(np.sum(q[1:] * q[:-1], axis=1) > 0)  # sign-continuous
        if md.ref_frame_a == "RTN":
            # the body w.r.t. RTN at the table's yaw: C_b<-RTN = R_y(psi) C_orbital<-RTN
            kt = np.concatenate([[tab["t_start_s"].iloc[0]], tab["t_end_s"]])
            turn = np.radians(tab["rate_deg_s"] * (tab["t_end_s"] - tab["t_start_s"]))
            ky = math.radians(tab["yaw_start_deg"].iloc[0]) + np.concatenate([[0.0], np.cumsum(turn)])
            t = kt[0] + np.array([(e - epochs[0]).total_seconds() for e in epochs])
            C = att.dcm_yaw(np.interp(t, kt, ky)) @ att.C_ORBITAL_FROM_RTN
            np.testing.assert_allclose(att.dcm_from_quat(q), C, atol=1e-9)
    # an AEM needs absolute times; --csv alone does not
    (tmp_path / "designed_study.yaml").write_text(yaml.safe_dump({**STUDY, "orbit": {"altitude_km": 550.0}}))
    assert main(["maneuver", str(tmp_path / "design.json"), "--aem", str(tmp_path / "x.aem")]) == 2
    assert not (tmp_path / "x.aem").exists()
    assert main(["maneuver", str(tmp_path / "design.json"), "--csv", str(tmp_path / "x.csv")]) == 0
    assert "t_start_utc" not in pd.read_csv(tmp_path / "x.csv").columns


def test_combined_estimate_is_the_information_weighted_mean():
    from calibopt.model.names import COMBO_KEYS
    from calibopt.ops.corrections import combine

    rng = np.random.default_rng(2)
    a = rng.normal(size=(5, 5))
    c1, c2 = a @ a.T + np.eye(5), 4 * np.eye(5)
    x1, x2 = dict(zip(COMBO_KEYS, rng.normal(size=5))), dict(zip(COMBO_KEYS, rng.normal(size=5)))
    x, cov = combine([(x1, c1), (x2, c2)])
    v1, v2 = np.array(list(x1.values())), np.array(list(x2.values()))
    info = np.linalg.inv(c1) + np.linalg.inv(c2)
    np.testing.assert_allclose(cov, np.linalg.inv(info), rtol=1e-12)
    np.testing.assert_allclose(list(x.values()), np.linalg.solve(info, np.linalg.solve(c1, v1) + v2 / 4), rtol=1e-12)
    assert combine([(x1, c1), (x2, None)]) == (x2, None)  # a pass without covariance: its value, no combination


def test_run_and_estimate_write_corrections_to_upload(tmp_path):
    """Two lsq passes on noisy telemetry: corrections.csv in the study's units (deg, deg/h), the combined estimate
    more precise than either pass and within 3 sigma of the injected errors; estimate --corrections the same
    contract."""
    from calibopt.ops.corrections import CSV_COLUMNS, PARAMETERS

    d = {"name": "noisy", "seed": 5, "orbit": {"w0_rad_s": 1.1068e-3},
         "gyrocompass": {"gains": {"k1": 0.03, "k2": 0.2, "k3": 0.03}},
         "errors": {"ehs": {"bias_roll_deg": 0.1, "bias_pitch_deg": -0.05},
                    "gyro": {"drift_x_deg_h": 0.05, "drift_y_deg_h": 0.03, "drift_z_deg_h": -0.04}},
         "noise": {"ehs_sample_period_s": 1.0, "ehs_white_deg": 0.02},
         "maneuver": {"stops_deg": [0, 90, 180, 270], "dwell_s": 300.0},
         "calibration": {"method": "lsq", "passes": 2, "verify_s": 300.0}}
    study = tmp_path / "s.yaml"
    study.write_text(yaml.safe_dump(d))
    out = tmp_path / "run"
    assert main(["run", str(study), "--out", str(out)]) == 0
    tab = pd.read_csv(out / "corrections.csv")
    assert tuple(tab.columns) == CSV_COLUMNS and tuple(tab["parameter"]) == tuple(n for n, _ in PARAMETERS)
    assert list(tab["unit"]) == ["deg", "deg", "deg/h", "deg/h", "deg/h"]
    np.testing.assert_allclose(tab["three_sigma"], 3 * tab["sigma"])
    rec = json.loads((out / "corrections.json").read_text())
    res = json.loads((out / "results.json").read_text())
    corr = np.array(rec["correlation"]["matrix"])
    assert np.allclose(np.diag(corr), 1.0) and np.allclose(corr, corr.T) and np.all(np.abs(corr) <= 1 + 1e-9)
    truth = res["truth"]
    unit = {"deg": np.pi / 180, "deg/h": np.pi / 180 / 3600}
    for row, (name, key) in zip(tab.itertuples(), PARAMETERS):
        f = unit[row.unit]
        assert abs(row.correction * f - truth[key]) < 3 * row.sigma * f, name  # the injected error recovered
        for p in rec["passes"]:
            assert row.sigma * f < p["sigma"][key]  # both passes' information: better than either alone
    # estimate --corrections: the increment to add to what was on board while the telemetry was recorded
    folder = tmp_path / "up"
    assert main(["estimate", str(out / "telemetry_pass1.csv"), "--config", str(study), "--corrections",
                 str(folder)]) == 0
    e = pd.read_csv(folder / "corrections.csv")
    p1 = res["passes"][0]["estimates"]["lsq"]
    for row, (_, key) in zip(e.itertuples(), PARAMETERS):
        assert row.correction * unit[row.unit] == pytest.approx(p1["corrections"][key], rel=1e-8)
        assert row.sigma * unit[row.unit] == pytest.approx(p1["sigma"][key], rel=1e-8)
    assert set(json.loads((folder / "corrections.json").read_text())) >= {"sign_convention", "correlation"}
    assert main(["estimate", str(out / "telemetry_pass1.csv"), "--config", str(study), "--corrections",
                 str(folder)]) == 2  # never over the user's files without --force



def test_simulate_writes_what_the_readme_examples_read(tmp_path, monkeypatch):
    """calibopt simulate: the ground segment's columns and UTC stamps (read back with the epoch kept), and a static
    gyro log from which noise-fit recovers the study's ARW (the README's lines themselves: tests/test_readme.py)."""
    from calibopt.telemetry_csv import read_telemetry

    monkeypatch.chdir(tmp_path)
    assert main(["init", "my_study.yaml"]) == 0
    assert main(["simulate", "my_study.yaml", "--out", "gs.csv", "--ground-segment"]) == 0
    gs = pd.read_csv("gs.csv")
    assert tuple(gs.columns) == ("time_utc", "yaw_deg", "roll_arcsec", "pitch_arcsec")
    tel = read_telemetry("gs.csv", columns="t_s=time_utc,psi_p=yaw_deg,eps=roll_arcsec,mu=pitch_arcsec")
    assert tel.epoch_utc == gs["time_utc"].iloc[0] and tel.t_s[0] == 0.0
    assert main(["simulate", "my_study.yaml", "--static-log", "gyro_log.csv", "--duration", "7200"]) == 0
    assert main(["noise-fit", "gyro_log.csv", "--sensor", "gyro", "--yaml", "noise.yaml"]) == 0
    fitted = yaml.safe_load(open("noise.yaml"))["noise"]
    declared = yaml.safe_load(open("my_study.yaml"))["noise"]["gyro_arw_deg_sqrt_h"]
    assert fitted["gyro_arw_deg_sqrt_h"] == pytest.approx(declared, rel=0.05)
    assert main(["simulate", "my_study.yaml", "--out", "gs.csv"]) == 2  # never over a file without --force


def test_the_rk4_step_follows_the_sensor_rate():
    """Without simulation.dt_s the step is the largest <= 0.2 s that divides the sample period (a 2 Hz sensor:
    0.1667 s, three steps per sample); a given one is kept and checked."""
    base = {"orbit": {"altitude_km": 550.0}, "gyrocompass": {"gains": {"k1": 0.03, "k2": 0.2, "k3": 0.03}}}
    for period, dt in ((1.0, 0.2), (0.5, 0.5 / 3), (0.25, 0.125), (0.1, 0.1), (2.0, 0.2)):
        st = study_from_dict({**base, "noise": {"ehs_sample_period_s": period, "ehs_white_deg": 0.02}},
                             need_maneuver=False)
        assert st.simulation.dt_s == pytest.approx(dt) and st.noise.steps_per_sample(st.simulation.dt_s) >= 1
    st = study_from_dict({**base, "noise": {"ehs_sample_period_s": 0.5}, "simulation": {"dt_s": 0.25}},
                         need_maneuver=False)
    assert st.simulation.dt_s == 0.25


def test_simulate_and_maneuver_agree_on_when_the_first_stop_starts():
    """maneuver.start_utc is the entry slew's command: the record's t = 0 (the first stop) is one entry slew later,
    for calibopt simulate as for calibopt maneuver (one rule: ops.commands.study_epoch)."""
    from calibopt.sim.files import epoch_of

    st = study_from_dict({**STUDY, "orbit": {"altitude_km": 550.0},
                          "maneuver": {**STUDY["maneuver"], "stops_deg": [-115.7, 32.6], "dwell_s": 100.0,
                                       "start_utc": "2026-12-18T09:58:00Z"}}, need_maneuver=True)
    first_stop, source = epoch_of(st)
    assert first_stop == datetime(2026, 12, 18, 9, 58, tzinfo=timezone.utc) + timedelta(seconds=115.7 / 0.5)
    assert "start_utc" in source
    out = export_design(design_from_mapping(DESIGN, "design.json"), st, "s.yaml")
    assert out.record["epoch"]["first_stop_utc"] == first_stop.strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"
