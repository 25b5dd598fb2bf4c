"""The optimal-design problem: :class:`DesignProblem` (the study's ``design`` section and the loop's physics the
optimiser needs, SI units) and the :class:`InformationModel` it asks for a design's information:
:class:`GyrocompassModel` (the gyrocompass as flown, every study) or an analytic model (a test's).

As scipy's ``solve_ivp`` takes a method class and Pyomo.DoE an experiment object, the problem takes its information
model as an object: the optimiser, the Pareto sweep and the scores never ask which one it is."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace
from typing import Protocol

import casadi as ca
import numpy as np

from calibopt.choices import Criterion, OptimiseGains, RobustMode
from calibopt.design.criteria import criterion_value
from calibopt.design.information import (
    NoiseDensities,
    information_function,
    raw_information_function,
    scenario_marginals,
    steady_error_map,
    stops_only_information_function,
)
from calibopt.design.maneuvers import (
    Design,
    _axis_excess,
    allowed_intervals,
    exact_information,
    exact_raw_information,
    exact_stops_excess,
    finalise,
    four_position_design,
    four_position_fitted,
    routed,
    slews_in_keep_out,
    stops_in_keep_out,
    window_s,
)
from calibopt.design.scenarios import NOMINAL, Scenario, scenario_set
from calibopt.errors import DesignError, TelemetryError
from calibopt.sections import DesignOptions, Study, Uncertainty


@functools.lru_cache(maxsize=64)
def _info_function(n: int, slew_rate_rad_s: float, w0_rad_s: float, gains: tuple[float, float, float],
                   noise: NoiseDensities, gains_free: bool, n_rk_stop: int, scale_factor_prior: float = 0.0,
                   gaps: tuple[tuple[float, float], ...] = (), accel: float | None = None,
                   signs: tuple[float, ...] | None = None) -> ca.Function:
    """:func:`information_function`, cached on every input it depends on."""
    return information_function(n, slew_rate_rad_s, w0_rad_s, gains, noise, gains_free=gains_free,
                                n_rk_stop=n_rk_stop, scale_factor_prior=scale_factor_prior, gaps=gaps,
                                slew_acceleration_rad_s2=accel, slew_signs=signs)


@functools.lru_cache(maxsize=64)
def _raw_function(n: int, slew_rate_rad_s: float, w0_rad_s: float, gains: tuple[float, float, float],
                  noise: NoiseDensities, gains_free: bool, n_rk_stop: int, scale_factors: bool,
                  gaps: tuple[tuple[float, float], ...] = (), accel: float | None = None,
                  signs: tuple[float, ...] | None = None) -> ca.Function:
    """:func:`raw_information_function`, cached on every input it depends on."""
    return raw_information_function(n, slew_rate_rad_s, w0_rad_s, gains, noise, scale_factors, gains_free=gains_free,
                                    n_rk_stop=n_rk_stop, gaps=gaps, slew_acceleration_rad_s2=accel, slew_signs=signs)


def _exact_marginals(raw: np.ndarray, scales: list[tuple[float, float]], scale_factors: bool) -> list[np.ndarray]:
    """:func:`calibopt.design.information.scenario_marginals` of the exact raw information (the initial state
    marginalised already; the scale factors first when ``scale_factors``)."""
    out = []
    for k, sf in scales:
        info = raw / (k * k)
        if scale_factors and sf > 0:
            i_ss = info[:3, :3] + np.eye(3) / sf**2
            info = info[3:, 3:] - info[3:, :3] @ np.linalg.solve(i_ss, info[:3, 3:])
        elif scale_factors:
            info = info[3:, 3:]
        out.append(0.5 * (info + info.T))
    return out


@functools.lru_cache(maxsize=64)
def _stops_function(n: int, slew_rate_rad_s: float, w0_rad_s: float, gains: tuple[float, float, float],
                    noise: NoiseDensities, n_rk_stop: int, gaps: tuple[tuple[float, float], ...] = (),
                    accel: float | None = None, signs: tuple[float, ...] | None = None) -> ca.Function:
    return stops_only_information_function(n, slew_rate_rad_s, w0_rad_s, gains, noise, n_rk_stop, gaps, accel, signs)


#: Sub-steps per stop of the stops-only model at most (it carries 3 nuisance states per stop; long budgets with
#: the slew model's 200 sub-steps made IPOPT 7x slower and stall).
STOPS_ONLY_MAX_SUBSTEPS = 32


#: The stops-only error of an optimised design may exceed the four-position maneuver's by this factor when checked
#: with the exact information (the design model agrees with it to about 5 %).
SLEW_ROBUST_TOL = 1.05


#: The bound the optimiser keeps on the design model's ratio (the equally spaced start, the four-position maneuver
#: with its dwells shortened by 0.1 %, lies just inside it).
SLEW_ROBUST_MODEL_BOUND = 1.02

#: The calibration gains' bounds [1/s] (k1, k2, k3) where the gains are design variables.
GAIN_BOUNDS: tuple[tuple[float, float], ...] = ((0.005, 0.2), (0.02, 1.0), (0.005, 0.2))


class InformationModel(Protocol):
    """Where a design's information comes from. The design model (``info_fn``, a CasADi function the NLP
    differentiates) and the exact one (``exact``, the maneuver as flown); ``finalised`` and ``duration_s`` put a
    design on the model's time grid; ``stops_fn``, ``stops_excess`` and ``four_position`` serve
    ``design.slew_robust`` (the stops alone against the four-position maneuver)."""

    def info_fn(self, problem: DesignProblem, n: int, gains_free: bool,
                scenario: Scenario = NOMINAL) -> ca.Function:
        """``(psi [rad] (n), dwell [s] (n), gains [1/s] (3), t_first [s]) -> 5 x 5`` information of ``n`` stops
        in the model ``scenario`` (:mod:`calibopt.design.scenarios`); ``t_first``: the first stop's start from the
        window's start."""

    def exact(self, problem: DesignProblem, design: Design, scenario: Scenario = NOMINAL) -> np.ndarray:
        """The exact 5 x 5 information of ``design`` in the model ``scenario``."""

    def finalised(self, problem: DesignProblem, design: Design) -> Design:
        """``design`` as it can be flown within the budget."""

    def duration_s(self, problem: DesignProblem, design: Design) -> float:
        """The time ``design`` takes from the window's start [s]."""

    def stops_fn(self, problem: DesignProblem, n: int) -> ca.Function:
        """``(psi, dwell, t_first) -> 5 x 5`` information of the stops alone (design model)."""

    def stops_excess(self, problem: DesignProblem, design: Design) -> np.ndarray:
        """Per-axis expected squared error [rad^2] of the stops alone, exact."""

    def four_position(self, problem: DesignProblem) -> Design:
        """The four-position maneuver filling the budget as flown."""


