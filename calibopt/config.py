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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from calibopt.errors import ConfigError
from calibopt.model.gyrocompass import PARAM_INDEX, PARAM_NAMES
from calibopt.sim.noise import NoiseModel, PeriodicError
from calibopt.units import ANGLE_UNITS, ARW_UNITS, RATE_UNITS, RRW_UNITS, circular_orbit_rate_rad_s

# --------------------------------------------------------------------------- field kinds


@dataclass(frozen=True)
class _Num:
    """A plain number; ``check`` returns an error text or None."""

    default: Any = None
    required: bool = False
    check: Callable[[float], str | None] | None = None
    integer: bool = False
    doc: str = ""


@dataclass(frozen=True)
class _Quantity:
    """A number whose key ends in a unit suffix of ``units`` (converted to SI)."""

    units: dict[str, float]
    default: float | None = 0.0
    required: bool = False
    check: Callable[[float], str | None] | None = None
    many: bool = False  # a list of values


@dataclass(frozen=True)
class _NumList:
    """A list of plain numbers, each checked."""

    check: Callable[[float], str | None] | None = None


@dataclass(frozen=True)
class _Choice:
    options: tuple[str, ...]
    default: str


@dataclass(frozen=True)
class _Text:
    default: str | None = None


def _positive(v: float) -> str | None:
    return None if v > 0 else "must be > 0"


def _non_negative(v: float) -> str | None:
    return None if v >= 0 else "must be >= 0"


_ANGLE, _RATE = ANGLE_UNITS, RATE_UNITS

