"""A mission's constraints on the design. Data gaps (``design.data_gaps_s``): windows where the Earth sensor is known
to be blind; the design model loses the share of each sub-step a gap covers (and closes the loop there, the inputs
unknown), the exact information and the Monte Carlo lose the samples, and the optimiser plans for them. Keep-out yaw
ranges (``design.keep_out_yaw_deg``): no stop may sit in them."""

from __future__ import annotations

import math
import re
from dataclasses import replace

import casadi as ca
import numpy as np
import pytest
import yaml
from test_design import STUDY as DESIGN_STUDY

from calibopt import ConfigError, study_from_dict
from calibopt.design.campaign import Arm, _runs, _windows, run_campaign, summarise
from calibopt.design.information import GAP_EDGE_S, recorded_fraction
from calibopt.design.maneuvers import allowed_intervals, design_grid_telemetry, design_program, in_gaps, in_keep_out
from calibopt.design.optimise import optimise
from calibopt.design.problem import SLEW_ROBUST_TOL
from calibopt.design.run import problem_from_study

# the design tests' study (tests/test_design.py) with a longer budget, four stops and two data gaps
STUDY = {**DESIGN_STUDY, "name": "gaps",
         "design": {"t_max_s": 2400.0, "n_stops_min": 4, "n_stops_max": 4, "starts_per_n": 2,
                    "data_gaps_s": [[1000, 1300], [300, 500]]},
         "monte_carlo": {"draws": 40, "chunk": 20}}
GAPS = ((300.0, 500.0), (1000.0, 1300.0))


@pytest.fixture(scope="module")
def gapped():
    return study_from_dict(STUDY, need_maneuver=False)


@pytest.fixture(scope="module")
def nominal(gapped):
    return replace(gapped, design=replace(gapped.design, data_gaps_s=()))


def test_the_gaps_are_read_sorted_and_merged_and_bad_ones_named():
    st = study_from_dict({**STUDY, "design": {**STUDY["design"], "data_gaps_s": [[900, 1000], [100, 200],
                                                                                [950, 1100]]}},
                         need_maneuver=False)
    assert st.design.data_gaps_s == ((100.0, 200.0), (900.0, 1100.0))
    for gaps, where, what in (([[500, 400]], "design.data_gaps_s[0]", "start < end"),
                              ([[-5, 10]], "design.data_gaps_s[0]", "start < end"),
                              ([300, 500], "design.data_gaps_s[0]", "expected \\[start, end\\]"),
                              ("300-500", "design.data_gaps_s", "expected a list")):
        with pytest.raises(ConfigError, match=f"{re.escape(where)}.*{what}"):
            study_from_dict({**STUDY, "design": {**STUDY["design"], "data_gaps_s": gaps}}, need_maneuver=False)
    # infeasible with the budget: a one-line error before the optimisation
    for gaps, match in (([[2400, 2500]], "at or after the end of the budget"),
                        ([[0, 2300]], "leave 100 s of the 2400 s budget recorded")):
        st = study_from_dict({**STUDY, "design": {**STUDY["design"], "data_gaps_s": gaps}}, need_maneuver=False)
        with pytest.raises(ConfigError, match=match):
            problem_from_study(st)


def test_recorded_fraction_is_the_share_of_each_sub_step_outside_the_gaps():
    """Against a count on a 0.01 s grid: equal to within the rounded edges (GAP_EDGE_S over h)."""
    t0, h, n = 250.0, 37.0, 30
    f = np.array(recorded_fraction(t0, h, n, GAPS)).ravel()
    for j in range(n):
        t = t0 + j * h + (np.arange(3700) + 0.5) * h / 3700
        exact = 1.0 - in_gaps(t, GAPS).mean()
        assert f[j] == pytest.approx(max(exact, 0.0), abs=0.6 * GAP_EDGE_S / h + 1e-9)
    assert np.all(f > 0) and np.all(f <= 1)
    assert np.array_equal(np.array(recorded_fraction(t0, h, n, ())), np.ones((1, n)))
    # smooth in a design variable: the derivative of a sub-step's fraction as its start crosses a gap's edge
    x = ca.MX.sym("x")
    d = ca.Function("d", [x], [ca.jacobian(recorded_fraction(x, 20.0, 1, GAPS), x)])
    slopes = [float(d(v)) for v in np.linspace(270.0, 300.0, 61)]
    assert max(abs(a - b) for a, b in zip(slopes, slopes[1:])) < 0.02  # no jump: continuous as it crosses


