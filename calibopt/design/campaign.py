"""Monte Carlo validation of designs: the same draws for every design, compiled batches, lsq estimates.

Draw ``i`` of a campaign takes its instrument errors from the study's priors with
``numpy.random.default_rng([seed, i])`` and its noise from the compiled counter-based
generator as sample ``i`` of ``seed`` (:mod:`calibopt.sim.batch`), so a draw is the same
for every design compared, any chunking, any executor (local processes or Dask) and any
thread count. Each chunk of draws is flown for each arm by the batched compiled loop;
the telemetry is estimated by lsq (or, for the four-position and stop-average arms, eq. (14) or its
least-squares generalisation on in-loop stop
averages over several windows, the best window chosen afterwards, to be fair). The excess
post-calibration error of a draw is ``S (c_hat - c)`` (the steady error beyond the
misalignment floor, :func:`calibopt.design.information.steady_error_map`). Only per-draw
rows come back: memory is flat in the number of draws.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import pandas as pd

from calibopt.calibration import true_corrections
from calibopt.choices import Executor, Method, SlewHandling, values
from calibopt.design.information import steady_error_map
from calibopt.design.maneuvers import Design, design_program, design_spec, recorded_steps
from calibopt.design.scenarios import draw_model
from calibopt.errors import CalibOptError, TelemetryError
from calibopt.estimation import four_position as fp
from calibopt.estimation.lsq import estimate_lsq_many
from calibopt.estimation.stop_average import fit_stop_averages
from calibopt.model.gyrocompass import ERROR_NAMES, PARAM_INDEX, build_model
from calibopt.model.names import AXES, COMBO_KEYS
from calibopt.parallel import (
    die_with_parent,
    in_order,
    shared_pool,
    single_core,
    stop_workers,
    submit,
    workers_for,
)
from calibopt.progress import reporter
from calibopt.results import ArmSummary
from calibopt.sections import Study
from calibopt.sim import batch
from calibopt.sim.program import YawProgram
from calibopt.sim.simulator import initial_state
from calibopt.telemetry import Telemetry

#: Averaging windows tried for the closed form [s] (the full dwell is added).
WINDOWS_S = (60.0, 120.0, 200.0, 300.0, 450.0, 600.0, 900.0)


@dataclass(frozen=True)
class Arm:
    """One compared design: a maneuver and an estimation method (:class:`calibopt.choices.Method`)."""

    name: str
    design: Design
    method: Method
    #: how lsq treats the slews (None: the study's option, ``auto`` flown as ``model``); ``reset``: stops only
    slews: SlewHandling | None = None

    def __post_init__(self):
        object.__setattr__(self, "method", Method(self.method))


def draw_params(study: Study, i: int) -> np.ndarray:
    """Simulator parameters of draw ``i``: instrument errors from the priors (1 sigma, zero mean)."""
    rng = np.random.default_rng([study.mc_seed, i])
    p = np.array(study.params())
    pr = study.priors
    z = rng.standard_normal(12)
    if pr.gyro_scale_factor > 0:  # drawn after the others: a study without scale factors keeps its draws
        for a in "xyz":
            p[PARAM_INDEX[f"gyro_scale_factor_{a}"]] = pr.gyro_scale_factor * rng.standard_normal()
    p[PARAM_INDEX["ehs_bias_roll_rad"]], p[PARAM_INDEX["ehs_bias_pitch_rad"]] = pr.ehs_bias_rad * z[:2]
    p[PARAM_INDEX["ehs_mount_x_rad"]], p[PARAM_INDEX["ehs_mount_z_rad"]] = pr.ehs_mount_rad * z[2:4]
    for j, a in enumerate("xyz"):
        p[PARAM_INDEX[f"gyro_misalignment_{a}_rad"]] = pr.gyro_misalignment_rad * z[4 + j]
        p[PARAM_INDEX[f"gyro_drift_{a}_rad_s"]] = pr.gyro_drift_rad_s * z[7 + j]
    return np.concatenate([p, pr.initial_attitude_rad * z[10:12]])  # roll, pitch of the start


def _truth(p: np.ndarray) -> dict[str, float]:
    names = ("ehs_mount_x_rad", "ehs_mount_z_rad", "ehs_bias_roll_rad", "ehs_bias_pitch_rad",
             *(f"gyro_misalignment_{a}_rad" for a in "xyz"), *(f"gyro_drift_{a}_rad_s" for a in "xyz"))
    return true_corrections({n: p[PARAM_INDEX[n]] for n in names})


def _windows(prog: YawProgram, recorded: np.ndarray | None = None
             ) -> tuple[list[tuple[int, int]], list[tuple[int, float]], list[list[tuple[int, int]]]]:
    """Step windows at the end of every stop for each trial length, their (stop, length) labels, and for each label
    the pieces it averages over: ``(window index, steps)``. ``recorded``: per RK4 step, False inside a data gap;
    a window is then averaged over its recorded runs (a label whose every step is in a gap has no pieces)."""
    wins, labels, parts = [], [], []
    for length in (*WINDOWS_S, math.inf):
        for s in prog.stop_segments():
            n = s.last_step - s.first_step
            k = n if math.isinf(length) else min(n, max(2, round(length / prog.dt_s)))
            a, b = s.last_step - k, s.last_step
            runs = [(a, b)] if recorded is None else _runs(recorded, a, b)
            parts.append([(len(wins) + i, hi - lo) for i, (lo, hi) in enumerate(runs)])
            wins.extend(runs)
            labels.append((s.stop_index, length))
    return wins, labels, parts


def _runs(recorded: np.ndarray, a: int, b: int) -> list[tuple[int, int]]:
    """The runs ``[lo, hi)`` of consecutive recorded steps in ``[a, b)``."""
    r = np.concatenate([[False], recorded[a:b], [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(r))
    return [(a + int(lo), a + int(hi)) for lo, hi in zip(edges[::2], edges[1::2])]


def _label_means(window_mean: np.ndarray, parts: list[list[tuple[int, int]]]) -> np.ndarray:
    """``(draws, labels, k)``: each label's mean over its recorded pieces (steps-weighted); NaN where none."""
    out = np.full((window_mean.shape[0], len(parts), window_mean.shape[2]), np.nan)
    for i, pieces in enumerate(parts):
        if pieces:
            idx = [w for w, _ in pieces]
            wt = np.array([n for _, n in pieces], dtype=float)
            out[:, i] = np.tensordot(window_mean[:, idx], wt / wt.sum(), axes=([1], [0]))
    return out


