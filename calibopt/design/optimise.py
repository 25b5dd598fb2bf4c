"""Optimal design of the calibration maneuver: criteria, IPOPT multi-start, brute-force sweep, Pareto.

Design variables: the yaw of every stop (increasing: every slew turns the same way at the
rate limit, so its duration ``(psi[i+1] - psi[i]) / rate`` is smooth), the dwell of every
stop and, where they matter (telemetry decimated below the loop rate), the gains during
calibration. Constraints: total time with slews ``<= T_max``, dwell ``>= min_dwell``, total
sweep ``<= 360 deg``, gain bounds, damping ratio of the roll-yaw and pitch-yaw loops
``>= zeta_min`` (checked afterwards on the eigenvalues for all yaw angles).
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, replace
from typing import Any

import casadi as ca
import numpy as np

from calibopt.choices import Criterion, RobustMode
from calibopt.design.information import (
    NoiseDensities,
    information_function,
    steady_error_map,
    stops_only_information_function,
)
from calibopt.errors import DesignError
from calibopt.model.linear import linearise
from calibopt.model.names import COMBO_KEYS
from calibopt.parallel import map_on_cores
from calibopt.sections import DesignOptions, default_of
from calibopt.units import ARCSEC


def criterion_value(info: np.ndarray, criterion: Criterion, S: np.ndarray, W: np.ndarray, w0: float) -> float:
    """Numeric value of ``criterion`` for a 5 x 5 information matrix (physical units)."""
    nat = np.array([1.0, 1.0, w0, w0, w0])
    try:
        if criterion is Criterion.EXPECTED_ERROR:
            return float(np.trace(W @ S @ np.linalg.solve(info, S.T)))
        fn = info * np.outer(nat, nat)
        lam = np.linalg.eigvalsh(fn)
        if lam[0] <= 0:
            return math.inf
        if criterion is Criterion.A:
            return float(np.sum(1 / lam))
        if criterion is Criterion.D:
            return float(-np.sum(np.log(lam)))
        if criterion is Criterion.E:
            return float(-lam[0])
        return float(lam[-1] / lam[0])
    except np.linalg.LinAlgError:
        return math.inf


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

    @property
    def slew_s(self) -> float:
        """Slew time: every slew takes the short way at the rate limit (as the yaw program flies it)."""
        return float(sum(abs(math.remainder(b - a, 2 * math.pi)) for a, b in zip(self.yaw_rad, self.yaw_rad[1:]))
                     / self.slew_rate_rad_s)

    @property
    def entry_slew_s(self) -> float:
        """The slew from ``start_yaw_rad`` to the first stop [s] (short way, at the rate limit)."""
        return transition_s(self.start_yaw_rad, self.yaw_rad[0], self.slew_rate_rad_s)

    @property
    def exit_slew_s(self) -> float:
        """The slew from the last stop back to ``end_yaw_rad`` [s]."""
        return transition_s(self.yaw_rad[-1], self.end_yaw_rad, self.slew_rate_rad_s)

    @property
    def total_time_s(self) -> float:
        """The whole window: entry slew, stops and slews between them, exit slew [s]."""
        return float(sum(self.dwell_s)) + self.slew_s + self.entry_slew_s + self.exit_slew_s

    def as_dict(self) -> dict[str, Any]:
        stops = [{"yaw_deg": math.degrees(y), "dwell_s": d} for y, d in zip(self.yaw_rad, self.dwell_s)]
        out = {"stops": stops, "gains": dict(zip(("k1", "k2", "k3"), self.gains)),
               "slew_rate_deg_s": math.degrees(self.slew_rate_rad_s), "total_time_s": self.total_time_s}
        for key, v in (("start_yaw_deg", self.start_yaw_rad), ("end_yaw_deg", self.end_yaw_rad)):
            if v is not None:
                out[key] = math.degrees(v)
        return out


def transition_s(from_rad: float | None, to_rad: float | None, rate_rad_s: float) -> float:
    """Duration [s] of a slew the short way round at the rate limit; 0 when either end is None."""
    if from_rad is None or to_rad is None:
        return 0.0
    return abs(math.remainder(to_rad - from_rad, 2 * math.pi)) / rate_rad_s


@dataclass
class DesignProblem:
    """Everything the optimiser needs (SI units)."""

    w0_rad_s: float
    operational_gains: tuple[float, float, float]
    noise: NoiseDensities
    slew_rate_rad_s: float
    t_max_s: float
    min_dwell_s: float = default_of(DesignOptions, "min_dwell_s")
    n_stops: tuple[int, ...] = tuple(range(default_of(DesignOptions, "n_stops_min"),
                                           default_of(DesignOptions, "n_stops_max") + 1))
    criterion: Criterion = Criterion(default_of(DesignOptions, "criterion"))
    axis_weights: tuple[float, float, float] = default_of(DesignOptions, "axis_weights")
    gain_bounds: tuple[tuple[float, float], ...] = ((0.005, 0.2), (0.02, 1.0), (0.005, 0.2))
    zeta_min: float = default_of(DesignOptions, "zeta_min")
    starts_per_n: int = default_of(DesignOptions, "starts_per_n")
    seed: int = 0
    optimise_gains: bool | None = None  # None: only where they matter (decimated telemetry)
    max_iter: int = 150
    #: robust design: the criterion averaged over (``average``) or maximised over (``worst``) these
    #: multipliers of every noise sigma (a prior on the uncertain noise levels); empty = nominal only
    robust_scales: tuple[float, ...] = ()
    robust_mode: RobustMode = default_of(DesignOptions, "robust_mode")
    #: ``(n, gains_free) -> casadi.Function(psi, dwell, gains) -> 5 x 5 information``; replaces the
    #: gyrocompass model (analytic test cases)
    info_override: Any = None
    #: keep the stops-only expected error per axis no worse than the four-position maneuver's (design.slew_robust;
    #: a study's default is true, :func:`calibopt.design.run.problem_from_study`)
    slew_robust: bool = False
    #: 1-sigma gyro scale factors (dimensionless) of the spacecraft (priors.gyro_scale_factor_ppm): nuisance
    #: unknowns of the design's information, as the estimator takes them; 0 = none
    scale_factor_prior: float = 0.0
    #: the operational attitude [rad] the maneuver starts from and returns to (maneuver.start_yaw / end_yaw): the
    #: entry and exit slews count in ``t_max_s``; None = no such slew
    start_yaw_rad: float | None = 0.0
    end_yaw_rad: float | None = 0.0

    def design(self, yaw_rad, dwell_s, gains, label: str = "") -> Design:
        """A :class:`Design` of this problem (its slew rate, entry and exit attitudes)."""
        return Design(tuple(map(float, yaw_rad)), tuple(map(float, dwell_s)), tuple(map(float, gains)),
                      self.slew_rate_rad_s, label, self.start_yaw_rad, self.end_yaw_rad)

    @property
    def S(self) -> np.ndarray:
        return steady_error_map(self.operational_gains, self.w0_rad_s)

    @property
    def W(self) -> np.ndarray:
        return np.diag(self.axis_weights)

    @property
    def gains_matter(self) -> bool:
        return self.noise.telemetry_every > 1

    @property
    def scales(self) -> tuple[float, ...]:
        return tuple(self.robust_scales) or (1.0,)

    def info_fn(self, n: int, gains_free: bool, scale: float = 1.0) -> ca.Function:
        """The information model of ``n`` stops (built once per full set of its inputs, :func:`_info_function`)."""
        if self.info_override is not None:
            return _override_function(self.info_override, n, gains_free)
        # sub-steps of at most about 30 s, so the lumped measurement updates stay accurate
        n_rk = self.n_rk(n)
        noise = replace(self.noise, ehs_white_rad=self.noise.ehs_white_rad * scale,
                        markov_rad=self.noise.markov_rad * scale,
                        gyro_arw_rad_sqrt_s=self.noise.gyro_arw_rad_sqrt_s * scale)
        return _info_function(n, self.slew_rate_rad_s, self.w0_rad_s, tuple(self.operational_gains), noise,
                              gains_free, n_rk, self.scale_factor_prior)

    def n_rk(self, n: int) -> int:
        """Sub-steps per stop of the continuous model: at most about 30 s each."""
        return int(min(200, max(16, math.ceil(self.t_max_s / n / 30.0))))

    def stops_fn(self, n: int) -> ca.Function:
        """The stops-only information model of ``n`` stops (:func:`stops_only_information_function`)."""
        return _stops_function(n, self.slew_rate_rad_s, self.w0_rad_s, tuple(self.operational_gains), self.noise,
                               min(self.n_rk(n), STOPS_ONLY_MAX_SUBSTEPS))

    def stops_excess_model(self, design: Design) -> np.ndarray:
        """Per-axis expected squared error [rad^2] of the stops alone, by the design model."""
        info = np.array(self.stops_fn(len(design.yaw_rad))(design.yaw_rad, design.dwell_s))
        return _axis_excess(info, self.S)

    @functools.cached_property
    def stops_reference(self) -> np.ndarray:
        """The four-position maneuver's stops-only per-axis expected squared error [rad^2] (design model)."""
        return self.stops_excess_model(four_position_design(self))

    def combine(self, values: list[float]) -> float:
        """Nominal, average or worst case over the noise scales."""
        return float(max(values) if self.robust_mode is RobustMode.WORST else np.mean(values))

    def score(self, design: Design, study) -> float:
        """The exact criterion of ``design`` (robust over the noise scales when asked)."""
        return self.combine([self.value(self.exact(design, _scaled(study, k))) for k in self.scales])

    def value(self, info: np.ndarray) -> float:
        return criterion_value(info, self.criterion, self.S, self.W, self.w0_rad_s)

    # The three places where a design meets the real maneuver; an analytic ``info_override``
    # replaces them by the override itself.
    def exact(self, design: Design, study) -> np.ndarray:
        if self.info_override is not None:
            return np.array(self.info_fn(len(design.yaw_rad), False)(design.yaw_rad, design.dwell_s, design.gains))
        return exact_information(design, study)

    def finalised(self, design: Design, study) -> Design:
        return design if self.info_override is not None else finalise(design, self, study)

    def duration_s(self, design: Design, study) -> float:
        return design.total_time_s if self.info_override is not None else window_s(design, study)