def test_the_design_model_with_gaps_agrees_with_the_exact_information(gapped, nominal):
    """The continuous model's criterion with gaps against the estimator's own filter on the flown grid with the
    gap samples missing: the same 5 % as without gaps, and both lose about the same to the gaps."""
    pg, p0 = problem_from_study(gapped), problem_from_study(nominal)
    for d in (pg.four_position(), pg.design(np.radians([-30.0, 60.0, 170.0, 290.0]), (200.0, 600.0, 700.0, 500.0),
                                             pg.operational_gains)):
        d = pg.finalised(d)
        n = len(d.yaw_rad)
        model = pg.value(np.array(pg.info_fn(n, False)(d.yaw_rad, d.dwell_s, d.gains, d.entry_slew_s)))
        exact = pg.score(d)
        assert model == pytest.approx(exact, rel=0.08)
        loss_model = model / p0.value(np.array(p0.info_fn(n, False)(d.yaw_rad, d.dwell_s, d.gains, 0.0)))
        loss_exact = exact / p0.score(d)
        assert loss_exact > 1.2 and loss_model == pytest.approx(loss_exact, rel=0.08)
    # the exact information's grid has no sample in a gap, and every other sample
    fp = pg.four_position()
    tel = design_grid_telemetry(fp, gapped)
    full = design_grid_telemetry(fp, nominal)
    prog = design_program(fp, gapped)
    t_win = full.t_s - prog.t0_s + fp.entry_slew_s
    assert tel.t_s.size == full.t_s.size - in_gaps(t_win, GAPS).sum()
    assert not in_gaps(tel.t_s - prog.t0_s + fp.entry_slew_s, GAPS).any()


def test_the_optimiser_plans_for_the_gaps(gapped, nominal):
    """The design made for the gaps is better, flown with the gaps, than the design made without them (exact
    criterion, both in the same budget, the pure criterion: design.slew_robust false) and than the four-position
    maneuver; with slew_robust (the default) its stops alone stay within the bound of the four-position maneuver's
    flown with the same gaps."""
    pg, p0 = problem_from_study(gapped), problem_from_study(nominal)
    free_g, free_0 = pg.with_options(slew_robust=False), p0.with_options(slew_robust=False)
    best_g, _ = optimise(free_g)
    best_0, _ = optimise(free_0)
    assert pg.duration_s(best_g) <= pg.t_max_s + 1e-9 and min(best_g.dwell_s) >= pg.min_dwell_s - 1e-9
    assert free_g.score(best_g) < 0.9 * free_g.score(best_0)
    assert free_g.score(best_g) < 0.9 * free_g.score(pg.four_position())
    robust, _ = optimise(pg)
    ratio = pg.stops_excess(robust) / pg.stops_excess(pg.four_position())
    assert np.all(ratio <= SLEW_ROBUST_TOL) and pg.score(robust) < pg.score(pg.four_position())


def test_the_monte_carlo_loses_the_gap_samples_and_matches_the_prediction(gapped):
    """Every arm's telemetry misses the gap samples (closed forms: their windows skip them); the lsq RMS over 40
    draws against the exact prediction with the gaps, within the 95 % interval's width."""
    pg = problem_from_study(gapped)
    fp = pg.four_position()
    prog = design_program(fp, gapped)
    rec = ~in_gaps(prog.times_s() + fp.entry_slew_s, GAPS)
    wins, labels, parts = _windows(prog, rec)
    for (a, b) in wins:
        assert rec[a:b].all()  # no window step inside a gap
    assert sum(len(p) for p in parts) == len(wins) and all(len(p) <= 2 for p in parts)
    assert _runs(np.array([True, True, False, True, False, False, True]), 0, 7) == [(0, 2), (3, 4), (6, 7)]
    df = run_campaign(gapped, [Arm("four-position closed form", fp, "four-position"),
                               Arm("four-position lsq", fp, "lsq")], 40, "local")
    s = summarise(df)
    assert s["four-position lsq"].n_failed_fits == 0 and s["four-position closed form"].n_draws_attempted == 40
    cov = np.linalg.inv(pg.exact(fp))
    pred = np.sqrt(np.diag(pg.S @ cov @ pg.S.T))
    got = np.array([s["four-position lsq"].rms_rad[ax] for ax in ("roll", "yaw", "pitch")])
    assert np.all(np.abs(got / pred - 1) < 0.35), got / pred


