"""A design study: optimise the maneuver, validate it by Monte Carlo against the four-position method.

:func:`run_design` optimises the maneuver of a study (``design`` section), sweeps the
symmetric designs, traces the criterion against the time budget (Pareto), and flies a
Monte Carlo campaign of the four-position method (closed form, best window; and lsq) and
the optimised design (lsq) on the same draws. Plain data out; the CLI writes the files.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from typing import Any

import numpy as np

from calibopt._version import __version__
from calibopt.calibration import maneuver_gains
from calibopt.choices import Executor, Method, RobustMode, SlewHandling
from calibopt.design.campaign import (
    AXES,
    Arm,
    failure_flags,
    prediction_flags,
    run_campaign,
    summarise,
    terminal_progress,
)
from calibopt.design.criteria import damping, stability_margin
from calibopt.design.export import repeated_attitude_note
from calibopt.design.information import NoiseDensities, steady_error_map
from calibopt.design.maneuvers import (
    Design,
    allowed_intervals,
    blind_stops,
    design_grid_telemetry,
    design_spec,
    exact_information,
    fitted,
    in_keep_out,
    route,
    stops_in_keep_out,
    symmetric_designs,
    window_s,
)
from calibopt.design.optimise import optimise, stops_reference
from calibopt.design.problem import SLEW_ROBUST_TOL, DesignProblem, GyrocompassModel
from calibopt.errors import ConfigError, DesignError
from calibopt.estimation import identifiability as ident
from calibopt.model.names import COMBO_KEYS
from calibopt.parallel import map_on_cores, shared_workers, single_core, stop_workers
from calibopt.progress import stage
from calibopt.sections import Study
from calibopt.timescales import utc_text


def problem_from_study(study: Study, t_max_s: float | None = None) -> DesignProblem:
    """The design problem of a study's ``design`` section (:class:`calibopt.sections.DesignOptions`)."""
    d = study.design
    if d.t_max_s is None and t_max_s is None:
        raise ConfigError("design.t_max_s", "is required for calibopt design", "add t_max_s: <seconds incl. slews>")
    t_max = float(t_max_s or d.t_max_s)
    if d.min_dwell_s * d.n_stops_min > t_max:
        raise ConfigError("design.min_dwell_s", f"{d.n_stops_min} stops of at least {d.min_dwell_s:g} s do not fit in "
                          f"t_max_s = {t_max:g} s", "lower min_dwell_s or n_stops_min, or raise t_max_s")
    if d.keep_out_yaw_rad and not allowed_intervals(d.keep_out_yaw_rad, 0.0, 2 * math.pi):
        raise ConfigError("design.keep_out_yaw_deg", "the ranges cover every yaw: no stop can be placed",
                          "narrow the keep-out ranges")
    if d.keep_out_slews and d.keep_out_yaw_rad:
        man = study.maneuver
        ends = (("maneuver.start_yaw", man.operational_start_yaw_rad),
                ("maneuver.end_yaw", man.operational_end_yaw_rad))
        for key, y in ends:
            if in_keep_out(y, d.keep_out_yaw_rad):
                raise ConfigError("design.keep_out_slews", f"the {'entry' if 'start' in key else 'exit'} attitude "
                                  f"{math.degrees(y):g} deg ({key}) is inside a keep-out range, so its slew must pass "
                                  "through one", f"set {key}_deg outside the ranges, or design.keep_out_slews: false")
        s, e = ends[0][1], ends[1][1]
        if route(s, e, d.keep_out_yaw_rad) is None:  # both ways from the one to the other pass a keep-out
            raise ConfigError("design.keep_out_slews", f"the entry attitude {math.degrees(s):g} deg and the exit "
                              f"attitude {math.degrees(e):g} deg lie between different keep-out ranges: no maneuver "
                              "gets from one to the other without slewing through one",
                              "set maneuver.start_yaw_deg / end_yaw_deg in one allowed sector, or "
                              "design.keep_out_slews: false")
    recorded = t_max
    for i, (a, b) in enumerate(d.data_gaps_s):
        if a >= t_max:
            raise ConfigError(f"design.data_gaps_s[{i}]", f"starts at {a:g} s, at or after the end of the budget "
                              f"t_max_s = {t_max:g} s", "remove it, or raise t_max_s")
        recorded -= min(b, t_max) - a
    if recorded < d.min_dwell_s * d.n_stops_min:
        raise ConfigError("design.data_gaps_s", f"the gaps leave {recorded:g} s of the {t_max:g} s budget recorded, "
                          f"less than {d.n_stops_min} stops of min_dwell_s = {d.min_dwell_s:g} s",
                          "raise t_max_s, or check the gaps' times (seconds from the maneuver window's start)")
    if not study.noise_given or not study.noise.ehs_white_rad:
        raise ConfigError("noise.ehs_white_<unit>", "a design needs the Earth-sensor noise",
                          "give noise.ehs_white_deg (1 sigma per sample)")
    return DesignProblem(
        options=replace(d, t_max_s=t_max),
        w0_rad_s=study.loop.w0_rad_s,
        operational_gains=study.loop.gains.as_tuple(),
        noise=NoiseDensities.from_study(study),
        slew_rate_rad_s=study.maneuver.slew_rate_rad_s,
        model=GyrocompassModel(study),
        seed=study.seed,
        scale_factor_prior=study.priors.gyro_scale_factor,
        start_yaw_rad=study.maneuver.operational_start_yaw_rad,
        end_yaw_rad=study.maneuver.operational_end_yaw_rad,
        slew_acceleration_rad_s2=study.maneuver.slew_acceleration_rad_s2,
    )


