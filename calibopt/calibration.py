"""Fly calibration passes and verification flights: the maneuver, the estimate, the corrections, eq. (15).

The result is plain data (dicts, lists, numpy arrays in a pandas frame) that the
report and the JSON/CSV writers read; nothing here writes files.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass

import numpy as np

from calibopt._version import __version__
from calibopt.choices import Method
from calibopt.errors import IdentifiabilityError, ResourceError, ResultError, TelemetryError
from calibopt.estimation import estimate
from calibopt.model.gyrocompass import ERROR_NAMES, OUTPUT_NAMES, PARAM_INDEX
from calibopt.model.names import AXES, COMBO_KEYS
from calibopt.sections import Study
from calibopt.sim.program import Stop, YawProgram, flown_program
from calibopt.sim.simulator import SimResult, Simulator, initial_state
from calibopt.telemetry import Telemetry
from calibopt.timescales import utc_text
from calibopt.units import ARCMIN

#: Fraction of the verification flight, at its end, averaged for the steady errors.
STEADY_FRACTION = 0.2


def true_corrections(errors: dict[str, float]) -> dict[str, float]:
    """The five combinations eq. (14) estimates, from injected errors (rad, rad/s).

    ``ehs_roll = phi_gamma - dx`` with ``phi_gamma = rho_x + e_gamma`` (eq. 10),
    ``ehs_pitch = phi_theta - dz`` with ``phi_theta = rho_z + e_theta``; drifts ``D``.
    """
    return {
        "ehs_roll_rad": errors["ehs_mount_x_rad"] + errors["ehs_bias_roll_rad"] - errors["gyro_misalignment_x_rad"],
        "ehs_pitch_rad": errors["ehs_mount_z_rad"] + errors["ehs_bias_pitch_rad"] - errors["gyro_misalignment_z_rad"],
        "gyro_drift_x_rad_s": errors["gyro_drift_x_rad_s"],
        "gyro_drift_y_rad_s": errors["gyro_drift_y_rad_s"],
        "gyro_drift_z_rad_s": errors["gyro_drift_z_rad_s"],
    }


def eq15_prediction(errors: dict[str, float]) -> dict[str, float]:
    """Eq. (15): after an exact calibration the errors are ``(-dx, -dy, -dz)`` [rad]."""
    return {ax: -errors[f"gyro_misalignment_{c}_rad"] for ax, c in zip(AXES, "xyz")}


@dataclass
class Flight:
    """One simulated flight segment with its program and result."""

    phase: str
    program: YawProgram
    result: SimResult
    t0_s: float


def _with_corrections(p: np.ndarray, corr: dict[str, float]) -> np.ndarray:
    q = p.copy()
    for key, value in corr.items():
        q[PARAM_INDEX["corr_" + key]] = value
    return q


def _noise(study: Study, n_steps: int, flight: int, t0_s: float) -> np.ndarray | None:
    """Noise of one flight from the study's noise model (:mod:`calibopt.sim.noise`)."""
    return study.noise.generate(study.seed, flight, n_steps, study.simulation.dt_s, study.loop.w0_rad_s, t0_s)


def _program(study: Study, stops: list[Stop], from_yaw: float | None, t0_s: float = 0.0) -> tuple[YawProgram, int]:
    """Program of ``stops``, prefixed by a one-sample stop at ``from_yaw`` (then a slew) if given, flown from
    ``t0_s`` on the orbit's clock (the time-varying orbital rates of an eccentric orbit).

    The commands are flown as a spacecraft flies them (:func:`calibopt.sim.program.flown_program`): a slew lasts
    ``|delta| / rate`` and a stop its dwell, so boundaries may fall between samples; the program ends on a sample.
    """
    m = study.sample_grid.steps_per_sample
    prefix = [] if from_yaw is None else [Stop(from_yaw, study.simulation.dt_s * m)]
    return flown_program(prefix + stops, study.maneuver.slew_rate_rad_s, study.simulation.dt_s, m,
                         study.loop.orbit_rates, t0_s, study.maneuver.slew_acceleration_rad_s2), len(prefix)


