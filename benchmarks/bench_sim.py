"""Simulator throughput against the peers, same model, maneuver and noise, one run.

The paper's four-position maneuver (stops at 0/90/180/270 deg, 1 deg/s slews, 3300 s in
all, dt = 0.2 s) with the Fig. 3 errors, ideal stabilisation, noise on (EHS white
0.02 deg per 1 s sample plus Gauss-Markov 0.01 deg / 300 s, gyro angle random walk
0.002 deg/sqrt(h)). Timed: calibopt's batched compiled loop (all threads and one thread),
the scalar compiled loop, the CasADi virtual machine, CasADi-generated C of the whole
fold through ``casadi.external``, ``scipy.integrate.solve_ivp`` (RK45 and LSODA at
rtol 1e-8, restarted at every step because the noise is held per step), and numpy RK4
vectorised over samples. Every peer gets the very noise the batched loop draws
(``calibopt.sim.noise.NoiseModel.generate``) and its final attitude is checked against it.

The ceiling: the floating-point operations of one RK4 step (CasADi's instruction count)
and of the noise generator, each at the throughput this machine reaches for it (measured
here by compiled micro-kernels on the same vector type, with the same flags and threads).

    python benchmarks/bench_sim.py [--quick] [--json OUT]
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import platform
import sys
import time
from collections import Counter
from pathlib import Path

import casadi as ca
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import numpy_rk4  # noqa: E402

from calibopt import codegen as compiled
from calibopt.model.gyrocompass import N_PROGRAM_INPUTS, OUTPUT_NAMES, PARAM_INDEX, build_model  # noqa: E402
from calibopt.model.linear import nominal_params  # noqa: E402
from calibopt.sim import batch  # noqa: E402
from calibopt.sim.noise import NoiseModel  # noqa: E402
from calibopt.sim.program import Stop, YawProgram  # noqa: E402
from calibopt.sim.simulator import Simulator, initial_state  # noqa: E402
from calibopt.units import ARCMIN, ARCSEC, DEG  # noqa: E402

W0 = 1.1068e-3
SEED = 2026
_CIRCULAR = np.zeros(6)  # orbital-frame rate offsets of a circular orbit (calibopt.model.orbit)
NOISE = NoiseModel(ehs_sample_period_s=1.0, ehs_white_rad=0.02 * DEG, ehs_markov_rad=0.01 * DEG,
                   ehs_markov_time_s=300.0, gyro_arw_rad_sqrt_s=0.002 * DEG / 60.0)
#: Agreement of the final attitude with the batched loop [rad]: RK4 methods / adaptive solvers.
AGREE_RK4_RAD, AGREE_ADAPTIVE_RAD = 1e-10, 1e-7


def setup():
    dwell = (3300.0 - 270.0) / 4
    prog = YawProgram.build([Stop(a * DEG, dwell) for a in (0, 90, 180, 270)], 1.0 * DEG, 0.2, align_steps=5)
    p = nominal_params(0.03, 0.2, 0.03, W0)
    p[PARAM_INDEX["ehs_bias_roll_rad"]], p[PARAM_INDEX["ehs_bias_pitch_rad"]] = 1.0 * DEG, 1.5 * DEG
    for a, d, m in zip("xyz", (0.5, 1.0, 1.5), (3, 5, 7)):
        p[PARAM_INDEX[f"gyro_drift_{a}_rad_s"]] = d * ARCSEC
        p[PARAM_INDEX[f"gyro_misalignment_{a}_rad"]] = m * ARCMIN
    return prog, p


def attitude(x: np.ndarray, p: np.ndarray, prog: YawProgram) -> np.ndarray:
    """(roll, yaw, pitch) of a final state, the same function for every method."""
    y = build_model("ideal").outputs(x, p, prog.segments[-1].yaw_end_rad, np.zeros(5))
    return np.array(y).ravel()[:3]


def timed(fn, repeat: int = 1):
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def step_segments_ivp(prog, p, x0, noise, method):
    """solve_ivp restarted at every RK4 step: the noise (and the program) is held per step."""
    from scipy.integrate import solve_ivp

    model = build_model("ideal")
    u = prog.step_inputs()  # circular orbit: the orbital-rate offsets (columns 6-11) are zero
    h = prog.dt_s
    x = np.array(x0, dtype=float)
    f = model.ode
    for k in range(prog.n_steps):
        t0, yaw0, rate, nz = k * h, u[k, 0], u[k, 1], noise[k]

        def rhs(t, xx, t0=t0, yaw0=yaw0, rate=rate, nz=nz):
            return np.array(f(xx, p, yaw0 + rate * (t - t0), rate, nz, _CIRCULAR)).ravel()

        x = solve_ivp(rhs, (t0, t0 + h), x, method=method, rtol=1e-8, atol=1e-11).y[:, -1]
    return x


_KERNELS = r"""
#include <stdint.h>
#ifdef _OPENMP
#include <omp.h>
#endif
typedef double v8 __attribute__((vector_size(64)));
extern v8 _ZGVeN8v_sin(v8); extern v8 _ZGVeN8v_cos(v8); extern v8 _ZGVeN8v_asin(v8);
extern v8 _ZGVeN8vv_atan2(v8, v8); extern v8 _ZGVeN8v_log(v8);
#define CH 16
/* Throughput in operations per second (per lane) over all threads: 0 add/mul, 1 div, 2 sqrt,
   3 sin, 4 cos, 5 asin, 6 atan2, 7 log, 8 64-bit hash (SplitMix64 finaliser). */
