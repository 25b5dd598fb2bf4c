"""Gauss-Newton on the nonlinear loop; each step a linear least-squares problem (:mod:`.linear_solve`)."""

from __future__ import annotations

import math
from collections.abc import Generator
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from calibopt.choices import Loss
from calibopt.errors import IdentifiabilityError
from calibopt.estimation.linear_solve import LinearSolve, ReducedRows, solve_step
from calibopt.estimation.nullspace import name_directions, unobservable
from calibopt.estimation.problem import Problem, initial_guess, natural_scale, retract, x0_tangent
from calibopt.guards import ROWS_BUDGET_BYTES
from calibopt.model.names import COMBO_KEYS
from calibopt.sections import EstimationSpec

#: Gauss-Newton steps below this (angle-equivalent, rad) are converged whatever the sigmas.
STEP_FLOOR_RAD = 1e-12
#: Converged: every step (the combinations and the nuisance parameters) below this many of its sigmas (an
#: estimate that moves by 1 % of its sigma has arrived; a flat direction of the loop's initial state, as in the
#: stops-only fit of a second-order loop, converges linearly at 2 % per step below it: measured) ...
STEP_TOL_SIGMA = 1e-2
#: ... and the decrease of the cost the step promises below this (chi2 units: the log-likelihood by half of it; 5 %
#: of what one sigma of one unknown is worth. A flat direction of the loop's initial state, with the attitude loop
#: fitted, gives up its last hundredths of chi2 at 3 % per step while the unknowns move by 0.001 sigma: measured).
COST_TOL_CHI2 = 5e-2
#: A step whose cost is above the last point's by more than this (relative: rounding of the sum) is halved ...
COST_RTOL = 1e-12
#: ... at most this many times (1/256 of the Gauss-Newton step); then the last point is the minimum along it.
MAX_HALVINGS = 8
#: At such a minimum the fit has converged when the step it could not take is below this many sigmas.
SETTLED_STEP_OVER_SIGMA = 0.1
#: 1 sigma of the prior on the loop states beyond the attitude at every start (finite stabilisation: the
#: gyrocompass error Delta [rad], then the body rate [rad/s]), about the state the loop flown by the model has
#: there: a settled attitude loop holds the body within a fraction of a degree of its command (0.01 rad = 0.57 deg)
#: at rates below 1e-3 rad/s (K Delta for K = 0.1 1/s). Not wider: the data see a common rotation of the body and of
#: Delta only through the loop's second-order terms (quadratic in Delta), so with 0.1 rad / 0.01 rad/s the cost
#: along it was not convex and Gauss-Newton wandered (the second_order_leo fits: 11-17 iterations, 50 without
#: converging on white noise; with these 2-5, the same estimates within 0.1 sigma, RMS z 0.9-1.3 over 12 draws).
_EXTRA_STATE_SIGMA = np.array([0.01, 0.01, 0.01, 1e-3, 1e-3, 1e-3])
#: With the Huber loss, a sample beyond this many Huber thresholds is treated as not recorded.
OUTLIER_FACTOR = 2.0


@dataclass
class Fit:
    """One Gauss-Newton solution (internal): estimate, covariance and what the report needs."""

    prob: Problem
    keys: tuple[str, ...]
    theta: np.ndarray  # the five combinations
    theta_all: np.ndarray  # with the scale-factor nuisance in front
    cov_unscaled: np.ndarray  # (5, 5) before the residual variance factor
    scale2: float
    fit: LinearSolve
    starts: list[np.ndarray]
    history: list[dict[str, Any]]
    outliers: list[float]
    converged: bool
    n_front: int
    n_nuis: int
    bound: np.ndarray

    @property
    def cov(self) -> np.ndarray:
        return self.cov_unscaled * self.scale2


@dataclass
class _Point:
    """A linearisation point that was accepted, its cost and the full Gauss-Newton step taken from it."""

    theta_all: np.ndarray
    starts: list[np.ndarray]
    cost: float
    d_theta: np.ndarray
    d_starts: list[np.ndarray]


