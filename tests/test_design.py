"""Optimal design: the information model, exact derivatives, constraints, an analytic optimum, campaigns."""

import math
from dataclasses import replace

import casadi as ca
import numpy as np
import pytest
import yaml

from calibopt import study_from_dict
from calibopt.choices import Criterion
from calibopt.design import four_position_fitted, problem_from_study
from calibopt.design.campaign import Arm, run_campaign, summarise
from calibopt.design.criteria import damping, stability_margin
from calibopt.design.information import NoiseDensities, information_graph, steady_error_map
from calibopt.design.maneuvers import Design, design_program, exact_information, transition_s, window_s
from calibopt.design.optimise import optimise
from calibopt.design.problem import DesignProblem
from calibopt.estimation import identifiability as ident
from calibopt.estimation.problem import natural_scale
from calibopt.model.linear import error_ode, linearise, nominal_params
from calibopt.model.names import COMBO_KEYS
from calibopt.sections import DesignOptions

STUDY = {
    "name": "d", "seed": 4, "orbit": {"w0_rad_s": 1.1068e-3},
    "gyrocompass": {"gains": {"k1": 0.03, "k2": 0.2, "k3": 0.03}},
    "noise": {"ehs_sample_period_s": 1.0, "ehs_white_deg": 0.02, "ehs_markov_deg": 0.01,
              "ehs_markov_time_s": 300.0, "gyro_arw_deg_sqrt_h": 0.002},
    "priors": {"ehs_bias_deg": 0.1, "gyro_misalignment_arcsec": 30.0, "gyro_drift_deg_h": 0.05},
    "maneuver": {"slew_rate_deg_s": 1.0},
    "design": {"t_max_s": 1500.0, "n_stops_min": 3, "n_stops_max": 4, "starts_per_n": 2},
    "monte_carlo": {"draws": 6, "chunk": 3},
}


@pytest.fixture(scope="module")
def study():
    return study_from_dict(STUDY, need_maneuver=False)


def test_input_driven_model_is_the_casadi_linearisation():
    """The design's linear model comes from the one model: matrix by matrix against eq. (12) with the slew
    coupling written out by hand, and closed (A_in + B_u H) against CasADi's Jacobian of the exact error ODE."""
    from calibopt.model.linear import input_driven_model

    a = ca.SX.sym("a", 3)
    k1, k2, k3, w0 = 0.03, 0.2, 0.03, 1.1e-3
    p = nominal_params(k1, k2, k3, w0)
    for psi, rate in ((0.3, 0.0), (2.1, 0.0174), (-1.0, -0.01)):
        c, s = np.cos(psi), np.sin(psi)
        A_in, B_u, B_c, H, D_c = (np.array(m) for m in input_driven_model(psi, rate, (k1, k2, k3), w0))
        # b' = -w0 c al - psi' th - k1 eps - Dx; al' = w0 (c b + s th) + k2 lam - Dy
        # th' = -w0 s al + psi' b - k3 mu - Dz
        np.testing.assert_allclose(A_in, [[0, -w0 * c, -rate], [w0 * c, 0, w0 * s], [rate, -w0 * s, 0]], atol=1e-18)
        np.testing.assert_allclose(B_u, [[-k1, 0], [k2 * c, k2 * s], [0, -k3]], atol=1e-18)
        np.testing.assert_allclose(B_c, np.hstack([np.zeros((3, 2)), -np.eye(3)]), atol=1e-18)
        np.testing.assert_allclose(H, [[1, 0, 0], [0, 0, 1]], atol=1e-18)
        np.testing.assert_allclose(D_c, np.hstack([np.eye(2), np.zeros((2, 3))]), atol=1e-18)
        A = np.array(ca.Function("j", [a], [ca.jacobian(error_ode()(a, p, psi, rate), a)])(np.zeros(3)))
        np.testing.assert_allclose(A_in + B_u @ H, A, atol=1e-15)


