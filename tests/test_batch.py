"""The batched Monte Carlo loop: equal to the single-run path and the VM, reproducible, split-invariant."""

import sys
from pathlib import Path

import numpy as np
import pytest

from calibopt.model.gyrocompass import OUTPUT_NAMES, PARAM_INDEX
from calibopt.model.linear import nominal_params
from calibopt.sim import batch
from calibopt.sim.noise import NoiseModel, PeriodicError
from calibopt.sim.program import Stop, YawProgram
from calibopt.sim.simulator import Simulator, initial_state
from calibopt.units import DEG

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import numpy_rk4  # noqa: E402

W0 = 1.1068e-3
NOISE = NoiseModel(ehs_sample_period_s=1.0, ehs_white_rad=0.02 * DEG, ehs_markov_rad=0.01 * DEG,
                   ehs_markov_time_s=300.0, gyro_arw_rad_sqrt_s=0.002 * DEG / 60,
                   gyro_bias_markov_rad_s=1e-7, gyro_bias_markov_time_s=500.0,
                   periodic=PeriodicError(roll_rad=1e-4, pitch_rad=5e-5, roll_phase_rad=0.3, harmonic=2))


@pytest.fixture(scope="module")
def case():
    prog = YawProgram.build([Stop(a * DEG, 120.0) for a in (0, 90, 180, 270)], 1.0 * DEG, 0.2, align_steps=5)
    rng = np.random.default_rng(5)
    p = np.tile(nominal_params(0.03, 0.2, 0.03, W0), (11, 1))  # 11: not a multiple of the lane count
    for name, sig in (("ehs_bias_roll_rad", 1e-3), ("ehs_bias_pitch_rad", 1e-3), ("ehs_mount_x_rad", 5e-4),
                      ("gyro_misalignment_y_rad", 1e-4), ("gyro_drift_x_rad_s", 1e-6), ("gyro_drift_z_rad_s", 1e-6),
                      ("gyro_scale_factor_y", 1e-4)):
        p[:, PARAM_INDEX[name]] = sig * rng.standard_normal(11)
    x0 = initial_state(Simulator().model, 0.0, (1e-3, -2e-3, 5e-4))
    return prog, p, x0


def test_batched_equals_the_single_run_path_and_the_vm(case):
    prog, p, x0 = case
    r = batch.run_monte_carlo(prog, p, x0, NOISE, 9, W0, trace_every=1)
    exact = batch.run_monte_carlo(prog, p, x0, NOISE, 9, W0, trace_every=1, vector_math=False)
    sim, vm = Simulator(backend="compiled"), Simulator(backend="vm")
    for i in (0, 4, 10):
        nz = NOISE.generate(9, i, prog.n_steps, prog.dt_s, W0)
        s = sim.run(prog, p[i], x0, nz)
        # libm per lane: bitwise the scalar compiled path (up to the generator's own libm/numpy rounding)
        np.testing.assert_allclose(exact.trace[i], s.y, rtol=0, atol=1e-15)
        np.testing.assert_allclose(r.trace[i], s.y, rtol=0, atol=1e-13)  # libmvec: a few ulp per call
        np.testing.assert_allclose(r.x_final[i], s.x_final, rtol=0, atol=1e-13)
    v = vm.run(prog, p[3], x0, NOISE.generate(9, 3, prog.n_steps, prog.dt_s, W0))
    np.testing.assert_allclose(r.trace[3], v.y, rtol=0, atol=1e-13)


def test_numpy_transcription_agrees_with_the_casadi_model(case):
    prog, p, x0 = case
    nz = NOISE.generate(9, 0, prog.n_steps, prog.dt_s, W0)
    xf, _ = numpy_rk4.run(prog, p[:3], x0, np.stack([nz] * 3))
    s = Simulator().run(prog, p[0], x0, nz)
    np.testing.assert_allclose(xf[0], s.x_final, atol=1e-14)


def test_results_do_not_depend_on_threads_or_batch_split(case):
    prog, p, x0 = case
    full = batch.run_monte_carlo(prog, p, x0, NOISE, 123, W0, trace_every=7, n_threads=2)
    one = batch.run_monte_carlo(prog, p, x0, NOISE, 123, W0, trace_every=7, n_threads=1)
    part = batch.run_monte_carlo(prog, p[6:9], x0, NOISE, 123, W0, trace_every=7, sample_offset=6)
    single = batch.run_monte_carlo(prog, p[10], x0, NOISE, 123, W0, trace_every=7, sample_offset=10)
    assert np.array_equal(full.trace, one.trace) and np.array_equal(full.x_final, one.x_final)
    assert np.array_equal(full.trace[6:9], part.trace)
    assert np.array_equal(full.trace[10:], single.trace)  # a batch of size 1
    again = batch.run_monte_carlo(prog, p, x0, NOISE, 123, W0, trace_every=7)
    other = batch.run_monte_carlo(prog, p, x0, NOISE, 124, W0, trace_every=7)
    assert np.array_equal(full.trace, again.trace)
    assert not np.allclose(full.trace, other.trace)


