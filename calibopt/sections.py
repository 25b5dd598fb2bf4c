"""The typed, frozen sections of a study: the one home of every default.

:mod:`calibopt.config` reads YAML into these (its schema takes its defaults from the
fields below); every other layer takes the sections it needs, never the YAML. All
values are in SI units (rad, rad/s, s, 1/s; scale factors dimensionless).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from calibopt.choices import Backend, Criterion, Loss, Method, OptimiseGains, RobustMode, SlewDirection, SlewHandling
from calibopt.errors import CalibOptError, ConfigError, TelemetryError
from calibopt.model.gyrocompass import PARAM_INDEX, PARAM_NAMES, Kinematics, Stabilisation
from calibopt.model.names import COMBO_KEYS
from calibopt.model.orbit import OnboardRateMode, Orbit, OrbitRates
from calibopt.sim.noise import NoiseModel
from calibopt.sim.program import Stop
from calibopt.telemetry_csv import read_telemetry
from calibopt.units import DEG


def _require(field_path: str, ok: bool, problem: str, fix: str) -> None:
    """A section built through the API (``dataclasses.replace``) gets the YAML path's message for a bad value."""
    if not ok:
        raise ConfigError(field_path, problem, fix)


def _whole(v: Any, lowest: int) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool) and v >= lowest


def _positive_finite(v: Any) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v) and v > 0


#: What a seed of the counter-based generators must be: a whole number in [0, 2^63) (a signed 64-bit key).
SEED_PROBLEM = "must be a whole number from 0 to 2^63 - 1"


def seed_ok(v: Any) -> bool:
    return _whole(v, 0) and v < 2**63


class FrozenMapping(dict):
    """A dict that cannot be changed after it is made (``Study.errors``); picklable for the process pools."""

    def _refuse(self, *args, **kwargs):
        raise TypeError("a study's mapping is read-only: make a new study (dataclasses.replace) instead")

    __setitem__ = __delitem__ = clear = pop = popitem = setdefault = update = __ior__ = _refuse

    def __reduce__(self):
        return (FrozenMapping, (dict(self),))

    def copy(self) -> dict:
        return dict(self)


def _coerce(obj: Any, **enums: type) -> None:
    """Turn the named fields of a frozen dataclass into their Enum (a value spelled as text is accepted)."""
    for name, enum in enums.items():
        v = getattr(obj, name)
        try:
            object.__setattr__(obj, name, enum(v))
        except ValueError:
            raise CalibOptError(f"{type(obj).__name__}.{name}: {v!r} is not one of "
                                f"{', '.join(m.value for m in enum)}") from None


def default_of(cls: type, name: str) -> Any:
    """The default of field ``name`` of dataclass ``cls`` (the schema reads its defaults here)."""
    for f in fields(cls):
        if f.name == name:
            return f.default
    raise KeyError(f"{cls.__name__} has no field {name}")


@dataclass(frozen=True)
class Gains:
    """Gyrocompass correction gains of eq. (9) [1/s]."""

    k1: float
    k2: float
    k3: float

    def as_tuple(self) -> tuple[float, float, float]:
        return (self.k1, self.k2, self.k3)

    def as_dict(self) -> dict[str, float]:
        return {"k1": self.k1, "k2": self.k2, "k3": self.k3}


