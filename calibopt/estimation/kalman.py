"""Innovations of a Kalman filter, affine in the unknowns: the exact Gaussian likelihood as least squares.

Along a reference trajectory the loop is linear (CasADi's Jacobians of the sample
map, :mod:`calibopt.estimation.sample_map`). With the unknowns ``theta`` (instrument-error
combinations and nuisance: initial state, periodic EHS error coefficients) entering
affinely and the noise covariances known, the filter's predicted state is
``m_j + M_j theta`` and its innovation ``e_j(theta) = e0_j - E_j theta`` has a covariance
``S_j`` that does not depend on ``theta``. Hence (Schweppe's prediction-error form)

    -2 log L(theta) = sum_j (e0_j - E_j theta)^T S_j^-1 (e0_j - E_j theta) + const,

a weighted linear least-squares problem. :func:`innovation_rows` returns its whitened
rows ``L_j^-1 e0_j`` and ``L_j^-1 E_j`` (``S_j = L_j L_j^T``).

Filter state ``z = (dx, g, b)``: deviation of the loop state from the reference, the
EHS Gauss-Markov error (roll, pitch; when modelled) and the gyro bias-instability
rate error (x, y, z; when modelled). Per sample ``j`` (period ``T_s``):

* recorded (input-driven): ``dx+ = (Gx - Gn Hx) dx + (Gp - Gn Hp) dp + Gd b + w_gyro``;
* missing (closed loop):   ``dx+ = Gx dx + Gp dp + Gn (g + periodic + v) + Gd b + w_gyro``;
* measurement of a recorded sample: ``y = h0 + Hx dx + Hp dp + g + periodic + v``,
* a sample with one reading recorded (the other missing): that reading input-driven and measured, the other closed
  loop (the ``Gn`` column of each reading takes the form of its own flag); the missing reading's measurement row is
  zero, so its whitened row is 0 and the update is the recorded reading's alone,

with ``v`` the white EHS noise (covariance ``R``), ``Gd`` the drift columns of ``Gp``
(a gyro rate error acts like a drift over the sample), ``Cov(w_gyro) = sigma^2 Qg``.
"""

from __future__ import annotations

import functools
import math
import os
from dataclasses import dataclass

import numpy as np

from calibopt.codegen import CompilerUnavailable, as_long_ptr, as_ptr, default_cache, warn_once
from calibopt.codegen.sources import c_source
from calibopt.errors import ResourceError
from calibopt.estimation.linear_solve import ReducedRows, fold_rows
from calibopt.estimation.sample_map import channel_flags, jacobian_buffers, jacobian_buffers_along, reference_trajectory
from calibopt.guards import limit_bytes
from calibopt.model.gyrocompass import ERROR_NAMES
from calibopt.sim.noise import NoiseModel, gauss_markov

_DRIFT_COLS = [ERROR_NAMES.index(f"gyro_drift_{a}_rad_s") for a in "xyz"]


@dataclass(frozen=True)
class FilterNoise:
    """Noise statistics of one estimation grid, per EHS sample (SI units)."""

    ehs_white_rad: float
    gyro_step_sigma_rad_s: float
    markov_a: float  # EHS Gauss-Markov: g+ = a g + ...; 0 when not modelled
    markov_sigma_rad: float
    bias_a: float  # gyro bias: b+ = a b + ...; 1 for a random walk
    bias_q: float  # variance added to b per sample [rad^2/s^2]
    bias_p0: float  # initial variance of b

    @property
    def has_markov(self) -> bool:
        return self.markov_sigma_rad > 0

    @property
    def has_bias(self) -> bool:
        return self.bias_q > 0 or self.bias_p0 > 0

    @classmethod
    def from_model(cls, noise: NoiseModel, sample_period_s: float, step_s: float,
                   white_floor_rad: float) -> FilterNoise:
        ts = sample_period_s
        ma = gauss_markov(noise.ehs_markov_time_s, ts)[0] if noise.ehs_markov_rad else 0.0
        if noise.gyro_bias_markov_rad_s:
            ba, q = gauss_markov(noise.gyro_bias_markov_time_s, ts)
            bq, bp0 = noise.gyro_bias_markov_rad_s**2 * q, noise.gyro_bias_markov_rad_s**2
        elif noise.gyro_bias_random_walk_rad_s_sqrt_s:
            ba, bq, bp0 = 1.0, noise.gyro_bias_random_walk_rad_s_sqrt_s**2 * ts, 0.0
        else:
            ba, bq, bp0 = 1.0, 0.0, 0.0
        return cls(max(noise.ehs_white_rad, white_floor_rad), noise.gyro_step_sigma_rad_s(step_s), ma,
                   noise.ehs_markov_rad, ba, bq, bp0)


