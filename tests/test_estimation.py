"""Least-squares estimation: exact recovery, Gauss-Newton, honest covariances, identifiability, bad input."""

from dataclasses import replace

import numpy as np
import pytest

from calibopt import study_from_dict
from calibopt.calibration import design_telemetry, simulate_telemetry, true_corrections
from calibopt.errors import ConfigError, IdentifiabilityError, TelemetryError
from calibopt.estimation import estimate, kalman, lsq, problem
from calibopt.estimation import identifiability as ident
from calibopt.estimation import sample_map as model
from calibopt.estimation.lsq import estimate_lsq
from calibopt.model.names import COMBO_KEYS, FULL_KEYS
from calibopt.telemetry import PartialRows, Telemetry

KEYS = COMBO_KEYS
#: the Earth-sensor and gyro noise of the reference case (issue "optimal design", realistic_leo)
REALISTIC_NOISE = {"ehs_sample_period_s": 1.0, "ehs_white_deg": 0.02, "ehs_markov_deg": 0.01,
                   "ehs_markov_time_s": 300.0, "gyro_arw_deg_sqrt_h": 0.002}


def make_study(stops=(0, 90, 180, 270), dwell=300.0, noise=None, errors=None, mode="ideal", **extra):
    d = {
        "name": "t",
        "seed": 7,
        "orbit": {"w0_rad_s": 1.1068e-3},
        "gyrocompass": {"gains": {"k1": 0.03, "k2": 0.2, "k3": 0.03}, "stabilisation": {"mode": mode}},
        "errors": errors if errors is not None else {
            "ehs": {"bias_roll_arcmin": 6.0, "bias_pitch_arcmin": -4.0},
            "gyro": {"drift_x_deg_h": 0.3, "drift_y_deg_h": -0.2, "drift_z_deg_h": 0.5},
            "initial_attitude": {"roll_arcmin": 2.0, "yaw_arcmin": 5.0, "pitch_arcmin": -3.0},
        },
        "maneuver": {"stops_deg": list(stops), "dwell_s": dwell, "slew_rate_deg_s": 1.0},
        **extra,
    }
    if noise:
        d["noise"] = noise
    return study_from_dict(d)


def rel_errors(est: dict, study) -> dict:
    truth = true_corrections(study.errors)
    return {k: abs(est["corrections"][k] - truth[k]) / abs(truth[k]) for k in KEYS}


# the finite loop's case takes 18 s: in the slow run (the finite loop's recovery is also
# test_every_stabilisation_mode_flies_and_estimates_honestly in the default run)
@pytest.mark.parametrize("mode,sample_s", [("ideal", None), ("ideal", 1.0),
                                           pytest.param("finite", 1.0, marks=pytest.mark.slow)])
def test_noise_free_recovery_at_arbitrary_angles_and_short_dwells(mode, sample_s):
    # 150 s stops: the loop's time constant is about 1/0.0149 s = 67 s, so nothing has settled.
    noise = {"ehs_sample_period_s": sample_s} if sample_s else None
    study = make_study(stops=(17, 133, 251, 305), dwell=150.0, mode=mode, **({"noise": noise} if noise else {}))
    tel = simulate_telemetry(study)[0]
    est = estimate(tel, study, "lsq")
    assert est["converged"]
    assert max(rel_errors(est, study).values()) < 1e-6, rel_errors(est, study)
    assert est["identifiable"] and est["n_samples"] == tel.t_s.size


def test_gauss_newton_removes_the_bias_of_the_linear_formulas():
    # The paper's example sizes (degree EHS biases, arcsec/s drifts), misalignment zero so the
    # combinations are exact, 4 x 600 s: one linearisation about zero is biased, iterating is not.
    errors = {"ehs": {"bias_roll_deg": 1.0, "bias_pitch_deg": 1.5},
              "gyro": {"drift_x_arcsec_s": 0.5, "drift_y_arcsec_s": 1.0, "drift_z_arcsec_s": 1.5}}
    study = make_study(dwell=600.0, errors=errors)
    tel = simulate_telemetry(study)[0]
    est = estimate(tel, study, "lsq")
    truth = true_corrections(study.errors)
    linear = est["iterations"][0]["step"]  # the first step from zero = the linearised estimate
    lin_rel = max(abs(linear[k] - truth[k]) / abs(truth[k]) for k in KEYS)
    assert lin_rel > 1e-3
    assert max(rel_errors(est, study).values()) < 1e-7
    assert 2 <= len(est["iterations"]) <= 8


def test_gaps_and_dropped_samples_are_missing_loop_samples():
    study = make_study(stops=(30, 120, 210, 300), dwell=200.0, noise={"ehs_sample_period_s": 1.0})
    tel = simulate_telemetry(study)[0]
    keep = np.ones(tel.t_s.size, bool)
    keep[100:160] = False  # a 60 s gap inside the first stop
    keep[400:405] = False  # five samples lost in a slew
    keep[1::37] = False  # scattered NaN rows dropped by the reader
    cut = Telemetry(tel.t_s[keep], tel.psi_p_rad[keep], tel.eps_rad[keep], tel.mu_rad[keep], tel.lam_rad[keep],
                    0, True)
    est = estimate(cut, study, "lsq")
    assert est["n_missing_samples"] == int((~keep).sum())
    assert max(rel_errors(est, study).values()) < 1e-6


