"""Fits in lockstep (a Monte Carlo's draws, their trajectories one per SIMD lane): the results of the fits alone."""

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

import calibopt.design.campaign as campaign
from calibopt import load_study
from calibopt.calibration import simulate_telemetry
from calibopt.choices import Method, SlewHandling
from calibopt.design.campaign import Arm, run_chunk
from calibopt.design.maneuvers import four_position_fitted
from calibopt.design.run import problem_from_study
from calibopt.errors import CalibOptError
from calibopt.estimation import kalman_lanes, lockstep, lsq
from calibopt.estimation.gauss_newton import TrajectoryRequest
from calibopt.estimation.problem import initial_guess, reset_problem
from calibopt.estimation.sample_lanes import lane_width, lanes_library
from calibopt.sections import as_spec

EST = [f"est_{k}" for k in ("ehs_roll_rad", "ehs_pitch_rad", "gyro_drift_x_rad_s", "gyro_drift_y_rad_s",
                            "gyro_drift_z_rad_s")]


@pytest.fixture(scope="module")
def leo(repo):
    study = load_study(repo / "studies" / "realistic_leo.yaml", need_maneuver=False)
    fpd = four_position_fitted(problem_from_study(study), study)
    return study, fpd


def _one_by_one(tels, spec, analysis=False):
    out = []
    for tel in tels:
        try:
            out.append(lsq.estimate_lsq(tel, spec, analysis))
        except Exception as exc:  # noqa: BLE001 - as estimate_lsq_many hands it back
            out.append(exc)
    return out


def test_a_campaigns_draws_fitted_in_lockstep_equal_the_fits_alone(leo, monkeypatch):
    study, fpd = leo
    arms = [Arm("lsq", fpd, Method.LSQ), Arm("stops only", fpd, Method.LSQ, SlewHandling.RESET)]
    n = lane_width() + 1  # one full set of lanes and a fit alone on its grid (its own pass)
    together = pd.DataFrame(run_chunk(study, arms, 0, n))
    monkeypatch.setattr(campaign, "estimate_lsq_many", _one_by_one)
    alone = pd.DataFrame(run_chunk(study, arms, 0, n))
    assert len(together) == 2 * n and together["success"].all()
    assert (together["success"] == alone["success"]).all()
    # the same Gauss-Newton iterations on trajectories equal to a few ulp (glibc's vector sin and cos)
    np.testing.assert_allclose(together[EST].to_numpy(), alone[EST].to_numpy(), rtol=1e-9, atol=0)
    assert not np.array_equal(together["est_ehs_roll_rad"], together["true_ehs_roll_rad"])


def test_lane_trajectories_restart_at_the_stops_as_the_fits_own(repo, monkeypatch):
    flown = load_study(repo / "studies" / "realistic_leo.yaml")  # its own maneuver
    tels = simulate_telemetry(flown, n_draws=3, seed=11)
    spec = as_spec(flown)
    probs = [reset_problem(t, spec) for t in tels]
    assert probs[0].reset_nodes
    rng = np.random.default_rng(2)
    reqs = []
    for p in probs:
        x0 = initial_guess(p)
        starts = tuple(x0 + 1e-4 * rng.standard_normal(x0.size) for _ in range(1 + len(p.reset_nodes)))
        reqs.append(TrajectoryRequest(p, 1e-6 * rng.standard_normal(len(p.keys)), starts))
    keys = {lockstep.grid_key(r) for r in reqs}
    assert len(keys) == 1  # one program on one grid
    lib = lanes_library(probs[0].fns)
    assert lib is not None
    for r, (x, h0) in zip(reqs, lockstep.trajectories(reqs, lib)):
        x1, h1 = r.prob.trajectory(r.theta_all, list(r.starts))
        np.testing.assert_allclose(x, x1, rtol=0, atol=1e-13)
        np.testing.assert_allclose(h0, h1, rtol=0, atol=1e-13)
    # the filter for all lanes at once: each fit's rows bitwise its own filter's along the same trajectory, with each
    # node's Jacobians made in the filter's loop (the model's co_jac_node), and from each fit's Jacobian buffers
    refs = lockstep.trajectories(reqs, lib)
    reqs_rows = [replace(r, rows=True) for r in reqs]
    assert kalman_lanes.node_lanes_library(probs[0].fns) is not None
    # the trajectories made in the filter's own pass (each node's sample map gives the next state): the same states,
    # signals and rows as the trajectory pass and the filter after it
    for (x, h0, got), (x1, h1), alone in zip(lockstep.rows_with_trajectories(reqs_rows), refs,
                                             lockstep.rows_in_lanes(reqs_rows, refs)):
        np.testing.assert_array_equal(x, x1)
        np.testing.assert_array_equal(h0, h1)
        np.testing.assert_array_equal(got.w_e0, alone.w_e0)
        np.testing.assert_array_equal(got.r_aug, alone.r_aug)
    for fused in (True, False):
        if not fused:
            monkeypatch.setattr(kalman_lanes, "node_lanes_library", lambda fns: None)
        together = lockstep.rows_in_lanes(reqs_rows, refs)
        assert together is not None
        for r, ref, got in zip(reqs_rows, refs, together):
            alone = r.prob.rows(r.theta_all, list(r.starts), reduce=True, reference=ref)
            np.testing.assert_array_equal(got.w_e0, alone.w_e0)
            np.testing.assert_array_equal(got.r_aug, alone.r_aug)
            np.testing.assert_array_equal(got.w_E32, alone.w_E32)
            assert got.n_data == alone.n_data
    # another program is another grid
    other = replace(probs[1], reset_nodes=())
    assert lockstep.grid_key(TrajectoryRequest(other, reqs[1].theta_all, reqs[1].starts[:1])) not in keys


def test_a_fit_that_fails_in_lockstep_fails_alone_and_the_others_go_on(repo):
    flown = load_study(repo / "studies" / "realistic_leo.yaml")  # its own maneuver
    tels = simulate_telemetry(flown, n_draws=3, seed=4)
    spec = as_spec(flown)
    one_stop = tels[1].keep(tels[1].t_s < tels[1].t_s[0] + 300.0)  # the first stop alone: unidentifiable
    out = lsq.estimate_lsq_many([tels[0], one_stop, tels[2]], spec)
    assert isinstance(out[1], CalibOptError)
    with pytest.raises(type(out[1])):
        lsq.estimate_lsq(one_stop, spec, analysis=False)
    for got, tel in ((out[0], tels[0]), (out[2], tels[2])):
        want = lsq.estimate_lsq(tel, spec, analysis=False)
        assert got.success and want.success
        for k, v in want["corrections"].items():
            assert got["corrections"][k] == pytest.approx(v, rel=1e-9, abs=0)
        for k, v in want["sigma"].items():
            assert got["sigma"][k] == pytest.approx(v, rel=1e-9, abs=0)
