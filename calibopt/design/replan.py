"""Re-planned in flight: the rest of a flown design re-optimised from the telemetry of its first part.

The telemetry of the first part of a design as flown (any number of complete or partial stops) is fitted by lsq
(the estimator the design plans for, :func:`calibopt.design.maneuvers.design_spec`). Where the whitened residuals
contradict the declared noise (their chi2 is outside its two-sided :data:`NOISE_ALPHA` range) every noise sigma is
re-scaled by ``k = sqrt(chi2 per sample)`` (the one scaling of the noise model,
:meth:`calibopt.sim.noise.NoiseModel.scaled`) and the prefix fitted again. The remaining stops are then optimised
within what is left of the time budget:

- the stop the spacecraft is at (or slewing to) at the data's end is the rest's first stop: its yaw fixed, its dwell at
  least what has been flown of it and ``design.min_dwell_s`` (commands are not changed mid-slew, and no stop of the
  flight is cut below the shortest dwell the design allows); the rest's window starts with the slew into it, from the
  last completed stop, and the budget left is ``design.t_max_s`` less the flight before that slew;
- the prefix's information is the prior of the rest: the fit's information ``I_fit`` (the inverse of its covariance
  of the five combinations, every nuisance marginalised);
- every candidate is scored on the whole flight, ``I_fit + I(completed + rest) - I(data)``: the rest's increment given
  the samples the fit had (``I(data)``, :func:`data_information`), by the estimator's own Kalman filter on the flown
  sample grid (:func:`calibopt.design.maneuvers.exact_information`), the loop state and the Earth-sensor Gauss-Markov
  error carried across the re-plan;
- the design model the optimiser differentiates is the whole flight too: the rest continuing the design filter's state
  after the completed stops (:func:`calibopt.design.information.state_after`, ``information_graph(start=...)``), plus
  ``I_fit - I(data)`` (what the fit knows beyond the planned samples: less after an unplanned blind window). The
  multistart also mirrors its equally spaced starts (decreasing yaws), so a rest may go back to an attitude passed;
- the linearised loop (eq. 12 with the slew coupling) is linear in the combinations, so the information does not
  depend on where it is linearised: the current estimate is recorded with the plan, and with
  ``estimation.fit_stabilisation`` the rest is planned for the attitude loop as fitted.

The calibration gains stay those of the flight (:data:`Design.gains`). With ``design.slew_robust`` the whole flight's
stops alone (the estimator's fallback when the telemetry rejects the slew model) stay no worse than the larger of the
four-position maneuver's (the bound the plan was designed to) and the plan's own.

"Continue as planned" is the original design scored the same way; the re-plan is kept only where it is better.
"""

from __future__ import annotations

import functools
import hashlib
import math
import time
from dataclasses import dataclass, replace
from typing import Any

import casadi as ca
import numpy as np

from calibopt._version import __version__
from calibopt.choices import Method, OptimiseGains, SlewDirection
from calibopt.design.campaign import Arm, run_campaign, summarise
from calibopt.design.export import maneuver_sha256, with_design
from calibopt.design.information import information_function, state_after
from calibopt.design.maneuvers import (
    Design,
    design_program,
    exact_information,
    exact_stops_excess,
    exact_stops_information,
    grid_information,
    transition_s,
)
from calibopt.design.optimise import optimise, stops_reference
from calibopt.design.prefix_fit import PrefixFit, fit_prefix
from calibopt.design.problem import DesignProblem, GyrocompassModel
from calibopt.design.run import problem_from_study
from calibopt.design.scenarios import NOMINAL, Scenario
from calibopt.errors import DesignError, TelemetryError
from calibopt.model.names import AXES, COMBO_KEYS
from calibopt.progress import reporter, stage
from calibopt.sections import Study, Uncertainty
from calibopt.sim.program import slew_delta
from calibopt.telemetry import Telemetry


