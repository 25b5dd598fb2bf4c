"""The typed study from a checked mapping: one builder per section (noise with its datasheet terms, maneuver,
stabilisation, orbit) and :func:`study_from_dict`."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Any

from calibopt.choices import Backend, Loss, Method, OptimiseGains, RobustMode, SlewDirection, SlewHandling
from calibopt.config.checks import _check_physics
from calibopt.config.fields import (
    _parse,
    merge_windows,
)
from calibopt.config.schema import SCHEMA, SECOND_ORDER
from calibopt.errors import ConfigError
from calibopt.model import ephemeris
from calibopt.model.gyrocompass import Kinematics, Stabilisation
from calibopt.model.orbit import (
    MAX_APOGEE_ALTITUDE_KM,
    MIN_PERIGEE_ALTITUDE_KM,
    Gravity,
    OnboardRateMode,
    Orbit,
    orbit_from_omm,
    orbit_from_path,
    orbit_from_tle,
)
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
    Uncertainty,
    default_of,
)
from calibopt.sim.noise import NoiseModel, PeriodicError
from calibopt.timescales import parse_utc, si_seconds
from calibopt.units import circular_orbit_rate_rad_s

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
        period = 1.0 / rate
        if not math.isfinite(period):  # (a rate so small its period overflows: 5e-324 Hz)
            where = "noise.ehs.sample_rate_hz" if n["ehs"]["sample_rate_hz"] is not None else "noise.ehs_sample_rate_hz"
            raise ConfigError(where, f"= {rate:g} Hz gives no finite sample period",
                              "give the Earth sensor's sample rate in Hz (e.g. 1 or 10)")
        out["ehs_sample_period_s"] = period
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
    directions = None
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
        directions = tuple(SlewDirection(r["direction"]) for r in stops)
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
    for i in range(1, len(yaws or ())):
        if abs(math.remainder(yaws[i] - yaws[i - 1], 2 * math.pi)) < 1e-9:
            where = f"maneuver.stops[{i}].yaw" if stops and isinstance(stops[0], dict) else f"maneuver.stops_deg[{i}]"
            raise ConfigError(where, f"is the yaw of the stop before it ({math.degrees(yaws[i]):g} deg): the telemetry "
                              "shows one stop, not two", "merge the two stops into one (their dwells added)")
    for d, path in zip(dwells or (), paths):
        if d < 2 * dt_s:
            raise ConfigError(path, "is shorter than two time steps", "raise the dwell or lower simulation.dt_s")
        if need and window_s is not None and window_s > d:
            raise ConfigError("calibration.window_s", f"{window_s} s is longer than the dwell {d} s ({path})",
                              "use a window no longer than the shortest dwell")
    start_utc = None
    if man["start_utc"] is not None:
        try:
            start_utc = parse_utc(man["start_utc"], "")
        except ValueError:
            raise ConfigError("maneuver.start_utc", f"{man['start_utc']!r} is not an ISO 8601 UTC time",
                              "write e.g. start_utc: '2026-12-18T09:30:00Z'") from None
    return Maneuver(yaws, dwells, man["slew_rate"], gains, man["start_yaw"], man["end_yaw"], start_utc, directions,
                    SlewDirection(man["exit_direction"]), man["slew_acceleration"])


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


#: The keys of the orbit's real-Earth elements (with orbit.inclination).
_REAL_EARTH_KEYS = ("raan", "argument_of_latitude_at_t0")


def _resolve(path: str, base_dir: Path | None) -> str:
    p = Path(path).expanduser()
    return str(p if p.is_absolute() or base_dir is None else base_dir / p)


def _data_gaps(d: dict[str, Any], maneuver: Maneuver) -> tuple[tuple[float, float], ...]:
    """``design.data_gaps_s`` and ``design.data_gaps_utc`` as one sorted, merged list of windows [s] from the
    maneuver window's start; the UTC ones counted from ``maneuver.start_utc`` (the entry slew's first command) in
    SI seconds, leap seconds included; the part of a gap before the window's start dropped."""
    gaps = list(d["data_gaps_s"] or ())
    if d["data_gaps_utc"]:
        if maneuver.start_utc is None:
            raise ConfigError("design.data_gaps_utc", "needs maneuver.start_utc (the UTC of the maneuver window's "
                              "first command) to place the gaps in the window",
                              "give maneuver.start_utc, or the gaps as data_gaps_s (seconds from the window's start)")
        for a, b in d["data_gaps_utc"]:
            ta, tb = (round(si_seconds(maneuver.start_utc, t), 6) for t in (a, b))  # to the microsecond
            if tb > 0:
                gaps.append((max(ta, 0.0), tb))
    return tuple(merge_windows(gaps))