def test_decimated_telemetry_models_the_lost_loop_samples():
    noise = {"ehs_sample_period_s": 1.0, "ehs_white_deg": 0.02}
    full_study = make_study(dwell=400.0, noise=noise)
    dec_study = make_study(dwell=400.0, noise=noise, simulation={"telemetry_every": 5})
    tel_full, tel_dec = simulate_telemetry(full_study)[0], simulate_telemetry(dec_study)[0]
    np.testing.assert_array_equal(tel_dec.eps_rad, tel_full.eps_rad[::5])  # same flight, every 5th row
    est_full, est_dec = estimate(tel_full, full_study, "lsq"), estimate(tel_dec, dec_study, "lsq")
    assert est_dec["n_missing_samples"] == 4 * est_dec["n_samples"] - 4
    for k in KEYS:
        # decimation loses information (the unrecorded loop inputs) but the estimate stays consistent
        assert est_dec["sigma"][k] > est_full["sigma"][k]
        truth = true_corrections(full_study.errors)[k]
        assert abs(est_dec["corrections"][k] - truth) < 4 * est_dec["sigma"][k]


def test_compiled_filter_equals_the_numpy_reference():
    noise = {**REALISTIC_NOISE, "gyro_bias_markov_deg_h": 0.01, "gyro_bias_markov_time_s": 2000.0,
             "ehs_periodic": {"roll_deg": 0.01, "pitch_deg": 0.005}}
    study = make_study(dwell=200.0, noise=noise)
    tel = simulate_telemetry(study)[0]
    keep = np.ones(tel.t_s.size, bool)
    keep[50:70] = False
    tel = Telemetry(tel.t_s[keep], tel.psi_p_rad[keep], tel.eps_rad[keep], tel.mu_rad[keep], tel.lam_rad[keep],
                    0, True)
    prob = problem.make_problem(tel, study.estimation_spec())
    x0 = problem.initial_guess(prob)
    g = prob.grid
    p = prob.params_with(np.zeros(5))
    x, h0 = model.reference_trajectory(prob.fns, x0, p, g.U, g.y, g.rec, g.h_s)
    jac = model.jacobians_along(prob.fns, x, p, g.U, g.y, g.rec, g.h_s)
    args = (jac, g.rec, (g.y - h0)[g.rec], prob.T, problem.x0_tangent(x0), prob.periodic, prob.noise)
    a = kalman.innovation_rows(*args, drift_cols=prob.drift_cols)
    b = kalman.innovation_rows(*args, compiled_filter=False, drift_cols=prob.drift_cols)
    for u, v in zip(a, b):
        np.testing.assert_allclose(u, v, rtol=1e-10, atol=1e-12 * np.max(np.abs(v)))


@pytest.mark.parametrize("chunk,partial", [(37, False), (100000, False), (37, True)])
def test_streamed_filter_equals_the_numpy_reference(chunk, partial, monkeypatch):
    """The compiled filter that assembles every node's matrices from the sample Jacobians itself, chunk by chunk
    (issue 12: memory and speed), is the numpy recursion to rounding: Gauss-Markov and bias states, the periodic
    EHS error, missing samples, rows with one reading and the stops-only problem's resets (a chunk of 37 nodes
    splits stops)."""
    noise = {**REALISTIC_NOISE, "gyro_bias_markov_deg_h": 0.01, "gyro_bias_markov_time_s": 2000.0,
             "ehs_periodic": {"roll_deg": 0.01, "pitch_deg": 0.005}}
    study = make_study(stops=(0, 90, 180), dwell=150.0, noise=noise)
    tel = simulate_telemetry(study)[0]
    keep = np.ones(tel.t_s.size, bool)
    keep[50:70] = False
    one = np.zeros(tel.t_s.size, bool)
    if partial:  # rows keeping one reading: eps at some, mu at others, in stops and in slews
        one[[80, 81, 140, 260, 300, 420]] = True
        keep &= ~one
    part = PartialRows(tel.t_s[one], tel.psi_p_rad[one], np.where(np.arange(one.sum()) % 2, tel.eps_rad[one], np.nan),
                       np.where(np.arange(one.sum()) % 2, np.nan, tel.mu_rad[one]))
    tel = Telemetry(tel.t_s[keep], tel.psi_p_rad[keep], tel.eps_rad[keep], tel.mu_rad[keep], tel.lam_rad[keep],
                    0, True, partial=part if partial else None)
    prob = problem.reset_problem(tel, study.estimation_spec())
    assert prob.grid.n_partial == (5 if partial else 0)  # one of the six lies in a slew the stops-only fit skips
    assert len(prob.reset_nodes) == 2
    monkeypatch.setattr(kalman, "CHUNK_NODES", chunk)  # the trajectory in chunks too
    g = prob.grid
    x0 = problem.initial_guess(prob)
    theta = np.array([1e-3, -2e-3, 1e-6, 2e-6, -1e-6])
    p = prob.params_with(theta)
    x, h0 = model.reference_trajectory(prob.fns, x0, p, g.U, g.y, g.channels, g.h_s)
    starts = [x0] + [x[j] * (1 + 1e-3) for j in prob.reset_nodes]
    x, h0 = prob.trajectory(theta, starts)
    resets = tuple((j, problem.x0_tangent(s)) for j, s in zip(prob.reset_nodes, starts[1:]))
    e0 = (g.y - h0)[g.rec]
    common = (e0, prob.T, problem.x0_tangent(x0), prob.periodic, prob.noise)
    jac = model.jacobians_along(prob.fns, x, p, g.U, g.y, g.channels, g.h_s)
    ref = kalman.innovation_rows(jac, g.rec, *common, compiled_filter=False, resets=resets,
                                 drift_cols=prob.drift_cols, channels=g.channels)
    if partial:  # the missing readings' whitened rows are zero, the recorded ones' are not
        miss = ~g.measured
        assert miss.sum() == 5 and np.all(ref[0][miss] == 0) and np.all(ref[1][miss] == 0)
        assert np.all(np.abs(ref[0][g.measured]) > 0)
    out = kalman.innovation_rows_streamed(prob.fns, g, x, p, *common, resets=resets, drift_cols=prob.drift_cols,
                                          chunk_nodes=chunk, keep_covariances=True)
    assert out is not None and ref[1].shape[2] == 3 * 3 + 4 + 5
    for u, v in zip(out, ref):
        np.testing.assert_allclose(u, v, rtol=1e-10, atol=1e-12 * np.max(np.abs(v)))
    # the trajectory made in the same pass as its Jacobians (what the estimator runs) is the same to rounding
    along = kalman.innovation_rows_streamed(prob.fns, g, None, p, None, *common[1:], resets=resets,
                                            drift_cols=prob.drift_cols, chunk_nodes=chunk, keep_covariances=True,
                                            starts=starts)
    for u, v in zip(along, ref):
        np.testing.assert_allclose(u, v, rtol=1e-9, atol=1e-11 * np.max(np.abs(v)))
    # the chunked trajectory of the problem is the one-piece reference trajectory
    xs = [model.reference_trajectory(prob.fns, s, p, g.U[a:b], g.y[a:b], g.channels[a:b], g.h_s)
          for s, (a, b) in zip(starts, zip((0, *prob.reset_nodes), (*prob.reset_nodes, g.t_s.size)))]
    np.testing.assert_array_equal(x, np.concatenate([xs[0][0][:-1], xs[1][0][:-1], xs[2][0]]))


