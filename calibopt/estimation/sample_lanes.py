"""The sample map of several fits at once, one fit per SIMD lane: the lockstep's builders
(:mod:`calibopt.estimation.lockstep`).

A Monte Carlo's draws fly one program on one grid with one model: their reference trajectories are made in one pass
with the draws in the lanes (:func:`lanes_library`, :func:`reference_trajectories`), and the lane-wise Kalman filter
(:mod:`calibopt.estimation.kalman_lanes`) makes each node's sample Jacobians for all of them in its own loop
(:func:`node_lanes_library`), from the same expanded functions as the Jacobians over samples
(:attr:`calibopt.estimation.sample_map.SampleFunctions.vform`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from calibopt.codegen import CompilerUnavailable, as_ptr, default_cache
from calibopt.codegen.sources import c_source
from calibopt.errors import SolverError
from calibopt.estimation.sample_map import SampleFunctions, _step_chain, _with_cse
from calibopt.sim.batch import cpu_vector_width, vector_code, vector_math_lanes

#: The lane-wise trajectories' driver (a str.format template): calibopt/codegen/c/sample_map_lanes_driver.c.
_LANES_DRIVER = c_source("sample_map_lanes_driver.c")
_LANES: dict[str, Any] = {}


def lanes_library(fns: SampleFunctions):
    """The reference trajectories of several fits on one grid at once, one fit per SIMD lane (``co_ref_lanes``;
    built once per process and cached like the other libraries; glibc's vector math for sin and cos where the CPU
    has it), or None where there is no lane-wise form (no compiler, a model with conditionals). Built on first use
    only: a single fit never needs it."""
    lanes = cpu_vector_width()
    mv = vector_math_lanes(lanes)
    key = fns.ref.name()
    if key not in _LANES:
        lib = None
        if fns.lib is not None:
            fx = _with_cse(fns.ref.expand(), f"{fns.ref.name()}_lanes")
            try:
                src = vector_code(fx, lanes, mv) + _LANES_DRIVER.format(
                    nx=fx.nnz_in(0), np=fx.nnz_in(1), nu=fx.nnz_in(2), fname=fx.name(), sz_arg=fx.sz_arg(),
                    sz_res=fx.sz_res(), sz_iw=fx.sz_iw(), sz_w=fx.sz_w())
                lib = default_cache().library(src, {"co_ref_lanes": ("llppllpppdpp", "i")}, native=True,
                                              libs=("-lmvec",) if mv else ())
            except CompilerUnavailable:
                lib = None
        _LANES[key] = lib
    return _LANES[key]


def lane_width() -> int:
    """Fits per call of :func:`reference_trajectories` (the CPU's doubles per SIMD register)."""
    return cpu_vector_width()


def reference_trajectories(lib, x0: np.ndarray, p: np.ndarray, U: np.ndarray, y: np.ndarray, rec: np.ndarray,
                           h: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`reference_trajectory` of ``L <= lane_width()`` fits on one grid in one pass (``lib``:
    :func:`lanes_library`): starts ``x0`` ``(L, nx)``, parameters ``p`` ``(L, n_par)`` or per sample
    ``(L, N, n_par)``, signals ``y`` and per-reading recorded flags ``rec`` ``(L, N, 2)``; the program input ``U``
    ``(N, nu)`` common. Returns states ``(L, N+1, nx)`` and noise-free signals ``(L, N, 2)``."""
    nl, nx = x0.shape
    n = U.shape[0]
    x = np.empty((nl, n + 1, nx))
    h0 = np.empty((nl, n, 2))
    x0c, pc, Uc, yc, rc = (np.ascontiguousarray(a, dtype=float) for a in (x0, p, U, y, rec))
    p_lane = pc[0].size
    p_stride = pc.shape[2] if pc.ndim == 3 else 0
    if lib.co_ref_lanes(n, nl, as_ptr(x0c), as_ptr(pc), p_lane, p_stride, as_ptr(Uc), as_ptr(yc), as_ptr(rc), h,
                        as_ptr(x), as_ptr(h0)):
        raise SolverError("the compiled estimation model reported an evaluation error (a non-finite state)")
    return x, h0


_NODE_LANES = c_source("sample_map_node_lanes.c")
_NODE_LANES_STEPWISE = c_source("sample_map_node_lanes_stepwise.c")


def node_lanes_source(fns: SampleFunctions) -> str:
    """C source of ``co_jac_node``: the sample Jacobians of one node for several fits at once, one fit per lane, from
    the functions the lane-wise Jacobians were compiled from (``fns.vform``: the whole sample, or step by step): for
    the Kalman filter that makes each node's Jacobians in its own loop
    (:func:`calibopt.estimation.kalman_lanes.innovation_rows_lanes`). :class:`CompilerUnavailable` where there is no
    lane-wise form."""
    vf = fns.vform
    if vf is None:
        raise CompilerUnavailable(f"{fns.jac.name()} has no lane-wise form")
    lanes = cpu_vector_width()
    mvec = vector_math_lanes(lanes)
    if vf.whole is not None:
        fn = vf.whole
        return vector_code(fn, lanes, mvec) + _NODE_LANES.format(
            nx=fn.nnz_in(0), np=fn.nnz_in(1), nu=fn.nnz_in(2), fname=fn.name(), sz_arg=fn.sz_arg(),
            sz_res=fn.sz_res(), sz_iw=fn.sz_iw(), sz_w=fn.sz_w())
    fs, fg = vf.step, vf.sig
    return vector_code((fg, fs), lanes, mvec) + _NODE_LANES_STEPWISE.format(
        nx=fs.nnz_in(0), ne=fs.size2_out(2), np=fs.nnz_in(1), nu=fs.nnz_in(2), nsub=fns.n_sub, chain=_step_chain(fs),
        sig=fg.name(), step=fs.name(), sig_arg=fg.sz_arg(), sig_res=fg.sz_res(), step_arg=fs.sz_arg(),
        step_res=fs.sz_res(), iw=max(fg.sz_iw(), fs.sz_iw()), w=max(fg.sz_w(), fs.sz_w()))


_NODE_LIBS: dict[str, Any] = {}


def node_lanes_library(fns: SampleFunctions):
    """``co_jac_node`` (:func:`node_lanes_source`) compiled (cached like the other libraries), or None where there is
    no lane-wise form: the Jacobians the lane-wise Kalman filter makes node by node."""
    key = fns.jac.name()
    if key not in _NODE_LIBS:
        lib = None
        if fns.vform is not None:
            mvec = vector_math_lanes(cpu_vector_width())
            try:
                lib = default_cache().library(node_lanes_source(fns), {}, native=True,
                                              libs=("-lmvec",) if mvec else ())
            except CompilerUnavailable:
                lib = None
        _NODE_LIBS[key] = lib
    return _NODE_LIBS[key]
