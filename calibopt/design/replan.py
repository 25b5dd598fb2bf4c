"""Re-planned in flight: the rest of a flown design re-optimised from the telemetry of its first part.

The telemetry of the first part of a design as flown (any number of complete or partial stops) is fitted by lsq
(the estimator the design plans for, :func:`calibopt.design.maneuvers.design_spec`). Where the whitened residuals
contradict the declared noise (their chi2 is outside its two-sided :data:`NOISE_ALPHA` range) every noise sigma is
re-scaled by ``k = sqrt(chi2 per sample)`` (the one scaling of the noise model,
:meth:`calibopt.sim.noise.NoiseModel.scaled`) and the prefix fitted again. The remaining stops are then optimised
within what is left of the time budget, from the attitude at the end of the data:

- the prefix's information is the prior of the rest: the fit's information ``I_fit`` (the inverse of its
  covariance of the five combinations, every nuisance marginalised);
- the whole flight's information is ``I_fit + I(prefix + rest) - I(prefix)``, the difference being the rest's
  increment given the prefix: the estimator's own Kalman filter on the flown sample grid
  (:func:`calibopt.design.maneuvers.exact_information`), with the loop state and the Earth-sensor Gauss-Markov error
  carried across the re-plan instant. The design model the optimiser differentiates is the rest alone (its initial
  attitude a nuisance unknown, :func:`calibopt.design.information.information_graph`) plus ``I_fit``;
- the linearised loop (eq. 12 with the slew coupling) is linear in the combinations, so the information does not
  depend on where it is linearised: the current estimate is recorded with the plan as the point the rest starts
  from, and the criterion is that of :mod:`calibopt.design.criteria`.

The re-plan starts at the last sample, or, when the data end inside a slew or in the first sample of a stop, one
sample into the stop that slew reaches (commands are not changed mid-slew): the spacecraft's attitude there is the
re-plan's entry attitude. The calibration gains stay those of the flight (:data:`Design.gains`).

"Continue as planned" is the original design scored the same way; the re-plan is kept only where it is better.
"""

from __future__ import annotations

import hashlib
import math
import time
from dataclasses import dataclass, replace
from typing import Any

import casadi as ca
import numpy as np

from calibopt.choices import OptimiseGains, SlewDirection
from calibopt.design.maneuvers import Design, design_program, design_spec, exact_information
from calibopt.design.problem import DesignProblem, GyrocompassModel
from calibopt.design.scenarios import NOMINAL, Scenario
from calibopt.errors import DesignError, IdentifiabilityError, ResultError, TelemetryError
from calibopt.estimation import identifiability as ident
from calibopt.estimation.lsq import estimate_lsq
from calibopt.estimation.problem import natural_scale
from calibopt.model.names import AXES, COMBO_KEYS
from calibopt.sections import Study, Uncertainty
from calibopt.telemetry import Telemetry

#: The residuals contradict the declared noise when their chi2 lies outside the two-sided range of this probability.
NOISE_ALPHA = 1e-3
#: Noise multipliers beyond this range (either way) are not a noise level but a model the data reject: an error.
NOISE_SCALE_RANGE = (0.2, 5.0)
#: Stops closer than this [rad] are one attitude (the rest starting where the spacecraft is holds it on).
SAME_YAW_RAD = math.radians(0.05)


@dataclass(frozen=True)
class Prefix:
    """The part of a design flown before the re-plan: its stops as flown (the last one held to ``t_start_s``), on
    the record's clock (``t = 0`` at the first stop's start, as the telemetry and the command table count)."""

    flown: Design
    #: the last sample's time [s]
    t_data_end_s: float
    #: when the re-planned rest starts [s]: the last sample, or one sample into the stop a slew in progress reaches
    t_start_s: float
    #: the attitude [rad] at ``t_start_s`` (the rest's entry attitude)
    yaw_rad: float
    #: stops of the design completed before ``t_start_s``
    n_complete: int
    #: the budget used at ``t_start_s``: the entry slew and the flight so far [s]
    window_elapsed_s: float

    def as_dict(self) -> dict[str, Any]:
        return {"t_data_end_s": self.t_data_end_s, "t_replan_s": self.t_start_s,
                "window_elapsed_s": self.window_elapsed_s, "yaw_at_replan_deg": math.degrees(self.yaw_rad),
                "stops_complete": self.n_complete,
                "stops_flown": [{"yaw_deg": math.degrees(y), "dwell_s": d}
                                for y, d in zip(self.flown.yaw_rad, self.flown.dwell_s)]}