def test_a_fit_whose_rows_are_not_kept_gives_the_same_answer(monkeypatch):
    """Beyond ROWS_BUDGET_BYTES (long records, many stops) the L2 fit keeps only the R factor of its rows and makes
    them again once for the residuals (issue 14: memory independent of the number of stops): the estimate, its
    sigmas, the stops-only test and the residual diagnostics are those of the fit that keeps them."""
    from calibopt.estimation import gauss_newton as gn

    study = make_study(stops=(0, 90, 180, 270), dwell=300.0, noise=REALISTIC_NOISE)
    tel = simulate_telemetry(study)[0]
    kept = estimate_lsq(tel, study, analysis=False)
    monkeypatch.setattr(gn, "ROWS_BUDGET_BYTES", 0)
    remade = estimate_lsq(tel, study, analysis=False)
    for k in KEYS:
        assert remade["corrections"][k] == pytest.approx(kept["corrections"][k], rel=1e-9, abs=1e-12 * kept["sigma"][k])
        assert remade["sigma"][k] == pytest.approx(kept["sigma"][k], rel=1e-9)
    assert remade["slews"]["used"] == kept["slews"]["used"]
    for axis in ("eps", "mu"):
        for q in ("mean", "std", "lag1_autocorrelation", "max_abs"):
            assert remade["residuals"][axis][q] == pytest.approx(kept["residuals"][axis][q], rel=1e-6, abs=1e-9)
    assert remade["residuals"]["chi2_per_sample"] == pytest.approx(kept["residuals"]["chi2_per_sample"], rel=1e-9)


@pytest.mark.skipif(not model.sample_functions("ideal", 5).vlib, reason="no lane-wise Jacobians on this machine")
def test_the_pipelined_pass_gives_the_answer_of_one_core(monkeypatch):
    """With a second core the next chunk's trajectory is made beside this chunk's Jacobians and filter
    (kalman.PIPELINE_CHUNK_NODES); inside a worker (calibopt.parallel.single_core) it is not. Both give one estimate:
    the stops-only (reset, a chunk cut at every stop) and the slew-modelled fits, in chunks of 600 nodes."""
    from calibopt.parallel import single_core

    monkeypatch.setattr(kalman, "PIPELINE_CHUNK_NODES", 600)
    monkeypatch.setattr(kalman, "PIPELINE_MIN_NODES", 100)
    study = make_study(stops=(0, 90, 180, 270), dwell=600.0, noise=REALISTIC_NOISE)
    tel = simulate_telemetry(study)[0]
    monkeypatch.setattr(kalman.os, "cpu_count", lambda: 2)
    kalman.set_pipeline_threads(1)
    assert kalman.pipeline_threads() == 1
    for slews in ("model", "reset"):
        st = replace(study, estimation=replace(study.estimation, slews=slews))
        piped = estimate_lsq(tel, st, analysis=False)
        with single_core():
            assert kalman.pipeline_threads() == 0
            one = estimate_lsq(tel, st, analysis=False)
        assert kalman.pipeline_threads() == 1  # restored
        assert piped.success and one.success
        for k in KEYS:
            assert piped["corrections"][k] == pytest.approx(one["corrections"][k], rel=1e-10,
                                                            abs=1e-10 * one["sigma"][k])
            assert piped["sigma"][k] == pytest.approx(one["sigma"][k], rel=1e-10)
        assert piped["residuals"]["chi2_per_sample"] == pytest.approx(one["residuals"]["chi2_per_sample"], rel=1e-9)


def _fit_in_child(tel, study, queue):
    queue.put(estimate_lsq(tel, study, analysis=False)["corrections"])


