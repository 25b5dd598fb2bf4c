"""From design to flight: per-stop maneuvers, flying a design file, its command table, predictions, stop-average."""

import hashlib
import json
import math

import numpy as np
import pandas as pd
import pytest
import yaml
from scipy.integrate import solve_ivp

from calibopt import ConfigError, IdentifiabilityError, estimate, load_study, read_telemetry, study_from_dict
from calibopt.cli import main
from calibopt.model.gyrocompass import OUTPUT_NAMES, build_model
from calibopt.model.names import AXES, COMBO_KEYS
from calibopt.units import ARCMIN, DEG

LOOP = {"orbit": {"w0_rad_s": 1.1068e-3}, "gyrocompass": {"gains": {"k1": 0.03, "k2": 0.2, "k3": 0.03}}}
NOISE = {"ehs_sample_period_s": 1.0, "ehs_white_deg": 0.02, "ehs_markov_deg": 0.01, "ehs_markov_time_s": 300.0,
         "gyro_arw_deg_sqrt_h": 0.002}
#: the paper's errors / 100 (eq. 15 is linear; a pass of lsq recovers them)
SMALL_ERRORS = {"ehs": {"bias_roll_deg": 0.01, "bias_pitch_deg": 0.015},
                "gyro": {"misalignment_x_arcmin": 0.03, "misalignment_y_arcmin": 0.05, "misalignment_z_arcmin": 0.07,
                         "drift_x_arcsec_s": 0.005, "drift_y_arcsec_s": 0.01, "drift_z_arcsec_s": 0.015}}


def test_per_stop_records_equal_the_list_form_and_are_checked():
    a = study_from_dict({**LOOP, "maneuver": {"stops_deg": [0, 90], "dwell_s": 300}})
    b = study_from_dict({**LOOP, "maneuver": {"stops": [{"yaw_arcmin": 0, "dwell_s": 300},
                                                        {"yaw_deg": 90, "dwell_s": 300}]}})
    assert b.maneuver.stops_rad == pytest.approx(a.maneuver.stops_rad) and b.maneuver.dwells_s == a.maneuver.dwells_s
    c = study_from_dict({**LOOP, "maneuver": {"stops": [{"yaw_deg": 46.1, "dwell_s": 1445}, {"yaw_deg": 140.6,
                                                                                           "dwell_s": 87}]}})
    assert c.maneuver.dwells_s == (1445, 87) and c.maneuver.stops_rad[0] == pytest.approx(46.1 * DEG)
    bad = [({"stops": [{"yaw_deg": 0, "dwell_s": 300}], "dwell_s": 300}, "maneuver.dwell_s"),
           ({"stops": [{"yaw_deg": 0, "dwell_s": 300}, {"yaw_deg": 90}]}, r"maneuver.stops\[1\].dwell_s"),
           ({"stops": [{"yaw_furlong": 0, "dwell_s": 300}]}, r"maneuver.stops\[0\].yaw_furlong"),
           ({"stops": [{"yaw_deg": 0, "dwell_s": -1}]}, r"maneuver.stops\[0\].dwell_s"),
           ({"stops": [{"yaw_deg": 0, "dwell_s": 300, "gains": {"k1": 0.03}}]}, r"maneuver.stops\[0\].gains"),
           ({"stops": [0, 90]}, "maneuver.stops")]
    for man, path in bad:
        with pytest.raises(ConfigError, match=path):
            study_from_dict({**LOOP, "maneuver": man})