def test_a_gap_over_a_whole_four_position_stop_is_one_line_before_the_design(tmp_path):
    from calibopt.cli import main

    d = {**STUDY, "design": {**STUDY["design"], "data_gaps_s": [[0, 560]]}}
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(d))
    assert main(["design", str(tmp_path / "s.yaml"), "--out", str(tmp_path / "o")]) == 2
    assert not (tmp_path / "o").exists()


@pytest.mark.slow  # 14 s: a whole design study with its report
def test_a_design_records_its_gaps_and_draws_them(tmp_path):
    import json

    from calibopt.cli import main

    d = {**STUDY, "design": {**STUDY["design"], "starts_per_n": 1}, "monte_carlo": {"draws": 4, "chunk": 2}}
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(d))
    assert main(["design", str(tmp_path / "s.yaml"), "--out", str(tmp_path / "o"), "--no-gm-variant"]) == 0
    dj = json.loads((tmp_path / "o" / "design.json").read_text())
    assert dj["data_gaps_s"] == [list(g) for g in GAPS]
    assert "Data gaps (Earth sensor blind" in (tmp_path / "o" / "report.html").read_text()
    assert math.isfinite(dj["criterion"]["value"])


KEEP_OUT = [[60, 120], [350, 10]]


def test_keep_out_ranges_are_read_as_arcs_and_bad_ones_named():
    st = study_from_dict({**STUDY, "design": {**STUDY["design"], "keep_out_yaw_deg": KEEP_OUT}}, need_maneuver=False)
    np.testing.assert_allclose(np.degrees(st.design.keep_out_yaw_rad), [[60, 60], [350, 20]])
    for bad, match in (([[60, 60]], "empty or the whole circle"), ([[1000, 10]], "more than two turns"),
                       ([60, 120], "expected \\[from, to\\]"), ("60-120", "expected a list")):
        with pytest.raises(ConfigError, match=f"design.keep_out_yaw_deg.*{match}"):
            study_from_dict({**STUDY, "design": {**STUDY["design"], "keep_out_yaw_deg": bad}}, need_maneuver=False)
    every = study_from_dict({**STUDY, "design": {**STUDY["design"], "keep_out_yaw_deg": [[0, 200], [180, 10]]}},
                            need_maneuver=False)
    with pytest.raises(ConfigError, match="cover every yaw"):
        problem_from_study(every)


def test_the_allowed_intervals_are_the_complement_of_the_keep_outs():
    ko = tuple((math.radians(a % 360), math.radians((b - a) % 360)) for a, b in KEEP_OUT)
    iv = allowed_intervals(ko)
    grid = np.linspace(-math.pi, 3 * math.pi, 4001)
    inside = np.array([any(a <= y <= b for a, b in iv) for y in grid])
    kept = np.array([not in_keep_out(y, ko) for y in grid])
    assert np.array_equal(inside, kept)
    np.testing.assert_allclose(np.degrees(iv[1]), [10, 60])
    assert allowed_intervals(()) == [(-math.pi, 3 * math.pi)]


def test_the_design_keeps_every_stop_out_and_is_flown_so(nominal):
    """Every accepted start, and the maneuver flown from the chosen design (its program's stops), outside the
    keep-outs; the design still beats every flyable symmetric design of the sweep."""
    from calibopt.design.maneuvers import fitted, symmetric_designs

    st = replace(nominal, design=replace(nominal.design, keep_out_yaw_rad=tuple(
        (math.radians(a % 360), math.radians((b - a) % 360)) for a, b in KEEP_OUT)))
    p = problem_from_study(st)
    best, starts = optimise(p)
    ko = p.keep_out_yaw_rad
    for r in starts:
        if r.success:
            assert not any(in_keep_out(y, ko) for y in r.design.yaw_rad), np.degrees(r.design.yaw_rad)
    prog = design_program(best, st)
    for s in prog.stop_segments():
        assert not in_keep_out(s.yaw_start_rad, ko) and s.yaw_start_rad == s.yaw_end_rad
    # the four-position maneuver turned to clear them (30, 125, 210, 300 deg; the symmetric designs all stop at 0)
    turned = fitted(p.design(np.radians([30.0, 125.0, 210.0, 300.0]), [1.0] * 4, p.operational_gains), p, st)
    turned = fitted(replace(turned, dwell_s=((p.t_max_s - turned.total_time_s + 4) / 4,) * 4), p, st)
    assert not any(in_keep_out(y, ko) for y in turned.yaw_rad)
    assert not [d for d in symmetric_designs(p) if not any(in_keep_out(y, ko) for y in d.yaw_rad)]
    assert p.score(best) < p.score(turned)


