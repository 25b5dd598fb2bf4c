"""Compiled RK4 vs the CasADi VM vs scipy's solve_ivp; batches; the compiled-code cache."""

import multiprocessing
import os
import shutil
import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

from calibopt import codegen as compiled
from calibopt.codegen.cache import cache_key
from calibopt.errors import CompileError
from calibopt.model.gyrocompass import PARAM_INDEX, build_model
from calibopt.model.linear import nominal_params
from calibopt.sim.program import Stop, YawProgram
from calibopt.sim.reference import solve_ivp_segments
from calibopt.sim.simulator import Simulator, generate_source, initial_state
from paper_values import DRIFT_RAD_S, K1, K2, K3, MISALIGNMENT_RAD, PHI_GAMMA_RAD, PHI_THETA_RAD, W0_LEO_RAD_S

#: RK4 at dt = 0.2 s against DOP853 at rtol 1e-12 on the nonlinear model [rad].
RK4_VS_REFERENCE_ATOL_RAD = 1e-9


def _paper_params(mode: str = "ideal") -> np.ndarray:
    p = nominal_params(K1, K2, K3, W0_LEO_RAD_S)
    p[PARAM_INDEX["ehs_bias_roll_rad"]], p[PARAM_INDEX["ehs_bias_pitch_rad"]] = PHI_GAMMA_RAD, PHI_THETA_RAD
    for a, d, m in zip("xyz", DRIFT_RAD_S, MISALIGNMENT_RAD):
        p[PARAM_INDEX[f"gyro_drift_{a}_rad_s"]] = d
        p[PARAM_INDEX[f"gyro_misalignment_{a}_rad"]] = m
    p[PARAM_INDEX["gyro_scale_factor_x"]] = 2e-4
    p[PARAM_INDEX["stab_gain_1_s"]], p[PARAM_INDEX["stab_inv_tau_1_s"]] = 0.2, 0.5
    return p


def _maneuver() -> YawProgram:
    """Stops with slews of both directions and a non-multiple-of-90 angle."""
    stops = [Stop(0.0, 150.0), Stop(np.deg2rad(90), 120.0), Stop(np.deg2rad(217), 100.0), Stop(np.deg2rad(10), 80.0)]
    return YawProgram.build(stops, np.deg2rad(2.0), 0.2)


@pytest.mark.parametrize("mode", ["ideal", "finite"])
def test_compiled_equals_virtual_machine(mode):
    prog = _maneuver()
    p = _paper_params(mode)
    noise = np.random.default_rng(4).normal(size=(prog.n_steps, 5)) * 1e-5
    a = Simulator(mode, backend="compiled").run(prog, p, noise=noise)
    b = Simulator(mode, backend="vm").run(prog, p, noise=noise)
    assert a.backend == "compiled" and b.backend == "vm"
    # -ffp-contract=off: the same operations in the same order (docs/physics.md, "Numerics")
    np.testing.assert_allclose(a.y, b.y, rtol=0, atol=1e-15)
    np.testing.assert_allclose(a.x_final, b.x_final, rtol=0, atol=1e-15)


@pytest.mark.parametrize("mode", ["ideal", "finite"])
def test_compiled_rk4_matches_solve_ivp(mode):
    """Nonlinear closed loop with slews: RK4 (compiled) vs DOP853, segment by segment."""
    prog = _maneuver()
    p = _paper_params(mode)
    model = build_model(mode)
    res = Simulator(mode, backend="compiled").run(prog, p)
    states = solve_ivp_segments(model, prog, p, initial_state(model, 0.0))
    zero = np.zeros(5)
    for seg, x in zip(prog.segments, states):
        k = seg.last_step if seg is not prog.segments[-1] else None
        y_ref = np.array(model.outputs(x, p, seg.yaw_end_rad, zero)).ravel()
        y_rk4 = res.y[k] if k is not None else np.array(model.outputs(res.x_final, p, seg.yaw_end_rad, zero)).ravel()
        np.testing.assert_allclose(y_rk4, y_ref, rtol=0, atol=RK4_VS_REFERENCE_ATOL_RAD)


def test_batch_equals_single_runs():
    prog = YawProgram.build([Stop(0.0, 60.0), Stop(np.deg2rad(90), 60.0)], np.deg2rad(1.0), 0.2)
    rng = np.random.default_rng(9)
    sim = Simulator(backend="compiled")
    for n in (1, 3):
        params = np.tile(_paper_params(), (n, 1))
        params[:, PARAM_INDEX["ehs_bias_roll_rad"]] *= rng.uniform(0.5, 1.5, n)
        noise = rng.normal(size=(n, prog.n_steps, 5)) * 1e-5
        batch = sim.run_batch(prog, params, noise=noise, decim=7)
        for i in range(n):
            single = sim.run(prog, params[i], noise=noise[i], decim=7)
            np.testing.assert_array_equal(batch.y[i], single.y)