@functools.lru_cache(maxsize=64)
def _info_function(n: int, slew_rate_rad_s: float, w0_rad_s: float, gains: tuple[float, float, float],
                   noise: NoiseDensities, gains_free: bool, n_rk_stop: int, scale_factor_prior: float = 0.0
                   ) -> ca.Function:
    """:func:`information_function`, cached on every input it depends on."""
    return information_function(n, slew_rate_rad_s, w0_rad_s, gains, noise, gains_free=gains_free,
                                n_rk_stop=n_rk_stop, scale_factor_prior=scale_factor_prior)


@functools.lru_cache(maxsize=64)
def _stops_function(n: int, slew_rate_rad_s: float, w0_rad_s: float, gains: tuple[float, float, float],
                    noise: NoiseDensities, n_rk_stop: int) -> ca.Function:
    return stops_only_information_function(n, slew_rate_rad_s, w0_rad_s, gains, noise, n_rk_stop)


def _axis_excess(info: np.ndarray, S: np.ndarray) -> np.ndarray:
    """``diag(S info^-1 S^T)``; infinite where the information is singular."""
    try:
        cov = np.linalg.inv(info)
    except np.linalg.LinAlgError:
        return np.full(S.shape[0], math.inf)
    v = np.diag(S @ cov @ S.T)
    return np.where(np.isfinite(v) & (v > 0), v, math.inf)