def run_chunk(study: Study, arms: list[Arm], first: int, last: int, n_threads: int = 1,
              from_prior: bool = False) -> list[dict[str, Any]]:
    """Fly draws ``[first, last)`` for every arm and return one row per draw, arm (and window).

    ``from_prior``: each draw's truth also comes from the prior of a robust design (``design.uncertain``,
    :func:`calibopt.design.scenarios.draw_model`: its noise scale, scale-factor sigma, loop), while the estimator
    keeps the declared model, as in flight.

    A chunk is one core's work (the campaign runs chunks in parallel): the BLAS under numpy and scipy is held to
    one thread meanwhile (:func:`calibopt.parallel.single_core`). Left at its default (a thread per core in every
    worker), the idle BLAS threads spin against the other workers: 50 draws of realistic_leo took 25.7 s on 2 cores
    instead of 9.5 s.
    """
    with single_core():
        return _run_chunk(study, arms, first, last, n_threads, from_prior)


def _fly(study: Study, truths: list[Study] | None, prog, p: np.ndarray, x0: np.ndarray, first: int, **kw):
    """:func:`calibopt.sim.batch.run_monte_carlo` of the draws ``p``; with ``truths`` (one study per draw: the
    prior's models) each draw flies its own noise model, its noise still draw ``first + j`` of the seed."""
    seed, w0, stab = int(study.mc_seed), study.loop.w0_rad_s, study.loop.stabilisation
    kin = study.loop.onboard_kinematics
    if truths is None:
        return batch.run_monte_carlo(prog, p, x0, study.noise if study.noise_given else None, seed, w0, stab,
                                     sample_offset=first, kinematics=kin, **kw)
    parts = [batch.run_monte_carlo(prog, p[j:j + 1], x0[j:j + 1], t.noise if study.noise_given else None, seed, w0,
                                   stab, sample_offset=first + j, kinematics=kin, **kw) for j, t in enumerate(truths)]
    trace = None if parts[0].trace is None else np.concatenate([r.trace for r in parts])
    return batch.MonteCarloResult(np.concatenate([r.window_mean for r in parts]),
                                  np.concatenate([r.tail_mean for r in parts]),
                                  np.concatenate([r.x_final for r in parts]), trace, parts[0].trace_every)


