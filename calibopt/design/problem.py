"""The optimal-design problem: :class:`DesignProblem` (everything the optimiser needs, SI units) and its cached
information models (:mod:`calibopt.design.information`)."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace
from typing import Any

import casadi as ca
import numpy as np

from calibopt.choices import Criterion, RobustMode
from calibopt.design.criteria import criterion_value
from calibopt.design.information import (
    NoiseDensities,
    information_function,
    steady_error_map,
    stops_only_information_function,
)
from calibopt.design.maneuvers import (
    Design,
    _axis_excess,
    _scaled,
    exact_information,
    finalise,
    four_position_design,
    window_s,
)
from calibopt.sections import DesignOptions, default_of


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
