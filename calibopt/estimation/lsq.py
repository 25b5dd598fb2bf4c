"""Least-squares estimation of the five calibration combinations from every telemetry sample.

Unknowns: the five combinations that eq. (14) estimates (``ehs_roll = phi_gamma - dx``,
``ehs_pitch = phi_theta - dz``, ``Dx, Dy, Dz``; eqs. 10, 11, 15) plus nuisance: the
initial loop state and, when the study has one, the coefficients of the EHS error
periodic in the argument of latitude. The model is the simulator's nonlinear closed
loop along the telemetry's own yaw program (any stops, any dwell, slews and
transients included), driven by the recorded correction signals
(:mod:`calibopt.estimation.model`), weighted by the noise statistics through the
Kalman-filter innovations (:mod:`calibopt.estimation.kalman`).

Each Gauss-Newton iteration linearises about the current estimate and solves one
small least-squares problem with cvxpy + Clarabel: the whitened rows are first
reduced by a QR factorisation to an n x n triangle (n = number of unknowns), the
unknowns are scaled to order 1, optional bounds from instrument specs are imposed;
with ``loss: huber`` the full set of whitened innovations enters a Huber loss
instead. The reported covariance is the inverse Fisher information at the solution.

Representative of the unobservable directions: in the nonlinear model the five
combinations are carried by the EHS biases and the drifts, with EHS mounting and
gyro-axis misalignment zero (eq. 15: the misalignment itself cannot be estimated).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any

import cvxpy as cp
import numpy as np

from calibopt.config import Study
from calibopt.errors import CalibOptError, IdentifiabilityError, TelemetryError
from calibopt.estimation import kalman
from calibopt.estimation.grid import Grid, build_grid, sample_period_from
from calibopt.estimation.model import jacobians_along, reference_trajectory, sample_functions
from calibopt.model.gyrocompass import ERROR_NAMES, PARAM_INDEX, build_model
from calibopt.sim.simulator import dcm_ypr, initial_state
from calibopt.telemetry import Telemetry
from calibopt.units import ARCSEC

#: The five combinations (keys of ``corrections``), as in the foundation issue.
COMBO_KEYS = ("ehs_roll_rad", "ehs_pitch_rad", "gyro_drift_x_rad_s", "gyro_drift_y_rad_s", "gyro_drift_z_rad_s")
#: The full parameter set of the identifiability analysis (rho enters only through phi, eq. 10).
FULL_KEYS = ("phi_gamma_rad", "phi_theta_rad", "gyro_misalignment_x_rad", "gyro_misalignment_y_rad",
             "gyro_misalignment_z_rad", "gyro_drift_x_rad_s", "gyro_drift_y_rad_s", "gyro_drift_z_rad_s")
_MODEL_COLUMN = {
    "ehs_roll_rad": "ehs_bias_roll_rad", "ehs_pitch_rad": "ehs_bias_pitch_rad",
    "phi_gamma_rad": "ehs_bias_roll_rad", "phi_theta_rad": "ehs_bias_pitch_rad",
}
#: Gyro scale-factor errors (eq. 11 with S; dimensionless), optional nuisance of the estimator.
SCALE_FACTOR_KEYS = ("gyro_scale_factor_x", "gyro_scale_factor_y", "gyro_scale_factor_z")
#: Minimum samples per stop for least squares.
MIN_STOP_SAMPLES = 3
#: A direction is unobservable when its singular value, relative to the largest, is below this
#: (information in angle-equivalent units: angles in rad, rates divided by w0).
UNOBSERVABLE_RTOL = 1e-6
#: With the Huber loss, a sample beyond this many Huber thresholds is treated as not recorded.
OUTLIER_FACTOR = 2.0
#: Weight unit when the study gives no noise model (the variance is then estimated from residuals).
UNIT_SIGMA_RAD = ARCSEC


def param_map(keys: tuple[str, ...]) -> np.ndarray:
    """``(14, len(keys))``: instrument-error increments of the model per estimated parameter."""
    T = np.zeros((len(ERROR_NAMES), len(keys)))
    for j, key in enumerate(keys):
        T[ERROR_NAMES.index(_MODEL_COLUMN.get(key, key)), j] = 1.0
    return T


def full_to_combos() -> np.ndarray:
    """``(5, 8)``: the combinations as linear functions of the full set (eqs. 10, 14, 15)."""
    A = np.zeros((5, 8))
    A[0, 0], A[0, 2] = 1.0, -1.0
    A[1, 1], A[1, 4] = 1.0, -1.0
    A[2, 5] = A[3, 6] = A[4, 7] = 1.0
    return A


def natural_scale(keys: tuple[str, ...], w0_rad_s: float) -> np.ndarray:
    """Angle-equivalent unit of each parameter: 1 rad for angles, ``w0`` rad/s for rates.

    A drift ``D`` moves the steady attitude by about ``D / w0`` (eq. 12), so this makes
    all unknowns comparable (order 1 together) for SVDs and condition numbers.
    """
    return np.array([w0_rad_s if k.endswith("_rad_s") else 1.0 for k in keys])


@dataclass
class LinearSolve:
    """One Gauss-Newton step: the solution, covariance and the reduced problem."""

    theta: np.ndarray
    cov: np.ndarray
    r22_nat: np.ndarray  # Cholesky factor of the parameters' marginal information, natural units
    rss: float
    n_rows: int
    solver_status: str
    solve_time_s: float
    residuals: np.ndarray  # whitened innovations at the solution, (n_rec, 2)


def _solve(w_e0: np.ndarray, w_E: np.ndarray, n_nuis: int, nat: np.ndarray,
           lo: np.ndarray | None, hi: np.ndarray | None, loss: str, huber_m: float,
           prior_rows: tuple[np.ndarray, np.ndarray] | None = None) -> LinearSolve:
    """Minimise the whitened innovations over ``theta`` (nuisance first, then parameters).

    ``prior_rows = (A_p, b_p)`` are extra whitened rows (Gaussian priors on nuisance).
    """
    t0 = time.perf_counter()
    A = w_E.reshape(-1, w_E.shape[-1])
    b = w_e0.reshape(-1)
    n_tel = b.size
    if prior_rows is not None and prior_rows[0].size:
        A = np.vstack([A, prior_rows[0]])
        b = np.concatenate([b, prior_rows[1]])
    n_th = A.shape[1]
    col = np.linalg.norm(A, axis=0)
    col[col == 0] = 1.0
    As = A / col
    Q, R = np.linalg.qr(As)
    z = Q.T @ b
    # Unconstrained solution, to scale the unknowns to order 1 (NUMERICS.md: Clarabel misreports
    # badly scaled problems as optimal).
    with np.errstate(all="ignore"):
        x_ls = np.linalg.lstsq(R, z, rcond=None)[0]
        rinv = np.linalg.pinv(R)
    sd = np.linalg.norm(rinv, axis=1)
    s = np.maximum(np.abs(x_ls), sd)
    s[~np.isfinite(s) | (s == 0)] = 1.0
    v = cp.Variable(n_th)
    x = cp.multiply(s, v)
    cons = []
    par = slice(n_nuis, n_th)
    if lo is not None:
        keep = np.isfinite(lo)
        if keep.any():
            cons.append(cp.multiply(1.0 / col[par][keep], x[par][keep]) >= lo[keep])
    if hi is not None:
        keep = np.isfinite(hi)
        if keep.any():
            cons.append(cp.multiply(1.0 / col[par][keep], x[par][keep]) <= hi[keep])
    if loss == "huber":
        obj = cp.sum(cp.huber(As @ x - b, huber_m))
    else:
        obj = cp.sum_squares(R @ x - z)
    prob = cp.Problem(cp.Minimize(obj), cons)
    try:
        prob.solve(solver=cp.CLARABEL)
    except cp.SolverError as exc:
        raise CalibOptError(f"least-squares solver failed: {exc}") from None
    if prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or v.value is None:
        raise CalibOptError(f"least-squares solver ended with status {prob.status} (check the bounds in "
                            "estimation.bounds and the telemetry)")
    xs = s * v.value
    if loss != "huber" and not cons:
        # Clarabel on the scaled reduced problem must agree with the direct solution.
        if not np.allclose(xs, x_ls, rtol=1e-5, atol=1e-7 * np.max(np.abs(x_ls) + sd)):
            xs = x_ls  # pragma: no cover - defensive, reported through solver_status
            status = f"{prob.status}; replaced by the direct solution (Clarabel disagreed)"
        else:
            status = prob.status
    else:
        status = prob.status
    theta = xs / col
    cov = (rinv @ rinv.T) / np.outer(col, col)
    r22 = R[n_nuis:, n_nuis:] * col[par] * nat  # information of the parameters, nuisance marginalised
    res = (b - A @ theta)[:n_tel].reshape(-1, 2)
    return LinearSolve(theta, cov, r22, float(res.ravel() @ res.ravel()), n_tel, status,
                       time.perf_counter() - t0, res)


def _x0_tangent(x0: np.ndarray) -> np.ndarray:
    """Initial-state nuisance directions: small body rotations of the quaternion, then other states."""
    q = x0[:4]
    w, v = q[0], q[1:4]
    # d/d(delta) of (1, delta/2) (x) q at delta = 0 (Hamilton product, left)
    jq = 0.5 * np.vstack([-v[None, :], w * np.eye(3) - _skew(v)])
    n_rest = x0.size - 4
    J = np.zeros((x0.size, 3 + n_rest))
    J[:4, :3] = jq
    J[4:, 3:] = np.eye(n_rest)
    return J


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def _retract(x0: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Apply a nuisance step: ``q <- normalise((1, d/2) (x) q)``, other states additively."""
    x = x0.copy()
    q = x0[:4]
    dq = np.concatenate([[1.0], 0.5 * d[:3]])
    w1, v1, w2, v2 = dq[0], dq[1:], q[0], q[1:]
    qn = np.concatenate([[w1 * w2 - v1 @ v2], w1 * v2 + w2 * v1 + np.cross(v1, v2)])
    x[:4] = qn / np.linalg.norm(qn)
    x[4:] += d[3:]
    return x


