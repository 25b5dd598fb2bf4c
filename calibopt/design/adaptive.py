"""A design flown in simulation with re-plans in flight (``calibopt run --design D --replan-at T1,T2``), against the
same design flown as planned, on the same draws.

Draw ``i`` takes its instrument errors and initial attitude from the study's priors and its noise as sample ``i`` of
the seed (:mod:`calibopt.design.campaign`: every draw is the same for both arms). The counter-based noise makes a
flight's first part independent of what is flown after it, so "fly to ``T1``" is the whole current plan flown and
its telemetry cut at ``T1``: the prefix a spacecraft would have sent down. At each ``T``: fit, re-plan
(:func:`calibopt.design.replan.replan_design`), fly the prefix joined with the new rest. The final flight is fitted by
lsq with the noise check of the re-plan (every sigma re-scaled where the residuals reject the declared noise), for both
arms alike, so the comparison is the designs'.

The truth may differ from the declared model (what the re-plan is for): ``truth_noise_scale`` multiplies every noise
sigma of the flight; ``truth_loop_percent`` puts the loop that flies off by that share: a finite attitude loop's
natural frequency (:func:`calibopt.design.scenarios.loop_varied`), else (the ideal attitude loop) the gyrocompass's
gains k1, k2, k3 as the flight software runs them; ``truth_gaps_s`` blinds the Earth sensor in windows the design did
not plan for. The estimator and the re-plans assume the declared model (the fits see the missing samples).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import pandas as pd

from calibopt.design.campaign import _fly, _truth, draw_params, rms_interval
from calibopt.design.information import steady_error_map
from calibopt.design.maneuvers import Design, design_program, in_gaps
from calibopt.design.prefix_fit import fit_noise_checked
from calibopt.design.replan import replan_design
from calibopt.design.scenarios import loop_varied
from calibopt.errors import CalibOptError, ConfigError
from calibopt.model.gyrocompass import PARAM_INDEX, Stabilisation, build_model
from calibopt.model.names import AXES, COMBO_KEYS
from calibopt.parallel import map_on_cores
from calibopt.sections import Study
from calibopt.sim.simulator import initial_state
from calibopt.telemetry import Telemetry


@dataclass(frozen=True)
class Truth:
    """How the spacecraft that flies differs from the declared model."""

    noise_scale: float = 1.0
    loop_percent: float = 0.0
    #: windows ``(start, end)`` [s from the window's start] where the Earth sensor is blind without the design having
    #: planned for it (the sun in its field of view, unforeseen): their samples are missing from the flight
    gaps_s: tuple[tuple[float, float], ...] = ()

    def __post_init__(self):
        if not (math.isfinite(self.noise_scale) and self.noise_scale > 0):
            raise ConfigError("--truth-noise-scale", f"must be > 0, got {self.noise_scale!r}", "e.g. 2 for twice the "
                              "declared noise")
        if not (math.isfinite(self.loop_percent) and -90 < self.loop_percent < 900):
            raise ConfigError("--truth-loop-percent", f"must lie in (-90, 900), got {self.loop_percent!r}",
                              "e.g. 30 for a loop 30 % faster than declared")
        for a, b in self.gaps_s:
            if not (math.isfinite(a) and math.isfinite(b) and 0 <= a < b):
                raise ConfigError("--truth-gap", f"expected FROM,TO with 0 <= FROM < TO [s], got {a:g},{b:g}",
                                  "e.g. --truth-gap 800,1400 (seconds from the maneuver window's start)")

    @property
    def gains_factor(self) -> float:
        """The factor on the flown gyrocompass gains (the ideal attitude loop's share of the loop error)."""
        return 1.0 + self.loop_percent / 100.0

    def study(self, study: Study) -> Study:
        """The study as the spacecraft flies it (noise scaled; a finite loop's natural frequency varied)."""
        out = study.with_noise_scaled(self.noise_scale)
        if self.loop_percent and study.loop.stabilisation is not Stabilisation.IDEAL:
            out = replace(out, loop=loop_varied(out.loop, self.gains_factor, 1.0))
        return out

    def flown_gains(self, study: Study, gains: tuple[float, float, float]) -> tuple[float, ...]:
        if self.loop_percent and study.loop.stabilisation is Stabilisation.IDEAL:
            return tuple(g * self.gains_factor for g in gains)
        return tuple(gains)

    def as_dict(self, study: Study) -> dict[str, Any]:
        ideal = study.loop.stabilisation is Stabilisation.IDEAL
        return {"noise_scale": self.noise_scale, "loop_percent": self.loop_percent,
                "unplanned_gaps_s": [list(g) for g in self.gaps_s],
                "loop_varied": None if not self.loop_percent else (
                    "the gyrocompass gains k1, k2, k3 (ideal attitude loop)" if ideal else
                    "the attitude loop's natural frequency")}


def fly_draw(study: Study, truth: Truth, design: Design, i: int) -> Telemetry:
    """Telemetry of ``design`` flown by the truth of draw ``i`` (the campaign's draw: errors from the priors, noise
    sample ``i`` of the seed), the samples in the study's data gaps missing."""
    ts = truth.study(study)
    draw = draw_params(ts, i)
    params, att = draw[None, :-2].copy(), draw[-2:]
    prog = design_program(design, ts)
    for k, g in zip(("k1_1_s", "k2_1_s", "k3_1_s"), truth.flown_gains(study, design.gains)):
        params[:, PARAM_INDEX[k]] = g
    model = build_model(ts.loop.stabilisation, ts.loop.onboard_kinematics)
    x0 = initial_state(model, prog.segments[0].yaw_start_rad, (att[0], 0.0, att[1]))[None]
    every = ts.sample_grid.telemetry_steps
    res = _fly(ts, None, prog, params, x0, i, windows=[], trace_every=every, n_threads=1)
    y = res.trace[0]
    tel = Telemetry(prog.t0_s + prog.times_s()[::every], prog.yaw_at_steps()[::every], y[:, 3], y[:, 4], y[:, 5], 0,
                    True)
    gaps = tuple(study.design.data_gaps_s) + tuple(truth.gaps_s)  # the planned blind windows and the others
    if gaps:
        keep = ~in_gaps(tel.t_s - prog.t0_s + design.entry_slew_s, gaps)
        tel = replace(tel, program_knots=prog.knot_table()).keep(keep)
    return tel


def true_combinations(study: Study, truth: Truth, i: int) -> dict[str, float]:
    return _truth(draw_params(truth.study(study), i)[:-2])


def fit_final(tel: Telemetry, study: Study, design: Design) -> tuple[dict[str, Any] | None, float, str]:
    """lsq of a whole flight with the re-plan's noise check (:func:`calibopt.design.prefix_fit.fit_noise_checked`):
    ``(result or None, noise scale, failure)``."""
    try:
        est, k, _, _ = fit_noise_checked(tel, study, design.gains)
    except (CalibOptError, np.linalg.LinAlgError) as exc:
        return None, 1.0, str(exc).splitlines()[0][:200]
    if not est.success:
        return None, k, str(est["message"])[:200]
    return est, k, ""


def _draw(study: Study, truth: Truth, plan: Design, replan_at: tuple[float, ...], i: int) -> dict[str, Any]:
    """Draw ``i``: the fixed plan and the adaptive flight, each fitted; the rows of both and draw 0's re-plans."""
    truth_c = true_combinations(study, truth, i)
    S = steady_error_map(study.loop.gains.as_tuple(), study.loop.w0_rad_s)
    rows, replans = [], []
    fixed_tel = fly_draw(study, truth, plan, i)
    design, tel, replan_s = plan, fixed_tel, []
    for t in replan_at:
        pre = tel.keep(tel.t_s <= t + 1e-9)
        t0 = time.perf_counter()
        try:
            r = replan_design(study, design, pre, parallel=False)
        except CalibOptError as exc:
            rows.append(_row(i, "adaptive", None, truth_c, S, str(exc).splitlines()[0][:200], 1.0))
            break
        replan_s.append(time.perf_counter() - t0)
        replans.append({k: v for k, v in r.items() if not k.startswith("_")})
        design = r["_whole"]
        tel = fly_draw(study, truth, design, i)
    else:
        est, k, why = fit_final(tel, study, design)
        rows.append(_row(i, "adaptive", est, truth_c, S, why, k))
    est, k, why = fit_final(fixed_tel, study, plan)
    rows.append(_row(i, "fixed", est, truth_c, S, why, k))
    for r in rows:
        r["replan_s"] = float(np.mean(replan_s)) if replan_s and r["arm"] == "adaptive" else math.nan
    return {"rows": rows, "replans": replans if i == 0 else [], "design": design if i == 0 else None}


def _row(i: int, arm: str, est, truth: dict[str, float], S: np.ndarray, failure: str, k: float) -> dict[str, Any]:
    c = dict.fromkeys(COMBO_KEYS, math.nan) if est is None else est["corrections"]
    excess = S @ np.array([c[key] - truth[key] for key in COMBO_KEYS])
    return {"draw": i, "arm": arm, "success": est is not None, "failure": failure, "noise_scale_fitted": k,
            **{f"true_{key}": truth[key] for key in COMBO_KEYS}, **{f"est_{key}": c[key] for key in COMBO_KEYS},
            **{f"excess_{ax}_rad": float(v) for ax, v in zip(AXES, excess)}}


def _chunk(study: Study, truth: Truth, plan: Design, replan_at: tuple[float, ...], first: int, last: int):
    return [_draw(study, truth, plan, replan_at, i) for i in range(first, last)]


def fly_adaptive(study: Study, plan: Design, replan_at: tuple[float, ...], n_draws: int = 1, truth: Truth = Truth(),
                 progress=None) -> tuple[dict[str, Any], pd.DataFrame]:
    """Both arms over ``n_draws`` draws (on every core): ``(record, per-draw rows)``; the record's ``fixed`` and
    ``adaptive`` the RMS excess error per axis with 95 % intervals (over the successful draws)."""
    t0 = time.perf_counter()
    if not replan_at or any(not math.isfinite(t) or t <= 0 for t in replan_at) or list(replan_at) != sorted(replan_at):
        raise ConfigError("--replan-at", f"expected increasing times > 0 s, got {list(replan_at)!r}",
                          "give e.g. --replan-at 1200,2000 (seconds from the first stop's start)")
    chunk = max(1, min(10, -(-n_draws // 4)))
    jobs = [(study, truth, plan, replan_at, a, min(a + chunk, n_draws)) for a in range(0, n_draws, chunk)]
    parts = []
    for k, out in enumerate(map_on_cores(_chunk, jobs, serial=n_draws <= 1)):
        parts.extend(out)
        if progress:
            progress(k + 1, len(jobs))
    df = pd.DataFrame([r for p in parts for r in p["rows"]])
    summary = {}
    for arm in ("fixed", "adaptive"):
        g = df[(df["arm"] == arm) & df["success"]]
        n = int(len(g))
        rms = {ax: float(np.sqrt((g[f"excess_{ax}_rad"] ** 2).mean())) if n else None for ax in AXES}
        summary[arm] = {"n_draws": n, "n_failed": int(((df["arm"] == arm) & ~df["success"]).sum()),
                        "rms_rad": rms,
                        "rms_ci95_rad": {ax: rms_interval(rms[ax], n) if n else None for ax in AXES},
                        "noise_scale_fitted_mean": float(g["noise_scale_fitted"].mean()) if n else None}
    if not summary["fixed"]["n_draws"] or not summary["adaptive"]["n_draws"]:
        reasons = df.loc[~df["success"], "failure"].value_counts().to_dict()
        raise CalibOptError(f"every draw of an arm failed ({next(iter(reasons), 'no reason recorded')}); no RMS to "
                            "report")
    first = parts[0]
    rec = {"replan_at_s": list(replan_at), "truth": truth.as_dict(study), "draws": n_draws, "seed": study.mc_seed,
           **summary,
           "ratio_adaptive_to_fixed": {ax: summary["adaptive"]["rms_rad"][ax] / summary["fixed"]["rms_rad"][ax]
                                       for ax in AXES},
           "replan_s_mean": float(df.loc[df["arm"] == "adaptive", "replan_s"].mean()),
           "draw_0": {"replans": first["replans"],
                      "flown": None if first["design"] is None else first["design"].as_dict()},
           "time_s": time.perf_counter() - t0}
    return rec, df