def exact_stops_excess(design: Design, study, S: np.ndarray) -> np.ndarray:
    """Per-axis expected squared error [rad^2] of lsq on the stops alone (``slews: reset``), exact information."""
    from calibopt.estimation import identifiability as ident
    from calibopt.estimation.problem import natural_scale

    spec = design_spec(study).with_gains(design.gains)
    nat = natural_scale(COMBO_KEYS, spec.loop.w0_rad_s)
    info = ident.fisher_information(design_grid_telemetry(design, study), spec, COMBO_KEYS,
                                    stops_only=True) / np.outer(nat, nat)
    return _axis_excess(info, S)


#: Sub-steps per stop of the stops-only model at most (it carries 3 nuisance states per stop; long budgets with
#: the slew model's 200 sub-steps made IPOPT 7x slower and stall).
STOPS_ONLY_MAX_SUBSTEPS = 32
#: The stops-only error of an optimised design may exceed the four-position maneuver's by this factor when checked
#: with the exact information (the design model agrees with it to about 5 %).
SLEW_ROBUST_TOL = 1.05
#: The bound the optimiser keeps on the design model's ratio (the equally spaced start, the four-position maneuver
#: with its dwells shortened by 0.1 %, lies just inside it).
SLEW_ROBUST_MODEL_BOUND = 1.02


@functools.lru_cache(maxsize=64)
def _override_function(override: Any, n: int, gains_free: bool) -> ca.Function:
    return override(n, gains_free)


def damping(gains: tuple[float, float, float], w0: float) -> tuple[float, float]:
    """Damping ratios of the roll-yaw (yaw 0) and pitch-yaw (yaw 90 deg) loops of eq. (12)."""
    k1, k2, k3 = gains
    wn = math.sqrt(w0 * (w0 + k2))
    return k1 / (2 * wn), k3 / (2 * wn)


def stability_margin(gains: tuple[float, float, float], w0: float, n_psi: int = 37) -> dict[str, float]:
    """Largest real part and smallest damping of the closed loop's eigenvalues over all yaw angles."""
    worst_re, worst_zeta = -math.inf, math.inf
    for psi in np.linspace(0, math.pi, n_psi):
        ev = np.linalg.eigvals(linearise(psi, *gains, w0).A)
        worst_re = max(worst_re, float(ev.real.max()))
        osc = ev[np.abs(ev.imag) > 1e-12]
        if osc.size:
            worst_zeta = min(worst_zeta, float(np.min(-osc.real / np.abs(osc))))
    return {"max_real_part_1_s": worst_re, "min_damping": worst_zeta if math.isfinite(worst_zeta) else 1.0}


