"""Design benchmark: ``calibopt design studies/realistic_leo.yaml`` end to end, split by stage.

    python benchmarks/bench_design.py [--quick] [--json OUT]

Runs the whole design study in process (both noise variants, the sweep of symmetric designs, the
Pareto sweep, the Monte Carlo of every compared design with the real estimator) and reports the
wall time of each stage. The peer measured in the same run: one lsq fit of the realistic 3300 s,
1 Hz telemetry on one core, so ``fits_per_s`` of the Monte Carlo (lsq fits, both cores) reads as a
multiple of the single-core fit rate. ``--quick``: 20 draws and no Pareto sweep.

JSON keys: ``design_total_s``, ``optimise_s`` (IPOPT multistart, both variants), ``sweep_s``,
``pareto_s``, ``monte_carlo_s``, ``draws``, ``fits_per_s``, ``single_fit_ms``, ``fits_per_s_ratio``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from dataclasses import replace
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="20 draws, no Pareto sweep")
    ap.add_argument("--json", help="write the timings here")
    args = ap.parse_args(argv)

    from calibopt import load_study
    from calibopt.calibration import simulate_telemetry
    from calibopt.choices import SlewHandling
    from calibopt.design.run import run_design
    from calibopt.estimation.lsq import estimate_lsq

    study = load_study(REPO / "studies" / "realistic_leo.yaml", need_maneuver=False)
    draws = 20 if args.quick else study.monte_carlo.draws
    if args.quick:
        study = replace(study, design=replace(study.design, pareto_t_max_s=()))

    # the peer: one modelled lsq fit of the four-position maneuver's telemetry, this process, one core
    flown = load_study(REPO / "studies" / "realistic_leo.yaml")
    tel = simulate_telemetry(flown)[0]
    spec = flown.estimation_spec()
    spec = replace(spec, options=replace(spec.options, slews=SlewHandling.MODEL))
    estimate_lsq(tel, spec, analysis=False)  # compiled functions loaded
    t0 = time.perf_counter()
    n_fit = 5
    for _ in range(n_fit):
        estimate_lsq(tel, spec, analysis=False)
    single_fit_s = (time.perf_counter() - t0) / n_fit

    t0 = time.perf_counter()
    results, _ = run_design(study, draws, progress=False)
    total = time.perf_counter() - t0
    variants = results["variants"].values()
    optimise = sum(v["optimise_time_s"] for v in variants)
    sweep = sum(v["design_time_s"] - v["optimise_time_s"] for v in variants)
    mc = sum(v["monte_carlo_time_s"] for v in variants)
    pareto = sum(v.get("pareto_time_s", 0.0) for v in variants)
    fits = sum(v["n_lsq_fits"] for v in variants)
    out = {"design_total_s": total, "optimise_s": optimise, "sweep_s": sweep, "pareto_s": pareto,
           "monte_carlo_s": mc, "draws": draws, "fits_per_s": fits / mc, "single_fit_ms": 1e3 * single_fit_s,
           "fits_per_s_ratio": fits / mc * single_fit_s, "variants": len(results["variants"]),
           "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "python": sys.version.split()[0]}}
    print(f"calibopt design realistic_leo, {draws} draws, {out['variants']} noise variants: {total:.1f} s "
          f"(IPOPT {optimise:.1f} s, sweep {sweep:.1f} s, Pareto {pareto:.1f} s, Monte Carlo {mc:.1f} s)")
    print(f"Monte Carlo lsq fits: {fits} in {mc:.1f} s = {out['fits_per_s']:.1f} fits/s; one fit alone "
          f"{out['single_fit_ms']:.0f} ms on one core ({1 / single_fit_s:.1f} fits/s): ratio "
          f"{out['fits_per_s_ratio']:.2f} (cores x efficiency, the simulation and the other arms included)")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