def _utc(t) -> str | None:
    return None if t is None else utc_text(t)


def _finite_or_none(x: float) -> float | None:
    """A criterion, or None where there is none (an unidentifiable or failed design): JSON has no infinity."""
    return float(x) if math.isfinite(x) else None


def _rms(v: np.ndarray) -> dict[str, float | None]:
    return {ax: float(math.sqrt(x)) if math.isfinite(x) else None for ax, x in zip(AXES, v)}


def predicted_rms(design: Design, study: Study, S: np.ndarray) -> dict[str, float]:
    """Predicted RMS excess attitude error per axis of lsq on ``design`` (exact covariance)."""
    cov = np.linalg.inv(exact_information(design, study))
    return {ax: float(math.sqrt(v)) for ax, v in zip(AXES, np.diag(S @ cov @ S.T))}


def _sweep_row(problem: DesignProblem, study: Study, design: Design, stops: bool
               ) -> tuple[Design, dict[str, Any], np.ndarray | None]:
    """One symmetric design of the sweep fitted to the flown grid, its row of the results (criterion,
    identifiability, keep-out) and, with ``stops``, its stops-only excess error (:meth:`DesignProblem.stops_excess`)."""
    d = fitted(design, problem, study)
    sd = ident.steady_state_directions(list(d.yaw_rad), study.estimation_spec())
    ok = sd.n_unobservable == 0
    row = {"label": d.label, "criterion": _finite_or_none(problem.score(d)) if ok else None, "identifiable": ok,
           "design": d.as_dict(),
           # a stop in a keep-out range (design.keep_out_yaw_deg): shown, not a candidate
           "keep_out_ok": problem.keeps_out(d)}
    return d, row, (problem.stops_excess(d) if stops and ok else None)