@pytest.mark.skipif(not model.sample_functions("ideal", 5).vlib, reason="no lane-wise Jacobians on this machine")
def test_a_process_forked_after_a_pipelined_fit_fits_too(monkeypatch):
    """The trajectory thread belongs to the process that started it: a child forked after a pipelined fit (a worker
    pool, a user's multiprocessing) starts its own instead of waiting forever on its parent's."""
    import multiprocessing as mp

    monkeypatch.setattr(kalman.os, "cpu_count", lambda: 2)
    kalman.set_pipeline_threads(1)
    study = make_study(stops=(0, 90, 180, 270), dwell=300.0, noise=REALISTIC_NOISE)
    tel = simulate_telemetry(study)[0]
    here = estimate_lsq(tel, study, analysis=False)["corrections"]  # the parent's thread exists now
    ctx = mp.get_context("fork")
    queue = ctx.Queue()
    child = ctx.Process(target=_fit_in_child, args=(tel, study, queue))
    child.start()
    try:
        there = queue.get(timeout=60)
    finally:
        child.join(10)
        if child.is_alive():
            child.kill()
    assert there == pytest.approx(here, rel=1e-12)


def test_sample_jacobians_match_finite_differences():
    study = make_study(stops=(0, 90), dwell=50.0, noise={"ehs_sample_period_s": 1.0})
    fns = model.sample_functions("ideal", 5)
    tel = simulate_telemetry(study)[0]
    prob = problem.make_problem(tel, study.estimation_spec())
    g = prob.grid
    j = 60  # inside the slew
    x0 = problem.initial_guess(prob)
    p = prob.params_with(np.array([1e-3, -2e-3, 1e-6, 2e-6, -1e-6]))
    xs, _ = model.reference_trajectory(fns, x0, p, g.U, g.y, g.rec, g.h_s)
    sl = slice(j, j + 1)
    jac = model.jacobians_along(fns, xs[sl], p, g.U[sl], g.y[sl], g.rec[sl], g.h_s)

    def f(x, pp):
        return model.reference_trajectory(fns, x, pp, g.U[sl], g.y[sl], g.rec[sl], g.h_s)[0][1]

    h = 1e-7
    num_x = np.column_stack([(f(xs[j] + h * e, p) - f(xs[j] - h * e, p)) / (2 * h) for e in np.eye(4)])
    gx, gn, hx = jac["Gx"][0], jac["Gn"][0], jac["Hx"][0]
    np.testing.assert_allclose(gx - gn @ hx, num_x, atol=1e-7)  # input-driven transition
    for col in (3, 8):  # an EHS bias and a drift
        e = np.zeros(p.size)
        e[col] = h
        num = (f(xs[j], p + e) - f(xs[j], p - e)) / (2 * h)
        np.testing.assert_allclose(jac["Gp"][0][:, col] - gn @ jac["Hp"][0][:, col], num, atol=1e-7)


@pytest.fixture(scope="module")
def monte_carlo():
    """200 noisy flights of one maneuver (compiled batch), estimated by lsq and by eq. (14)."""
    study = make_study(dwell=900.0, noise=REALISTIC_NOISE, calibration={"window_s": 300.0})
    # the modelled fit (what `slews: auto` keeps on telemetry the model explains: 200 of these
    # 200 draws, measured) without the cost of the stop-only fits that test it
    study = replace(study, estimation=replace(study.estimation, slews="model"))
    tels = simulate_telemetry(study, n_draws=200, seed=11)
    truth = true_corrections(study.errors)
    est, sig, fp = [], [], []
    for tel in tels:
        e = estimate_lsq(tel, study, analysis=False)
        est.append([e["corrections"][k] - truth[k] for k in KEYS])
        sig.append(np.array(e["covariance"]["matrix"]))
        f = estimate(tel, study, "four-position")
        fp.append([f["corrections"][k] - truth[k] for k in KEYS])
    return np.array(est), np.array(sig), np.array(fp)


def test_monte_carlo_covariance_matches_the_reported_one(monte_carlo):
    err, covs, _ = monte_carlo
    n = err.shape[0]
    reported = covs.mean(axis=0)
    empirical = np.cov(err.T)
    ratio = np.sqrt(np.diag(empirical) / np.diag(reported))
    assert np.all(np.abs(ratio - 1) < 0.2), ratio
    corr_e = empirical / np.sqrt(np.outer(np.diag(empirical), np.diag(empirical)))
    corr_r = reported / np.sqrt(np.outer(np.diag(reported), np.diag(reported)))
    assert np.max(np.abs(corr_e - corr_r)) < 0.2
    # unbiased: the mean error is within 3.5 standard errors
    assert np.all(np.abs(err.mean(axis=0)) < 3.5 * np.sqrt(np.diag(reported) / n))


def test_lsq_beats_four_position_on_the_same_telemetry(monte_carlo):
    err, _, fp = monte_carlo
    rms_lsq, rms_fp = np.sqrt((err**2).mean(axis=0)), np.sqrt((fp**2).mean(axis=0))
    assert np.all(rms_lsq < rms_fp), (rms_lsq, rms_fp)
    assert np.all(rms_fp[:2] / rms_lsq[:2] > 3)  # the EHS combinations: eq. (14) amplifies noise 182x


def test_four_position_design_has_exactly_the_three_directions_of_eq15():
    study = make_study(dwell=600.0, noise=REALISTIC_NOISE)
    d = ident.dynamic_directions(design_telemetry(study), study)
    assert d.n_unobservable == 3
    k = {name: i for i, name in enumerate(FULL_KEYS)}
    expected = np.zeros((8, 3))
    expected[[k["phi_gamma_rad"], k["gyro_misalignment_x_rad"]], 0] = 1
    expected[k["gyro_misalignment_y_rad"], 1] = 1
    expected[[k["phi_theta_rad"], k["gyro_misalignment_z_rad"]], 2] = 1
    proj = d.null_vectors @ d.null_vectors.T
    np.testing.assert_allclose(proj @ expected, expected, atol=1e-6)  # the same null space
    assert d.relative_singular_values[4] > 1e-3  # and the five combinations are well determined
    stops = ident.steady_state_directions(ident.stop_angles_rad(design_telemetry(study)), study)
    assert stops.n_unobservable == 0


