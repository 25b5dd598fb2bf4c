"""Re-planned in flight (``calibopt replan``): the prefix of a flown design, the whole flight joined from it, the
fit's information as the re-plan's prior, the noise re-estimated from the residuals, and the command's files."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from test_design import STUDY as DESIGN_STUDY

import calibopt
from calibopt.design.export import design_from_mapping, read_design, with_design
from calibopt.design.maneuvers import design_program, exact_information
from calibopt.design.prefix_fit import fit_prefix
from calibopt.design.replan import (
    data_information,
    design_of,
    joined,
    prefix_of,
    replan_design,
    rest_as_planned,
)

STUDY = {**DESIGN_STUDY, "design": {**DESIGN_STUDY["design"], "n_stops_min": 3, "n_stops_max": 3,
                                    "starts_per_n": 1}}
#: three stops of 370 s, slews of 120 s and the exit slew back to 0 deg: 1470 s of the 1500 s budget
DESIGN = {"stops": [{"yaw_deg": 0.0, "dwell_s": 370.0}, {"yaw_deg": 120.0, "dwell_s": 370.0},
                    {"yaw_deg": 240.0, "dwell_s": 370.0}], "gains": {"k1": 0.03, "k2": 0.2, "k3": 0.03},
          "slew_rate_deg_s": 1.0, "start_yaw_deg": 0.0, "end_yaw_deg": 0.0}


@pytest.fixture(scope="module")
def flown():
    st = calibopt.study_from_dict(STUDY, need_maneuver=False)
    d = design_from_mapping(DESIGN, "design.json")
    return st, d, with_design(st, d)


def _prefix_telemetry(study, t_end_s: float, noise_scale: float = 1.0, seed: int = 3):
    tel = calibopt.simulate_telemetry(study.with_noise_scaled(noise_scale), seed=seed)[0]
    return tel.keep(tel.t_s <= t_end_s + 1e-9)


def test_the_prefix_and_the_rest_as_planned_join_into_the_flight_as_planned(flown):
    """Cut anywhere (inside a stop, inside a slew), the stops completed plus the rest as planned are the planned
    program again, knot for knot; the rest's first stop is the one reached (its yaw fixed, its dwell at least what has
    been flown of it and min_dwell_s)."""
    _, d, st = flown
    plan = design_of(st, d)
    knots = design_program(plan, st).knot_table()
    for t_end in (200.0, 430.0, 500.0, 1000.0):
        p = prefix_of(plan, st, t_end)
        whole = joined(p, rest_as_planned(plan, p))
        got = design_program(whole, st).knot_table()
        np.testing.assert_allclose(got[0], knots[0], atol=1e-9)
        np.testing.assert_allclose(got[1], knots[1], atol=1e-12)
    inside_slew = prefix_of(plan, st, 430.0)  # the slew 370..490 s into 120 deg
    assert inside_slew.current == 1 and inside_slew.yaw_rad == pytest.approx(math.radians(120.0))
    assert inside_slew.first_dwell_min_s == 60.0 and inside_slew.window_start_s == pytest.approx(370.0)
    late = prefix_of(plan, st, 1100.0)  # 120 s into the third stop (980..1350 s)
    assert late.current == 2 and late.first_dwell_min_s == 120.0 and late.start_yaw_rad == pytest.approx(
        math.radians(120.0))
    with pytest.raises(calibopt.DesignError, match="nothing is left"):
        prefix_of(plan, st, 1350.0)


def test_the_fits_information_is_the_prefixs_and_the_replan_is_no_worse_than_the_plan(flown):
    """On telemetry of the declared model: the fit's information agrees with the estimator's filter on the prefix
    (the prior is consistent), continuing as planned scores what the whole design scores, and the re-plan is no
    worse; the short prefix's slew model is kept (a stop of a few samples does not make the slew test fire)."""
    _, d, st = flown
    plan = design_of(st, d)
    tel = _prefix_telemetry(st, 1000.0)  # two stops and 20 s of the third
    out = replan_design(st, plan, tel, parallel=False)
    assert out["fit"]["slews"] == "model" and not out["noise"]["re_estimated"]
    p = prefix_of(plan, st, 1000.0)
    i_fit = fit_prefix(tel, st).information
    i_pre = data_information(p, st)
    nat = np.sqrt(np.diag(i_pre))
    assert np.max(np.abs((i_fit - i_pre) / np.outer(nat, nat))) < 0.05
    problem = out["_problem"]
    whole = problem.value(exact_information(plan, st))
    assert out["as_planned"]["criterion"] == pytest.approx(whole, rel=0.05)
    assert out["kept_plan"] or out["replanned"]["criterion"] < out["as_planned"]["criterion"]
    rest = out["_rest"]
    # the design model continues the completed stops' filter state: it scores the whole flight as the exact one does
    plan_rest = rest_as_planned(plan, p)
    model = problem.value(np.array(problem.info_fn(len(plan_rest.yaw_rad), False)(
        plan_rest.yaw_rad, plan_rest.dwell_s, plan_rest.gains, plan_rest.entry_slew_s)))
    assert model == pytest.approx(out["as_planned"]["criterion"], rel=0.08)
    assert rest.start_yaw_rad == pytest.approx(p.start_yaw_rad)
    assert problem.duration_s(rest) <= problem.t_max_s + 1e-9
    assert out["budget"]["remaining_s"] == pytest.approx(1500.0 - p.window_start_s)
    assert abs(math.remainder(rest.yaw_rad[0] - p.yaw_rad, 2 * math.pi)) < 1e-9
    assert rest.dwell_s[0] >= p.first_dwell_min_s