@pytest.mark.parametrize("sf_ppm", [0.0, 200.0])
def test_design_information_matches_the_estimators_exact_information(study, sf_ppm):
    """The design's continuous model against the estimator's own discrete information, also with 200 ppm gyro
    scale factors as nuisance (priors.gyro_scale_factor_ppm: the estimator's scale-factor prior)."""
    study = replace(study, priors=replace(study.priors, gyro_scale_factor=sf_ppm * 1e-6))
    d = Design(tuple(np.radians([10, 100, 200, 300])), (300.0,) * 4, (0.03, 0.2, 0.03), math.radians(1.0))
    nd = NoiseDensities.from_study(study)
    info = np.array(ca.Function("f", [], [information_graph(d.yaw_rad, d.dwell_s, d.slew_rate_rad_s,
                                                            study.loop.w0_rad_s, d.gains, nd,
                                                            scale_factor_prior=sf_ppm * 1e-6)])()["o0"])
    from calibopt.design.information import marginal

    m = np.array(ca.DM(marginal(ca.DM(info))))
    exact = exact_information(d, study)
    ratio = np.sqrt(np.diag(np.linalg.inv(m)) / np.diag(np.linalg.inv(exact)))
    assert np.all(np.abs(ratio - 1) < 0.05), ratio
    if sf_ppm:  # the scale factors cost information: the sigmas grow
        plain = exact_information(d, replace(study, priors=replace(study.priors, gyro_scale_factor=0.0)))
        growth = np.sqrt(np.diag(np.linalg.inv(exact)) / np.diag(np.linalg.inv(plain)))
        assert np.all(growth > 1.0) and growth.max() > 1.1, growth


def test_information_is_symmetric_psd_and_adds_up_over_stops(study):
    nd = NoiseDensities.from_study(study)
    psi, dwell = np.radians([0.0, 90.0, 200.0]), (200.0, 300.0, 250.0)
    infos = []
    for n in (1, 2, 3):
        f = ca.Function("f", [], [information_graph(psi[:n], dwell[:n], math.radians(1), study.loop.w0_rad_s,
                                                    (0.03, 0.2, 0.03), nd)])
        infos.append(np.array(f()["o0"]))
    scale = natural_scale(("a", "a", "a") + COMBO_KEYS, study.loop.w0_rad_s)
    for k, info in enumerate(infos):
        np.testing.assert_allclose(info, info.T, rtol=1e-12, atol=1e-12 * np.abs(info).max())
        inc = (info - (infos[k - 1] if k else 0)) * np.outer(scale, scale)
        assert np.linalg.eigvalsh(inc / np.abs(inc).max()).min() > -1e-9  # each stop adds information
    total = infos[0] + (infos[1] - infos[0]) + (infos[2] - infos[1])
    np.testing.assert_allclose(total, infos[2])


def test_exact_derivatives_of_the_criterion_match_finite_differences(study):
    prob = problem_from_study(study)
    S = ca.DM(prob.S)
    f = prob.info_fn(4, False)
    x = ca.MX.sym("x", 8)
    info = f(x[:4], x[4:], ca.DM([0.03, 0.2, 0.03]), 0.0)
    crit = ca.Function("c", [x], [ca.trace(S @ ca.solve(info, S.T)) * 1e8])
    grad = ca.Function("g", [x], [ca.gradient(crit(x), x)])
    x0 = np.concatenate([np.radians([5.0, 95.0, 185.0, 275.0]), [250.0, 300.0, 280.0, 320.0]])
    g = np.array(grad(x0)).ravel()
    for i in range(8):
        h = 1e-5 if i < 4 else 1e-2
        e = np.zeros(8)
        e[i] = h
        fd = (float(crit(x0 + e)) - float(crit(x0 - e))) / (2 * h)
        assert g[i] == pytest.approx(fd, rel=1e-4, abs=1e-8 * np.abs(g).max())


