"""Study files (YAML): the one place that reads them, checks them and converts units.

Quantities carry their unit in the key: angles end in ``_rad``, ``_deg``,
``_arcmin`` or ``_arcsec``; rates in ``_rad_s``, ``_deg_s``, ``_deg_h`` or
``_arcsec_s``. Everything past this module is in rad, rad/s and s. Errors name
the YAML path and say how to fix it (:class:`calibopt.errors.ConfigError`).
See ``docs/study-format.md`` for every field.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from enum import Enum
from pathlib import Path
from typing import Any

import yaml

from calibopt.choices import Backend, Loss, Method, OptimiseGains, RobustMode, SlewHandling, values
from calibopt.errors import ConfigError
from calibopt.model.gyrocompass import Stabilisation
from calibopt.model.names import AXES
from calibopt.model.orbit import MIN_PERIGEE_ALTITUDE_KM, OnboardRateMode, Orbit, orbit_from_tle
from calibopt.sections import (
    CalibrationOptions,
    DesignOptions,
    EstimationOptions,
    Gains,
    LoopSpec,
    Maneuver,
    MonteCarloOptions,
    Priors,
    SimulationOptions,
    Study,
    TelemetryOptions,
    default_of,
)
from calibopt.sim.noise import NoiseModel, PeriodicError
from calibopt.units import ANGLE_UNITS, ARW_UNITS, RATE_UNITS, RRW_UNITS, circular_orbit_rate_rad_s

#: ``stabilisation.mode`` of a loop given by its natural frequency and damping (mapped onto ``finite``).
SECOND_ORDER = "second_order"

# --------------------------------------------------------------------------- field kinds


@dataclass(frozen=True)
class Num:
    """A plain number; ``check`` returns an error text or None."""

    default: Any = None
    required: bool = False
    check: Callable[[float], str | None] | None = None
    integer: bool = False
    doc: str = ""


@dataclass(frozen=True)
class Quantity:
    """A number whose key ends in a unit suffix of ``units`` (converted to SI)."""

    units: dict[str, float]
    default: float | None = 0.0
    required: bool = False
    check: Callable[[float], str | None] | None = None
    many: bool = False  # a list of values
    #: the key without a unit suffix takes a list of mappings of this schema instead (per-stop records)
    records: dict[str, Any] | None = None


@dataclass(frozen=True)
class NumList:
    """A list of plain numbers, each checked; ``or_scalar``: one number stands for all ``length`` of them."""

    check: Callable[[float], str | None] | None = None
    or_scalar: bool = False
    length: int | None = None


@dataclass(frozen=True)
class Choice:
    options: tuple[str, ...]
    default: str


@dataclass(frozen=True)
class Text:
    default: str | None = None


@dataclass(frozen=True)
class TextList:
    """A list of ``length`` texts (``orbit.tle``: the two lines of a two-line element set)."""

    length: int
    example: str = ""


@dataclass(frozen=True)
class Flag:
    """true or false."""

    default: bool = False


@dataclass(frozen=True)
class TextMap:
    """A mapping of names to text (``telemetry.columns``); ``or_text``: a single text is accepted too."""

    or_text: bool = False


def _positive(v: float) -> str | None:
    return None if v > 0 else "must be > 0"


def _non_negative(v: float) -> str | None:
    return None if v >= 0 else "must be >= 0"


def _at_least(lo: float, hi: float | None = None) -> Callable[[float], str | None]:
    """A check ``lo <= v`` (``<= hi`` when given)."""
    def check(v: float) -> str | None:
        if hi is None:
            return None if v >= lo else f"must be >= {lo:g}"
        return None if lo <= v <= hi else f"must be {lo:g}..{hi:g}"
    return check


_ANGLE, _RATE = ANGLE_UNITS, RATE_UNITS


def _D(cls: type, name: str) -> Any:
    """A section default as the YAML spells it (an Enum by its value)."""
    v = default_of(cls, name)
    return v.value if isinstance(v, Enum) else v


SCHEMA: dict[str, Any] = {
    "name": Text(),
    "description": Text(""),
    "seed": Num(default=0, integer=True, check=_non_negative),
    "orbit": {
        "w0_rad_s": Num(check=_positive, doc="orbital rate (the mean motion of an eccentric orbit)"),
        "altitude_km": Num(check=_positive, doc="circular orbit altitude (semi-major axis less R_E if eccentric)"),
        "eccentricity": Num(check=_at_least(0.0, 0.5)),
        "argument_of_perigee": Quantity(_ANGLE, default=None),
        "mean_anomaly_at_t0": Quantity(_ANGLE, default=None),
        "tle": TextList(2, "tle: ['1 25544U ...', '2 25544 ...']"),
    },
    "gyrocompass": {
        "gains": {
            "k1": Num(required=True, check=_positive),
            "k2": Num(required=True, check=_positive),
            "k3": Num(required=True, check=_positive),
        },
        "onboard_orbital_rate": Quantity(_RATE, default=None, check=_positive),
        "onboard_orbital_rate_mode": Choice(values(OnboardRateMode), default_of(LoopSpec, "onboard_rate_mode").value),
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
        }),
        "dwell_s": Num(check=_positive),
        "slew_rate": Quantity({"rad_s": 1.0, "deg_s": math.pi / 180}, default=_D(Maneuver, "slew_rate_rad_s"),
                               check=_positive),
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
        "criterion": Choice(("expected_error", "A", "D", "E", "modified_E"), _D(DesignOptions, "criterion")),
        "axis_weights": {ax: Num(default=w, check=_non_negative)
                         for ax, w in zip(AXES, _D(DesignOptions, "axis_weights"))},
        "starts_per_n": Num(default=_D(DesignOptions, "starts_per_n"), integer=True, check=_positive),
        "optimise_gains": Choice(values(OptimiseGains), _D(DesignOptions, "optimise_gains")),
        "zeta_min": Num(default=_D(DesignOptions, "zeta_min"), check=_positive),
        "pareto_t_max": Quantity({"s": 1.0}, default=None, many=True, check=_positive),
        "robust_noise_scales": NumList(check=_positive),
        "robust_mode": Choice(values(RobustMode), _D(DesignOptions, "robust_mode")),
        "slew_robust": Flag(default=_D(DesignOptions, "slew_robust")),
    },
    "monte_carlo": {
        "draws": Num(default=_D(MonteCarloOptions, "draws"), integer=True, check=_at_least(2)),
        "seed": Num(integer=True, check=_non_negative),
        "chunk": Num(default=_D(MonteCarloOptions, "chunk"), integer=True, check=_positive),
    },
    "telemetry": {
        "columns": TextMap(),
        "units": TextMap(or_text=True),
        "time_tolerance_s": Num(check=_non_negative),
    },
    "simulation": {
        "dt_s": Num(default=_D(SimulationOptions, "dt_s"), check=_positive),
        "telemetry_every": Num(default=_D(SimulationOptions, "telemetry_every"), integer=True, check=_at_least(1)),
        "backend": Choice(values(Backend), _D(SimulationOptions, "backend")),
        "record_every": Num(default=_D(SimulationOptions, "record_every"), integer=True, check=_at_least(1)),
    },
}


def _short(value: Any) -> str:
    """A value for an error message: its repr, cut to a readable length (a YAML alias bomb stays one line)."""
    import reprlib

    r = reprlib.Repr()
    r.maxstring, r.maxother, r.maxlist, r.maxdict, r.maxlevel = 60, 60, 6, 6, 3
    return r.repr(value)


def _number(value: Any, path: str, integer: bool) -> float:
    if isinstance(value, str):
        try:
            float(value)
        except ValueError:
            pass
        else:  # YAML 1.1 reads 1e-3 or 1.0e6 (no sign in the exponent) as text
            raise ConfigError(path, f"expected a number, got the text {value!r}",
                              "YAML reads exponents without a sign as text: write 1.0e+6, 1.0e-3 or 0.001")
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        kind = "an integer" if integer else "a number"
        raise ConfigError(path, f"expected {kind}, got {_short(value)}", f"write {path.rsplit('.', 1)[-1]}: <{kind}>")
    if integer and (isinstance(value, float) and not value.is_integer()):
        raise ConfigError(path, f"expected an integer, got {_short(value)}", "use a whole number")
    if not math.isfinite(value):
        raise ConfigError(path, f"must be finite, got {_short(value)}", "use a finite number")
    return int(value) if integer else float(value)


def _match_quantity(key: str, spec: dict[str, Any]) -> tuple[str, float] | None:
    for base, kind in spec.items():
        if isinstance(kind, Quantity) and key.startswith(base + "_"):
            factor = kind.units.get(key[len(base) + 1:])
            if factor is not None:
                return base, factor
    return None


def _parse(data: Any, spec: dict[str, Any], path: str) -> dict[str, Any]:
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(path or "<top>", f"expected a mapping of keys, got {type(data).__name__}",
                          "indent the fields under this key")
    out: dict[str, Any] = {}
    seen_units: dict[str, str] = {}
    for key, value in data.items():
        p = f"{path}.{key}" if path else str(key)
        kind = spec.get(key)
        if isinstance(kind, Quantity) and kind.records is not None:
            if not isinstance(value, list) or not value or not all(isinstance(r, dict) for r in value):
                raise ConfigError(p, f"expected a list of stops, got {_short(value)}",
                                  f"write {key}: [{{yaw_deg: 0, dwell_s: 600}}, {{yaw_deg: 90, dwell_s: 600}}] "
                                  f"or {key}_deg: [0, 90] with dwell_s")
            if key in seen_units:
                raise ConfigError(p, f"{key} is given twice ({seen_units[key]} and {key})", "keep one form")
            seen_units[key] = str(key)
            out[key] = [_parse(r, kind.records, f"{p}[{i}]") for i, r in enumerate(value)]
        elif isinstance(kind, dict):
            out[key] = _parse(value, kind, p)
        elif isinstance(kind, Num):
            if value is None and (kind.default is not None or kind.required):
                raise ConfigError(p, "is empty (null)", f"give a value, or remove {key} for its default"
                                  + (f" ({kind.default:g})" if kind.default is not None else ""))
            out[key] = None if value is None else _number(value, p, kind.integer)
            if out[key] is not None and kind.check and (msg := kind.check(out[key])):
                raise ConfigError(p, f"{msg}, got {_short(value)}", "see docs/study-format.md")
        elif isinstance(kind, NumList):
            if kind.or_scalar and not isinstance(value, list):
                value = [value] * (kind.length or 1)
            if kind.length is not None and isinstance(value, list) and len(value) != kind.length:
                raise ConfigError(p, f"expected one number or {kind.length} (x, y, z), got {_short(value)}",
                                  f"write {key}: 200 or {key}: [200, 150, 250]")
            if not isinstance(value, list) or not value:
                raise ConfigError(p, f"expected a non-empty list of numbers, got {_short(value)}",
                                  f"write {key}: [0.5, 1, 2]")
            out[key] = [_number(x, f"{p}[{i}]", False) for i, x in enumerate(value)]
            for x in out[key]:
                if kind.check and (msg := kind.check(x)):
                    raise ConfigError(p, f"{msg}, got {_short(x)}")
        elif isinstance(kind, Choice):
            if value not in kind.options:
                raise ConfigError(p, f"must be one of {', '.join(kind.options)}, got {_short(value)}")
            out[key] = value
        elif isinstance(kind, TextList):
            if not (isinstance(value, list) and len(value) == kind.length and all(isinstance(x, str) for x in value)):
                raise ConfigError(p, f"expected a list of {kind.length} texts, got {_short(value)}",
                                  f"write {kind.example}" if kind.example else "quote each line")
            out[key] = list(value)
        elif isinstance(kind, Flag):
            if not isinstance(value, bool):
                raise ConfigError(p, f"expected true or false, got {_short(value)}", f"write {key}: true")
            out[key] = value
        elif isinstance(kind, TextMap):
            if kind.or_text and isinstance(value, str):
                out[key] = value
            elif isinstance(value, dict) and value and all(isinstance(k, str) and isinstance(x, str)
                                                           for k, x in value.items()):
                out[key] = dict(value)
            else:
                example = "{t_s: time_s, psi_p: yaw_deg, eps: roll_arcsec}" if key == "columns" else "deg"
                raise ConfigError(p, f"expected a mapping of names to text, got {_short(value)}",
                                  f"write {key}: {example}")
        elif isinstance(kind, Text):
            if not isinstance(value, str):
                raise ConfigError(p, f"expected text, got {_short(value)}", "quote the value")
            if any(ord(c) < 32 and c not in "\n\t" for c in value):
                raise ConfigError(p, f"contains control characters: {_short(value)}", "use printable text")
            out[key] = value
        elif (m := _match_quantity(str(key), spec)) is not None:
            base, factor = m
            q: Quantity = spec[base]
            if base in seen_units:
                raise ConfigError(p, f"{base} is given twice ({seen_units[base]} and {key})", "keep one unit")
            seen_units[base] = str(key)
            values = value if q.many else [value]
            if q.many and not isinstance(value, list):
                raise ConfigError(p, f"expected a list, got {_short(value)}", f"write {key}: [0, 90, 180, 270]")
            conv = [_number(v, f"{p}[{i}]" if q.many else p, False) * factor for i, v in enumerate(values)]
            for v in conv:
                if q.check and (msg := q.check(v)):
                    raise ConfigError(p, f"{msg}, got {_short(value)}")
            out[base] = conv if q.many else conv[0]
        else:
            raise ConfigError(p, "unknown key", _suggest(str(key), spec))
    for key, kind in spec.items():
        p = f"{path}.{key}" if path else key
        if key in out:
            continue
        if isinstance(kind, dict):
            out[key] = _parse({}, kind, p)
        elif getattr(kind, "required", False):
            unit_hint = f"_<unit> with unit one of {', '.join(kind.units)}" if isinstance(kind, Quantity) else ""
            raise ConfigError(p, "is required", f"add {key}{unit_hint}")
        else:
            out[key] = getattr(kind, "default", None)
    return out


def _suggest(key: str, spec: dict[str, Any]) -> str:
    names = []
    for k, v in spec.items():
        names.append(f"{k}_<{'|'.join(v.units)}>" if isinstance(v, Quantity) else k)
    return "known keys here: " + ", ".join(names)


# --------------------------------------------------------------------------- typed study


def _estimation(e: dict[str, Any]) -> EstimationOptions:
    b = e["bounds"]
    bounds = {"ehs_roll_rad": b["ehs_roll"], "ehs_pitch_rad": b["ehs_pitch"],
              **{f"gyro_drift_{a}_rad_s": b[f"gyro_drift_{a}"] for a in "xyz"}}
    sf = e["scale_factor_prior_ppm"]
    if e["gyro_scale_factor_ppm"] is not None:
        if sf is not None:
            raise ConfigError("estimation.gyro_scale_factor_ppm", "is given beside scale_factor_prior_ppm",
                              "keep gyro_scale_factor_ppm (one value, or [x, y, z])")
        sf = tuple(e["gyro_scale_factor_ppm"])
        sf = sf[0] if len(set(sf)) == 1 else sf
    return EstimationOptions(fit_stabilisation=e["fit_stabilisation"],
                             stabilisation_prior=e["stabilisation_prior_percent"] / 100.0,
                             loss=Loss(e["loss"]), huber_threshold_sigma=e["huber_threshold_sigma"],
                             max_iterations=e["max_iterations"], bounds=bounds, slews=SlewHandling(e["slews"]),
                             scale_factor_prior=None if sf is None else (
                                 tuple(x * 1e-6 for x in sf) if isinstance(sf, tuple) else sf * 1e-6))


#: Peak of the Allan deviation of a first-order Gauss-Markov process, as a fraction of its sigma, and the
#: averaging time of the peak in correlation times: adev^2(tau) = (2 s^2 T / tau) [1 - T/(2 tau) (3 - 4 e^{-tau/T}
#: + e^{-2 tau/T})] (IEEE Std 952-1997, annex C) is largest at tau = 1.8926 T, where adev = 0.61736 s.
GM_ADEV_PEAK_RATIO = 0.6173642831444408
GM_ADEV_PEAK_TAU_RATIO = 1.8926177072461015
#: Averaging time of the Allan-deviation floor when a datasheet's bias instability comes without one [s].
DEFAULT_BIAS_INSTABILITY_AVERAGING_TIME_S = 300.0


def _datasheet(n: dict[str, Any]) -> dict[str, Any]:
    """The datasheet terms of the ``noise`` section (flat ``gyro_bias_instability_<rate>`` or nested
    ``gyro: {bias_instability_<rate>}``, ``ehs: {accuracy_<angle>, sample_rate_hz}``) as model terms.

    * gyro ARW: the model's angle random walk as it is;
    * gyro bias instability ``B`` (the floor of the Allan deviation, as datasheets state it) at averaging time
      ``tau_B``: a Gauss-Markov rate error whose Allan deviation peaks there with that value,
      ``sigma = B / 0.61736``, ``T = tau_B / 1.8926``;
    * EHS accuracy ``A`` at ``accuracy_sigma_level`` sigma: white noise ``A / level`` per sample, one sample
      every ``1 / sample_rate_hz`` seconds.
    """
    out = dict(n)

    def one(flat: str, group: str, key: str, zero: Any) -> Any:
        a, b = n.get(flat, zero), n[group][key]
        if a not in (zero, None) and b not in (zero, None):
            raise ConfigError(f"noise.{group}.{key}", f"is given twice (also as noise.{flat})", "keep one")
        return b if b not in (zero, None) else a

    arw = one("gyro_arw", "gyro", "arw", 0.0)
    bi = one("gyro_bias_instability", "gyro", "bias_instability", 0.0)
    bi_tau = one("gyro_bias_instability_averaging_time_s", "gyro", "bias_instability_averaging_time_s", None)
    acc = one("ehs_accuracy", "ehs", "accuracy", 0.0)
    level = n["ehs"]["accuracy_sigma_level"] or n["ehs_accuracy_sigma_level"]
    rate = one("ehs_sample_rate_hz", "ehs", "sample_rate_hz", None)
    out["gyro_arw"] = arw
    if bi:
        if n["gyro_bias_markov"] or n["gyro_bias_random_walk"]:
            raise ConfigError("noise.gyro_bias_instability", "is given beside gyro_bias_markov / "
                              "gyro_bias_random_walk", "give the bias term once: the datasheet value or the model")
        tau_b = bi_tau if bi_tau is not None else DEFAULT_BIAS_INSTABILITY_AVERAGING_TIME_S
        out["gyro_bias_markov"] = bi / GM_ADEV_PEAK_RATIO
        out["gyro_bias_markov_time_s"] = tau_b / GM_ADEV_PEAK_TAU_RATIO
    elif bi_tau is not None:
        raise ConfigError("noise.gyro_bias_instability_averaging_time_s", "is given without a bias instability",
                          "add gyro_bias_instability_deg_h, or remove the averaging time")
    if acc:
        if n["ehs_white"]:
            raise ConfigError("noise.ehs_accuracy", "is given beside ehs_white", "give the white noise once")
        out["ehs_white"] = acc / level
    if rate is not None:
        if n["ehs_sample_period_s"] is not None:
            raise ConfigError("noise.ehs_sample_rate_hz", "is given beside ehs_sample_period_s", "keep one")
        out["ehs_sample_period_s"] = 1.0 / rate
    return out


def _noise(n: dict[str, Any], dt_s: float) -> NoiseModel:
    """The ``noise`` section as a :class:`NoiseModel`; correlated terms need their time constants."""
    n = _datasheet(n)
    for sigma, tau in (("ehs_markov", "ehs_markov_time_s"), ("gyro_bias_markov", "gyro_bias_markov_time_s")):
        if n[sigma] and n[tau] is None:
            raise ConfigError(f"noise.{tau}", f"is required with noise.{sigma}_<unit>",
                              f"add {tau}: <correlation time in seconds>")
    ts = n["ehs_sample_period_s"]
    try:
        NoiseModel(ehs_sample_period_s=ts).steps_per_sample(dt_s)  # the one check of the sample period
    except ValueError:
        raise ConfigError("noise.ehs_sample_period_s", f"{ts} s is not a whole multiple of simulation.dt_s = {dt_s} s",
                          "make the EHS sample period a multiple of the integration step") from None
    per = n["ehs_periodic"]
    periodic = None
    if per["roll"] or per["pitch"]:
        periodic = PeriodicError(per["roll"], per["pitch"], per["roll_phase"], per["pitch_phase"],
                                 per["harmonic"], per["arg_latitude_at_t0"])
    return NoiseModel(
        ehs_sample_period_s=ts,
        ehs_white_rad=n["ehs_white"],
        ehs_markov_rad=n["ehs_markov"],
        ehs_markov_time_s=n["ehs_markov_time_s"] or math.inf,
        periodic=periodic,
        gyro_white_rad_s=n["gyro_white"],
        gyro_arw_rad_sqrt_s=n["gyro_arw"],
        gyro_bias_markov_rad_s=n["gyro_bias_markov"],
        gyro_bias_markov_time_s=n["gyro_bias_markov_time_s"] or math.inf,
        gyro_bias_random_walk_rad_s_sqrt_s=n["gyro_bias_random_walk"],
    )


def _maneuver(man: dict[str, Any], dt_s: float, window_s: float | None, need: bool) -> Maneuver:
    """The ``maneuver`` section: ``stops_<angle>`` + ``dwell_s``, or records ``stops: [{yaw_<angle>, dwell_s}]``."""
    stops = man["stops"]
    gains = None
    if stops and isinstance(stops[0], dict):
        if man["dwell_s"] is not None:
            raise ConfigError("maneuver.dwell_s", "is not used with per-stop records",
                              "give dwell_s in every stop of maneuver.stops, or use stops_deg with dwell_s")
        yaws = tuple(r["yaw"] for r in stops)
        dwells = tuple(r["dwell_s"] for r in stops)
        given = [r["gains"] for r in stops]
        for i, g in enumerate(given):
            if any(g[k] is not None for k in g) and not all(g[k] is not None for k in g):
                raise ConfigError(f"maneuver.stops[{i}].gains", "give all three of k1, k2, k3", "or leave gains out")
        if any(g["k1"] is not None for g in given):
            gains = tuple(Gains(g["k1"], g["k2"], g["k3"]) if g["k1"] is not None else None for g in given)
        paths = [f"maneuver.stops[{i}].dwell_s" for i in range(len(stops))]
    else:
        yaws = tuple(stops) if stops else None
        dwells = (man["dwell_s"],) * len(yaws) if yaws and man["dwell_s"] is not None else None
        paths = ["maneuver.dwell_s"] * (len(yaws) if yaws else 0)
    if need:
        if not yaws:
            raise ConfigError("maneuver.stops_deg", "no stops given",
                              "list the yaw stops, e.g. stops_deg: [0, 90, 180, 270], or maneuver.stops records")
        if dwells is None:
            raise ConfigError("maneuver.dwell_s", "is required", "add dwell_s: <seconds per stop>")
    for d, path in zip(dwells or (), paths):
        if d < 2 * dt_s:
            raise ConfigError(path, "is shorter than two time steps", "raise the dwell or lower simulation.dt_s")
        if need and window_s is not None and window_s > d:
            raise ConfigError("calibration.window_s", f"{window_s} s is longer than the dwell {d} s ({path})",
                              "use a window no longer than the shortest dwell")
    return Maneuver(yaws, dwells, man["slew_rate"], gains)


#: Largest |lambda| dt of the loop that RK4 integrates stably (its real-axis limit is 2.785).
RK4_STABLE_LAMBDA_DT = 2.5
#: Largest steady attitude error (and initial error) in the gyrocompass's domain [deg].
MAX_ATTITUDE_ERROR_DEG = 20.0
#: Largest Earth-sensor noise, 1 sigma per sample [deg].
MAX_EHS_NOISE_DEG = 5.0


def _check_physics(loop: LoopSpec, errors: dict[str, float], attitude: tuple[float, float, float],
                   noise: NoiseModel, dt_s: float) -> None:
    """Refuse a study the loop or the integrator cannot represent (it would give NaN, not an answer)."""
    import numpy as np

    from calibopt.model.gyrocompass import ERROR_NAMES
    from calibopt.model.linear import linearise

    for name in ("gyro_scale_factor_x", "gyro_scale_factor_y", "gyro_scale_factor_z"):
        if abs(errors.get(name, 0.0)) > 0.1:
            raise ConfigError(f"errors.gyro.{name[5:]}_ppm", f"{errors[name] * 1e6:g} ppm is not a scale-factor error "
                              "of a working gyro", "give it in ppm (200 ppm = 0.02 %)")
    g = loop.gains
    e = np.array([errors.get(n, 0.0) for n in ERROR_NAMES])
    for psi in np.linspace(0.0, math.pi, 7):
        lin = linearise(float(psi), g.k1, g.k2, g.k3, loop.w0_rad_s)
        lam = np.linalg.eigvals(lin.A)
        if lam.real.max() > 0:
            raise ConfigError("gyrocompass.gains", f"the loop is unstable with k1, k2, k3 = {g.k1:g}, {g.k2:g}, "
                              f"{g.k3:g} 1/s (eigenvalue {lam[np.argmax(lam.real)]:.3g} 1/s at yaw "
                              f"{math.degrees(psi):.0f} deg)", "use positive gains of the paper's size (0.03, 0.2)")
        if np.abs(lam).max() * dt_s > RK4_STABLE_LAMBDA_DT:
            raise ConfigError("simulation.dt_s", f"{dt_s:g} s is too long for the gains (fastest loop mode "
                              f"{np.abs(lam).max():.3g} 1/s; RK4 needs |lambda| dt <= {RK4_STABLE_LAMBDA_DT})",
                              f"use dt_s <= {RK4_STABLE_LAMBDA_DT / np.abs(lam).max():.3g} or smaller gains")
        a_ss = lin.steady_state(e)[0]
        if np.abs(a_ss).max() > math.radians(MAX_ATTITUDE_ERROR_DEG):
            off = math.degrees(np.abs(a_ss).max())
            raise ConfigError("errors", f"the instrument errors hold the attitude {off:.3g} deg off at yaw "
                              f"{math.degrees(psi):.0f} deg, outside the gyrocompass's domain "
                              f"({MAX_ATTITUDE_ERROR_DEG:g} deg)", "check the units of the errors (arcsec, deg/h)")
    if loop.stabilisation.value == "finite":
        fast = max(1.0 / loop.stab_time_constant_s, loop.stab_attitude_gain_1_s)
        if fast * dt_s > RK4_STABLE_LAMBDA_DT / 2:
            raise ConfigError("gyrocompass.stabilisation.time_constant_s", f"{loop.stab_time_constant_s:g} s is too "
                              f"short for simulation.dt_s = {dt_s:g} s", "use a time constant of at least a few dt_s")
    for name, v in zip(("roll", "yaw", "pitch"), attitude):
        if abs(v) > math.radians(MAX_ATTITUDE_ERROR_DEG):
            raise ConfigError(f"errors.initial_attitude.{name}", f"{math.degrees(v):.3g} deg is outside the "
                              f"gyrocompass's domain ({MAX_ATTITUDE_ERROR_DEG:g} deg)", "check the unit")
    for name, v in (("ehs_white", noise.ehs_white_rad), ("ehs_markov", noise.ehs_markov_rad)):
        if v > math.radians(MAX_EHS_NOISE_DEG):
            raise ConfigError(f"noise.{name}_<angle>", f"{math.degrees(v):.3g} deg (1 sigma) is not an Earth-sensor "
                              f"noise (at most {MAX_EHS_NOISE_DEG:g} deg)", "check the unit")


def _stabilisation(st: dict[str, Any]) -> tuple[Stabilisation, float, float]:
    """``(mode, time constant [s], attitude gain [1/s])`` of the ``gyrocompass.stabilisation`` section.

    ``second_order`` is the ``finite`` loop written as engineers specify it. The finite loop is a rate
    loop of time constant ``tau`` toward ``w_p - c - K Delta`` (docs/physics.md); with ``Delta' = w - w_cmd``
    its error obeys ``tau Delta'' + Delta' + K Delta = -tau w_cmd'``, i.e.
    ``Delta'' + 2 zeta wn Delta' + wn^2 Delta = -w_cmd'`` with ``wn^2 = K / tau`` and ``2 zeta wn = 1 / tau``:
    ``tau = 1 / (2 zeta wn)``, ``K = wn / (2 zeta)`` (wn 0.2 rad/s, zeta 0.7: tau 3.571 s, K 0.1429 1/s).
    """
    mode = st["mode"]
    finite_keys = [k for k in ("time_constant_s", "attitude_gain_1_s") if st[k] is not None]
    order_keys = [k for k in ("natural_frequency_rad_s", "damping") if st[k] is not None]
    if mode == SECOND_ORDER:
        if finite_keys:
            raise ConfigError(f"gyrocompass.stabilisation.{finite_keys[0]}", "is a finite-mode key",
                              "second_order takes natural_frequency_rad_s and damping")
        for k in ("natural_frequency_rad_s", "damping"):
            if st[k] is None:
                raise ConfigError(f"gyrocompass.stabilisation.{k}", "is required with mode: second_order",
                                  "e.g. natural_frequency_rad_s: 0.2, damping: 0.7")
        wn, zeta = st["natural_frequency_rad_s"], st["damping"]
        return Stabilisation.FINITE, 1.0 / (2.0 * zeta * wn), wn / (2.0 * zeta)
    if order_keys:
        raise ConfigError(f"gyrocompass.stabilisation.{order_keys[0]}", f"is not used with mode: {mode}",
                          "use mode: second_order, or time_constant_s and attitude_gain_1_s with mode: finite")
    tau = st["time_constant_s"] if st["time_constant_s"] is not None else default_of(LoopSpec, "stab_time_constant_s")
    gain = (st["attitude_gain_1_s"] if st["attitude_gain_1_s"] is not None
            else default_of(LoopSpec, "stab_attitude_gain_1_s"))
    return Stabilisation(mode), tau, gain


def _orbit(orbit: dict[str, Any]) -> Orbit:
    """The orbit section: a circular orbit (w0_rad_s or altitude_km), Keplerian elements, or a TLE."""
    w0, alt, tle = orbit["w0_rad_s"], orbit["altitude_km"], orbit["tle"]
    elements = [k for k in ("eccentricity", "argument_of_perigee", "mean_anomaly_at_t0") if orbit[k] is not None]
    if tle is not None:
        given = [k for k in ("w0_rad_s", "altitude_km", *elements) if orbit[k] is not None]
        if given:
            raise ConfigError(f"orbit.{given[0]}", "is given beside orbit.tle (the TLE gives the orbit)",
                              f"remove {given[0]}, or remove tle")
        try:
            orb = orbit_from_tle(*tle)
        except ValueError as exc:
            raise ConfigError("orbit.tle", f"not a valid two-line element set: {str(exc).splitlines()[0]}",
                              "paste both lines exactly as published (69 characters each, with the checksum)") from None
    else:
        if (w0 is None) == (alt is None):
            raise ConfigError("orbit", "give exactly one of w0_rad_s or altitude_km (or tle)",
                              "e.g. orbit: {altitude_km: 500}")
        e = orbit["eccentricity"] or 0.0
        if e == 0.0 and [k for k in elements if k != "eccentricity"]:
            k = next(k for k in elements if k != "eccentricity")
            raise ConfigError(f"orbit.{k}", "is given for a circular orbit", "give orbit.eccentricity, or remove it")
        n = w0 if w0 is not None else circular_orbit_rate_rad_s(alt)
        orb = Orbit(n, e, orbit["argument_of_perigee"] or 0.0, orbit["mean_anomaly_at_t0"] or 0.0)
    try:
        a_km = orb.semi_major_axis_km
    except (ZeroDivisionError, OverflowError):  # a rate so small that its square underflows
        a_km = math.inf
    if not math.isfinite(a_km):
        field = "orbit.tle" if tle is not None else "orbit.w0_rad_s" if w0 is not None else "orbit.altitude_km"
        raise ConfigError(field, f"gives no orbit of the Earth (mean motion {orb.mean_motion_rad_s:.3g} rad/s)",
                          "give the orbital rate in rad/s, e.g. w0_rad_s: 1.1068e-3 (about 500 km), or altitude_km")
    if orb.perigee_altitude_km < MIN_PERIGEE_ALTITUDE_KM:
        raise ConfigError("orbit.tle" if tle is not None else "orbit.eccentricity",
                          f"the perigee is {orb.perigee_altitude_km:.0f} km above the Earth's equatorial radius "
                          f"(a = {orb.semi_major_axis_km:.0f} km, e = {orb.eccentricity:g})",
                          f"an orbit's perigee must be above {MIN_PERIGEE_ALTITUDE_KM:g} km: check the eccentricity "
                          "and altitude_km / w0_rad_s")
    return orb


def _onboard_rate(gc: dict[str, Any], orb: Orbit) -> tuple[float, OnboardRateMode]:
    mode = OnboardRateMode(gc["onboard_orbital_rate_mode"])
    if mode is OnboardRateMode.NAVIGATION:
        if gc["onboard_orbital_rate"] is not None:
            raise ConfigError("gyrocompass.onboard_orbital_rate", "is a constant; onboard_orbital_rate_mode: "
                              "navigation takes the instantaneous rate from navigation",
                              "remove onboard_orbital_rate, or use onboard_orbital_rate_mode: constant")
        return orb.mean_motion_rad_s, mode
    w = gc["onboard_orbital_rate"]
    return (w if w is not None else orb.mean_motion_rad_s), mode


def study_from_dict(data: Any, default_name: str = "study", need_maneuver: bool = True) -> Study:
    """Check a parsed YAML mapping and return a :class:`Study` (raises ConfigError)."""
    v = _parse(data, SCHEMA, "")
    orb = _orbit(v["orbit"])
    w0 = orb.mean_motion_rad_s
    gc = v["gyrocompass"]
    w0_onboard, rate_mode = _onboard_rate(gc, orb)
    ehs, gyro = v["errors"]["ehs"], v["errors"]["gyro"]
    errors = {
        "ehs_mount_x_rad": ehs["mount_roll"], "ehs_mount_y_rad": ehs["mount_yaw"],
        "ehs_mount_z_rad": ehs["mount_pitch"], "ehs_bias_roll_rad": ehs["bias_roll"],
        "ehs_bias_pitch_rad": ehs["bias_pitch"],
        **{f"gyro_misalignment_{a}_rad": gyro[f"misalignment_{a}"] for a in "xyz"},
        **{f"gyro_drift_{a}_rad_s": gyro[f"drift_{a}"] for a in "xyz"},
        **{f"gyro_scale_factor_{a}": gyro[f"scale_factor_{a}_ppm"] * 1e-6 for a in "xyz"},
    }
    man, cal = v["maneuver"], v["calibration"]
    sim = v["simulation"]
    maneuver = _maneuver(man, sim["dt_s"], cal["window_s"], need_maneuver)
    ia = v["errors"]["initial_attitude"]
    noise = _noise(v["noise"], sim["dt_s"])
    mode, tau, gain = _stabilisation(gc["stabilisation"])
    loop = LoopSpec(
        gains=Gains(gc["gains"]["k1"], gc["gains"]["k2"], gc["gains"]["k3"]),
        w0_rad_s=w0,
        w0_onboard_rad_s=w0_onboard,
        stabilisation=mode,
        stab_time_constant_s=tau,
        stab_attitude_gain_1_s=gain,
        orbit=orb,
        onboard_rate_mode=rate_mode,
        stab_spec_second_order=gc["stabilisation"]["mode"] == SECOND_ORDER,
    )
    estimation = _estimation(v["estimation"])
    if v["estimation"]["gyro_misalignment"] is not None:
        estimation = replace(estimation, misalignment_prior_rad=float(v["estimation"]["gyro_misalignment"]))
    if estimation.fit_stabilisation and mode is not Stabilisation.FINITE:
        raise ConfigError("estimation.fit_stabilisation",
                          f"needs an attitude loop to fit (stabilisation is {mode.value})",
                          "give gyrocompass.stabilisation.mode: second_order with natural_frequency_rad_s and damping "
                          "(the spec is the prior), or remove fit_stabilisation")
    for g in {loop.gains, *(maneuver.stop_gains or ())} - {None}:  # every set of gains the maneuver flies
        _check_physics(loop.with_gains(g), errors, (ia["roll"], ia["yaw"], ia["pitch"]), noise, sim["dt_s"])
    d, mc, pr = v["design"], v["monte_carlo"], v["priors"]
    if d["n_stops_max"] < d["n_stops_min"]:
        raise ConfigError("design.n_stops_max", f"{d['n_stops_max']} is below n_stops_min {d['n_stops_min']}",
                          "raise n_stops_max")
    w = d["axis_weights"]
    return Study(
        name=v["name"] or default_name,
        description=v["description"],
        seed=v["seed"],
        loop=loop,
        errors=errors,
        initial_attitude_rad=(ia["roll"], ia["yaw"], ia["pitch"]),
        noise=noise,
        noise_given=not noise.is_zero,
        estimation=estimation,
        maneuver=maneuver,
        calibration=CalibrationOptions(Method(cal["method"]), cal["passes"], cal["window_s"], cal["verify_s"]),
        simulation=SimulationOptions(sim["dt_s"], sim["telemetry_every"], Backend(sim["backend"]),
                                     sim["record_every"]),
        priors=Priors(pr["ehs_bias"], pr["ehs_mount"], pr["gyro_misalignment"], pr["gyro_drift"],
                      pr["initial_attitude"], pr["gyro_scale_factor_ppm"] * 1e-6),
        design=DesignOptions(
            t_max_s=d["t_max_s"], min_dwell_s=d["min_dwell_s"], n_stops_min=d["n_stops_min"],
            n_stops_max=d["n_stops_max"], criterion=d["criterion"], axis_weights=(w["roll"], w["yaw"], w["pitch"]),
            starts_per_n=d["starts_per_n"], optimise_gains=OptimiseGains(d["optimise_gains"]),
            zeta_min=d["zeta_min"], pareto_t_max_s=tuple(d["pareto_t_max"] or ()),
            robust_noise_scales=tuple(d["robust_noise_scales"] or ()), robust_mode=RobustMode(d["robust_mode"]),
            slew_robust=d["slew_robust"]),
        monte_carlo=MonteCarloOptions(mc["draws"], mc["seed"], mc["chunk"]),
        telemetry=TelemetryOptions(v["telemetry"]["columns"] or {}, v["telemetry"]["units"],
                                   v["telemetry"]["time_tolerance_s"]),
        raw=data if isinstance(data, dict) else {},
    )


class _StudyLoader(yaml.SafeLoader):
    """SafeLoader that refuses a key given twice in one mapping (the last one would win silently)."""

    def construct_mapping(self, node, deep=False):
        seen: dict[Any, int] = {}
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise ConfigError(f"line {key_node.start_mark.line + 1}", f"key {_short(key)} is given twice "
                                  f"(first at line {seen[key] + 1})", "keep one of them")
            try:
                seen[key] = key_node.start_mark.line
            except TypeError:  # an unhashable key; the mapping constructor reports it
                pass
        return super().construct_mapping(node, deep=deep)


def parse_yaml(text: str, source: str = "<study>") -> Any:
    """Parse study YAML (duplicate keys refused); a syntax error is a ConfigError naming the line."""
    try:
        return yaml.load(text, Loader=_StudyLoader)  # noqa: S506 - a SafeLoader subclass
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc.path}", exc.problem, exc.fix) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise ConfigError(source, f"not valid YAML{where}: {getattr(exc, 'problem', exc)}",
                          "fix the YAML syntax") from None


def load_yaml(path: str | Path) -> Any:
    """Read a YAML file; a missing or unreadable file or a syntax error is a ConfigError."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(str(p), "file not found", "check the path")
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(str(p), f"not UTF-8 text (byte {exc.start})", "save the study as UTF-8") from None
    except OSError as exc:
        raise ConfigError(str(p), f"cannot be read ({exc.strerror})", "check the path and its permissions") from None
    return parse_yaml(text, str(p))


def load_study(path: str | Path, need_maneuver: bool = True) -> Study:
    """Load and check a study file."""
    return study_from_dict(load_yaml(path), default_name=Path(path).stem, need_maneuver=need_maneuver)