def test_gaps_in_utc_are_counted_from_the_window_s_first_command_leap_seconds_included():
    """``design.data_gaps_utc`` with ``maneuver.start_utc``: SI seconds from the window's start (the leap second
    at the end of 2016 counts), merged with ``data_gaps_s``; the part before the window dropped."""
    d = {**STUDY, "maneuver": {**STUDY["maneuver"], "start_utc": "2016-12-31T23:55:00Z"},
         "design": {**STUDY["design"], "data_gaps_s": [[100, 200]],
                    "data_gaps_utc": [["2016-12-31T23:59:00Z", "2017-01-01T00:01:00Z"],
                                      ["2016-12-31T23:50:00Z", "2016-12-31T23:56:00Z"]]}}
    assert study_from_dict(d, need_maneuver=False).design.data_gaps_s == ((0.0, 60.0), (100.0, 200.0),
                                                                          (240.0, 361.0))
    with pytest.raises(ConfigError, match="design.data_gaps_utc: needs maneuver.start_utc"):
        study_from_dict({**STUDY, "design": {**STUDY["design"], "data_gaps_utc": d["design"]["data_gaps_utc"]}},
                        need_maneuver=False)
    with pytest.raises(ConfigError, match=re.escape("design.data_gaps_utc[0]") + ".*start < end"):
        study_from_dict({**d, "design": {**d["design"], "data_gaps_utc": [["2017-01-01T00:01:00Z",
                                                                          "2017-01-01T00:00:00Z"]]}},
                        need_maneuver=False)


def test_a_prediction_the_monte_carlo_contradicts_is_flagged():
    """The design study says when an arm's Monte Carlo RMS and its exact prediction disagree beyond the draws' 95 %
    interval (widened by 20 %), as it does for failed draws: such a prediction is not to be relied on."""
    from calibopt.design.campaign import prediction_flags, rms_interval
    from calibopt.results import ArmSummary

    def arm(rms):
        return ArmSummary("lsq", None, 200, 0, 200, 0.0, {}, dict(zip(("roll", "yaw", "pitch"), rms)),
                          {ax: rms_interval(r, 200) for ax, r in zip(("roll", "yaw", "pitch"), rms)}, {})

    mc = {"agrees": arm((1e-4, 2e-4, 1e-4)), "does not": arm((1e-4, 2e-4, 3e-4))}
    pred = {"agrees": {"roll": 1.05e-4, "yaw": 1.9e-4, "pitch": 0.97e-4},
            "does not": {"roll": 1.0e-4, "yaw": 2.0e-4, "pitch": 1.0e-4}}
    (flag,) = prediction_flags(mc, pred)
    assert flag.startswith("does not:") and "pitch x3.00" in flag and "roll" not in flag


def test_slew_delta_turns_the_way_it_is_told_and_crossings_are_found():
    from calibopt.choices import SlewDirection as D
    from calibopt.design.maneuvers import crosses_keep_out, route
    from calibopt.sim.program import slew_delta

    r = math.radians
    assert slew_delta(r(150), r(30)) == pytest.approx(r(120))
    assert slew_delta(r(150), r(30), D.NEGATIVE) == pytest.approx(r(-240))
    assert slew_delta(r(30), r(150), D.POSITIVE) == pytest.approx(r(240))
    assert slew_delta(r(30), r(30), D.POSITIVE) == 0.0
    ko = ((r(60), r(60)),)  # 60-120 deg
    assert crosses_keep_out(r(30), r(120), ko) and not crosses_keep_out(r(30), r(-240), ko)
    assert not crosses_keep_out(r(0), r(60), ko)  # to its edge: not through it
    assert crosses_keep_out(r(350), r(80), ko)  # across 0 deg into it
    assert route(r(30), r(150), ko) is D.NEGATIVE and route(r(150), r(30), ko) is D.POSITIVE
    assert route(r(130), r(200), ko) is D.SHORTEST
    two = ((r(60), r(60)), (r(200), r(20)))  # 150 deg and 250 deg lie in different sectors: both ways cross
    assert route(r(150), r(250), two) is None