def _prior_rows(prob: Problem, theta_all: np.ndarray, starts: list[np.ndarray], guesses: list[np.ndarray],
                n_sf: int, n_front: int, n_t0: int, n_cols: int) -> tuple[np.ndarray, np.ndarray] | None:
    """The whitened pseudo-measurements of the priors at the point ``(theta_all, starts)`` (or None)."""
    rows_A, rows_b = [], []
    if n_sf:
        # Gaussian priors on the nuisance parameters (gyro scale factors from the instrument spec, the misalignments,
        # the loop's gain and time constant from the stabilisation spec), as whitened pseudo-measurements
        sig_p = np.asarray(prob.prior_sigma, dtype=float)
        A_p = np.zeros((n_sf, n_cols))
        A_p[np.arange(n_sf), n_front + np.arange(n_sf)] = 1.0 / sig_p
        rows_A.append(A_p)
        rows_b.append(-theta_all[:n_sf] / sig_p)
    if n_t0 > 3:
        # finite stabilisation: a common rotation of the body and of the gyrocompass's own error Delta leaves
        # eps, mu nearly unchanged (only the slow orbital dynamics see it), so the initial state has a nearly
        # unobservable direction that a free Gauss-Newton step takes by radians. A prior on the loop's states
        # beyond the attitude (_EXTRA_STATE_SIGMA, about the initial guess) bounds it and costs the data's
        # information nothing measurable.
        sig_x = _EXTRA_STATE_SIGMA[: n_t0 - 3]
        for i, (x, g) in enumerate(zip(starts, guesses)):
            A_x = np.zeros((n_t0 - 3, n_cols))
            A_x[np.arange(n_t0 - 3), n_t0 * i + 3 + np.arange(n_t0 - 3)] = 1.0 / sig_x
            rows_A.append(A_x)
            rows_b.append(-(x[4:] - g[4:]) / sig_x)
    return (np.vstack(rows_A), np.concatenate(rows_b)) if rows_A else None


@dataclass(frozen=True)
class TrajectoryAnswer:
    """The answer to a :class:`TrajectoryRequest` made elsewhere (several fits together,
    :func:`calibopt.estimation.lockstep.run_lockstep`): the states ``x`` ``(N+1, nx)`` and noise-free signals ``h0``
    ``(N, 2)`` of the trajectory, and, where the request wanted them, the folded rows along it."""

    x: np.ndarray
    h0: np.ndarray
    rows: ReducedRows | None = None

    @property
    def reference(self) -> tuple[np.ndarray, np.ndarray]:
        """``(x, h0)``, as :meth:`Problem.rows` takes a trajectory made already."""
        return self.x, self.h0


@dataclass(frozen=True)
class TrajectoryRequest:
    """What a Gauss-Newton pass asks for before it linearises: the reference trajectory of ``prob`` at
    ``(theta_all, starts)`` (:meth:`Problem.trajectory`). Answered with a :class:`TrajectoryAnswer`, or None: the
    pass makes the trajectory itself, in the same pass as its Jacobians. :func:`gauss_newton_steps` yields these so
    that several fits on one grid can have their trajectories made together
    (:func:`calibopt.estimation.lockstep.run_lockstep`)."""

    prob: Problem
    theta_all: np.ndarray
    starts: tuple[np.ndarray, ...]
    #: the pass will make its least-squares rows folded (:class:`ReducedRows`) there: the answer may carry them
    #: too (several fits' filters run together, :func:`calibopt.estimation.lockstep.run_lockstep`)
    rows: bool = False
    keep_rows: bool = True


def run_steps(steps: Generator[TrajectoryRequest, TrajectoryAnswer | None, Any]) -> Any:
    """Run a fit's generator (:func:`gauss_newton_steps`, :func:`calibopt.estimation.lsq.fit_lsq_steps`) alone:
    every trajectory it asks for is made by its own pass. Returns what the generator returns."""
    try:
        next(steps)
        while True:
            steps.send(None)
    except StopIteration as stop:
        return stop.value


def gauss_newton(prob: Problem, spec: EstimationSpec, warm: Fit | None = None) -> Fit:
    """Gauss-Newton from zero errors, or from the solution ``warm`` of the same telemetry.

    ``prob`` is not changed: samples the Huber loss rejects are dropped from a copy, which the
    returned :class:`Fit` holds.
    """
    return run_steps(gauss_newton_steps(prob, spec, warm))