@dataclass(frozen=True)
class LoopSpec:
    """The on-board loop: gains, true and on-board orbital rate, stabilisation (eq. 9).

    ``w0_rad_s`` is the orbital rate of a circular orbit, the mean motion of an eccentric one
    (``orbit``: its elements; the true rate then varies, :mod:`calibopt.model.orbit`);
    ``w0_onboard_rad_s`` is the constant on-board rate, or the mean motion in ``navigation`` mode.
    """

    gains: Gains
    w0_rad_s: float
    w0_onboard_rad_s: float
    stabilisation: Stabilisation = Stabilisation.IDEAL
    #: finite stabilisation: time constant of the rate loop [s] and attitude gain on Delta [1/s]
    stab_time_constant_s: float = 2.0
    stab_attitude_gain_1_s: float = 0.2
    #: the finite loop was specified by natural frequency and damping (``mode: second_order``)
    stab_spec_second_order: bool = False
    #: the orbit's elements (None: circular at ``w0_rad_s``)
    orbit: Orbit | None = None
    #: how the on-board gyrocompass knows the orbital rate
    onboard_rate_mode: OnboardRateMode = OnboardRateMode.CONSTANT
    #: how the on-board software propagates its frame (finite loop; ideal stabilisation has none)
    onboard_kinematics: Kinematics = Kinematics.SMALL_ANGLE

    def __post_init__(self):
        _coerce(self, stabilisation=Stabilisation, onboard_rate_mode=OnboardRateMode, onboard_kinematics=Kinematics)

    @property
    def orbit_rates(self) -> OrbitRates | None:
        """The time-varying orbital rates the loop flies (None when they are constant: a circular orbit)."""
        return None if self.orbit is None else self.orbit.rates(self.onboard_rate_mode)

    @property
    def orbit_drives_loop(self) -> bool:
        """The orbit puts a signal of its own into the loop: its rates vary (eccentric, J2, a trajectory), or the
        on-board rate is not the true one (calibopt/estimation/orbit_signal.py)."""
        return self.orbit_rates is not None or self.w0_onboard_rad_s != self.w0_rad_s

    def with_gains(self, gains: Gains | tuple[float, float, float]) -> LoopSpec:
        return replace(self, gains=gains if isinstance(gains, Gains) else Gains(*map(float, gains)))

    def orbit_record(self, span_s: tuple[float, float] | None = None) -> dict[str, Any]:
        """The orbit and what the on-board software knows of it, as the JSON results and the reports state them;
        with ``span_s`` (the record's first and last time [s]) the largest rate of the orbital frame about the
        local vertical over it [deg/h]."""
        orb = self.orbit or Orbit(self.w0_rad_s)
        nav = self.onboard_rate_mode is not OnboardRateMode.CONSTANT
        rec = {**orb.as_dict(), "description": orb.describe(),
               "onboard_orbital_rate_mode": self.onboard_rate_mode.value,
               "onboard_orbital_rate_rad_s": None if nav else self.w0_onboard_rad_s,
               "onboard_kinematics": self.onboard_kinematics.value}
        if span_s is not None:
            rec["max_out_of_plane_rate_deg_h"] = math.degrees(
                orb.max_out_of_plane_rate_rad_s(*map(float, span_s))) * 3600.0
        return rec

    def params(self, errors: dict[str, float] | None = None) -> np.ndarray:
        """The simulator parameter vector (:data:`PARAM_NAMES`) with ``errors``, zero corrections."""
        p = np.zeros(len(PARAM_NAMES))
        for name, value in (errors or {}).items():
            p[PARAM_INDEX[name]] = value
        p[PARAM_INDEX["k1_1_s"]], p[PARAM_INDEX["k2_1_s"]], p[PARAM_INDEX["k3_1_s"]] = self.gains.as_tuple()
        p[PARAM_INDEX["w0_rad_s"]] = self.w0_rad_s
        p[PARAM_INDEX["w0_onboard_rad_s"]] = self.w0_onboard_rad_s
        p[PARAM_INDEX["stab_gain_1_s"]] = self.stab_attitude_gain_1_s
        p[PARAM_INDEX["stab_inv_tau_1_s"]] = 1.0 / self.stab_time_constant_s
        return p


