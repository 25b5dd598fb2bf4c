"""Optimal design of the calibration maneuver: criteria, IPOPT multi-start, brute-force sweep, Pareto.

Design variables: the yaw of every stop (increasing: every slew turns the same way at the
rate limit, so its duration ``(psi[i+1] - psi[i]) / rate`` is smooth), the dwell of every
stop and, where they matter (telemetry decimated below the loop rate), the gains during
calibration. Constraints: total time with slews ``<= T_max``, dwell ``>= min_dwell``, total
sweep ``<= 360 deg``, gain bounds, damping ratio of the roll-yaw and pitch-yaw loops
``>= zeta_min`` (checked afterwards on the eigenvalues for all yaw angles).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np

from calibopt.choices import Criterion
from calibopt.design.criteria import damping
from calibopt.design.maneuvers import Design, allowed_intervals
from calibopt.design.nlp import _nlp, _slack_start
from calibopt.design.problem import SLEW_ROBUST_TOL, DesignProblem
from calibopt.errors import DesignError
from calibopt.parallel import map_on_cores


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


def _stop_bounds(psi0: np.ndarray, keep_out: tuple[tuple[float, float], ...]) -> tuple[np.ndarray, np.ndarray]:
    """Each stop's yaw bounds [rad] for one start: the allowed interval (outside every keep-out range,
    :func:`calibopt.design.maneuvers.allowed_intervals`) nearest its starting yaw. A start assigns the stops to the
    allowed sectors (the projection keeps them in order), IPOPT moves them within; the starts explore the
    assignments. Without keep-outs: ``[-pi, 3 pi]``."""
    iv = allowed_intervals(keep_out)
    lo, hi = np.empty(psi0.size), np.empty(psi0.size)
    for i, p in enumerate(psi0):
        a, b = min(iv, key=lambda ab: 0.0 if ab[0] <= p <= ab[1] else min(abs(p - ab[0]), abs(p - ab[1])))
        lo[i], hi[i] = a, b
    return lo, hi


def _spread(psi: np.ndarray, lo: np.ndarray, hi: np.ndarray, gap_rad: float = math.radians(1.0)) -> np.ndarray:
    """Starting yaws moved apart where the keep-out projection put several on one edge (a zero-length slew has no
    information model): consecutive stops in one sector at least ``gap_rad`` apart where the sector allows, in
    order, within their bounds."""
    out = psi.copy()
    for i in range(1, out.size):
        if lo[i] == lo[i - 1] and out[i] - out[i - 1] < gap_rad:
            out[i] = min(out[i - 1] + gap_rad, hi[i])
    for i in range(out.size - 2, -1, -1):  # stops pushed against a sector's upper edge: back down, in order
        if lo[i] == lo[i + 1] and out[i + 1] - out[i] < gap_rad:
            out[i] = max(out[i + 1] - gap_rad, lo[i])
    return out


def _active(problem: DesignProblem, n: int, x: np.ndarray, gains_free: bool) -> list[str]:
    psi, frac = x[:n], x[n:2 * n]
    out = []
    sweep_s = abs(psi[-1] - psi[0]) / problem.slew_rate_rad_s
    total = (frac.sum() + x[2 * n + 3:2 * n + 5].sum()) * problem.t_max_s + sweep_s
    if total >= problem.t_max_s * (1 - 1e-6):
        out.append("total time = T_max")
    for i, d in enumerate(frac * problem.t_max_s):
        if d <= problem.min_dwell_s * (1 + 1e-6):
            out.append(f"dwell {i + 1} = min_dwell")
    for i in range(n - 1):
        if abs(psi[i + 1] - psi[i]) <= 1e-6:
            out.append(f"stops {i + 1},{i + 2} merge")
    if abs(psi[-1] - psi[0]) >= 2 * math.pi * (1 - 1e-6):
        out.append("sweep = 360 deg")
    if gains_free:
        for j, (lo, hi) in enumerate(problem.gain_bounds):
            if x[2 * n + j] <= lo * (1 + 1e-6) or x[2 * n + j] >= hi * (1 - 1e-6):
                out.append(f"k{j + 1} at bound")
    return out


def stops_reference(problem: DesignProblem) -> np.ndarray:
    """The four-position maneuver's exact stops-only per-axis expected squared error [rad^2] at ``T_max``: the
    bound of ``design.slew_robust`` (DesignError when that maneuver does not fit in the budget)."""
    try:
        return problem.stops_excess(problem.slew_robust_reference())
    except DesignError:
        raise DesignError(f"design.slew_robust compares every design with the four-position maneuver, which "
                          f"does not fit in design.t_max_s = {problem.t_max_s:g} s; raise t_max_s, or set "
                          "design.slew_robust: false") from None


def _solve_stop_count(problem: DesignProblem, n: int, gains_free: bool, starts: list[tuple],
                      robust: bool, ref_exact: np.ndarray | None) -> list[StartResult]:
    """IPOPT from each of ``starts`` (label, initial yaws[, initial dwells [s]]) with ``n`` stops, each result
    checked on the maneuver as flown and scored by the exact criterion (the NLP built once for them all)."""
    T = problem.t_max_s
    results: list[StartResult] = []
    solver, lbg, ubg, n_extra, parts = _nlp(problem, n, gains_free)
    fixed = problem.first_stop
    if fixed is not None:
        fixed = (math.remainder(fixed[0], 2 * math.pi), fixed[1])
    for label, psi0, *dwell0 in starts:
        t0 = time.perf_counter()
        if problem.descending and not dwell0:  # the start mirrored: its yaws decrease from the first
            psi0 = np.asarray(psi0, dtype=float)
            psi0 = 2 * psi0[0] - psi0
            label = f"{label}, descending"
        if fixed is not None:  # every start from the fixed first stop on
            psi0 = np.asarray(psi0, dtype=float)
            psi0 = psi0 - psi0[0] + fixed[0] if not dwell0 else np.concatenate([[fixed[0]], psi0[1:]])
        rate = problem.slew_rate_rad_s
        slew = abs(psi0[-1] - psi0[0]) / rate  # (an acceleration limit's rate / accel per slew, too)
        if problem.slew_acceleration_rad_s2:
            slew += (n + 1) * rate / problem.slew_acceleration_rad_s2
        # the start and end yaws on the turn nearest the first and last stops of this start (the slews' branch)
        par, e0, e_hi = np.zeros(2), np.zeros(2), np.zeros(2)
        for j, (given, end) in enumerate(((problem.start_yaw_rad, psi0[0]), (problem.end_yaw_rad, psi0[-1]))):
            if given is not None:
                par[j] = end - math.remainder(end - given, 2 * math.pi)
                e0[j], e_hi[j] = abs(end - par[j]) / rate / T, 1.0
        frac0 = np.full(n, max((T - slew - e0.sum() * T) / n, problem.min_dwell_s) / T * 0.999)
        if dwell0:  # a warm start's own dwells, inside the budget
            frac0 = np.maximum(np.asarray(dwell0[0]) / T, problem.min_dwell_s / T) * min(
                1.0, 0.999 * (1 - slew / T - e0.sum()) / max(np.sum(dwell0[0]) / T, 1e-12))
        g0 = np.array(problem.operational_gains)
        x0 = np.concatenate([psi0, frac0, g0, e0 * 1.001])
        if problem.keep_out_slews:
            # every stop in the allowed arc of the entry attitude, the slews increasing along it (so never through a
            # keep-out), the entry and exit attitudes at their places on it
            a, b = problem.slew_arc()
            psi_lo, psi_hi = np.full(n, a), np.full(n, b)
            x0[:n] = (np.clip(psi0, a, b) if dwell0 else  # a warm start's yaws are on the arc already
                      a + (b - a) * (np.asarray(psi0) + math.pi / n) / (2 * math.pi))
            for j, given in enumerate((problem.start_yaw_rad, problem.end_yaw_rad)):
                if given is not None:
                    par[j] = a + (given - a) % (2 * math.pi)
                    e0[j] = abs(x0[0 if j == 0 else n - 1] - par[j]) / rate / T
            x0[2 * n + 3:2 * n + 5] = e0 * 1.001
        else:
            psi_lo, psi_hi = _stop_bounds(psi0, problem.keep_out_yaw_rad)
            x0[:n] = _spread(np.clip(psi0, psi_lo, psi_hi), psi_lo, psi_hi)
        lbx = np.concatenate([psi_lo, np.full(n, problem.min_dwell_s / T),
                              [b[0] for b in problem.gain_bounds] if gains_free else g0, np.zeros(2)])
        ubx = np.concatenate([psi_hi, np.ones(n),
                              [b[1] for b in problem.gain_bounds] if gains_free else g0, e_hi])
        if fixed is not None:  # the first stop's yaw fixed, its dwell at least what has been flown of it
            x0[0] = lbx[0] = ubx[0] = fixed[0]
            lbx[n] = max(lbx[n], fixed[1] / T)
            ubx[n] = max(ubx[n], lbx[n])
            x0[n] = min(max(x0[n], lbx[n] * 1.001), ubx[n])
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
        info_model = np.array(problem.info_fn(n, gains_free)(psi, frac * T, gains, raw.entry_slew_s))
        crit_model = problem.value(info_model)
        try:
            design = problem.finalised(raw)
            feasible = True
        except DesignError:
            design, feasible = raw, False
        crit_exact = problem.score(design) if np.isfinite(crit_model) else math.inf
        feasible &= (problem.duration_s(design) <= T * (1 + 1e-9)
                     and min(design.dwell_s) >= problem.min_dwell_s * (1 - 1e-9)
                     and problem.keeps_out(design))
        if fixed is not None:
            feasible &= (abs(math.remainder(design.yaw_rad[0] - fixed[0], 2 * math.pi)) < 1e-6
                         and design.dwell_s[0] >= fixed[1] * (1 - 1e-9))
        if gains_free:
            feasible &= min(damping(gains, problem.w0_rad_s)) >= problem.zeta_min * 0.999
        stops_ratio = None
        if robust and feasible:
            stops_ratio = problem.stops_excess(design) / ref_exact
            feasible &= bool(np.all(stops_ratio <= SLEW_ROBUST_TOL))
        results.append(StartResult(n, label, status, success and feasible, crit_model, crit_exact, design,
                                   _active(problem, n, x, gains_free), iters, time.perf_counter() - t0,
                                   None if stops_ratio is None else [float(r) for r in stops_ratio]))
    return results


def optimise(problem: DesignProblem, progress=None,
             reference: np.ndarray | None = None, parallel: bool = True,
             warm: tuple[Design, ...] = ()) -> tuple[Design, list[StartResult]]:
    """Multi-start IPOPT over the number of stops and initial angles; best by the exact criterion.

    ``warm``: designs each added as one more start of its stop count (a re-plan's rest as planned).

    ``reference``: :func:`stops_reference` when the caller has it already (computed here otherwise).
    ``parallel``: the stop counts on every core (:func:`calibopt.parallel.map_on_cores`; the same results as
    serially; the problem, its information model included, must pickle).
    """
    gains_free = problem.gains_matter if problem.optimise_gains is None else problem.optimise_gains
    rng = np.random.default_rng(problem.seed)
    results: list[StartResult] = []
    T = problem.t_max_s
    robust = problem.slew_robust
    ref_exact = None
    if robust:
        ref_exact = reference if reference is not None else stops_reference(problem)
    # 2 stops alone cannot give 5 combinations (a re-plan's rest adds to the stops flown already)
    n_values = [n for n in problem.n_stops if not robust or n >= 3 or problem.reference is not None]
    if not n_values:
        raise DesignError("design.slew_robust needs at least 3 stops (2 stops alone cannot determine the five "
                          "combinations): raise design.n_stops_max, or set design.slew_robust: false")
    tasks = []
    for n in n_values:  # every start drawn here, in this order, so the starts do not depend on the parallelism
        starts = [("equally spaced", np.arange(n) * 2 * math.pi / n)]
        for k in range(problem.starts_per_n - 1):
            starts.append((f"random {k + 1}", np.sort(rng.uniform(0, 2 * math.pi * (n - 1) / n, n))))
        starts += [(w.label or "warm start", np.array(w.yaw_rad), np.array(w.dwell_s)) for w in warm
                   if len(w.yaw_rad) == n]
        tasks.append((n, starts))
    if problem.data_gaps_s:
        # with data gaps the criterion has a local optimum per way of placing the stops around the gaps: the
        # optimum without the gaps is one more start of every stop count (and is then kept only if it is best)
        _, free = optimise(problem.with_options(data_gaps_s=()), parallel=parallel)
        for n, starts in tasks:
            ok_n = [r for r in free if r.success and r.n_stops == n and len(r.design.yaw_rad) == n
                    and math.isfinite(r.criterion_exact)]
            if ok_n:
                d = min(ok_n, key=lambda r: r.criterion_exact).design
                starts.append(("optimum without the gaps", np.array(d.yaw_rad), np.array(d.dwell_s)))
    jobs = [(problem, n, gains_free, starts, robust, ref_exact) for n, starts in tasks]
    if problem.both_ways and not problem.keep_out_yaw_rad:
        # the other way round too: the equally spaced start of every stop count mirrored
        down = replace(problem, descending=True, both_ways=False)
        jobs += [(down, n, gains_free, starts[:1], robust, ref_exact) for n, starts in tasks if n > 1]
    n_total = sum(len(j[3]) for j in jobs)
    if progress:
        progress(0, n_total)
    # the largest stop counts (the longest) first
    for out in map_on_cores(_solve_stop_count, jobs, serial=not parallel,
                            first=sorted(range(len(jobs)), key=lambda i: -jobs[i][1])):
        results.extend(out)
        if progress:
            progress(len(results), n_total)
    ok = [r for r in results if r.success and np.isfinite(r.criterion_exact)]
    fpd = problem.slew_robust_reference() if robust and not ok else None
    if (fpd is not None and min(fpd.dwell_s) >= problem.min_dwell_s  # it meets the stops-only bound by definition
            and problem.keeps_out(fpd)):
        n_ref = len(fpd.yaw_rad)
        results.append(StartResult(n_ref, f"{fpd.label or 'four-position'} (no start met slew_robust)", "fallback",
                                   True, problem.value(np.array(problem.info_fn(n_ref, gains_free)(
                                       fpd.yaw_rad, fpd.dwell_s, fpd.gains, fpd.entry_slew_s))),
                                   problem.score(fpd), fpd, [], 0, 0.0, [1.0, 1.0, 1.0]))
        ok = results[-1:]
    if not ok:
        raise DesignError(f"no optimiser start converged to a feasible design within design.t_max_s = {T:g} s "
                          f"({len(results)} start(s); raise t_max_s, lower min_dwell_s or add starts_per_n)")
    best = min(ok, key=lambda r: r.criterion_exact)
    return best.design, results