def test_with_keep_out_slews_no_stop_and_no_slew_passes_a_keep_out_as_flown_and_exported(nominal, tmp_path):
    """``design.keep_out_slews``: the design keeps its slews (entry and exit too) out of the ranges, turning the
    long way round where the short way crosses one; the flown program (every slew of it), the exported command
    table read back, and the designed study flown by ``calibopt run`` all keep out; the directions are recorded."""
    from calibopt.design.maneuvers import crosses_keep_out, slews_in_keep_out
    from calibopt.ops.commands import plan, read_table, table

    st = replace(nominal, design=replace(nominal.design, keep_out_slews=True,
                                         keep_out_yaw_rad=((math.radians(60.0), math.radians(60.0)),)))
    p = problem_from_study(st)
    assert p.keep_out_slews
    best, starts = optimise(p)
    ko = p.keep_out_yaw_rad
    for r in starts:
        if r.success:
            assert not slews_in_keep_out(r.design, ko) and not any(in_keep_out(y, ko) for y in r.design.yaw_rad)
    for d in (best, p.design(np.radians([30.0, 150.0, 250.0]), [300.0] * 3, p.operational_gains)):
        # the optimum, and a maneuver with stops on both sides of the keep-out (its 30 -> 150 deg slew must turn
        # the long way round, -240 deg)
        prog = design_program(d, st)
        for s in prog.segments:
            assert not crosses_keep_out(s.yaw_start_rad, s.yaw_end_rad - s.yaw_start_rad, ko), s
        # the command table (entry and exit slews included), read back as the estimator reads it
        man = d.maneuver()
        cp = plan(man, st.simulation.dt_s, st.sample_grid.steps_per_sample, man.start_yaw_rad, man.end_yaw_rad)
        tab = table(cp)
        assert set(tab[tab.kind == "slew"].direction) <= {"positive", "negative"}
        assert set(tab[tab.kind == "stop"].direction) == {""}
        path = tmp_path / "maneuver.csv"
        tab.to_csv(path, index=False, float_format="%.15g")
        kt, ky = read_table(path)
        np.testing.assert_allclose(ky, cp.knots()[1], atol=1e-9)
        for a, b in zip(ky[:-1], ky[1:]):
            assert not crosses_keep_out(a, b - a, ko)
    assert [x.value for x in d.directions] == ["shortest", "negative", "shortest"]
    assert np.degrees(ky[3] - ky[2]) == pytest.approx(-240.0)  # the 30 -> 150 deg slew, the long way
    best = d
    # as a design file and a study record: the directions survive the round trip
    from calibopt.design.export import design_from_mapping, designed_study

    f = design_from_mapping({**best.as_dict(), "total_time_s": best.total_time_s})
    assert f.directions == best.directions and f.exit_direction == best.exit_direction
    # the command table operations get from the design file (calibopt maneuver, the design folder's maneuver.csv)
    from calibopt.ops.maneuver import export_design

    exported = export_design(f, st).table
    long_way = exported[(exported.kind == "slew") & (exported.direction == "negative")]
    assert len(long_way) == 1 and (long_way.t_end_s - long_way.t_start_s).iloc[0] == pytest.approx(240.0 / 1.0)
    flown = study_from_dict(designed_study(st.raw, man), need_maneuver=True)
    assert flown.maneuver.slew_directions == best.directions
    assert flown.maneuver.exit_direction == best.exit_direction


def test_keep_out_slews_that_no_maneuver_can_meet_are_one_line_before_the_design():
    base = {**STUDY, "design": {**STUDY["design"], "data_gaps_s": [], "keep_out_slews": True}}
    for ko, man, match in (([[-20, 20]], {}, "entry attitude 0 deg .* inside a keep-out"),
                           ([[60, 120], [200, 220]], {"end_yaw_deg": 150.0}, "lie between different keep-out")):
        d = {**base, "design": {**base["design"], "keep_out_yaw_deg": ko},
             "maneuver": {**STUDY.get("maneuver", {}), **man}}
        with pytest.raises(ConfigError, match=match):
            problem_from_study(study_from_dict(d, need_maneuver=False))