@dataclass(frozen=True)
class Maneuver:
    """The calibration maneuver: yaw stops [rad], the dwell of each stop [s], slew rate limit [rad/s].

    ``stop_gains``: the gyrocompass gains during each stop (None: the loop's own gains), or None.
    """

    stops_rad: tuple[float, ...] | None = None
    dwells_s: tuple[float, ...] | None = None
    slew_rate_rad_s: float = DEG
    stop_gains: tuple[Gains | None, ...] | None = None
    #: the operational attitude [rad] the spacecraft slews from to the first stop and back to after the last
    #: (``maneuver.start_yaw_<angle>`` / ``end_yaw_<angle>``); None = the operational yaw 0
    start_yaw_rad: float | None = None
    end_yaw_rad: float | None = None
    #: when the maneuver's first command is flown (``maneuver.start_utc``, ISO 8601 UTC), or None
    start_utc: Any = None
    #: the way each slew turns, one per stop: the slew into that stop (the first stop's: the entry slew from
    #: ``start_yaw_rad``); None = every slew the short way
    slew_directions: tuple[SlewDirection, ...] | None = None
    #: the way the exit slew (last stop to ``end_yaw_rad``) turns
    exit_direction: SlewDirection = SlewDirection.SHORTEST
    #: the slews' acceleration limit [rad/s^2] (``maneuver.slew_acceleration_<unit>``): trapezoid or triangle
    #: rate profiles (:func:`calibopt.sim.program.slew_profile`); None = the rate steps to the limit
    slew_acceleration_rad_s2: float | None = None

    def __post_init__(self):
        if self.slew_directions is not None:
            object.__setattr__(self, "slew_directions", tuple(SlewDirection(d) for d in self.slew_directions))
            if all(d is SlewDirection.SHORTEST for d in self.slew_directions):
                object.__setattr__(self, "slew_directions", None)
        object.__setattr__(self, "exit_direction", SlewDirection(self.exit_direction))

    def direction_into(self, i: int) -> SlewDirection:
        """The way the slew into stop ``i`` turns (stop 0: the entry slew)."""
        return SlewDirection.SHORTEST if self.slew_directions is None else self.slew_directions[i]

    @property
    def operational_start_yaw_rad(self) -> float:
        """Where the entry slew starts [rad] (the operational yaw 0 unless given)."""
        return 0.0 if self.start_yaw_rad is None else float(self.start_yaw_rad)

    @property
    def operational_end_yaw_rad(self) -> float:
        """Where the exit slew ends [rad] (the operational yaw 0 unless given)."""
        return 0.0 if self.end_yaw_rad is None else float(self.end_yaw_rad)

    @property
    def defined(self) -> bool:
        return bool(self.stops_rad) and self.dwells_s is not None

    def stops(self) -> list[Stop]:
        """The stops as the yaw program takes them."""
        return [Stop(y, d, self.direction_into(i)) for i, (y, d) in enumerate(zip(self.stops_rad, self.dwells_s))]


@dataclass(frozen=True)
class CalibrationOptions:
    """How ``calibopt run`` calibrates (``calibration`` section)."""

    method: Method = Method.LSQ  #: estimator whose corrections are applied after each pass
    passes: int = 2  #: repetitions, each from the previous corrections
    window_s: float | None = None  #: averaging window at the end of each stop; None: second half
    verify_s: float = 3000.0  #: verification flight at yaw 0 after each pass [s]

    def __post_init__(self):
        _coerce(self, method=Method)
        _require("calibration.passes", _whole(self.passes, 1), f"must be a whole number >= 1, got {self.passes!r}",
                 "fly at least one pass")
        _require("calibration.verify_s", _positive_finite(self.verify_s), f"must be > 0 s, got {self.verify_s!r}",
                 "give the verification flight's length in seconds")
        _require("calibration.window_s", self.window_s is None or _positive_finite(self.window_s),
                 f"must be > 0 s, got {self.window_s!r}", "give a window in seconds, or none (half of each stop)")


@dataclass(frozen=True)
class EstimationOptions:
    """Options of the least-squares estimator (``estimation`` section)."""

    loss: Loss = Loss.L2
    huber_threshold_sigma: float = 3.0
    max_iterations: int = 50  #: a guard only: convergence is judged on the steps and the cost
    #: 1 sigma prior of the gyro scale factors (dimensionless) estimated as nuisance; None = not estimated
    scale_factor_prior: float | tuple[float, float, float] | None = None
    #: 1 sigma prior [rad] of the gyro-axis misalignments estimated as nuisance (estimation.gyro_misalignment_<unit>):
    #: seen only through their second-order terms (misalignment times EHS biases of a degree); 0 = not estimated
    misalignment_prior_rad: float = 0.0
    #: estimate the finite attitude loop's gain and time constant as nuisance, the spec as prior
    fit_stabilisation: bool = False
    #: relative 1 sigma of the loop's spec (natural frequency and damping, or tau and K) when fitted
    stabilisation_prior: float = 0.2
    #: Bounds |c| <= value on the five combinations (rad, rad/s), from instrument specs; None = free.
    bounds: dict[str, float | None] = field(default_factory=lambda: dict.fromkeys(COMBO_KEYS))
    #: How slews enter (:class:`calibopt.choices.SlewHandling`).
    slews: SlewHandling = SlewHandling.AUTO

    def __post_init__(self):
        _coerce(self, loss=Loss, slews=SlewHandling)