def prefix_of(design: Design, study: Study, t_data_end_s: float) -> Prefix:
    """The prefix of ``design`` (flown as ``study`` flies it) whose data end at ``t_data_end_s`` [s, record clock]."""
    ts = study.sample_grid.sample_period_s
    prog = design_program(design, study)
    for seg in prog.stop_segments():
        t_start = max(t_data_end_s, seg.t_start_s + ts)
        t_start = math.ceil(t_start / ts - 1e-9) * ts  # the re-plan's commands start on a sample
        if t_start > seg.t_end_s - ts + 1e-9:
            continue  # this stop ends before (or within a sample of) the re-plan: it is flown as planned
        j = seg.stop_index
        flown = replace(design, yaw_rad=design.yaw_rad[:j + 1],
                        dwell_s=(*design.dwell_s[:j], t_start - seg.t_start_s),
                        directions=None if design.directions is None else design.directions[:j + 1],
                        end_yaw_rad=None, label="flown")
        return Prefix(flown, float(t_data_end_s), float(t_start), float(design.yaw_rad[j]), j,
                      design.entry_slew_s + t_start)
    raise DesignError(f"the telemetry ends at {t_data_end_s:g} s, in or after the design's last stop: nothing is left "
                      "to re-plan (estimate the whole flight with calibopt estimate)")


def joined(prefix: Prefix, rest: Design) -> Design:
    """The whole flight: the prefix as flown, then ``rest`` (its entry slew from the prefix's last attitude; a first
    stop at that attitude holds it on)."""
    p = prefix.flown
    yaw, dwell = list(p.yaw_rad), list(p.dwell_s)
    dirs = [p.direction_into(i) for i in range(len(yaw))]
    for i, (y, d) in enumerate(zip(rest.yaw_rad, rest.dwell_s)):
        if i == 0 and abs(math.remainder(y - yaw[-1], 2 * math.pi)) < SAME_YAW_RAD:
            dwell[-1] += d
            continue
        yaw.append(y)
        dwell.append(d)
        dirs.append(rest.direction_into(i))
    shortest = all(x is SlewDirection.SHORTEST for x in dirs)
    return replace(rest, yaw_rad=tuple(yaw), dwell_s=tuple(dwell), start_yaw_rad=p.start_yaw_rad,
                   directions=None if shortest else tuple(dirs), label=f"flown + {rest.label or 'rest'}")


def rest_as_planned(design: Design, prefix: Prefix) -> Design:
    """The part of ``design`` after the prefix, from the prefix's last attitude."""
    j = prefix.n_complete
    held = prefix.flown.dwell_s[-1]
    return replace(design, yaw_rad=design.yaw_rad[j:], dwell_s=(design.dwell_s[j] - held, *design.dwell_s[j + 1:]),
                   directions=None if design.directions is None else design.directions[j:],
                   start_yaw_rad=prefix.yaw_rad, label="as planned")


def _with_prior(fn: ca.Function, prior: np.ndarray) -> ca.Function:
    """``fn`` (a design model's information function) with the constant ``prior`` added to its information."""
    ins = [ca.MX.sym(fn.name_in(i), fn.sparsity_in(i)) for i in range(fn.n_in())]
    return ca.Function(f"{fn.name()}_prior", ins, [fn(*ins) + ca.DM(prior)], fn.name_in(), fn.name_out())