def _design_block(problem: DesignProblem, study: Study, progress: bool, label: str = "") -> dict[str, Any]:
    t0 = time.perf_counter()
    ref = stops_reference(problem) if problem.slew_robust else None
    bar = terminal_progress(f"design{f' ({label})' if label else ''}: IPOPT starts") if progress else None
    best, starts = optimise(problem, bar, ref)
    t_opt = time.perf_counter() - t0

    spec = study.estimation_spec()
    ok = [r for r in starts if r.success and math.isfinite(r.criterion_exact)]
    stop_ok = {}
    for r in ok:
        d = ident.steady_state_directions(list(r.design.yaw_rad), spec.with_gains(r.design.gains))
        stop_ok[id(r)] = d.n_unobservable == 0
    identifiable = [r for r in ok if stop_ok[id(r)]]
    if identifiable:
        best = min(identifiable, key=lambda r: r.criterion_exact).design
    sweep, sweep_designs = [], {}
    # the symmetric designs are independent: on every core (each an exact filter pass or two; 26 s of the
    # second_order_leo study on one core)
    tasks = [(problem, study, d, ref is not None) for d in symmetric_designs(problem)]
    for d, row, excess in map_on_cores(_sweep_row, tasks, serial=len(tasks) < 2):
        sweep_designs[d.label] = d
        if ref is not None:
            ratio = excess / ref if row["identifiable"] else np.full(3, np.inf)
            row["stops_only_ratio_to_four_position"] = [_finite_or_none(r) for r in ratio]
            row["slew_robust"] = bool(np.all(ratio <= SLEW_ROBUST_TOL))
        sweep.append(row)
    # the best symmetric design the optimum is compared with meets the same bound
    flyable = [s for s in sweep if s["criterion"] is not None and s["keep_out_ok"]]
    eligible = [s for s in flyable if s.get("slew_robust", True)]
    candidates = eligible or flyable
    # none when no symmetric design fits the budget with its dwells
    best_sweep = min(candidates, key=lambda s: s["criterion"]) if candidates else {"label": None, "criterion": None}
    crit_best = problem.score(best)
    source = "optimiser"
    # the design is never worse than a symmetric design that meets every same condition (flyable, slew-robust when
    # asked, identifiable, the shortest dwell): the optimiser's starts can miss it (a keep-out sector, a local optimum)
    if (best_sweep["criterion"] is not None and best_sweep["criterion"] < crit_best and (eligible or ref is None)
            and best_sweep["identifiable"]
            and min(sweep_designs[best_sweep["label"]].dwell_s) >= problem.min_dwell_s * (1 - 1e-9)):
        best, crit_best, source = sweep_designs[best_sweep["label"]], best_sweep["criterion"], "symmetric sweep"
    return {
        "best": best, "criterion": crit_best, "best_sweep": best_sweep, "sweep": sweep, "source": source,
        "starts": [{"n_stops": r.n_stops, "start": r.start, "status": r.status, "success": r.success,
                    "identifiable_by_stops": stop_ok.get(id(r), False),
                    "criterion_model": _finite_or_none(r.criterion_model),
                    "criterion_exact": _finite_or_none(r.criterion_exact),
                    "active_constraints": r.active_constraints, "iterations": r.iterations, "time_s": r.time_s,
                    "stops_only_ratio_to_four_position": (None if r.stops_only_ratio is None else
                                                          [_finite_or_none(x) for x in r.stops_only_ratio]),
                    "design": r.design.as_dict()} for r in starts],
        "time_s": time.perf_counter() - t0, "optimise_time_s": t_opt, "stops_reference": ref,
    }


def gauss_markov_floor(problem: DesignProblem, study: Study, t_max_s: float) -> float:
    """Lower bound of the expected-error criterion set by the Earth-sensor Gauss-Markov error alone.

    Whatever the maneuver, an EHS combination is a constant seen through the stationary
    Gauss-Markov error ``g`` (sigma, tau) of the same axis; observed continuously for ``T`` with
    nothing else unknown, its variance is ``sigma^2 / (1 + T / (2 tau))`` (the Fisher information of
    the mean of an Ornstein-Uhlenbeck process). White noise, drifts and the loop only add to it.
    """
    n = study.noise
    if not n.ehs_markov_rad:
        return 0.0
    v = n.ehs_markov_rad**2 / (1.0 + t_max_s / (2.0 * n.ehs_markov_time_s))
    Se = problem.S[:, :2]
    return float(np.trace(problem.W @ Se @ (v * np.eye(2)) @ Se.T))


#: IPOPT iterations per Pareto point (one start per number of stops; a point is a what-if of the budget, and an
#: unfinished start is kept only when its maneuver passes every check as flown).
PARETO_MAX_ITER = 60


def _pareto_point(problem: DesignProblem, study: Study, t: float) -> dict[str, Any]:
    """One point of :func:`pareto`: the best design within budget ``t`` [s] and the four-position reference."""
    n_stops = [n for n in problem.n_stops if 3 <= n <= 6]
    p = replace(problem.with_options(t_max_s=float(t), n_stops_min=min(n_stops, default=3),
                                     n_stops_max=max(n_stops, default=2), starts_per_n=1),
                max_iter=PARETO_MAX_ITER)
    try:
        # serially: the points themselves run on every core
        best, starts = optimise(p, parallel=False)
        # the optimiser's own exact score of the design it chose (it chose by that score)
        crit = next(r.criterion_exact for r in starts if r.design is best)
    except DesignError:
        best, crit = None, None
    try:
        fpd = p.four_position()
        crit_fp = _finite_or_none(p.score(fpd)) if min(fpd.dwell_s) > 0 else None
    except DesignError:  # the budget is shorter than the four-position maneuver's slews: infeasible
        crit_fp = None
    return {"t_max_s": float(t), "feasible": best is not None,
            "criterion": crit, "criterion_four_position_lsq": crit_fp,
            "gauss_markov_floor": gauss_markov_floor(p, study, float(t)),
            "design": best.as_dict() if best else None}


