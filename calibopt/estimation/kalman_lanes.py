"""The Kalman filter of :mod:`calibopt.estimation.kalman` for several fits on one grid at once, one fit per SIMD lane.

The lockstep's filter (:mod:`calibopt.estimation.lockstep`): kalman.c's node update and matrix assembly on vectors
(``codegen/c/kalman_lanes.c`` with ``kalman_node.c`` and ``kalman_assemble.c``, shared with the one-fit filter), so
each lane's rows are bitwise its fit's alone; each node's sample Jacobians made in the filter's loop, one fit per lane
(:func:`~calibopt.estimation.sample_lanes.node_lanes_library`), or read from each fit's buffers where the model has no
lane-wise form.
"""

from __future__ import annotations

import ctypes
import functools

import numpy as np

from calibopt.codegen import CompilerUnavailable, as_long_ptr, as_ptr, default_cache, ptr_array
from calibopt.errors import SolverError
from calibopt.estimation.kalman import (
    CHUNK_NODES,
    FilterDims,
    FilterNoise,
    RowFold,
    filter_inputs,
    filter_source,
    fits_compiled,
    initial_filter_state,
    reset_tangents,
)
from calibopt.estimation.sample_lanes import node_lanes_library
from calibopt.estimation.sample_map import jacobian_buffers
from calibopt.sim.batch import cpu_vector_width


@functools.cache
def _kalman_lanes_library(sizes: tuple[int, int, int, int], fused: bool = True):
    """The lane-wise filter compiled for the model's ``sizes = (nx, ne, npar, nz)`` and this CPU's lanes (any number
    of unknowns up to the compiled limit: one library per model, not per problem), or None without a C compiler:
    ``co_kalman_fused_lanes`` (``fused``: each node's Jacobians made in the loop by the model's ``co_jac_node``,
    :func:`~calibopt.estimation.sample_lanes.node_lanes_library`, passed as a pointer: the model compiled once, the
    filter once per model's sizes), else ``co_kalman_lanes`` (the fits' Jacobians from their buffers)."""
    src = ("".join(f"#define CO_FIX_{k} {v}\n" for k, v in zip(("NX", "NE", "NPAR", "NZ"), sizes))
           + ("" if fused else "#define CO_UNFUSED 1\n")
           + filter_source("kalman_lanes.c").replace("@LANES@", str(cpu_vector_width())))
    entry = ({"co_kalman_fused_lanes": ("llliiiiiiiPPlpPdpPpLpplLPPPPPPsPP", "l")} if fused else
             {"co_kalman_lanes": ("llliiiiiiiPPPPPPpPpLpplLPPPPPP", "l")})
    try:
        return default_cache().library(src, entry, native=True)
    except CompilerUnavailable:
        return None