@dataclass(frozen=True)
class ReplanModel:
    """The information model of the rest of a flight (:class:`calibopt.design.problem.InformationModel`): the design
    model of the rest plus the prefix's information for the optimiser; the whole flight's exact information
    ``I_fit + I(prefix + rest) - I(prefix)`` for the scores (module docstring). ``study``: the flown study, its noise
    as re-estimated and its ``design`` section the original's (data gaps from the original window's start)."""

    study: Study
    prefix: Prefix
    #: the fit's information of the five combinations [physical units, rad and rad/s]
    prior: np.ndarray
    #: the prefix's exact information as planned on the sample grid (nominal model)
    prefix_info: np.ndarray

    def _rest(self) -> GyrocompassModel:
        return GyrocompassModel(self.study)

    def info_fn(self, problem: DesignProblem, n: int, gains_free: bool, scenario: Scenario = NOMINAL) -> ca.Function:
        return _with_prior(self._rest().info_fn(problem, n, gains_free, scenario),
                           self.prior / scenario.noise_scale**2)

    def exact(self, problem: DesignProblem, design: Design, scenario: Scenario = NOMINAL) -> np.ndarray:
        st = scenario.applied(self.study)
        before = self.prefix_info if scenario == NOMINAL else exact_information(self.prefix.flown, st)
        return self.prior / scenario.noise_scale**2 + exact_information(joined(self.prefix, design), st) - before

    def finalised(self, problem: DesignProblem, design: Design) -> Design:
        return self._rest().finalised(problem, design)

    def duration_s(self, problem: DesignProblem, design: Design) -> float:
        return self._rest().duration_s(problem, design)

    def stops_fn(self, problem: DesignProblem, n: int) -> ca.Function:
        return self._rest().stops_fn(problem, n)

    def stops_excess(self, problem: DesignProblem, design: Design) -> np.ndarray:
        return self._rest().stops_excess(problem, design)

    def four_position(self, problem: DesignProblem) -> Design:
        return self._rest().four_position(problem)


@dataclass(frozen=True)
class PrefixFit:
    """The prefix's lsq fit with the noise as the data have it."""

    estimate: dict[str, Any] | None  #: the lsq result (None: the prefix cannot determine all five combinations)
    information: np.ndarray  #: of the five combinations [physical units]
    noise_scale: float  #: every declared noise sigma times this
    noise: dict[str, Any]  #: the record of the noise check
    study: Study  #: the study with the noise as re-estimated


def _chi2_p(chi2_per_sample: float, n: int) -> float:
    """Two-sided p-value of ``n`` whitened residuals with this mean square, for a right noise model."""
    from scipy.stats import chi2

    x = chi2_per_sample * n
    return float(min(1.0, 2 * min(chi2.sf(x, n), chi2.cdf(x, n))))


def fit_prefix(tel: Telemetry, study: Study) -> PrefixFit:
    """lsq on the prefix, the noise re-estimated where the residuals contradict the declared one (module docstring);
    a prefix too short for the five combinations gives the filter's information of its samples and no estimate."""
    spec = design_spec(study)
    nat = natural_scale(COMBO_KEYS, spec.loop.w0_rad_s)
    try:
        est = estimate_lsq(tel, spec, analysis=False)
    except IdentifiabilityError as exc:
        info = ident.fisher_information(tel, spec, COMBO_KEYS) / np.outer(nat, nat)
        return PrefixFit(None, info, 1.0, {"re_estimated": False, "scale": 1.0,
                                           "note": f"the prefix cannot determine all five combinations ({exc}); its "
                                                   "information enters as it is, the noise as declared"}, study)
    res = est.get("residuals") or {}
    c = float(res.get("chi2_per_sample", math.nan))
    n = max(int(2 * est["n_samples_used"]), 1)
    rec: dict[str, Any] = {"declared_chi2_per_sample": c, "n_residuals": n, "alpha": NOISE_ALPHA}
    k = 1.0
    quiet = any("noise-free" in w for w in est.get("warnings", []))
    if math.isfinite(c) and not quiet:
        p = _chi2_p(c, n)
        rec["p_value"] = p
        if p < NOISE_ALPHA:
            k = math.sqrt(c)
            if not NOISE_SCALE_RANGE[0] <= k <= NOISE_SCALE_RANGE[1]:
                raise ResultError(f"the prefix's residuals are {k:.3g} times the declared noise: that is a model the "
                                  "data reject, not a noise level (check the study's noise, loop and gains against "
                                  "the spacecraft that flew)")
            study = study.with_noise_scaled(k)
            spec = design_spec(study)
            est = estimate_lsq(tel, spec, analysis=False)
            rec["refit_chi2_per_sample"] = float(est["residuals"]["chi2_per_sample"])
    rec.update({"re_estimated": k != 1.0, "scale": k})
    if not est.success:
        raise ResultError(f"the fit of the prefix failed: {est['message']}; nothing to re-plan from")
    keys = est["covariance"]["keys"]
    idx = [keys.index(kk) for kk in COMBO_KEYS]
    cov = np.asarray(est["covariance"]["matrix"])[np.ix_(idx, idx)]
    return PrefixFit(est, np.linalg.inv(cov), k, rec, study)