def gauss_newton_steps(prob: Problem, spec: EstimationSpec, warm: Fit | None = None
                       ) -> Generator[TrajectoryRequest, TrajectoryAnswer | None, Fit]:
    """:func:`gauss_newton` as a generator: before each linearisation it yields a :class:`TrajectoryRequest` and
    takes the trajectory it is sent (None: it makes its own). The same iterations and the same result whichever
    answers (to the rounding of the trajectory)."""
    prob = replace(prob)
    opts = spec.options
    n_sf = len(prob.keys) - len(COMBO_KEYS)
    keys = COMBO_KEYS
    nat = natural_scale(keys, spec.loop.w0_rad_s)
    theta_all = np.zeros(len(prob.keys))
    x0 = initial_guess(prob)
    n_t0 = x0_tangent(x0).shape[1]
    if warm is not None:
        # the other fit's loop state at this problem's nodes (same sample period, shifted grid); its parameters
        # by name (a problem with more nuisance parameters starts them from zero)
        known = dict(zip(warm.prob.keys, warm.theta_all))
        theta_all = np.array([known.get(k, 0.0) for k in prob.keys])
        xw, _ = warm.prob.trajectory(warm.theta_all, warm.starts)
        off = int(round((prob.grid.t_s[0] - warm.prob.grid.t_s[0]) / prob.grid.sample_period_s))
        x0 = xw[off].copy()
        starts = [x0] + [xw[off + j].copy() for j in prob.reset_nodes]
    elif prob.reset_nodes:
        # start every stop where the loop, flown through the slews, would be
        carried = replace(prob, reset_nodes=())
        ref = yield TrajectoryRequest(carried, theta_all.copy(), (x0,))
        x_cont = ref.x if ref is not None else carried.trajectory(theta_all, [x0])[0]
        starts = [x0] + [x_cont[j].copy() for j in prob.reset_nodes]
    else:
        starts = [x0]
    n_t = n_t0 * len(starts)
    n_front = n_t + len(prob.periodic_keys)
    n_nuis = n_front + n_sf
    bound = np.array([opts.bounds.get(k) if opts.bounds.get(k) is not None else np.inf for k in keys])
    history: list[dict[str, Any]] = []
    outliers: list[float] = []
    converged = False
    fit = None
    guesses = [x.copy() for x in starts]
    rows = None
    # the L2 loss needs only the rows' R factor (folded as they are made) and the residuals, from the rows kept in
    # float32 when they fit ROWS_BUDGET_BYTES, else made again once at the end; the Huber loss needs every row
    l2 = opts.loss is not Loss.HUBER
    reduce = l2
    keep_rows = prob.grid.n_recorded * 2 * (n_nuis + len(keys)) * 4 <= ROWS_BUDGET_BYTES
    last: _Point | None = None  # the last accepted linearisation point and the step taken from it
    halvings = 0
    stalled = False
    for it in range(1, opts.max_iterations + 1):
        rows = None  # the previous linearisation's rows go before the next are made (memory)
        ref = yield TrajectoryRequest(prob, theta_all.copy(), tuple(x.copy() for x in starts), rows=reduce,
                                      keep_rows=keep_rows)
        if ref is not None and ref.rows is not None:  # the rows made with other fits' (one filter pass for all)
            rows = ref.rows
        else:
            rows = prob.rows(theta_all, starts, reduce=reduce, keep_rows=keep_rows,
                             reference=None if ref is None else ref.reference)
        n_cols = rows.n_theta if isinstance(rows, ReducedRows) else rows[1].shape[2]
        prior = _prior_rows(prob, theta_all, starts, guesses, n_sf, n_front, n_t0, n_cols)
        b_tel = rows.w_e0 if isinstance(rows, ReducedRows) else rows[0]
        cost = float(np.sum(b_tel**2)) + (float(prior[1] @ prior[1]) if prior is not None else 0.0)
        # the cost's rounding: residuals of STEP_FLOOR_RAD on every row (noise-free telemetry with no error left)
        cost_floor = b_tel.size * (STEP_FLOOR_RAD / prob.noise.ehs_white_rad) ** 2
        if l2 and last is not None and cost > last.cost * (1.0 + COST_RTOL) + cost_floor and not stalled:
            # the full Gauss-Newton step went uphill (the loop is nonlinear over the step): halve it from the last
            # point (a backtracking line search on the same rows); the cost must fall, the guard is the halvings
            halvings += 1
            history.append({"iteration": it, "rejected_step": True, "chi2": cost, "step_fraction": 0.5**halvings})
            if halvings > MAX_HALVINGS:
                # no fraction of the step lowers the cost: the last point is the minimum along it
                stalled = True
                theta_all, starts = last.theta_all.copy(), [x.copy() for x in last.starts]
            else:
                f = 0.5**halvings
                theta_all = last.theta_all + f * last.d_theta
                starts = [retract(x, f * d) for x, d in zip(last.starts, last.d_starts)]
            continue
        halvings = 0
        lin_point = (theta_all.copy(), [x.copy() for x in starts])
        theta = theta_all[n_sf:]
        fit = solve_step(rows if isinstance(rows, ReducedRows) else rows[:2], n_nuis, nat, -bound - theta,
                         bound - theta, opts.loss, opts.huber_threshold_sigma, prior)
        step = fit.theta[n_nuis:]
        scale2 = 1.0 if prob.weights_known else fit.rss / max(fit.n_rows - fit.theta.size, 1)
        sig_all = np.sqrt(np.maximum(np.diag(fit.cov)[n_front:], 0.0) * scale2)
        d_theta = fit.theta[n_front:].copy()
        d_starts = [fit.theta[n_t0 * i:n_t0 * (i + 1)].copy() for i in range(len(starts))]
        # the decrease of the cost the linearised step promises, in units of the noise variance
        after = fit.rss + (float(np.sum((prior[0] @ fit.theta - prior[1]) ** 2)) if prior is not None else 0.0)
        promised = max(cost - after, 0.0) / max(scale2, 1e-300)
        last = _Point(theta_all.copy(), [x.copy() for x in starts], cost, d_theta, d_starts)
        theta_all = theta_all + d_theta
        theta = theta_all[n_sf:]
        starts = [retract(x, d) for x, d in zip(starts, d_starts)]
        rel_all = np.abs(d_theta) / np.maximum(sig_all, 1e-300)
        rel_step = rel_all[n_sf:]
        history.append({"iteration": it, "max_step_over_sigma": float(np.max(rel_all)),
                        "step": dict(zip(keys, map(float, step))), "chi2": cost,
                        "chi2_decrease_promised": promised,
                        "solver_status": fit.solver_status, "solve_time_s": fit.solve_time_s})
        # a step below 1e-10 of the estimate, or below 1e-12 rad angle-equivalent (2e-7 arcsec: rounding, as on
        # noise-free telemetry with no errors left, where the residual-scaled sigmas are rounding too)
        tiny = np.abs(step) <= 1e-10 * np.abs(theta) + STEP_FLOOR_RAD * nat
        small = np.all((rel_step <= STEP_TOL_SIGMA) | tiny) and np.all(rel_all[:n_sf] <= STEP_TOL_SIGMA)
        new_outliers = 0
        if opts.loss is Loss.HUBER:
            # A sample far outside the noise is a telemetry glitch, not what the loop used: from now
            # on it is a missing loop sample (its input unknown), not a recorded one.
            bad = np.any(np.abs(fit.residuals / math.sqrt(scale2)) > OUTLIER_FACTOR * opts.huber_threshold_sigma,
                         axis=1)
            if bad.any():
                nodes = np.flatnonzero(prob.grid.rec)[bad]
                rec = prob.grid.rec.copy()
                rec[nodes] = False
                prob.grid = replace(prob.grid, rec=rec)
                outliers.extend(float(t) for t in prob.grid.t_s[nodes])
                new_outliers = int(bad.sum())
                last = None  # another set of samples: another cost
        settled_cost = promised <= COST_TOL_CHI2 or cost - after <= cost_floor
        if new_outliers == 0 and small and (not l2 or settled_cost or bool(np.all(tiny))):
            converged = True
            break
        if stalled:
            # at the minimum along the Gauss-Newton direction: converged when what is left of the step is below
            # SETTLED_STEP_OVER_SIGMA of every sigma (rounding of the cost), else not
            converged = bool(new_outliers == 0 and np.max(rel_all) <= SETTLED_STEP_OVER_SIGMA)
            theta_all, starts = last.theta_all, last.starts  # the step the cost does not confirm is not taken
            break
    assert fit is not None
    if last is not None and history[-1].get("rejected_step") and not stalled:
        # out of iterations in a line search: the last solved point and its full step, as reported
        theta_all = last.theta_all + last.d_theta
        starts = [retract(x, d) for x, d in zip(last.starts, last.d_starts)]
    rows = None
    if fit.residuals is None:
        fit = replace(fit, residuals=prob.residuals(*lin_point, fit.theta))
    rel_sv, null = unobservable(fit.r22_nat, keys)
    if null.size:
        names = sorted({keys[i] for v in null.T for i in np.flatnonzero(np.abs(v) > 0.2 * np.max(np.abs(v)))})
        raise IdentifiabilityError(
            "the telemetry cannot estimate " + ", ".join(names) + " (unobservable direction(s): "
            + "; ".join(name_directions(null, keys)) + "); fly stops at more yaw angles, e.g. 0, 90, 180, 270 deg",
            names)
    scale2 = 1.0 if prob.weights_known else fit.rss / max(fit.n_rows - fit.theta.size, 1)
    return Fit(prob, keys, theta_all[n_sf:], theta_all, fit.cov[n_nuis:, n_nuis:], scale2, fit, starts, history,
                outliers, converged, n_front, n_nuis, bound)