def test_a_prefix_too_short_for_five_combinations_enters_by_its_filter_information(flown):
    """One stop and part of a second cannot determine the five combinations: no estimate, the prefix's information
    from the estimator's filter on its samples, and the rest is still planned to make the whole flight determine
    them."""
    _, d, st = flown
    plan = design_of(st, d)
    out = replan_design(st, plan, _prefix_telemetry(st, 600.0), parallel=False)
    assert out["fit"]["status"] == "not identifiable" and "cannot determine" in out["noise"]["note"]
    assert math.isfinite(out["replanned"]["criterion"])
    assert out["kept_plan"] or out["replanned"]["criterion"] < out["as_planned"]["criterion"]


def test_the_noise_is_re_estimated_where_the_residuals_contradict_it(flown):
    """Telemetry flown with every noise sigma twice the declared: the chi2 test rejects the declared noise and the
    re-estimated scale is 2 to within 10 %; the refit's chi2 per sample is then about 1."""
    _, d, st = flown
    fit = fit_prefix(_prefix_telemetry(st, 1000.0, noise_scale=2.0), st)
    assert fit.noise["re_estimated"] and fit.noise["p_value"] < 1e-3
    assert fit.noise_scale == pytest.approx(2.0, rel=0.1)
    assert fit.noise["refit_chi2_per_sample"] == pytest.approx(1.0, abs=0.15)
    same = fit_prefix(_prefix_telemetry(st, 1000.0), st)
    assert not same.noise["re_estimated"] and same.noise_scale == 1.0


def test_the_replan_command_writes_the_rest_from_the_end_of_the_data(flown, tmp_path):
    _, _, st = flown
    import yaml

    from calibopt.cli import main
    from calibopt.telemetry_csv import write_telemetry

    (tmp_path / "s.yaml").write_text(yaml.safe_dump(STUDY))
    (tmp_path / "design.json").write_text(json.dumps(DESIGN))
    tel = _prefix_telemetry(st, 600.0)
    write_telemetry(tmp_path / "part.csv", tel.t_s, tel.psi_p_rad, tel.eps_rad, tel.mu_rad, tel.lam_rad)
    out = tmp_path / "out"
    rc = main(["replan", str(tmp_path / "s.yaml"), "--design", str(tmp_path / "design.json"), "--telemetry",
               str(tmp_path / "part.csv"), "--out", str(out), "--draws", "4"])
    assert rc == 0
    assert {"design.json", "maneuver.csv", "designed_study.yaml", "replan.json", "mc.csv", "report.html",
            "report.pdf"} <= {p.name for p in out.iterdir()}
    d = read_design(out / "design.json")
    rec = json.loads((out / "design.json").read_text())
    assert rec["replanned_from"]["sha256"] == read_design(tmp_path / "design.json").sha256
    assert rec["prefix"]["telemetry"]["sha256"] and rec["prefix"]["t_replan_s"] == 600.0
    assert not d.edited and d.start_yaw_rad == pytest.approx(0.0) and d.stops_rad[0] == pytest.approx(
        math.radians(120.0))
    import pandas as pd

    table = pd.read_csv(out / "maneuver.csv")
    assert table["t_start_s"].iloc[0] == pytest.approx(600.0) and table["t_end_s"].is_monotonic_increasing
    r = json.loads((out / "replan.json").read_text())
    assert set(r["monte_carlo"]["arms"]) == {"as planned lsq", "re-planned lsq"}
    # the remaining design flies: the study beside it, its stops from the attitude at the end of the data
    flown_rest = with_design(calibopt.load_study(out / "designed_study.yaml", need_maneuver=False), d)
    assert flown_rest.maneuver.stops_rad[0] == pytest.approx(math.radians(120.0))