@dataclass(frozen=True)
class GyrocompassModel:
    """The gyrocompass of a study as the design plans for it: the compiled continuous model of the stops and slews
    (:func:`calibopt.design.information.information_function`) for the NLP, the estimator's own Kalman filter on
    the flown sample grid (:func:`calibopt.design.maneuvers.exact_information`) for the scores."""

    study: Study

    def _study(self, problem: DesignProblem) -> Study:
        """The study with the problem's own design options (a what-if of the budget, the gaps left out): what the
        exact side reads (the data gaps of the flown grid) is the problem's."""
        return self.study if self.study.design == problem.options else replace(self.study, design=problem.options)

    def info_fn(self, problem: DesignProblem, n: int, gains_free: bool,
                scenario: Scenario = NOMINAL) -> ca.Function:
        # every sigma times the scenario's scale through the one scaling of the noise model (NoiseModel.scaled); the
        # design model's loop is the ideal one, so a scenario's loop enters through `exact` only
        k = scenario.noise_scale
        noise = problem.noise if k == 1.0 else NoiseDensities.from_study(self.study.with_noise_scaled(k))
        sf = scenario.scale_factor_sigma(problem.scale_factor_prior)
        return _info_function(n, problem.slew_rate_rad_s, problem.w0_rad_s, tuple(problem.operational_gains),
                              noise, gains_free, problem.n_rk(n), sf, problem.data_gaps_s,
                              problem.slew_acceleration_rad_s2, problem.slew_signs(n))

    def exact(self, problem: DesignProblem, design: Design, scenario: Scenario = NOMINAL) -> np.ndarray:
        return exact_information(design, scenario.applied(self._study(problem)))

    def raw_info_fn(self, problem: DesignProblem, n: int, gains_free: bool, scale_factors: bool) -> ca.Function:
        """The design model's information before any prior (:func:`raw_information_function`)."""
        return _raw_function(n, problem.slew_rate_rad_s, problem.w0_rad_s, tuple(problem.operational_gains),
                             problem.noise, gains_free, problem.n_rk(n), scale_factors, problem.data_gaps_s,
                             problem.slew_acceleration_rad_s2, problem.slew_signs(n))

    def exact_all(self, problem: DesignProblem, design: Design, scenarios: tuple[Scenario, ...]) -> list[np.ndarray]:
        """:meth:`exact` in each of ``scenarios``, with one filter pass per loop: the models differing only in the
        noise multiplier and the scale factors' prior share the data's information
        (:func:`calibopt.design.information.scenario_marginals`). Per model where the estimator carries other
        nuisance (its prior does not scale with the noise) or its own scale-factor prior."""
        st = self._study(problem)
        opts = st.estimation
        if (len(scenarios) < 2 or opts.scale_factor_prior is not None or opts.fit_stabilisation
                or opts.misalignment_prior_rad > 0):
            return [self.exact(problem, design, sc) for sc in scenarios]
        groups: dict[tuple[float, float], list[int]] = {}
        for i, sc in enumerate(scenarios):
            groups.setdefault((sc.natural_frequency_factor, sc.damping_factor), []).append(i)
        out: list[np.ndarray] = [np.empty(0)] * len(scenarios)
        declared = st.priors.gyro_scale_factor
        for (nf, df), idx in groups.items():
            base = Scenario(natural_frequency_factor=nf, damping_factor=df).applied(st)
            scales = [(scenarios[i].noise_scale, scenarios[i].scale_factor_sigma(declared)) for i in idx]
            with_sf = any(sf > 0 for _, sf in scales)
            raw = exact_raw_information(design, base, with_sf)
            for i, m in zip(idx, _exact_marginals(raw, scales, with_sf)):
                out[i] = m
        return out

    def finalised(self, problem: DesignProblem, design: Design) -> Design:
        return finalise(design, problem, self._study(problem))

    def duration_s(self, problem: DesignProblem, design: Design) -> float:
        return window_s(design, self._study(problem))

    def stops_fn(self, problem: DesignProblem, n: int) -> ca.Function:
        return _stops_function(n, problem.slew_rate_rad_s, problem.w0_rad_s, tuple(problem.operational_gains),
                               problem.noise, min(problem.n_rk(n), STOPS_ONLY_MAX_SUBSTEPS), problem.data_gaps_s,
                               problem.slew_acceleration_rad_s2, problem.slew_signs(n))

    def stops_excess(self, problem: DesignProblem, design: Design) -> np.ndarray:
        return exact_stops_excess(design, self._study(problem), problem.S)

    def four_position(self, problem: DesignProblem) -> Design:
        return four_position_fitted(problem, self._study(problem))