SCHEMA: dict[str, Any] = {
    "name": _Text(),
    "description": _Text(""),
    "seed": _Num(default=0, integer=True, check=_non_negative),
    "orbit": {
        "w0_rad_s": _Num(check=_positive, doc="orbital rate"),
        "altitude_km": _Num(check=_positive, doc="circular orbit altitude"),
    },
    "gyrocompass": {
        "gains": {
            "k1": _Num(required=True, check=_positive),
            "k2": _Num(required=True, check=_positive),
            "k3": _Num(required=True, check=_positive),
        },
        "onboard_orbital_rate": _Quantity(_RATE, default=None, check=_positive),
        "stabilisation": {
            "mode": _Choice(("ideal", "finite"), "ideal"),
            "time_constant_s": _Num(default=2.0, check=_positive),
            "attitude_gain_1_s": _Num(default=0.2, check=_positive),
        },
    },
    "errors": {
        "ehs": {
            "mount_roll": _Quantity(_ANGLE),
            "mount_yaw": _Quantity(_ANGLE),
            "mount_pitch": _Quantity(_ANGLE),
            "bias_roll": _Quantity(_ANGLE),
            "bias_pitch": _Quantity(_ANGLE),
        },
        "gyro": {
            **{f"misalignment_{a}": _Quantity(_ANGLE) for a in "xyz"},
            **{f"drift_{a}": _Quantity(_RATE) for a in "xyz"},
            **{f"scale_factor_{a}_ppm": _Num(default=0.0) for a in "xyz"},
        },
        "initial_attitude": {a: _Quantity(_ANGLE) for a in ("roll", "yaw", "pitch")},
    },
    "noise": {
        "ehs_sample_period_s": _Num(check=_positive),
        "ehs_white": _Quantity(_ANGLE, check=_positive),
        "ehs_markov": _Quantity(_ANGLE, check=_positive),
        "ehs_markov_time_s": _Num(check=_positive),
        "ehs_periodic": {
            "roll": _Quantity(_ANGLE, check=_non_negative),
            "pitch": _Quantity(_ANGLE, check=_non_negative),
            "roll_phase": _Quantity(_ANGLE),
            "pitch_phase": _Quantity(_ANGLE),
            "harmonic": _Num(default=1, integer=True, check=_positive),
            "arg_latitude_at_t0": _Quantity(_ANGLE),
        },
        "gyro_white": _Quantity(_RATE, check=_positive),
        "gyro_arw": _Quantity(ARW_UNITS, check=_positive),
        "gyro_bias_markov": _Quantity(_RATE, check=_positive),
        "gyro_bias_markov_time_s": _Num(check=_positive),
        "gyro_bias_random_walk": _Quantity(RRW_UNITS, check=_positive),
    },
    "estimation": {
        "loss": _Choice(("l2", "huber"), "l2"),
        "huber_threshold_sigma": _Num(default=3.0, check=_positive),
        "max_iterations": _Num(default=10, integer=True, check=_positive),
        "scale_factor_prior_ppm": _Num(check=_positive),
        "slews": _Choice(("auto", "model", "reset"), "auto"),
        "bounds": {
            "ehs_roll": _Quantity(_ANGLE, default=None, check=_positive),
            "ehs_pitch": _Quantity(_ANGLE, default=None, check=_positive),
            **{f"gyro_drift_{a}": _Quantity(_RATE, default=None, check=_positive) for a in "xyz"},
        },
    },
    "maneuver": {
        "stops": _Quantity(_ANGLE, default=None, many=True),
        "dwell_s": _Num(check=_positive),
        "slew_rate": _Quantity({"rad_s": 1.0, "deg_s": math.pi / 180}, default=math.pi / 180,
                               check=_positive),
    },
    "calibration": {
        "method": _Choice(("four-position", "lsq"), "four-position"),
        "passes": _Num(default=2, integer=True, check=lambda v: None if v >= 1 else "must be >= 1"),
        "window_s": _Num(check=_positive),
        "verify_s": _Num(default=3000.0, check=_positive),
    },
    "priors": {
        "ehs_bias": _Quantity(_ANGLE, check=_non_negative),
        "ehs_mount": _Quantity(_ANGLE, check=_non_negative),
        "gyro_misalignment": _Quantity(_ANGLE, check=_non_negative),
        "gyro_drift": _Quantity(_RATE, check=_non_negative),
        "initial_attitude": _Quantity(_ANGLE, check=_non_negative),
    },
    "design": {
        "t_max_s": _Num(check=_positive),
        "min_dwell_s": _Num(default=60.0, check=_positive),
        "n_stops_min": _Num(default=2, integer=True, check=lambda v: None if v >= 2 else "must be >= 2"),
        "n_stops_max": _Num(default=8, integer=True, check=lambda v: None if 2 <= v <= 12 else "must be 2..12"),
        "criterion": _Choice(("expected_error", "A", "D", "E", "modified_E"), "expected_error"),
        "axis_weights": {"roll": _Num(default=1.0, check=_non_negative), "yaw": _Num(default=1.0, check=_non_negative),
                         "pitch": _Num(default=1.0, check=_non_negative)},
        "starts_per_n": _Num(default=3, integer=True, check=_positive),
        "optimise_gains": _Choice(("auto", "yes", "no"), "auto"),
        "zeta_min": _Num(default=0.5, check=_positive),
        "pareto_t_max": _Quantity({"s": 1.0}, default=None, many=True, check=_positive),
        "robust_noise_scales": _NumList(check=_positive),
        "robust_mode": _Choice(("average", "worst"), "average"),
    },
    "monte_carlo": {
        "draws": _Num(default=200, integer=True, check=lambda v: None if v >= 2 else "must be >= 2"),
        "seed": _Num(integer=True, check=_non_negative),
        "chunk": _Num(default=25, integer=True, check=_positive),
    },
    "simulation": {
        "dt_s": _Num(default=0.2, check=_positive),
        "telemetry_every": _Num(default=1, integer=True, check=lambda v: None if v >= 1 else "must be >= 1"),
        "backend": _Choice(("auto", "compiled", "vm"), "auto"),
        "record_every": _Num(default=5, integer=True, check=lambda v: None if v >= 1 else "must be >= 1"),
    },
}