@pytest.fixture(scope="module")
def designed(tmp_path_factory):
    """A light design study run by the CLI: its folder and the study file."""
    d = tmp_path_factory.mktemp("design")
    study = {**LOOP, "name": "light", "seed": 4, "noise": NOISE,
             "priors": {"ehs_bias_deg": 0.1, "gyro_misalignment_arcsec": 30.0, "gyro_drift_deg_h": 0.05},
             "errors": {"ehs": {"bias_roll_deg": 0.1}, "gyro": {"misalignment_x_arcmin": 1.0}},
             "maneuver": {"slew_rate_deg_s": 1.0}, "calibration": {"window_s": 300, "passes": 1, "verify_s": 1500},
             "design": {"t_max_s": 1500.0, "n_stops_min": 3, "n_stops_max": 3, "starts_per_n": 1},
             "monte_carlo": {"draws": 4, "chunk": 2}}
    p = d / "light.yaml"
    p.write_text(yaml.safe_dump(study))
    assert main(["design", str(p), "--out", str(d / "out"), "--no-gm-variant"]) == 0
    return d / "out", p


def test_the_command_table_is_the_design_as_flown(designed, tmp_path):
    out, _ = designed
    dj = json.loads((out / "design.json").read_text())
    t = pd.read_csv(out / "maneuver.csv")
    assert list(t.columns[:6]) == ["t_start_s", "t_end_s", "kind", "yaw_start_deg", "yaw_end_deg", "rate_deg_s"]
    # the entry slew from the operational yaw 0 and the exit slew back to it are in the table and in the budget
    assert dj["start_yaw_deg"] == dj["end_yaw_deg"] == 0.0
    assert list(t.kind) == ["slew"] + ["stop", "slew"] * len(dj["stops"])
    assert t.yaw_start_deg.iloc[0] == 0.0 and t.yaw_end_deg.iloc[-1] == pytest.approx(0.0, abs=1e-9)
    assert (t.t_start_s.iloc[1:].to_numpy() == t.t_end_s.iloc[:-1].to_numpy()).all()
    assert t.t_end_s.iloc[0] == 0.0  # the record's t = 0: the first stop's start
    assert t.t_end_s.iloc[-1] - t.t_start_s.iloc[0] == pytest.approx(dj["total_time_s"], abs=1e-9)
    assert dj["total_time_s"] <= 1500.0 + 1e-9  # design.t_max_s holds the whole window
    grid = dj["ehs_sample_period_s"]
    end = t.t_end_s.iloc[-2]  # the calibration flight ends on a sample
    assert end / grid == pytest.approx(round(end / grid), abs=1e-9)
    stops = t[t.kind == "stop"]
    for i, ((_, row), s) in enumerate(zip(stops.iterrows(), dj["stops"])):
        if i < len(dj["stops"]) - 1:  # the last stop runs on to a whole sample
            assert row.t_end_s - row.t_start_s == pytest.approx(s["dwell_s"], abs=1e-9)
        assert math.remainder(row.yaw_start_deg - s["yaw_deg"], 360) == pytest.approx(0, abs=1e-9)
    # the slews as a spacecraft flies them: at the rate limit, |delta| / rate long, their ends between samples
    slews = t[t.kind == "slew"]
    assert np.allclose(slews.rate_deg_s.abs(), dj["slew_rate_deg_s"], rtol=1e-12)
    turn = np.remainder(slews.yaw_end_deg - slews.yaw_start_deg + 180, 360) - 180
    assert np.allclose(turn.abs() / dj["slew_rate_deg_s"], slews.t_end_s - slews.t_start_s, rtol=1e-12)
    assert np.allclose(np.sign(turn), np.sign(slews.rate_deg_s))
    assert (slews.yaw_end_deg.to_numpy()[:-1] == stops.yaw_start_deg.to_numpy()).all()
    # the same table from the design file alone
    assert main(["maneuver", str(out / "design.json"), "--csv", str(tmp_path / "m.csv")]) == 0
    pd.testing.assert_frame_equal(pd.read_csv(tmp_path / "m.csv"), t)