def _nlp(problem: DesignProblem, n: int, gains_free: bool):
    """IPOPT problem for ``n`` stops; variables ``(psi[n], dwell[n] / T_max, gains[3], entry / T_max, exit / T_max)``
    and parameters ``(a_in, a_out)``: the start and end yaws on the turn nearest the first and last stops.

    The entry and exit slews are ``|psi_1 - a_in| / rate`` and ``|psi_n - a_out| / rate`` as epigraph variables
    (``e >= +-(psi - a) / rate``; the budget pushes them down onto the absolute value), so the NLP stays smooth."""
    T = problem.t_max_s
    x = ca.MX.sym("x", 2 * n + 5)
    par = ca.MX.sym("p", 2)
    psi, frac, g, e_io = x[:n], x[n:2 * n], x[2 * n:2 * n + 3], x[2 * n + 3:]
    nat = ca.DM([1.0, 1.0, problem.w0_rad_s, problem.w0_rad_s, problem.w0_rad_s])
    extra_x, extra_g, extra_lb, extra_ub = [], [], [], []
    crit = problem.criterion
    smooth = crit in (Criterion.EXPECTED_ERROR, Criterion.A, Criterion.D)
    scales = problem.scales if smooth else (1.0,)
    if smooth and problem.robust_mode is RobustMode.WORST:
        # every noise sigma times k scales the information by 1 / k^2 (all covariances of the linear Gaussian model
        # scale by k^2), and each criterion is increasing in k: the worst case is the largest multiplier, exactly
        scales = (max(scales),)
    fs = []
    for k in scales:
        info = problem.info_fn(n, gains_free, k)(psi, frac * T, g)
        info = info + 1e-10 * ca.trace(info) / 5 * ca.DM.eye(5)  # keeps an unidentifiable start finite
        if smooth:
            fs.append(_smooth_criterion(info, crit, problem, nat))
    if smooth and len(fs) > 1 and problem.robust_mode is RobustMode.WORST:
        t_w = ca.MX.sym("t_worst")
        extra_x.append(t_w)
        extra_g.append(ca.vertcat(*[t_w - fk for fk in fs]))
        extra_lb += [0.0] * len(fs)
        extra_ub += [ca.inf] * len(fs)
        f = t_w
    elif smooth:
        f = sum(fs) / len(fs)
    else:
        # E / modified E through Cholesky slacks: Fn - t I = L1 L1^T (and s I - Fn = L2 L2^T), with
        # Fn the natural-unit information divided by a fixed constant (that of the equally spaced start)
        fn = info * (nat @ nat.T) / _e_norm(problem, n, gains_free)
        t = ca.MX.sym("t")
        l1 = ca.MX.sym("l1", 15)
        L1 = ca.tril(_unpack(l1))
        extra_x += [t, l1]
        extra_g.append(_lower(fn - t * ca.DM.eye(5) - L1 @ L1.T))
        extra_lb += [0.0] * 15
        extra_ub += [0.0] * 15
        if crit is Criterion.E:
            f = -t
        else:
            s_ = ca.MX.sym("s")
            l2 = ca.MX.sym("l2", 15)
            L2 = ca.tril(_unpack(l2))
            extra_x += [s_, l2]
            extra_g.append(_lower(s_ * ca.DM.eye(5) - fn - L2 @ L2.T))
            extra_lb += [0.0] * 15
            extra_ub += [0.0] * 15
            f = s_ / t
    rate = problem.slew_rate_rad_s
    cons = [psi[1:] - psi[:-1], psi[-1] - psi[0],
            ca.sum1(frac) * T + (psi[-1] - psi[0]) / rate + ca.sum1(e_io) * T]
    lb = [0.0] * (n - 1) + [0.0, 0.0]
    ub = [math.pi] * (n - 1) + [2 * math.pi, T]  # a gap over 180 deg would be flown the short way
    for j, (given, end) in enumerate(((problem.start_yaw_rad, psi[0]), (problem.end_yaw_rad, psi[-1]))):
        if given is not None:  # e_j T rate >= |end - a_j|
            cons += [e_io[j] * T * rate - (end - par[j]), e_io[j] * T * rate + (end - par[j])]
            lb += [0.0, 0.0]
            ub += [ca.inf, ca.inf]
    if problem.slew_robust and problem.info_override is None:
        # stops alone (the estimator's fallback when the telemetry rejects the slew model): per-axis expected
        # error no worse than the four-position maneuver's, as ratios of order 1
        # in angle-equivalent units (rates times 1/w0) with a small ridge: merged stops stay finite
        fn_s = problem.stops_fn(n)(psi, frac * T) * (nat @ nat.T)
        fn_s = fn_s + 1e-9 * ca.trace(fn_s) / 5 * ca.DM.eye(5)
        Sn = ca.DM(problem.S) * ca.repmat(nat.T, 3, 1)  # S F^-1 S^T = (S N) Fn^-1 (S N)^T, Fn = N F N
        v = ca.diag(Sn @ ca.solve(fn_s, Sn.T))
        cons.append(v / ca.DM(problem.stops_reference))
        lb += [0.0] * 3
        ub += [SLEW_ROBUST_MODEL_BOUND] * 3
    if gains_free:
        wn = ca.sqrt(problem.w0_rad_s * (problem.w0_rad_s + g[1]))
        cons += [g[0] / (2 * wn), g[2] / (2 * wn)]
        lb += [problem.zeta_min] * 2
        ub += [ca.inf] * 2
    xx = ca.vertcat(x, *extra_x)
    gg = ca.vertcat(*cons, *extra_g)
    nlp = {"x": xx, "f": f, "g": gg, "p": par}
    # the epigraph and slack forms (worst case, E, modified E) take more iterations than a smooth criterion
    max_iter = problem.max_iter * (3 if extra_x else 1)
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.max_iter": max_iter,
            "ipopt.hessian_approximation": "limited-memory", "ipopt.tol": 1e-8,
            "ipopt.bound_relax_factor": 0.0}
    solver = ca.nlpsol(f"co_design_{n}", "ipopt", nlp, opts)
    parts = ca.Function(f"co_design_parts_{n}", [x], [ca.vertcat(*fs) if fs else ca.MX(0)])
    return solver, np.array(lb + extra_lb), np.array([float(u) for u in ub] + extra_ub), len(extra_x), parts