@dataclass
class DesignProblem:
    """Everything the optimiser needs (SI units): the study's ``design`` section as given (``options``, its budget
    resolved), the loop's physics, and the information model."""

    options: DesignOptions
    w0_rad_s: float
    operational_gains: tuple[float, float, float]
    noise: NoiseDensities
    slew_rate_rad_s: float
    model: InformationModel
    seed: int = 0
    gain_bounds: tuple[tuple[float, float], ...] = GAIN_BOUNDS
    max_iter: int = 150
    #: 1-sigma gyro scale factors (dimensionless) of the spacecraft (priors.gyro_scale_factor_ppm): nuisance
    #: unknowns of the design's information, as the estimator takes them; 0 = none
    scale_factor_prior: float = 0.0
    #: the operational attitude [rad] the maneuver starts from and returns to (maneuver.start_yaw / end_yaw): the
    #: entry and exit slews count in ``t_max_s``; None = no such slew
    start_yaw_rad: float | None = 0.0
    end_yaw_rad: float | None = 0.0
    #: the slews' acceleration limit [rad/s^2] (maneuver.slew_acceleration); None: the rate steps to the limit
    slew_acceleration_rad_s2: float | None = None
    #: the maneuver ``design.slew_robust`` compares the stops alone with, and the fallback when no start meets that
    #: bound: None = the four-position maneuver filling the budget (a re-plan: the rest as planned)
    reference: Design | None = None
    #: the design model's per-axis stops-only bound [rad^2] where it is not :attr:`reference`'s (a re-plan: the
    #: four-position maneuver of the whole budget, the bound the plan was designed to)
    stops_bound: np.ndarray | None = None
    #: the first stop's yaw [rad] and shortest dwell [s] when they are not free (a re-plan: the stop the spacecraft
    #: is at, with what has been flown of it); None: free
    first_stop: tuple[float, float] | None = None
    #: the stops' yaws decrease (every slew turns the negative way) instead of increasing
    descending: bool = False
    #: the multistart explores both ways round (a re-plan: its rest may go back to an attitude already passed)
    both_ways: bool = False

    def __post_init__(self):
        if self.options.t_max_s is None:
            raise ValueError("DesignProblem needs options.t_max_s (the time budget [s])")

    def slew_signs(self, n: int) -> tuple[float, ...] | None:
        """The way the slews between ``n`` stops turn in the design model: None (increasing yaws), or all negative."""
        return (-1.0,) * (n - 1) if self.descending else None

    def with_options(self, **changes) -> DesignProblem:
        """This problem with fields of its ``design`` options changed (a what-if of the budget, fewer stops)."""
        return replace(self, options=replace(self.options, **changes))

    # the design section's settings, read where they live
    @property
    def t_max_s(self) -> float:
        return float(self.options.t_max_s)

    @property
    def min_dwell_s(self) -> float:
        return float(self.options.min_dwell_s)

    @property
    def n_stops(self) -> tuple[int, ...]:
        return tuple(range(self.options.n_stops_min, self.options.n_stops_max + 1))

    @property
    def criterion(self) -> Criterion:
        return self.options.criterion

    @property
    def axis_weights(self) -> tuple[float, float, float]:
        return tuple(self.options.axis_weights)

    @property
    def zeta_min(self) -> float:
        return float(self.options.zeta_min)

    @property
    def starts_per_n(self) -> int:
        return int(self.options.starts_per_n)

    @property
    def optimise_gains(self) -> bool | None:
        """True/False as the study says; None: only where they matter (decimated telemetry)."""
        og = self.options.optimise_gains
        return None if og is OptimiseGains.AUTO else og is OptimiseGains.YES

    @property
    def robust_scales(self) -> tuple[float, ...]:
        """Multipliers of every noise sigma the criterion is averaged or maximised over (empty = nominal only)."""
        return tuple(self.options.robust_noise_scales)

    @property
    def robust_mode(self) -> RobustMode:
        """How the criterion combines over :attr:`scenarios`: ``design.robust``, else ``design.robust_mode``."""
        return self.options.robust if self.options.robust is not None else self.options.robust_mode

    @property
    def scenarios(self) -> tuple[Scenario, ...]:
        """The weighted models the criterion combines (:mod:`calibopt.design.scenarios`): those of
        ``design.uncertain`` with ``design.robust``, or the noise multipliers of ``design.robust_noise_scales``
        (equal weights), or the declared model alone."""
        if self.options.robust is not None:
            return scenario_set(self.options.robust, self.options.uncertain, self.scale_factor_prior, self.seed)
        if self.robust_scales:
            return tuple(Scenario(noise_scale=float(k), weight=1.0 / len(self.robust_scales))
                         for k in self.robust_scales)
        return (NOMINAL,)

    def nominal(self) -> DesignProblem:
        """This problem for the declared model alone (what a robust design is compared with)."""
        return self.with_options(robust=None, uncertain=Uncertainty(), robust_noise_scales=())

    @property
    def data_gaps_s(self) -> tuple[tuple[float, float], ...]:
        """Windows ``(start, end)`` [s] from the window's start where the Earth sensor is blind."""
        return tuple((float(a), float(b)) for a, b in self.options.data_gaps_s)

    @property
    def keep_out_yaw_rad(self) -> tuple[tuple[float, float], ...]:
        """Yaw ranges ``(from, width)`` [rad] where no stop may sit."""
        return tuple((float(a), float(w)) for a, w in self.options.keep_out_yaw_rad)

    @property
    def keep_out_slews(self) -> bool:
        """Slews may not pass through the keep-out ranges either (they turn the other way round)."""
        return bool(self.options.keep_out_slews) and bool(self.options.keep_out_yaw_rad)

    def keeps_out(self, design: Design) -> bool:
        """No stop of ``design`` in a keep-out range and, with :attr:`keep_out_slews`, no slew through one."""
        return not stops_in_keep_out(design.yaw_rad, self.keep_out_yaw_rad) and not (
            self.keep_out_slews and slews_in_keep_out(design, self.keep_out_yaw_rad))

    def slew_arc(self) -> tuple[float, float]:
        """With :attr:`keep_out_slews`: the allowed yaw interval ``[lo, hi]`` [rad, unwrapped] holding the entry
        attitude; every stop, and the exit attitude, lie in it (a slew out of it passes a keep-out either way)."""
        s = 0.0 if self.start_yaw_rad is None else float(self.start_yaw_rad)
        s = math.remainder(s, 2 * math.pi)
        for a, b in allowed_intervals(self.keep_out_yaw_rad, -3 * math.pi, 5 * math.pi):
            if a - 1e-9 <= s <= b + 1e-9 and b - a < 2 * math.pi:
                return a, b
        raise DesignError("the entry attitude lies inside a keep-out range (design.keep_out_slews)")

    @property
    def slew_robust(self) -> bool:
        """Keep the stops-only expected error per axis no worse than the four-position maneuver's."""
        return bool(self.options.slew_robust)

    def design(self, yaw_rad, dwell_s, gains, label: str = "") -> Design:
        """A :class:`Design` of this problem (its slew rate, entry and exit attitudes)."""
        d = Design(tuple(map(float, yaw_rad)), tuple(map(float, dwell_s)), tuple(map(float, gains)),
                   self.slew_rate_rad_s, label, self.start_yaw_rad, self.end_yaw_rad,
                   slew_acceleration_rad_s2=self.slew_acceleration_rad_s2)
        return routed(d, self.keep_out_yaw_rad) if self.keep_out_slews else d

    @property
    def S(self) -> np.ndarray:
        return steady_error_map(self.operational_gains, self.w0_rad_s)

    @property
    def W(self) -> np.ndarray:
        return np.diag(self.axis_weights)

    @property
    def gains_matter(self) -> bool:
        return self.noise.telemetry_every > 1

    def info_fn(self, n: int, gains_free: bool, scenario: Scenario = NOMINAL) -> ca.Function:
        """The design model's information of ``n`` stops in ``scenario`` (built once per full set of its inputs)."""
        return self.model.info_fn(self, n, gains_free, scenario)

    def model_informations(self, n: int, gains_free: bool, scenarios: list[Scenario], args) -> list:
        """The design model's information of ``n`` stops (5 x 5, CasADi expressions of ``args``: psi, dwell, gains,
        t_first) in each of ``scenarios``: one raw information and each model's noise multiplier and scale-factor
        prior applied to it (:func:`calibopt.design.information.scenario_marginals`), where the information model
        has it and there are several; else each model's own function."""
        raw = getattr(self.model, "raw_info_fn", None)
        if raw is None or len(scenarios) < 2:
            return [self.info_fn(n, gains_free, sc)(*args) for sc in scenarios]
        scales = [(sc.noise_scale, sc.scale_factor_sigma(self.scale_factor_prior)) for sc in scenarios]
        with_sf = any(sf > 0 for _, sf in scales)
        return scenario_marginals(raw(self, n, gains_free, with_sf)(*args), scales, with_sf)

    def n_rk(self, n: int) -> int:
        """Sub-steps per stop of the continuous model: at most about 30 s each, so the lumped measurement updates
        stay accurate."""
        return int(min(200, max(16, math.ceil(self.t_max_s / n / 30.0))))

    def stops_fn(self, n: int) -> ca.Function:
        """The stops-only information model of ``n`` stops."""
        return self.model.stops_fn(self, n)

    def stops_excess_model(self, design: Design) -> np.ndarray:
        """Per-axis expected squared error [rad^2] of the stops alone, by the design model."""
        info = np.array(self.stops_fn(len(design.yaw_rad))(design.yaw_rad, design.dwell_s, design.entry_slew_s))
        return _axis_excess(info, self.S)

    def stops_excess(self, design: Design) -> np.ndarray:
        """Per-axis expected squared error [rad^2] of the stops alone, exact; infinite where the estimator would
        refuse the design's telemetry (a stop left with too few samples by a data gap)."""
        try:
            return self.model.stops_excess(self, design)
        except TelemetryError:
            return np.full(3, math.inf)

    @functools.cached_property
    def stops_reference(self) -> np.ndarray:
        """The stops-only per-axis expected squared error [rad^2] of :attr:`reference` (default the four-position
        maneuver; design model)."""
        if self.stops_bound is not None:
            return self.stops_bound
        return self.stops_excess_model(four_position_design(self) if self.reference is None else self.reference)

    def four_position(self) -> Design:
        """The four-position maneuver filling the budget as flown."""
        return self.model.four_position(self)

    def slew_robust_reference(self) -> Design:
        """The maneuver of the stops-only bound as flown (:attr:`reference`, else :meth:`four_position`)."""
        return self.four_position() if self.reference is None else self.reference

    def combine(self, values: list[float]) -> float:
        """The criterion over :attr:`scenarios` from its value in each: the maximum (``worst``), else the weighted
        mean (the expectation over the prior; the mean over listed noise multipliers)."""
        if self.robust_mode is RobustMode.WORST:
            return float(max(values))
        return float(sum(sc.weight * v for sc, v in zip(self.scenarios, values, strict=True)))

    def scenario_values(self, design: Design) -> list[float]:
        """The exact criterion of ``design`` in each of :attr:`scenarios` (infinite where the estimator would refuse
        the design's telemetry)."""
        try:
            return [self.value(info) for info in self.exact_all(design, self.scenarios)]
        except TelemetryError:
            return [math.inf] * len(self.scenarios)

    def score(self, design: Design) -> float:
        """The exact criterion of ``design`` (combined over the scenarios of a robust design); infinite where the
        estimator would refuse the design's telemetry (a stop left with too few samples by a data gap)."""
        return self.combine(self.scenario_values(design))

    def value(self, info: np.ndarray) -> float:
        return criterion_value(info, self.criterion, self.S, self.W, self.w0_rad_s)

    def exact(self, design: Design, scenario: Scenario = NOMINAL) -> np.ndarray:
        """The exact information of ``design`` in ``scenario``."""
        return self.model.exact(self, design, scenario)

    def exact_all(self, design: Design, scenarios: tuple[Scenario, ...]) -> list[np.ndarray]:
        """:meth:`exact` in each of ``scenarios`` (one filter pass per loop where the information model can)."""
        fn = getattr(self.model, "exact_all", None)
        if fn is None:
            return [self.exact(design, sc) for sc in scenarios]
        return fn(self, design, scenarios)

    def finalised(self, design: Design) -> Design:
        return self.model.finalised(self, design)

    def duration_s(self, design: Design) -> float:
        return self.model.duration_s(self, design)
