"""Robust designs over a declared prior (``design.robust: expected | worst`` with ``design.uncertain``): the model
set, the loop and noise variations it applies, the combined criterion, the optimiser, and the config's errors."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from test_design import STUDY as DESIGN_STUDY

from calibopt import study_from_dict
from calibopt.choices import RobustMode
from calibopt.design.maneuvers import four_position_design
from calibopt.design.optimise import optimise
from calibopt.design.run import problem_from_study
from calibopt.design.scenarios import NOMINAL, Scenario, draw_model, loop_varied, scenario_set
from calibopt.errors import ConfigError
from calibopt.sections import Uncertainty

# the design tests' study, with four stops
STUDY = {**DESIGN_STUDY, "design": {**DESIGN_STUDY["design"], "n_stops_min": 4, "n_stops_max": 4}}


def _study(**design):
    return study_from_dict({**STUDY, "design": {**STUDY["design"], **design}}, need_maneuver=False)


def test_the_expected_set_is_the_gauss_legendre_mean_of_the_prior():
    u = Uncertainty(noise_scale=(0.5, 2.0), gyro_scale_factor=3e-4)
    ss = scenario_set(RobustMode.EXPECTED, u, declared_sf_prior=0.0)
    assert len(ss) == 9 and sum(s.weight for s in ss) == pytest.approx(1.0, abs=1e-15)
    # the tensor 3-point rule is exact for degree 5 per range: E[k^4 s^2] over the uniform prior
    got = sum(s.weight * s.noise_scale**4 * s.scale_factor_prior**2 for s in ss)
    e_k4 = (2.0**5 - 0.5**5) / (5 * 1.5)
    e_s2 = (3e-4) ** 2 / 3
    assert got == pytest.approx(e_k4 * e_s2, rel=1e-12)
    assert all(0.5 <= s.noise_scale <= 2.0 and 0 <= s.scale_factor_prior <= 3e-4 for s in ss)


def test_the_worst_set_is_the_nominal_model_and_the_extremes():
    two = scenario_set(RobustMode.WORST, Uncertainty(noise_scale=(0.7, 2.0), gyro_scale_factor=3e-4))
    assert two[0] == Scenario(weight=0.2) and len(two) == 5  # nominal + the four corners
    assert {(s.noise_scale, s.scale_factor_prior) for s in two[1:]} == {(0.7, 0.0), (0.7, 3e-4), (2.0, 0.0),
                                                                         (2.0, 3e-4)}
    four = scenario_set(RobustMode.WORST, Uncertainty((0.7, 2.0), 3e-4, 0.3, 0.2))
    assert len(four) == 9 and replace(four[0], weight=1.0) == NOMINAL  # nominal + both ends of each range
    assert sorted(s.natural_frequency_factor for s in four) == pytest.approx([0.7] + [1.0] * 7 + [1.3])
    assert scenario_set(None, Uncertainty((0.7, 2.0))) == (NOMINAL,)


def test_the_sampled_set_covers_four_ranges_and_follows_the_seed():
    u = Uncertainty((0.7, 2.0), 3e-4, 0.3, 0.2)
    a, b, c = (scenario_set(RobustMode.EXPECTED, u, seed=s) for s in (1, 1, 2))
    assert a == b and a != c and len(a) == 9
    assert sum(s.weight for s in a) == pytest.approx(1.0)
    f = np.array([s.natural_frequency_factor for s in a])
    # a Latin hypercube: one sample in each ninth of every range
    assert sorted(np.floor((f - 0.7) / 0.6 * 9).astype(int)) == list(range(9))


def test_the_loop_varies_by_its_natural_frequency_and_damping():
    st = study_from_dict({**STUDY, "gyrocompass": {**STUDY["gyrocompass"], "stabilisation": {
        "mode": "second_order", "natural_frequency_rad_s": 0.15, "damping": 0.8}}}, need_maneuver=False)
    lv = loop_varied(st.loop, 1.3, 0.8)
    # tau Delta'' + Delta' + K Delta: wn^2 = K / tau, 2 zeta wn = 1 / tau
    wn = math.sqrt(lv.stab_attitude_gain_1_s / lv.stab_time_constant_s)
    assert wn == pytest.approx(0.15 * 1.3, rel=1e-14)
    assert 1 / (2 * wn * lv.stab_time_constant_s) == pytest.approx(0.8 * 0.8, rel=1e-14)
    with pytest.raises(ValueError, match="ideal loop"):
        loop_varied(_study().loop, 1.1, 1.0)


def test_a_noise_scale_scales_the_exact_information_by_one_over_k_squared():
    st = _study(robust="worst", uncertain={"noise_scale": [0.5, 2.0]})
    prob = problem_from_study(st)
    d = four_position_design(prob)
    i1 = prob.exact(d)
    i2 = prob.exact(d, Scenario(noise_scale=2.0))
    np.testing.assert_allclose(i2, i1 / 4.0, rtol=1e-9)
    values = prob.scenario_values(d)  # nominal, then the ends of the range: the criterion scales by k^2
    assert values == pytest.approx([values[0], values[0] / 4, 4 * values[0]], rel=1e-9)
    assert prob.score(d) == max(values)


def test_the_expected_score_is_the_weighted_mean_and_a_scale_factor_prior_costs_information():
    st = _study(robust="expected", uncertain={"gyro_scale_factor_ppm": 500})
    prob = problem_from_study(st)
    d = four_position_design(prob)
    values = prob.scenario_values(d)
    assert prob.score(d) == pytest.approx(sum(s.weight * v for s, v in zip(prob.scenarios, values)), rel=1e-14)
    assert values == sorted(values) and values[-1] > values[0]  # carrying scale factors loses information
    assert prob.nominal().score(d) < prob.score(d)


def test_the_models_share_one_information_in_the_design_model_and_in_the_exact_one():
    """The models of a noise x scale-factor prior: one raw information with each model's 1 / k^2 and prior applied
    equals each model's own information, in the design model (CasADi, the NLP's) and exactly (the estimator's filter,
    one pass for them all), to 1e-9."""
    import casadi as ca

    st = _study(robust="expected", uncertain={"noise_scale": [0.7, 2.0], "gyro_scale_factor_ppm": 400})
    prob = problem_from_study(st)
    d = four_position_design(prob)
    scen = prob.scenarios
    assert len(scen) == 9 and len({(sc.noise_scale, sc.scale_factor_prior) for sc in scen}) == 9
    shared = prob.exact_all(d, scen)
    for sc, info in zip(scen, shared):
        own = prob.exact(d, sc)
        np.testing.assert_allclose(info, own, rtol=1e-9, atol=1e-9 * np.abs(own).max())
    args = (ca.DM(d.yaw_rad), ca.DM(d.dwell_s), ca.DM(d.gains), d.entry_slew_s)
    models = [Scenario(noise_scale=sc.noise_scale, scale_factor_prior=sc.scale_factor_prior) for sc in scen]
    for sc, info in zip(models, prob.model_informations(4, False, models, args)):
        own = np.array(prob.info_fn(4, False, sc)(*args))
        np.testing.assert_allclose(np.array(ca.evalf(info)), own, rtol=1e-8, atol=1e-9 * np.abs(own).max())


def test_the_robust_optimum_is_no_worse_in_the_worst_case_than_the_nominal_optimum():
    st = _study(robust="worst", uncertain={"noise_scale": [0.7, 2.0], "gyro_scale_factor_ppm": 500})
    prob = problem_from_study(st)
    robust, _ = optimise(prob)
    nominal, _ = optimise(prob.nominal())
    assert prob.score(robust) <= prob.score(nominal) * (1 + 1e-6)
    assert prob.nominal().score(nominal) <= prob.nominal().score(robust) * (1 + 1e-6)
    fp = four_position_design(prob)
    assert prob.score(robust) < prob.score(fp)


@pytest.mark.parametrize("design, field", [
    ({"robust": "expected"}, "design.robust"),
    ({"uncertain": {"noise_scale": [0.7, 2.0]}}, "design.uncertain"),
    ({"robust": "worst", "uncertain": {"noise_scale": [2.0, 0.7]}}, "design.uncertain.noise_scale"),
    ({"robust": "worst", "uncertain": {"loop_damping_percent": 20}}, "design.uncertain.loop_damping_percent"),
    ({"robust": "worst", "uncertain": {"loop_natural_frequency_percent": 100}},
     "design.uncertain.loop_natural_frequency_percent"),
    ({"robust": "worst", "uncertain": {"noise_scale": [0.7, 2.0]}, "robust_noise_scales": [1, 2]},
     "design.robust_noise_scales"),
    ({"robust": "sometimes", "uncertain": {"noise_scale": [0.7, 2.0]}}, "design.robust"),
])
def test_a_bad_robust_section_names_the_field(design, field):
    with pytest.raises(ConfigError) as exc:
        _study(**design)
    assert str(exc.value).startswith(field) or field in str(exc.value)


def test_a_robust_design_study_reports_the_three_designs_in_every_model(tmp_path):
    import json

    import yaml

    from calibopt.cli import main

    d = {**STUDY, "design": {**STUDY["design"], "starts_per_n": 1, "robust": "expected",
                             "uncertain": {"noise_scale": [0.7, 2.0], "gyro_scale_factor_ppm": 100}},
         "monte_carlo": {"draws": 4, "chunk": 2}}
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(d))
    out = tmp_path / "out"
    assert main(["design", str(p), "--out", str(out), "--no-gm-variant"]) == 0
    rb = json.loads((out / "results.json").read_text())["variants"]["realistic"]["robust"]
    assert rb["mode"] == "expected" and len(rb["models"]) == 9
    assert rb["uncertain"] == {"noise_scale": [0.7, 2.0], "gyro_scale_factor_ppm": 100.0}
    des = rb["designs"]
    assert set(des) == {"robust", "optimised", "four-position"}
    for x in des.values():  # the expectation is the weighted mean of the per-model values
        assert x["expected"] == pytest.approx(sum(m["weight"] * v for m, v in zip(rb["models"], x["per_model"])))
        assert x["nominal"] <= x["worst"] and x["expected"] <= x["worst"]
    assert des["robust"]["expected"] <= des["optimised"]["expected"] * (1 + 1e-6)
    # each optimum is local (one start per stop count here): the nominal one within 1 % of the best nominal value
    assert des["optimised"]["nominal"] <= des["robust"]["nominal"] * 1.01
    assert des["robust"]["expected"] < des["four-position"]["expected"]
    html = (out / "report.html").read_text()
    assert "Robust design (expected" in html and "optimised (declared model)" in html
    # the Monte Carlo with the truth from the prior: the same instrument errors per draw, other noise and models
    mp = rb["monte_carlo_prior"]
    assert set(mp["predicted_rms_rad"]) == {"four-position lsq", "optimised lsq"}
    assert mp["monte_carlo"]["optimised lsq"]["n_draws"] == 4 and "truth drawn from the prior" in html
    import pandas as pd

    mc = pd.read_csv(out / "mc.csv")
    a = mc[(mc.variant == "realistic") & (mc.arm == "optimised lsq")].set_index("draw")
    b = mc[(mc.variant == "prior") & (mc.arm == "optimised lsq")].set_index("draw")
    assert len(b) == 4
    np.testing.assert_array_equal(a["true_ehs_roll_rad"], b["true_ehs_roll_rad"])
    assert not np.allclose(a["est_ehs_roll_rad"], b["est_ehs_roll_rad"], rtol=1e-6, atol=0)


def test_a_draws_model_comes_from_the_prior_and_its_own_stream():
    u = Uncertainty((0.7, 2.0), 3e-4, 0.3, 0.2)
    models = [draw_model(u, 1e-4, 7, i) for i in range(200)]
    assert draw_model(u, 1e-4, 7, 3) == models[3] and models[3] != models[4]
    k = np.array([m.noise_scale for m in models])
    sf = np.array([m.scale_factor_prior for m in models])
    wn = np.array([m.natural_frequency_factor for m in models])
    assert k.min() >= 0.7 and k.max() <= 2.0 and sf.min() >= 1e-4 and sf.max() <= 3e-4
    assert wn.min() >= 0.7 and wn.max() <= 1.3 and abs(k.mean() - 1.35) < 0.1  # uniform: mean mid-range
    assert all(m.weight == 1.0 and m.damping_factor != 1.0 for m in models)
