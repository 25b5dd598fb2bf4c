"""Optimal design of the calibration maneuver, validated by Monte Carlo against the four-position method.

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

from calibopt import __version__
from calibopt.config import Study
from calibopt.design.campaign import AXES, Arm, run_campaign, summarise, terminal_progress
from calibopt.design.information import NoiseDensities, steady_error_map
from calibopt.design.optimise import (
    Criterion,
    Design,
    DesignProblem,
    damping,
    exact_information,
    fitted,
    flown_program,
    optimise,
    stability_margin,
    symmetric_designs,
)
from calibopt.errors import ConfigError
from calibopt.estimation.lsq import COMBO_KEYS


def problem_from_study(study: Study, t_max_s: float | None = None) -> DesignProblem:
    d = study.design
    if not d.get("t_max_s") and t_max_s is None:
        raise ConfigError("design.t_max_s", "is required for calibopt design", "add t_max_s: <seconds incl. slews>")
    if not study.noise_given or not study.noise.ehs_white_rad:
        raise ConfigError("noise.ehs_white_<unit>", "a design needs the Earth-sensor noise",
                          "give noise.ehs_white_deg (1 sigma per sample)")
    lo, hi = d.get("n_stops_min") or 2, d.get("n_stops_max") or 8
    if hi < lo:
        raise ConfigError("design.n_stops_max", f"{hi} is below n_stops_min {lo}", "raise n_stops_max")
    w = d.get("axis_weights") or {}
    og = d.get("optimise_gains") or "auto"
    return DesignProblem(
        w0_rad_s=study.w0_rad_s,
        operational_gains=(study.gains.k1, study.gains.k2, study.gains.k3),
        noise=NoiseDensities.from_study(study),
        slew_rate_rad_s=study.slew_rate_rad_s,
        t_max_s=float(t_max_s or d["t_max_s"]),
        min_dwell_s=float(d.get("min_dwell_s") or 60.0),
        n_stops=tuple(range(lo, hi + 1)),
        criterion=Criterion(d.get("criterion") or "expected_error"),
        axis_weights=(w.get("roll", 1.0), w.get("yaw", 1.0), w.get("pitch", 1.0)),
        starts_per_n=int(d.get("starts_per_n") or 3),
        seed=study.seed,
        zeta_min=float(d.get("zeta_min") or 0.5),
        optimise_gains=None if og == "auto" else og == "yes",
        robust_scales=tuple(d.get("robust_noise_scales") or ()),
        robust_mode=d.get("robust_mode") or "average",
    )


def four_position_design(problem: DesignProblem) -> Design:
    """The paper's stops at 0/90/180/270 deg with equal dwell filling ``T_max``."""
    psi = tuple(math.radians(a) for a in (0, 90, 180, 270))
    d = Design(psi, (1.0,) * 4, problem.operational_gains, problem.slew_rate_rad_s, "four-position")
    return Design(psi, ((problem.t_max_s - d.slew_s) / 4,) * 4, problem.operational_gains,
                  problem.slew_rate_rad_s, "four-position")


def four_position_fitted(problem: DesignProblem, study: Study) -> Design:
    """:func:`four_position_design` with dwells in whole samples, fitting ``T_max`` as flown."""
    return fitted(four_position_design(problem), problem, study)


def predicted_rms(design: Design, study: Study, S: np.ndarray) -> dict[str, float]:
    """Predicted RMS excess attitude error per axis of lsq on ``design`` (exact covariance)."""
    cov = np.linalg.inv(exact_information(design, study))
    return {ax: float(math.sqrt(v)) for ax, v in zip(AXES, np.diag(S @ cov @ S.T))}