def _uncertainty(d: dict[str, Any], loop: LoopSpec) -> Uncertainty:
    """``design.uncertain`` (the prior of a robust design), checked against ``design.robust`` and the loop."""
    u = d["uncertain"]
    out = Uncertainty(
        noise_scale=tuple(u["noise_scale"]) if u["noise_scale"] else None,
        gyro_scale_factor=None if u["gyro_scale_factor_ppm"] is None else u["gyro_scale_factor_ppm"] * 1e-6,
        loop_natural_frequency_fraction=(None if u["loop_natural_frequency_percent"] is None
                                         else u["loop_natural_frequency_percent"] / 100.0),
        loop_damping_fraction=None if u["loop_damping_percent"] is None else u["loop_damping_percent"] / 100.0)
    if out.noise_scale is not None and out.noise_scale[0] > out.noise_scale[1]:
        raise ConfigError("design.uncertain.noise_scale", f"{list(out.noise_scale)} is not [low, high]",
                          "write the smaller multiplier first, e.g. noise_scale: [0.7, 2.0]")
    if d["robust"] is not None and not out.given:
        raise ConfigError("design.robust", "needs design.uncertain (what the team does not know yet)",
                          "add e.g. design.uncertain: {noise_scale: [0.7, 2.0]}, or remove design.robust")
    if out.given and d["robust"] is None:
        raise ConfigError("design.uncertain", "is used only by a robust design",
                          "add design.robust: expected (or worst), or remove design.uncertain")
    if d["robust"] is not None and d["robust_noise_scales"]:
        raise ConfigError("design.robust_noise_scales", "cannot be combined with design.robust",
                          "give the noise range as design.uncertain.noise_scale: [low, high] instead")
    for key in ("loop_natural_frequency_percent", "loop_damping_percent"):
        if u[key] is not None and loop.stabilisation is Stabilisation.IDEAL:
            raise ConfigError(f"design.uncertain.{key}", "needs a finite attitude loop (the ideal loop has no "
                              "natural frequency or damping)", "give gyrocompass.stabilisation.mode: second_order "
                              "(or finite), or remove the key")
    return out


def _t0_utc(orbit: dict[str, Any]):
    if orbit["t0_utc"] is None:
        return None
    try:
        return parse_utc(orbit["t0_utc"], "")
    except ValueError:
        raise ConfigError("orbit.t0_utc", f"{orbit['t0_utc']!r} is not an ISO 8601 UTC time",
                          "write e.g. t0_utc: '2026-12-18T09:30:00Z'") from None


def _orbit_from_file(orbit: dict[str, Any], base_dir: Path | None) -> Orbit:
    """``orbit.omm`` (SGP4) or ``orbit.ephemeris`` (CSV or CCSDS OEM)."""
    key = "omm" if orbit["omm"] is not None else "ephemeris"
    path = _resolve(orbit[key], base_dir)
    if not Path(path).is_file():
        raise ConfigError(f"orbit.{key}", f"file {path} not found", "check the path (relative to the study file)")
    t0 = _t0_utc(orbit)
    try:
        if key == "omm":
            return orbit_from_omm(path, t0)
        with open(path, encoding="utf-8", errors="replace") as f:
            head = f.read(4096).lstrip()
        if head.startswith(("CCSDS_OEM_VERS", "<")) or "CCSDS_OEM_VERS" in head[:1000] or "<oem" in head[:1000]:
            trajectory, t0 = ephemeris.read_oem(path, t0)
            return orbit_from_path(trajectory, trajectory.source, epoch_utc=t0, inertial_frame=trajectory.frame)
        else:
            if t0 is not None:
                raise ConfigError("orbit.t0_utc", "is given with an ephemeris CSV (its t_s is already the record's "
                                  "time)", "remove t0_utc, or give the ephemeris as a CCSDS OEM")
            trajectory = ephemeris.read_ephemeris_csv(path)
        return orbit_from_path(trajectory, trajectory.source)
    except ValueError as exc:
        what = "an OMM (JSON, XML, CSV or KVN)" if key == "omm" else (
            f"an ephemeris (CSV {','.join(ephemeris.EPHEMERIS_COLUMNS)} or a CCSDS OEM)")
        raise ConfigError(f"orbit.{key}", f"{path}: {str(exc).splitlines()[0]}", f"give {what}") from None