def _criterion(problem: DesignProblem, info: np.ndarray) -> dict[str, Any]:
    cov = np.linalg.inv(info)
    rms = np.sqrt(np.diag(problem.S @ cov @ problem.S.T))
    return {"criterion": problem.value(info), "predicted_rms_rad": dict(zip(AXES, map(float, rms)))}


def replan_problem(study: Study, design: Design, prefix: Prefix, fit: PrefixFit) -> DesignProblem:
    """The optimal-design problem of the rest of the flight (:class:`ReplanModel`)."""
    from calibopt.design.run import problem_from_study

    st = fit.study
    base = problem_from_study(st)
    remaining = base.t_max_s - prefix.window_elapsed_s
    exit_s = design.exit_slew_s
    if remaining < base.min_dwell_s:
        raise DesignError(f"the flight so far ({prefix.window_elapsed_s:g} s) leaves {remaining:g} s of design.t_max_s "
                          f"= {base.t_max_s:g} s, less than one stop of min_dwell_s = {base.min_dwell_s:g} s (plus the "
                          f"exit slew, {exit_s:g} s): nothing to re-plan")
    w = prefix.window_elapsed_s
    gaps = tuple((max(a - w, 0.0), b - w) for a, b in base.options.data_gaps_s if b > w)
    opts = replace(base.options, t_max_s=remaining, data_gaps_s=gaps, slew_robust=False, robust=None,
                   uncertain=Uncertainty(), robust_noise_scales=(), n_stops_min=1,
                   n_stops_max=max(2, base.options.n_stops_max - prefix.n_complete))
    pinned = tuple(design.gains) != tuple(base.operational_gains)
    opts = replace(opts, optimise_gains=OptimiseGains.YES if pinned else OptimiseGains.NO)
    model = ReplanModel(st, prefix, fit.information, exact_information(prefix.flown, st))
    return replace(base, options=opts, model=model, start_yaw_rad=prefix.yaw_rad, end_yaw_rad=design.end_yaw_rad,
                   gain_bounds=tuple((g, g) for g in design.gains) if pinned else base.gain_bounds)