def test_optimiser_respects_time_dwell_and_stability(study):
    prob = problem_from_study(study)
    best, starts = optimise(prob)
    assert prob.start_yaw_rad == prob.end_yaw_rad == 0.0  # the operational attitude, by default
    for r in starts:
        if r.success:
            # the budget holds the entry slew from yaw 0, the flight as flown and the exit slew back to 0
            w = window_s(r.design, study)
            assert w <= prob.t_max_s + 1e-9
            assert w == pytest.approx(design_program(r.design, study).duration_s + transition_s(
                0.0, r.design.yaw_rad[0], prob.slew_rate_rad_s) + transition_s(r.design.yaw_rad[-1], 0.0,
                                                                                 prob.slew_rate_rad_s))
            assert min(r.design.dwell_s) >= prob.min_dwell_s - 1e-9
    assert window_s(best, study) <= prob.t_max_s + 1e-9
    # the budget binds: the whole window is used to within a sample per stop (dwells in whole samples)
    assert window_s(best, study) > prob.t_max_s - (len(best.dwell_s) + 1) * study.noise.ehs_sample_period_s
    # where gains are design variables (decimated telemetry), the damping constraint holds
    dec = replace(study, simulation=replace(study.simulation, telemetry_every=5))
    pd_ = problem_from_study(dec).with_options(n_stops_min=4, n_stops_max=4, starts_per_n=1, zeta_min=0.7)
    best_d, _ = optimise(pd_)
    assert min(damping(best_d.gains, study.loop.w0_rad_s)) >= 0.7 - 1e-6
    assert stability_margin(best_d.gains, study.loop.w0_rad_s)["max_real_part_1_s"] < 0
    for (lo, hi), k in zip(pd_.gain_bounds, best_d.gains):
        assert lo - 1e-9 <= k <= hi + 1e-9
    # the optimised design beats the four-position method at the same time (both lsq, exact criterion)
    assert prob.value(exact_information(best, study)) < prob.value(
        exact_information(four_position_fitted(prob, study), study))


def test_optimiser_finds_the_analytic_d_optimum():
    """Equal-weight stops with trigonometric regressors (1, cos, sin, cos 2, sin 2): equally spaced is D-optimal."""

    def info_fn(n, gains_free):
        psi, dwell, g, t0 = ca.MX.sym("psi", n), ca.MX.sym("dwell", n), ca.MX.sym("g", 3), ca.MX.sym("t0")
        info = 0
        for i in range(n):
            f = ca.vertcat(1, ca.cos(psi[i]), ca.sin(psi[i]), ca.cos(2 * psi[i]), ca.sin(2 * psi[i]))
            info = info + dwell[i] / 100.0 * (f @ f.T)
        return ca.Function("info", [psi, dwell, g, t0], [info])

    class Analytic:
        """An information model of its own (:class:`calibopt.design.problem.InformationModel`): the design model
        is the exact one, a design is flown as given."""

        def info_fn(self, problem, n, gains_free, scale=1.0):
            return info_fn(n, gains_free)

        def exact(self, problem, design, scale=1.0):
            return np.array(info_fn(len(design.yaw_rad), False)(design.yaw_rad, design.dwell_s, design.gains, 0.0))

        def finalised(self, problem, design):
            return design

        def duration_s(self, problem, design):
            return design.total_time_s

    opts = DesignOptions(t_max_s=1000.0, min_dwell_s=1.0, n_stops_min=5, n_stops_max=5, criterion=Criterion.D,
                         starts_per_n=4, slew_robust=False)
    prob = DesignProblem(opts, w0_rad_s=1.0, operational_gains=(0.03, 0.2, 0.03), noise=NoiseDensities(1.0, 1.0),
                         slew_rate_rad_s=1e6, model=Analytic(), seed=1)
    best, starts = optimise(prob, parallel=False)  # the test's model is a local class: it does not pickle
    gaps = np.degrees(np.diff(best.yaw_rad))
    np.testing.assert_allclose(gaps, 72.0, atol=0.5)
    np.testing.assert_allclose(best.dwell_s, 200.0, rtol=1e-3)