def _run_chunk(study: Study, arms: list[Arm], first: int, last: int, n_threads: int,
               from_prior: bool = False) -> list[dict[str, Any]]:
    truths = None
    if from_prior:
        u, sf0 = study.design.uncertain, study.priors.gyro_scale_factor
        truths = [draw_model(u, sf0, int(study.mc_seed), i).applied(study) for i in range(first, last)]
    draws = np.array([draw_params(truths[i - first] if truths else study, i) for i in range(first, last)])
    params, att = draws[:, :-2], draws[:, -2:]
    model = build_model(study.loop.stabilisation, study.loop.onboard_kinematics)
    S = steady_error_map(study.loop.gains.as_tuple(), study.loop.w0_rad_s)
    m = study.sample_grid.steps_per_sample
    every = m * study.simulation.telemetry_every
    rows: list[dict[str, Any]] = []
    gaps = study.design.data_gaps_s
    averaging = (Method.FOUR_POSITION, Method.STOP_AVERAGE)
    # the arms of one design (the closed forms, lsq, stops only) fly the same draws: one flight each, with the stop
    # windows' means and the telemetry trace its arms read (the same numbers as a flight per arm)
    flights: dict[Design, Any] = {}
    for arm in arms:
        prog = design_program(arm.design, study)
        gains = arm.design.gains
        p = params.copy()
        p[:, PARAM_INDEX["k1_1_s"]], p[:, PARAM_INDEX["k2_1_s"]], p[:, PARAM_INDEX["k3_1_s"]] = gains
        averaged = arm.method in averaging
        rec = recorded_steps(arm.design, prog, gaps) if gaps else None
        wins, labels, parts = _windows(prog, rec) if averaged else ([], [], [])
        if arm.design not in flights:
            x0 = np.array([initial_state(model, prog.segments[0].yaw_start_rad, (a[0], 0.0, a[1])) for a in att])
            mates = [a for a in arms if a.design == arm.design]
            any_avg = any(a.method in averaging for a in mates)
            any_trace = any(a.method not in averaging for a in mates)
            w_all = (wins or _windows(prog, rec)[0]) if any_avg else []
            flights[arm.design] = (_fly(study, truths, prog, p, x0, first, windows=w_all,
                                        trace_every=every if any_trace else 0, n_threads=n_threads), x0.shape[1])
        res, nx = flights[arm.design]
        if wins and study.loop.orbit_drives_loop:
            # the closed forms read the stop averages less the orbit's own signal, as `calibopt estimate` does
            # (calibopt/estimation/orbit_signal.py): the same program flown with every instrument error zero, no noise
            # (each draw's own loop when the truths come from the prior)
            p0 = (p if truths else p[:1]).copy()
            p0[:, : len(ERROR_NAMES)] = 0.0
            x00 = np.broadcast_to(initial_state(model, prog.segments[0].yaw_start_rad), (len(p0), nx))
            own = batch.run_monte_carlo(prog, p0, x00, None, int(study.mc_seed), study.loop.w0_rad_s,
                                        study.loop.stabilisation, windows=wins, n_threads=1,
                                        kinematics=study.loop.onboard_kinematics)
            res = replace(res, window_mean=res.window_mean - own.window_mean)
        means = _label_means(res.window_mean, parts) if wins else None
        # The telemetry is flown by the estimator's own model, slews included, so the slew model is
        # right by construction: the Hausman test of ``estimation.slews: auto`` would only cost time.
        opts = study.estimation
        slews = arm.slews or (SlewHandling.MODEL if opts.slews is SlewHandling.AUTO else opts.slews)
        base_spec = design_spec(study)
        spec = replace(base_spec.with_gains(gains), options=replace(base_spec.options, slews=slews))
        psi = prog.yaw_at_steps()[::every]
        keep = rec[::every] if gaps else None
        program = prog.knot_table() if gaps else None
        fits: list[Any] = []
        if arm.method is Method.LSQ:
            # the draws fly one program on one grid: fitted in lockstep, their trajectories made one per SIMD lane
            tels = []
            for j in range(last - first):
                y = res.trace[j]
                tel = Telemetry(prog.t0_s + prog.times_s()[::every], psi, y[:, 3], y[:, 4], y[:, 5], 0, True)
                if keep is not None:
                    # the samples in the data gaps are missing; the program is known through them (the commands,
                    # as `calibopt estimate --maneuver` gives them): a slew inside a gap has no sample to find it by
                    tel = replace(tel, program_knots=program).keep(keep)
                tels.append(tel)
            fits = estimate_lsq_many(tels, spec)
        for j in range(last - first):
            truth = _truth(params[j])
            base = {"draw": first + j, "arm": arm.name, "method": arm.method.value,
                    **{f"true_{k}": truth[k] for k in COMBO_KEYS}}
            if arm.method is Method.FOUR_POSITION:
                for length in sorted({lab[1] for lab in labels}):
                    stops = {}
                    for (si, ln), w in zip(labels, means[j]):
                        if ln == length and np.isfinite(w).all():  # a stop wholly in a data gap has no average
                            a = fp.nearest_position(arm.design.yaw_rad[si])
                            stops[a] = fp.StopAverage(float(np.degrees(arm.design.yaw_rad[si])), *map(float, w), 0,
                                                      0.0, 0.0)
                    window = "dwell" if math.isinf(length) else length
                    try:
                        est = fp.corrections(stops, *gains, study.loop.w0_rad_s)
                    except TelemetryError as exc:  # a stop wholly in a data gap: eq. (14) lacks it
                        rows.append(_failed_row(base, truth, S, window, exc))
                        continue
                    rows.append(_row(base, est, truth, S, window, True))
            elif arm.method is Method.STOP_AVERAGE:
                for length in sorted({lab[1] for lab in labels}):
                    sel = [(arm.design.yaw_rad[si], w[:2]) for (si, ln), w in zip(labels, means[j])
                           if ln == length and np.isfinite(w).all()]
                    window = "dwell" if math.isinf(length) else length
                    try:
                        est, _ = fit_stop_averages([a for a, _ in sel], np.array([w for _, w in sel]), spec)
                    except CalibOptError as exc:  # the stops data gaps leave cannot give the five combinations
                        rows.append(_failed_row(base, truth, S, window, exc))
                        continue
                    rows.append(_row(base, est, truth, S, window, True))
            else:
                fit = fits[j]
                if isinstance(fit, (CalibOptError, np.linalg.LinAlgError)):  # a draw the fit refuses: a failed draw
                    rows.append(_failed_row(base, truth, S, None, fit))
                    continue
                if isinstance(fit, Exception):
                    raise fit
                rows.append(_row(base, fit["corrections"], truth, S, None, fit.success,
                                 "" if fit.success else str(fit["message"])[:200]))
    return rows