def _orbit(orbit: dict[str, Any], base_dir: Path | None = None) -> Orbit:
    """The orbit section: a circular orbit (w0_rad_s or altitude_km), Keplerian elements (osculating at t = 0, with
    J2 when an inclination is given), a TLE or an OMM (SGP4), or an ephemeris."""
    w0, alt, tle = orbit["w0_rad_s"], orbit["altitude_km"], orbit["tle"]
    size_field = "orbit.w0_rad_s" if w0 is not None else "orbit.altitude_km"
    elements = [k for k in ("eccentricity", "argument_of_perigee", "mean_anomaly_at_t0") if orbit[k] is not None]
    earth = [k for k in ("inclination", *_REAL_EARTH_KEYS) if orbit[k] is not None]
    files = [k for k in ("tle", "omm", "ephemeris") if orbit[k] is not None]
    if len(files) > 1:
        raise ConfigError(f"orbit.{files[1]}", f"is given beside orbit.{files[0]}",
                          f"keep one of {' and '.join(files)}")
    if files:
        given = [k for k in ("w0_rad_s", "altitude_km", *elements, *earth) if orbit[k] is not None]
        if given:
            raise ConfigError(f"orbit.{given[0]}", f"is given beside orbit.{files[0]} (the {files[0]} gives the orbit)",
                              f"remove {given[0]}, or remove {files[0]}")
        if orbit["gravity"] is not None and files[0] != "tle":
            raise ConfigError("orbit.gravity", f"is given with orbit.{files[0]} (the trajectory is the file's)",
                              "remove gravity")
    if tle is not None:
        try:
            orb = orbit_from_tle(*tle, t0_utc=_t0_utc(orbit), sgp4=orbit["gravity"] != Gravity.POINT_MASS.value)
        except ValueError as exc:
            raise ConfigError("orbit.tle", f"not a valid two-line element set: {str(exc).splitlines()[0]}",
                              "paste both lines exactly as published (69 characters each, with the checksum)") from None
    elif files:
        orb = _orbit_from_file(orbit, base_dir)
    else:
        if (w0 is None) == (alt is None):
            raise ConfigError("orbit", "give exactly one of w0_rad_s or altitude_km (or tle, omm, ephemeris)",
                              "e.g. orbit: {altitude_km: 500, inclination_deg: 51.6}")
        if orbit["t0_utc"] is not None:
            _t0_utc(orbit)  # checked; elements are osculating at t = 0 whatever its date
        e = orbit["eccentricity"] or 0.0
        if e == 0.0 and [k for k in elements if k != "eccentricity"]:
            k = next(k for k in elements if k != "eccentricity")
            raise ConfigError(f"orbit.{k}", "is given for a circular orbit",
                              "give orbit.eccentricity, or argument_of_latitude_at_t0 for a circular orbit")
        u0 = orbit["argument_of_latitude_at_t0"]
        if u0 is not None and e != 0.0:
            raise ConfigError("orbit.argument_of_latitude_at_t0", "is for a circular orbit",
                              "give argument_of_perigee and mean_anomaly_at_t0 with an eccentricity")
        incl = orbit["inclination"]
        if incl is None and [k for k in _REAL_EARTH_KEYS if orbit[k] is not None]:
            k = next(k for k in _REAL_EARTH_KEYS if orbit[k] is not None)
            raise ConfigError(f"orbit.{k}", "is given without orbit.inclination (the orbit would be the paper's "
                              "Keplerian one, where it does not enter)", "give inclination_deg, or remove it")
        gravity = Gravity(orbit["gravity"]) if orbit["gravity"] is not None else (
            Gravity.J2 if incl is not None else Gravity.POINT_MASS)
        if gravity is Gravity.J2 and incl is None:
            raise ConfigError("orbit.gravity", "j2 needs the orbit's inclination", "give orbit.inclination_deg")
        n = w0 if w0 is not None else circular_orbit_rate_rad_s(alt)
        argp, m0 = orbit["argument_of_perigee"] or 0.0, orbit["mean_anomaly_at_t0"] or 0.0
        if u0 is not None:
            argp, m0 = 0.0, u0  # circular: the argument of latitude is the anomaly counted from the node
        try:
            orb = Orbit(n, e, argp, m0, gravity=gravity, inclination_rad=incl, raan_rad=orbit["raan"] or 0.0,
                        epoch_utc=_t0_utc(orbit), inertial_frame=None if incl is None else "EME2000")
        except (ZeroDivisionError, OverflowError):  # a rate so small that its square underflows (a J2 start)
            raise _no_orbit(size_field, n) from None
    if not math.isfinite(_semi_major_axis(orb)):
        raise _no_orbit(f"orbit.{files[0]}" if files else size_field, orb.mean_motion_rad_s)
    if orb.apogee_altitude_km > MAX_APOGEE_ALTITUDE_KM:
        raise ConfigError(f"orbit.{files[0]}" if files else size_field,
                          f"gives an apogee {orb.apogee_altitude_km:.4g} km above the Earth (a = "
                          f"{orb.semi_major_axis_km:.4g} km): not an orbit an Earth horizon sensor works in",
                          f"give an orbit below {MAX_APOGEE_ALTITUDE_KM:g} km (geostationary is 35786 km)")
    if orb.perigee_altitude_km < MIN_PERIGEE_ALTITUDE_KM:
        field = f"orbit.{files[0]}" if files else "orbit.eccentricity" if orb.eccentricity else size_field
        raise ConfigError(field,
                          f"the perigee is {orb.perigee_altitude_km:.0f} km above the Earth's equatorial radius "
                          f"(a = {orb.semi_major_axis_km:.0f} km, e = {orb.eccentricity:g})",
                          f"an orbit's perigee must be above {MIN_PERIGEE_ALTITUDE_KM:g} km: check the eccentricity "
                          "and altitude_km / w0_rad_s")
    return orb