def test_designed_study_and_run_design_fly_the_same_maneuver(designed, tmp_path):
    out, study = designed
    assert main(["run", str(out / "designed_study.yaml"), "--out", str(tmp_path / "a")]) == 0
    assert main(["run", str(study), "--design", str(out / "design.json"), "--out", str(tmp_path / "b")]) == 0
    a = json.loads((tmp_path / "a" / "results.json").read_text())
    b = json.loads((tmp_path / "b" / "results.json").read_text())
    dj = json.loads((out / "design.json").read_text())
    assert b["design_file"]["sha256"] == hashlib.sha256((out / "design.json").read_bytes()).hexdigest()
    assert [s["dwell_s"] for s in b["maneuver"]["stops"]] == [s["dwell_s"] for s in dj["stops"]]
    t = pd.read_csv(out / "maneuver.csv")  # the flight: the table without its entry and exit slews
    assert b["maneuver"]["duration_per_pass_s"] == pytest.approx(t.t_end_s.iloc[-2])
    for ax in AXES:
        assert a["post_calibration_error_rad"][ax] == pytest.approx(b["post_calibration_error_rad"][ax], rel=1e-9)
    assert a["calibration_method"] == "lsq"  # the default


def test_identify_predicts_what_the_design_predicted(designed, tmp_path):
    out, study = designed
    js = tmp_path / "id.json"
    assert main(["identify", str(study), "--design", str(out / "design.json"), "--json", str(js)]) == 0
    ident = json.loads(js.read_text())
    dj = json.loads((out / "design.json").read_text())
    assert set(ident["predicted_sigma"]) == set(COMBO_KEYS)
    for ax in AXES:
        assert ident["predicted_excess_rms_rad"][ax] == pytest.approx(dj["predicted_rms_rad"][ax], rel=1e-9)


def _segment_program(table: pd.DataFrame):
    """Program yaw and rate as functions of time from a command table (independent of calibopt's YawProgram)."""
    def at(t):
        row = table[(table.t_start_s <= t) & (t < table.t_end_s)]
        row = table.iloc[-1] if row.empty else row.iloc[0]
        rate = math.radians(row.rate_deg_s)
        return math.radians(row.yaw_start_deg) + rate * (t - row.t_start_s), rate
    return at


def test_a_hand_written_design_is_flown_as_commanded_and_reaches_eq15(tmp_path):
    design = {"stops": [{"yaw_deg": 10.0, "dwell_s": 700.0}, {"yaw_deg": 130.0, "dwell_s": 500.0},
                        {"yaw_deg": 250.0, "dwell_s": 900.0}],
              "gains": {"k1": 0.03, "k2": 0.2, "k3": 0.03}, "slew_rate_deg_s": 0.5}
    (tmp_path / "design.json").write_text(json.dumps(design))
    study = {**LOOP, "name": "hand", "errors": SMALL_ERRORS, "maneuver": {"slew_rate_deg_s": 1.0},
             "calibration": {"passes": 1, "verify_s": 6000}}
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(study))
    assert main(["run", str(tmp_path / "s.yaml"), "--design", str(tmp_path / "design.json"),
                 "--out", str(tmp_path / "run")]) == 0
    r = json.loads((tmp_path / "run" / "results.json").read_text())
    for ax in AXES:
        assert r["post_calibration_error_rad"][ax] == pytest.approx(r["eq15_prediction_rad"][ax], rel=0.01), ax
    # an independent integration (solve_ivp, the program read back from the command table) gives the telemetry
    assert main(["maneuver", str(tmp_path / "design.json"), "--csv", str(tmp_path / "m.csv")]) == 0
    table = pd.read_csv(tmp_path / "m.csv")
    st = load_study(tmp_path / "s.yaml", need_maneuver=False)
    model = build_model("ideal")
    from calibopt.sim.simulator import initial_state

    prog = _segment_program(table)
    p = st.params()
    x0 = initial_state(model, math.radians(design["stops"][0]["yaw_deg"]))
    tel = pd.read_csv(tmp_path / "run" / "telemetry_pass1.csv")
    assert table.kind.iloc[0] == table.kind.iloc[-1] == "slew"  # entry from yaw 0, exit back to it
    ends = table.t_end_s.to_numpy()[1:-2]  # the calibration flight's boundaries (it ends on the last sample)
    sol = solve_ivp(lambda t, x: np.array(model.ode(x, p, *prog(t), np.zeros(5), np.zeros(6))).ravel(),
                    (0, ends[-1]), x0,
                    t_eval=ends, rtol=1e-11, atol=1e-13, max_step=2.0)
    for k, t in enumerate(ends):
        y = np.array(model.outputs(sol.y[:, k], p, prog(t)[0], np.zeros(5))).ravel()
        row = tel.iloc[int(np.argmin(np.abs(tel.t_s - t)))]
        assert row.t_s == pytest.approx(t)
        for name in ("eps", "mu"):
            assert row[f"{name}_rad"] == pytest.approx(y[OUTPUT_NAMES.index(name)], abs=1e-9 + 1e-6 * abs(y[3]))