@dataclass(frozen=True)
class Prefix:
    """A design's flight up to the re-plan, on the record's clock (``t = 0`` at the first stop's start, as the
    telemetry and the command table count): the stops completed, and the stop the spacecraft is at (or slewing to)
    at the data's end, which is the re-planned rest's first stop, its yaw fixed and its dwell at least what has been
    flown of it (and ``design.min_dwell_s``)."""

    plan: Design
    #: the last sample's time [s]
    t_data_end_s: float
    #: the stop reached at the data's end (index into the plan's stops): the rest's first stop
    current: int
    #: its start [s]
    t_current_start_s: float
    #: the shortest dwell [s] left to the rest's first stop: what has been flown of it, on the sample grid, and at
    #: least ``design.min_dwell_s``
    first_dwell_min_s: float
    #: the rest's window start [s, from the plan's window start: the entry slew's first command]: the end of the last
    #: stop completed (the start of the slew into the current stop), 0 when none is
    window_start_s: float

    @property
    def n_complete(self) -> int:
        return self.current

    @property
    def yaw_rad(self) -> float:
        """The attitude of the current stop [rad]."""
        return float(self.plan.yaw_rad[self.current])

    @property
    def start_yaw_rad(self) -> float | None:
        """The rest's entry attitude: the last completed stop's yaw, else the plan's entry attitude."""
        return self.plan.start_yaw_rad if self.current == 0 else float(self.plan.yaw_rad[self.current - 1])

    def completed(self) -> Design | None:
        """The stops completed, as a design (None when there are none)."""
        j = self.current
        if j == 0:
            return None
        p = self.plan
        return replace(p, yaw_rad=p.yaw_rad[:j], dwell_s=p.dwell_s[:j],
                       directions=None if p.directions is None else p.directions[:j], end_yaw_rad=None,
                       label="completed")

    def as_dict(self) -> dict[str, Any]:
        j, p = self.current, self.plan
        flown = [{"yaw_deg": math.degrees(y), "dwell_s": d} for y, d in zip(p.yaw_rad[:j], p.dwell_s[:j])]
        held = max(0.0, self.t_data_end_s - self.t_current_start_s)
        flown.append({"yaw_deg": math.degrees(p.yaw_rad[j]), "dwell_s": held})
        return {"t_data_end_s": self.t_data_end_s, "t_replan_s": self.t_data_end_s,
                "window_elapsed_s": self.window_start_s, "yaw_at_replan_deg": math.degrees(self.yaw_rad),
                "stops_complete": j, "current_stop_start_s": self.t_current_start_s,
                "current_stop_min_dwell_s": self.first_dwell_min_s, "stops_flown": flown}


def prefix_of(design: Design, study: Study, t_data_end_s: float) -> Prefix:
    """The flight of ``design`` (as ``study`` flies it) whose data end at ``t_data_end_s`` [s, record clock]."""
    ts = study.sample_grid.sample_period_s
    prog = design_program(design, study)
    segs = prog.stop_segments()
    for k, seg in enumerate(segs):
        if t_data_end_s > seg.t_end_s - ts + 1e-9:
            continue  # this stop is (all but) over at the data's end: flown as planned
        j = seg.stop_index
        held = math.ceil(max(0.0, t_data_end_s - seg.t_start_s) / ts - 1e-9) * ts
        start = 0.0 if k == 0 else design.entry_slew_s + segs[k - 1].t_end_s
        return Prefix(design, float(t_data_end_s), j, float(seg.t_start_s),
                      max(held, math.ceil(float(study.design.min_dwell_s) / ts - 1e-9) * ts), float(start))
    raise DesignError(f"the telemetry ends at {t_data_end_s:g} s, at the end of the design's last stop or after it: "
                      "nothing is left to re-plan (estimate the whole flight with calibopt estimate)")


def data_information(prefix: Prefix, study: Study) -> np.ndarray:
    """The exact information of the samples the fit had (to the data's end; physical units)."""
    return grid_information(prefix.plan, study, until_s=prefix.t_data_end_s)


def completed_information(prefix: Prefix, study: Study, stops_only: bool = False) -> np.ndarray:
    """The exact information of the samples before the current stop (all of them, or the stops alone)."""
    if prefix.current == 0:
        return np.zeros((len(COMBO_KEYS), len(COMBO_KEYS)))
    if stops_only:
        return exact_stops_information(prefix.completed(), study)
    return grid_information(prefix.plan, study, until_s=prefix.t_current_start_s - 1e-6)


