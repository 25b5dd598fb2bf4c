"""The schema of a study file: every section, key, unit and default (``docs/study-format.md`` documents each;
a test keeps the two equal)."""

from __future__ import annotations

import math
from typing import Any

from calibopt.choices import (
    Backend,
    Criterion,
    Loss,
    Method,
    OptimiseGains,
    RobustMode,
    SlewDirection,
    SlewHandling,
    values,
)
from calibopt.config.fields import (
    _ANGLE,
    _D,
    _RATE,
    Choice,
    Flag,
    Num,
    NumList,
    Quantity,
    Text,
    TextList,
    TextMap,
    UtcWindows,
    Windows,
    YawRanges,
    _at_least,
    _non_negative,
    _positive,
)
from calibopt.model.gyrocompass import Kinematics, Stabilisation
from calibopt.model.names import AXES
from calibopt.model.orbit import Gravity, OnboardRateMode
from calibopt.sections import (
    SEED_PROBLEM,
    CalibrationOptions,
    DesignOptions,
    EstimationOptions,
    LoopSpec,
    Maneuver,
    MonteCarloOptions,
    SimulationOptions,
    default_of,
    seed_ok,
)
from calibopt.units import ARW_UNITS, RRW_UNITS


def _seed(v: float) -> str | None:
    """A seed of the counter-based generators (:func:`calibopt.sections.seed_ok`)."""
    return None if seed_ok(v) else SEED_PROBLEM


def _percent_off(v: float) -> str | None:
    return None if 0 < v < 100 else "must be > 0 and < 100 (percent)"


def _inclination(v: float) -> str | None:
    return None if 0.0 <= v <= math.pi else "must be from 0 to 180 deg"


#: ``stabilisation.mode`` of a loop given by its natural frequency and damping (mapped onto ``finite``).
SECOND_ORDER = "second_order"