def _number(value: Any, path: str, integer: bool) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        kind = "an integer" if integer else "a number"
        raise ConfigError(path, f"expected {kind}, got {value!r}", f"write {path.rsplit('.', 1)[-1]}: <{kind}>")
    if integer and (isinstance(value, float) and not value.is_integer()):
        raise ConfigError(path, f"expected an integer, got {value!r}", "use a whole number")
    if not math.isfinite(value):
        raise ConfigError(path, f"must be finite, got {value!r}", "use a finite number")
    return int(value) if integer else float(value)


def _match_quantity(key: str, spec: dict[str, Any]) -> tuple[str, float] | None:
    for base, kind in spec.items():
        if isinstance(kind, _Quantity) and key.startswith(base + "_"):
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
        if isinstance(kind, dict):
            out[key] = _parse(value, kind, p)
        elif isinstance(kind, _Num):
            out[key] = None if value is None else _number(value, p, kind.integer)
            if out[key] is not None and kind.check and (msg := kind.check(out[key])):
                raise ConfigError(p, f"{msg}, got {value!r}", "see docs/study-format.md")
        elif isinstance(kind, _NumList):
            if not isinstance(value, list) or not value:
                raise ConfigError(p, f"expected a non-empty list of numbers, got {value!r}",
                                  f"write {key}: [0.5, 1, 2]")
            out[key] = [_number(x, f"{p}[{i}]", False) for i, x in enumerate(value)]
            for x in out[key]:
                if kind.check and (msg := kind.check(x)):
                    raise ConfigError(p, f"{msg}, got {x!r}")
        elif isinstance(kind, _Choice):
            if value not in kind.options:
                raise ConfigError(p, f"must be one of {', '.join(kind.options)}, got {value!r}")
            out[key] = value
        elif isinstance(kind, _Text):
            if not isinstance(value, str):
                raise ConfigError(p, f"expected text, got {value!r}", "quote the value")
            out[key] = value
        elif (m := _match_quantity(str(key), spec)) is not None:
            base, factor = m
            q: _Quantity = spec[base]
            if base in seen_units:
                raise ConfigError(p, f"{base} is given twice ({seen_units[base]} and {key})", "keep one unit")
            seen_units[base] = str(key)
            values = value if q.many else [value]
            if q.many and not isinstance(value, list):
                raise ConfigError(p, f"expected a list, got {value!r}", f"write {key}: [0, 90, 180, 270]")
            conv = [_number(v, f"{p}[{i}]" if q.many else p, False) * factor for i, v in enumerate(values)]
            for v in conv:
                if q.check and (msg := q.check(v)):
                    raise ConfigError(p, f"{msg}, got {value!r}")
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
            unit_hint = f"_<unit> with unit one of {', '.join(kind.units)}" if isinstance(kind, _Quantity) else ""
            raise ConfigError(p, "is required", f"add {key}{unit_hint}")
        else:
            out[key] = getattr(kind, "default", None)
    return out


def _suggest(key: str, spec: dict[str, Any]) -> str:
    names = []
    for k, v in spec.items():
        names.append(f"{k}_<{'|'.join(v.units)}>" if isinstance(v, _Quantity) else k)
    return "known keys here: " + ", ".join(names)


# --------------------------------------------------------------------------- typed study


@dataclass(frozen=True)
class Gains:
    """Gyrocompass correction gains of eq. (9) [1/s]."""

    k1: float
    k2: float
    k3: float