def test_stop_average_is_eq14_at_the_four_positions_on_any_averages():
    from calibopt.estimation import four_position as fp
    from calibopt.estimation.stop_average import fit_stop_averages

    rng = np.random.default_rng(1)
    for gains in ((0.03, 0.2, 0.03), (0.05, 0.3, 0.02)):
        spec = study_from_dict({**LOOP, "gyrocompass": {"gains": dict(zip(("k1", "k2", "k3"), gains))}},
                               need_maneuver=False).estimation_spec()
        em = rng.normal(size=(4, 2)) * 1e-4  # eps, mu averages that no steady state explains
        angles = (0, 90, 180, 270)
        stops = {a: fp.StopAverage(a, em[i, 0], em[i, 1], em[i, 0] * math.cos(math.radians(a))
                                   + em[i, 1] * math.sin(math.radians(a)), 1, 0, 0) for i, a in enumerate(angles)}
        closed = fp.corrections(stops, *gains, spec.loop.w0_rad_s)
        fitted, _ = fit_stop_averages([math.radians(a) for a in angles], em, spec)
        for k in COMBO_KEYS:
            assert fitted[k] == pytest.approx(closed[k], rel=1e-12)


def test_stop_average_is_eq14_at_the_four_positions_and_works_at_any_stops(paper_out, tmp_path):
    st = study_from_dict({**LOOP, "orbit": {"altitude_km": 500.0}, "calibration": {"window_s": 600}},
                         need_maneuver=False)
    tel = read_telemetry(paper_out / "telemetry_pass1.csv")
    fp, sa = estimate(tel, st, "four-position"), estimate(tel, st, "stop-average")
    for k in COMBO_KEYS:
        assert sa.corrections[k] == pytest.approx(fp.corrections[k], rel=1e-10)
    # three stops, noise free, long dwells: the generalised Table 1 recovers the injected combinations
    three = study_from_dict({**LOOP, "errors": SMALL_ERRORS, "maneuver": {"stops_deg": [0, 120, 240], "dwell_s": 6000},
                             "calibration": {"window_s": 3000}})
    from calibopt import simulate_telemetry
    from calibopt.calibration import true_corrections

    est = estimate(simulate_telemetry(three)[0], three, "stop-average")
    truth = true_corrections(three.errors)
    for k in COMBO_KEYS:
        assert est.corrections[k] == pytest.approx(truth[k], rel=2e-3), k
    two = study_from_dict({**LOOP, "maneuver": {"stops_deg": [0, 180], "dwell_s": 600}})
    with pytest.raises(IdentifiabilityError, match="ehs_pitch_rad"):
        estimate(simulate_telemetry(two)[0], two, "stop-average")