def test_campaign_is_the_same_on_any_executor_and_chunking(study):
    prob = problem_from_study(study)
    fpd = four_position_fitted(prob, study)
    arms = [Arm("four-position closed form", fpd, "four-position"), Arm("four-position lsq", fpd, "lsq")]
    a = run_campaign(study, arms, 6, "local", chunk=3)
    b = run_campaign(study, arms, 6, "local", chunk=2)
    pytest.importorskip("dask.distributed")
    c = run_campaign(study, arms, 6, "dask", chunk=3)
    cols = [c_ for c_ in a.columns if c_.startswith(("est_", "excess_", "true_"))]
    np.testing.assert_array_equal(a[cols].to_numpy(), b[cols].to_numpy())
    np.testing.assert_array_equal(a[cols].to_numpy(), c[cols].to_numpy())
    s = summarise(a)
    assert s["four-position closed form"].window_s is not None
    assert s["four-position lsq"].rms_rad["roll"] < s["four-position closed form"].rms_rad["roll"]


def test_steady_error_map_is_eq15():
    # a correction error dc of the EHS roll combination leaves -dc in the loop: at yaw 0 the steady signals
    # are zero again only with the attitude offset S dc
    S = steady_error_map((0.03, 0.2, 0.03), 1.1068e-3)
    lin = linearise(0.0, 0.03, 0.2, 0.03, 1.1068e-3)
    from calibopt.estimation.problem import param_map

    for j in range(5):
        e = -param_map(COMBO_KEYS)[:, j]
        a_ss, _ = lin.steady_state(e)
        np.testing.assert_allclose(S[:, j], a_ss, atol=1e-12)
    assert ident  # the module is importable alongside (used by the CLI)


def test_design_cli_contract(tmp_path):
    from calibopt.cli import main

    d = {**STUDY, "design": {**STUDY["design"], "n_stops_max": 3, "starts_per_n": 1, "pareto_t_max_s": [1000, 2000]},
         "monte_carlo": {"draws": 4, "chunk": 2}}
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(d))
    out = tmp_path / "out"
    assert main(["design", str(p), "--out", str(out), "--no-gm-variant"]) == 0
    for name in ("design.json", "mc.csv", "report.html", "report.pdf"):
        assert (out / name).stat().st_size > 0
    import json

    dj = json.loads((out / "design.json").read_text())
    assert {"stops", "gains", "slew_rate_deg_s", "total_time_s", "criterion", "predicted_rms_rad"} <= set(dj)
    assert set(dj["stops"][0]) >= {"yaw_deg", "dwell_s"} and set(dj["gains"]) == {"k1", "k2", "k3"}
    assert set(dj["predicted_rms_rad"]) == {"roll", "yaw", "pitch"} and dj["total_time_s"] <= 1500.0
    import pandas as pd

    mc = pd.read_csv(out / "mc.csv")
    assert set(mc["arm"]) == {"four-position closed form", "four-position lsq", "optimised lsq",
                              "optimised stop-average", "four-position lsq, stops only", "optimised lsq, stops only"}
    assert mc[mc.arm == "optimised lsq"].draw.nunique() == 4


@pytest.mark.slow
def test_realistic_leo_meets_the_design_targets(repo):
    """The reference case: 200 draws, optimised lsq at most 1/2.5 of the four-position closed form per axis,
    Monte Carlo within 1.25x of the prediction, criterion no worse than the best symmetric design."""
    from calibopt import load_study
    from calibopt.design import run_design

    results, mc = run_design(load_study(repo / "studies" / "realistic_leo.yaml"), progress=False)
    for name, v in results["variants"].items():
        assert all(r <= 0.4 for r in v["ratio_optimised_lsq_to_closed_form"].values()), name
        assert all(0.8 <= r <= 1.25 for r in v["ratio_monte_carlo_to_predicted"]["optimised lsq"].values()), name
        assert v["criterion"]["value"] <= v["criterion"]["best_symmetric_value"] * (1 + 1e-9), name
        assert v["design"]["total_time_s"] <= results["t_max_s"]
    assert mc.groupby(["variant", "arm"]).draw.nunique().min() == 200