def replan_design(study: Study, design: Design, tel: Telemetry, parallel: bool = True) -> dict[str, Any]:
    """Fit the prefix ``tel`` of ``design`` (flown as ``study`` flies it) and re-optimise the rest: the record of
    :func:`calibopt.replan` (private ``_`` keys hold the designs)."""
    from calibopt.design.optimise import optimise

    t0 = time.perf_counter()
    if tel.t_s.size < 2:
        raise TelemetryError("the telemetry of the flight so far has fewer than 2 samples: nothing to fit")
    prog = design_program(design, study)
    t_end = float(tel.t_s[-1] - prog.t0_s)
    _check_follows(tel, design, study)
    prefix = prefix_of(design, study, t_end)
    fit = fit_prefix(tel, study)
    t_fit = time.perf_counter() - t0
    problem = replan_problem(study, design, prefix, fit)
    plan_rest = rest_as_planned(design, prefix)
    as_planned = problem.exact(plan_rest)
    best, starts = optimise(problem, parallel=parallel, warm=(plan_rest,))
    replanned_info = problem.exact(best)
    plan_rec, new_rec = _criterion(problem, as_planned), _criterion(problem, replanned_info)
    kept = not new_rec["criterion"] < plan_rec["criterion"]
    rest = plan_rest if kept else best
    whole = joined(prefix, rest)
    out: dict[str, Any] = {
        "prefix": {**prefix.as_dict(), "n_samples": int(tel.t_s.size)},
        "fit": _fit_record(fit),
        "noise": fit.noise,
        "budget": {"t_max_s": problem.t_max_s + prefix.window_elapsed_s, "remaining_s": problem.t_max_s},
        "as_planned": plan_rec,
        "replanned": new_rec,
        "kept_plan": kept,
        "ratio_replanned_to_planned": {ax: new_rec["predicted_rms_rad"][ax] / plan_rec["predicted_rms_rad"][ax]
                                       for ax in AXES},
        "remaining": rest.as_dict(),
        "optimiser": {"starts": len(starts), "succeeded": sum(r.success for r in starts)},
        "fit_s": t_fit,
        "replan_s": time.perf_counter() - t0,
        "_rest": rest, "_whole": whole, "_study": fit.study, "_problem": problem,
    }
    return out


def _fit_record(fit: PrefixFit) -> dict[str, Any]:
    if fit.estimate is None:
        return {"status": "not identifiable", "note": fit.noise.get("note", "")}
    e = fit.estimate
    return {"status": e["status"], "corrections": e["corrections"],
            "sigma": {k: e["sigma"][k] for k in COMBO_KEYS}, "n_samples_used": e["n_samples_used"],
            "chi2_per_sample": e["residuals"]["chi2_per_sample"], "slews": e["slews"].get("used")}


def _check_follows(tel: Telemetry, design: Design, study: Study) -> None:
    """The telemetry's program yaw follows the design's program (else it is another flight's telemetry)."""
    prog = design_program(design, study)
    t = tel.t_s - prog.t0_s
    if t[0] < -1e-6 or t[-1] > prog.duration_s + 1e-6:
        raise TelemetryError(f"the telemetry spans {t[0]:g}..{t[-1]:g} s, outside the design's flight 0.."
                             f"{prog.duration_s:g} s (t = 0 at the first stop's start, as calibopt writes it)")
    want = np.interp(tel.t_s, prog.t0_s + prog.times_s(), prog.yaw_at_steps())
    off = np.abs(np.remainder(tel.psi_p_rad - want + math.pi, 2 * math.pi) - math.pi)
    if off.size and float(off.max()) > math.radians(0.5):
        i = int(np.argmax(off))
        raise TelemetryError(f"the telemetry's program yaw at t = {t[i]:g} s is {math.degrees(tel.psi_p_rad[i]):.3f} "
                             f"deg, the design's {math.degrees(want[i]):.3f} deg: it is not this design's flight "
                             "(give the design.json that was flown)")


def file_sha256(path) -> str:
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


__all__ = ["NOISE_ALPHA", "Prefix", "PrefixFit", "ReplanModel", "fit_prefix", "joined", "prefix_of", "replan_design",
           "replan_problem", "rest_as_planned"]


def design_of(study: Study, d) -> Design:
    """The :class:`Design` a design file ``d`` (:class:`calibopt.design.export.DesignFile`) flies in ``study`` (the
    study flying it, :func:`calibopt.design.export.with_design`)."""
    m = study.maneuver
    gains = d.gains.as_tuple() if d.gains is not None else study.loop.gains.as_tuple()
    return Design(tuple(m.stops_rad), tuple(m.dwells_s), gains, m.slew_rate_rad_s, "as planned",
                  m.operational_start_yaw_rad, m.operational_end_yaw_rad, m.slew_directions, m.exit_direction,
                  m.slew_acceleration_rad_s2)