def _no_orbit(field: str, n_rad_s: float) -> ConfigError:
    return ConfigError(field, f"gives no orbit of the Earth (mean motion {n_rad_s:.3g} rad/s)",
                       "give the orbital rate in rad/s, e.g. w0_rad_s: 1.1068e-3 (about 500 km), or altitude_km")


def _semi_major_axis(orb: Orbit) -> float:
    try:
        return orb.semi_major_axis_km
    except (ZeroDivisionError, OverflowError):  # a rate so small that its square underflows
        return math.inf


def _onboard_rate(gc: dict[str, Any], orb: Orbit) -> tuple[float, OnboardRateMode]:
    mode = OnboardRateMode(gc["onboard_orbital_rate_mode"])
    if mode is not OnboardRateMode.CONSTANT:
        if gc["onboard_orbital_rate"] is not None:
            raise ConfigError("gyrocompass.onboard_orbital_rate", f"is a constant; onboard_orbital_rate_mode: "
                              f"{mode.value} takes the instantaneous rate from navigation",
                              "remove onboard_orbital_rate, or use onboard_orbital_rate_mode: constant")
        return orb.mean_motion_rad_s, mode
    w = gc["onboard_orbital_rate"]
    return (w if w is not None else orb.mean_motion_rad_s), mode


def study_from_dict(data: Any, default_name: str = "study", need_maneuver: bool = True,
                    base_dir: str | Path | None = None) -> Study:
    """Check a parsed YAML mapping and return a :class:`Study` (raises ConfigError). Files the study names
    (``orbit.omm``, ``orbit.ephemeris``) are relative to ``base_dir`` (the study file's folder; default the
    working directory)."""
    v = _parse(data, SCHEMA, "")
    orb = _orbit(v["orbit"], Path(base_dir) if base_dir is not None else None)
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
    sim = dict(v["simulation"])
    if sim["dt_s"] is None:  # the RK4 step from the sensor: the largest step <= 0.2 s in whole steps per sample
        ts = _datasheet(v["noise"])["ehs_sample_period_s"]
        sim["dt_s"] = SimulationOptions.dt_s if not ts else ts / max(1, math.ceil(ts / SimulationOptions.dt_s - 1e-9))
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
        onboard_kinematics=Kinematics(gc["onboard_kinematics"]),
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
            slew_robust=d["slew_robust"], requirement_rad=d["requirement"],
            data_gaps_s=_data_gaps(d, maneuver), keep_out_yaw_rad=tuple(d["keep_out_yaw_deg"] or ()),
            keep_out_slews=d["keep_out_slews"], robust=d["robust"], uncertain=_uncertainty(d, loop)),
        monte_carlo=MonteCarloOptions(mc["draws"], mc["seed"], mc["chunk"]),
        telemetry=TelemetryOptions(v["telemetry"]["columns"] or {}, v["telemetry"]["units"],
                                   v["telemetry"]["time_tolerance_s"], v["telemetry"]["time_scale"]),
        raw=data if isinstance(data, dict) else {},
    )