def pareto(problem: DesignProblem, study: Study, t_values: list[float], progress: bool) -> list[dict[str, Any]]:
    """Best criterion against the time budget (fewer starts), with the four-position reference.

    The points are independent: they are computed on every core (one process each, as the Monte Carlo's chunks).
    """
    out: list[dict[str, Any]] = []
    bar = terminal_progress("design: Pareto sweep") if progress else None
    if bar:
        bar(0, len(t_values))
    # the longest budgets first (they take longest)
    for point in map_on_cores(_pareto_point, [(problem, study, t) for t in t_values],
                              first=sorted(range(len(t_values)), key=lambda i: -t_values[i])):
        out.append(point)
        if bar:
            bar(len(out), len(t_values))
    return out


def run_design(study: Study, n_draws: int | None = None, executor: Executor | str = Executor.LOCAL,
               scheduler: str | None = None,
               gm_variant: bool = True, progress: bool = True) -> tuple[dict[str, Any], Any]:
    """The whole design study; returns ``(results, mc_frame)``."""
    t_start = time.perf_counter()
    problem = problem_from_study(study)
    if problem.data_gaps_s and (blind := blind_stops(problem.four_position(), study)):
        raise ConfigError("design.data_gaps_s", f"a gap covers the whole {', '.join(f'{90 * i} deg' for i in blind)} "
                          "stop of the four-position maneuver every design is compared with (its closed form needs "
                          "all four stops)", "check the gaps' times (seconds from the maneuver window's start), or "
                          "raise t_max_s")
    n_draws = int(n_draws or study.monte_carlo.draws)
    S = steady_error_map(problem.operational_gains, problem.w0_rad_s)
    variants = [("realistic", study)]
    if gm_variant and study.noise.ehs_markov_rad:
        variants.append(("no_gauss_markov", replace(study, noise=replace(study.noise, ehs_markov_rad=0.0,
                                                                         ehs_markov_time_s=math.inf))))
    results: dict[str, Any] = {"study": study.name, "calibopt_version": __version__, "seed": study.seed,
                               "criterion_name": problem.criterion.value, "t_max_s": problem.t_max_s,
                               "n_draws": n_draws, "executor": Executor(executor).value,
                               "dt_s": study.simulation.dt_s,
                               "orbit": study.loop.orbit_record((0.0, float(problem.t_max_s))),
                               "sample_period_s": study.sample_grid.sample_period_s,
                               "ehs_markov_time_s": (None if math.isinf(study.noise.ehs_markov_time_s)
                                                     else study.noise.ehs_markov_time_s),
                               "operational_gains": dict(zip(("k1", "k2", "k3"), problem.operational_gains)),
                               "steady_error_map": {"rows": list(AXES), "cols": list(COMBO_KEYS), "S": S.tolist()},
                               "gains_matter": problem.gains_matter,
                               "requirement_rad": study.design.requirement_rad,
                               # the absolute time of the orbit's t = 0 and of the maneuver's first command, if known
                               "epoch_utc": _utc(study.loop.orbit.epoch_utc if study.loop.orbit else None),
                               "start_utc": _utc(study.maneuver.start_utc),
                               "start_yaw_deg": math.degrees(problem.start_yaw_rad or 0.0),
                               "end_yaw_deg": math.degrees(problem.end_yaw_rad or 0.0),
                               "noise_model": study.noise.describe(), "variants": {}}
    if problem.data_gaps_s:  # the Earth sensor's known blind windows [s from the window's start] the design planned for
        results["data_gaps_s"] = [list(g) for g in problem.data_gaps_s]
    if problem.keep_out_yaw_rad:  # the yaw ranges no stop may sit in, [from, to] deg
        results["keep_out_yaw_deg"] = [[round(math.degrees(a), 9), round(math.degrees(a + w), 9)]
                                       for a, w in problem.keep_out_yaw_rad]
        if problem.keep_out_slews:  # the slews keep out of them too (they turn the other way round)
            results["keep_out_slews"] = True
        fp_bad = stops_in_keep_out(problem.four_position().yaw_rad, problem.keep_out_yaw_rad)
        if fp_bad:
            results["four_position_in_keep_out_deg"] = [math.degrees(y) for y in fp_bad]
    # the variants and the Pareto sweep are independent: at once, from threads of this process, on one pool of
    # workers (each stage's tasks on it as they come, so no core waits for a stage to finish)
    tasks = [(_variant, (label, st, n_draws, executor, scheduler, S, progress)) for label, st in variants]
    tv = list(study.design.pareto_t_max_s)
    if tv:
        tasks.append((_pareto_stage, (problem_from_study(study), study, tv, progress)))
    outs = _concurrently(tasks)
    frames = []
    for (label, _), (v, fr) in zip(variants, outs):
        results["variants"][label] = v
        frames += fr
    if tv:
        results["variants"]["realistic"]["pareto"], results["variants"]["realistic"]["pareto_time_s"] = outs[-1]
    main = results["variants"]["realistic"]
    results.update({k: main[k] for k in ("design", "criterion", "predicted_rms_rad")})
    results["run_time_s"] = time.perf_counter() - t_start
    import pandas as pd

    return results, pd.concat(frames, ignore_index=True)


