"""Simulator throughput: compiled RK4 vs the CasADi VM vs scipy solve_ivp, same model and maneuver.

The paper's four-position maneuver (stops at 0/90/180/270 deg, 1 deg/s slews,
3300 s in all, dt = 0.2 s) with the Fig. 3 errors, ideal stabilisation. Prints
runs per second and ratios against the compiled simulator, and checks that every
method's final attitude errors agree. ``--quick`` takes well under 2 minutes.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np

from calibopt.model.gyrocompass import PARAM_INDEX, build_model
from calibopt.model.linear import nominal_params
from calibopt.sim.program import Stop, YawProgram
from calibopt.sim.reference import solve_ivp_segments
from calibopt.sim.simulator import Simulator, initial_state
from calibopt.units import ARCMIN, ARCSEC, DEG

AGREE_ATOL_RAD = 1e-6


def setup():
    dwell = (3300.0 - 270.0) / 4
    prog = YawProgram.build([Stop(a * DEG, dwell) for a in (0, 90, 180, 270)], 1.0 * DEG, 0.2)
    p = nominal_params(0.03, 0.2, 0.03, 1.1068e-3)
    p[PARAM_INDEX["ehs_bias_roll_rad"]], p[PARAM_INDEX["ehs_bias_pitch_rad"]] = 1.0 * DEG, 1.5 * DEG
    for a, d, m in zip("xyz", (0.5, 1.0, 1.5), (3, 5, 7)):
        p[PARAM_INDEX[f"gyro_drift_{a}_rad_s"]] = d * ARCSEC
        p[PARAM_INDEX[f"gyro_misalignment_{a}_rad"]] = m * ARCMIN
    return prog, p


def timed(fn, repeat: int) -> tuple[float, object]:
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def solve_ivp_run(prog: YawProgram, p: np.ndarray, method: str, rtol: float) -> np.ndarray:
    model = build_model("ideal")
    x = solve_ivp_segments(model, prog, p, initial_state(model, 0.0), method, rtol, rtol * 1e-3)[-1]
    return np.array(model.outputs(x, p, prog.segments[-1].yaw_end_rad, np.zeros(5))).ravel()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    ap.add_argument("--json", help="write the figures as JSON here")
    args = ap.parse_args()
    prog, p = setup()
    rep = 3 if args.quick else 10
    batch_n = 64 if args.quick else 256
    comp, vm = Simulator(backend="compiled"), Simulator(backend="vm")
    final = lambda res: np.array(build_model("ideal").outputs(res.x_final, p, prog.segments[-1].yaw_end_rad,  # noqa: E731
                                                              np.zeros(5))).ravel()
    t_comp, r_comp = timed(lambda: comp.run(prog, p, decim=50), rep)
    params = np.tile(p, (batch_n, 1))
    t_batch, r_batch = timed(lambda: comp.run_batch(prog, params, decim=50), max(1, rep // 3))
    t_vm, r_vm = timed(lambda: vm.run(prog, p, decim=50), max(1, rep // 3))
    t_ivp, y_ivp = timed(lambda: solve_ivp_run(prog, p, "RK45", 1e-8), 1)
    y_ref = final(r_comp)
    checks = {"casadi_vm": final(r_vm), "scipy_solve_ivp_rk45": y_ivp,
              "calibopt_compiled_batch": np.array(build_model("ideal").outputs(
                  r_batch.x_final[-1], p, prog.segments[-1].yaw_end_rad, np.zeros(5))).ravel()}
    runs = {"calibopt_compiled": 1 / t_comp, "calibopt_compiled_batch": batch_n / t_batch,
            "casadi_vm": 1 / t_vm, "scipy_solve_ivp_rk45": 1 / t_ivp}
    print(f"maneuver: {prog.duration_s:g} s, {prog.n_steps} RK4 steps of {prog.dt_s} s, 4 states")
    print(f"{'method':28s} {'runs/s':>12s} {'compiled / method':>18s}")
    for k, v in runs.items():
        print(f"{k:28s} {v:12.2f} {runs['calibopt_compiled'] / v:18.1f}")
    ok = True
    for k, y in checks.items():
        dev = float(np.abs(y - y_ref).max())
        ok &= dev <= AGREE_ATOL_RAD
        print(f"agreement {k:26s} max |final outputs - compiled| = {dev:.2e} rad")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"runs_per_s": runs, "machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                                                        "processor": platform.processor()}}, f, indent=2)
    if not ok:
        raise SystemExit(f"methods disagree by more than {AGREE_ATOL_RAD} rad")


if __name__ == "__main__":
    main()