def _failed_row(base, truth, S, window, exc: Exception) -> dict[str, Any]:
    """A draw that gave no estimate: NaN estimates and the first line of why (mc.csv's ``failure``)."""
    return _row(base, dict.fromkeys(COMBO_KEYS, math.nan), truth, S, window, False, str(exc).splitlines()[0][:200])


def _row(base, est, truth, S, window, success: bool, failure: str = "") -> dict[str, Any]:
    """One draw of one arm (``failure``: why the fit gave no answer, empty when it did: mc.csv's reason column)."""
    dc = np.array([est[k] - truth[k] for k in COMBO_KEYS])
    excess = S @ dc
    return {**base, "window_s": window, "success": bool(success), "failure": failure,
            **{f"est_{k}": est[k] for k in COMBO_KEYS},
            **{f"excess_{ax}_rad": float(v) for ax, v in zip(AXES, excess)}}


#: An arm whose fits fail in more than this fraction of the draws is flagged (its RMS is over the rest).
FAILED_FRACTION_FLAG = 0.01


def failure_flags(mc: dict[str, ArmSummary]) -> list[str]:
    """One line per arm of :func:`summarise` with more than :data:`FAILED_FRACTION_FLAG` failed draws."""
    out = []
    for arm, m in mc.items():
        if m.failed_fraction > FAILED_FRACTION_FLAG:
            why = "; ".join(f"{n} x {r}" for r, n in list(m.failure_reasons.items())[:2])
            out.append(f"{arm}: {m.n_failed_fits} of {m.n_draws_attempted} draws failed "
                       f"({100 * m.failed_fraction:.1f} %, more than {100 * FAILED_FRACTION_FLAG:g} %); its RMS "
                       f"is over the {m.n_draws} that gave an answer ({why})")
    return out


#: A prediction outside the Monte Carlo RMS's 95 % interval widened by this factor either way is flagged.
PREDICTION_FLAG_FACTOR = 1.2