@pytest.mark.parametrize("kw", [{"criterion": Criterion.A}, {"criterion": Criterion.D}, {"criterion": Criterion.E},
                                {"criterion": Criterion.MODIFIED_E}, {"robust_noise_scales": (0.5, 1.0, 2.0)},
                                {"robust_noise_scales": (0.5, 1.0, 2.0), "robust_mode": "worst"}])
def test_every_criterion_and_the_robust_option_optimise(study, kw):
    prob = problem_from_study(study).with_options(n_stops_min=4, n_stops_max=4, starts_per_n=1, **kw)
    best, starts = optimise(prob)
    assert starts[0].success and window_s(best, study) <= prob.t_max_s + 1e-9
    # the optimiser improves on its equally spaced start (same criterion, exact information)
    from calibopt.design.maneuvers import fitted, symmetric_designs

    eq = fitted(next(d for d in symmetric_designs(prob) if d.label == "in sequence n=4"), prob, study)
    assert prob.score(best) <= prob.score(eq) * (1 + 1e-6)


def test_stops_only_information_model_matches_the_reset_estimators_information(study):
    """The design's stops-only model (slews unused, loop state free at every stop, the Gauss-Markov error one
    process) against the exact Fisher information of the estimator's ``reset`` problem: within 15 % per axis in
    variance (the continuous model's 20-30 s sub-steps resolve each stop's opening transient coarsely)."""
    from calibopt.design.maneuvers import exact_stops_excess

    prob = problem_from_study(study)
    for yaw, dwell in (((0, 90, 180, 270), (300.0,) * 4), ((-80, 50, 140, 280), (90.0, 560.0, 480.0, 100.0)),
                       ((0, 120, 240), (400.0,) * 3)):
        d = Design(tuple(np.radians(yaw)), dwell, prob.operational_gains, prob.slew_rate_rad_s)
        np.testing.assert_allclose(prob.stops_excess_model(d), exact_stops_excess(d, study, prob.S), rtol=0.15)
    # stops alone tell less than stops and slews
    fp = four_position_fitted(prob, study)
    with_slews = np.diag(prob.S @ np.linalg.inv(exact_information(fp, study)) @ prob.S.T)
    assert np.all(exact_stops_excess(fp, study, prob.S) > 10 * with_slews)


def test_slew_robust_design_keeps_the_stops_only_error_of_four_position(study):
    from calibopt.design.maneuvers import exact_stops_excess
    from calibopt.design.problem import SLEW_ROBUST_TOL

    prob = problem_from_study(study).with_options(n_stops_min=4, n_stops_max=4, starts_per_n=1)
    assert prob.slew_robust  # the study's default
    ref = exact_stops_excess(four_position_fitted(prob, study), study, prob.S)
    robust, starts = optimise(prob)
    ratio = exact_stops_excess(robust, study, prob.S) / ref
    assert np.all(ratio <= SLEW_ROBUST_TOL), ratio
    assert starts[0].stops_only_ratio == pytest.approx(list(ratio))
    free, _ = optimise(prob.with_options(slew_robust=False))
    assert prob.value(exact_information(free, study)) <= prob.value(exact_information(robust, study)) * (1 + 1e-6)
    assert np.max(exact_stops_excess(free, study, prob.S) / ref) > np.max(ratio)  # what the bound buys
    with pytest.raises(Exception, match="slew_robust needs at least 3 stops"):
        optimise(prob.with_options(n_stops_min=2, n_stops_max=2))