def telemetry_of(study: Study, prog: YawProgram, res: SimResult, first_step: int) -> Telemetry:
    """The telemetry the spacecraft sends: one row per EHS sample (every ``simulation.telemetry_every``-th)
    from ``first_step`` on, with the signals the loop used over that sample."""
    every = study.sample_grid.telemetry_steps
    k = np.arange(first_step, prog.n_steps, every)
    psi = prog.yaw_at_steps()[k]
    return Telemetry(prog.t0_s + res.t_s[k], psi, res.output("eps")[k], res.output("mu")[k], res.output("lam")[k],
                     0, True)


def grid_telemetry(study: Study, prog: YawProgram) -> Telemetry:
    """The telemetry grid of ``prog`` (every telemetry sample, program yaw, signals zero), for analyses."""
    every = study.sample_grid.telemetry_steps
    k = np.arange(0, prog.n_steps, every)
    z = np.zeros(k.size)
    return Telemetry(prog.t0_s + prog.times_s()[k], prog.yaw_at_steps()[k], z, z, z, 0, True)


def design_telemetry(study: Study) -> Telemetry:
    """Time grid and program yaw of the study's maneuver as telemetry (signals zero), for analyses."""
    return grid_telemetry(study, maneuver_program(study))


def maneuver_program(study: Study) -> YawProgram:
    """The study's calibration maneuver (its stops, dwell and slew rate), aligned to EHS samples."""
    return _program(study, study.maneuver.stops(), None)[0]


def simulate_telemetry(study: Study, n_draws: int = 1, seed: int | None = None,
                       params: np.ndarray | None = None, x0: np.ndarray | None = None,
                       n_threads: int = 0) -> list[Telemetry]:
    """Fly the study's maneuver ``n_draws`` times (compiled batch) and return the telemetry of each.

    Draw ``i`` uses the noise of draw ``i`` of ``seed`` (:meth:`NoiseModel.generate`; ``seed`` defaults to
    the study's), so a draw does not depend on the batch size or thread count. ``params``
    ``(n_draws, 26)`` defaults to the study's errors; ``x0`` to the study's initial attitude.
    """
    sim = Simulator(study.loop.stabilisation, study.simulation.backend, study.loop.onboard_kinematics)
    prog = maneuver_program(study)
    seed = study.seed if seed is None else seed
    if params is None:
        params = np.tile(np.array(study.params()), (n_draws, 1))
    if x0 is None:
        x0 = np.tile(initial_state(sim.model, prog.segments[0].yaw_start_rad, study.initial_attitude_rad),
                     (n_draws, 1))
    noise = None
    if study.noise_given:
        noise = np.stack([study.noise.generate(seed, i, prog.n_steps, study.simulation.dt_s,
                                               study.loop.w0_rad_s) for i in range(n_draws)])
    every = study.sample_grid.telemetry_steps
    psi = prog.yaw_at_steps()[::every]
    if study.stop_gains() is not None:  # gains that change from stop to stop: each draw flown in pieces
        p_start, schedule = _gain_schedule(study, prog, 0)
        gains_cols = [PARAM_INDEX[k] for k in ("k1_1_s", "k2_1_s", "k3_1_s")]
        ys = []
        for i in range(n_draws):
            def with_gains(q, i=i):
                out = params[i].copy()
                out[gains_cols] = q[gains_cols]
                return out
            r = sim.run(prog, with_gains(p_start), x0[i], None if noise is None else noise[i],
                        schedule=[(k, with_gains(q)) for k, q in schedule])
            ys.append(r.y[::every])
        res = SimResult(prog.times_s()[::every], np.stack(ys), x0, sim.backend)
    else:
        res = sim.run_batch(prog, params, x0, noise, decim=every, n_threads=n_threads)
    out = []
    for i in range(n_draws):
        y = res.y[i]
        eps, mu, lam = (y[:, OUTPUT_NAMES.index(k)] for k in ("eps", "mu", "lam"))
        out.append(Telemetry(res.t_s, psi, eps, mu, lam, 0, True))
    return out