def test_a_pass_that_makes_the_attitude_worse_says_so(tmp_path, capsys):
    study = {**LOOP, "name": "short", "seed": 3, "noise": NOISE,
             "errors": {"ehs": {"bias_roll_deg": 0.1, "bias_pitch_deg": -0.05},
                        "gyro": {"drift_y_deg_h": 0.03, "misalignment_x_arcmin": 1.0}},
             "maneuver": {"stops_deg": [0, 90, 180, 270], "dwell_s": 300.0},
             "calibration": {"method": "four-position", "passes": 1, "verify_s": 1500.0}}
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(study))
    assert main(["run", str(tmp_path / "s.yaml"), "--out", str(tmp_path / "out")]) == 0
    err = capsys.readouterr().err
    r = json.loads((tmp_path / "out" / "results.json").read_text())
    assert r["warnings"] and "larger than before" in r["warnings"][0]
    assert "calibopt: warning: pass 1 (four-position) left the attitude error" in err
    assert "larger than before" in (tmp_path / "out" / "report.html").read_text()
    worse = math.dist([r["passes"][0]["post_calibration_error_rad"][a] for a in AXES], [0, 0, 0])
    assert worse > math.dist([r["uncalibrated_error_rad"][a] for a in AXES], [0, 0, 0])
    assert worse / ARCMIN > 1.0


PER_STOP = [{"yaw_deg": 0, "dwell_s": 900, "gains": {"k1": 0.05, "k2": 0.3, "k3": 0.05}},
            {"yaw_deg": 90, "dwell_s": 900},
            {"yaw_deg": 180, "dwell_s": 900, "gains": {"k1": 0.02, "k2": 0.15, "k3": 0.02}},
            {"yaw_deg": 270, "dwell_s": 900}]


def test_gains_that_change_from_stop_to_stop_are_flown_and_estimated(tmp_path):
    study = {**LOOP, "name": "sg", "errors": SMALL_ERRORS, "maneuver": {"stops": PER_STOP},
             "calibration": {"passes": 1, "verify_s": 6000}}
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(study))
    assert main(["run", str(tmp_path / "s.yaml"), "--out", str(tmp_path / "out")]) == 0
    r = json.loads((tmp_path / "out" / "results.json").read_text())
    for ax in AXES:
        assert r["post_calibration_error_rad"][ax] == pytest.approx(r["eq15_prediction_rad"][ax], rel=0.01), ax
    est = r["passes"][0]["estimates"]
    assert "one set of gains" in est["four-position"]["error"]  # eq. (14) cannot, and says so
    truth = json.loads(json.dumps(r["truth"]))
    # noise free: lsq to the second-order misalignment terms (the model carries the combinations by the biases);
    # 900 s stops are too short for the stop averages (the yaw loop has not settled), long ones recover them
    for k in COMBO_KEYS:
        assert est["lsq"]["corrections"][k] == pytest.approx(truth[k], rel=1e-4)
    long = study_from_dict({**study, "maneuver": {"stops": [{**s, "dwell_s": 8000} for s in PER_STOP]},
                            "calibration": {"window_s": 3000}})
    from calibopt import simulate_telemetry

    sa = estimate(simulate_telemetry(long)[0], long, "stop-average")
    for k in COMBO_KEYS:
        assert sa.corrections[k] == pytest.approx(truth[k], rel=2e-3), k
    # the flight is the piecewise flight: the first stop's segment equals a flight with its gains throughout
    one = {**study, "maneuver": {"stops": [{**PER_STOP[0], "dwell_s": 900}], "slew_rate_deg_s": 1.0}}
    a = study_from_dict(one)
    tel_a = simulate_telemetry(a)[0]
    tel = read_telemetry(tmp_path / "out" / "telemetry_pass1.csv")
    np.testing.assert_allclose(tel.eps_rad[:900], tel_a.eps_rad[:900], rtol=0, atol=1e-15)
    # the telemetry with a config that names the same per-stop gains gives the run's estimate
    cfg = {**LOOP, "maneuver": {"stops": PER_STOP}}
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(cfg))
    assert main(["estimate", str(tmp_path / "out" / "telemetry_pass1.csv"), "--config", str(tmp_path / "c.yaml"),
                 "--json", str(tmp_path / "e.json")]) == 0
    e = json.loads((tmp_path / "e.json").read_text())
    for k in COMBO_KEYS:
        assert e["corrections"][k] == pytest.approx(est["lsq"]["corrections"][k], rel=1e-12)
    # a config whose stops do not match the telemetry's is refused
    (tmp_path / "c2.yaml").write_text(yaml.safe_dump({**LOOP, "maneuver": {"stops": PER_STOP[:3]}}))
    assert main(["estimate", str(tmp_path / "out" / "telemetry_pass1.csv"), "--config", str(tmp_path / "c2.yaml"),
                 "--json", str(tmp_path / "e2.json")]) == 2 and not (tmp_path / "e2.json").exists()