def test_stops_at_0_and_180_cannot_determine_dx_and_ehs_pitch():
    study = make_study(stops=(0, 180), dwell=600.0, noise=REALISTIC_NOISE)
    tel = simulate_telemetry(study)[0]
    with pytest.raises(IdentifiabilityError) as exc:
        estimate(tel, study, "lsq")
    assert set(exc.value.names) == {"ehs_pitch_rad", "gyro_drift_x_rad_s"}
    assert "ehs_pitch_rad" in str(exc.value) and "gyro_drift_x_rad_s" in str(exc.value)


def test_bounds_and_huber_loss():
    noise = {"ehs_sample_period_s": 1.0, "ehs_white_deg": 0.01}
    study = make_study(dwell=300.0, noise=noise)
    tel = simulate_telemetry(study)[0]
    truth = true_corrections(study.errors)
    bounded = replace(study, estimation=replace(study.estimation, bounds={**dict.fromkeys(KEYS),
                                                                          "ehs_roll_rad": 0.5 * truth["ehs_roll_rad"]}))
    e = estimate(tel, bounded, "lsq")
    assert e["corrections"]["ehs_roll_rad"] == pytest.approx(0.5 * truth["ehs_roll_rad"], rel=1e-6)
    # telemetry glitches: 15 samples with a 0.5 deg spike that the loop never saw
    bad = tel.eps_rad.copy()
    idx = np.random.default_rng(3).choice(np.arange(50, bad.size - 50), 15, replace=False)
    bad[idx] += np.deg2rad(0.5)
    glitchy = replace(tel, eps_rad=bad)
    l2 = estimate(glitchy, study, "lsq")
    hub = estimate(glitchy, replace(study, estimation=replace(study.estimation, loss="huber")), "lsq")
    assert hub["n_outliers"] >= 15
    assert hub.success
    for k in KEYS:
        assert abs(hub["corrections"][k] - truth[k]) < 4 * hub["sigma"][k]
    # the l2 fit is pulled off by the glitches, and its residuals say so: a failed fit, no sigmas
    assert not l2.success and "the data reject the model" in l2["message"] and "sigma" not in l2
    assert max(abs(l2["corrections"][k] - truth[k]) / hub["sigma"][k] for k in KEYS) > 5
    # a fit never changes the problem it is given: the rejected samples live in the fit's own copy
    from calibopt.estimation.gauss_newton import gauss_newton

    hub_spec = replace(study, estimation=replace(study.estimation, loss="huber")).estimation_spec()
    prob = problem.make_problem(glitchy, hub_spec)
    rec = prob.grid.rec.copy()
    fit = gauss_newton(prob, hub_spec)
    np.testing.assert_array_equal(prob.grid.rec, rec)
    assert fit.prob.grid.n_recorded <= rec.sum() - 15


def test_bad_estimation_input():
    study = make_study(dwell=300.0)
    tel = simulate_telemetry(study)[0]
    spin = Telemetry(tel.t_s, np.linspace(0, 6, tel.t_s.size), tel.eps_rad, tel.mu_rad, tel.lam_rad, 0, True)
    with pytest.raises(TelemetryError, match="no yaw stop"):
        estimate(spin, study, "lsq")
    psi = np.linspace(0, 6, tel.t_s.size)
    psi[10:12] = psi[10]  # a stop of two samples
    with pytest.raises(TelemetryError, match="at least 3 per stop"):
        estimate(Telemetry(tel.t_s, psi, tel.eps_rad, tel.mu_rad, tel.lam_rad, 0, True), study, "lsq")
    with pytest.raises(ConfigError, match="noise.ehs_white_deg"):
        make_study(noise={"ehs_white_deg": 0.0})
    with pytest.raises(ConfigError, match="noise.ehs_markov_time_s"):
        make_study(noise={"ehs_markov_deg": 0.01})
    with pytest.raises(ConfigError, match="noise.ehs_sample_period_s"):  # a step given that does not divide it
        make_study(noise={"ehs_sample_period_s": 0.3}, simulation={"dt_s": 0.2})
    assert make_study(noise={"ehs_sample_period_s": 0.3}).simulation.dt_s == pytest.approx(0.15)  # derived
    off_grid = Telemetry(tel.t_s + np.where(np.arange(tel.t_s.size) == 40, 0.07, 0.0), tel.psi_p_rad, tel.eps_rad,
                         tel.mu_rad, tel.lam_rad, 0, True)
    with pytest.raises(TelemetryError, match="sample grid"):
        estimate(off_grid, replace(study, noise=replace(study.noise, ehs_sample_period_s=0.2)), "lsq")


def test_information_does_not_depend_on_the_gains_when_every_loop_sample_is_recorded():
    # Input-driven form: the gains multiply recorded signals only. The residual dependence
    # (about 1 %) is the continuous attitude inside a held 1 s sample; decimated telemetry
    # loses the loop's inputs, and then the gains matter (factors of 0.6 to 2.8 here).
    noise = {"ehs_sample_period_s": 1.0, "ehs_white_deg": 0.02, "gyro_arw_deg_sqrt_h": 0.002}
    ratios = {}
    for every in (1, 10):
        sig = []
        for gains in ({"k1": 0.03, "k2": 0.2, "k3": 0.03}, {"k1": 0.06, "k2": 0.08, "k3": 0.01}):
            st = make_study(dwell=600.0, noise=noise, gyrocompass={"gains": gains},
                            simulation={"telemetry_every": every})
            info = ident.fisher_information(design_telemetry(st), st, KEYS)
            sig.append(np.sqrt(np.diag(np.linalg.inv(info))))
        ratios[every] = sig[0] / sig[1]
    assert np.all(np.abs(ratios[1] - 1) < 0.03), ratios[1]
    assert np.max(np.abs(ratios[10] - 1)) > 0.3, ratios[10]