def joined(prefix: Prefix, rest: Design) -> Design:
    """The whole flight: the stops completed, then ``rest`` (its first stop the current one, entered by the plan's
    slew into it)."""
    done = prefix.completed()
    if done is None:
        return replace(rest, start_yaw_rad=prefix.plan.start_yaw_rad, label=f"{rest.label or 'rest'} (whole flight)")
    dirs = [done.direction_into(i) for i in range(len(done.yaw_rad))]
    dirs += [rest.direction_into(i) for i in range(len(rest.yaw_rad))]
    shortest = all(x is SlewDirection.SHORTEST for x in dirs)
    return replace(rest, yaw_rad=done.yaw_rad + rest.yaw_rad, dwell_s=done.dwell_s + rest.dwell_s,
                   start_yaw_rad=prefix.plan.start_yaw_rad, directions=None if shortest else tuple(dirs),
                   label=f"completed + {rest.label or 'rest'}")


def rest_as_planned(design: Design, prefix: Prefix) -> Design:
    """The plan from the current stop on, entered from the last completed stop."""
    j = prefix.current
    return replace(design, yaw_rad=design.yaw_rad[j:], dwell_s=design.dwell_s[j:],
                   directions=None if design.directions is None else design.directions[j:],
                   start_yaw_rad=prefix.start_yaw_rad, label="as planned")


def _with_prior(fn: ca.Function, prior: np.ndarray) -> ca.Function:
    """``fn`` (a design model's information function) with the constant ``prior`` added to its information."""
    ins = [ca.MX.sym(fn.name_in(i), fn.sparsity_in(i)) for i in range(fn.n_in())]
    return ca.Function(f"{fn.name()}_prior", ins, [fn(*ins) + ca.DM(prior)], fn.name_in(), fn.name_out())


@dataclass(frozen=True)
class ReplanModel:
    """The information model of the rest of a flight (:class:`calibopt.design.problem.InformationModel`): the design
    model of the whole flight plus ``I_fit - I(data)`` for the optimiser; the whole flight's exact information
    ``I_fit + I(completed + rest) - I(data)`` for the scores (module docstring). ``study``: the flown study, its noise
    as re-estimated and its ``design`` section the original's (data gaps from the original window's start)."""

    study: Study
    prefix: Prefix
    #: the fit's information of the five combinations [physical units, rad and rad/s]
    prior: np.ndarray
    #: the exact information (nominal model, the planned sample grid) of the samples the fit had (to the data's end)
    data_info: np.ndarray
    #: ... and of the samples before the current stop (what the design model of the rest does not cover)
    completed_info: np.ndarray
    #: the completed stops' stops-only information (``slews: reset``), for ``design.slew_robust``'s design model
    completed_stops_info: np.ndarray
    #: the design model's filter state after the completed stops (:func:`calibopt.design.information.state_after`,
    #: the scale factors' columns where the problem carries them): the rest continues it, so the loop state and the
    #: Gauss-Markov error are carried across as in the exact scores; None: no stop completed
    start_state: tuple[float, ...] | None = None

    def _rest(self) -> GyrocompassModel:
        return GyrocompassModel(self.study)

    def info_fn(self, problem: DesignProblem, n: int, gains_free: bool, scenario: Scenario = NOMINAL) -> ca.Function:
        if self.start_state is not None and scenario == NOMINAL:
            # the whole flight in the design model (the rest continuing the completed stops' filter state), plus what
            # the fit knows beyond the planned samples (an unplanned blind window: less)
            return _with_prior(_continued_function(n, problem, gains_free, self.start_state,
                                                   float(self.prefix.start_yaw_rad), self.prefix.yaw_rad),
                               self.prior - self.data_info)
        # no stop completed (or another model): the rest from the current stop's start (its flown part included),
        # plus what the fit knows of the samples before it (every information of a noise-only scenario scales as
        # 1 / k^2)
        return _with_prior(self._rest().info_fn(problem, n, gains_free, scenario),
                           (self.prior - self.data_info + self.completed_info) / scenario.noise_scale**2)

    def exact(self, problem: DesignProblem, design: Design, scenario: Scenario = NOMINAL) -> np.ndarray:
        st = scenario.applied(self.study)
        before = self.data_info if scenario == NOMINAL else data_information(self.prefix, st)
        return self.prior / scenario.noise_scale**2 + exact_information(joined(self.prefix, design), st) - before

    def finalised(self, problem: DesignProblem, design: Design) -> Design:
        return self._rest().finalised(problem, design)

    def duration_s(self, problem: DesignProblem, design: Design) -> float:
        return self._rest().duration_s(problem, design)

    def stops_fn(self, problem: DesignProblem, n: int) -> ca.Function:
        # the whole flight's stops alone: the completed stops' plus the rest's (the current stop among them)
        return _with_prior(self._rest().stops_fn(problem, n), self.completed_stops_info)

    def stops_excess(self, problem: DesignProblem, design: Design) -> np.ndarray:
        return exact_stops_excess(joined(self.prefix, design), self.study, problem.S)

    def four_position(self, problem: DesignProblem) -> Design:
        return self._rest().four_position(problem)