@dataclass(frozen=True)
class Study:
    """A checked study in SI units; ``raw`` keeps the file's own values for the report."""

    name: str
    description: str
    seed: int
    w0_rad_s: float
    gains: Gains
    w0_onboard_rad_s: float
    stabilisation: str
    stab_time_constant_s: float
    stab_attitude_gain_1_s: float
    errors: dict[str, float]  # PARAM_NAMES error entries in SI
    initial_attitude_rad: tuple[float, float, float]
    noise: NoiseModel
    noise_given: bool  # the file has a noise section with at least one term
    estimation: EstimationOptions
    stops_rad: tuple[float, ...] | None
    dwell_s: float | None
    slew_rate_rad_s: float
    calibration_method: str
    passes: int
    window_s: float | None
    verify_s: float
    dt_s: float
    backend: str
    record_every: int
    telemetry_every: int
    priors: dict[str, float] = field(default_factory=dict)  # 1 sigma, SI units
    design: dict[str, Any] = field(default_factory=dict)
    monte_carlo: dict[str, Any] = field(default_factory=dict)
    raw: dict[str, Any] = field(repr=False, default_factory=dict)

    def params(self) -> list[float]:
        """The simulator parameter vector (:data:`PARAM_NAMES`), zero corrections."""
        p = [0.0] * len(PARAM_NAMES)
        for name, value in self.errors.items():
            p[PARAM_INDEX[name]] = value
        p[PARAM_INDEX["k1_1_s"]], p[PARAM_INDEX["k2_1_s"]], p[PARAM_INDEX["k3_1_s"]] = (
            self.gains.k1, self.gains.k2, self.gains.k3)
        p[PARAM_INDEX["w0_rad_s"]] = self.w0_rad_s
        p[PARAM_INDEX["w0_onboard_rad_s"]] = self.w0_onboard_rad_s
        p[PARAM_INDEX["stab_gain_1_s"]] = self.stab_attitude_gain_1_s
        p[PARAM_INDEX["stab_inv_tau_1_s"]] = 1.0 / self.stab_time_constant_s
        return p


@dataclass(frozen=True)
class EstimationOptions:
    """Options of the least-squares estimator (``estimation`` section)."""

    loss: str = "l2"
    huber_threshold_sigma: float = 3.0
    max_iterations: int = 10
    #: 1 sigma prior of the gyro scale factors (dimensionless) estimated as nuisance; None = not estimated
    scale_factor_prior: float | None = None
    #: Bounds |c| <= value on the five combinations (rad, rad/s), from instrument specs; None = free.
    bounds: dict[str, float | None] = field(default_factory=dict)
    #: How slews enter: "model" (the loop is modelled through them), "reset" (slew samples unused,
    #: the loop state free at the start of every stop), "auto" (model unless the telemetry contradicts
    #: it; :func:`calibopt.estimation.lsq.estimate_lsq`).
    slews: str = "auto"


def _estimation(e: dict[str, Any]) -> EstimationOptions:
    b = e["bounds"]
    bounds = {"ehs_roll_rad": b["ehs_roll"], "ehs_pitch_rad": b["ehs_pitch"],
              **{f"gyro_drift_{a}_rad_s": b[f"gyro_drift_{a}"] for a in "xyz"}}
    sf = e["scale_factor_prior_ppm"]
    return EstimationOptions(loss=e["loss"], huber_threshold_sigma=e["huber_threshold_sigma"],
                             max_iterations=e["max_iterations"], bounds=bounds, slews=e["slews"],
                             scale_factor_prior=None if sf is None else sf * 1e-6)


def _noise(n: dict[str, Any], dt_s: float) -> NoiseModel:
    """The ``noise`` section as a :class:`NoiseModel`; correlated terms need their time constants."""
    for sigma, tau in (("ehs_markov", "ehs_markov_time_s"), ("gyro_bias_markov", "gyro_bias_markov_time_s")):
        if n[sigma] and n[tau] is None:
            raise ConfigError(f"noise.{tau}", f"is required with noise.{sigma}_<unit>",
                              f"add {tau}: <correlation time in seconds>")
    ts = n["ehs_sample_period_s"]
    m = round(ts / dt_s) if ts is not None else 1
    if ts is not None and (m < 1 or abs(m * dt_s - ts) > 1e-9 * ts):
        raise ConfigError("noise.ehs_sample_period_s", f"{ts} s is not a whole multiple of simulation.dt_s = {dt_s} s",
                          "make the EHS sample period a multiple of the integration step")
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