def test_a_flight_up_to_the_replan_is_the_same_whichever_rest_follows(flown):
    """The counter-based noise and the causal loop: the joined flight's telemetry up to the re-plan's start is the
    planned flight's, sample for sample, so "fly to T1, re-plan, fly on" is one flight."""
    from calibopt.design.adaptive import Truth, fly_draw

    _, d, st = flown
    plan = design_of(st, d)
    p = prefix_of(plan, st, 1000.0)
    other = replace(rest_as_planned(plan, p), yaw_rad=(math.radians(240.0), math.radians(60.0)),
                    dwell_s=(120.0, 100.0))
    a = fly_draw(st, Truth(2.0), plan, 5)
    b = fly_draw(st, Truth(2.0), joined(p, other), 5)
    n = int(np.searchsorted(a.t_s, p.t_current_start_s + 120.0, side="right"))
    assert n > 900 and not np.array_equal(a.eps_rad[n + 200:n + 300], b.eps_rad[n + 200:n + 300])
    np.testing.assert_array_equal(a.eps_rad[:n], b.eps_rad[:n])
    np.testing.assert_array_equal(a.mu_rad[:n], b.mu_rad[:n])


def test_run_replan_at_flies_both_arms_on_the_same_draws(flown, tmp_path):
    """``calibopt run --design D --replan-at T --draws 2 --truth-noise-scale 2``: both arms per draw with the same
    true errors, the re-plan's noise check finding the truth's 2x, the folder's files; bad options one line, exit 2."""
    import yaml

    from calibopt.cli import main

    (tmp_path / "s.yaml").write_text(yaml.safe_dump(STUDY))
    (tmp_path / "design.json").write_text(json.dumps(DESIGN))
    out = tmp_path / "ad"
    rc = main(["run", str(tmp_path / "s.yaml"), "--design", str(tmp_path / "design.json"), "--replan-at", "1000",
               "--draws", "2", "--truth-noise-scale", "2", "--truth-gap", "600,700", "--out", str(out)])
    assert rc == 0
    assert {"results.json", "mc.csv", "design_flown.json", "report.html"} <= {p.name for p in out.iterdir()}
    r = json.loads((out / "results.json").read_text())
    assert r["truth"]["noise_scale"] == 2.0 and r["replan_at_s"] == [1000.0]
    assert r["truth"]["unplanned_gaps_s"] == [[600.0, 700.0]]
    assert r["draw_0"]["replans"][0]["fit"]["n_samples_used"] == 1001 - 100  # the unplanned gap's samples missing
    assert r["fixed"]["n_draws"] + r["fixed"]["n_failed"] == 2 and r["adaptive"]["n_draws"] >= 1
    noise = r["draw_0"]["replans"][0]["noise"]
    assert noise["re_estimated"] and noise["scale"] == pytest.approx(2.0, rel=0.15)
    import pandas as pd

    mc = pd.read_csv(out / "mc.csv")
    for _, g in mc.groupby("draw"):
        assert g["true_ehs_roll_rad"].nunique() == 1 and set(g["arm"]) == {"fixed", "adaptive"}
    assert read_design(out / "design_flown.json").start_yaw_rad == pytest.approx(0.0)
    for bad in (["--replan-at", "0"], ["--replan-at", "900,800"]):
        with pytest.raises(SystemExit) as exc:
            main(["run", str(tmp_path / "s.yaml"), "--design", str(tmp_path / "design.json"), *bad])
        assert exc.value.code == 2
    assert main(["run", str(tmp_path / "s.yaml"), "--draws", "3", "--out", str(tmp_path / "x")]) == 2
    assert main(["run", str(tmp_path / "s.yaml"), "--replan-at", "900", "--out", str(tmp_path / "x")]) == 2
    assert not (tmp_path / "x").exists()


def test_a_rest_may_go_back_the_other_way_round(flown):
    """The re-plan's multistart mirrors its equally spaced start: those rests' yaws decrease from the current stop
    (every slew the negative way), so a rest can return to an attitude the flight has passed; the design model of
    such a rest agrees with its exact score as the ascending ones do."""
    from calibopt.design.optimise import optimise

    _, d, st = flown
    plan = design_of(st, d)
    out = replan_design(st, plan, _prefix_telemetry(st, 1000.0), parallel=False)
    problem = out["_problem"].with_options(slew_robust=False, n_stops_max=3)
    _, starts = optimise(problem, parallel=False)
    down = [r for r in starts if r.start.endswith("descending") and r.status == "Solve_Succeeded"
            and len(r.design.yaw_rad) > 1]
    assert down
    for r in down:
        assert np.all(np.diff(np.array(r.design.yaw_rad)) <= 1e-9)
        assert r.criterion_model == pytest.approx(r.criterion_exact, rel=0.15)