@pytest.mark.slow  # 50 s of compiles of its own (the probe's models); nuisance scale factors stay in the default run
def test_gyro_scale_factors_as_nuisance():
    # Scale factors act during slews (the paper leaves them out). Noise-free, 100-300 ppm bias the
    # slew-model estimate without them by percent; the default auto finds them (its scale-factor probe) and
    # carries them, with a warning; estimated as nuisance with a spec prior they are recovered.
    errors = {"ehs": {"bias_roll_arcmin": 6.0, "bias_pitch_arcmin": -4.0},
              "gyro": {"drift_x_deg_h": 0.3, "drift_y_deg_h": -0.2, "drift_z_deg_h": 0.5,
                       "scale_factor_x_ppm": 300, "scale_factor_y_ppm": 200, "scale_factor_z_ppm": -100}}
    study = make_study(stops=(17, 133, 251, 305), dwell=300.0, errors=errors, noise={"ehs_sample_period_s": 1.0})
    tel = simulate_telemetry(study)[0]
    forced = estimate(tel, replace(study, estimation=replace(study.estimation, slews="model")), "lsq")
    assert max(rel_errors(forced, study).values()) > 0.1
    auto = estimate(tel, study, "lsq")
    assert auto["slews"]["scale_factor_test"]["used"] and max(rel_errors(auto, study).values()) < 1e-4
    assert auto["slews"]["scale_factor_test"]["scale_factors_ppm"]["y"] == pytest.approx(200, rel=1e-2)
    assert any("gyro scale factors the config does not declare" in w for w in auto["warnings"])
    with_sf = replace(study, estimation=replace(study.estimation, scale_factor_prior=1e-3))
    est = estimate(tel, with_sf, "lsq")
    assert max(rel_errors(est, study).values()) < 1e-4
    sf = est["nuisance"]["gyro_scale_factor"]
    assert sf["gyro_scale_factor_y"] == pytest.approx(200e-6, rel=1e-3)


def test_a_study_calibrated_by_lsq_reaches_eq15_after_one_short_pass():
    from calibopt.calibration import run_study

    errors = {"ehs": {"bias_roll_arcmin": 20.0, "bias_pitch_arcmin": -15.0},
              "gyro": {"drift_x_deg_h": 0.3, "drift_y_deg_h": -0.2, "drift_z_deg_h": 0.5,
                       "misalignment_x_arcsec": 30.0, "misalignment_y_arcsec": -20.0, "misalignment_z_arcsec": 40.0}}
    study = make_study(dwell=200.0, errors=errors, calibration={"method": "lsq", "passes": 1, "verify_s": 4000.0})
    r = run_study(study)
    for ax in ("roll", "yaw", "pitch"):
        assert r["post_calibration_error_rad"][ax] == pytest.approx(r["eq15_prediction_rad"][ax], rel=0.02)
    fp = r["passes"][0]["estimates"]["four-position"]["error_vs_truth"]
    ls = r["passes"][0]["estimates"]["lsq"]["error_vs_truth"]
    assert all(abs(ls[k]) < 0.01 * abs(fp[k]) for k in KEYS)  # 200 s stops: eq. (14) sees transients


def _eq12_telemetry(sigma_rad=0.0, seed=0):
    """Telemetry of an independent eq. (12) simulator (no slew kinematics); truth of the five."""
    import eq12_reference as ref

    a = ref.ARCSEC
    phi, delta = (120 * a, -90 * a), (20 * a, -30 * a, 10 * a)
    drift = tuple(v * ref.DEG / 3600 for v in (0.05, -0.08, 0.03))
    cols = ref.simulate((15, 110, 200, 290, 20), (500, 700, 600, 800, 300), 1.1068e-3, (0.03, 0.2, 0.03),
                        phi, delta, drift, (60 * a, -200 * a, 30 * a), sigma_rad, seed)
    tel = Telemetry(cols[0], cols[1], cols[2], cols[3], cols[2] * np.cos(cols[1]) + cols[3] * np.sin(cols[1]), 0, True)
    truth = dict(zip(KEYS, (phi[0] - delta[0], phi[1] - delta[2], *drift)))
    return tel, truth


def test_telemetry_whose_slews_the_model_contradicts_is_estimated_from_the_stops():
    # eq. (12) has no psi' term: in its world the attitude error does not turn with the body in a
    # slew, which the nonlinear model (and a real spacecraft) does. The slew model then biases the
    # estimate by tens of percent; `slews: auto` sees it (Hausman test) and uses the stops alone.
    tel, truth = _eq12_telemetry()
    study = make_study(noise={"ehs_sample_period_s": 1.0})
    modelled = lsq.estimate_lsq(tel, replace(study, estimation=replace(study.estimation, slews="model")))
    assert max(abs(modelled["corrections"][k] - truth[k]) / abs(truth[k]) for k in KEYS) > 0.2
    est = estimate(tel, study, "lsq")
    assert est["slews"]["used"] == "reset" and est["slews"]["test"]["p_value"] < lsq.SLEW_TEST_ALPHA
    assert est["warnings"][0].startswith("the slew model was rejected (p = ")  # a fallback is never silent
    rel = {k: abs(est["corrections"][k] - truth[k]) / abs(truth[k]) for k in KEYS}
    # what is left is second order: eq. (12) is linear, calibopt's model is not (errors ~ 100 arcsec)
    assert max(rel.values()) < 0.01, rel