def monte_carlo_both(result: dict[str, Any], plan: Design, n_draws: int, progress=None) -> tuple[dict, Any]:
    """The same draws flown with the design as planned and with the prefix + re-plan (the noise as re-estimated),
    each estimated by lsq: per-axis RMS with 95 % intervals (:func:`calibopt.design.campaign.summarise`)."""
    from calibopt.choices import Method
    from calibopt.design.campaign import Arm, run_campaign, summarise

    st = result["_study"]
    arms = [Arm("as planned lsq", plan, Method.LSQ), Arm("re-planned lsq", result["_whole"], Method.LSQ)]
    df = run_campaign(st, arms, n_draws, progress=progress)
    summ = summarise(df)
    out = {name: {"rms_rad": s.rms_rad, "rms_ci95_rad": s.rms_ci95_rad, "n_draws": s.n_draws,
                  "n_failed_fits": s.n_failed_fits} for name, s in summ.items()}
    return {"draws": n_draws, "seed": st.mc_seed, "arms": out}, df


def replan(study: Study, design_file, tel: Telemetry, telemetry_path: str | None = None, draws: int | None = None,
           parallel: bool = True, progress: bool = False) -> dict[str, Any]:
    """The re-plan of ``design_file`` (a checked :class:`~calibopt.design.export.DesignFile`) from the telemetry of
    its flight so far, with a Monte Carlo of both plans (``draws``; 0: none): the record ``calibopt replan`` writes
    as ``replan.json``, ``design`` the remaining design file (private ``_`` keys: the designs, the study, the
    draws)."""
    from calibopt._version import __version__
    from calibopt.design.export import maneuver_sha256, with_design
    from calibopt.progress import reporter, stage

    flown = with_design(study, design_file)
    plan = design_of(flown, design_file)
    if progress:
        stage(f"replan: fitting the {tel.t_s.size} samples of the flight so far, then re-optimising the rest")
    out = replan_design(flown, plan, tel, parallel=parallel)
    rest: Design = out["_rest"]
    problem: DesignProblem = out["_problem"]
    man = rest.as_dict()
    grid = flown.sample_grid
    tel_rec = {"file": telemetry_path, "sha256": None if telemetry_path is None else file_sha256(telemetry_path)}
    prefix_rec = {"telemetry": tel_rec, **out["prefix"], "fit": out["fit"], "noise": out["noise"]}
    out["design"] = {
        **man, "maneuver_sha256": maneuver_sha256(man), "dt_s": grid.dt_s, "ehs_sample_period_s": grid.sample_period_s,
        "criterion": {"name": problem.criterion.value, "value": out["replanned" if not out["kept_plan"] else
                                                                    "as_planned"]["criterion"],
                      "whole_flight": True, "as_planned_value": out["as_planned"]["criterion"]},
        "predicted_rms_rad": out["replanned" if not out["kept_plan"] else "as_planned"]["predicted_rms_rad"],
        "gains_matter": problem.gains_matter, "variants": {}, "seed": int(study.seed),
        "calibopt_version": __version__,
        "replanned_from": {"file": design_file.path, "sha256": design_file.sha256,
                           "maneuver_sha256": maneuver_sha256(plan.as_dict())},
        "prefix": prefix_rec}
    out["replanned_from"] = out["design"]["replanned_from"]
    out["prefix"] = prefix_rec
    n = study.monte_carlo.draws if draws is None else int(draws)
    if progress and n >= 2:
        stage(f"replan: re-planned in {out['replan_s']:.1f} s; {n} Monte Carlo draws of both plans")
    out["monte_carlo"], out["_mc"] = (monte_carlo_both(out, plan, n, reporter("replan: Monte Carlo") if progress
                                                       else None) if n >= 2 else (None, None))
    out["calibopt_version"] = __version__
    return out