@dataclass(frozen=True)
class Uncertainty:
    """What the team does not know yet (``design.uncertain``): uniform ranges a robust design plans over
    (:mod:`calibopt.design.scenarios`); None = known."""

    #: every noise sigma times a factor in ``(low, high)``
    noise_scale: tuple[float, float] | None = None
    #: the gyro scale factors' 1-sigma up to this (dimensionless), from the declared ``priors`` one
    gyro_scale_factor: float | None = None
    #: the finite loop's natural frequency and damping off by up to this share (0.3 = 30 %)
    loop_natural_frequency_fraction: float | None = None
    loop_damping_fraction: float | None = None

    @property
    def given(self) -> bool:
        return any(v is not None for v in (self.noise_scale, self.gyro_scale_factor,
                                           self.loop_natural_frequency_fraction, self.loop_damping_fraction))

    def as_record(self) -> dict[str, Any]:
        """As the study file writes it (``design.uncertain``): the keys given, in their file units."""
        out: dict[str, Any] = {}
        if self.noise_scale is not None:
            out["noise_scale"] = list(self.noise_scale)
        if self.gyro_scale_factor is not None:
            out["gyro_scale_factor_ppm"] = round(self.gyro_scale_factor * 1e6, 9)
        if self.loop_natural_frequency_fraction is not None:
            out["loop_natural_frequency_percent"] = round(self.loop_natural_frequency_fraction * 100.0, 9)
        if self.loop_damping_fraction is not None:
            out["loop_damping_percent"] = round(self.loop_damping_fraction * 100.0, 9)
        return out


@dataclass(frozen=True)
class DesignOptions:
    """The optimal-design problem (``design`` section)."""

    t_max_s: float | None = None  #: time budget including slews (required for ``calibopt design``)
    min_dwell_s: float = 60.0
    n_stops_min: int = 2
    n_stops_max: int = 8
    criterion: Criterion = Criterion.EXPECTED_ERROR
    axis_weights: tuple[float, float, float] = (1.0, 1.0, 1.0)
    starts_per_n: int = 3
    optimise_gains: OptimiseGains = OptimiseGains.AUTO
    zeta_min: float = 0.5
    pareto_t_max_s: tuple[float, ...] = ()
    robust_noise_scales: tuple[float, ...] = ()
    robust_mode: RobustMode = RobustMode.AVERAGE
    #: keep the stops-only (``reset``) expected error no worse than the four-position maneuver's on every axis
    slew_robust: bool = True
    #: the mission's requirement on the RMS post-calibration error beyond the misalignment floor, every axis [rad]
    #: (``design.requirement_<angle>``): the review page's margin; None = not given
    requirement_rad: float | None = None
    #: windows ``(start, end)`` [s] from the maneuver window's start (the entry slew's first command) where the Earth
    #: sensor is known to be blind (sun or moon in its field of view): missing samples for the information model,
    #: the Monte Carlo and the prediction; sorted, not overlapping
    data_gaps_s: tuple[tuple[float, float], ...] = ()
    #: yaw ranges where no stop may sit (the sun on a radiator or a star tracker, power): ``(from [rad] in
    #: [0, 2 pi), width [rad])``, the arc of increasing yaw from ``from``
    keep_out_yaw_rad: tuple[tuple[float, float], ...] = ()
    #: slews (the entry and exit slews too) may not pass through the keep-out ranges either: they turn the other
    #: way round where the short way crosses one (the slews' directions become part of the design)
    keep_out_slews: bool = False
    #: plan for the models of ``uncertain``: their expectation or their worst case (None: the declared model)
    robust: RobustMode | None = None
    uncertain: Uncertainty = Uncertainty()

    def __post_init__(self):
        _coerce(self, optimise_gains=OptimiseGains, robust_mode=RobustMode, criterion=Criterion)
        if self.robust is not None:
            _coerce(self, robust=RobustMode)


@dataclass(frozen=True)
class MonteCarloOptions:
    """Monte Carlo campaigns (``monte_carlo`` section)."""

    draws: int = 200
    seed: int | None = None  #: None: the study's seed
    chunk: int = 24  #: draws per task (a multiple of the SIMD lanes the lockstep fits fill: 8, or 4)

    def __post_init__(self):
        _require("monte_carlo.draws", _whole(self.draws, 2), f"must be a whole number >= 2, got {self.draws!r}",
                 "draw at least 2 spacecraft")
        _require("monte_carlo.seed", self.seed is None or seed_ok(self.seed), f"{SEED_PROBLEM}, got {self.seed!r}",
                 "give a seed, or none")
        _require("monte_carlo.chunk", _whole(self.chunk, 1), f"must be a whole number >= 1, got {self.chunk!r}",
                 "give the draws per task")