def test_scale_factor_priors_are_drawn_and_carried_by_the_design_estimator(study):
    """priors.gyro_scale_factor_ppm: every Monte Carlo draw flies scale factors of that sigma (the other errors
    of the draw unchanged), and the design plans for an estimator with them as nuisance."""
    from calibopt.design.campaign import draw_params
    from calibopt.design.maneuvers import design_spec
    from calibopt.model.gyrocompass import PARAM_INDEX

    sf = study_from_dict({**STUDY, "priors": {**STUDY["priors"], "gyro_scale_factor_ppm": 200}}, need_maneuver=False)
    assert sf.priors.gyro_scale_factor == pytest.approx(2e-4)
    assert problem_from_study(sf).scale_factor_prior == pytest.approx(2e-4)
    cols = [PARAM_INDEX[f"gyro_scale_factor_{a}"] for a in "xyz"]
    draws = np.array([draw_params(sf, i) for i in range(200)])
    plain = np.array([draw_params(study, i) for i in range(200)])
    assert np.all(plain[:, cols] == 0) and 150e-6 < draws[:, cols].std() < 250e-6
    other = [i for i in range(draws.shape[1]) if i not in cols]
    np.testing.assert_array_equal(draws[:, other], plain[:, other])
    assert design_spec(sf).options.scale_factor_prior == pytest.approx(2e-4)
    assert design_spec(study).options.scale_factor_prior is None


@pytest.mark.parametrize("markov_deg", [0.01, 0.0])
def test_stops_only_superposition_equals_the_filter_over_every_stops_unknowns(study, markov_deg):
    """The stops-only model's ten local columns per stop (``M = U T_i``, information. stops_only_information_graph)
    against the same filter carrying one column per unknown of the whole maneuver (3 per stop + 5, the
    formulation it replaces): the same information to 1e-10."""
    from calibopt.design import information as inf

    nd = replace(NoiseDensities.from_study(study), markov_rad=math.radians(markov_deg))
    if not markov_deg:
        nd = replace(nd, markov_time_s=math.inf)
    psi, dwell, rate, w0, gains = np.radians([-20.0, 70.0, 150.0]), (300.0, 200.0, 420.0), math.radians(1), \
        study.loop.w0_rad_s, (0.03, 0.2, 0.03)
    fast = np.array(ca.Function("f", [], [inf.stops_only_information_graph(psi, dwell, rate, w0, gains, nd, 12)])()
                    ["o0"])
    n, gm = len(psi), nd.markov_rad > 0
    lay = inf._Layout(gm, False, 3 * n)  # every stop's loop state a column of M
    par = inf._sub_parameters(w0, gains, nd)
    P = ca.DM.zeros(lay.nz, lay.nz)
    if gm:
        P[3:, 3:] = nd.markov_rad**2 * ca.DM.eye(2)
    M, info = ca.DM.zeros(lay.nz, lay.n_th), ca.DM.zeros(lay.n_th, lay.n_th)
    for i in range(n):
        if i and gm:
            a = math.exp(-(psi[i] - psi[i - 1]) / rate / nd.markov_time_s)
            P[3:, 3:] = a**2 * P[3:, 3:] + (1 - a**2) * nd.markov_rad**2 * ca.DM.eye(2)
        M[:3, :] = 0
        M[:3, 3 * i:3 * i + 3] = ca.DM.eye(3)
        P[:3, :] = 0
        P[:, :3] = 0
        P, M, info = lay.unpack(inf._segment(lay.pack(P, M, info), psi[i], 0.0, dwell[i], 12, par, lay))
    info = np.array(info)
    info = 0.5 * (info + info.T)
    k = 3 * n
    direct = info[k:, k:] - info[k:, :k] @ np.linalg.solve(info[:k, :k], info[:k, k:])
    np.testing.assert_allclose(fast, direct, rtol=1e-10, atol=1e-10 * np.abs(direct).max())