def test_a_design_with_an_acceleration_limit_fits_its_profiled_slews_into_the_budget(nominal):
    """``maneuver.slew_acceleration``: the design's budget holds every slew's trapezoid or triangle (the NLP counts
    ``rate / accel`` per slew, the design as flown is fitted exactly); the flown program's slews are the profiles;
    the design file records the limit and its command table reads back the profiles."""
    from calibopt.design.maneuvers import window_s
    from calibopt.sim.program import slew_duration_s

    acc = math.radians(0.05)
    st = replace(nominal, maneuver=replace(nominal.maneuver, slew_acceleration_rad_s2=acc))
    p = problem_from_study(st)
    best, starts = optimise(p)
    assert best.slew_acceleration_rad_s2 == acc
    assert window_s(best, st) <= p.t_max_s + 1e-9 and best.total_time_s <= p.t_max_s + 1e-9
    prog = design_program(best, st)
    slews = [s for s in prog.segments if s.kind == "slew"]
    assert [s.t_end_s - s.t_start_s for s in slews] == pytest.approx(
        [slew_duration_s(s.yaw_end_rad - s.yaw_start_rad, p.slew_rate_rad_s, acc) for s in slews])
    assert len(prog.knots) == 3 and max(abs(a) for a in prog.knots[2]) == pytest.approx(acc)
    d = best.as_dict()
    assert d["slew_acceleration_deg_s2"] == pytest.approx(0.05)
    from calibopt.design.export import design_from_mapping

    f = design_from_mapping({**d, "total_time_s": best.total_time_s})
    assert f.slew_acceleration_rad_s2 == pytest.approx(acc) and f.maneuver(st).slew_acceleration_rad_s2 == acc
    from calibopt.ops.maneuver import export_design

    tab = export_design(f, st).table
    slews = tab[tab.kind == "slew"]
    assert np.allclose(slews.accel_deg_s2, 0.05) and (tab.t_end_s.iloc[-1] - tab.t_start_s.iloc[0]
                                                      == pytest.approx(best.total_time_s, abs=1.0))


def test_the_designed_study_drops_an_averaging_window_longer_than_a_dwell_of_the_design():
    """A design with a 60 s stop flown by a study whose only calibration setting is a 300 s window: the designed
    study leaves the window out (the stop averages take the second half of each stop) and runs as it is."""
    from calibopt.design.export import designed_study
    from calibopt.sections import Maneuver

    raw = {**DESIGN_STUDY, "calibration": {"window_s": 300.0}}
    out = designed_study(raw, Maneuver((0.0, 1.5), (60.0, 600.0), math.radians(1.0)))
    assert "calibration" not in out
    study_from_dict(out)


def test_the_design_model_flies_the_profiled_slews_of_an_acceleration_limit(nominal):
    """With ``maneuver.slew_acceleration`` the design model's slews are the trapezoids and triangles flown (yaw and
    rate at each sub-step, the duration with ``rate / accel`` more): its criterion agrees with the exact information
    (the estimator's filter on the profiled program) as closely as without a limit, and closer than slews at the
    rate limit throughout would."""
    from calibopt.design.information import slew_time_s
    from calibopt.sim.program import slew_duration_s

    for d_deg in (2.0, 10.0, 120.0):  # a triangle, the corner, a trapezoid
        d = math.radians(d_deg)
        acc, rate = math.radians(0.01), math.radians(1.0)
        assert float(slew_time_s(ca.DM(d), rate, acc)) == pytest.approx(slew_duration_s(d, rate, acc), rel=1e-9)
    acc = math.radians(0.01)
    st = replace(nominal, maneuver=replace(nominal.maneuver, slew_acceleration_rad_s2=acc))
    p = problem_from_study(st)
    flat = replace(p, slew_acceleration_rad_s2=None)
    for d in (p.four_position(), p.design(np.radians([-30.0, 60.0, 170.0, 290.0]), (200.0, 500.0, 600.0, 400.0),
                                          p.operational_gains)):
        d = p.finalised(d)
        n = len(d.yaw_rad)
        exact = p.score(d)
        model = p.value(np.array(p.info_fn(n, False)(d.yaw_rad, d.dwell_s, d.gains, d.entry_slew_s)))
        at_rate = p.value(np.array(flat.info_fn(n, False)(d.yaw_rad, d.dwell_s, d.gains, d.entry_slew_s)))
        assert model == pytest.approx(exact, rel=0.06)
        assert abs(model / exact - 1) < abs(at_rate / exact - 1)