def prediction_flags(mc: dict[str, ArmSummary], predicted: dict[str, dict[str, float]]) -> list[str]:
    """One line per arm whose predicted RMS (exact information) lies outside its Monte Carlo RMS's 95 % interval
    widened by :data:`PREDICTION_FLAG_FACTOR`, on some axis: the estimator and its prediction disagree there,
    and the prediction of that arm is not to be relied on."""
    out = []
    for arm, pred in predicted.items():
        bad = []
        for ax in AXES:
            lo, hi = mc[arm].rms_ci95_rad[ax]
            p = pred.get(ax)
            if p and (p < lo / PREDICTION_FLAG_FACTOR or p > hi * PREDICTION_FLAG_FACTOR):
                bad.append(f"{ax} x{mc[arm].rms_rad[ax] / p:.2f}")
        if bad:
            out.append(f"{arm}: the Monte Carlo RMS is not the predicted one ({', '.join(bad)} the prediction, "
                       f"beyond the {mc[arm].n_draws} draws' 95 % interval): its prediction is not to be relied on")
    return out


#: Seconds to wait for a Dask scheduler to answer before the design study gives up on it.
SCHEDULER_TIMEOUT_S = 10.0


def check_scheduler(address: str, timeout_s: float = SCHEDULER_TIMEOUT_S) -> None:
    """A one-line :class:`CalibOptError` when no Dask scheduler answers at ``address`` within ``timeout_s``."""
    from dask.distributed import Client

    try:
        with Client(address, timeout=f"{timeout_s:g}s"):
            pass
    except (OSError, TimeoutError, ValueError) as exc:
        raise CalibOptError(f"--scheduler {address}: no Dask scheduler answered within {timeout_s:g} s "
                            f"({str(exc).splitlines()[0][:120]}); start one (dask scheduler) and give its address, "
                            "or leave out --scheduler for a local cluster") from None


def run_campaign(study: Study, arms: list[Arm], n_draws: int, executor: Executor | str = Executor.LOCAL,
                 scheduler: str | None = None, chunk: int | None = None,
                 progress: Callable[[int, int], None] | None = None, from_prior: bool = False) -> pd.DataFrame:
    """All draws for all arms, in chunks on local processes (default) or Dask; rows in draw order.
    ``from_prior``: the truths drawn from the robust design's prior too (:func:`run_chunk`)."""
    try:
        executor = Executor(executor)
    except ValueError:
        raise CalibOptError(f"unknown executor {executor!r} (use {' or '.join(values(Executor))})") from None
    chunk = chunk or int(study.monte_carlo.chunk)
    bounds = [(i, min(i + chunk, n_draws)) for i in range(0, n_draws, chunk)]
    rows: list[dict[str, Any]] = []
    done = 0
    if progress:
        progress(0, len(bounds))  # the clock of the time-left estimate starts now
    if executor is Executor.DASK:
        try:
            from dask.distributed import Client, LocalCluster, as_completed
        except ImportError:
            raise CalibOptError("--executor dask needs Dask distributed (pip install 'calibopt[dask]')") from None
        cluster = None if scheduler else LocalCluster(n_workers=os.cpu_count() or 1, threads_per_worker=1,
                                                       processes=True, dashboard_address=None)
        try:
            client_cm = Client(scheduler or cluster, timeout=f"{SCHEDULER_TIMEOUT_S:g}s")
        except (OSError, TimeoutError) as exc:
            raise CalibOptError(f"--scheduler {scheduler}: no Dask scheduler answered ({str(exc).splitlines()[0]})"
                                ) from None
        with client_cm as client:
            futures = [client.submit(run_chunk, study, arms, a, b, 1, from_prior, pure=False) for a, b in bounds]
            for fut in as_completed(futures):
                rows.extend(fut.result())
                done += 1
                if progress:
                    progress(done, len(bounds))
        if cluster is not None:
            cluster.close()
    else:
        workers = workers_for(len(bounds))
        shared = shared_pool()
        if shared is not None:  # a design study's one pool (calibopt.parallel.shared_workers)
            for out in in_order([submit(shared, run_chunk, study, arms, a, b, 1, from_prior) for a, b in bounds]):
                rows.extend(out)
                done += 1
                if progress:
                    progress(done, len(bounds))
        elif workers <= 1:
            for a, b in bounds:
                rows.extend(run_chunk(study, arms, a, b, n_threads=0, from_prior=from_prior))
                done += 1
                if progress:
                    progress(done, len(bounds))
        else:
            with ProcessPoolExecutor(max_workers=workers, initializer=die_with_parent) as pool:
                try:
                    for out in pool.map(run_chunk, *zip(*[(study, arms, a, b, 1, from_prior) for a, b in bounds])):
                        rows.extend(out)
                        done += 1
                        if progress:
                            progress(done, len(bounds))
                except BaseException:  # Ctrl-C, SIGTERM (SystemExit), a failed chunk: stop the workers now
                    stop_workers(pool)
                    raise
    df = pd.DataFrame(rows)
    return df.sort_values(["draw", "arm", "window_s"], na_position="first", kind="stable").reset_index(drop=True)