def _criterion(problem: DesignProblem, info: np.ndarray) -> dict[str, Any]:
    cov = np.linalg.inv(info)
    rms = np.sqrt(np.diag(problem.S @ cov @ problem.S.T))
    return {"criterion": problem.value(info), "predicted_rms_rad": dict(zip(AXES, map(float, rms)))}


@functools.lru_cache(maxsize=32)
def _continued_cached(n: int, rate: float, w0: float, gains: tuple[float, float, float], noise, gains_free: bool,
                      n_rk: int, sf: float, gaps, accel, signs, start, before: float, first: float) -> ca.Function:
    # the rest continuing the flight so far (information_graph's start): the whole flight's marginal information
    return information_function(n, rate, w0, gains, noise, gains_free=gains_free, n_rk_stop=n_rk,
                                scale_factor_prior=sf, gaps=gaps, slew_acceleration_rad_s2=accel, slew_signs=signs,
                                start=(start, before, first))


def _continued_function(n: int, problem: DesignProblem, gains_free: bool, start, before: float,
                        first: float) -> ca.Function:
    return _continued_cached(n, problem.slew_rate_rad_s, problem.w0_rad_s, tuple(problem.operational_gains),
                             problem.noise, gains_free, problem.n_rk(n), problem.scale_factor_prior,
                             problem.data_gaps_s, problem.slew_acceleration_rad_s2, problem.slew_signs(n), start,
                             before, first)


def replan_problem(study: Study, design: Design, prefix: Prefix, fit: PrefixFit) -> tuple[DesignProblem, DesignProblem]:
    """The optimal-design problem of the rest of the flight (:class:`ReplanModel`), and the design problem of the
    whole budget it comes from."""
    st = fit.study
    base = problem_from_study(st)
    w = prefix.window_start_s
    remaining = base.t_max_s - w
    need = prefix.first_dwell_min_s + transition_s(prefix.start_yaw_rad, prefix.yaw_rad, base.slew_rate_rad_s,
                                                   design.direction_into(prefix.current),
                                                   base.slew_acceleration_rad_s2)
    if remaining < need:
        raise DesignError(f"the flight so far leaves {remaining:g} s of design.t_max_s = {base.t_max_s:g} s, less than "
                          f"the current stop needs ({need:g} s): nothing to re-plan")
    gaps = tuple((max(a - w, 0.0), b - w) for a, b in base.options.data_gaps_s if b > w)
    opts = replace(base.options, t_max_s=remaining, data_gaps_s=gaps, robust=None,
                   uncertain=Uncertainty(), robust_noise_scales=(), n_stops_min=1,
                   n_stops_max=max(2, base.options.n_stops_max - prefix.n_complete))
    pinned = tuple(design.gains) != tuple(base.operational_gains)
    opts = replace(opts, optimise_gains=OptimiseGains.YES if pinned else OptimiseGains.NO)
    done = prefix.completed()
    start = None
    if done is not None:
        # the completed stops unwrapped along the slews as flown (each its own way round)
        yaws = [float(done.yaw_rad[0])]
        for i in range(1, len(done.yaw_rad)):
            yaws.append(yaws[-1] + slew_delta(done.yaw_rad[i], done.yaw_rad[i - 1], done.direction_into(i)))
        signs = [1.0 if b >= a else -1.0 for a, b in zip(yaws, yaws[1:])]
        start = state_after(yaws, done.dwell_s, base.slew_rate_rad_s, base.w0_rad_s, tuple(base.operational_gains),
                            base.noise, base.scale_factor_prior > 0, done.entry_slew_s, base.data_gaps_s,
                            base.slew_acceleration_rad_s2, signs)
    model = ReplanModel(st, prefix, fit.information, data_information(prefix, st), completed_information(prefix, st),
                        completed_information(prefix, st, stops_only=True), start)
    # design.slew_robust: the whole flight's stops alone no worse than the four-position maneuver of the whole budget
    # (the bound the plan was designed to: a slew-robust plan stays slew-robust); the rest as planned is the fallback
    # where no start meets it
    out = replace(base, options=opts, model=model, start_yaw_rad=prefix.start_yaw_rad,
                  end_yaw_rad=design.end_yaw_rad,
                  gain_bounds=tuple((g, g) for g in design.gains) if pinned else base.gain_bounds,
                  reference=rest_as_planned(design, prefix), first_stop=(prefix.yaw_rad, prefix.first_dwell_min_s),
                  both_ways=True)
    if base.options.slew_robust:
        # where the flight so far has lost what made the plan slew-robust (an unplanned blind window), the plan's own
        # stops-only error is the bound: a re-plan never makes the fallback worse than continuing would
        out = replace(out, stops_bound=np.maximum(base.stops_reference, out.stops_excess_model(out.reference)))
    return out, base