def maneuver_gains(study: Study):
    """The gains of the calibration maneuver when all its stops fly one set (else the first stop's)."""
    g = study.stop_gains()
    return study.loop.gains if g is None else g[0]


def _gain_schedule(study: Study, prog: YawProgram, n_prefix: int) -> tuple[np.ndarray, list]:
    """Parameters at the start of a pass and ``[(first_step, params)]`` where a stop with other gains begins
    (the slew into a stop flies that stop's gains)."""
    g = study.stop_gains()
    if g is None:
        return study.params(), []
    params = [study.loop.with_gains(x).params(study.errors) for x in g]
    stops = prog.stop_segments()[n_prefix:]
    segs = list(prog.segments)
    schedule = []
    for i in range(1, len(stops)):
        k = segs.index(stops[i])
        first = segs[k - 1].first_step if k > 0 and segs[k - 1].kind == "slew" else stops[i].first_step
        if g[i] != g[i - 1]:
            schedule.append((first, params[i]))
    return params[0], schedule


def _estimates(tel: Telemetry, study: Study, truth: dict[str, float]) -> dict[str, dict]:
    """Every estimator on the same telemetry, with their errors against the injected truth."""
    out: dict[str, dict] = {}
    spec = study.estimation_spec()
    for method in Method:
        try:
            est = estimate(tel, spec, method)
        except IdentifiabilityError as exc:
            out[method.value] = {"error": str(exc), "reason": exc.reason}
            continue
        except (TelemetryError, ResourceError) as exc:
            # a compared method that cannot run on this telemetry (too few samples per stop, too many stops for
            # the least squares' memory) is reported; the applied one's error stops the run
            if method == study.calibration.method:
                raise
            out[method.value] = {"error": str(exc), "reason": exc.reason}
            continue
        est["error_vs_truth"] = {k: est["corrections"][k] - truth[k] for k in truth}
        out[method.value] = est
    return out


def _rss(err: dict[str, float]) -> float:
    return float(np.sqrt(sum(v * v for v in err.values())))


def _steady(result: SimResult) -> dict[str, float]:
    n = max(2, int(len(result.t_s) * STEADY_FRACTION))
    return {ax: float(np.mean(result.output(ax)[-n:])) for ax in AXES}


def _said_once(items: list[tuple[int, str, str]]) -> list[str]:
    """Estimator warnings of every pass, each said once: the same warning of the same method on several passes (its
    numbers aside) becomes one line naming the passes (the first pass's numbers kept)."""
    import re

    groups: dict[tuple[str, str], list[tuple[int, str]]] = {}
    for k, method, text in items:
        groups.setdefault((method, re.sub(r"[-+]?\d[\d.eE+-]*", "#", text)), []).append((k, text))
    out = []
    for (method, _), hits in groups.items():
        ks = [k for k, _ in hits]
        where = f"pass {ks[0]}" if len(ks) == 1 else "passes " + ", ".join(map(str, ks))
        out.append(f"{where}: {method}: {hits[0][1]}")
    return out


def _worse_warning(study: Study, k: int, before: dict[str, float], after: dict[str, float]) -> str | None:
    """The one line that says a pass left the attitude error at yaw 0 larger than before it, or None."""
    # worse only where it shows: the printed digits differ (a second pass at eq. 15's floor moves the 4th digit)
    if round(_rss(after) / ARCMIN, 3) <= round(_rss(before) / ARCMIN, 3):
        return None
    fix = ("compare with the predicted accuracy (calibopt identify) and check the noise model"
           if study.calibration.method is Method.LSQ else
           "the stop averages need long, settled stops; use calibration.method: lsq")
    return (f"pass {k} ({study.calibration.method.value}) left the attitude error at yaw 0 larger than "
            f"before it: {_rss(after) / ARCMIN:.3f}' against {_rss(before) / ARCMIN:.3f}' (root sum "
            f"square of roll, yaw, pitch); {fix}")