def _smooth_criterion(info, crit: Criterion, problem: DesignProblem, nat):
    """Expected error [arcsec^2], A or D of a symbolic information matrix."""
    if crit is Criterion.EXPECTED_ERROR:
        S = ca.DM(problem.S)
        return ca.trace(ca.DM(problem.W) @ S @ ca.solve(info, S.T)) / ARCSEC**2
    fn = info * (nat @ nat.T)
    scale = ca.trace(fn) / 5
    fn = fn / scale  # normalised; the scale is added back
    if crit is Criterion.A:
        return ca.trace(ca.inv(fn)) / scale
    return -ca.log(ca.det(fn)) - 5 * ca.log(scale)


def _e_norm(problem: DesignProblem, n: int, gains_free: bool) -> float:
    """Mean eigenvalue (natural units) of the equally spaced, equal-dwell design of ``n`` stops."""
    psi = np.arange(n) * 2 * math.pi / n
    frac = np.full(n, max((problem.t_max_s - psi[-1] / problem.slew_rate_rad_s) / n, problem.min_dwell_s))
    info = np.array(problem.info_fn(n, gains_free)(psi, frac, problem.operational_gains))
    nat = np.array([1, 1, problem.w0_rad_s, problem.w0_rad_s, problem.w0_rad_s])
    return float(np.trace(info * np.outer(nat, nat)) / 5)


def _unpack(v):
    L = ca.MX.zeros(5, 5)
    k = 0
    for i in range(5):
        for j in range(i + 1):
            L[i, j] = v[k]
            k += 1
    return L


def _lower(m):
    return ca.vertcat(*[m[i, j] for i in range(5) for j in range(i + 1)])


def _scaled(study, k: float):
    """``study`` with every noise sigma multiplied by ``k``."""
    if study is None or k == 1.0:
        return study
    n = study.noise
    return replace(study, noise=replace(n, ehs_white_rad=n.ehs_white_rad * k, ehs_markov_rad=n.ehs_markov_rad * k,
                                        gyro_arw_rad_sqrt_s=n.gyro_arw_rad_sqrt_s * k,
                                        gyro_white_rad_s=n.gyro_white_rad_s * k))


def flown_program(design: Design, study):
    """The yaw program that flies ``design`` as commanded (:func:`calibopt.design.export.flown_program`: slews of
    ``|delta| / rate``, boundaries between samples) from the orbit's t = 0."""
    from calibopt.design import export
    from calibopt.sections import Maneuver

    m = study.noise.steps_per_sample(study.simulation.dt_s)
    man = Maneuver(tuple(design.yaw_rad), tuple(design.dwell_s), design.slew_rate_rad_s)
    return export.flown_program(man, study.simulation.dt_s, m).on_orbit(study.loop.orbit_rates)


def window_s(design: Design, study) -> float:
    """The time the design takes from the window's start [s]: the entry slew, the calibration flight as flown (it
    ends on a sample) and the exit slew (the budget ``design.t_max_s`` holds them all)."""
    return flown_program(design, study).duration_s + design.entry_slew_s + design.exit_slew_s