def _orbit_rate(orbit: dict[str, Any]) -> float:
    w0, alt = orbit["w0_rad_s"], orbit["altitude_km"]
    if (w0 is None) == (alt is None):
        raise ConfigError("orbit", "give exactly one of w0_rad_s or altitude_km",
                          "e.g. orbit: {altitude_km: 500}")
    return w0 if w0 is not None else circular_orbit_rate_rad_s(alt)


def study_from_dict(data: Any, default_name: str = "study", need_maneuver: bool = True) -> Study:
    """Check a parsed YAML mapping and return a :class:`Study` (raises ConfigError)."""
    v = _parse(data, SCHEMA, "")
    w0 = _orbit_rate(v["orbit"])
    gc = v["gyrocompass"]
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
    if need_maneuver:
        if not man["stops"]:
            raise ConfigError("maneuver.stops_deg", "no stops given",
                              "list the yaw stops, e.g. stops_deg: [0, 90, 180, 270]")
        if man["dwell_s"] is None:
            raise ConfigError("maneuver.dwell_s", "is required", "add dwell_s: <seconds per stop>")
        if cal["window_s"] is not None and cal["window_s"] > man["dwell_s"]:
            raise ConfigError("calibration.window_s", f"{cal['window_s']} s is longer than the dwell "
                              f"{man['dwell_s']} s", "use a window no longer than maneuver.dwell_s")
    ia = v["errors"]["initial_attitude"]
    sim = v["simulation"]
    noise = _noise(v["noise"], sim["dt_s"])
    if need_maneuver and man["dwell_s"] is not None and man["dwell_s"] < 2 * sim["dt_s"]:
        raise ConfigError("maneuver.dwell_s", "is shorter than two time steps", "raise dwell_s or lower dt_s")
    return Study(
        name=v["name"] or default_name,
        description=v["description"],
        seed=v["seed"],
        w0_rad_s=w0,
        gains=Gains(gc["gains"]["k1"], gc["gains"]["k2"], gc["gains"]["k3"]),
        w0_onboard_rad_s=gc["onboard_orbital_rate"] if gc["onboard_orbital_rate"] is not None else w0,
        stabilisation=gc["stabilisation"]["mode"],
        stab_time_constant_s=gc["stabilisation"]["time_constant_s"],
        stab_attitude_gain_1_s=gc["stabilisation"]["attitude_gain_1_s"],
        errors=errors,
        initial_attitude_rad=(ia["roll"], ia["yaw"], ia["pitch"]),
        noise=noise,
        noise_given=not noise.is_zero,
        estimation=_estimation(v["estimation"]),
        stops_rad=tuple(man["stops"]) if man["stops"] else None,
        dwell_s=man["dwell_s"],
        slew_rate_rad_s=man["slew_rate"],
        calibration_method=cal["method"],
        passes=cal["passes"],
        window_s=cal["window_s"],
        verify_s=cal["verify_s"],
        dt_s=sim["dt_s"],
        backend=sim["backend"],
        record_every=sim["record_every"],
        telemetry_every=sim["telemetry_every"],
        priors=dict(v["priors"]),
        design=dict(v["design"]),
        monte_carlo=dict(v["monte_carlo"]),
        raw=data if isinstance(data, dict) else {},
    )


def load_yaml(path: str | Path) -> Any:
    """Read a YAML file; a missing file or a syntax error is a ConfigError."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(str(p), "file not found", "check the path")
    try:
        return yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise ConfigError(str(p), f"not valid YAML{where}: {getattr(exc, 'problem', exc)}",
                          "fix the YAML syntax") from None


def load_study(path: str | Path, need_maneuver: bool = True) -> Study:
    """Load and check a study file."""
    return study_from_dict(load_yaml(path), default_name=Path(path).stem, need_maneuver=need_maneuver)