def rms_interval(rms: float, n: int, level: float = 0.95) -> list[float]:
    """Central ``level`` interval of an RMS over ``n`` independent zero-mean Gaussian draws:
    ``n RMS^2 / sigma^2 ~ chi2(n)``, so ``sigma`` lies in ``RMS sqrt(n / chi2_(1+-level)/2(n))``."""
    # chi2.ppf(q, n) = chdtri(n, 1 - q), from scipy.special: scipy.stats would be 0.6 s of imports in a design run
    from scipy.special import chdtri

    a = (1 - level) / 2
    return [float(rms * math.sqrt(n / chdtri(n, a))), float(rms * math.sqrt(n / chdtri(n, 1 - a)))]


def summarise(df: pd.DataFrame) -> dict[str, ArmSummary]:
    """Monte Carlo RMS of the excess error per arm and axis (closed form: the best window).

    A closed form is averaged over trial windows at the end of every stop; the best of them is reported, and its
    draws are the arm's (a window that gives nothing in any draw, e.g. one inside a data gap, is not a candidate).
    """
    out = {}
    for arm, g in df.groupby("arm", sort=False):
        if g["method"].iloc[0] in (Method.FOUR_POSITION.value, Method.STOP_AVERAGE.value):
            g = _best_window(g)
        ok = g["success"].astype(bool)
        n_failed = int((~ok).sum())
        reasons = (g.loc[~ok, "failure"].fillna("").astype(str).value_counts().to_dict()
                   if "failure" in g and n_failed else {})
        n_attempted = int(len(g))
        g = g[ok]  # a fit that did not converge is not an estimate
        if g.empty:
            raise CalibOptError(f"Monte Carlo arm {arm!r}: every one of its {n_attempted} draws failed "
                                f"({next(iter(reasons), 'no reason recorded')}); no RMS to report")
        window = str(g["window_s"].iloc[0]) if g["method"].iloc[0] in (Method.FOUR_POSITION.value,
                                                                        Method.STOP_AVERAGE.value) else None
        rms = {ax: float(np.sqrt((g[f"excess_{ax}_rad"] ** 2).mean())) for ax in AXES}
        out[arm] = ArmSummary(
            method=g["method"].iloc[0], window_s=window, n_draws=int(len(g)), n_failed_fits=n_failed,
            n_draws_attempted=n_attempted, failed_fraction=n_failed / max(n_attempted, 1),
            failure_reasons={str(k): int(v) for k, v in reasons.items()}, rms_rad=rms,
            rms_ci95_rad={ax: rms_interval(rms[ax], len(g)) for ax in AXES},
            rms_combination={k: float(np.sqrt(((g[f"est_{k}"] - g[f"true_{k}"]) ** 2).mean())) for k in COMBO_KEYS})
    return out


def _best_window(g: pd.DataFrame) -> pd.DataFrame:
    """The rows of the trial window with the smallest total RMS over its successful draws (every draw of it, failed
    ones included); windows with no successful draw are not candidates (all rows when none has one)."""
    best, best_tot = None, math.inf
    key = g["window_s"].astype(str)
    for w, gw in g.groupby(key):
        gw = gw[gw["success"].astype(bool)]
        if gw.empty:
            continue
        tot = float(np.sqrt(sum((gw[f"excess_{ax}_rad"] ** 2).mean() for ax in AXES)))
        if tot < best_tot:
            best, best_tot = w, tot
    return g if best is None else g[key == best]


def terminal_progress(label: str) -> Callable[[int, int], None]:
    """Progress of a stage on stderr: a tqdm bar on a terminal; elsewhere (CI, nohup, a notebook) one log line
    when the stage starts and one every 10 % with the time left (:func:`calibopt.progress.reporter`)."""
    return reporter(label)