def replan_design(study: Study, design: Design, tel: Telemetry, parallel: bool = True) -> dict[str, Any]:
    """Fit the prefix ``tel`` of ``design`` (flown as ``study`` flies it) and re-optimise the rest: the record of
    :func:`calibopt.replan` (private ``_`` keys hold the designs)."""
    t0 = time.perf_counter()
    if tel.t_s.size < 2:
        raise TelemetryError("the telemetry of the flight so far has fewer than 2 samples: nothing to fit")
    prog = design_program(design, study)
    t_end = float(tel.t_s[-1] - prog.t0_s)
    _check_follows(tel, design, study)
    prefix = prefix_of(design, study, t_end)
    fit = fit_prefix(tel, study)
    t_fit = time.perf_counter() - t0
    problem, whole_problem = replan_problem(study, design, prefix, fit)
    plan_rest = problem.reference
    as_planned = problem.exact(plan_rest)
    ref = (np.maximum(stops_reference(whole_problem), problem.stops_excess(plan_rest)) if problem.slew_robust
           else None)
    try:
        best, starts = optimise(problem, parallel=parallel, warm=(plan_rest,), reference=ref)
    except DesignError:  # no start feasible (the rest as planned among them): the plan stands
        best, starts = plan_rest, []
    replanned_info = problem.exact(best)
    plan_rec, new_rec = _criterion(problem, as_planned), _criterion(problem, replanned_info)
    kept = not new_rec["criterion"] < plan_rec["criterion"]
    rest = plan_rest if kept else best
    whole = joined(prefix, rest)
    out: dict[str, Any] = {
        "prefix": {**prefix.as_dict(), "n_samples": int(tel.t_s.size)},
        "fit": _fit_record(fit),
        "noise": fit.noise,
        "budget": {"t_max_s": problem.t_max_s + prefix.window_start_s, "remaining_s": problem.t_max_s},
        "as_planned": plan_rec,
        "replanned": new_rec,
        "kept_plan": kept,
        "ratio_replanned_to_planned": {ax: new_rec["predicted_rms_rad"][ax] / plan_rec["predicted_rms_rad"][ax]
                                       for ax in AXES},
        "remaining": rest.as_dict(),
        "rest_as_planned": plan_rest.as_dict(),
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
    out = {"status": e["status"], "corrections": e["corrections"],
           "sigma": {k: e["sigma"][k] for k in COMBO_KEYS}, "n_samples_used": e["n_samples_used"],
           "chi2_per_sample": e["residuals"]["chi2_per_sample"], "slews": e["slews"].get("used")}
    loop = (e.get("nuisance") or {}).get("stabilisation")
    if loop is not None:
        out["stabilisation"] = {k: loop[k] for k in ("natural_frequency_rad_s", "natural_frequency_sigma_rad_s",
                                                    "damping", "damping_sigma")}
    return out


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


__all__ = ["Prefix", "ReplanModel", "joined", "prefix_of", "replan_design", "replan_problem", "rest_as_planned"]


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