@dataclass(frozen=True)
class FilterDims:
    """Sizes of one filter problem: loop state ``nx``, initial-state nuisance per start ``n_t0``, all starts'
    ``n_t``, periodic ``n_per`` and parameter ``n_par`` unknowns (``n_th`` in all), filter state ``nz``."""

    nx: int
    n_t0: int
    n_t: int
    n_per: int
    n_par: int
    nz: int

    @property
    def n_th(self) -> int:
        return self.n_t + self.n_per + self.n_par

    @classmethod
    def of(cls, x0_tangent: np.ndarray, n_resets: int, periodic: np.ndarray | None, n_par: int,
           noise: FilterNoise) -> FilterDims:
        nx, n_t0 = x0_tangent.shape
        return cls(nx, n_t0, n_t0 * (1 + n_resets), 0 if periodic is None else periodic.shape[2], n_par,
                   nx + (2 if noise.has_markov else 0) + (3 if noise.has_bias else 0))


def initial_filter_state(d: FilterDims, noise: FilterNoise, x0_tangent: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(P, M)`` at the first node: the Gauss-Markov and bias states at their stationary / initial variances,
    the loop state's nuisance directions in ``M``."""
    P = np.zeros((d.nz, d.nz))
    if noise.has_markov:
        P[d.nx:d.nx + 2, d.nx:d.nx + 2] = noise.markov_sigma_rad**2 * np.eye(2)
    if noise.has_bias:
        ib = d.nx + (2 if noise.has_markov else 0)
        P[ib:ib + 3, ib:ib + 3] = noise.bias_p0 * np.eye(3)
    M = np.zeros((d.nz, d.n_th))
    M[:d.nx, :d.n_t0] = x0_tangent
    return P, M


def innovation_rows(
    jac: dict[str, np.ndarray],
    rec: np.ndarray,
    e0_meas: np.ndarray,
    param_map: np.ndarray,
    x0_tangent: np.ndarray,
    periodic: np.ndarray | None,
    noise: FilterNoise,
    compiled_filter: bool = True,
    resets: tuple[tuple[int, np.ndarray], ...] = (),
    drift_cols: list[int] | None = None,
    channels: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Whitened innovations of every recorded sample.

    ``jac``: Jacobians along the reference (:func:`model.jacobians_along`); ``rec``: recorded
    flags; ``e0_meas = y - h0`` at recorded samples; ``param_map`` (n_cols x n_par) maps the
    estimated parameters to the Jacobians' parameter columns (``drift_cols``: where the three drifts are among
    them; default: the 14 instrument errors' positions); ``x0_tangent`` (nx x n_t) the initial-state
    nuisance directions; ``periodic`` ``(N, 2, n_per)`` regressors of the periodic EHS error;
    ``resets`` ``(j, T_j)``: at node ``j`` the loop state is free again (the start of a stop whose
    slew is not modelled), ``dx_j = T_j d_j`` with new nuisance ``d_j`` (the transition into ``j``
    is replaced; the sensor and gyro error states carry on). Unknowns are ordered
    ``(x0 nuisance, reset nuisance in order, periodic, parameters)``. Returns ``(w_e0, w_E, S)``:
    ``(n_rec, 2)``, ``(n_rec, 2, n_theta)`` and the innovation covariances ``(n_rec, 2, 2)``.
    ``channels`` ``(N, 2)``: the recorded flags of each node's two readings (:attr:`Grid.channels`; default: both
    readings of every recorded node); the whitened row of a missing reading is 0.
    The recursion runs in compiled C (cached) unless ``compiled_filter`` is False or there
    is no compiler; the numpy implementation is the reference.
    """
    n = rec.size
    ch = channel_flags(rec if channels is None else channels)
    d = FilterDims.of(x0_tangent, len(resets), periodic, param_map.shape[1], noise)
    nx, n_t0, n_t, n_per, n_th, nz = d.nx, d.n_t0, d.n_t, d.n_per, d.n_th, d.nz
    ig = slice(nx, nx + 2) if noise.has_markov else None
    off = nx + (2 if noise.has_markov else 0)
    ib = slice(off, off + 3) if noise.has_bias else None
    sl_per = slice(n_t, n_t + n_per)
    sl_par = slice(n_t + n_per, n_th)

    gx, gn, hx = jac["Gx"], jac["Gn"], jac["Hx"]
    gp_par = jac["Gp"] @ param_map  # (N, nx, n_par)
    hp_par = jac["Hp"] @ param_map
    gd = jac["Gp"][:, :, _DRIFT_COLS if drift_cols is None else drift_cols]
    r_w = noise.ehs_white_rad**2
    q_g = noise.gyro_step_sigma_rad_s**2 * jac["Qg"]

    # Transition F (N, nz, nz), input Gamma (N, nz, n_th), process noise Q (N, nz, nz). Each reading's column of
    # Gn: input-driven where recorded (gn_o), closed loop where missing (gn_m).
    gn_o = gn * ch[:, None, :]
    gn_m = gn * (1.0 - ch)[:, None, :]
    F = np.zeros((n, nz, nz))
    F[:, :nx, :nx] = gx - gn_o @ hx
    Gam = np.zeros((n, nz, n_th))
    Gam[:, :nx, sl_par] = gp_par - gn_o @ hp_par
    Q = np.zeros((n, nz, nz))
    Q[:, :nx, :nx] = q_g + r_w * gn_m @ gn_m.transpose(0, 2, 1)
    if periodic is not None:
        Gam[:, :nx, sl_per] = gn_m @ periodic
    if ig is not None:
        F[:, :nx, ig] = gn_m
        F[:, ig, ig] = noise.markov_a * np.eye(2)
        Q[:, ig, ig] = noise.markov_sigma_rad**2 * (1 - noise.markov_a**2) * np.eye(2)
    if ib is not None:
        F[:, :nx, ib] = gd
        F[:, ib, ib] = noise.bias_a * np.eye(3)
        Q[:, ib, ib] = noise.bias_q * np.eye(3)
    H = np.zeros((n, 2, nz))
    H[:, :, :nx] = hx
    if ig is not None:
        H[:, :, ig] = np.eye(2)
    Pi = np.zeros((n, 2, n_th))
    Pi[:, :, sl_par] = hp_par
    if periodic is not None:
        Pi[:, :, sl_per] = periodic
    if (ch != ch[:, :1]).any():  # a node with one reading: the missing one's measurement row is zero
        H *= ch[:, :, None]
        Pi *= ch[:, :, None]
        e0_meas = e0_meas * ch[np.asarray(rec, dtype=bool)]

    for r, (j, tan) in enumerate(resets):
        if not 0 < j < n:
            raise ValueError(f"reset node {j} outside 1..{n - 1}")
        F[j - 1, :nx, :] = 0.0
        Q[j - 1, :nx, :] = 0.0
        Q[j - 1, :, :nx] = 0.0
        Gam[j - 1, :nx, :] = 0.0
        Gam[j - 1, :nx, n_t0 * (r + 1):n_t0 * (r + 2)] = tan

    P, M = initial_filter_state(d, noise, x0_tangent)
    args = (F, Gam, Q, H, Pi, e0_meas, rec, r_w, P, M)
    lib = _kalman_library() if compiled_filter else None
    if lib is not None and nz <= _MAXZ and n_th <= _MAXTH:
        return _filter_c(lib, *args)
    return _filter_py(*args, deterministic=not P.any() and not Q.any())


#: Nodes per chunk of the streamed filter (:func:`innovation_rows_streamed`): the sample Jacobians of one chunk
#: (about 700 bytes per node) are all that is held, whatever the length of the record.
CHUNK_NODES = 8192


def filter_inputs(noise: FilterNoise, param_map: np.ndarray, periodic: np.ndarray | None,
                   drift_cols: list[int] | None, resets) -> tuple:
    """The compiled filter's constant inputs, C-contiguous: the drift columns, the noise configuration ``cfg``, the
    parameter map, the periodic regressors (or None) and the reset nodes."""
    dcols = np.ascontiguousarray(_DRIFT_COLS if drift_cols is None else drift_cols, dtype=np.int64)
    cfg = np.array([noise.ehs_white_rad**2, noise.gyro_step_sigma_rad_s**2, noise.markov_a,
                    noise.markov_sigma_rad**2 * (1 - noise.markov_a**2), noise.bias_a, noise.bias_q,
                    float(noise.has_markov), float(noise.has_bias)])
    Tm = np.ascontiguousarray(param_map, dtype=float)
    per = None if periodic is None else np.ascontiguousarray(periodic, dtype=float)
    res_node = np.ascontiguousarray([j for j, _ in resets], dtype=np.int64)
    return dcols, cfg, Tm, per, res_node


def reset_tangents(resets, nx: int, n_t0: int) -> np.ndarray:
    """``(n_resets, nx, n_t0)``: the initial-state directions of every reset, as the compiled filter takes them."""
    return np.ascontiguousarray(np.array([t for _, t in resets], dtype=float).reshape(len(resets), nx, n_t0))


class RowFold:
    """One fit's whitened rows folded chunk by chunk into the R factor of ``[A | b]`` (float64: every row enters it),
    with the column sums of squares, and kept in float32 for the residual products (``keep_rows``)."""

    def __init__(self, n_rec: int, n_th: int, keep_rows: bool):
        self.acc = np.zeros((0, n_th + 1))
        self.col2 = np.zeros(n_th)
        self.w_E = np.empty((n_rec, 2, n_th), dtype=np.float32) if keep_rows else None

    def add(self, k: int, w_E: np.ndarray, w_e0: np.ndarray) -> None:
        """The rows ``k ..`` of a chunk: ``w_E`` ``(rows, 2, n_th)``, ``w_e0`` ``(rows, 2)``."""
        if not len(w_e0):
            return
        A_c = w_E.reshape(-1, self.col2.size)
        self.col2 += np.einsum("ij,ij->j", A_c, A_c)
        self.acc = fold_rows(self.acc, A_c, w_e0.reshape(-1))
        if self.w_E is not None:
            self.w_E[k:k + len(w_e0)] = w_E

    def reduced(self, w_e0: np.ndarray, n_data: int) -> ReducedRows:
        return ReducedRows(w_e0, self.w_E, self.acc, self.col2, n_data)


def innovation_rows_streamed(fns, grid, x: np.ndarray | None, p: np.ndarray, e0_meas: np.ndarray | None,
                             param_map: np.ndarray, x0_tangent: np.ndarray, periodic: np.ndarray | None,
                             noise: FilterNoise, resets: tuple[tuple[int, np.ndarray], ...] = (),
                             drift_cols: list[int] | None = None, chunk_nodes: int | None = None,
                             keep_covariances: bool = False, reduce: bool = False, keep_rows: bool = True,
                             residuals_of: np.ndarray | None = None, starts: list[np.ndarray] | None = None):
    """:func:`innovation_rows` computed chunk by chunk along the reference trajectory ``x`` on ``grid``
    (:class:`~calibopt.estimation.grid.Grid`), or, with ``x`` and ``e0_meas`` None, along the
    trajectory made in the same pass from ``starts`` (the loop state at the first node and at every reset node):
    the Jacobian of each sample gives the next sample's state, so no separate reference pass.

    The sample Jacobians of ``CHUNK_NODES`` nodes at a time (:func:`~calibopt.estimation.sample_map.jacobian_buffers`)
    go straight into the compiled filter, which assembles every node's transition, input, process noise and
    measurement matrices itself and carries the filter state ``(m, M, P)`` from chunk to chunk: the same
    recursion as :func:`innovation_rows` (equal to rounding, tested) in a memory that does not grow with the
    record beyond the whitened rows themselves (the innovation covariances ``S`` only with ``keep_covariances``,
    else None).

    ``reduce``: the rows are folded chunk by chunk into the R factor of ``[A | b]`` (float64, exact: every row
    enters it) and kept only in float32 for the residual products (:class:`~calibopt.estimation.linear_solve.
    ReducedRows`; none with ``keep_rows=False``): half the memory of the rows, the least-squares step unchanged.
    ``residuals_of``: a step ``theta``; returns only the whitened residuals ``w_e0 - w_E theta`` ``(n_rec, 2)``
    of these rows (made again chunk by chunk: nothing of size rows x unknowns is held).
    Returns None when the compiled filter or model is not available
    (or the problem is larger than the compiled filter's fixed sizes): use :func:`innovation_rows`.
    """

    rec = grid.rec
    chan = grid.channels  # (n, 2): the readings each node recorded
    n = rec.size
    d = FilterDims.of(x0_tangent, len(resets), periodic, param_map.shape[1], noise)
    nx, n_t0, n_per, n_par, n_th, nz = d.nx, d.n_t0, d.n_per, d.n_par, d.n_th, d.nz
    fits = nz <= _MAXZ and n_th <= _MAXTH
    lib = _kalman_library((nx, param_map.shape[0], n_par, nz) if fits else None)
    if lib is not None and fns.lib is not None and not fits:
        raise _too_large(n_th, n_t0, len(resets))
    if lib is None or fns.lib is None:
        return None
    for j, _ in resets:
        if not 0 < j < n:
            raise ValueError(f"reset node {j} outside 1..{n - 1}")
    ne = param_map.shape[0]
    dcols, cfg, Tm, per, res_node = filter_inputs(noise, param_map, periodic, drift_cols, resets)
    res_tan = reset_tangents(resets, nx, n_t0)
    recf = np.ascontiguousarray(chan, dtype=float)
    e0c = None if e0_meas is None else np.ascontiguousarray(e0_meas, dtype=float)
    P, M = initial_filter_state(d, noise, x0_tangent)
    m = np.zeros(nz)
    n_rec = int(np.count_nonzero(rec))
    step = int(chunk_nodes or CHUNK_NODES)
    # the trajectory of the next chunk made on a second core while this chunk's Jacobians and filter run (chunks
    # of PIPELINE_CHUNK_NODES, an eighth of a short record, so there is something to overlap)
    pipe = x is None and fns.vlib is not None and pipeline_threads() > 0
    if pipe:
        step = min(step, max(PIPELINE_MIN_NODES, min(PIPELINE_CHUNK_NODES, -(-n // 8))))
    w_e0 = np.empty((n_rec, 2))
    if residuals_of is not None:
        reduce, keep_rows = True, False
    if reduce:
        fold = RowFold(n_rec, n_th, keep_rows)
        w_E_c = np.empty((step, 2, n_th))  # one chunk's rows in float64, folded into the R factor
    else:
        w_E = np.empty((n_rec, 2, n_th))
    S = np.empty((n_rec, 2, 2)) if keep_covariances else None
    k = 0
    jb = None
    # chunks of `step` nodes, cut at the reset nodes too (the trajectory restarts there)
    bounds = sorted(set(range(0, n, step)) | {j for j, _ in resets}) + [n]
    restart = dict(zip((j for j, _ in resets), starts[1:])) if starts is not None else {}
    x_next = None
    chunks = list(zip(bounds[:-1], bounds[1:]))

    def trajectory(c: int, x_start: np.ndarray):
        a_, b_ = chunks[c]
        U_ = grid.program_input(a_, b_)
        return U_, reference_trajectory(fns, x_start, p[a_:b_] if p.ndim == 2 else p, U_, grid.y[a_:b_],
                                        chan[a_:b_], grid.h_s)[0]

    worker = _pipeline_pool() if pipe else None
    ahead = worker.submit(trajectory, 0, starts[0]) if pipe else None
    for c, (a, b) in enumerate(chunks):
        pa = p[a:b] if p.ndim == 2 else p
        jb = None  # the previous chunk's buffers go before the next are made
        if pipe:
            U, xs = ahead.result()
            if c + 1 < len(chunks):
                ahead = worker.submit(trajectory, c + 1, restart.get(chunks[c + 1][0], xs[-1]))
            jb = jacobian_buffers(fns, xs, pa, U, grid.y[a:b], chan[a:b], grid.h_s)
        elif x is not None:
            jb = jacobian_buffers(fns, x[a:b], pa, grid.program_input(a, b), grid.y[a:b], chan[a:b], grid.h_s)
        else:
            x_start = starts[0] if a == 0 else restart.get(a, x_next)
            jb = jacobian_buffers_along(fns, x_start, pa, grid.program_input(a, b), grid.y[a:b], chan[a:b],
                                        grid.h_s)
            x_next = jb["x_next"][-1, 0, :].copy()
        # the measured innovations: given, or of the trajectory just made
        e0_c = e0c[k:] if x is not None else np.ascontiguousarray((grid.y[a:b] - jb["h0"][:, 0, :])[rec[a:b]])
        out_E = w_E_c if reduce else w_E[k:]
        rows = int(lib.co_kalman_fused(
            b - a, a, nx, ne, n_par, n_per, n_t0, nz, n_th,
            *(as_ptr(jb[key]) for key in ("Gx", "Gp", "Gn", "Hx", "Hp", "Qg")),
            as_ptr(recf[a:b]), as_ptr(e0_c), as_ptr(Tm), as_long_ptr(dcols), as_ptr(per), as_ptr(cfg),
            len(resets), as_long_ptr(res_node), as_ptr(res_tan), as_ptr(m), as_ptr(M), as_ptr(P),
            as_ptr(w_e0[k:]), as_ptr(out_E), None if S is None else as_ptr(S[k:])))
        if residuals_of is not None:
            w_e0[k:k + rows] -= w_E_c[:rows] @ residuals_of
        elif reduce:
            fold.add(k, w_E_c[:rows], w_e0[k:k + rows])
        k += rows
    assert k == n_rec
    if residuals_of is not None:
        return w_e0
    if reduce:
        # a reading a node lacks gives a zero row: the rows with data are the readings recorded
        return fold.reduced(w_e0, int(np.count_nonzero(grid.measured))), S
    return w_e0, w_E, S


#: Chunk of a pipelined pass [nodes]: the trajectory of chunk k + 1 is made on a second core while chunk k's
#: Jacobians and filter run. Measured on 2 cores (best of 5): the 10 Hz hour modelled 130-162 ms without, 92-98 ms
#: with chunks of 2048 (99-105 with 4096; 148-169 with 8192, whose buffers outgrow the caches); auto 462-485 ms
#: against 354-395; realistic_leo (chunks of an eighth of its 3298 samples) 31-39 ms against 25-30.
PIPELINE_CHUNK_NODES = 2048
#: Smallest chunk of a pipelined pass [nodes] (below it the per-chunk calls cost more than the overlap gives).
PIPELINE_MIN_NODES = 256
_PIPELINE = {"threads": 1}


def pipeline_threads() -> int:
    """Threads that make the next chunk's trajectory beside the filter (0: one core; :func:`single_core`)."""
    return _PIPELINE["threads"] if (os.cpu_count() or 1) > 1 else 0


def set_pipeline_threads(n: int) -> int:
    """0 where every core already runs a fit (the Monte Carlo's and the design's worker processes); returns the
    setting it replaces."""
    before, _PIPELINE["threads"] = _PIPELINE["threads"], int(n)
    return before


_POOLS: dict[int, object] = {}


def _pipeline_pool():
    """The thread that makes the trajectories, one per process: a child forked after a pipelined fit (a worker pool,
    a user's multiprocessing) has none of its parent's threads, so it starts its own rather than wait on a dead one
    (it waited forever: tested)."""
    from concurrent.futures import ThreadPoolExecutor

    pid = os.getpid()
    if pid not in _POOLS:
        _POOLS.clear()
        # the compiled calls (ctypes) release the GIL, so the trajectory runs beside the Jacobians and the filter
        _POOLS[pid] = ThreadPoolExecutor(max_workers=1, thread_name_prefix="calibopt-trajectory")
    return _POOLS[pid]


def _too_large(n_th: int, n_t0: int, n_resets: int):
    per_stop = (f" ({n_resets + 1} stops with {n_t0} loop-state unknowns each: the stops-only problem)"
                if n_resets else "")
    return ResourceError(f"least squares with {n_th} unknowns{per_stop} is more than the {_MAXTH} the compiled filter "
                         "takes; fly fewer stops, or set estimation.slews: model (no unknowns per stop)")


def check_reference_size(n: int, d: FilterDims, n_resets: int) -> None:
    """The numpy filter (no C compiler) holds every sample's matrices: refuse before allocating more than the
    memory limit (:func:`calibopt.guards.limit_bytes`)."""

    nz, n_th, n_t0 = d.nz, d.n_th, d.n_t0
    need = 8.0 * n * (3 * nz * nz + 2 * nz * n_th + 4 * n_th)
    limit = limit_bytes(None)
    if limit is not None and need > limit:
        raise ResourceError(f"least squares without a C compiler (the numpy filter) would need {need / 1e9:.1f} GB for "
                            f"{n:,} samples and {n_th} unknowns, more than the limit of {limit / 1e9:.1f} GB; install "
                            "gcc (the compiled filter streams), or estimate a shorter span of telemetry at a time")
    if n_th > 4 * _MAXTH:
        raise _too_large(n_th, n_t0, n_resets)


def _filter_py(F, Gam, Q, H, Pi, e0_meas, rec, r_w, P, M, deterministic):
    """The filter recursion in numpy (reference implementation; used without a C compiler)."""
    n, nz, n_th = Gam.shape
    m = np.zeros(nz)
    R = r_w * np.eye(2)
    idx = np.flatnonzero(rec)
    n_rec = idx.size
    w_e0 = np.empty((n_rec, 2))
    w_E = np.empty((n_rec, 2, n_th))
    S_all = np.empty((n_rec, 2, 2))
    k = 0
    if deterministic:
        # No process noise and a known initial covariance of zero: P stays 0, the
        # innovations are output errors, whitened by R alone.
        inv_sw = 1.0 / math.sqrt(r_w)
        for j in range(n):
            if rec[j]:
                w_e0[k] = inv_sw * e0_meas[k]
                w_E[k] = inv_sw * (H[j] @ M + Pi[j])
                S_all[k] = R
                k += 1
            M = F[j] @ M + Gam[j]
        return w_e0, w_E, S_all

    eye = np.eye(nz)
    for j in range(n):
        if rec[j]:
            Hj = H[j]
            PHt = P @ Hj.T
            S = Hj @ PHt + R
            L = np.linalg.cholesky(S)
            Linv = np.linalg.inv(L)
            e0 = e0_meas[k] - Hj @ m
            E = Hj @ M + Pi[j]
            w_e0[k] = Linv @ e0
            w_E[k] = Linv @ E
            S_all[k] = S
            K = PHt @ np.linalg.inv(S)
            m = m + K @ e0
            M = M - K @ E
            IKH = eye - K @ Hj
            P = IKH @ P @ IKH.T + K @ R @ K.T  # Joseph form: stays symmetric positive
            k += 1
        Fj = F[j]
        m = Fj @ m
        M = Fj @ M + Gam[j]
        P = Fj @ P @ Fj.T + Q[j]
    return w_e0, w_E, S_all


_MAXZ, _MAXTH = 16, 512

def filter_source(name: str) -> str:
    """A Kalman filter's C source (``codegen/c/<name>``: ``kalman.c``, one fit; ``kalman_lanes.c``, one fit per
    lane) with the node update and the matrices' assembly it shares (``kalman_node.c``, ``kalman_assemble.c``) and
    the compiled sizes' limits (:data:`_MAXZ` filter states, :data:`_MAXTH` unknowns) in place."""
    return (c_source(name).replace("@NODE@", c_source("kalman_node.c"))
            .replace("@ASSEMBLE@", c_source("kalman_assemble.c"))
            .replace("@MAXZ@", str(_MAXZ)).replace("@MAXTH@", str(_MAXTH)))


def fits_compiled(d: FilterDims) -> bool:
    """The problem's sizes are within the compiled filters' (:data:`_MAXZ`, :data:`_MAXTH`)."""
    return d.nz <= _MAXZ and d.n_th <= _MAXTH


@functools.cache
def _kalman_library(sizes: tuple[int, int, int, int] | None = None):
    """The compiled filter (cached like the simulator), or None without a C compiler (warned once).

    ``sizes = (nx, ne, npar, nz)``, the model's: ``co_kalman_fused`` is also compiled with them as constants, for any
    number of unknowns (other sizes take the general loops): measured on the 10 Hz hour (nz 6), 1.6x on the filter
    (23 ms per pass to 14). One library per model, not per problem (the unknowns' count as a constant too built one
    per number of stops, 5-13 s of gcc each, for no measurable speed).
    """

    src = filter_source("kalman.c")
    if sizes is not None:
        src = "".join(f"#define CO_FIX_{k} {v}\n" for k, v in zip(("NX", "NE", "NPAR", "NZ"), sizes)) + src
    try:
        return default_cache().library(src, {"co_kalman": ("liipppppppdppppp", "i"),
                                             "co_kalman_fused": ("lliiiiiiipppppppppLpplLppppppp", "l")},
                                    native=True)
    except CompilerUnavailable as exc:
        warn_once(f"calibopt: warning: {exc}; the estimator's Kalman filter runs in numpy (slower)")
        return None


def _filter_c(lib, F, Gam, Q, H, Pi, e0_meas, rec, r_w, P, M):
    n, nz, n_th = Gam.shape
    n_rec = int(np.count_nonzero(rec))
    w_e0 = np.empty((n_rec, 2))
    w_E = np.empty((n_rec, 2, n_th))
    S = np.empty((n_rec, 2, 2))
    arrs = [np.ascontiguousarray(a, dtype=float) for a in (F, Gam, Q, H, Pi, e0_meas, rec)]
    lib.co_kalman(n, nz, n_th, *map(as_ptr, arrs), float(r_w),
                  *map(as_ptr, (np.ascontiguousarray(P), np.ascontiguousarray(M), w_e0, w_E, S)))
    return w_e0, w_E, S