def finalise(design: Design, problem: DesignProblem, study) -> Design:
    """Merge coincident stops and round dwells down to whole EHS samples, so that the program as flown
    (slews of ``|delta| / rate``, the program ending on a sample) fits ``T_max`` and every dwell is at least
    ``min_dwell``."""
    ts = (study.noise.ehs_sample_period_s or study.simulation.dt_s)
    yaws, dwells = [design.yaw_rad[0]], [design.dwell_s[0]]
    for y, d in zip(design.yaw_rad[1:], design.dwell_s[1:]):
        if abs(math.remainder(y - yaws[-1], 2 * math.pi)) < math.radians(0.05):
            dwells[-1] += d
        else:
            yaws.append(y)
            dwells.append(d)
    min_d = math.ceil(problem.min_dwell_s / ts - 1e-9) * ts
    dwells = [max(min_d, math.floor(d / ts + 1e-9) * ts) for d in dwells]
    out = replace(design, yaw_rad=tuple(yaws), dwell_s=tuple(dwells))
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


def design_spec(study):
    """The estimator the design plans for: the study's, with the gyro scale factors as nuisance at the priors'
    sigma (``priors.gyro_scale_factor_ppm``) unless ``estimation.gyro_scale_factor_ppm`` says otherwise."""
    spec = study.estimation_spec()
    sf = study.priors.gyro_scale_factor
    if sf > 0 and spec.options.scale_factor_prior is None:
        spec = replace(spec, options=replace(spec.options, scale_factor_prior=sf))
    return spec


def exact_information(design: Design, study) -> np.ndarray:
    """The estimator's own information (discrete Kalman filter on the sample grid) of a design."""

    from calibopt.estimation import identifiability as ident
    from calibopt.estimation.problem import natural_scale

    spec = design_spec(study).with_gains(design.gains)
    nat = natural_scale(COMBO_KEYS, spec.loop.w0_rad_s)
    return ident.fisher_information(design_grid_telemetry(design, study), spec, COMBO_KEYS) / np.outer(nat, nat)


def design_grid_telemetry(design: Design, study):
    """The sample grid and program yaw of ``design`` as flown, as telemetry with zero signals (for analyses)."""
    from calibopt.calibration import grid_telemetry

    return grid_telemetry(study, flown_program(design, study))


@dataclass
class StartResult:
    n_stops: int
    start: str
    status: str
    success: bool
    criterion_model: float
    criterion_exact: float
    design: Design
    active_constraints: list[str]
    iterations: int
    time_s: float
    #: exact stops-only expected error per axis over the four-position maneuver's (slew_robust), or None
    stops_only_ratio: list[float] | None = None


def _active(problem: DesignProblem, n: int, x: np.ndarray, gains_free: bool) -> list[str]:
    psi, frac = x[:n], x[n:2 * n]
    out = []
    total = (frac.sum() + x[2 * n + 3:2 * n + 5].sum()) * problem.t_max_s + (psi[-1] - psi[0]) / problem.slew_rate_rad_s
    if total >= problem.t_max_s * (1 - 1e-6):
        out.append("total time = T_max")
    for i, d in enumerate(frac * problem.t_max_s):
        if d <= problem.min_dwell_s * (1 + 1e-6):
            out.append(f"dwell {i + 1} = min_dwell")
    for i in range(n - 1):
        if psi[i + 1] - psi[i] <= 1e-6:
            out.append(f"stops {i + 1},{i + 2} merge")
    if psi[-1] - psi[0] >= 2 * math.pi * (1 - 1e-6):
        out.append("sweep = 360 deg")
    if gains_free:
        for j, (lo, hi) in enumerate(problem.gain_bounds):
            if x[2 * n + j] <= lo * (1 + 1e-6) or x[2 * n + j] >= hi * (1 - 1e-6):
                out.append(f"k{j + 1} at bound")
    return out


def stops_reference(problem: DesignProblem, study) -> np.ndarray:
    """The four-position maneuver's exact stops-only per-axis expected squared error [rad^2] at ``T_max``: the
    bound of ``design.slew_robust`` (DesignError when that maneuver does not fit in the budget)."""
    try:
        return exact_stops_excess(four_position_fitted(problem, study), study, problem.S)
    except DesignError:
        raise DesignError(f"design.slew_robust compares every design with the four-position maneuver, which "
                          f"does not fit in design.t_max_s = {problem.t_max_s:g} s; raise t_max_s, or set "
                          "design.slew_robust: false") from None


