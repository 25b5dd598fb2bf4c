"""One Gauss-Newton step: the whitened linear least-squares problem, reduced by QR, then solved directly (L2
without bounds: the triangular system) or by cvxpy + Clarabel (bounds, Huber loss).

The direct solve and Clarabel agree where the bounds are not active (the tests compare a fit with loose
``estimation.bounds``, solved by Clarabel, with the same fit without them, solved directly); Clarabel costs a new
conic problem per step (about 40 ms on 2 cores for the realistic_leo fit), the triangular solve microseconds.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from calibopt.choices import Loss
from calibopt.errors import SolverError


@dataclass
class LinearSolve:
    """One Gauss-Newton step: the solution, covariance and the reduced problem."""

    theta: np.ndarray
    cov: np.ndarray
    r22_nat: np.ndarray  # Cholesky factor of the parameters' marginal information, natural units
    rss: float
    #: the rows that carry data (readings recorded), for the residual variance's degrees of freedom
    n_rows: int
    solver_status: str
    solve_time_s: float
    residuals: np.ndarray | None  # whitened innovations at the solution, (n_rec, 2); None: not made


@dataclass
class ReducedRows:
    """The whitened rows of one linearisation folded into the R factor as they were made (memory).

    ``r_aug``: the R factor of the unscaled ``[A | b]`` (telemetry rows), so ``||A theta - b||^2 =
    ||R theta - z||^2 + rho^2`` exactly; ``col2``: the column sums of squares of ``A``; ``w_E32``: the rows in
    float32 for the residuals (they multiply the step, which is small where residuals are reported), or None;
    ``n_data``: the rows that carry data (a reading a node lacks gives a zero row), counted as they were made.
    """

    w_e0: np.ndarray
    w_E32: np.ndarray | None
    r_aug: np.ndarray
    col2: np.ndarray
    n_data: int

    @property
    def n_theta(self) -> int:
        return self.col2.size


def fold_rows(acc: np.ndarray, A: np.ndarray, b: np.ndarray | None = None) -> np.ndarray:
    """The R factor of ``[acc; [A | b]]`` (``acc``: an R factor so far, ``(m, n + 1)`` with ``m <= n + 1``)."""
    # column-major, as LAPACK takes it (scipy would copy a row-major block first: 1.4x on the fold)
    blk = np.empty((acc.shape[0] + A.shape[0], acc.shape[1]), order="F")
    blk[:acc.shape[0]] = acc
    blk[acc.shape[0]:, :-1] = A
    blk[acc.shape[0]:, -1] = 0.0 if b is None else b
    # LAPACK's own factor (mode "raw"): mode "r" masks the whole (rows x columns) block to its triangle first, 4.6x
    # the time of the factorisation itself on a 6600-row chunk; the same R
    qr, _ = scipy.linalg.qr(blk, mode="raw", check_finite=False, overwrite_a=True)[0]
    return np.triu(qr[:min(blk.shape[0], acc.shape[1])])


def solve_step(rows: tuple[np.ndarray, np.ndarray] | ReducedRows, n_nuis: int, nat: np.ndarray,
               lo: np.ndarray | None, hi: np.ndarray | None, loss: str, huber_m: float,
               prior_rows: tuple[np.ndarray, np.ndarray] | None = None) -> LinearSolve:
    """Minimise the whitened innovations over ``theta`` (nuisance first, then parameters).

    ``rows``: ``(w_e0, w_E)`` (the whitened rows, :func:`kalman.innovation_rows`) or :class:`ReducedRows`
    (not for the Huber loss, which needs every row); ``prior_rows = (A_p, b_p)`` are extra whitened rows
    (Gaussian priors on nuisance).
    """
    t0 = time.perf_counter()
    if prior_rows is not None and not prior_rows[0].size:
        prior_rows = None
    reduced = isinstance(rows, ReducedRows)
    if reduced:
        if Loss(loss) is Loss.HUBER:
            raise ValueError("the Huber loss needs the rows themselves, not their R factor")
        A, b = rows.w_E32, rows.w_e0.reshape(-1)
        n_th = rows.n_theta
        col2 = rows.col2.copy()
    else:
        A = rows[1].reshape(-1, rows[1].shape[-1])  # views: the rows are never copied whole (memory)
        b = rows[0].reshape(-1)
        n_th = A.shape[1]
        col2 = np.einsum("ij,ij->j", A, A)
    if prior_rows is not None:
        col2 = col2 + np.einsum("ij,ij->j", prior_rows[0], prior_rows[0])
    col = np.sqrt(col2)
    col[col == 0] = 1.0
    if reduced:
        acc = rows.r_aug.copy()
        acc[:, :n_th] /= col
        if prior_rows is not None:
            acc = fold_rows(acc, prior_rows[0] / col, prior_rows[1])
        acc = _square(acc, n_th)
        R, z = acc[:n_th, :n_th], acc[:n_th, n_th]
    else:
        R, z = r_factor(A, b, col, prior_rows)
    # Unconstrained solution, to scale the unknowns to order 1 (docs/physics.md, "Numerics": Clarabel misreports
    # badly scaled problems as optimal).
    with np.errstate(all="ignore"):
        x_ls = np.linalg.lstsq(R, z, rcond=None)[0]
        rinv = np.linalg.pinv(R)
    sd = np.linalg.norm(rinv, axis=1)
    direct = Loss(loss) is not Loss.HUBER and not _bounded(lo) and not _bounded(hi)
    if direct:
        return _result(x_ls, rinv, R, col, nat, n_nuis, rows, "optimal (direct solve)", t0)
    s = np.maximum(np.abs(x_ls), sd)
    s[~np.isfinite(s) | (s == 0)] = 1.0
    xs, status, constrained = _solve_clarabel(A, b, R, z, col, s, lo, hi, prior_rows, loss, huber_m, n_nuis, n_th)
    if Loss(loss) is not Loss.HUBER and not constrained:
        # Clarabel on the scaled reduced problem must agree with the direct solution.
        if not np.allclose(xs, x_ls, rtol=1e-5, atol=1e-7 * np.max(np.abs(x_ls) + sd)):
            xs = x_ls  # pragma: no cover - defensive, reported through solver_status
            status = f"{status}; replaced by the direct solution (Clarabel disagreed)"
    return _result(xs, rinv, R, col, nat, n_nuis, rows, status, t0)


def _solve_clarabel(A, b, R, z, col, s, lo, hi, prior_rows, loss, huber_m, n_nuis, n_th):
    """The bounded or Huber fit by cvxpy + Clarabel in the unknowns scaled by ``s`` (order 1); the solution in the
    column-scaled unknowns, the solver's status and whether any bound constrained it.

    cvxpy is imported here: it takes 0.6 s, half the CLI's start, and only these fits need it.
    """
    import cvxpy as cp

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
    if Loss(loss) is Loss.HUBER:
        As, bs = (A, b) if prior_rows is None else (np.vstack([A, prior_rows[0]]), np.concatenate([b, prior_rows[1]]))
        obj = cp.sum(cp.huber((As / col) @ x - bs, huber_m))
    else:
        obj = cp.sum_squares(R @ x - z)
    prob = cp.Problem(cp.Minimize(obj), cons)
    try:
        prob.solve(solver=cp.CLARABEL)
    except cp.SolverError as exc:
        raise SolverError(f"least-squares solver failed: {exc}") from None
    if prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or v.value is None:
        raise SolverError(f"least-squares solver ended with status {prob.status} (check the bounds in "
                            "estimation.bounds and the telemetry)")
    return s * v.value, prob.status, bool(cons)


def _bounded(v: np.ndarray | None) -> bool:
    return v is not None and bool(np.isfinite(v).any())


#: Rows per block of the incremental QR (:func:`r_factor`).
QR_BLOCK_ROWS = 32768


def r_factor(A: np.ndarray, b: np.ndarray, col: np.ndarray,
             prior_rows: tuple[np.ndarray, np.ndarray] | None) -> tuple[np.ndarray, np.ndarray]:
    """``R`` and ``Q^T b`` of the column-scaled ``[A / col | b]`` (with the prior rows below), Q never formed.

    Blocks of :data:`QR_BLOCK_ROWS` rows are folded in one at a time (:func:`fold_rows`), so only one scaled
    block is held: a long record costs no copy of its rows.
    """
    n_th = A.shape[1]
    acc = np.zeros((0, n_th + 1))
    for i in range(0, A.shape[0], QR_BLOCK_ROWS):
        acc = fold_rows(acc, A[i:i + QR_BLOCK_ROWS] / col, b[i:i + QR_BLOCK_ROWS])
    if prior_rows is not None:
        acc = fold_rows(acc, prior_rows[0] / col, prior_rows[1])
    acc = _square(acc, n_th)
    return acc[:n_th, :n_th], acc[:n_th, n_th]


def _square(acc: np.ndarray, n_th: int) -> np.ndarray:
    """Pad an R factor of fewer rows than unknowns + 1 with zero rows."""
    if acc.shape[0] < n_th + 1:
        acc = np.vstack([acc, np.zeros((n_th + 1 - acc.shape[0], n_th + 1))])
    return acc


def _result(xs, rinv, R, col, nat, n_nuis, rows, status, t0) -> LinearSolve:
    """The step in the problem's units from the solution ``xs`` of the column-scaled problem (the residuals and
    their sum of squares are the telemetry rows')."""
    theta = xs / col
    cov = (rinv @ rinv.T) / np.outer(col, col)
    r22 = R[n_nuis:, n_nuis:] * col[n_nuis:] * nat  # information of the parameters, nuisance marginalised
    if isinstance(rows, ReducedRows):
        n_th = rows.n_theta
        ra = rows.r_aug
        # ||A theta - b||^2 = ||R theta - z||^2 + rho^2, R factor of the unscaled [A | b] (exact, every row)
        d = ra[:n_th, :n_th] @ theta - ra[:n_th, n_th]
        rss = float(d @ d + (ra[n_th, n_th] ** 2 if ra.shape[0] > n_th else 0.0))
        res = None  # rows not kept (too many unknowns x rows): the caller makes them again for the residuals
        if rows.w_E32 is not None:
            res = rows.w_e0.copy()
            for i in range(0, res.shape[0], QR_BLOCK_ROWS):
                res[i:i + QR_BLOCK_ROWS] -= rows.w_E32[i:i + QR_BLOCK_ROWS] @ theta
        n_rows = rows.n_data
    else:
        A, b = rows[1].reshape(-1, rows[1].shape[-1]), rows[0].reshape(-1)
        res = (b - A @ theta).reshape(-1, 2)
        rss = float(res.ravel() @ res.ravel())
        n_rows = int(np.count_nonzero(np.any(A != 0.0, axis=1) | (b != 0.0)))  # a reading a node lacks: a zero row
    return LinearSolve(theta, cov, r22, rss, n_rows, status, time.perf_counter() - t0, res)