def _variant(label: str, st: Study, n_draws: int, executor, scheduler, S: np.ndarray, progress: bool
             ) -> tuple[dict[str, Any], list]:
    """One noise variant of :func:`run_design`: its design block, its Monte Carlo (and, robust, the truths from the
    prior), its predictions and checks; ``(results of the variant, its Monte Carlo frames)``."""
    prob = problem_from_study(st)
    if progress:
        stage(f"design ({label} noise): optimising {prob.criterion.value} over {min(prob.n_stops)}-"
              f"{max(prob.n_stops)} stops, then {n_draws} Monte Carlo draws of every compared design")
    block = _design_block(prob, st, progress, label)
    best: Design = block["best"]
    fpd = prob.four_position()
    arms = [Arm("four-position closed form", fpd, Method.FOUR_POSITION), Arm("four-position lsq", fpd, Method.LSQ),
            Arm("optimised lsq", best, Method.LSQ), Arm("optimised stop-average", best, Method.STOP_AVERAGE),
            # the regime where the telemetry rejects the slew model: lsq on the stops alone
            Arm("four-position lsq, stops only", fpd, Method.LSQ, SlewHandling.RESET),
            Arm("optimised lsq, stops only", best, Method.LSQ, SlewHandling.RESET)]
    t_mc = time.perf_counter()
    df = run_campaign(st, arms, n_draws, executor, scheduler,
                      progress=terminal_progress(f"Monte Carlo ({label})") if progress else None)
    t_mc = time.perf_counter() - t_mc
    df.insert(0, "variant", label)
    frames = [df]
    mc = summarise(df)
    pred = {"four-position lsq": predicted_rms(fpd, st, S), "optimised lsq": predicted_rms(best, st, S),
            "four-position lsq, stops only": _rms(block["stops_reference"] if block["stops_reference"] is not None
                                                  else prob.stops_excess(fpd)),
            "optimised lsq, stops only": _rms(prob.stops_excess(best))}
    cf = mc["four-position closed form"].rms_rad
    opt = mc["optimised lsq"].rms_rad
    v = {
        "design": {**best.as_dict(), "total_time_s": window_s(best, st)},
        "criterion": {"name": prob.criterion.value, "value": block["criterion"],
                      "gauss_markov_floor": gauss_markov_floor(prob, st, prob.t_max_s),
                      "chosen_from": block["source"],
                      "best_symmetric": block["best_sweep"]["label"],
                      "best_symmetric_value": block["best_sweep"]["criterion"],
                      "four_position_lsq_value": prob.score(fpd),
                      "robust_noise_scales": list(prob.robust_scales), "robust_mode": prob.robust_mode,
                      "slew_robust": prob.slew_robust},
        "predicted_rms_rad": pred["optimised lsq"],
        "predicted": pred,
        "monte_carlo": mc,
        "monte_carlo_flags": failure_flags(mc) + prediction_flags(mc, pred),
        "ratio_optimised_lsq_to_closed_form": {ax: opt[ax] / cf[ax] for ax in AXES},
        "ratio_monte_carlo_to_predicted": {arm: {ax: (mc[arm].rms_rad[ax] / pred[arm][ax]
                                                      if pred[arm][ax] else None) for ax in AXES}
                                           for arm in pred},
        "stability": {"damping_roll_yaw_pitch_yaw": damping(best.gains, prob.w0_rad_s),
                      **stability_margin(best.gains, prob.w0_rad_s)},
        "starts": block["starts"],
        "sweep": block["sweep"],
        "design_time_s": block["time_s"],
        "optimise_time_s": block["optimise_time_s"],
        "monte_carlo_time_s": t_mc,
        "n_lsq_fits": int((df["method"] == Method.LSQ.value).sum()),
    }
    v["identifiability"] = _identify(best, st.with_gains(best.gains))
    if prob.options.robust is not None:
        v["robust"] = robust_comparison(prob, st, best, fpd, progress)
        if label == "realistic":
            # the same draws with their truth from the prior too (noise, scale factors, loop): how the designs
            # fare when the declared model is off, the estimator still assuming it
            t_p = time.perf_counter()
            bar = terminal_progress("Monte Carlo (truth from the prior)") if progress else None
            dfp = run_campaign(st, arms, n_draws, executor, scheduler, from_prior=True, progress=bar)
            dfp.insert(0, "variant", "prior")
            frames.append(dfp)
            v["robust"]["monte_carlo_prior"] = {
                "monte_carlo": summarise(dfp),
                "predicted_rms_rad": {a.name: expected_rms(prob, a.design, S) for a in arms
                                      if a.method is Method.LSQ and a.slews is None},
                "time_s": time.perf_counter() - t_p}
    rep = repeated_attitude(prob, st, best)
    if rep is not None:
        v["repeated_attitude"] = rep
    return v, frames


