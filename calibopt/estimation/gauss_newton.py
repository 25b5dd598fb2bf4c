"""Gauss-Newton on the nonlinear loop; each step a linear least-squares problem (:mod:`.linear_solve`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from calibopt.errors import IdentifiabilityError
from calibopt.estimation.linear_solve import LinearSolve, ReducedRows, solve_step
from calibopt.estimation.nullspace import name_directions, unobservable
from calibopt.estimation.problem import Problem, initial_guess, natural_scale, retract, x0_tangent
from calibopt.model.names import COMBO_KEYS
from calibopt.sections import EstimationSpec

#: Gauss-Newton steps below this (angle-equivalent, rad) are converged whatever the sigmas.
STEP_FLOOR_RAD = 1e-12
#: A fit whose last three steps are below this many sigmas has settled (when the 1e-3 test is not met).
SETTLED_STEP_OVER_SIGMA = 0.1
#: 1 sigma of the prior on the loop states beyond the attitude at every start (finite stabilisation: the
#: gyrocompass error Delta [rad], then the body rate [rad/s]).
_EXTRA_STATE_SIGMA = np.array([0.1, 0.1, 0.1, 0.01, 0.01, 0.01])
#: The L2 fit keeps its whitened rows (float32) for the residuals up to this size; beyond it (long records with many
#: stops: the stops-only problem has 3 or 9 unknowns per stop) they are made again once for the final residuals,
#: so the memory of a fit does not grow with the number of stops (issue 14).
ROWS_BUDGET_BYTES = 256e6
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


def gauss_newton(prob: Problem, spec: EstimationSpec, warm: Fit | None = None) -> Fit:
    """Gauss-Newton from zero errors, or from the solution ``warm`` of the same telemetry.

    ``prob`` is not changed: samples the Huber loss rejects are dropped from a copy, which the
    returned :class:`Fit` holds.
    """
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
        x_cont, _ = replace(prob, reset_nodes=()).trajectory(theta_all, [x0])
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
    reduce = opts.loss != "huber"
    keep_rows = prob.grid.n_recorded * 2 * (n_nuis + len(keys)) * 4 <= ROWS_BUDGET_BYTES
    for it in range(1, opts.max_iterations + 1):
        rows = None  # the previous linearisation's rows go before the next are made (memory)
        lin_point = (theta_all.copy(), [x.copy() for x in starts])
        rows = prob.rows(theta_all, starts, reduce=reduce, keep_rows=keep_rows)
        n_cols = rows.n_theta if isinstance(rows, ReducedRows) else rows[1].shape[2]
        rows_A, rows_b = [], []
        if n_sf:
            # Gaussian priors on the nuisance parameters (gyro scale factors from the instrument spec, the loop's
            # gain and time constant from the stabilisation spec), as whitened pseudo-measurements
            sig_p = np.asarray(prob.prior_sigma, dtype=float)
            A_p = np.zeros((n_sf, n_cols))
            A_p[np.arange(n_sf), n_front + np.arange(n_sf)] = 1.0 / sig_p
            rows_A.append(A_p)
            rows_b.append(-theta_all[:n_sf] / sig_p)
        if n_t0 > 3:
            # finite stabilisation: a common rotation of the body and of the gyrocompass's own error Delta leaves
            # eps, mu nearly unchanged (only the slow orbital dynamics see it), so the initial state has a nearly
            # unobservable direction that a free Gauss-Newton step takes by radians (issue 11). A weak prior
            # on the loop's states beyond the attitude (Delta 0.1 rad, body rate 0.01 rad/s, 1 sigma, about the
            # initial guess) bounds it and costs the data's information nothing measurable.
            sig_x = _EXTRA_STATE_SIGMA[: n_t0 - 3]
            for i, (x, g) in enumerate(zip(starts, guesses)):
                A_x = np.zeros((n_t0 - 3, n_cols))
                A_x[np.arange(n_t0 - 3), n_t0 * i + 3 + np.arange(n_t0 - 3)] = 1.0 / sig_x
                rows_A.append(A_x)
                rows_b.append(-(x[4:] - g[4:]) / sig_x)
        prior = (np.vstack(rows_A), np.concatenate(rows_b)) if rows_A else None
        theta = theta_all[n_sf:]
        fit = solve_step(rows if isinstance(rows, ReducedRows) else rows[:2], n_nuis, nat, -bound - theta,
                         bound - theta, opts.loss, opts.huber_threshold_sigma, prior)
        step = fit.theta[n_nuis:]
        scale2 = 1.0 if prob.weights_known else fit.rss / max(fit.n_rows - fit.theta.size, 1)
        sig = np.sqrt(np.diag(fit.cov)[n_nuis:] * scale2)
        theta_all = theta_all + fit.theta[n_front:]
        theta = theta_all[n_sf:]
        starts = [retract(x, fit.theta[n_t0 * i:n_t0 * (i + 1)]) for i, x in enumerate(starts)]
        rel_step = np.abs(step) / np.maximum(sig, 1e-300)
        history.append({"iteration": it, "max_step_over_sigma": float(np.max(rel_step)),
                        "step": dict(zip(keys, map(float, step))), "chi2": fit.rss,
                        "solver_status": fit.solver_status, "solve_time_s": fit.solve_time_s})
        # a step below 1e-10 of the estimate, or below 1e-12 rad angle-equivalent (2e-7 arcsec: rounding, as on
        # noise-free telemetry with no errors left, where the residual-scaled sigmas are rounding too)
        tiny = np.abs(step) <= 1e-10 * np.abs(theta) + STEP_FLOOR_RAD * nat
        if n_sf:
            tiny &= np.all(np.abs(fit.theta[n_front:n_nuis]) <= 1e-3 * np.sqrt(np.diag(fit.cov)[n_front:n_nuis]))
        new_outliers = 0
        if opts.loss == "huber":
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
        if new_outliers == 0 and np.all((rel_step <= 1e-3) | tiny):
            converged = True
            break
    assert fit is not None
    rows = None
    if fit.residuals is None:
        fit = replace(fit, residuals=prob.residuals(*lin_point, fit.theta))
    if not converged and len(history) >= 4 and all(h["max_step_over_sigma"] <= SETTLED_STEP_OVER_SIGMA
                                                   for h in history[-3:]):
        # the last three steps move the estimate by under 10 % of its sigma and no longer shrink (a nearly flat
        # direction of the loop's initial state, finite stabilisation, the stops-only problem): settled
        converged = True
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