def _periodic_regressors(grid: Grid, study: Study) -> tuple[np.ndarray | None, list[str]]:
    per = study.noise.periodic
    if per is None:
        return None, []
    u = per.harmonic * study.w0_rad_s * grid.t_s
    reg = np.zeros((grid.t_s.size, 2, 4))
    reg[:, 0, 0], reg[:, 0, 1] = np.cos(u), np.sin(u)
    reg[:, 1, 2], reg[:, 1, 3] = np.cos(u), np.sin(u)
    return reg, ["roll_cos_rad", "roll_sin_rad", "pitch_cos_rad", "pitch_sin_rad"]


@dataclass
class Problem:
    """An estimation problem: grid, noise, model functions and the parameter set."""

    study: Study
    grid: Grid
    keys: tuple[str, ...]
    noise: kalman.FilterNoise
    weights_known: bool
    base_params: np.ndarray
    periodic: np.ndarray | None
    periodic_keys: list[str] = field(default_factory=list)
    #: Nodes where the loop state is free again (first node of every stop after the first, slews
    #: not modelled; see :func:`reset_problem`); empty when the slews are modelled.
    reset_nodes: tuple[int, ...] = ()

    @property
    def fns(self):
        return sample_functions(self.study.stabilisation, self.grid.n_sub)

    def params_with(self, theta_par: np.ndarray) -> np.ndarray:
        p = self.base_params.copy()
        p[: len(ERROR_NAMES)] += param_map(self.keys) @ theta_par
        return p

    def trajectory(self, theta_par: np.ndarray, starts: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """Reference states ``(N+1, nx)`` and signals ``(N, 2)``, restarted at every reset node."""
        g = self.grid
        p = self.params_with(theta_par)
        bounds = (0, *self.reset_nodes, g.t_s.size)
        xs, hs = [], []
        for s, (a, b) in enumerate(zip(bounds[:-1], bounds[1:])):
            x, h0 = reference_trajectory(self.fns, starts[s], p, g.U[a:b], g.y[a:b], g.rec[a:b], g.h_s)
            xs.append(x[:-1] if b < g.t_s.size else x)
            hs.append(h0)
        return np.concatenate(xs), np.concatenate(hs)

    def rows(self, theta_par: np.ndarray, starts: np.ndarray | list[np.ndarray]):
        """Reference trajectory at ``(theta_par, starts)`` and the whitened innovation rows about it.

        ``starts``: the loop state at the first node and at every reset node (a single state
        array when there are no resets)."""
        g = self.grid
        starts = [starts] if isinstance(starts, np.ndarray) and starts.ndim == 1 else list(starts)
        p = self.params_with(theta_par)
        x, h0 = self.trajectory(theta_par, starts)
        jac = jacobians_along(self.fns, x, p, g.U, g.y, g.rec, g.h_s)
        e0 = (g.y - h0)[g.rec]
        resets = tuple((j, _x0_tangent(x0)) for j, x0 in zip(self.reset_nodes, starts[1:]))
        return kalman.innovation_rows(jac, g.rec, e0, param_map(self.keys), _x0_tangent(starts[0]), self.periodic,
                                      self.noise, resets=resets)


def check_stops(tel: Telemetry) -> None:
    """The telemetry must contain stops of at least :data:`MIN_STOP_SAMPLES` samples."""
    segs = tel.stop_segments()
    if not segs:
        raise TelemetryError("no yaw stop found in psi_p (a stop is >= 2 consecutive samples at the same yaw); "
                             "the telemetry must contain the stops of the calibration maneuver")
    for first, last in segs:
        if last - first < MIN_STOP_SAMPLES:
            raise TelemetryError(
                f"stop at yaw {np.rad2deg(tel.psi_p_rad[first]):.2f} deg (t = {tel.t_s[first]:g} s) has "
                f"{last - first} samples; least squares needs at least {MIN_STOP_SAMPLES} per stop "
                "(record the whole stop)")


def make_problem(tel: Telemetry, study: Study, keys: tuple[str, ...] = COMBO_KEYS) -> Problem:
    """Check the telemetry for least squares and set up the grid and noise statistics."""
    check_stops(tel)
    ts = study.noise.ehs_sample_period_s if study.noise.ehs_sample_period_s is not None else sample_period_from(tel)
    grid = build_grid(tel, ts, study.dt_s)
    weights_known = study.noise_given
    if weights_known:
        noise = kalman.FilterNoise.from_model(study.noise, ts, grid.h_s, white_floor_rad=1e-9)
    else:
        noise = kalman.FilterNoise(UNIT_SIGMA_RAD, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0)
    base = np.array(study.params())
    base[: len(ERROR_NAMES)] = 0.0  # the unknowns start from zero; the study's errors are not known here
    for k in ("corr_ehs_roll_rad", "corr_ehs_pitch_rad", "corr_gyro_drift_x_rad_s", "corr_gyro_drift_y_rad_s",
              "corr_gyro_drift_z_rad_s"):
        base[PARAM_INDEX[k]] = 0.0
    periodic, pkeys = _periodic_regressors(grid, study)
    return Problem(study, grid, keys, noise, weights_known, base, periodic, pkeys)


def initial_guess(problem: Problem) -> np.ndarray:
    """Loop state at the first sample: attitude error from the first recorded signals."""
    g = problem.grid
    model = build_model(problem.study.stabilisation)
    eps, mu = g.y[int(np.flatnonzero(g.rec)[0])]
    return initial_state(model, float(g.psi_rad[0]), (float(eps), 0.0, float(mu)))


def canonical_basis(vectors: np.ndarray, tol: float = 1e-6) -> np.ndarray:
    """The same subspace in reduced row-echelon form (pivots on the earliest keys): a readable basis."""
    if vectors.size == 0:
        return vectors
    m = vectors.T.copy()
    row = 0
    for col in range(m.shape[1]):
        if row == m.shape[0]:
            break
        piv = row + int(np.argmax(np.abs(m[row:, col])))
        if abs(m[piv, col]) < tol * np.max(np.abs(m)):
            continue
        m[[row, piv]] = m[[piv, row]]
        m[row] /= m[row, col]
        for r in range(m.shape[0]):
            if r != row:
                m[r] -= m[r, col] * m[row]
        row += 1
    m[np.abs(m) < tol] = 0.0
    return m.T


def name_directions(vectors: np.ndarray, keys: tuple[str, ...], threshold: float = 0.2) -> list[str]:
    """Readable names of (null-space) direction vectors: ``a*k1 + b*k2`` with the large components."""
    out = []
    for v in canonical_basis(vectors).T:
        v = v / v[np.argmax(np.abs(v))]
        terms = [f"{v[i]:+.3g}*{keys[i]}" for i in np.flatnonzero(np.abs(v) > threshold)]
        out.append(" ".join(terms).lstrip("+"))
    return out


def unobservable(r22_nat: np.ndarray, keys: tuple[str, ...], rtol: float = UNOBSERVABLE_RTOL):
    """Singular values (relative) and the directions below ``rtol`` of a parameter information factor."""
    n = r22_nat.shape[1]
    sv, vt = np.linalg.svd(r22_nat, full_matrices=True)[1:]
    sv = np.concatenate([sv, np.zeros(n - sv.size)])  # fewer rows than unknowns: the rest are zero
    rel = sv / sv[0] if sv[0] > 0 else np.zeros_like(sv)
    null = vt[rel < rtol].T
    return rel, null


def reset_problem(tel: Telemetry, study: Study, keys: tuple[str, ...] = COMBO_KEYS) -> Problem:
    """The problem with the slews not modelled: stops only, the loop state free at every stop's start.

    The telemetry is cut to the first stop's first sample and the last stop's last one;
    samples in slews are not used (missing nodes) and the loop state at the first node of
    every later stop is a new nuisance unknown (:func:`kalman.innovation_rows` ``resets``).
    What the slews do to the loop (body rotation about a tilted axis, gyro scale factors and
    misalignment times the slew rate, a program that is not what the telemetry's yaw column
    says between samples) then cannot bias the estimate; the price is the information the
    slews and the continuity of the state carry. The same problem with ``reset_nodes=()``
    carries the state through the slews by the model (their samples still unused): the
    hypothesis nested in it that :func:`likelihood_ratio` tests.
    """
    segs = tel.stop_segments()
    check_stops(tel)
    a, b = segs[0][0], segs[-1][1]
    cut = replace(tel, t_s=tel.t_s[a:b], psi_p_rad=tel.psi_p_rad[a:b], eps_rad=tel.eps_rad[a:b],
                  mu_rad=tel.mu_rad[a:b], lam_rad=tel.lam_rad[a:b])
    prob = make_problem(cut, study, keys)
    g = prob.grid
    k = np.rint((cut.t_s - cut.t_s[0]) / g.sample_period_s).astype(np.int64)
    in_stop = np.zeros(g.t_s.size, dtype=bool)
    nodes = []
    for first, last in segs:
        lo, hi = int(k[first - a]), int(k[last - 1 - a])
        in_stop[lo:hi + 1] = True
        nodes.append(lo)
    prob.grid = replace(g, rec=g.rec & in_stop)
    prob.reset_nodes = tuple(j for j in nodes[1:] if j > 0)
    return prob


@dataclass
class _Fit:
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


def _gauss_newton(prob: Problem, study: Study, warm: _Fit | None = None) -> _Fit:
    """Gauss-Newton from zero errors, or from the solution ``warm`` of the same telemetry."""
    opts = study.estimation
    n_sf = len(prob.keys) - len(COMBO_KEYS)
    keys = COMBO_KEYS
    nat = natural_scale(keys, study.w0_rad_s)
    theta_all = np.zeros(len(prob.keys))
    x0 = initial_guess(prob)
    n_t0 = _x0_tangent(x0).shape[1]
    if warm is not None:
        # the other fit's loop state at this problem's nodes (same sample period, shifted grid)
        theta_all = warm.theta_all.copy()
        xw, _ = warm.prob.trajectory(warm.theta_all, warm.starts)
        off = int(round((prob.grid.t_s[0] - warm.prob.grid.t_s[0]) / prob.grid.sample_period_s))
        x0 = xw[off].copy()
        starts = [x0] + [xw[off + j].copy() for j in prob.reset_nodes]
    elif prob.reset_nodes:
        # start every stop where the loop, flown through the slews, would be
        x_cont, _ = reference_trajectory(prob.fns, x0, prob.params_with(theta_all), prob.grid.U, prob.grid.y,
                                         prob.grid.rec, prob.grid.h_s)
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
    for it in range(1, opts.max_iterations + 1):
        w_e0, w_E, _ = prob.rows(theta_all, starts)
        prior = None
        if n_sf:
            # Gaussian prior on the gyro scale factors (instrument spec), as whitened pseudo-measurements
            sig_p = opts.scale_factor_prior
            A_p = np.zeros((n_sf, w_E.shape[2]))
            A_p[np.arange(n_sf), n_front + np.arange(n_sf)] = 1.0 / sig_p
            prior = (A_p, -theta_all[:n_sf] / sig_p)
        theta = theta_all[n_sf:]
        fit = _solve(w_e0, w_E, n_nuis, nat, -bound - theta, bound - theta, opts.loss,
                     opts.huber_threshold_sigma, prior)
        step = fit.theta[n_nuis:]
        scale2 = 1.0 if prob.weights_known else fit.rss / max(fit.n_rows - fit.theta.size, 1)
        sig = np.sqrt(np.diag(fit.cov)[n_nuis:] * scale2)
        theta_all = theta_all + fit.theta[n_front:]
        theta = theta_all[n_sf:]
        starts = [_retract(x, fit.theta[n_t0 * i:n_t0 * (i + 1)]) for i, x in enumerate(starts)]
        rel_step = np.abs(step) / np.maximum(sig, 1e-300)
        history.append({"iteration": it, "max_step_over_sigma": float(np.max(rel_step)),
                        "step": dict(zip(keys, map(float, step))), "chi2": fit.rss,
                        "solver_status": fit.solver_status, "solve_time_s": fit.solve_time_s})
        tiny = np.abs(step) <= 1e-10 * (np.abs(theta) + nat * 1e-6)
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
    rel_sv, null = unobservable(fit.r22_nat, keys)
    if null.size:
        names = sorted({keys[i] for v in null.T for i in np.flatnonzero(np.abs(v) > 0.2 * np.max(np.abs(v)))})
        raise IdentifiabilityError(
            "the telemetry cannot estimate " + ", ".join(names) + " (unobservable direction(s): "
            + "; ".join(name_directions(null, keys)) + "); fly stops at more yaw angles, e.g. 0, 90, 180, 270 deg",
            names)
    scale2 = 1.0 if prob.weights_known else fit.rss / max(fit.n_rows - fit.theta.size, 1)
    return _Fit(prob, keys, theta_all[n_sf:], theta_all, fit.cov[n_nuis:, n_nuis:], scale2, fit, starts, history,
                outliers, converged, n_front, n_nuis, bound)


#: Significance level of the test of the slew model (``estimation.slews: auto``).
SLEW_TEST_ALPHA = 1e-3
#: ... and the smallest shift between the two estimates that matters (angle-equivalent: drifts
#: divided by w0): 0.01 arcsec, or 1 % of the largest estimate. Below it the difference is rounding
#: or second-order (noise-free telemetry, where any difference is "significant"), not evidence.
SLEW_TEST_FLOOR_RAD = 0.01 * ARCSEC
SLEW_TEST_FLOOR_REL = 0.01


def hausman(efficient: _Fit, robust: _Fit) -> dict[str, float]:
    """Hausman test of the slew model: ``d = theta_reset - theta_model``, ``H = d^T (C_r - C_m)^+ d``.

    Under the hypothesis that the slews are modelled right both estimates are consistent and the
    model's is efficient, so ``Cov(d) = C_r - C_m`` and ``H ~ chi2(rank)``. Both covariances use
    the residual variance of the reset fit (consistent either way).
    """
    from scipy.stats import chi2

    s2 = robust.scale2
    d = robust.theta - efficient.theta
    nat = natural_scale(COMBO_KEYS, efficient.prob.study.w0_rad_s)
    dc = (robust.cov_unscaled - efficient.cov_unscaled) * s2 / np.outer(nat, nat)
    w, v = np.linalg.eigh(0.5 * (dc + dc.T))
    keep = w > 1e-6 * max(float(w.max()), 1e-300)
    dn = v.T @ (d / nat)
    stat = float(np.sum(dn[keep] ** 2 / w[keep]))
    dof = int(keep.sum())
    return {"statistic": stat, "dof": dof, "p_value": float(chi2.sf(stat, dof)) if dof else 1.0}


def estimate_shift(efficient: _Fit, robust: _Fit) -> dict[str, float]:
    """How far apart the two estimates are, against the floor below which a difference does not
    count (:data:`SLEW_TEST_FLOOR_RAD`, :data:`SLEW_TEST_FLOOR_REL`; angle-equivalent units)."""
    d = robust.theta - efficient.theta
    nat = natural_scale(COMBO_KEYS, efficient.prob.study.w0_rad_s)
    return {"max_shift_over_sigma": float(np.max(np.abs(d) / np.sqrt(np.diag(robust.cov)))),
            "max_shift_angle_equivalent_rad": float(np.max(np.abs(d) / nat)),
            "floor_angle_equivalent_rad": float(max(SLEW_TEST_FLOOR_RAD,
                                                    SLEW_TEST_FLOOR_REL * np.max(np.abs(robust.theta) / nat)))}


def likelihood_ratio(carried: _Fit, robust: _Fit) -> dict[str, float]:
    """Likelihood-ratio test on the stop samples: state carried through the slews vs free at each stop.

    Both fits use the same samples (the stops); the free fit has ``q = n_t x (stops - 1)`` more
    unknowns. With the noise known, ``chi2_carried - chi2_free ~ chi2(q)`` under the hypothesis
    that the slews are modelled right; with the noise level estimated from the residuals the
    F statistic ``(d chi2 / q) / (chi2_free / (n - p))`` is used. It does not need the free
    fit to be precise, as the Hausman test does; neither is more powerful in every case measured.
    """
    from scipy.stats import chi2, f

    q = robust.fit.theta.size - carried.fit.theta.size
    d = carried.fit.rss - robust.fit.rss
    if robust.prob.weights_known:
        return {"statistic": float(d), "dof": int(q), "p_value": float(chi2.sf(d, q)) if q > 0 else 1.0}
    dof2 = max(robust.fit.n_rows - robust.fit.theta.size, 1)
    fstat = (d / max(q, 1)) / max(robust.fit.rss / dof2, 1e-300)
    return {"statistic": float(fstat), "dof": int(q), "dof_residual": int(dof2),
            "p_value": float(f.sf(fstat, q, dof2)) if q > 0 else 1.0}


#: Seconds after the end of a slew that belong to its window in :func:`slew_window_test`.
SLEW_WINDOW_AFTER_S = 200.0


def slew_window_test(fit_: _Fit, tel: Telemetry) -> dict[str, float]:
    """Goodness of fit of the slew model where it acts: the slews and the first
    :data:`SLEW_WINDOW_AFTER_S` of every later stop.

    The whitened innovations of the modelled fit are N(0, 1) if the model is right; their chi2
    over the slew windows is tested against ``chi2(2 n)`` with the noise known, or (noise level
    estimated) their mean square against that of the remaining samples by an F test.
    """
    from scipy.stats import chi2, f

    g = fit_.prob.grid
    t = g.t_s[np.flatnonzero(g.rec)]
    segs = tel.stop_segments()
    in_window = np.ones(t.size, dtype=bool)
    for i, (first, last) in enumerate(segs):
        start = tel.t_s[first] + (SLEW_WINDOW_AFTER_S if i > 0 else 0.0)
        in_window &= ~((t >= start) & (t <= tel.t_s[last - 1]))
    in_window &= t >= tel.t_s[segs[0][0]]  # before the first stop: the initial transient, not a slew
    res = fit_.fit.residuals
    n_w = int(in_window.sum())
    if n_w == 0 or n_w == t.size:
        return {"statistic": 0.0, "n_samples": n_w, "p_value": 1.0}
    c_w = float(np.sum(res[in_window] ** 2))
    if fit_.prob.weights_known:
        return {"statistic": c_w, "dof": 2 * n_w, "n_samples": n_w, "p_value": float(chi2.sf(c_w, 2 * n_w))}
    c_r = float(np.sum(res[~in_window] ** 2))
    d_w, d_r = 2 * n_w, 2 * int((~in_window).sum())
    fstat = (c_w / d_w) / max(c_r / d_r, 1e-300)
    return {"statistic": fstat, "dof": d_w, "dof_residual": d_r, "n_samples": n_w,
            "p_value": float(f.sf(fstat, d_w, d_r))}


def estimate_lsq(tel: Telemetry, study: Study) -> dict[str, Any]:
    """Gauss-Newton on the nonlinear loop, each step a cvxpy + Clarabel least-squares problem.

    ``estimation.slews`` chooses how the slews enter (:class:`calibopt.config.EstimationOptions`);
    with ``auto`` the stops are also fitted alone, and the stop-only fit is taken when the smallest
    p of :func:`slew_window_test`, :func:`likelihood_ratio` and :func:`hausman` is below
    :data:`SLEW_TEST_ALPHA` and the estimates differ by more than the floor (:func:`estimate_shift`).
    """
    t_start = time.perf_counter()
    opts = study.estimation
    sf_keys = SCALE_FACTOR_KEYS if opts.scale_factor_prior is not None else ()
    mode = opts.slews
    n_stops = len(tel.stop_segments())
    if n_stops < 2:
        mode = "model"  # one stop: no slew between stops to doubt
    bounded = any(v is not None for v in opts.bounds.values()) or opts.scale_factor_prior is not None
    slews: dict[str, Any] = {"mode": opts.slews}
    if mode == "reset":
        chosen = _gauss_newton(reset_problem(tel, study, sf_keys + COMBO_KEYS), study)
        slews["used"] = "reset"
    else:
        chosen = _gauss_newton(make_problem(tel, study, sf_keys + COMBO_KEYS), study)
        slews["used"] = "model"
        if mode == "auto" and bounded:
            slews["test"] = None
            slews["note"] = ("with bounds or a scale-factor prior the estimates are not unbiased: "
                             "the slew model is not tested")
        elif mode == "auto":
            try:
                stops_only = reset_problem(tel, study, sf_keys + COMBO_KEYS)
                carried_problem = replace(stops_only, reset_nodes=())  # before any fit changes the grid
                robust = _gauss_newton(stops_only, study, warm=chosen)
            except (IdentifiabilityError, np.linalg.LinAlgError, CalibOptError) as exc:
                slews["test"] = None
                slews["note"] = f"the stops alone give no estimate ({exc}): the slew model is not tested"
            else:
                try:
                    carried = _gauss_newton(carried_problem, study, warm=chosen)
                    lr = (likelihood_ratio(carried, robust) if carried.converged and robust.converged else
                          {"p_value": 1.0, "note": "not computed: a fit did not converge"})
                except (IdentifiabilityError, np.linalg.LinAlgError, CalibOptError) as exc:
                    lr = {"p_value": 1.0, "note": f"not computed: {exc}"}
                test = hausman(chosen, robust)
                shift = estimate_shift(chosen, robust)
                win = slew_window_test(chosen, tel)
                p_value = min((v if math.isfinite(v) else 1.0)
                              for v in (test["p_value"], lr["p_value"], win["p_value"]))
                slews["test"] = {"name": "slews modelled vs loop state free at every stop: chi2 of the "
                                         "innovations in the slew windows, likelihood ratio on the stop samples, "
                                         "Hausman on the estimates (the smallest p decides)",
                                 "alpha": SLEW_TEST_ALPHA, "p_value": p_value, "likelihood_ratio": lr,
                                 "slew_windows": win, "hausman": test, **shift}
                apart = shift["max_shift_angle_equivalent_rad"] > shift["floor_angle_equivalent_rad"]
                if p_value < SLEW_TEST_ALPHA and apart and robust.converged:
                    chosen = robust
                    slews["used"] = "reset"
                    slews["note"] = ("the telemetry contradicts the model of the slews (p = "
                                     f"{p_value:.2g}); the estimate uses the stops only, with the loop "
                                     "state free at the start of every stop")
    out = _report(chosen, tel)
    out["slews"] = slews
    out["run_time_s"] = time.perf_counter() - t_start
    return out


def _report(fit_: _Fit, tel: Telemetry) -> dict[str, Any]:
    prob, keys, fit = fit_.prob, fit_.keys, fit_.fit
    study = prob.study
    sf_keys = prob.keys[: len(prob.keys) - len(keys)]
    n_sf = len(sf_keys)
    rel_sv, _ = unobservable(fit.r22_nat, keys)
    scale2 = fit_.scale2
    cov = fit_.cov
    sigma = np.sqrt(np.diag(cov))
    info_nat = fit.r22_nat.T @ fit.r22_nat
    d = np.sqrt(np.diag(info_nat))
    cond = float(np.linalg.cond(info_nat / np.outer(d, d)))
    res = fit.residuals / math.sqrt(scale2)
    diag = residual_diagnostics(res)
    att = _attitude_of(fit_.starts[0], float(prob.grid.psi_rad[0]))
    per = fit.theta[fit_.n_front - len(prob.periodic_keys):fit_.n_front]
    return {
        "method": "lsq",
        "corrections": dict(zip(keys, map(float, fit_.theta))),
        "sigma": dict(zip(keys, map(float, sigma))),
        "covariance": {"keys": list(keys), "matrix": cov.tolist()},
        "identifiable": True,
        "condition_number": cond,
        "condition_number_definition": "2-norm condition number of the five combinations' Fisher information "
                                       "(initial state and other nuisance marginalised), scaled to unit diagonal",
        "singular_values_relative": rel_sv.tolist(),
        "n_samples": int(tel.t_s.size),
        "n_samples_used": int(prob.grid.n_recorded),
        "n_dropped_nan": tel.n_dropped_nan,
        "n_missing_samples": int(prob.grid.rec.size - prob.grid.n_recorded),
        "sample_period_s": prob.grid.sample_period_s,
        "rk4_step_s": prob.grid.h_s,
        "noise": _noise_report(prob, scale2),
        "loss": study.estimation.loss,
        "n_outliers": len(fit_.outliers),
        "outlier_times_s": sorted(fit_.outliers),
        "bounds": {k: (None if math.isinf(b) else float(b)) for k, b in zip(keys, fit_.bound)},
        "converged": fit_.converged,
        "iterations": fit_.history,
        "residuals": diag,
        "nuisance": {
            "initial_attitude_rad": att,
            **({"periodic_ehs_error_rad": dict(zip(prob.periodic_keys, map(float, per)))}
               if prob.periodic_keys else {}),
            **({"gyro_scale_factor": dict(zip(sf_keys, map(float, fit_.theta_all[:n_sf]))),
                "gyro_scale_factor_sigma": dict(zip(sf_keys, map(float, np.sqrt(
                    np.diag(fit.cov)[fit_.n_front:fit_.n_nuis] * scale2))))} if n_sf else {}),
        },
        "w0_rad_s": study.w0_rad_s,
        "gains_1_s": {"k1": study.gains.k1, "k2": study.gains.k2, "k3": study.gains.k3},
    }


def _attitude_of(x0: np.ndarray, psi0: float) -> dict[str, float]:
    """(roll, yaw, pitch) [rad] of the initial body attitude relative to the program frame."""
    q0, qv = x0[0], x0[1:4]
    qn = np.linalg.norm(x0[:4])
    q0, qv = q0 / qn, qv / qn
    c = (q0**2 - qv @ qv) * np.eye(3) + 2 * np.outer(qv, qv) - 2 * q0 * _skew(qv)
    e = c @ dcm_ypr(0.0, psi0, 0.0).T
    return {"roll": float(np.arctan2(-e[2, 1], e[1, 1])), "yaw": float(np.arctan2(-e[0, 2], e[0, 0])),
            "pitch": float(np.arcsin(np.clip(e[0, 1], -1, 1)))}


def residual_diagnostics(res: np.ndarray) -> dict[str, Any]:
    """Whitened innovations: should be zero-mean, unit-variance and white if the model is right."""
    out = {}
    for i, axis in enumerate(("eps", "mu")):
        r = res[:, i]
        rc = r - r.mean()
        lag1 = float(rc[1:] @ rc[:-1] / (rc @ rc)) if rc.size > 1 and rc @ rc > 0 else 0.0
        out[axis] = {"mean": float(r.mean()), "std": float(r.std()), "lag1_autocorrelation": lag1,
                     "max_abs": float(np.max(np.abs(r))), "n_beyond_3sigma": int(np.sum(np.abs(r) > 3))}
    n = res.size
    out["chi2_per_sample"] = float(res.ravel() @ res.ravel() / n)
    return out


def _noise_report(prob: Problem, scale2: float) -> dict[str, Any]:
    if prob.weights_known:
        return {"source": "config", **prob.study.noise.describe()}
    return {"source": "estimated from residuals (the config gives no noise model): white EHS noise",
            "ehs_white_rad": float(UNIT_SIGMA_RAD * math.sqrt(scale2))}