@dataclass(frozen=True)
class Priors:
    """1 sigma of the instrument errors drawn per Monte Carlo draw (``priors`` section), SI units."""

    ehs_bias_rad: float = 0.0
    ehs_mount_rad: float = 0.0
    gyro_misalignment_rad: float = 0.0
    gyro_drift_rad_s: float = 0.0
    initial_attitude_rad: float = 0.0
    #: gyro scale factors (dimensionless), drawn per axis; the design carries them as nuisance
    gyro_scale_factor: float = 0.0


@dataclass(frozen=True)
class TelemetryOptions:
    """How telemetry files are read (``telemetry`` section; ``calibopt estimate`` options override it)."""

    columns: dict[str, str] = field(default_factory=dict)  #: calibopt signal -> the file's column name
    units: str | dict[str, str] | None = None  #: angle unit of columns without a suffix (one, or per signal)
    time_tolerance_s: float | None = None  #: snap time stamps within this of the sample grid onto it [s]
    #: the time scale of absolute time stamps (utc, tai, gps); None: from the time column's name (UTC otherwise)
    time_scale: str | None = None

    def read(self, path, sample_period_s: float | None = None, **override):
        """:func:`calibopt.telemetry_csv.read_telemetry` with these options (``override``: CLI values, None = keep)."""

        opts = {"columns": self.columns or None, "units": self.units, "time_tolerance_s": self.time_tolerance_s,
                "time_scale": self.time_scale}
        opts.update({k: v for k, v in override.items() if v is not None})
        return read_telemetry(path, sample_period_s=sample_period_s, **opts)


@dataclass(frozen=True)
class SimulationOptions:
    """The simulator (``simulation`` section)."""

    dt_s: float = 0.2  #: RK4 step
    telemetry_every: int = 1  #: telemetry keeps every n-th EHS sample
    backend: Backend = Backend.AUTO
    record_every: int = 5  #: decimation of timeseries.csv

    def __post_init__(self):
        _coerce(self, backend=Backend)
        _require("simulation.dt_s", _positive_finite(self.dt_s), f"must be > 0 s, got {self.dt_s!r}",
                 "give the RK4 step in seconds, e.g. dt_s: 0.2")
        _require("simulation.telemetry_every", _whole(self.telemetry_every, 1),
                 f"must be a whole number >= 1, got {self.telemetry_every!r}", "keep every n-th sample, n >= 1")
        _require("simulation.record_every", _whole(self.record_every, 1),
                 f"must be a whole number >= 1, got {self.record_every!r}", "keep every n-th step, n >= 1")


@dataclass(frozen=True)
class EstimationSpec:
    """What an estimator needs and nothing more: the loop, the noise, the options, the RK4 step."""

    loop: LoopSpec
    noise: NoiseModel
    #: whether the noise model is known (weights from it); else the white level is estimated
    noise_known: bool
    options: EstimationOptions = EstimationOptions()
    dt_s: float = default_of(SimulationOptions, "dt_s")
    #: averaging window of the four-position method [s]; None: the second half of each stop
    window_s: float | None = None
    #: the gains flown at each stop of the telemetry, in order (each from the end of the stop before); None: the
    #: loop's gains throughout
    stop_gains: tuple[Gains, ...] | None = None
    #: the commanded slew rate [rad/s] (``maneuver.slew_rate_deg_s``): places a slew with one sample inside it
    slew_rate_rad_s: float | None = None
    #: the slews' acceleration limit [rad/s^2] (``maneuver.slew_acceleration_<unit>``): the slews' profile, placed
    #: from the samples inside them; None = constant-rate slews
    slew_acceleration_rad_s2: float | None = None

    def with_gains(self, gains) -> EstimationSpec:
        """The spec with one set of gains for the whole telemetry."""
        return replace(self, loop=self.loop.with_gains(gains), stop_gains=None)

    def gains_of_stops(self, n_stops: int) -> list[Gains]:
        """The gains of each of ``n_stops`` telemetry stops (TelemetryError if the schedule does not fit)."""
        if self.stop_gains is None:
            return [self.loop.gains] * n_stops
        if len(self.stop_gains) != n_stops:
            raise TelemetryError(f"the telemetry has {n_stops} stop(s) but maneuver.stops gives gains for "
                                 f"{len(self.stop_gains)}; give the config the maneuver that was flown")
        return list(self.stop_gains)