def _solve_stop_count(problem: DesignProblem, study, n: int, gains_free: bool, starts: list[tuple[str, np.ndarray]],
                      robust: bool, ref_exact: np.ndarray | None) -> list[StartResult]:
    """IPOPT from each of ``starts`` (label, initial yaws) with ``n`` stops, each result checked on the maneuver as
    flown and scored by the exact criterion (the NLP built once for them all)."""
    T = problem.t_max_s
    results: list[StartResult] = []
    solver, lbg, ubg, n_extra, parts = _nlp(problem, n, gains_free)
    for label, psi0 in starts:
        t0 = time.perf_counter()
        rate = problem.slew_rate_rad_s
        slew = (psi0[-1] - psi0[0]) / rate
        # the start and end yaws on the turn nearest the first and last stops of this start (the slews' branch)
        par, e0, e_hi = np.zeros(2), np.zeros(2), np.zeros(2)
        for j, (given, end) in enumerate(((problem.start_yaw_rad, psi0[0]), (problem.end_yaw_rad, psi0[-1]))):
            if given is not None:
                par[j] = end - math.remainder(end - given, 2 * math.pi)
                e0[j], e_hi[j] = abs(end - par[j]) / rate / T, 1.0
        frac0 = np.full(n, max((T - slew - e0.sum() * T) / n, problem.min_dwell_s) / T * 0.999)
        g0 = np.array(problem.operational_gains)
        x0 = np.concatenate([psi0, frac0, g0, e0 * 1.001])
        lbx = np.concatenate([np.full(n, -math.pi), np.full(n, problem.min_dwell_s / T),
                              [b[0] for b in problem.gain_bounds] if gains_free else g0, np.zeros(2)])
        ubx = np.concatenate([np.full(n, 3 * math.pi), np.ones(n),
                              [b[1] for b in problem.gain_bounds] if gains_free else g0, e_hi])
        if n_extra and problem.criterion in (Criterion.E, Criterion.MODIFIED_E):
            x0 = np.concatenate([x0, _slack_start(problem, n, x0, gains_free)])
        elif n_extra:  # worst case over the noise scales: the epigraph variable starts just above all
            x0 = np.concatenate([x0, [1.01 * float(np.max(np.array(parts(x0))))]])
        if n_extra:
            lbx = np.concatenate([lbx, np.full(x0.size - lbx.size, -np.inf)])
            ubx = np.concatenate([ubx, np.full(x0.size - ubx.size, np.inf)])
        try:
            sol = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg, p=par)
            stats = solver.stats()
            x = np.array(sol["x"]).ravel()
            x[:lbx.size] = np.clip(x[:lbx.size], lbx, ubx)
            status, success, iters = stats["return_status"], bool(stats["success"]), stats["iter_count"]
            # out of iterations: the last iterate is a maneuver like any other; it is kept when it passes
            # every check below on the maneuver as flown (status says it is not proven optimal)
            success |= status == "Maximum_Iterations_Exceeded"
        except RuntimeError as exc:  # pragma: no cover - IPOPT evaluation failure
            x, status, success, iters = x0, f"failed: {exc}"[:80], False, 0
        psi, frac = x[:n], x[n:2 * n]
        gains = tuple(map(float, x[2 * n:2 * n + 3]))
        raw = problem.design(psi, frac * T, gains, f"optimised n={n}")
        info_model = np.array(problem.info_fn(n, gains_free)(psi, frac * T, gains))
        crit_model = problem.value(info_model)
        try:
            design = problem.finalised(raw, study)
            feasible = True
        except DesignError:
            design, feasible = raw, False
        crit_exact = problem.score(design, study) if np.isfinite(crit_model) else math.inf
        feasible &= (problem.duration_s(design, study) <= T * (1 + 1e-9)
                     and min(design.dwell_s) >= problem.min_dwell_s * (1 - 1e-9))
        if gains_free:
            feasible &= min(damping(gains, problem.w0_rad_s)) >= problem.zeta_min * 0.999
        stops_ratio = None
        if robust and feasible:
            stops_ratio = exact_stops_excess(design, study, problem.S) / ref_exact
            feasible &= bool(np.all(stops_ratio <= SLEW_ROBUST_TOL))
        results.append(StartResult(n, label, status, success and feasible, crit_model, crit_exact, design,
                                   _active(problem, n, x, gains_free), iters, time.perf_counter() - t0,
                                   None if stops_ratio is None else [float(r) for r in stops_ratio]))
    return results


