"""The command line contracts: files, JSON keys, CSV estimate, bad input (exit 2, nothing written)."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from calibopt.cli import main
from calibopt.model.names import COMBO_KEYS as CORRECTION_KEYS

CONFIG = {"orbit": {"altitude_km": 500.0}, "gyrocompass": {"gains": {"k1": 0.03, "k2": 0.2, "k3": 0.03}},
          "calibration": {"window_s": 600}}


def test_run_writes_the_contract_files(paper_out):
    for name in ("results.json", "report.html", "report.pdf", "timeseries.csv", "telemetry_pass1.csv"):
        assert (paper_out / name).stat().st_size > 0, name
    r = json.loads((paper_out / "results.json").read_text())
    assert set(r["post_calibration_error_rad"]) == {"roll", "yaw", "pitch"}
    assert set(r["corrections"]) == set(CORRECTION_KEYS) == set(r["truth"])
    assert r["seed"] == 20240101
    assert r["post_calibration_error_rad"]["pitch"] == pytest.approx(-7 * np.pi / 180 / 60, rel=5e-3)
    html = (paper_out / "report.html").read_text()
    assert "http://" not in html and "https://" not in html  # self-contained
    assert html.count("data:image/png;base64,") == 3
    assert (paper_out / "report.pdf").read_bytes().startswith(b"%PDF")


def test_embedded_default_study_and_rerun_into_own_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["run"]) == 0
    assert (tmp_path / "reports" / "paper_fig3" / "results.json").exists()
    # a folder calibopt wrote may be written again (a light study, to keep the suite short)
    light = {"orbit": {"altitude_km": 500.0}, "gyrocompass": {"gains": {"k1": 0.03, "k2": 0.2, "k3": 0.03}},
             "maneuver": {"stops_deg": [0, 90, 180, 270], "dwell_s": 100},
             "calibration": {"method": "four-position", "passes": 1, "verify_s": 200}}
    (tmp_path / "light.yaml").write_text(yaml.safe_dump(light))
    assert main(["run", "light.yaml", "--out", "reports/paper_fig3"]) == 0
    assert json.loads((tmp_path / "reports" / "paper_fig3" / "results.json").read_text())["study"] == "light"


def _write_config(tmp_path: Path, cfg=None) -> Path:
    p = tmp_path / "config.yaml"
    p.write_text(yaml.safe_dump(cfg or CONFIG))
    return p


def test_estimate_four_position_reproduces_the_run(paper_out, tmp_path):
    out = tmp_path / "est.json"
    tel = paper_out / "telemetry_pass1.csv"
    assert main(["estimate", str(tel), "--config", str(_write_config(tmp_path)), "--method", "four-position",
                 "--json", str(out)]) == 0
    est = json.loads(out.read_text())
    run = json.loads((paper_out / "results.json").read_text())
    assert est["method"] == "four-position"
    for k in CORRECTION_KEYS:
        assert est["corrections"][k] == pytest.approx(run["passes"][0]["increment"][k], rel=1e-12)


def test_estimate_accepts_other_units_without_lam(paper_out, tmp_path):
    df = pd.read_csv(paper_out / "telemetry_pass1.csv")
    conv = pd.DataFrame({"t_s": df.t_s, "psi_p_deg": np.rad2deg(df.psi_p_rad),
                         "eps_arcsec": np.rad2deg(df.eps_rad) * 3600, "mu_arcmin": np.rad2deg(df.mu_rad) * 60})
    conv.loc[5, "eps_arcsec"] = np.nan  # a missing sample is dropped and counted
    csv = tmp_path / "tel.csv"
    conv.to_csv(csv, index=False, float_format="%.17g", na_rep="nan")
    out = tmp_path / "est.json"
    assert main(["estimate", str(csv), "--config", str(_write_config(tmp_path)), "--method", "four-position",
                 "--json", str(out)]) == 0
    est = json.loads(out.read_text())
    run = json.loads((paper_out / "results.json").read_text())
    assert est["n_dropped_nan"] == 1
    for k in CORRECTION_KEYS:
        assert est["corrections"][k] == pytest.approx(run["passes"][0]["increment"][k], rel=1e-9)
    # a file the user named is not overwritten without --force (and is left as it was)
    before = out.read_text()
    assert main(["estimate", str(csv), "--config", str(_write_config(tmp_path)), "--json", str(out)]) == 2
    assert out.read_text() == before
    # lsq (the default) on the same file: the row keeps its mu (a measurement and the loop's known input), its eps
    # is a gap in that channel
    assert main(["estimate", str(csv), "--config", str(_write_config(tmp_path)), "--json", str(out),
                 "--force"]) == 0
    est = json.loads(out.read_text())
    ref = run["passes"][0]["estimates"]["lsq"]
    assert est["method"] == "lsq" and est["n_dropped_nan"] == 0 and est["n_partial_rows"] == 1
    assert est["n_missing_samples"] == 0 and est["n_samples"] == est["n_samples_used"] == ref["n_samples"]
    for k in CORRECTION_KEYS:
        assert est["corrections"][k] == pytest.approx(ref["corrections"][k], rel=1e-6)


def _run_cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "calibopt.cli", *args], capture_output=True, text=True, cwd=cwd)


def _study(repo) -> dict:
    return yaml.safe_load((repo / "studies" / "paper_fig3.yaml").read_text())


def _mutations():
    def unknown(d):
        d["maneuver"]["dwel_s"] = 10
    def wrong_type(d):
        d["gyrocompass"]["gains"]["k2"] = "fast"
    def negative_dwell(d):
        d["maneuver"]["dwell_s"] = -5
    def no_stops(d):
        d["maneuver"]["stops_deg"] = []
    def zero_gain(d):
        d["gyrocompass"]["gains"]["k1"] = 0
    def bad_unit(d):
        d["errors"]["gyro"]["drift_x_furlongs"] = 1
    return [(unknown, "maneuver.dwel_s"), (wrong_type, "gyrocompass.gains.k2"), (negative_dwell, "maneuver.dwell_s"),
            (no_stops, "maneuver.stops_deg"), (zero_gain, "gyrocompass.gains.k1"),
            (bad_unit, "errors.gyro.drift_x_furlongs")]


@pytest.mark.parametrize("mutate,field", _mutations())
def test_bad_study_is_one_line_exit_2_and_writes_nothing(repo, tmp_path, mutate, field):
    d = _study(repo)
    mutate(d)
    study = tmp_path / "bad.yaml"
    study.write_text(yaml.safe_dump(d))
    out = tmp_path / "out"
    r = _run_cli("run", str(study), "--out", str(out))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and field in lines[0] and lines[0].startswith("calibopt: error:"), r.stderr
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.yaml"]


def _csv_cases():
    good = "t_s,psi_p_deg,eps_arcsec,mu_arcsec\n0,0,1,2\n1,0,1,2\n2,0,1,2\n3,0,1,2\n"
    return [
        ("t_s,psi_p_deg,eps_arcsec\n0,0,1\n1,0,1\n", "mu_<unit>"),
        ("t_s,psi_p_deg,eps_arcsec,mu_arcsec\n0,0,1,2\n2,0,1,2\n1,0,1,2\n", "row 4"),
        ("t_s,psi_p_deg,eps_arcsec,mu_arcsec\n0,0,1,2\n0,0,1,2\n", "duplicated"),
        (good + "4,0,abc,2\n", "row 6, column eps_arcsec"),
        (good, "none found at [90, 180, 270]"),
        ("t_s,psi_p_deg,eps_arcsec,mu_arcsec\n0,0,1,2\n1,0,1,2\n", "1 sample(s) in its averaging window"),
    ]


@pytest.mark.parametrize("text,needle", _csv_cases())
def test_bad_telemetry_is_one_line_exit_2_and_writes_nothing(tmp_path, text, needle):
    csv = tmp_path / "tel.csv"
    csv.write_text(text)
    cfg = _write_config(tmp_path, {k: v for k, v in CONFIG.items() if k != "calibration"})
    out = tmp_path / "est.json"
    r = _run_cli("estimate", str(csv), "--config", str(cfg), "--method", "four-position", "--json", str(out))
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], r.stderr
    assert not out.exists()


def test_config_without_gains_is_rejected(tmp_path):
    cfg = _write_config(tmp_path, {"orbit": {"altitude_km": 500.0}})
    csv = tmp_path / "tel.csv"
    csv.write_text("t_s,psi_p_deg,eps_arcsec,mu_arcsec\n0,0,1,2\n1,0,1,2\n")
    r = _run_cli("estimate", str(csv), "--config", str(cfg), "--json", str(tmp_path / "o.json"))
    assert r.returncode == 2 and "gyrocompass.gains.k1" in r.stderr


def test_run_refuses_a_folder_it_did_not_create(repo, tmp_path):
    (tmp_path / "mine.txt").write_text("user data")
    r = _run_cli("run", str(repo / "studies" / "paper_fig3.yaml"), "--out", str(tmp_path))
    assert r.returncode == 2 and "did not create" in r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine.txt"]


def test_cache_info_runs():
    r = _run_cli("cache", "info")
    assert r.returncode == 0 and "cache directory" in r.stdout


def _noisy_study(stops, tmp_path: Path) -> Path:
    d = {"name": "noisy", "seed": 3, "orbit": {"w0_rad_s": 1.1068e-3},
         "gyrocompass": {"gains": {"k1": 0.03, "k2": 0.2, "k3": 0.03}},
         "errors": {"ehs": {"bias_roll_deg": 0.1, "bias_pitch_deg": -0.05},
                    "gyro": {"drift_x_deg_h": 0.05, "drift_y_deg_h": 0.03, "drift_z_deg_h": -0.04,
                             "misalignment_x_arcsec": 30.0}},
         "noise": {"ehs_sample_period_s": 1.0, "ehs_white_deg": 0.02, "ehs_markov_deg": 0.01,
                   "ehs_markov_time_s": 300.0, "gyro_arw_deg_sqrt_h": 0.002},
         "maneuver": {"stops_deg": list(stops), "dwell_s": 300.0},
         "calibration": {"passes": 1, "verify_s": 600.0}}
    p = tmp_path / f"study_{len(stops)}.yaml"
    p.write_text(yaml.safe_dump(d))
    return p


def test_estimate_lsq_json_contract(tmp_path):
    study = _noisy_study((0, 90, 180, 270), tmp_path)
    out = tmp_path / "run"
    assert main(["run", str(study), "--out", str(out)]) == 0
    est_path = tmp_path / "est.json"
    assert main(["estimate", str(out / "telemetry_pass1.csv"), "--config", str(study), "--json", str(est_path)]) == 0
    est = json.loads(est_path.read_text())
    for key in ("method", "corrections", "sigma", "covariance", "identifiable", "condition_number", "n_samples",
                "noise"):
        assert key in est, key
    assert est["method"] == "lsq" and est["identifiable"] is True
    assert list(est["corrections"]) == list(CORRECTION_KEYS) == list(est["sigma"]) == est["covariance"]["keys"]
    cov = np.array(est["covariance"]["matrix"])
    assert cov.shape == (5, 5) and np.allclose(cov, cov.T) and np.all(np.linalg.eigvalsh(cov) > 0)
    assert np.allclose(np.sqrt(np.diag(cov)), [est["sigma"][k] for k in CORRECTION_KEYS])
    assert est["noise"]["ehs_white_rad"] == pytest.approx(np.deg2rad(0.02))
    assert est["n_samples"] == len(pd.read_csv(out / "telemetry_pass1.csv"))
    assert est["identifiability"]["full_set"]["n_unobservable"] == 3
    # the run reports lsq against the four-position method on the same telemetry
    run = json.loads((out / "results.json").read_text())
    assert set(run["passes"][0]["estimates"]) == {"lsq", "four-position", "stop-average"}
    assert run["passes"][0]["estimates"]["lsq"]["corrections"] == pytest.approx(est["corrections"], rel=1e-9)


def test_estimate_exits_3_naming_what_stops_at_0_and_180_cannot_give(tmp_path):
    study = _noisy_study((0, 180), tmp_path)
    out = tmp_path / "run"
    r = _run_cli("run", str(study), "--out", str(out))  # the default lsq cannot determine them either
    assert r.returncode == 3 and not out.exists() and "ehs_pitch_rad" in r.stderr
    # telemetry of that design, written by the simulator
    from calibopt import load_study
    from calibopt.calibration import simulate_telemetry
    from calibopt.telemetry_csv import write_telemetry

    tel = simulate_telemetry(load_study(study))[0]
    csv = tmp_path / "tel.csv"
    write_telemetry(csv, tel.t_s, tel.psi_p_rad, tel.eps_rad, tel.mu_rad, tel.lam_rad)
    est = tmp_path / "est.json"
    r = _run_cli("estimate", str(csv), "--config", str(study), "--json", str(est))
    assert r.returncode == 3, r.stderr
    line = r.stderr.strip()
    assert len(line.splitlines()) == 1 and "ehs_pitch_rad" in line and "gyro_drift_x_rad_s" in line
    assert not est.exists()
    r = _run_cli("identify", str(study))
    assert r.returncode == 3 and "NOT determined" in r.stdout


def test_identify_a_design(repo, tmp_path):
    out = tmp_path / "ident.json"
    assert main(["identify", str(repo / "studies" / "paper_fig3.yaml"), "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["stop_angles_deg"] == [0.0, 90.0, 180.0, 270.0]
    assert r["full_set"]["n_unobservable"] == 3 and r["stops_combinations"]["n_unobservable"] == 0


def test_noise_sigma_must_be_positive(tmp_path):
    cfg = _write_config(tmp_path, {**CONFIG, "noise": {"ehs_white_deg": 0}})
    csv = tmp_path / "tel.csv"
    csv.write_text("t_s,psi_p_deg,eps_arcsec,mu_arcsec\n0,0,1,2\n1,0,1,2\n")
    r = _run_cli("estimate", str(csv), "--config", str(cfg), "--json", str(tmp_path / "o.json"))
    assert r.returncode == 2 and "noise.ehs_white_deg" in r.stderr and "> 0" in r.stderr
    assert not (tmp_path / "o.json").exists()


def test_cache_clear_names_what_it_removes_and_asks(tmp_path, monkeypatch, capsys):
    """`cache clear` lists the files, refuses without --yes when it cannot ask, removes only with consent."""
    from calibopt.codegen import cache as cache_mod
    from calibopt.model.gyrocompass import build_model
    from calibopt.sim.simulator import generate_source

    d = tmp_path / "cache"
    monkeypatch.setenv("CALIBOPT_CACHE_DIR", str(d))
    cache = cache_mod.default_cache()
    cache.build(generate_source(build_model("ideal").step))
    names = sorted(e.path.name for e in cache.entries())
    assert names
    monkeypatch.setattr("sys.stdin", type("NoTty", (), {"isatty": staticmethod(lambda: False)})())
    assert main(["cache", "clear"]) == 2
    out, err = capsys.readouterr()
    assert all(n in out for n in names) and "add --yes to confirm" in err
    assert sorted(e.path.name for e in cache.entries()) == names  # nothing removed
    answers = iter(["n"])
    monkeypatch.setattr("sys.stdin", type("Tty", (), {"isatty": staticmethod(lambda: True)})())
    monkeypatch.setattr("builtins.input", lambda prompt: next(answers))
    assert main(["cache", "clear"]) == 0 and "nothing removed" in capsys.readouterr().out
    assert cache.entries()
    assert main(["cache", "clear", "--yes"]) == 0
    assert cache.entries() == [] and "removed" in capsys.readouterr().out