def test_noisy_eq12_telemetry_gives_honest_sigmas_from_the_stops():
    # `slews: reset` makes no assumption about the slews: on telemetry of the other model of them
    # its errors stay within its (much larger) sigmas. (With 72 arcsec of noise per sample the
    # tests of `auto` do not always see the difference: the slews are where the modelled fit gets
    # its EHS information, and a wrong slew model is absorbed by the biases; docs/estimation.md.)
    noise = {"ehs_sample_period_s": 1.0, "ehs_white_deg": 0.02}
    study = make_study(noise=noise)
    study = replace(study, estimation=replace(study.estimation, slews="reset"))
    z = []
    for seed in range(6):
        tel, truth = _eq12_telemetry(0.02 * np.pi / 180, seed)
        est = estimate(tel, study, "lsq")
        assert est["slews"]["used"] == "reset"
        z.append([(est["corrections"][k] - truth[k]) / est["sigma"][k] for k in KEYS])
    assert np.max(np.abs(z)) < 4.0 and np.sqrt(np.mean(np.square(z))) < 1.6


def test_auto_keeps_the_slew_model_on_telemetry_it_explains():
    study = make_study(dwell=400.0, noise={"ehs_sample_period_s": 1.0, "ehs_white_deg": 0.02})
    for seed in range(3):
        st = replace(study, seed=200 + seed)
        est = estimate(simulate_telemetry(st)[0], st, "lsq")
        assert est["slews"]["used"] == "model" and est["slews"]["test"]["p_value"] > lsq.SLEW_TEST_ALPHA
    reset = lsq.estimate_lsq(simulate_telemetry(study)[0],
                             replace(study, estimation=replace(study.estimation, slews="reset")))
    assert reset["slews"]["used"] == "reset"
    assert reset["sigma"]["ehs_roll_rad"] > 3 * est["sigma"]["ehs_roll_rad"]  # the price of ignoring slews


@pytest.mark.parametrize("stabilisation", [{"mode": "ideal"},
                                           pytest.param({"mode": "finite", "time_constant_s": 3.571,
                                                         "attitude_gain_1_s": 0.1429}, marks=pytest.mark.slow),
                                           {"mode": "second_order", "natural_frequency_rad_s": 0.2, "damping": 0.7}],
                         ids=["ideal", "finite", "second_order"])
def test_every_stabilisation_mode_flies_and_estimates_honestly(stabilisation):
    """Telemetry flown in each attitude-loop mode, estimated with the matching config (default slews: auto):
    every fit converges (the finite loop used to diverge after its first step, issue 11) and the errors are
    consistent with the sigmas over 8 draws."""
    from calibopt import estimate, simulate_telemetry, study_from_dict
    from calibopt.calibration import true_corrections

    study = study_from_dict({
        "name": "stab", "seed": 3, "orbit": {"w0_rad_s": 1.1068e-3},
        "gyrocompass": {"gains": {"k1": 0.03, "k2": 0.2, "k3": 0.03}, "stabilisation": stabilisation},
        "errors": {"ehs": {"bias_roll_deg": 0.1, "bias_pitch_deg": -0.05},
                   "gyro": {"drift_x_deg_h": 0.05, "drift_y_deg_h": -0.03, "drift_z_deg_h": 0.02,
                            "misalignment_z_arcmin": 1.0}},
        "noise": {"ehs_sample_period_s": 1.0, "ehs_white_deg": 0.02},
        "maneuver": {"stops_deg": [0, 90, 180, 270], "dwell_s": 600, "slew_rate_deg_s": 1.0}})
    if stabilisation["mode"] == "second_order":  # the mapping of docs/physics.md
        assert study.loop.stab_time_constant_s == pytest.approx(1 / (2 * 0.7 * 0.2))
        assert study.loop.stab_attitude_gain_1_s == pytest.approx(0.2 / (2 * 0.7))
    truth = true_corrections(study.errors)
    z = []
    for tel in simulate_telemetry(study, n_draws=8):
        est = estimate(tel, study)
        assert est.success, est.message
        z.append([(est.corrections[k] - truth[k]) / est.sigma[k] for k in truth])
    z = np.array(z)
    assert np.all(np.abs(z) < 4.5), z
    assert np.all(np.abs(z.mean(axis=0)) < 3 / np.sqrt(8)), z.mean(axis=0)  # no bias beyond 3 standard errors
    assert np.all(np.sqrt((z**2).mean(axis=0)) < 1.7), np.sqrt((z**2).mean(axis=0))


