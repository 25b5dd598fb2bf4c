"""A design as a maneuver and as flown: the :class:`Design` value (stops, dwells, gains, slew rate, the entry and
exit attitudes), the program that flies it as commanded, the time it takes from the window's start, fitting it into
the budget on the sample grid, the symmetric and four-position references, and its exact information (the
estimator's own Kalman filter on the flown grid). The problem a function takes is a :class:`Budget` (a
:class:`calibopt.design.problem.DesignProblem`, which builds on this module)."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Protocol

import numpy as np

from calibopt.calibration import grid_telemetry
from calibopt.choices import SlewDirection
from calibopt.errors import DesignError
from calibopt.estimation import identifiability as ident
from calibopt.estimation.problem import natural_scale
from calibopt.model.names import COMBO_KEYS, SCALE_FACTOR_KEYS
from calibopt.sections import Maneuver, Study
from calibopt.sim.program import flown_program, slew_delta, slew_duration_s


@dataclass(frozen=True)
class Design:
    """A maneuver: stop yaws [rad], dwells [s], calibration gains [1/s], slew rate [rad/s]."""

    yaw_rad: tuple[float, ...]
    dwell_s: tuple[float, ...]
    gains: tuple[float, float, float]
    slew_rate_rad_s: float
    label: str = ""
    #: the attitude [rad] the spacecraft comes from (the entry slew to the first stop) and returns to (the exit
    #: slew from the last stop): the operational yaw 0 by default; None = no such slew
    start_yaw_rad: float | None = None
    end_yaw_rad: float | None = None
    #: the way each slew turns, one per stop (the slew into it; stop 0: the entry slew), None = the short way
    #: each (``design.keep_out_slews`` sets them); ``exit_direction``: the exit slew's
    directions: tuple[SlewDirection, ...] | None = None
    exit_direction: SlewDirection = SlewDirection.SHORTEST
    #: the slews' acceleration limit [rad/s^2] (``maneuver.slew_acceleration_<unit>``); None: none
    slew_acceleration_rad_s2: float | None = None

    def direction_into(self, i: int) -> SlewDirection:
        return SlewDirection.SHORTEST if self.directions is None else self.directions[i]

    @property
    def slew_s(self) -> float:
        """Slew time: every slew at the rate limit, the way it turns (as the yaw program flies it)."""
        if self.slew_acceleration_rad_s2:
            return float(sum(slew_duration_s(slew_delta(b, a, self.direction_into(i + 1)), self.slew_rate_rad_s,
                                             self.slew_acceleration_rad_s2)
                             for i, (a, b) in enumerate(zip(self.yaw_rad, self.yaw_rad[1:]))))
        return float(sum(abs(slew_delta(b, a, self.direction_into(i + 1)))
                         for i, (a, b) in enumerate(zip(self.yaw_rad, self.yaw_rad[1:]))) / self.slew_rate_rad_s)

    @property
    def entry_slew_s(self) -> float:
        """The slew from ``start_yaw_rad`` to the first stop [s] (at the rate limit, the way it turns)."""
        return transition_s(self.start_yaw_rad, self.yaw_rad[0], self.slew_rate_rad_s, self.direction_into(0),
                            self.slew_acceleration_rad_s2)

    @property
    def exit_slew_s(self) -> float:
        """The slew from the last stop back to ``end_yaw_rad`` [s]."""
        return transition_s(self.yaw_rad[-1], self.end_yaw_rad, self.slew_rate_rad_s, self.exit_direction,
                            self.slew_acceleration_rad_s2)

    def maneuver(self) -> Maneuver:
        """The design as a study's maneuver (stops, dwells, slew rate, the slews' directions)."""
        return Maneuver(tuple(self.yaw_rad), tuple(self.dwell_s), self.slew_rate_rad_s,
                        start_yaw_rad=self.start_yaw_rad, end_yaw_rad=self.end_yaw_rad,
                        slew_directions=self.directions, exit_direction=self.exit_direction,
                        slew_acceleration_rad_s2=self.slew_acceleration_rad_s2)

    @property
    def total_time_s(self) -> float:
        """The whole window: entry slew, stops and slews between them, exit slew [s]."""
        return float(sum(self.dwell_s)) + self.slew_s + self.entry_slew_s + self.exit_slew_s

    def as_dict(self) -> dict[str, Any]:
        stops = [{"yaw_deg": math.degrees(y), "dwell_s": d} for y, d in zip(self.yaw_rad, self.dwell_s)]
        for i, s in enumerate(stops):  # a slew the short way says nothing (the design files of before read alike)
            if self.direction_into(i) is not SlewDirection.SHORTEST:
                s["direction"] = self.direction_into(i).value
        out = {"stops": stops, "gains": dict(zip(("k1", "k2", "k3"), self.gains)),
               "slew_rate_deg_s": math.degrees(self.slew_rate_rad_s), "total_time_s": self.total_time_s}
        for key, v in (("start_yaw_deg", self.start_yaw_rad), ("end_yaw_deg", self.end_yaw_rad)):
            if v is not None:
                out[key] = math.degrees(v)
        if self.exit_direction is not SlewDirection.SHORTEST:
            out["exit_direction"] = self.exit_direction.value
        if self.slew_acceleration_rad_s2:
            out["slew_acceleration_deg_s2"] = math.degrees(self.slew_acceleration_rad_s2)
        return out


class Budget(Protocol):
    """What the maneuver helpers read of a design problem (:class:`calibopt.design.problem.DesignProblem`, which
    builds on this module): the time budget, the shortest dwell, the operational gains, and its designs."""

    @property
    def t_max_s(self) -> float: ...

    @property
    def min_dwell_s(self) -> float: ...

    @property
    def operational_gains(self) -> tuple[float, float, float]: ...

    def design(self, yaw_rad, dwell_s, gains, label: str = "") -> Design: ...


def allowed_intervals(keep_out: tuple[tuple[float, float], ...], lo: float = -math.pi,
                      hi: float = 3 * math.pi) -> list[tuple[float, float]]:
    """The yaw intervals [rad] of ``[lo, hi]`` outside every keep-out range ``(from, width)`` (repeated every turn),
    sorted; the whole ``[lo, hi]`` without keep-outs."""
    if not keep_out:
        return [(lo, hi)]
    k0, k1 = math.floor((lo - 2 * math.pi) / (2 * math.pi)), math.ceil(hi / (2 * math.pi)) + 1
    bad = sorted((a + 2 * math.pi * k, a + w + 2 * math.pi * k) for a, w in keep_out for k in range(k0, k1 + 1))
    out, cur = [], lo
    for a, b in bad:
        if b <= cur:
            continue
        if a > cur:
            out.append((cur, min(a, hi)))
        cur = max(cur, b)
        if cur >= hi:
            break
    if cur < hi:
        out.append((cur, hi))
    return [(a, b) for a, b in out if b > a]


def in_keep_out(yaw_rad: float, keep_out: tuple[tuple[float, float], ...], tol_rad: float = 1e-9) -> bool:
    """True when ``yaw_rad`` lies strictly inside a keep-out range (its edges, to ``tol_rad``, are allowed)."""
    return any(tol_rad < (yaw_rad - a) % (2 * math.pi) < w - tol_rad for a, w in keep_out)


def crosses_keep_out(from_rad: float, delta_rad: float, keep_out: tuple[tuple[float, float], ...],
                     tol_rad: float = 1e-9) -> bool:
    """Whether the slew from ``from_rad`` turning ``delta_rad`` passes through the inside of a keep-out range
    (``(from, width)``, repeated every turn); touching an edge does not count."""
    lo, hi = (from_rad, from_rad + delta_rad) if delta_rad >= 0 else (from_rad + delta_rad, from_rad)
    if hi - lo <= 2 * tol_rad:
        return False
    for a, w in keep_out:
        for k in range(math.floor((lo - a - w) / (2 * math.pi)), math.ceil((hi - a) / (2 * math.pi)) + 1):
            ka = a + 2 * math.pi * k
            if ka < hi - tol_rad and ka + w > lo + tol_rad:
                return True
    return False


def route(from_rad: float | None, to_rad: float | None,
          keep_out: tuple[tuple[float, float], ...]) -> SlewDirection | None:
    """The way a slew from ``from_rad`` to ``to_rad`` turns to keep out of the ranges (``design.keep_out_slews``):
    the short way when it can, else the other way round; None when both ways pass through one."""
    if from_rad is None or to_rad is None:
        return SlewDirection.SHORTEST
    short = slew_delta(to_rad, from_rad)
    if not crosses_keep_out(from_rad, short, keep_out):
        return SlewDirection.SHORTEST
    other = SlewDirection.NEGATIVE if short > 0 else SlewDirection.POSITIVE
    return None if crosses_keep_out(from_rad, slew_delta(to_rad, from_rad, other), keep_out) else other


def routed(design: Design, keep_out: tuple[tuple[float, float], ...]) -> Design:
    """``design`` with every slew (entry and exit too) turned the way that keeps out of the ranges (:func:`route`);
    a slew that cannot is left the short way (:func:`slews_in_keep_out` names it)."""
    ends = [design.start_yaw_rad, *design.yaw_rad]
    dirs = tuple(route(a, b, keep_out) or SlewDirection.SHORTEST for a, b in zip(ends, design.yaw_rad))
    ex = route(design.yaw_rad[-1], design.end_yaw_rad, keep_out) or SlewDirection.SHORTEST
    return replace(design, directions=dirs if any(d is not SlewDirection.SHORTEST for d in dirs) else None,
                   exit_direction=ex)


def slews_in_keep_out(design: Design, keep_out: tuple[tuple[float, float], ...]) -> list[str]:
    """The slews of ``design`` as it turns them (entry, between stops, exit) that pass through a keep-out range,
    one text each; empty when none does."""
    out = []
    legs = [("entry slew", design.start_yaw_rad, design.yaw_rad[0], design.direction_into(0))]
    legs += [(f"slew {i} to {i + 1}", a, b, design.direction_into(i))
             for i, (a, b) in enumerate(zip(design.yaw_rad, design.yaw_rad[1:]), start=1)]
    legs.append(("exit slew", design.yaw_rad[-1], design.end_yaw_rad, design.exit_direction))
    for name, a, b, d in legs:
        if a is not None and b is not None and crosses_keep_out(a, slew_delta(b, a, d), keep_out):
            out.append(f"{name} ({math.degrees(a) % 360:.1f} to {math.degrees(b) % 360:.1f} deg, {d.value})")
    return out


def stops_in_keep_out(yaw_rad, keep_out: tuple[tuple[float, float], ...]) -> list[float]:
    """The stop yaws [rad] of ``yaw_rad`` that lie inside a keep-out range (:func:`in_keep_out`); empty when the
    maneuver may be flown."""
    return [float(y) for y in yaw_rad if in_keep_out(y, keep_out)]


def transition_s(from_rad: float | None, to_rad: float | None, rate_rad_s: float,
                 direction: SlewDirection = SlewDirection.SHORTEST, accel_rad_s2: float | None = None) -> float:
    """Duration [s] of a slew at the rate limit (and acceleration limit, when given: :func:`slew_duration_s`)
    turning ``direction`` (the short way round by default); 0 when either end is None."""
    if from_rad is None or to_rad is None:
        return 0.0
    return slew_duration_s(slew_delta(to_rad, from_rad, direction), rate_rad_s, accel_rad_s2)


def _axis_excess(info: np.ndarray, S: np.ndarray) -> np.ndarray:
    """``diag(S info^-1 S^T)``; infinite where the information is singular."""
    try:
        cov = np.linalg.inv(info)
    except np.linalg.LinAlgError:
        return np.full(S.shape[0], math.inf)
    v = np.diag(S @ cov @ S.T)
    return np.where(np.isfinite(v) & (v > 0), v, math.inf)


def grid_information(design: Design, study: Study, keys: tuple[str, ...] = COMBO_KEYS, spec=None,
                     stops_only: bool = False, until_s: float | None = None) -> np.ndarray:
    """The estimator's own information (its Kalman filter on the flown sample grid, the initial state marginalised;
    physical units) of ``keys`` for ``design``: with the design's estimator (``spec``, default :func:`design_spec`),
    of the stops alone (``stops_only``: ``slews: reset``), of the samples up to ``until_s`` [s, record clock] only."""
    spec = design_spec(study).with_gains(design.gains) if spec is None else spec
    tel = design_grid_telemetry(design, study)
    if until_s is not None:
        tel = tel.keep(tel.t_s - design_program(design, study).t0_s <= until_s + 1e-9)
    nat = natural_scale(keys, spec.loop.w0_rad_s)
    return ident.fisher_information(tel, spec, keys, stops_only=stops_only) / np.outer(nat, nat)


def exact_stops_information(design: Design, study: Study) -> np.ndarray:
    """The information of lsq on the stops alone (``slews: reset``; the estimator's filter on the flown grid)."""
    return grid_information(design, study, stops_only=True)


def exact_stops_excess(design: Design, study: Study, S: np.ndarray) -> np.ndarray:
    """Per-axis expected squared error [rad^2] of lsq on the stops alone (``slews: reset``), exact information."""
    return _axis_excess(exact_stops_information(design, study), S)


def design_program(design: Design, study: Study):
    """The yaw program that flies ``design`` as commanded (:func:`calibopt.sim.program.flown_program`: slews of
    ``|delta| / rate``, boundaries between samples) from the orbit's t = 0."""

    return flown_program(design.maneuver().stops(), design.slew_rate_rad_s, study.simulation.dt_s,
                         study.sample_grid.steps_per_sample, study.loop.orbit_rates,
                         slew_acceleration_rad_s2=design.slew_acceleration_rad_s2)


def window_s(design: Design, study: Study) -> float:
    """The time the design takes from the window's start [s]: the entry slew, the calibration flight as flown (it
    ends on a sample) and the exit slew (the budget ``design.t_max_s`` holds them all)."""
    return design_program(design, study).duration_s + design.entry_slew_s + design.exit_slew_s


def finalise(design: Design, problem: Budget, study: Study) -> Design:
    """Merge coincident stops and round dwells down to whole EHS samples, so that the program as flown
    (slews of ``|delta| / rate``, the program ending on a sample) fits ``T_max`` and every dwell is at least
    ``min_dwell``."""
    ts = study.sample_grid.sample_period_s
    yaws, dwells, dirs = [design.yaw_rad[0]], [design.dwell_s[0]], [design.direction_into(0)]
    for i, (y, d) in enumerate(zip(design.yaw_rad[1:], design.dwell_s[1:]), start=1):
        if abs(math.remainder(y - yaws[-1], 2 * math.pi)) < math.radians(0.05):
            dwells[-1] += d  # one attitude: no slew between them, the merged stop keeps the first's way in
        else:
            yaws.append(y)
            dwells.append(d)
            dirs.append(design.direction_into(i))
    min_d = math.ceil(problem.min_dwell_s / ts - 1e-9) * ts
    dwells = [max(min_d, math.floor(d / ts + 1e-9) * ts) for d in dwells]
    out = replace(design, yaw_rad=tuple(yaws), dwell_s=tuple(dwells),
                  directions=None if design.directions is None else tuple(dirs))
    for _ in range(100):
        excess = window_s(out, study) - problem.t_max_s
        if excess <= 1e-9:
            return out
        d = list(out.dwell_s)
        i = int(np.argmax(d))
        d[i] -= math.ceil(excess / ts - 1e-9) * ts
        if d[i] < min_d:
            raise DesignError(f"the design cannot be fitted into design.t_max_s = {problem.t_max_s:g} s with "
                              f"min_dwell_s = {problem.min_dwell_s:g} s (raise t_max_s or lower min_dwell_s)")
        out = replace(out, dwell_s=tuple(d))
    raise DesignError("could not fit the design into design.t_max_s")  # pragma: no cover


def design_spec(study: Study):
    """The estimator the design plans for: the study's, with the gyro scale factors as nuisance at the priors'
    sigma (``priors.gyro_scale_factor_ppm``) unless ``estimation.gyro_scale_factor_ppm`` says otherwise."""
    spec = study.estimation_spec()
    sf = study.priors.gyro_scale_factor
    if sf > 0 and spec.options.scale_factor_prior is None:
        spec = replace(spec, options=replace(spec.options, scale_factor_prior=sf))
    return spec


def exact_information(design: Design, study: Study) -> np.ndarray:
    """The estimator's own information (discrete Kalman filter on the sample grid) of a design."""
    return grid_information(design, study)


def exact_raw_information(design: Design, study: Study, scale_factors: bool) -> np.ndarray:
    """The estimator's information of ``design`` (physical units, the initial state marginalised) before any other
    prior: of the five combinations, or with ``scale_factors`` of the three gyro scale factors (no prior on them)
    then the five (:func:`calibopt.design.problem._exact_marginals` applies each model's prior)."""
    spec = design_spec(study).with_gains(design.gains)
    spec = replace(spec, options=replace(spec.options, scale_factor_prior=1.0 if scale_factors else None))
    return grid_information(design, study, (SCALE_FACTOR_KEYS if scale_factors else ()) + COMBO_KEYS, spec)


def in_gaps(t_window_s: np.ndarray, gaps: tuple[tuple[float, float], ...]) -> np.ndarray:
    """True for the times [s from the window's start] inside a data gap ``[start, end)``."""
    t = np.asarray(t_window_s, dtype=float)
    out = np.zeros(t.shape, dtype=bool)
    for a, b in gaps:
        out |= (t >= a) & (t < b)
    return out


def recorded_steps(design: Design, prog, gaps: tuple[tuple[float, float], ...]) -> np.ndarray:
    """Per RK4 step of ``prog`` (``design`` as flown, its first stop at the program's start): False inside a data
    gap. The gaps are counted from the window's start, the entry slew's first command."""
    return ~in_gaps(prog.times_s() + design.entry_slew_s, gaps)


def blind_stops(design: Design, study: Study) -> list[int]:
    """The stops of ``design`` as flown whose every sample lies in a data gap (``design.data_gaps_s``)."""
    gaps = study.design.data_gaps_s
    if not gaps:
        return []
    prog = design_program(design, study)
    rec = recorded_steps(design, prog, gaps)
    return [s.stop_index for s in prog.stop_segments() if not rec[s.first_step:s.last_step].any()]


def design_grid_telemetry(design: Design, study: Study):
    """The sample grid and program yaw of ``design`` as flown, as telemetry with zero signals (for analyses); the
    samples in the study's data gaps (``design.data_gaps_s``, from the window's start: the entry slew's start)
    missing."""

    prog = design_program(design, study)
    tel = grid_telemetry(study, prog)
    gaps = study.design.data_gaps_s
    if not gaps:
        return tel
    keep = ~in_gaps(tel.t_s - prog.t0_s + design.entry_slew_s, gaps)
    if keep.sum() < 2:
        raise DesignError("design.data_gaps_s cover every sample of the maneuver; nothing is recorded")
    # the program through the gaps: its commands (a slew in a gap has no sample)
    return replace(tel, program_knots=prog.knot_table()).keep(keep)


def symmetric_designs(problem: Budget) -> list[Design]:
    """The brute-force sweep: n = 2..8 equally spaced stops, in sequence and alternating, equal dwell."""
    out = []
    g = problem.operational_gains
    for n in range(2, 9):
        angles = [2 * math.pi * i / n for i in range(n)]
        orders = {"in sequence": angles}
        if n % 2 == 0 and n >= 4:
            half = n // 2
            orders["alternating"] = [a for i in range(half) for a in (angles[i], angles[i + half])]
        for label, psi in orders.items():
            d = problem.design(psi, [1.0] * n, g, f"{label} n={n}")
            dwell = (problem.t_max_s - d.total_time_s + n) / n
            if dwell >= problem.min_dwell_s:
                out.append(problem.design(psi, [dwell] * n, g, f"{label} n={n}"))
    return out


def fitted(design: Design, problem: Budget, study: Study) -> Design:
    """Equal dwells rounded down to whole samples so the flown program fits ``T_max``."""
    ts = study.sample_grid.sample_period_s
    d = replace(design, dwell_s=tuple(math.floor(x / ts + 1e-9) * ts for x in design.dwell_s))
    while min(d.dwell_s) >= ts and window_s(d, study) > problem.t_max_s + 1e-9:
        d = replace(d, dwell_s=tuple(x - ts for x in d.dwell_s))
    if min(d.dwell_s) < ts:
        raise DesignError(f"{design.label or 'the design'} does not fit in design.t_max_s = {problem.t_max_s:g} s "
                          f"(its slews alone take {design.slew_s + design.entry_slew_s + design.exit_slew_s:g} s, "
                          "the entry and exit slews included); raise t_max_s")
    return d


def four_position_design(problem: Budget) -> Design:
    """The paper's stops at 0/90/180/270 deg with equal dwell filling ``T_max``."""
    psi = tuple(math.radians(a) for a in (0, 90, 180, 270))
    d = problem.design(psi, (0.0,) * 4, problem.operational_gains, "four-position")
    return replace(d, dwell_s=((problem.t_max_s - d.total_time_s) / 4,) * 4)


def four_position_fitted(problem: Budget, study: Study) -> Design:
    """:func:`four_position_design` with dwells in whole samples, fitting ``T_max`` as flown."""
    return fitted(four_position_design(problem), problem, study)