def test_cache_hit_and_clear(tmp_path):
    cache = compiled.CompiledCache(tmp_path / "c")
    src = generate_source(build_model("ideal").step)
    lib = cache.build(src)
    mtime = lib.stat().st_mtime_ns
    assert cache.build(src) == lib and lib.stat().st_mtime_ns == mtime  # hit: no rebuild
    assert cache.build(src + "\n/* changed */\n") != lib  # key follows the source
    assert cache_key(src, "gcc", ("-O2",)) != cache_key(src, "gcc", ("-O3",))
    assert len(cache.entries()) == 6  # two libraries, their sources and their build records
    (tmp_path / "c" / "calibopt_notes.txt").write_text("a user's file")
    (tmp_path / "c" / ".build-killed").mkdir()  # a build killed half way: its marker inside
    (tmp_path / "c" / ".build-killed" / ".calibopt-build").write_text("")
    (tmp_path / "c" / ".build-notes").mkdir()  # a user's folder of the same pattern
    (tmp_path / "c" / ".build-notes" / "mine.txt").write_text("a user's file")
    assert len(list((tmp_path / "c").glob(".calibopt_*.lock"))) == 2  # one build lock per library
    assert cache.clear() == 7 and cache.entries() == []
    assert not list((tmp_path / "c").glob(".calibopt_*.lock"))
    assert (tmp_path / "c" / "calibopt_notes.txt").exists()  # only what calibopt wrote is removed
    assert not (tmp_path / "c" / ".build-killed").exists()
    assert (tmp_path / "c" / ".build-notes" / "mine.txt").exists()


def test_a_damaged_library_is_rebuilt_not_loaded(tmp_path):
    code = ("from calibopt.sim.simulator import Simulator\n"
            "from calibopt.sim.program import YawProgram, Stop\n"
            "import numpy as np\n"
            "from calibopt.model.linear import nominal_params\n"
            "s = Simulator(backend='compiled')\n"
            "p = np.array(nominal_params(0.03, 0.2, 0.03, 1.1e-3))\n"
            "print(s.run(YawProgram.build([Stop(0.0, 10.0)], 1.0, 0.2), p).y[-1, 0])\n")
    env = {**os.environ, "CALIBOPT_CACHE_DIR": str(tmp_path)}
    first = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert first.returncode == 0, first.stderr
    lib = next(tmp_path.glob("calibopt_*.so"))
    lib.write_bytes(lib.read_bytes()[:1000])  # truncated (a full disk, a killed copy)
    again = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert again.returncode == 0, again.stderr
    assert again.stdout == first.stdout and "damaged" in again.stderr and "rebuilding" in again.stderr


def test_an_unwritable_cache_falls_back_to_a_temporary_one(tmp_path):
    blocker = tmp_path / "not_a_dir"
    blocker.write_text("a file where the cache should be")
    cache = compiled.CompiledCache(blocker / "cache")
    lib = cache.build(generate_source(build_model("ideal").step))
    assert lib.exists() and not str(lib).startswith(str(blocker))


def test_threads_opening_a_new_cache_at_once_keep_it(tmp_path, run_threads_racing):
    """The design's stages build from threads of one process: each checks the new directory can be written, none may
    take another's check for a failure (one probe name per process sent the cache to a temporary directory)."""
    import threading

    caches = [compiled.CompiledCache(tmp_path / f"cache{k}") for k in range(200)]
    go = threading.Barrier(4)

    def open_all():
        go.wait()
        for c in caches:
            c._ensure_writable()

    run_threads_racing([open_all] * 4)
    assert all(c.directory == tmp_path / f"cache{k}" for k, c in enumerate(caches))


def test_gcc_rejecting_generated_code_is_an_error_not_a_fallback(tmp_path):
    with pytest.raises(CompileError, match="rejected code generated by calibopt"):
        compiled.CompiledCache(tmp_path).build("int f(void) { return undeclared_symbol; }\n")


def _build_in_child(cache: str, cc: str) -> str:
    os.environ["CALIBOPT_CACHE_DIR"] = cache
    os.environ["CC"] = cc
    from calibopt.sim import simulator

    sim = simulator.Simulator(backend="compiled")
    prog = YawProgram.build([Stop(0.0, 20.0)], 1.0, 0.2)
    return float(sim.run(prog, _paper_params()).y[-1, 0]).hex()


def test_two_processes_building_at_once_compile_once(tmp_path):
    # a compiler that logs each call and takes its time: the second process waits for the first's build
    log, cc = tmp_path / "calls.log", tmp_path / "slow-cc"
    cc.write_text(f"#!/bin/sh\necho \"$@\" >> {log}\nsleep 2\nexec {shutil.which('gcc')} \"$@\"\n")
    cc.chmod(0o755)
    cache = tmp_path / "cache"
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as ex:
        a, b = ex.map(_build_in_child, [str(cache)] * 2, [str(cc)] * 2)
    assert a == b
    assert len(list(cache.glob("calibopt_*.so"))) == 1
    assert not list(cache.glob(".build-*"))
    builds = [line for line in log.read_text().splitlines() if "calibopt_" in line]  # not the OpenMP probes
    assert len(builds) == 1


def test_no_compiler_falls_back_to_vm_with_one_warning(tmp_path):
    code = ("from calibopt.sim.simulator import Simulator\n"
            "from calibopt.sim.program import YawProgram, Stop\n"
            "s = Simulator(); s2 = Simulator(); print(s.backend)\n")
    env = {**os.environ, "CC": "/nonexistent/cc", "CALIBOPT_CACHE_DIR": str(tmp_path)}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "vm"
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "virtual machine" in lines[0]