def _pareto_stage(problem: DesignProblem, study: Study, t_values: list[float], progress: bool
                  ) -> tuple[list[dict[str, Any]], float]:
    """:func:`pareto` and its time [s]."""
    t0 = time.perf_counter()
    return pareto(problem, study, t_values, progress), time.perf_counter() - t0


def _concurrently(tasks: list[tuple[Any, tuple]]) -> list[Any]:
    """``fn(*args)`` of every task, each in a thread of its own, within one pool of worker processes
    (:func:`calibopt.parallel.shared_workers`); their results in order. The threads mostly wait on the workers.
    The first failure (or an interrupt) ends the workers at once, and so every stage still running."""
    from concurrent.futures import ThreadPoolExecutor

    with shared_workers() as pool:
        if pool is None or len(tasks) < 2:
            return [fn(*args) for fn, args in tasks]
        threads = ThreadPoolExecutor(max_workers=len(tasks), thread_name_prefix="calibopt-stage")
        # this process's own numerics (the exact scores) on one core meanwhile: the workers have the cores, and an idle
        # BLAS thread spins against them
        held = single_core()
        held.__enter__()
        try:
            futures = [threads.submit(fn, *args) for fn, args in tasks]
            return [f.result() for f in futures]
        except BaseException:
            stop_workers(pool)  # the other stages' tasks fail now, so their threads end
            raise
        finally:
            threads.shutdown(wait=True, cancel_futures=True)
            held.__exit__(None, None, None)


def expected_rms(problem: DesignProblem, design: Design, S: np.ndarray) -> dict[str, float]:
    """Predicted RMS excess error per axis of lsq on ``design`` over the prior of a robust design: the square root of
    the prior-weighted mean of each model's exact covariance mapped by ``S`` (the expected set,
    :mod:`calibopt.design.scenarios`; each model's estimator knowing that model)."""
    ss = problem.with_options(robust=RobustMode.EXPECTED).scenarios
    var = sum(sc.weight * np.diag(S @ np.linalg.inv(info) @ S.T) for sc, info in zip(ss, problem.exact_all(design, ss)))
    return {ax: float(math.sqrt(x)) for ax, x in zip(AXES, var)}