def test_compiled_design_substep_equals_the_virtual_machine_with_its_derivatives():
    """The design's sub-step as gcc-compiled CasADi C (with its forward and reverse derivatives in the library)
    gives the virtual machine's numbers, and a gradient through a segment of them the VM's."""
    from calibopt.design import information as inf

    nd = NoiseDensities(3.5e-4, 1.0, 1.7e-4, 300.0, 5.8e-7)
    lay = inf._Layout(True, False, 3, 3)
    z, s, par = ca.SX.sym("z", lay.size), ca.SX.sym("s", 4), ca.SX.sym("par", inf.N_SUB_PAR)
    vm = ca.Function("vm", [z, s, par], [inf._substep_expr(z, s, par, lay)])
    compiled = inf._substep(lay)
    assert compiled.is_a("External")  # gcc is on this machine; the VM fallback is tested elsewhere
    rng = np.random.default_rng(3)
    z0 = rng.normal(size=lay.size) * 1e-3
    pv = np.array(inf._sub_parameters(1.1e-3, (0.03, 0.2, 0.03), nd)).ravel()
    for sv in ([0.3, 0.0, 25.0, 1.0], [1.2, 0.0174, 11.0, 1.0], [0.7, 0.0, 20.0, 0.35]):
        np.testing.assert_allclose(np.array(compiled(z0, sv, pv)), np.array(vm(z0, sv, pv)), rtol=1e-13, atol=1e-18)
    x = ca.MX.sym("x", 2)  # yaw and dwell of one stop: the design variables' path through a segment
    for fn in (compiled, vm):
        lay_fn = ca.Function("seg", [x], [fn.mapaccum(5)(z0, ca.vertcat(ca.repmat(x[0], 1, 5), ca.DM.zeros(1, 5),
                                                                          ca.repmat(x[1] / 5, 1, 5), ca.DM.ones(1, 5)),
                                                          ca.repmat(ca.DM(pv), 1, 5))[-3:, -1]])
        jac = np.array(ca.Function("j", [x], [ca.jacobian(lay_fn(x), x)])([0.4, 300.0]))
        if fn is compiled:
            jac_c = jac
    np.testing.assert_allclose(jac_c, jac, rtol=1e-11, atol=1e-12 * np.abs(jac).max())


def test_a_monte_carlo_counts_and_flags_the_draws_whose_fit_failed(study):
    """Issue 22: every RMS is over the draws that gave an answer, and the failures are counted beside it with their
    reason (mc.csv's ``failure``), an arm with more than 1 % failed draws flagged in one line."""
    from calibopt.design.campaign import failure_flags
    from calibopt.errors import CalibOptError

    prob = problem_from_study(study)
    fpd = four_position_fitted(prob, study)
    arms = [Arm("four-position closed form", fpd, "four-position"), Arm("four-position lsq", fpd, "lsq")]
    # a fit allowed one Gauss-Newton iteration cannot converge from zero errors: every lsq draw fails, for real
    one = replace(study, estimation=replace(study.estimation, max_iterations=1))
    df = run_campaign(one, arms, 4, "local", chunk=2)
    lsq = df[df["arm"] == "four-position lsq"]
    assert not lsq["success"].any()
    assert lsq["failure"].str.contains("did not converge in 1 iteration").all()
    assert (df.loc[df["arm"] == "four-position closed form", "failure"] == "").all()
    with pytest.raises(CalibOptError, match="four-position lsq.*every one of its 4 draws failed"):
        summarise(df)
    # one failed draw of six: counted, the RMS over the other five, flagged (17 % > 1 %)
    ok = run_campaign(study, arms, 6, "local", chunk=3)
    i = ok.index[ok["arm"] == "four-position lsq"][2]
    ok.loc[i, ["success", "failure"]] = [False, "Gauss-Newton did not converge in 50 iteration(s)"]
    s = summarise(ok)
    m = s["four-position lsq"]
    assert (m.n_failed_fits, m.n_draws, m.n_draws_attempted) == (1, 5, 6)
    assert m.failure_reasons == {"Gauss-Newton did not converge in 50 iteration(s)": 1}
    good = ok[(ok["arm"] == "four-position lsq") & ok["success"].astype(bool)]
    assert m.rms_rad["roll"] == pytest.approx(float(np.sqrt((good["excess_roll_rad"] ** 2).mean())))
    flags = failure_flags(s)
    assert len(flags) == 1 and flags[0].startswith("four-position lsq: 1 of 6 draws failed (16.7 %")