SCHEMA: dict[str, Any] = {
    "name": Text(),
    "description": Text(""),
    "seed": Num(default=0, integer=True, check=_seed),
    "orbit": {
        "w0_rad_s": Num(check=_positive, doc="orbital rate (the mean motion of an eccentric orbit)"),
        "altitude_km": Num(check=_positive, doc="circular orbit altitude (semi-major axis less R_E if eccentric)"),
        "eccentricity": Num(check=_at_least(0.0, 0.5)),
        "argument_of_perigee": Quantity(_ANGLE, default=None),
        "mean_anomaly_at_t0": Quantity(_ANGLE, default=None),
        "tle": TextList(2, "tle: ['1 25544U ...', '2 25544 ...']"),
        # the real Earth (docs/physics.md, "The real Earth"): J2 from osculating elements at t = 0, an OMM by SGP4,
        # or the spacecraft's own ephemeris
        "gravity": Choice(values(Gravity), None),
        "inclination": Quantity(_ANGLE, default=None, check=_inclination),
        "raan": Quantity(_ANGLE, default=None),
        "argument_of_latitude_at_t0": Quantity(_ANGLE, default=None),
        "omm": Text(None),
        "ephemeris": Text(None),
        "t0_utc": Text(None),
    },
    "gyrocompass": {
        "gains": {
            "k1": Num(required=True, check=_positive),
            "k2": Num(required=True, check=_positive),
            "k3": Num(required=True, check=_positive),
        },
        "onboard_orbital_rate": Quantity(_RATE, default=None, check=_positive),
        "onboard_orbital_rate_mode": Choice(values(OnboardRateMode), default_of(LoopSpec, "onboard_rate_mode").value),
        "onboard_kinematics": Choice(values(Kinematics), default_of(LoopSpec, "onboard_kinematics").value),
        "stabilisation": {
            "mode": Choice((*values(Stabilisation), SECOND_ORDER), default_of(LoopSpec, "stabilisation").value),
            # finite: defaults from LoopSpec (2 s, 0.2 1/s); second_order: both required
            "time_constant_s": Num(check=_positive),
            "attitude_gain_1_s": Num(check=_positive),
            "natural_frequency_rad_s": Num(check=_positive),
            "damping": Num(check=_positive),
        },
    },
    "errors": {
        "ehs": {
            "mount_roll": Quantity(_ANGLE),
            "mount_yaw": Quantity(_ANGLE),
            "mount_pitch": Quantity(_ANGLE),
            "bias_roll": Quantity(_ANGLE),
            "bias_pitch": Quantity(_ANGLE),
        },
        "gyro": {
            **{f"misalignment_{a}": Quantity(_ANGLE) for a in "xyz"},
            **{f"drift_{a}": Quantity(_RATE) for a in "xyz"},
            **{f"scale_factor_{a}_ppm": Num(default=0.0) for a in "xyz"},
        },
        "initial_attitude": {a: Quantity(_ANGLE) for a in ("roll", "yaw", "pitch")},
    },
    "noise": {
        "ehs_sample_period_s": Num(check=_positive),
        "ehs_white": Quantity(_ANGLE, check=_positive),
        "ehs_markov": Quantity(_ANGLE, check=_positive),
        "ehs_markov_time_s": Num(check=_positive),
        "ehs_periodic": {
            "roll": Quantity(_ANGLE, check=_non_negative),
            "pitch": Quantity(_ANGLE, check=_non_negative),
            "roll_phase": Quantity(_ANGLE),
            "pitch_phase": Quantity(_ANGLE),
            "harmonic": Num(default=1, integer=True, check=_positive),
            "arg_latitude_at_t0": Quantity(_ANGLE),
        },
        "gyro_white": Quantity(_RATE, check=_positive),
        "gyro_arw": Quantity(ARW_UNITS, check=_positive),
        "gyro_bias_markov": Quantity(_RATE, check=_positive),
        "gyro_bias_markov_time_s": Num(check=_positive),
        "gyro_bias_random_walk": Quantity(RRW_UNITS, check=_positive),
        # datasheet terms (converted to the model terms above; see docs/study-format.md)
        "gyro_bias_instability": Quantity(_RATE, check=_positive),
        "gyro_bias_instability_averaging_time_s": Num(check=_positive),
        "ehs_accuracy": Quantity(_ANGLE, check=_positive),
        "ehs_accuracy_sigma_level": Num(default=1.0, check=_positive),
        "ehs_sample_rate_hz": Num(check=_positive),
        "gyro": {
            "arw": Quantity(ARW_UNITS, check=_positive),
            "bias_instability": Quantity(_RATE, check=_positive),
            "bias_instability_averaging_time_s": Num(check=_positive),
        },
        "ehs": {
            "accuracy": Quantity(_ANGLE, check=_positive),
            "accuracy_sigma_level": Num(check=_positive),
            "sample_rate_hz": Num(check=_positive),
        },
    },
    "estimation": {
        "loss": Choice(values(Loss), _D(EstimationOptions, "loss")),
        "huber_threshold_sigma": Num(default=_D(EstimationOptions, "huber_threshold_sigma"), check=_positive),
        "max_iterations": Num(default=_D(EstimationOptions, "max_iterations"), integer=True, check=_positive),
        "scale_factor_prior_ppm": Num(check=_positive),
        "gyro_scale_factor_ppm": NumList(check=_positive, or_scalar=True, length=3),
        "gyro_misalignment": Quantity(_ANGLE, default=None, check=_non_negative),
        "fit_stabilisation": Flag(_D(EstimationOptions, "fit_stabilisation")),
        "stabilisation_prior_percent": Num(default=100 * _D(EstimationOptions, "stabilisation_prior"),
                                           check=_at_least(0.1, 100.0)),
        "slews": Choice(values(SlewHandling), _D(EstimationOptions, "slews")),
        "bounds": {
            "ehs_roll": Quantity(_ANGLE, default=None, check=_positive),
            "ehs_pitch": Quantity(_ANGLE, default=None, check=_positive),
            **{f"gyro_drift_{a}": Quantity(_RATE, default=None, check=_positive) for a in "xyz"},
        },
    },
    "maneuver": {
        "stops": Quantity(_ANGLE, default=None, many=True, records={
            "yaw": Quantity(_ANGLE, default=None, required=True),
            "dwell_s": Num(required=True, check=_positive),
            "gains": {k: Num(check=_positive) for k in ("k1", "k2", "k3")},
            "direction": Choice(values(SlewDirection), SlewDirection.SHORTEST.value),
        }),
        "dwell_s": Num(check=_positive),
        "slew_rate": Quantity({"rad_s": 1.0, "deg_s": math.pi / 180}, default=_D(Maneuver, "slew_rate_rad_s"),
                               check=_positive),
        "slew_acceleration": Quantity({"rad_s2": 1.0, "deg_s2": math.pi / 180}, default=None, check=_positive),
        "start_yaw": Quantity(_ANGLE, default=None),
        "end_yaw": Quantity(_ANGLE, default=None),
        "start_utc": Text(None),
        "exit_direction": Choice(values(SlewDirection), SlewDirection.SHORTEST.value),
    },
    "calibration": {
        "method": Choice(values(Method), _D(CalibrationOptions, "method")),
        "passes": Num(default=_D(CalibrationOptions, "passes"), integer=True, check=_at_least(1)),
        "window_s": Num(check=_positive),
        "verify_s": Num(default=_D(CalibrationOptions, "verify_s"), check=_positive),
    },
    "priors": {
        "ehs_bias": Quantity(_ANGLE, check=_non_negative),
        "ehs_mount": Quantity(_ANGLE, check=_non_negative),
        "gyro_misalignment": Quantity(_ANGLE, check=_non_negative),
        "gyro_drift": Quantity(_RATE, check=_non_negative),
        "initial_attitude": Quantity(_ANGLE, check=_non_negative),
        "gyro_scale_factor_ppm": Num(default=0.0, check=_non_negative),
    },
    "design": {
        "t_max_s": Num(check=_positive),
        "min_dwell_s": Num(default=_D(DesignOptions, "min_dwell_s"), check=_positive),
        "n_stops_min": Num(default=_D(DesignOptions, "n_stops_min"), integer=True, check=_at_least(2)),
        "n_stops_max": Num(default=_D(DesignOptions, "n_stops_max"), integer=True, check=_at_least(2, 12)),
        "criterion": Choice(values(Criterion), _D(DesignOptions, "criterion")),
        "axis_weights": {ax: Num(default=w, check=_non_negative)
                         for ax, w in zip(AXES, _D(DesignOptions, "axis_weights"))},
        "starts_per_n": Num(default=_D(DesignOptions, "starts_per_n"), integer=True, check=_positive),
        "optimise_gains": Choice(values(OptimiseGains), _D(DesignOptions, "optimise_gains")),
        "zeta_min": Num(default=_D(DesignOptions, "zeta_min"), check=_positive),
        "pareto_t_max": Quantity({"s": 1.0}, default=None, many=True, check=_positive),
        "robust_noise_scales": NumList(check=_positive),
        "robust_mode": Choice((RobustMode.AVERAGE.value, RobustMode.WORST.value), _D(DesignOptions, "robust_mode")),
        # plan for what the team does not know yet (calibopt.design.scenarios)
        "robust": Choice((RobustMode.EXPECTED.value, RobustMode.WORST.value), None),
        "uncertain": {
            "noise_scale": NumList(check=_positive, length=2),
            "gyro_scale_factor_ppm": Num(default=None, check=_positive),
            "loop_natural_frequency_percent": Num(default=None, check=_percent_off),
            "loop_damping_percent": Num(default=None, check=_percent_off),
        },
        "slew_robust": Flag(default=_D(DesignOptions, "slew_robust")),
        "requirement": Quantity(_ANGLE, default=None, check=_positive),
        "data_gaps_s": Windows(),
        "data_gaps_utc": UtcWindows(),
        "keep_out_yaw_deg": YawRanges(),
        "keep_out_slews": Flag(default=_D(DesignOptions, "keep_out_slews")),
    },
    "monte_carlo": {
        "draws": Num(default=_D(MonteCarloOptions, "draws"), integer=True, check=_at_least(2)),
        "seed": Num(integer=True, check=_seed),
        "chunk": Num(default=_D(MonteCarloOptions, "chunk"), integer=True, check=_positive),
    },
    "telemetry": {
        "columns": TextMap(),
        "units": TextMap(or_text=True),
        "time_tolerance_s": Num(check=_non_negative),
        "time_scale": Choice(("utc", "tai", "gps"), None),
    },
    "simulation": {
        "dt_s": Num(default=None, check=_positive),  # None: from the sensor's sample period (builders)
        "telemetry_every": Num(default=_D(SimulationOptions, "telemetry_every"), integer=True, check=_at_least(1)),
        "backend": Choice(values(Backend), _D(SimulationOptions, "backend")),
        "record_every": Num(default=_D(SimulationOptions, "record_every"), integer=True, check=_at_least(1)),
    },
}