@dataclass(frozen=True)
class SampleGrid:
    """The one home of the loop's time grid (:attr:`Study.sample_grid`)."""

    sample_period_s: float  #: one Earth-sensor reading every this [s] (the RK4 step when the study gives none)
    dt_s: float  #: RK4 step [s]
    steps_per_sample: int  #: RK4 steps per sample (a whole number: the study is refused otherwise)
    telemetry_every: int  #: the telemetry keeps every n-th sample

    @property
    def telemetry_steps(self) -> int:
        """RK4 steps between two telemetry rows."""
        return self.steps_per_sample * self.telemetry_every


@dataclass(frozen=True)
class Study:
    """A checked study in SI units; ``raw`` keeps the file's own values for the report."""

    name: str
    description: str
    seed: int
    loop: LoopSpec
    errors: dict[str, float]  # PARAM_NAMES error entries in SI
    initial_attitude_rad: tuple[float, float, float]
    noise: NoiseModel
    noise_given: bool  # the file has a noise section with at least one term
    estimation: EstimationOptions = EstimationOptions()
    maneuver: Maneuver = Maneuver()
    calibration: CalibrationOptions = CalibrationOptions()
    simulation: SimulationOptions = SimulationOptions()
    priors: Priors = Priors()
    design: DesignOptions = DesignOptions()
    monte_carlo: MonteCarloOptions = MonteCarloOptions()
    telemetry: TelemetryOptions = TelemetryOptions()
    raw: dict[str, Any] = field(repr=False, default_factory=dict)

    def __post_init__(self):
        _require("seed", seed_ok(self.seed), f"{SEED_PROBLEM}, got {self.seed!r}", "give a seed")
        object.__setattr__(self, "seed", int(self.seed))
        bad = [k for k in self.errors if k not in PARAM_INDEX]
        _require(f"errors.{bad[0] if bad else ''}", not bad, "is not an instrument error of the model",
                 "use the names of calibopt.model.gyrocompass.ERROR_NAMES")
        _require("errors", all(isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)
                               for v in self.errors.values()),
                 "holds a value that is not a finite number", "give every error as a number (SI units)")
        if not isinstance(self.errors, FrozenMapping):
            object.__setattr__(self, "errors", FrozenMapping({k: float(v) for k, v in self.errors.items()}))

    def params(self) -> np.ndarray:
        """The simulator parameter vector (:data:`PARAM_NAMES`) with the study's errors, zero corrections."""
        return self.loop.params(self.errors)

    def estimation_spec(self) -> EstimationSpec:
        """The estimator's view of this study (with the maneuver's per-stop gains when it has them)."""
        return EstimationSpec(self.loop, self.noise, self.noise_given, self.estimation, self.simulation.dt_s,
                              self.calibration.window_s, self.stop_gains(), self.maneuver.slew_rate_rad_s,
                              self.maneuver.slew_acceleration_rad_s2)

    def stop_gains(self) -> tuple[Gains, ...] | None:
        """The gains of every stop of the maneuver when any stop has its own; None when all fly the loop's."""
        g = self.maneuver.stop_gains
        if g is None or all(x is None or x == self.loop.gains for x in g):
            return None
        return tuple(x if x is not None else self.loop.gains for x in g)

    @property
    def sample_grid(self) -> SampleGrid:
        """The loop's time grid: Earth-sensor sample period, RK4 step, steps per sample, telemetry decimation."""
        dt = self.simulation.dt_s
        return SampleGrid(self.noise.ehs_sample_period_s or dt, dt, self.noise.steps_per_sample(dt),
                          self.simulation.telemetry_every)

    @property
    def mc_seed(self) -> int:
        """Seed of the Monte Carlo draws (``monte_carlo.seed``, else the study's)."""
        return self.seed if self.monte_carlo.seed is None else self.monte_carlo.seed

    def with_gains(self, gains) -> Study:
        return replace(self, loop=self.loop.with_gains(gains))

    def with_noise_scaled(self, k: float) -> Study:
        """This study with every noise sigma times ``k`` (:meth:`calibopt.sim.noise.NoiseModel.scaled`)."""
        return self if k == 1.0 else replace(self, noise=self.noise.scaled(k))


def as_spec(spec_or_study: EstimationSpec | Study) -> EstimationSpec:
    """An :class:`EstimationSpec` from a spec or a whole study (the estimator's view of it)."""
    if isinstance(spec_or_study, EstimationSpec):
        return spec_or_study
    if isinstance(spec_or_study, Study):
        return spec_or_study.estimation_spec()
    raise CalibOptError(f"expected a Study or an EstimationSpec, got {type(spec_or_study).__name__} "
                        "(load one with calibopt.load_study)")