double co_throughput(int kind, long iters, int n_threads) {
  double total = 0.0;
#ifdef _OPENMP
  if (n_threads > 0) omp_set_num_threads(n_threads);
#pragma omp parallel reduction(+:total)
#endif
  {
    v8 a[CH], b = {0}, c = {0};
    uint64_t hsh[8 * CH];
    long i; int j, l;
    for (j = 0; j < CH; ++j) for (l = 0; l < 8; ++l) { a[j][l] = 0.1 + 1e-3 * (j * 8 + l); hsh[j * 8 + l] = j * 8 + l; }
    b += 0.999999; c += 1e-7;
    for (i = 0; i < iters; ++i) {
      switch (kind) {
        case 0: for (j = 0; j < CH; ++j) a[j] = a[j] * b + c; break;
        case 1: for (j = 0; j < CH; ++j) a[j] = b / a[j]; break;
        case 2: for (j = 0; j < CH; ++j) for (l = 0; l < 8; ++l) a[j][l] = __builtin_sqrt(a[j][l] + 1.0); break;
        case 3: for (j = 0; j < CH; ++j) a[j] = _ZGVeN8v_sin(a[j]); break;
        case 4: for (j = 0; j < CH; ++j) a[j] = _ZGVeN8v_cos(a[j]) * 0.5; break;
        case 5: for (j = 0; j < CH; ++j) a[j] = _ZGVeN8v_asin(a[j] * 0.5); break;
        case 6: for (j = 0; j < CH; ++j) a[j] = _ZGVeN8vv_atan2(a[j], b); break;
        case 7: for (j = 0; j < CH; ++j) a[j] = _ZGVeN8v_log(a[j] + 1.5); break;
        case 8: for (l = 0; l < 8 * CH; ++l) { uint64_t z = hsh[l] + 0x9E3779B97F4A7C15ull;
                  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull; z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
                  hsh[l] = z ^ (z >> 31); } break;
      }
    }
    double s = 0.0;
    for (j = 0; j < CH; ++j) for (l = 0; l < 8; ++l) s += a[j][l] + (double)(hsh[j * 8 + l] & 1);
    total += s;
  }
  return total;
}
"""
_KINDS = ("addmul", "div", "sqrt", "sin", "cos", "asin", "atan2", "log", "hash")
_FLOPS_PER_KERNEL_OP = {"addmul": 2}  # a*b + c is two operations


def machine_throughput(n_threads: int, seconds: float) -> dict[str, float]:
    """Operations per second (per lane, all threads) of each kind, from compiled micro-kernels."""
    lib = ctypes.CDLL(str(compiled.default_cache().build(_KERNELS, native=True, libs=("-lmvec",))))
    lib.co_throughput.argtypes = [ctypes.c_int, ctypes.c_long, ctypes.c_int]
    lib.co_throughput.restype = ctypes.c_double
    out = {}
    for kind, name in enumerate(_KINDS):
        iters = 1000
        while True:
            t0 = time.perf_counter()
            lib.co_throughput(kind, iters, n_threads)
            dt = time.perf_counter() - t0
            if dt > seconds:
                break
            iters *= 4
        ops = iters * 16 * 8 * _FLOPS_PER_KERNEL_OP.get(name, 1) * max(n_threads, 1)
        out[name] = ops / dt
    return out


def op_counts(n_steps: int, steps_per_sample: int) -> dict[str, float]:
    """Operations per run: the CasADi RK4 step's instructions plus the noise generator's."""
    f = build_model("ideal").step
    names = {getattr(ca, n): n for n in dir(ca) if n.startswith("OP_")}
    c = Counter(names.get(f.instruction_id(k)) for k in range(f.n_instructions()))
    per_step = {
        "addmul": sum(c[k] for k in ("OP_ADD", "OP_SUB", "OP_MUL", "OP_SQ", "OP_TWICE", "OP_NEG")),
        "div": c["OP_DIV"], "sqrt": c["OP_SQRT"], "sin": c["OP_SIN"], "cos": c["OP_COS"],
        "asin": c["OP_ASIN"], "atan2": c["OP_ATAN2"], "log": 0, "hash": 0,
    }
    # noise: 2 Box-Muller pairs per step (gyro), 2 per EHS sample (white, Gauss-Markov);
    # a pair = 2 hashes (+ 2 for the counters, shared by the lanes), log, sqrt, cos, sin, ~8 add/mul
    pairs = 2 + 2 / steps_per_sample
    for k, n in (("hash", 2), ("log", 1), ("sqrt", 1), ("cos", 1), ("sin", 1), ("addmul", 8)):
        per_step[k] += pairs * n
    per_step["addmul"] += 10  # noise scaling, Gauss-Markov recursions, window sums
    return {k: v * n_steps for k, v in per_step.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer samples and repetitions (under 2 minutes)")
    ap.add_argument("--json", help="write the figures as JSON here")
    a = ap.parse_args(argv)
    prog, p = setup()
    n_threads = os.cpu_count() or 1
    n_batch = 512 if a.quick else 4096
    x0 = initial_state(build_model("ideal"), 0.0)
    params = np.tile(p, (n_batch, 1))
    m = NOISE.steps_per_sample(prog.dt_s)
    noise0 = NOISE.generate(SEED, 0, prog.n_steps, prog.dt_s, W0)

    def mc(threads):
        return batch.run_monte_carlo(prog, params, x0, NOISE, SEED, W0, n_threads=threads)

    mc(n_threads)  # compile / load
    t_all, r_all = timed(lambda: mc(n_threads), 2 if a.quick else 3)
    t_one, r_one = timed(lambda: mc(1), 1 if a.quick else 2)
    ref = attitude(r_all.x_final[0], p, prog)
    sim = Simulator(backend="compiled")
    t_scalar, r_scalar = timed(lambda: sim.run(prog, p, x0, noise0, decim=50), 3)
    vm = Simulator(backend="vm")
    t_vm, r_vm = timed(lambda: vm.run(prog, p, x0, noise0, decim=50), 1)
    fold = build_model("ideal").step.mapaccum("fold", prog.n_steps)
    sx, sp, su, sn, sdt = (ca.MX.sym(n, *shape) for n, shape in (
        ("x", (4, 1)), ("p", (len(p), 1)), ("U", (N_PROGRAM_INPUTS, prog.n_steps)), ("N", (5, prog.n_steps)),
        ("dt", (1, 1))))
    ext = compiled.external(ca.Function("co_bench_fold", [sx, sp, su, sn, sdt],
                                        [fold(sx, sp, su, sn, sdt)[0][:, -1]]))
    ext_in = [ca.DM(v) for v in (x0, p, prog.step_inputs().T, noise0.T, prog.dt_s)]  # converted once
    ext(*ext_in)
    t_ext, x_ext = timed(lambda: ext(*ext_in), 3)
    t_rk45, x_rk45 = timed(lambda: step_segments_ivp(prog, p, x0, noise0, "RK45"))
    t_lsoda, x_lsoda = timed(lambda: step_segments_ivp(prog, p, x0, noise0, "LSODA"))
    from calibopt.sim.reference import solve_ivp_segments

    t_rk45_free, _ = timed(lambda: solve_ivp_segments(build_model("ideal"), prog, p, x0, "RK45", 1e-8, 1e-11))
    n_np = 128 if a.quick else 512
    np_noise = np.stack([NOISE.generate(SEED, i, prog.n_steps, prog.dt_s, W0) for i in range(n_np)])
    t_np, (x_np, _) = timed(lambda: numpy_rk4.run(prog, params[:n_np], x0, np_noise))

    runs = {
        "calibopt_compiled": n_batch / t_all,
        "calibopt_compiled_1thread": n_batch / t_one,
        "calibopt_compiled_scalar": 1 / t_scalar,
        "casadi_vm": 1 / t_vm,
        "casadi_external": 1 / t_ext,
        "scipy_solve_ivp_rk45": 1 / t_rk45,
        "scipy_solve_ivp_lsoda": 1 / t_lsoda,
        "numpy_rk4_batched": n_np / t_np,
        "scipy_solve_ivp_rk45_noise_free": 1 / t_rk45_free,
    }
    stats_bytes = (r_all.window_mean.nbytes + r_all.tail_mean.nbytes + r_all.x_final.nbytes) / n_batch
    finals = {
        "calibopt_compiled_1thread": (attitude(r_one.x_final[0], p, prog), 0.0),
        "calibopt_compiled_scalar": (attitude(r_scalar.x_final, p, prog), AGREE_RK4_RAD),
        "casadi_vm": (attitude(r_vm.x_final, p, prog), AGREE_RK4_RAD),
        "casadi_external": (attitude(np.array(x_ext).ravel(), p, prog), AGREE_RK4_RAD),
        "scipy_solve_ivp_rk45": (attitude(x_rk45, p, prog), AGREE_ADAPTIVE_RAD),
        "scipy_solve_ivp_lsoda": (attitude(x_lsoda, p, prog), AGREE_ADAPTIVE_RAD),
        "numpy_rk4_batched": (attitude(x_np[0], p, prog), AGREE_RK4_RAD),
    }
    counts = op_counts(prog.n_steps, m)
    flops = float(sum(counts.values()))
    if batch.cpu_vector_width() == 8:  # the micro-kernels use AVX-512 libmvec
        thr_all = machine_throughput(n_threads, 0.2 if a.quick else 0.5)
        thr_one = machine_throughput(1, 0.2 if a.quick else 0.5)
        ceil_all = 1.0 / sum(counts[k] / thr_all[k] for k in counts)
        ceil_one = 1.0 / sum(counts[k] / thr_one[k] for k in counts)
    else:
        thr_all = thr_one = {}
        ceil_all = ceil_one = float("nan")

    print(f"maneuver: {prog.duration_s:g} s, {prog.n_steps} RK4 steps of {prog.dt_s} s, noise on; "
          f"batch of {n_batch} samples, {batch.cpu_vector_width()} doubles per vector, {n_threads} threads")
    print(f"{'method':28s} {'runs/s':>12s} {'calibopt / method':>18s}")
    for k, v in runs.items():
        print(f"{k:28s} {v:12.2f} {runs['calibopt_compiled'] / v:18.1f}")
    ok = True
    for k, (y, tol) in finals.items():
        dev = float(np.abs(y - ref).max())
        ok &= dev <= tol
        print(f"agreement {k:26s} max |final attitude - batched| = {dev:.2e} rad (tolerance {tol:g})")
    print(f"operations per run: {flops:.4g} ({', '.join(f'{k} {v / prog.n_steps:.1f}' for k, v in counts.items())}"
          " per step)")
    print(f"ceiling at this machine's measured throughput: {ceil_all:.0f} runs/s on {n_threads} threads "
          f"({ceil_one:.0f} on 1); batched loop at {runs['calibopt_compiled'] / ceil_all:.2f} of it "
          f"({runs['calibopt_compiled_1thread'] / ceil_one:.2f} on 1 thread)")
    print(f"threads: {runs['calibopt_compiled'] / runs['calibopt_compiled_1thread']:.2f}x on {n_threads}; "
          f"batched / solve_ivp RK45 = {runs['calibopt_compiled'] / runs['scipy_solve_ivp_rk45']:.0f}x")
    print(f"memory: {stats_bytes:.0f} bytes of statistics per draw (no trajectories), "
          f"{params.nbytes / n_batch:.0f} bytes of parameters per draw; the noise is drawn in the loop")
    print(f"without noise (segments only) solve_ivp RK45 runs {runs['scipy_solve_ivp_rk45_noise_free']:.2f}/s: "
          f"batched = {runs['calibopt_compiled'] / runs['scipy_solve_ivp_rk45_noise_free']:.0f}x that")
    if a.json:
        Path(a.json).write_text(json.dumps({
            "runs_per_s": runs, "flops_per_run": flops, "operations_per_run": counts,
            "bytes_per_draw": {"statistics": stats_bytes, "parameters": params.nbytes / n_batch},
            "ceiling_runs_per_s": {"all_threads": ceil_all, "one_thread": ceil_one},
            "fraction_of_ceiling": {"all_threads": runs["calibopt_compiled"] / ceil_all,
                                    "one_thread": runs["calibopt_compiled_1thread"] / ceil_one},
            "throughput_ops_per_s": {"all_threads": thr_all, "one_thread": thr_one},
            "machine": {"platform": platform.platform(), "cpus": n_threads, "processor": platform.processor(),
                        "vector_doubles": batch.cpu_vector_width(), "python": sys.version.split()[0],
                        "casadi": ca.__version__},
            "outputs": list(OUTPUT_NAMES),
        }, indent=2))
    if not ok:
        print("methods disagree beyond tolerance", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