def test_design_results_convert_to_frames(designed):
    from calibopt.results import DesignResult

    out, _ = designed
    r = DesignResult({**json.loads((out / "results.json").read_text()), "_mc": pd.read_csv(out / "mc.csv")})
    f = r.to_frame()
    arms = r["variants"]["realistic"]["monte_carlo"]
    assert list(f.loc["realistic"].index) == list(arms)
    for arm, m in arms.items():
        for ax in ("roll", "yaw", "pitch"):
            assert f.loc[("realistic", arm), f"rms_{ax}_rad"] == m.rms_rad[ax]
            assert f.loc[("realistic", arm), f"rms_{ax}_ci95_lo_rad"] < m.rms_rad[ax]
    mc = r.monte_carlo  # every draw (the averaging arms once per window tried)
    assert {a: g.draw.nunique() for a, g in mc.groupby("arm")} == {a: m.n_draws for a, m in arms.items()}
    assert list(r.stops_frame()["dwell_s"]) == [s["dwell_s"] for s in r["design"]["stops"]]
    assert "_mc" not in r.to_dict()


def test_the_design_report_opens_with_the_review_page(designed):
    """The review page first in the HTML and the PDF: the design file's hash, the version, requirement vs prediction
    vs Monte Carlo vs four-position, the assumptions; read in a real browser and as PDF pages."""
    import subprocess

    from report_checks import CHROMIUM, POPPLER, browser_check, pdf_problems

    from calibopt import __version__

    out, _ = designed
    sha = hashlib.sha256((out / "design.json").read_bytes()).hexdigest()
    html = (out / "report.html").read_text()
    assert html.index("Review summary") < html.index("The design study")
    assert sha in html and __version__ in html and "four-position closed form" in html and "Assumptions" in html
    assert "no requirement given" in html  # the light study states none: said, not invented
    if not (CHROMIUM and POPPLER):
        pytest.skip("chromium / poppler-utils not installed")
    page1 = subprocess.run(["pdftotext", "-f", "1", "-l", "1", str(out / "report.pdf"), "-"], capture_output=True,
                           text=True, check=True).stdout
    assert "Review summary" in page1 and sha[:16] in page1.replace("\n", "")
    r = browser_check(out / "report.html")
    assert r["images"] == r["loaded"] >= 3 and not r["errors"] and not r["overflow"], r
    assert pdf_problems(out / "report.pdf") == []


def test_the_review_margin_is_the_requirement_over_the_worse_of_prediction_and_monte_carlo(designed):
    from calibopt.report.review import review_data

    out, _ = designed
    res = json.loads((out / "results.json").read_text())
    v = res["variants"]["realistic"]
    worst = max(max(v["predicted"]["optimised lsq"][a], v["monte_carlo"]["optimised lsq"]["rms_ci95_rad"][a][1])
                for a in AXES)
    for factor, meets in ((1.5, True), (0.5, False)):
        rv = review_data({**res, "requirement_rad": factor * worst}, "x")
        assert rv["meets"] is meets
        assert min(float(r["margin"]) for r in rv["rows"]) == pytest.approx(factor, abs=0.006)
        assert ("MEETS" if meets else "DOES NOT MEET") in rv["verdict"]