def test_fit_stabilisation_recovers_the_loop_from_a_rough_spec_and_stays_honest():
    """The loop flies wn 0.2 rad/s, zeta 0.7; the config says wn 0.3, zeta 0.5 (prior 20 %) and fits them:
    the fitted wn lies within 3 sigma of the truth and far from the spec, the estimates are consistent."""
    from calibopt import ConfigError, estimate, simulate_telemetry, study_from_dict
    from calibopt.calibration import true_corrections

    def make(wn, zeta, **est):
        return study_from_dict({
            "name": "fit", "seed": 8, "orbit": {"w0_rad_s": 1.1068e-3},
            "gyrocompass": {"gains": {"k1": 0.03, "k2": 0.2, "k3": 0.03},
                            "stabilisation": {"mode": "second_order", "natural_frequency_rad_s": wn, "damping": zeta}},
            "errors": {"ehs": {"bias_roll_deg": 0.1, "bias_pitch_deg": -0.05},
                       "gyro": {"drift_x_deg_h": 0.05, "drift_y_deg_h": -0.03, "drift_z_deg_h": 0.02}},
            "noise": {"ehs_sample_period_s": 1.0, "ehs_white_deg": 0.005},
            "estimation": est, "maneuver": {"stops_deg": [0, 90, 180, 270], "dwell_s": 600, "slew_rate_deg_s": 1.0}})

    fly = make(0.2, 0.7)
    cfg = make(0.3, 0.5, fit_stabilisation=True, stabilisation_prior_percent=20)
    assert cfg.estimation.fit_stabilisation and cfg.estimation.stabilisation_prior == 0.2
    truth = true_corrections(fly.errors)
    for tel in simulate_telemetry(fly, n_draws=2, seed=21):
        est = estimate(tel, cfg)
        assert est.success, est.message
        loop = est["nuisance"]["stabilisation"]
        assert abs(loop["natural_frequency_rad_s"] - 0.2) < 3 * loop["natural_frequency_sigma_rad_s"], loop
        assert abs(loop["natural_frequency_rad_s"] - 0.3) > 3 * loop["natural_frequency_sigma_rad_s"], loop
        assert abs(loop["damping"] - 0.7) < 3 * loop["damping_sigma"] + 0.05, loop
        z = [(est.corrections[k] - truth[k]) / est.sigma[k] for k in truth]
        assert np.all(np.abs(z) < 4), z
    with pytest.raises(ConfigError, match="estimation.fit_stabilisation"):
        study_from_dict({"orbit": {"w0_rad_s": 1.1068e-3},
                         "gyrocompass": {"gains": {"k1": 0.03, "k2": 0.2, "k3": 0.03}},
                         "estimation": {"fit_stabilisation": True}, "maneuver": {"stops_deg": [0, 90], "dwell_s": 60}})


def test_scale_factor_prior_keeps_the_slews_and_stays_honest():
    """200 ppm gyro scale factors in the telemetry: with estimation.gyro_scale_factor_ppm the slews keep their
    information (EHS sigmas within 2x of telemetry without scale factors) and the errors match the sigmas."""
    from calibopt import estimate, simulate_telemetry, study_from_dict
    from calibopt.calibration import true_corrections

    base = {"name": "sf", "seed": 5, "orbit": {"w0_rad_s": 1.1068e-3},
            "gyrocompass": {"gains": {"k1": 0.03, "k2": 0.2, "k3": 0.03}},
            "errors": {"ehs": {"bias_roll_deg": 0.1, "bias_pitch_deg": -0.05},
                       "gyro": {"drift_x_deg_h": 0.05, "drift_y_deg_h": -0.03, "drift_z_deg_h": 0.02}},
            "noise": {"ehs_sample_period_s": 1.0, "ehs_white_deg": 0.02},
            "maneuver": {"stops_deg": [0, 90, 180, 270], "dwell_s": 600, "slew_rate_deg_s": 1.0}}
    plain = study_from_dict(base)
    sigma_plain = estimate(simulate_telemetry(plain)[0], plain).sigma
    sf = {**base, "errors": {**base["errors"], "gyro": {**base["errors"]["gyro"], "scale_factor_x_ppm": 200,
                                                         "scale_factor_y_ppm": -200, "scale_factor_z_ppm": 200}}}
    flown = study_from_dict(sf)
    matching = study_from_dict({**sf, "estimation": {"gyro_scale_factor_ppm": [200, 200, 200]}})
    assert matching.estimation.scale_factor_prior == pytest.approx(200e-6)
    truth = true_corrections(flown.errors)
    z = []
    for tel in simulate_telemetry(flown, n_draws=6):
        est = estimate(tel, matching)
        assert est.success and est.slews["used"] == "model", est.message
        for k in ("ehs_roll_rad", "ehs_pitch_rad"):
            assert est.sigma[k] < 2 * sigma_plain[k]
        z.append([(est.corrections[k] - truth[k]) / est.sigma[k] for k in truth])
    z = np.array(z)
    assert np.all(np.abs(z) < 4) and np.all(np.abs(z.mean(axis=0)) < 3 / np.sqrt(6)), z


def test_the_direct_l2_step_agrees_with_clarabel():
    """The unconstrained L2 step is solved directly (the triangular system of the QR); with bounds that are not
    active (an instrument spec 100 times the errors) every step is a cvxpy + Clarabel problem, and it gives the
    same estimate and sigmas; the Huber steps go through Clarabel too."""
    study = make_study(dwell=300.0, noise={"ehs_sample_period_s": 1.0, "ehs_white_deg": 0.01})
    tel = simulate_telemetry(study)[0]
    direct = estimate(tel, study, "lsq")
    assert all(it["solver_status"] == "optimal (direct solve)" for it in direct["iterations"])
    loose = {k: 100 * abs(direct["corrections"][k]) + (1e-3 if k.endswith("_rad") else 1e-5) for k in KEYS}
    checked = estimate(tel, replace(study, estimation=replace(study.estimation, bounds=loose)), "lsq")
    assert all(it["solver_status"] == "optimal" for it in checked["iterations"])  # Clarabel agreed
    for k in KEYS:
        assert checked["corrections"][k] == pytest.approx(direct["corrections"][k], rel=1e-6,
                                                          abs=1e-4 * direct["sigma"][k])
        assert checked["sigma"][k] == pytest.approx(direct["sigma"][k], rel=1e-9)
    hub = estimate(tel, replace(study, estimation=replace(study.estimation, loss="huber")), "lsq")
    assert hub["iterations"][0]["solver_status"] in ("optimal", "optimal_inaccurate")
