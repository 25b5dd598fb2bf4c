"""Design benchmark: ``calibopt design studies/<study>.yaml`` end to end, split by stage.

    python benchmarks/bench_design.py [--study realistic_leo|second_order_leo] [--quick] [--no-previous] [--json OUT]

Runs the whole design study in process (both noise variants, the sweep of symmetric designs, the
Pareto sweep, the Monte Carlo of every compared design with the real estimator) and reports the
wall time of each stage. The stages overlap: the two noise variants and the Pareto sweep run at once on one pool of
workers (:func:`calibopt.parallel.shared_workers`), so a stage's time includes its wait for the cores and the stages
add up to more than ``design_total_s``. The peers measured in the same run:

* one lsq fit of the study's four-position telemetry on one core (slews modelled, and stops only), so
  ``fits_per_s`` of the Monte Carlo reads as a multiple of the single-core fit rate;
* the Monte Carlo's parallel efficiency, measured on the work itself: the same draws of the same arms run one
  chunk after another on one core, then as the design study runs them (a chunk per core, on its pool of workers,
  started before): ``parallel_efficiency`` = serial time / (cores x parallel time) (1: every core does a core's
  work; the rest is the pool's own cost);
* the previous release (:mod:`previous_release`) on the serial Monte Carlo chunk: ``mc_chunk_s_previous_release``
  and the ratio.

``--quick``: 20 draws and no Pareto sweep. JSON keys: ``design_total_s``, ``optimise_s`` (IPOPT multistart, both
variants), ``sweep_s``, ``pareto_s``, ``monte_carlo_s``, ``draws``, ``fits_per_s``, ``single_fit_ms``,
``single_fit_reset_ms``, ``fits_per_s_ratio``, ``parallel_efficiency``, ``mc_chunk_s``,
``mc_chunk_s_previous_release``, ``warm_design_code_s`` (the design's compiled models built or loaded before the
timed study, in a fresh interpreter: the compile a first run on a new cache adds, about 0 s on a warm one),
``replan_s`` (``calibopt replan``'s fit of the chosen design's first 55 % and the re-optimisation of the rest, every
core; target <= 10 s on 2 cores for realistic_leo), ``replan_fit_s`` and ``replan_to_optimise_ratio`` (against the
whole design's IPOPT of the same run).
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


def _study(name: str, need_maneuver: bool = True):
    from calibopt import load_study

    return load_study(REPO / "studies" / f"{name}.yaml", need_maneuver=need_maneuver)


def _arms(study):
    """The four-position maneuver's arms of the design's Monte Carlo (closed form, modelled, stops only): the
    same on every release."""
    from calibopt.choices import Method, SlewHandling
    from calibopt.design.campaign import Arm
    from calibopt.design.maneuvers import four_position_fitted
    from calibopt.design.run import problem_from_study

    fpd = four_position_fitted(problem_from_study(study), study)
    return [Arm("four-position closed form", fpd, Method.FOUR_POSITION), Arm("four-position lsq", fpd, Method.LSQ),
            Arm("four-position lsq, stops only", fpd, Method.LSQ, SlewHandling.RESET)]


def mc_chunk_seconds(study: str = "realistic_leo", draws: int = 8) -> dict:
    """One Monte Carlo chunk (``draws`` draws of :func:`_arms`) on one core, as a campaign's worker runs it [s]
    (after a warm-up draw: compiled code loaded)."""
    from calibopt.design.campaign import run_chunk

    st = _study(study, need_maneuver=False)
    arms = _arms(st)
    run_chunk(st, arms, 0, 2)  # two draws: the lockstep libraries loaded too
    t0 = time.perf_counter()
    rows = run_chunk(st, arms, 0, draws)
    return {"mc_chunk_s": time.perf_counter() - t0, "draws": draws, "rows": len(rows)}


def parallel_efficiency(study, chunk: int, rounds: int = 3) -> dict:
    """The same draws one chunk after another on one core, then in the design study's pool (a chunk per core; the
    pool's workers started and warmed first, as the design's stages find them: :func:`calibopt.parallel.shared_workers`
    forks them once for the whole study)."""
    from calibopt.design.campaign import run_campaign, run_chunk
    from calibopt.parallel import shared_workers

    arms = _arms(study)
    cores = os.cpu_count() or 1
    run_chunk(study, arms, 0, 2)  # compiled code loaded here, lockstep too (the workers fork with it)
    t0 = time.perf_counter()
    for c in range(cores * rounds):  # (rounds chunks per core: a chunk is under a second of work)
        run_chunk(study, arms, c * chunk, (c + 1) * chunk)
    serial = time.perf_counter() - t0
    with shared_workers():
        run_campaign(study, arms, cores * 2, chunk=2)  # the workers forked and their libraries loaded
        t0 = time.perf_counter()
        run_campaign(study, arms, cores * rounds * chunk, chunk=chunk)
        par = time.perf_counter() - t0
    return {"serial_s": serial, "parallel_s": par, "cores": cores, "chunk": chunk,
            "rounds": rounds,
            "parallel_efficiency": serial / (cores * par)}


def replan_seconds(study, results, share: float = 0.55) -> dict:
    """``calibopt replan`` on the chosen design of ``results``: its flight (draw 0) cut at ``share`` of the window,
    fitted and the rest re-optimised [s] (:func:`calibopt.design.replan.replan_design`, every core)."""
    from calibopt.calibration import simulate_telemetry
    from calibopt.design.export import design_from_mapping, design_json, with_design
    from calibopt.design.replan import design_of, replan_design

    d = design_from_mapping(design_json(results).to_dict(), "design.json")
    flown = with_design(study, d)
    plan = design_of(flown, d)
    tel = simulate_telemetry(flown)[0]
    t_cut = share * float(tel.t_s[-1])
    tel = tel.keep(tel.t_s <= t_cut)
    t0 = time.perf_counter()
    out = replan_design(flown, plan, tel)
    return {"replan_s": time.perf_counter() - t0, "replan_fit_s": out["fit_s"], "t_cut_s": t_cut,
            "ratio_replanned_to_planned": out["ratio_replanned_to_planned"]}


def warm_design_code(study: str = "realistic_leo") -> dict:
    """Build (or load) the design's compiled information models for every stop count of both noise variants of the
    example study ``study``, as its IPOPT starts will ask for them: ``{"warm_design_code_s": s}``. Run in a fresh
    interpreter (:func:`previous_release.run_fresh`), so only the disk cache is warmed: on a machine whose cache is
    new the timed study is then the steady state, as a second run finds it, and this is the compile a first run adds
    (the estimator's and the Monte Carlo's libraries are built by the peers' warm-ups)."""
    from calibopt.design.nlp import _nlp
    from calibopt.design.run import problem_from_study

    t0 = time.perf_counter()
    st0 = _study(study, need_maneuver=False)
    studies = [st0]
    if st0.noise.ehs_markov_rad:
        studies.append(replace(st0, noise=replace(st0.noise, ehs_markov_rad=0.0, ehs_markov_time_s=float("inf"))))
    for st in studies:
        problem = problem_from_study(st)
        gains_free = problem.gains_matter if problem.optimise_gains is None else problem.optimise_gains
        for n in problem.n_stops:
            _nlp(problem, n, gains_free)
    return {"warm_design_code_s": time.perf_counter() - t0}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--study", default="realistic_leo", help="an example study (studies/<name>.yaml)")
    ap.add_argument("--quick", action="store_true", help="20 draws, no Pareto sweep")
    ap.add_argument("--no-previous", action="store_true", help="do not time the previous release in this run")
    ap.add_argument("--json", help="write the timings here")
    args = ap.parse_args(argv)

    from calibopt.calibration import simulate_telemetry
    from calibopt.choices import SlewHandling
    from calibopt.design.run import run_design
    from calibopt.estimation.lsq import estimate_lsq
    from calibopt.parallel import single_core

    study = _study(args.study, need_maneuver=False)
    draws = 20 if args.quick else study.monte_carlo.draws
    if args.quick:
        study = replace(study, design=replace(study.design, pareto_t_max_s=()))

    # the peer: one lsq fit of the four-position maneuver's telemetry, this process, one core
    flown = _study(args.study)
    tel = simulate_telemetry(flown)[0]
    spec = flown.estimation_spec()
    single = {}
    with single_core():
        for slews in (SlewHandling.MODEL, SlewHandling.RESET):
            sp = replace(spec, options=replace(spec.options, slews=slews))
            estimate_lsq(tel, sp, analysis=False)  # compiled functions loaded
            t0 = time.perf_counter()
            n_fit = 3
            for _ in range(n_fit):
                estimate_lsq(tel, sp, analysis=False)
            single[slews] = (time.perf_counter() - t0) / n_fit

    # on the campaign's own chunks (a worker's start is then what it is in the campaign: a small part)
    eff = parallel_efficiency(study, chunk=4 if args.quick else int(study.monte_carlo.chunk))
    chunk_now = mc_chunk_seconds(args.study, 8)
    prev = None if args.no_previous else _previous_chunk(args.study)

    sys.path.insert(0, str(Path(__file__).parent))
    from previous_release import run_fresh

    warm = (run_fresh("bench_design", "warm_design_code", study=args.study) or {}).get("warm_design_code_s")
    t0 = time.perf_counter()
    results, _ = run_design(study, draws, progress=False)
    total = time.perf_counter() - t0
    rp = replan_seconds(study, results)
    variants = results["variants"].values()
    optimise = sum(v["optimise_time_s"] for v in variants)
    sweep = sum(v["design_time_s"] - v["optimise_time_s"] for v in variants)
    mc = sum(v["monte_carlo_time_s"] for v in variants)
    pareto = sum(v.get("pareto_time_s", 0.0) for v in variants)
    fits = sum(v["n_lsq_fits"] for v in variants)
    # the Monte Carlo's fits: half modelled, half stops only (four-position and optimised, each both ways)
    single_mix = 0.5 * (single[SlewHandling.MODEL] + single[SlewHandling.RESET])
    out = {"study": args.study, "design_total_s": total, "optimise_s": optimise, "sweep_s": sweep,
           "pareto_s": pareto, "monte_carlo_s": mc, "draws": draws, "fits_per_s": fits / mc,
           "single_fit_ms": 1e3 * single[SlewHandling.MODEL], "single_fit_reset_ms": 1e3 * single[SlewHandling.RESET],
           "fits_per_s_ratio": fits / mc * single_mix, "variants": len(results["variants"]),
           "parallel_efficiency": eff["parallel_efficiency"], "parallel": eff, "mc_chunk_s": chunk_now["mc_chunk_s"],
           "mc_chunk_s_previous_release": None if prev is None else prev["mc_chunk_s"],
           "warm_design_code_s": warm, "replan_s": rp["replan_s"], "replan_fit_s": rp["replan_fit_s"],
           "replan_to_optimise_ratio": rp["replan_s"] / results["variants"]["realistic"]["optimise_time_s"],
           "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "python": sys.version.split()[0]}}
    print(f"calibopt design {args.study}, {draws} draws, {out['variants']} noise variants: {total:.1f} s "
          f"(stages at once, each with its wait for the cores: IPOPT {optimise:.1f} s, sweep {sweep:.1f} s, "
          f"Pareto {pareto:.1f} s, Monte Carlo {mc:.1f} s)")
    print(f"Monte Carlo lsq fits: {fits} in {mc:.1f} s = {out['fits_per_s']:.1f} fits/s; one fit alone on one core "
          f"{out['single_fit_ms']:.0f} ms modelled, {out['single_fit_reset_ms']:.0f} ms stops only: ratio "
          f"{out['fits_per_s_ratio']:.2f} (cores x efficiency, the simulation and the other arms included)")
    print(f"parallel efficiency on the work itself: {eff['cores'] * eff['rounds']} chunks of {eff['chunk']} draws one "
          "after another "
          f"{eff['serial_s']:.2f} s, on {eff['cores']} cores {eff['parallel_s']:.2f} s: "
          f"{eff['parallel_efficiency']:.2f} (target >= 0.85)")
    if warm is not None:
        print(f"the design's compiled models built or loaded before the timed study (a fresh interpreter): "
              f"{warm:.1f} s")
    print(f"re-plan from {rp['t_cut_s']:.0f} s of the chosen design's flight: {rp['replan_s']:.1f} s (fit "
          f"{rp['replan_fit_s']:.2f} s; target <= 10 s on 2 cores), x{out['replan_to_optimise_ratio']:.2f} the whole "
          "design's IPOPT")
    if prev is not None:
        print(f"Monte Carlo chunk of 8 draws on one core: {chunk_now['mc_chunk_s']:.2f} s; previous release "
              f"{prev['mc_chunk_s']:.2f} s (now x{chunk_now['mc_chunk_s'] / prev['mc_chunk_s']:.2f})")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))
    return 0


def _previous_chunk(study: str):
    sys.path.insert(0, str(Path(__file__).parent))
    from previous_release import run_in_previous

    return run_in_previous("bench_design", "mc_chunk_seconds", study=study, draws=8)


if __name__ == "__main__":
    sys.exit(main())