def innovation_rows_lanes(fns, grids, xs, ps, e0s, param_map: np.ndarray, t0s, periodic: np.ndarray | None,
                          noise: FilterNoise, resets_list, drift_cols: list[int] | None, keep_rows: bool,
                          starts_list=None):
    """:func:`~calibopt.estimation.kalman.innovation_rows_streamed` with ``reduce`` of several fits on one grid at
    once (their trajectories ``xs`` given, innovations ``e0s``): one filter pass for all, one fit per SIMD lane, each
    node's Jacobians made in its loop (each lane's rows bitwise its fit's alone), each fit's rows folded into its own
    R factor. ``grids``: each fit's grid (one program on the same nodes, the same recorded readings; its own
    signals). Returns one :class:`~calibopt.estimation.linear_solve.ReducedRows` per fit, or None where the
    lane-wise filter does not serve (no compiler, sizes beyond the compiled filter's, more fits than lanes).

    With ``xs`` and ``e0s`` None, the trajectories are made in the same pass from ``starts_list`` (each fit's loop
    state at the first node and at every reset node): each node's state is the one the previous node's sample map
    gave (the Jacobians' own code: no separate trajectory pass), the innovations ``y - h0`` of it. Returns then
    ``(x, h0, rows)`` per fit (as :func:`calibopt.estimation.lockstep.trajectories` and this function give them), or
    None where the Jacobians are not made in the loop."""
    g0 = grids[0]
    nl = len(grids)
    n = g0.rec.size
    resets0 = resets_list[0]
    d = FilterDims.of(t0s[0], len(resets0), periodic, param_map.shape[1], noise)
    nx, n_t0, n_per, n_par, n_th, nz = d.nx, d.n_t0, d.n_per, d.n_par, d.n_th, d.nz
    if not fits_compiled(d) or fns.lib is None or nl > cpu_vector_width():
        return None
    ne = param_map.shape[0]
    # the node's Jacobians made in the filter's loop; else from each fit's buffers
    node = node_lanes_library(fns)
    own = xs is None
    if own and node is None:
        return None
    lib = _kalman_lanes_library((nx, ne, n_par, nz), fused=node is not None)
    if lib is None:
        return None
    if own:  # each fit's states (n + 1 nodes) and noise-free signals, made in the pass
        xs = [np.empty((n + 1, nx)) for _ in range(nl)]
        h0s = [np.empty((n, 2)) for _ in range(nl)]
        restart = [dict(zip((j for j, _ in resets0), st[1:])) for st in starts_list]
        for x, st in zip(xs, starts_list):
            x[0] = st[0]
    dcols, cfg, Tm, per, res_node = filter_inputs(noise, param_map, periodic, drift_cols, resets0)
    res_tan = [reset_tangents(r, nx, n_t0) for r in resets_list]
    recf = np.ascontiguousarray(g0.channels, dtype=float)
    e0c = [np.empty((1, 2))] * nl if own else [np.ascontiguousarray(e, dtype=float) for e in e0s]
    states = [initial_filter_state(d, noise, t0) for t0 in t0s]
    P = [np.ascontiguousarray(s[0]) for s in states]
    M = [np.ascontiguousarray(s[1]) for s in states]
    m = [np.zeros(nz) for _ in range(nl)]
    n_rec = int(np.count_nonzero(g0.rec))
    step = CHUNK_NODES
    w_e0 = [np.empty((n_rec, 2)) for _ in range(nl)]
    w_E_c = [np.empty((step, 2, n_th)) for _ in range(nl)]
    folds = [RowFold(n_rec, n_th, keep_rows) for _ in range(nl)]
    k = 0
    bounds = sorted(set(range(0, n, step)) | {j for j, _ in resets0}) + [n]
    ys = [np.ascontiguousarray(g.y, dtype=float) for g in grids]
    pcs = [np.ascontiguousarray(p, dtype=float) for p in ps]
    p_stride = pcs[0].shape[1] if pcs[0].ndim == 2 else 0
    for a, b in zip(bounds[:-1], bounds[1:]):
        U = g0.program_input(a, b)
        tail = (as_ptr(recf[a:b]), ptr_array([e[k:] for e in e0c]), as_ptr(Tm), as_long_ptr(dcols), as_ptr(per),
                as_ptr(cfg), len(resets0), as_long_ptr(res_node), ptr_array(res_tan), ptr_array(m), ptr_array(M),
                ptr_array(P), ptr_array([w[k:] for w in w_e0]), ptr_array(w_E_c))
        if node is not None:  # each node's Jacobians made in the filter's loop, one fit per lane
            Uc = np.ascontiguousarray(U, dtype=float)  # (views and this array held until the call returns)
            if own:  # the chunk's first state: the trajectory's restart at a reset node, else the one carried to it
                for x, rs in zip(xs, restart):
                    if a in rs:
                        x[a] = rs[a]
            X = [x[a:b + 1] for x in xs] if own else [x[a:b] for x in xs]
            Pp = [p[a:b] if p.ndim == 2 else p for p in pcs]
            Y = [y[a:b] for y in ys]
            H0 = [h[a:b] for h in h0s] if own else None
            rows = int(lib.co_kalman_fused_lanes(b - a, a, nl, nx, ne, n_par, n_per, n_t0, nz, n_th, ptr_array(X),
                                                 ptr_array(Pp), p_stride, as_ptr(Uc), ptr_array(Y), g0.h_s, *tail,
                                                 ctypes.cast(node.co_jac_node, ctypes.c_void_p),
                                                 ptr_array(X) if own else None, ptr_array(H0) if own else None))
        else:
            jbs = [jacobian_buffers(fns, x[a:b], p[a:b] if p.ndim == 2 else p, U, g.y[a:b], recf[a:b], g.h_s)
                   for g, x, p in zip(grids, xs, ps)]
            ptrs = [ptr_array([jb[key] for jb in jbs]) for key in ("Gx", "Gp", "Gn", "Hx", "Hp", "Qg")]
            rows = int(lib.co_kalman_lanes(b - a, a, nl, nx, ne, n_par, n_per, n_t0, nz, n_th, *ptrs, *tail))
        if rows == -3:
            raise AssertionError("the lane-wise filter was called with sizes it was not built for")
        if rows == -2:
            raise SolverError("the compiled estimation model reported an evaluation error (a non-finite state)")
        if rows < 0:
            raise MemoryError("the lane-wise Kalman filter could not allocate its work arrays")
        for fold, w, we in zip(folds, w_E_c, w_e0):
            fold.add(k, w[:rows], we[k:k + rows])
        k += rows
    assert k == n_rec
    n_data = int(np.count_nonzero(g0.measured))
    rows_out = [fold.reduced(we, n_data) for fold, we in zip(folds, w_e0)]
    return list(zip(xs, h0s, rows_out)) if own else rows_out