def _maneuver_record(study: Study, duration_s: float) -> dict:
    """The maneuver as ``results.json`` records it."""
    stops = study.maneuver.stops()
    dwells = study.maneuver.dwells_s
    return {
        "stops_deg": [float(np.rad2deg(s.yaw_rad)) for s in stops],
        "dwell_s": dwells[0] if len(set(dwells)) == 1 else list(dwells),
        "stops": [{"yaw_deg": float(np.rad2deg(s.yaw_rad)), "dwell_s": s.dwell_s} for s in stops],
        "window_s": study.calibration.window_s,
        "slew_rate_deg_s": float(np.rad2deg(study.maneuver.slew_rate_rad_s)),
        "duration_per_pass_s": duration_s,
        "dt_s": study.simulation.dt_s,
    }


#: Wall time of one pass per telemetry sample [s] (flight, verification and every method's estimate; measured on 2
#: cores with the compiled models cached: the paper study's pass of 37,350 samples and its verification, 2 s).
PASS_S_PER_SAMPLE = 5e-5
#: and its fixed part [s] (loading the compiled models, the identifiability analysis, the estimators' set-up: a
#: 2,670-sample lsq pass of the template study took 4 s)
PASS_FIXED_S = 1.5


def run_study(study: Study, progress=None) -> dict:
    """Fly ``study.calibration.passes`` calibration passes and a verification at yaw 0; return results.

    ``progress``: ``callback(text)`` for one line before the passes (what they are, an estimate of their time) and
    one after each pass (elapsed, the time left at the pace so far)."""
    t_start = time.perf_counter()
    sim = Simulator(study.loop.stabilisation, study.simulation.backend, study.loop.onboard_kinematics)
    p0 = np.array(study.params())
    truth = true_corrections(study.errors)
    flight = itertools.count()  # noise draw of each flight: uncalibrated verify, pass 1, verify 1, ...
    stops = study.maneuver.stops()
    cumulative = dict.fromkeys(COMBO_KEYS, 0.0)
    x = initial_state(sim.model, stops[0].yaw_rad, study.initial_attitude_rad)
    yaw_now: float | None = None
    flights: list[Flight] = []
    passes = []
    t_now = 0.0

    def verify(x_start: np.ndarray, yaw_start: float, corr: dict[str, float]) -> tuple[YawProgram, SimResult]:
        prog, _ = _program(study, [Stop(0.0, study.calibration.verify_s)], yaw_start, t_now)
        noise = _noise(study, prog.n_steps, next(flight), t_now)
        return prog, sim.run(prog, _with_corrections(p0, corr), x_start, noise)

    # Before calibration: the steady errors the instrument errors cause at yaw 0.
    _, uncal = verify(x, stops[0].yaw_rad, cumulative)
    n_pass = study.calibration.passes
    if progress:
        prog1 = maneuver_program(study)
        m = study.sample_grid.telemetry_steps
        n_tel = prog1.n_steps // m
        guess = n_pass * (PASS_FIXED_S + PASS_S_PER_SAMPLE * (n_tel + study.calibration.verify_s
                                                              / (m * study.simulation.dt_s)))
        progress(f"run: {n_pass} pass{'es' if n_pass > 1 else ''} of {prog1.duration_s:.0f} s ({n_tel} telemetry "
                 f"samples), each estimated by every method, then verified for {study.calibration.verify_s:g} s: "
                 f"about {guess:.0f} s "
                 "(a model not in the compiled cache adds its compile once)")
    for k in range(1, n_pass + 1):
        prog, n_prefix = _program(study, stops, yaw_now, t_now)
        # the maneuver flies its stops' gains (a schedule when they differ); verification flies the loop's own
        p_start, schedule = _gain_schedule(study, prog, n_prefix)
        res = sim.run(prog, _with_corrections(p_start, cumulative), x, _noise(study, prog.n_steps, next(flight), t_now),
                      schedule=[(step, _with_corrections(q, cumulative)) for step, q in schedule])
        psi = prog.yaw_at_steps()
        # Ground processing sees the telemetry from the first stop on, exactly as `calibopt estimate` does.
        first = prog.stop_segments()[n_prefix].first_step
        tel = telemetry_of(study, prog, res, first)
        residual_truth = {key: truth[key] - cumulative[key] for key in truth}
        ests = _estimates(tel, study, residual_truth)
        chosen = ests[study.calibration.method.value]
        if "error" in chosen:
            raise IdentifiabilityError(chosen["error"], [])
        if not chosen.success:
            raise ResultError(f"pass {k}: {study.calibration.method.value}: {chosen['message']}; nothing was "
                              "applied or written")
        averages = ests["four-position"].get("stops", [])
        increment = chosen["corrections"]
        cumulative = {key: cumulative[key] + increment[key] for key in cumulative}
        flights.append(Flight(f"pass{k}", prog, res, t_now))
        t_now += prog.duration_s
        x, yaw_now = res.x_final, float(psi[-1])
        vprog, vres = verify(x, yaw_now, cumulative)
        before = passes[-1]["post_calibration_error_rad"] if passes else _steady(uncal)
        after = _steady(vres)
        passes.append({
            "pass": k,
            "stop_averages": averages,
            "increment": increment,
            "estimates": ests,
            "corrections": dict(cumulative),
            "correction_error": {key: cumulative[key] - truth[key] for key in truth},
            "post_calibration_error_rad": after,
            "warning": _worse_warning(study, k, before, after),
            "_telemetry": {"t_s": tel.t_s, "psi_p_rad": tel.psi_p_rad, "eps_rad": tel.eps_rad,
                           "mu_rad": tel.mu_rad, "lam_rad": tel.lam_rad},
        })
        if progress:
            el = time.perf_counter() - t_start
            progress(f"run: pass {k}/{n_pass} done, {el:.0f} s elapsed"
                     + (f", about {el * (n_pass - k) / k:.0f} s left" if k < n_pass else ""))
    flights.append(Flight("verify", vprog, vres, t_now))
    eq15 = eq15_prediction(study.errors)
    post = passes[-1]["post_calibration_error_rad"]
    orbit_error = None
    if study.loop.orbit_drives_loop:
        # what the orbit alone holds the attitude at over the last verification: the same flight, every instrument
        # error zero, no noise (J2's vertical rate or a rate the flight software does not know, read as drift)
        p_zero = p0.copy()
        p_zero[: len(ERROR_NAMES)] = 0.0
        x_zero = initial_state(sim.model, yaw_now)  # from the program attitude: the orbit's drive alone
        orbit_error = _steady(sim.run(vprog, _with_corrections(p_zero, dict.fromkeys(COMBO_KEYS, 0.0)), x_zero, None))
    return {
        "study": study.name,
        "calibopt_version": __version__,
        "seed": study.seed,
        # the absolute time of t = 0 (the orbit's epoch), kept in every output; None when the study gives none
        "epoch_utc": None if study.loop.orbit is None or study.loop.orbit.epoch_utc is None else
        utc_text(study.loop.orbit.epoch_utc),
        "backend": sim.backend,
        "w0_rad_s": study.loop.w0_rad_s,
        "orbit": study.loop.orbit_record((0.0, float(t_now))),
        "gains_1_s": study.loop.gains.as_dict(),
        "calibration_method": study.calibration.method.value,
        "noise": study.noise.describe() if study.noise_given else None,
        "maneuver": _maneuver_record(study, flights[0].program.duration_s),
        "passes": passes,
        "corrections": dict(cumulative),
        "truth": truth,
        "uncalibrated_error_rad": _steady(uncal),
        "post_calibration_error_rad": post,
        "eq15_prediction_rad": eq15,
        # the orbit's own share of the post-calibration error (None on the paper's orbit): no correction removes it
        "orbit_attitude_error_rad": orbit_error,
        "eq15_relative_deviation": {ax: (post[ax] - eq15[ax]) / eq15[ax] if eq15[ax] else None for ax in AXES},
        "warnings": [p["warning"] for p in passes if p["warning"]]
        + _said_once([(p["pass"], f"{m}{'' if m == study.calibration.method.value else ' (compared, not applied)'}",
                       w) for p in passes for m, est in p["estimates"].items() for w in est.get("warnings", [])]),
        "run_time_s": time.perf_counter() - t_start,
        "_flights": flights,
    }