def _design_block(problem: DesignProblem, study: Study, progress: bool) -> dict[str, Any]:
    t0 = time.perf_counter()
    best, starts = optimise(problem, study, terminal_progress("design: IPOPT starts") if progress else None)
    from calibopt.estimation import identifiability as ident

    ok = [r for r in starts if r.success and math.isfinite(r.criterion_exact)]
    stop_ok = {}
    for r in ok:
        st_r = replace(study, gains=type(study.gains)(*r.design.gains))
        d = ident.steady_state_directions(list(r.design.yaw_rad), st_r)
        stop_ok[id(r)] = d.n_unobservable == 0
    identifiable = [r for r in ok if stop_ok[id(r)]]
    if identifiable:
        best = min(identifiable, key=lambda r: r.criterion_exact).design
    sweep = []
    for d in symmetric_designs(problem):
        d = fitted(d, problem, study)
        angles = list(d.yaw_rad)
        sd = ident.steady_state_directions(angles, study)
        crit = problem.score(d, study) if sd.n_unobservable == 0 else math.inf
        sweep.append({"label": d.label, "criterion": crit, "identifiable": sd.n_unobservable == 0,
                      "design": d.as_dict()})
    best_sweep = min((s for s in sweep if math.isfinite(s["criterion"])), key=lambda s: s["criterion"])
    crit_best = problem.score(best, study)
    return {
        "best": best, "criterion": crit_best, "best_sweep": best_sweep, "sweep": sweep,
        "starts": [{"n_stops": r.n_stops, "start": r.start, "status": r.status, "success": r.success,
                    "identifiable_by_stops": stop_ok.get(id(r), False),
                    "criterion_model": r.criterion_model, "criterion_exact": r.criterion_exact,
                    "active_constraints": r.active_constraints, "iterations": r.iterations, "time_s": r.time_s,
                    "design": r.design.as_dict()} for r in starts],
        "time_s": time.perf_counter() - t0,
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


def pareto(problem: DesignProblem, study: Study, t_values: list[float], progress: bool) -> list[dict[str, Any]]:
    """Best criterion against the time budget (fewer starts), with the four-position reference."""
    out = []
    bar = terminal_progress("design: Pareto sweep") if progress else None
    for k, t in enumerate(t_values):
        p = replace(problem, t_max_s=float(t), n_stops=tuple(n for n in problem.n_stops if 3 <= n <= 6),
                    starts_per_n=1, _fns={})
        try:
            best, _ = optimise(p, replace(study, design={**study.design, "t_max_s": t}))
            crit = p.score(best, study)
        except RuntimeError:
            best, crit = None, math.inf
        fpd = four_position_fitted(p, study)
        crit_fp = p.score(fpd, study) if min(fpd.dwell_s) > 0 else math.inf
        out.append({"t_max_s": float(t), "criterion": crit, "criterion_four_position_lsq": crit_fp,
                    "gauss_markov_floor": gauss_markov_floor(p, study, float(t)),
                    "design": best.as_dict() if best else None})
        if bar:
            bar(k + 1, len(t_values))
    return out


def run_design(study: Study, n_draws: int | None = None, executor: str = "local", scheduler: str | None = None,
               gm_variant: bool = True, progress: bool = True) -> tuple[dict[str, Any], Any]:
    """The whole design study; returns ``(results, mc_frame)``."""
    t_start = time.perf_counter()
    problem = problem_from_study(study)
    n_draws = int(n_draws or study.monte_carlo.get("draws") or 200)
    S = steady_error_map(problem.operational_gains, problem.w0_rad_s)
    variants = [("realistic", study)]
    if gm_variant and study.noise.ehs_markov_rad:
        variants.append(("no_gauss_markov", replace(study, noise=replace(study.noise, ehs_markov_rad=0.0,
                                                                         ehs_markov_time_s=math.inf))))
    results: dict[str, Any] = {"study": study.name, "calibopt_version": __version__, "seed": study.seed,
                               "criterion_name": problem.criterion.value, "t_max_s": problem.t_max_s,
                               "n_draws": n_draws, "executor": executor,
                               "ehs_markov_time_s": (None if math.isinf(study.noise.ehs_markov_time_s)
                                                     else study.noise.ehs_markov_time_s),
                               "operational_gains": dict(zip(("k1", "k2", "k3"), problem.operational_gains)),
                               "steady_error_map": {"rows": list(AXES), "cols": list(COMBO_KEYS), "S": S.tolist()},
                               "gains_matter": problem.gains_matter, "variants": {}}
    frames = []
    for label, st in variants:
        prob = problem_from_study(st)
        block = _design_block(prob, st, progress)
        best: Design = block["best"]
        fpd = four_position_fitted(prob, st)
        arms = [Arm("four-position closed form", fpd, "closed-form"), Arm("four-position lsq", fpd, "lsq"),
                Arm("optimised lsq", best, "lsq")]
        df = run_campaign(st, arms, n_draws, executor, scheduler,
                          progress=terminal_progress(f"Monte Carlo ({label})") if progress else None)
        df.insert(0, "variant", label)
        frames.append(df)
        mc = summarise(df)
        pred = {"four-position lsq": predicted_rms(fpd, st, S), "optimised lsq": predicted_rms(best, st, S)}
        cf = mc["four-position closed form"]["rms_rad"]
        opt = mc["optimised lsq"]["rms_rad"]
        v = {
            "design": {**best.as_dict(), "total_time_s": flown_program(best, st).duration_s},
            "criterion": {"name": prob.criterion.value, "value": block["criterion"],
                          "gauss_markov_floor": gauss_markov_floor(prob, st, prob.t_max_s),
                          "best_symmetric": block["best_sweep"]["label"],
                          "best_symmetric_value": block["best_sweep"]["criterion"],
                          "four_position_lsq_value": prob.score(fpd, st),
                          "robust_noise_scales": list(prob.robust_scales), "robust_mode": prob.robust_mode},
            "predicted_rms_rad": pred["optimised lsq"],
            "predicted": pred,
            "monte_carlo": mc,
            "ratio_optimised_lsq_to_closed_form": {ax: opt[ax] / cf[ax] for ax in AXES},
            "ratio_monte_carlo_to_predicted": {arm: {ax: mc[arm]["rms_rad"][ax] / pred[arm][ax] for ax in AXES}
                                               for arm in pred},
            "stability": {"damping_roll_yaw_pitch_yaw": damping(best.gains, prob.w0_rad_s),
                          **stability_margin(best.gains, prob.w0_rad_s)},
            "starts": block["starts"],
            "sweep": block["sweep"],
            "design_time_s": block["time_s"],
        }
        from calibopt.estimation import identifiability as ident
        from calibopt.study import design_telemetry

        st_best = replace(st, stops_rad=best.yaw_rad, dwell_s=None, gains=type(st.gains)(*best.gains))
        v["identifiability"] = _identify(best, st_best, ident, design_telemetry)
        if label == "realistic":
            tv = list(study.design.get("pareto_t_max") or [])
            if tv:
                v["pareto"] = pareto(prob, st, tv, progress)
        results["variants"][label] = v
    main = results["variants"]["realistic"]
    results.update({k: main[k] for k in ("design", "criterion", "predicted_rms_rad")})
    results["run_time_s"] = time.perf_counter() - t_start
    import pandas as pd

    return results, pd.concat(frames, ignore_index=True)


def _identify(design: Design, study: Study, ident, design_telemetry) -> dict[str, Any]:
    from calibopt.sim.program import Stop, YawProgram
    from calibopt.telemetry import Telemetry

    m = study.noise.steps_per_sample(study.dt_s)
    prog = YawProgram.build([Stop(y, d) for y, d in zip(design.yaw_rad, design.dwell_s)], design.slew_rate_rad_s,
                            study.dt_s, align_steps=m)
    k = np.arange(0, prog.n_steps, m * study.telemetry_every)
    z = np.zeros(k.size)
    return ident.analyse(Telemetry(prog.times_s()[k], prog.step_inputs()[k, 0], z, z, z, 0, True), study)


def design_json(results: dict[str, Any]) -> dict[str, Any]:
    """The ``design.json`` contract."""
    d = results["design"]
    return {"stops": d["stops"], "gains": d["gains"], "slew_rate_deg_s": d["slew_rate_deg_s"],
            "total_time_s": d["total_time_s"], "criterion": results["criterion"],
            "predicted_rms_rad": results["predicted_rms_rad"],
            "gains_matter": results["gains_matter"],
            "variants": {k: {"design": v["design"], "criterion": v["criterion"],
                             "predicted_rms_rad": v["predicted_rms_rad"],
                             "monte_carlo_rms_rad": {a: m["rms_rad"] for a, m in v["monte_carlo"].items()},
                             "ratio_optimised_lsq_to_closed_form": v["ratio_optimised_lsq_to_closed_form"],
                             "ratio_monte_carlo_to_predicted": v["ratio_monte_carlo_to_predicted"]}
                         for k, v in results["variants"].items()},
            "seed": results["seed"], "calibopt_version": results["calibopt_version"]}