def test_in_loop_statistics(case):
    prog, p, x0 = case
    windows = [(100, 600), (2000, 2600)]
    r = batch.run_monte_carlo(prog, p, x0, NOISE, 1, W0, windows=windows, tail_steps=250, trace_every=1)
    for (a, b), got in zip(windows, r.window_mean.transpose(1, 0, 2)):
        np.testing.assert_allclose(got, r.trace[:, a:b, 3:6].mean(axis=1), rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(r.tail_mean, r.trace[:, -250:].mean(axis=1), rtol=1e-12, atol=1e-18)
    assert r.tail("roll").shape == (11,) and OUTPUT_NAMES[0] == "roll"
    lean = batch.run_monte_carlo(prog, p, x0, NOISE, 1, W0, windows=windows, tail_steps=250)
    assert lean.trace is None and np.array_equal(lean.window_mean, r.window_mean)


def test_generator_statistics():
    """The counter-based generator has the noise model's moments (numpy reference, 1e5 draws)."""
    m = NoiseModel(ehs_sample_period_s=1.0, ehs_white_rad=2e-4, ehs_markov_rad=1e-4, ehs_markov_time_s=50.0,
                   gyro_arw_rad_sqrt_s=1e-6)
    n = NoiseModel(ehs_sample_period_s=1.0, ehs_white_rad=2e-4)
    dt = 0.2
    z = n.generate(3, 0, 500_000, dt, W0)
    ehs = z[::5, 0]
    assert ehs.std() == pytest.approx(2e-4, rel=0.01) and abs(ehs.mean()) < 4 * 2e-4 / np.sqrt(ehs.size)
    assert abs(np.corrcoef(ehs[1:], ehs[:-1])[0, 1]) < 0.01
    g = m.generate(3, 1, 500_000, dt, W0)
    gm = g[::5, 1] - NoiseModel(ehs_sample_period_s=1.0, ehs_white_rad=2e-4).generate(3, 1, 500_000,
                                           dt, W0)[::5, 1]
    assert gm.std() == pytest.approx(1e-4, rel=0.1)
    assert np.corrcoef(gm[50:], gm[:-50])[0, 1] == pytest.approx(np.exp(-1), abs=0.05)
    assert g[:, 2].std() == pytest.approx(1e-6 / np.sqrt(dt), rel=0.01)  # angle random walk per step


def test_scaled_noise_is_the_same_draw_k_times_larger():
    """``NoiseModel.scaled(k)`` (the robust design's "every sigma x k") scales every term: the EHS white, its
    Gauss-Markov error, the periodic error, the gyro white, angle random walk, bias instability and bias random
    walk. Every term is linear in its sigma, so draw i of a seed is exactly k times draw i of the declared noise
    (a term left unscaled breaks this)."""
    n = NoiseModel(ehs_sample_period_s=1.0, ehs_white_rad=2e-4, ehs_markov_rad=1e-4, ehs_markov_time_s=50.0,
                   periodic=PeriodicError(roll_rad=3e-5, pitch_rad=-2e-5, harmonic=2), gyro_white_rad_s=1e-7,
                   gyro_arw_rad_sqrt_s=1e-6, gyro_bias_markov_rad_s=5e-8, gyro_bias_markov_time_s=600.0,
                   gyro_bias_random_walk_rad_s_sqrt_s=1e-9)
    k = 2.5
    s = n.scaled(k)
    assert (s.ehs_markov_time_s, s.gyro_bias_markov_time_s, s.ehs_sample_period_s) == (50.0, 600.0, 1.0)
    np.testing.assert_allclose(s.generate(7, 3, 5000, 0.2, W0), k * n.generate(7, 3, 5000, 0.2, W0),
                               rtol=1e-12, atol=1e-24)
    assert n.scaled(1.0) is n


def test_bad_arguments(case):
    prog, p, x0 = case
    with pytest.raises(ValueError, match="params"):
        batch.run_monte_carlo(prog, p[:, :5], x0, None, 0, W0)
    with pytest.raises(ValueError, match="windows"):
        batch.run_monte_carlo(prog, p, x0, None, 0, W0, windows=[(10, 5)])


def test_without_a_compiler_the_vm_gives_the_same_statistics(case, monkeypatch):
    prog, p, x0 = case
    fast = batch.run_monte_carlo(prog, p[:2], x0, NOISE, 5, W0, windows=[(10, 200)], tail_steps=50, trace_every=9)
    monkeypatch.setenv("CC", "/nonexistent/cc")  # the compiler named is not there: the VM
    batch.forget_libraries()
    try:
        slow = batch.run_monte_carlo(prog, p[:2], x0, NOISE, 5, W0, windows=[(10, 200)], tail_steps=50,
                                     trace_every=9)
    finally:
        batch.forget_libraries()
    np.testing.assert_allclose(slow.trace, fast.trace, atol=1e-13)
    np.testing.assert_allclose(slow.window_mean, fast.window_mean, atol=1e-13)
    np.testing.assert_allclose(slow.tail_mean, fast.tail_mean, atol=1e-13)