def optimise(problem: DesignProblem, study, progress=None,
             reference: np.ndarray | None = None, parallel: bool = True) -> tuple[Design, list[StartResult]]:
    """Multi-start IPOPT over the number of stops and initial angles; best by the exact criterion.

    ``reference``: :func:`stops_reference` when the caller has it already (computed here otherwise).
    ``parallel``: the stop counts on every core (:func:`calibopt.parallel.map_on_cores`; the same results as
    serially).
    """
    gains_free = problem.gains_matter if problem.optimise_gains is None else problem.optimise_gains
    rng = np.random.default_rng(problem.seed)
    results: list[StartResult] = []
    T = problem.t_max_s
    robust = problem.slew_robust and problem.info_override is None
    ref_exact = None
    if robust:
        ref_exact = reference if reference is not None else stops_reference(problem, study)
    n_values = [n for n in problem.n_stops if not robust or n >= 3]  # 2 stops alone cannot give 5 combinations
    if not n_values:
        raise DesignError("design.slew_robust needs at least 3 stops (2 stops alone cannot determine the five "
                          "combinations): raise design.n_stops_max, or set design.slew_robust: false")
    n_total = len(n_values) * problem.starts_per_n
    if progress:
        progress(0, n_total)
    tasks = []
    for n in n_values:  # every start drawn here, in this order, so the starts do not depend on the parallelism
        starts = [("equally spaced", np.arange(n) * 2 * math.pi / n)]
        for k in range(problem.starts_per_n - 1):
            starts.append((f"random {k + 1}", np.sort(rng.uniform(0, 2 * math.pi * (n - 1) / n, n))))
        tasks.append((n, starts))
    # the largest stop counts (the longest) first; an analytic information model (info_override) need not pickle
    jobs = [(problem, study, n, gains_free, starts, robust, ref_exact) for n, starts in tasks]
    for out in map_on_cores(_solve_stop_count, jobs, serial=not parallel or problem.info_override is not None,
                            first=sorted(range(len(jobs)), key=lambda i: -tasks[i][0])):
        results.extend(out)
        if progress:
            progress(len(results), n_total)
    ok = [r for r in results if r.success and np.isfinite(r.criterion_exact)]
    fpd = four_position_fitted(problem, study) if robust and not ok else None
    if fpd is not None and min(fpd.dwell_s) >= problem.min_dwell_s:  # it meets the stops-only bound by definition
        results.append(StartResult(4, "four-position (no start met slew_robust)", "fallback", True,
                                   problem.value(np.array(problem.info_fn(4, gains_free)(fpd.yaw_rad, fpd.dwell_s,
                                                                                       fpd.gains))),
                                   problem.score(fpd, study), fpd, [], 0, 0.0, [1.0, 1.0, 1.0]))
        ok = results[-1:]
    if not ok:
        raise DesignError(f"no optimiser start converged to a feasible design within design.t_max_s = {T:g} s "
                          f"({len(results)} start(s); raise t_max_s, lower min_dwell_s or add starts_per_n)")
    best = min(ok, key=lambda r: r.criterion_exact)
    return best.design, results


def _slack_start(problem, n, x0, gains_free):
    """Feasible starting slacks for the E / modified-E formulations."""
    psi, frac, g = x0[:n], x0[n:2 * n], x0[2 * n:2 * n + 3]
    info = np.array(problem.info_fn(n, gains_free)(psi, frac * problem.t_max_s, g))
    nat = np.array([1, 1, problem.w0_rad_s, problem.w0_rad_s, problem.w0_rad_s])
    fn = info * np.outer(nat, nat) / _e_norm(problem, n, gains_free) + 1e-10 * np.eye(5)
    lam = np.linalg.eigvalsh(fn)
    t = 0.5 * lam[0]
    out = [t, _pack(np.linalg.cholesky(fn - t * np.eye(5)))]
    if problem.criterion is Criterion.MODIFIED_E:
        s = 2 * lam[-1]
        out += [s, _pack(np.linalg.cholesky(s * np.eye(5) - fn))]
    return np.concatenate([np.atleast_1d(v) for v in out])


def _pack(L):
    return np.array([L[i, j] for i in range(5) for j in range(i + 1)])


def symmetric_designs(problem: DesignProblem) -> list[Design]:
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


def fitted(design: Design, problem: DesignProblem, study) -> Design:
    """Equal dwells rounded down to whole samples so the flown program fits ``T_max``."""
    ts = study.noise.ehs_sample_period_s or study.simulation.dt_s
    d = replace(design, dwell_s=tuple(math.floor(x / ts + 1e-9) * ts for x in design.dwell_s))
    while min(d.dwell_s) >= ts and window_s(d, study) > problem.t_max_s + 1e-9:
        d = replace(d, dwell_s=tuple(x - ts for x in d.dwell_s))
    if min(d.dwell_s) < ts:
        raise DesignError(f"{design.label or 'the design'} does not fit in design.t_max_s = {problem.t_max_s:g} s "
                          f"(its slews alone take {design.slew_s + design.entry_slew_s + design.exit_slew_s:g} s, "
                          "the entry and exit slews included); raise t_max_s")
    return d


def four_position_design(problem: DesignProblem) -> Design:
    """The paper's stops at 0/90/180/270 deg with equal dwell filling ``T_max``."""
    psi = tuple(math.radians(a) for a in (0, 90, 180, 270))
    d = problem.design(psi, (0.0,) * 4, problem.operational_gains, "four-position")
    return replace(d, dwell_s=((problem.t_max_s - d.total_time_s) / 4,) * 4)


def four_position_fitted(problem: DesignProblem, study) -> Design:
    """:func:`four_position_design` with dwells in whole samples, fitting ``T_max`` as flown."""
    return fitted(four_position_design(problem), problem, study)