def robust_comparison(problem: DesignProblem, study: Study, robust: Design, four_position: Design,
                      progress: bool) -> dict[str, Any]:
    """The robust design against the design optimised for the declared model alone and the four-position
    maneuver: each one's exact criterion in the declared model, its expectation over the prior
    (``design.uncertain``, the quadrature or sampled set of :mod:`calibopt.design.scenarios`), its worst case over
    the nominal model and the prior's extremes, and its value in every model of the set the design planned over."""
    t0 = time.perf_counter()
    nominal = problem.nominal()
    optimised = _design_block(nominal, study, progress)["best"]
    # the same problem planned over the expectation and over the worst case: each combines its own model set
    planned = {mode: problem.with_options(robust=mode) for mode in (RobustMode.EXPECTED, RobustMode.WORST)}
    designs = {}
    for name, d in (("optimised", optimised), ("robust", robust), ("four-position", four_position)):
        values = {mode: p.scenario_values(d) for mode, p in planned.items()}
        designs[name] = {
            "design": d.as_dict(),
            "nominal": _finite_or_none(nominal.score(d)),
            "expected": _finite_or_none(planned[RobustMode.EXPECTED].combine(values[RobustMode.EXPECTED])),
            "worst": _finite_or_none(planned[RobustMode.WORST].combine(values[RobustMode.WORST])),
            "per_model": [_finite_or_none(x) for x in values[problem.robust_mode]]}
    return {"mode": problem.robust_mode.value,
            "uncertain": problem.options.uncertain.as_record(),
            "models": [sc.as_dict(problem.scale_factor_prior) for sc in problem.scenarios],
            "designs": designs, "time_s": time.perf_counter() - t0}


def repeated_attitude(problem: DesignProblem, study: Study, design: Design) -> dict[str, Any] | None:
    """When the design's last stop is its first stop's attitude again (a full turn later), what that revisit is
    worth: the exact criterion with it and without it (its dwell given to the first stop, the design refitted
    into the budget); None when there is no such stop."""
    note = repeated_attitude_note(design.yaw_rad)
    if note is None:
        return None
    w = list(design.dwell_s[:-1])
    w[0] += design.dwell_s[-1]
    with_it = problem.score(design)
    try:
        without = problem.score(problem.finalised(replace(design, yaw_rad=design.yaw_rad[:-1], dwell_s=tuple(w))))
    except DesignError:
        without = math.inf
    ratio = without / with_it if with_it > 0 else math.inf
    return {"note": f"{note}; without it (its dwell added to stop 1) the criterion is x{ratio:.2f}",
            "criterion_with": with_it, "criterion_without": _finite_or_none(without),
            "ratio_without_to_with": _finite_or_none(ratio)}


def _identify(design: Design, study: Study) -> dict[str, Any]:
    """Identifiability of ``design`` as flown (its noise-free telemetry grid)."""

    return ident.analyse(design_grid_telemetry(design, study), design_spec(study))


def predict(study: Study) -> dict[str, Any]:
    """Predicted accuracy of lsq on the study's maneuver and noise, before flying it.

    From the information the design uses (:func:`calibopt.design.maneuvers.exact_information`: the
    estimator's own Kalman filter on the maneuver's sample grid, slews modelled): ``predicted_sigma``
    (1 sigma of the five combinations, the keys of ``calibopt estimate``) and
    ``predicted_excess_rms_rad`` (expected post-calibration attitude error at yaw 0 beyond the
    misalignment floor of eq. 15, ``sqrt(diag(S C S^T))``, ``S`` the steady error map).
    """

    if not study.noise_given or not study.noise.ehs_white_rad:
        return {"predicted_note": "not predicted: the study gives no Earth-sensor noise (noise.ehs_white_<unit>)"}
    man = study.maneuver
    design = Design(man.stops_rad, man.dwells_s, maneuver_gains(study).as_tuple(), man.slew_rate_rad_s,
                    start_yaw_rad=None, end_yaw_rad=None, directions=man.slew_directions,
                    exit_direction=man.exit_direction, slew_acceleration_rad_s2=man.slew_acceleration_rad_s2)
    cov = np.linalg.inv(exact_information(design, study))
    S = steady_error_map(study.loop.gains.as_tuple(), study.loop.w0_rad_s)
    return {
        "predicted_sigma": {k: float(math.sqrt(cov[i, i])) for i, k in enumerate(COMBO_KEYS)},
        "predicted_excess_rms_rad": {ax: float(math.sqrt(v)) for ax, v in zip(AXES, np.diag(S @ cov @ S.T))},
        "predicted_definition": "lsq with the slews modelled, Cramer-Rao bound of the maneuver for the study's noise "
                                "(the estimator's Kalman information on the sample grid); excess = attitude error "
                                "at yaw 0 beyond -delta (eq. 15)",
    }
