"""The estimator's view of the closed loop: one Earth-sensor sample of the simulator's RK4 model.

Between two EHS samples the on-board loop integrates the nonlinear model of
:mod:`calibopt.model.gyrocompass` with the reading's error held (``n_sub`` RK4 steps
of the simulator's own step function, so a noise-free telemetry file is reproduced
to rounding). Two forms of the same sample map are used:

* **input-driven** (the sample is recorded): the EHS error that drove the loop is
  known from the telemetry, ``n_ehs = y - h0(x, p)`` with ``y = (eps, mu)`` recorded
  and ``h0`` the noise-free signals of eq. (9)/(10). The loop's response to sensor
  noise is then known exactly; only gyro noise is process noise;
* **closed-loop** (the sample is missing: a gap, a NaN row, decimated telemetry):
  ``n_ehs`` is unknown and enters as process noise through ``dx+/dn_ehs``.

``sample_jacobians`` gives, at a point of the reference trajectory, the value and
CasADi's exact Jacobians of the sample map and of ``h0`` with respect to state,
the 14 instrument errors (:data:`ERROR_NAMES`; with finite stabilisation also the loop's two parameters,
:func:`~calibopt.model.gyrocompass.estimable_names`) and the EHS noise, and the gyro-noise
covariance ``sum_i J_i J_i^T`` for unit white rate noise per RK4 step.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from typing import Any

import casadi as ca
import numpy as np

from calibopt.codegen import CompilerUnavailable, as_ptr, default_cache, ptr_array, warn_once
from calibopt.codegen.sources import c_source
from calibopt.errors import SolverError
from calibopt.model.gyrocompass import (
    N_PROGRAM_INPUTS,
    OUTPUT_NAMES,
    PARAM_INDEX,
    PARAM_NAMES,
    Kinematics,
    Stabilisation,
    build_model,
    estimable_names,
    model_kinematics,
    model_tag,
)
from calibopt.sim.batch import cpu_vector_width, vector_code, vector_math_lanes

_EPS, _MU = OUTPUT_NAMES.index("eps"), OUTPUT_NAMES.index("mu")


@dataclass(frozen=True)
class SampleFunctions:
    """``ref(x, p, U, y, r, h) -> (x_next, h0)`` and ``jac(x, p, U, y, r, h) -> (...)`` for one sample.

    ``U`` holds the RK4 program input of the ``n_sub`` steps (:data:`PROGRAM_INPUT_NAMES` per step), ``h`` is the
    RK4 step [s], ``r`` the recorded flags of the sample's two readings (eps, mu): 1 for a recorded one (it drove
    the loop as recorded: input-driven), 0 for a missing one (its loop input is the model's noise-free reading).
    ``jac`` returns ``x_next, h0, Hx, Hp, Gx, Gp, Gn, Qg`` (``Hp``/``Gp`` over
    :data:`ERROR_NAMES`; ``Gn`` over the two EHS noise inputs; ``Qg`` for unit per-step
    gyro rate noise).
    """

    stabilisation: Stabilisation
    n_sub: int
    nx: int
    ref: ca.Function
    jac: ca.Function
    lib: Any = None  # compiled loops (ctypes), or None: the CasADi virtual machine is used
    #: the Jacobians of several samples at once, one per SIMD lane (ctypes, :func:`_vector_library`), or None
    vlib: Any = None
    #: the parameters (:data:`PARAM_NAMES`) the ``Hp``/``Gp`` columns are taken with respect to, in order
    columns: tuple[str, ...] = ()
    #: the expanded functions ``vlib`` was compiled from (:class:`VectorForm`), or None without ``vlib``; the
    #: lockstep's node Jacobians compile the same ones (:func:`node_lanes_source`)
    vform: VectorForm | None = None


@dataclass(frozen=True)
class VectorForm:
    """The lane-wise form of a sample's Jacobians: the whole sample expanded with its common subexpressions merged
    (``whole``), or, beyond :data:`VECTOR_MAX_INSTRUCTIONS`, one RK4 step's Jacobians and the signals (``step``,
    ``sig``), chained in C (``n_sub`` steps)."""

    whole: ca.Function | None = None
    step: ca.Function | None = None
    sig: ca.Function | None = None


def _tag(stabilisation: Stabilisation, columns: tuple[str, ...]) -> str:
    """Function-name suffix of a column set ("" for all the estimable parameters)."""
    if columns == estimable_names(stabilisation):
        return ""
    import hashlib

    return "_" + hashlib.sha1(",".join(columns).encode()).hexdigest()[:8]


def _step_symbols(stabilisation: Stabilisation, kinematics: Kinematics):
    """The symbols of one RK4 step and the step itself: ``(model, x, p, u, h, n_ehs, n_gyro, x+)``."""
    model = build_model(stabilisation, kinematics)
    x = ca.SX.sym("x", model.nx)
    p = ca.SX.sym("p", len(PARAM_NAMES))
    u = ca.SX.sym("u", N_PROGRAM_INPUTS)
    h = ca.SX.sym("h")
    n_ehs = ca.SX.sym("n_ehs", 2)
    n_gyro = ca.SX.sym("n_gyro", 3)
    xn, _ = model.step(x, p, u, ca.vertcat(n_ehs, n_gyro), h)
    return model, x, p, u, h, n_ehs, n_gyro, xn


@cache
def _step_jacobian(stabilisation: Stabilisation, columns: tuple[str, ...], kinematics: Kinematics) -> ca.Function:
    """One RK4 step and its exact Jacobians: ``(x, p, u, n_ehs, n_gyro, h) -> (x+, Jx, Jp, Jn, Jg)``, ``Jp`` with
    respect to ``columns`` (only what the estimate needs: the fewer columns, the less work per sample)."""
    model, x, p, u, h, n_ehs, n_gyro, xn = _step_symbols(stabilisation, kinematics)
    errs = ca.vertcat(*(p[PARAM_INDEX[c]] for c in columns))
    # one Jacobian with respect to everything, split afterwards: the four blocks share their sweeps (3,500
    # instructions per step for the combination keys against 9,000 as four separate Jacobians, measured)
    J = ca.jacobian(xn, ca.vertcat(x, errs, n_ehs, n_gyro))
    nx, ne = x.numel(), errs.numel()
    blocks = ca.horzsplit(J, [0, nx, nx + ne, nx + ne + 2, nx + ne + 5])
    return ca.Function(f"co_step_jac_{model_tag(stabilisation, kinematics)}{_tag(stabilisation, columns)}",
                       [x, p, u, n_ehs, n_gyro, h], [xn, *blocks], {"cse": True})


@cache
def _plain(stabilisation: Stabilisation, kinematics: Kinematics) -> tuple[ca.Function, ca.Function]:
    """One RK4 step ``(x, p, u, n_ehs, n_gyro, h) -> x+`` and the signals ``(x, p, psi) -> h0``, without
    Jacobians: the reference trajectory's (a CasADi call node evaluates every output of the function it calls,
    so the reference must not call the Jacobian functions)."""
    model, x, p, u, h, n_ehs, n_gyro, xn = _step_symbols(stabilisation, kinematics)
    psi = ca.SX.sym("psi")
    y = model.outputs(x, p, psi, ca.SX.zeros(5))
    tag = model_tag(stabilisation, kinematics)
    return (ca.Function(f"co_step_{tag}", [x, p, u, n_ehs, n_gyro, h], [xn]),
            ca.Function(f"co_signals0_{tag}", [x, p, psi], [ca.vertcat(y[_EPS], y[_MU])]))


@cache
def _signals(stabilisation: Stabilisation, columns: tuple[str, ...], kinematics: Kinematics) -> ca.Function:
    """Noise-free signals ``h0 = (eps, mu)`` and their Jacobians: ``(x, p, psi) -> (h0, Hx, Hp)``."""
    model = build_model(stabilisation, kinematics)
    x = ca.SX.sym("x", model.nx)
    p = ca.SX.sym("p", len(PARAM_NAMES))
    psi = ca.SX.sym("psi")
    y = model.outputs(x, p, psi, ca.SX.zeros(5))
    h0 = ca.vertcat(y[_EPS], y[_MU])
    errs = ca.vertcat(*(p[PARAM_INDEX[c]] for c in columns))
    J = ca.jacobian(h0, ca.vertcat(x, errs))  # one Jacobian, split (shared sweeps)
    hx, hp = ca.horzsplit(J, [0, x.numel(), x.numel() + errs.numel()])
    return ca.Function(f"co_signals_{model_tag(stabilisation, kinematics)}{_tag(stabilisation, columns)}", [x, p, psi],
                       [h0, hx, hp], {"cse": True})


def sample_functions(stabilisation: Stabilisation | str, n_sub: int,
                     columns: tuple[str, ...] | None = None,
                     kinematics: Kinematics | str | None = None) -> SampleFunctions:
    """Build (once per process) and compile the sample map of ``n_sub`` RK4 steps.

    The Jacobians of the sample are chained from the exact one-step Jacobians
    (``Gx = J_n ... J_1`` and so on), so the generated code stays one step long. ``columns``: the
    parameters of ``Hp``/``Gp`` (default: every estimable one, :func:`estimable_names`); ``kinematics``: the
    on-board frame's (finite stabilisation).
    """
    stab = Stabilisation(stabilisation)
    kin = model_kinematics(stab, kinematics)
    return _sample_functions(stab, n_sub, tuple(columns) if columns else estimable_names(stab), kin)


@cache
def _sample_functions(stab: Stabilisation, n_sub: int, columns: tuple[str, ...], kin: Kinematics) -> SampleFunctions:
    tag = _tag(stab, columns)
    step, sig = _step_jacobian(stab, columns, kin), _signals(stab, columns, kin)
    mtag = model_tag(stab, kin)
    nx = build_model(stab, kin).nx
    x = ca.MX.sym("x", nx)
    p = ca.MX.sym("p", len(PARAM_NAMES))
    nu = N_PROGRAM_INPUTS
    u = ca.MX.sym("U", nu * n_sub)
    h = ca.MX.sym("h")
    y = ca.MX.sym("y", 2)
    r = ca.MX.sym("r", 2)
    h0, hx, hp = sig(x, p, u[0])
    n_in = r * (y - h0)
    zero3 = ca.MX.zeros(3)
    xk = x
    gx = ca.MX.eye(nx)
    gp = ca.MX.zeros(nx, len(columns))
    gn = ca.MX.zeros(nx, 2)
    qg = ca.MX.zeros(nx, nx)
    for i in range(n_sub):
        xk, jx, jp, jn, jg = step(xk, p, u[nu * i: nu * i + nu], n_in, zero3, h)
        gx = jx @ gx
        gp = jx @ gp + jp
        gn = jx @ gn + jn
        qg = jx @ qg @ jx.T + jg @ jg.T
    names_in = ["x", "p", "U", "y", "r", "h"]
    # ref: the state only (no Jacobians), for the sequential reference trajectory
    step0, sig0 = _plain(stab, kin)
    h00 = sig0(x, p, u[0])
    n_in0 = r * (y - h00)
    xr = x
    for i in range(n_sub):
        xr = step0(xr, p, u[nu * i: nu * i + nu], n_in0, zero3, h)
    ref = ca.Function(f"co_sample_ref_{mtag}_{n_sub}{tag}", [x, p, u, y, r, h],
                      [ca.densify(xr), ca.densify(h00)], names_in, ["x_next", "h0"])
    jac = ca.Function(f"co_sample_jac_{mtag}_{n_sub}{tag}", [x, p, u, y, r, h],
                      [ca.densify(e) for e in (xk, h0, hx, hp, gx, gp, gn, qg)],
                      names_in, list(JAC_OUTPUTS))
    lib = vlib = None
    try:
        lib = _loop_library(ref, jac)
    except CompilerUnavailable as exc:
        warn_once(f"calibopt: warning: {exc}; the estimator's model runs on the CasADi virtual machine (slower)")
    vform = None
    if lib is not None:
        try:
            vform = VectorForm(whole=_whole_sample_form(jac))
            vlib = _vector_library(vform.whole)
        except CompilerUnavailable:  # too large to expand over the sample: lane-wise one RK4 step at a time
            try:
                vform = VectorForm(step=_with_cse(step.expand(), f"co_vstep_{mtag}{tag}", dense=True),
                                   sig=_with_cse(sig.expand(), f"co_vsig_{mtag}{tag}", dense=True))
                vlib = _stepwise_vector_library(vform.step, vform.sig, n_sub)
            except CompilerUnavailable:  # no lane-wise form of this model: the scalar loops serve
                vlib = vform = None
    return SampleFunctions(stab, n_sub, nx, ref, jac, lib, columns=columns, vlib=vlib, vform=vform)


#: Outputs of the sample Jacobian function, in order.
JAC_OUTPUTS = ("x_next", "h0", "Hx", "Hp", "Gx", "Gp", "Gn", "Qg")

#: The sample map's loop driver (a str.format template): calibopt/codegen/c/sample_map_loop_driver.c.
_LOOP_DRIVER = c_source("sample_map_loop_driver.c")


def _with_cse(fx: ca.Function, name: str, dense: bool = False) -> ca.Function:
    """The SX function ``fx`` (an expanded one) with its common subexpressions merged (across the RK4 steps it
    chains); ``dense``: its outputs full matrices (drivers that index them column-major)."""
    sx_in = fx.sx_in()
    out = fx.call(sx_in)
    return ca.Function(name, sx_in, [ca.densify(o) for o in out] if dense else out, {"cse": True})


def _loop_library(ref: ca.Function, jac: ca.Function):
    """Compile ``ref`` and ``jac`` with C loops over the samples (cached); ctypes handle.

    ``ref`` is compiled expanded to scalar operations with common subexpressions merged across its RK4 steps
    (what depends on the parameters only is computed once per sample: 2,954 instructions per realistic_leo
    sample against 3,750 as five calls of the step).
    """
    ref = _with_cse(ref.expand(), ref.name())
    cg = ca.CodeGenerator("co_estimation.c", {"with_header": False, "verbose": False})
    cg.add(ref)
    cg.add(jac)
    sizes = ", ".join(str(jac.nnz_out(i)) for i in range(jac.n_out()))
    src = cg.dump() + _LOOP_DRIVER.format(
        nx=ref.size1_in(0), nu=ref.size1_in(2), ref=ref.name(), jac=jac.name(), sizes=sizes,
        ref_arg=ref.sz_arg(), ref_res=ref.sz_res(), ref_iw=ref.sz_iw(), ref_w=ref.sz_w(),
        jac_arg=jac.sz_arg(), jac_res=jac.sz_res(), jac_iw=jac.sz_iw(), jac_w=jac.sz_w())
    return default_cache().library(src, {"co_ref_loop": ("lpplpppdpp", "i"), "co_jac_loop": ("lpplpppdP", "i"),
                                         "co_jac_seq": ("lpplpppdP", "i")})


#: The lane-wise Jacobians' driver (a str.format template): calibopt/codegen/c/sample_map_vector_driver.c.
_VECTOR_DRIVER = c_source("sample_map_vector_driver.c")


#: Largest expanded sample Jacobian built lane-wise: gcc's time grows faster than the code (measured with -O3
#: -march=native: 19,000 instructions 3.3 s, 27,000 5.9 s, 99,000 (the finite loop, 5 RK4 steps per sample) 75 s);
#: beyond it the scalar loop serves.
VECTOR_MAX_INSTRUCTIONS = 32000


def _whole_sample_form(jac: ca.Function) -> ca.Function:
    """The sample Jacobians ``jac`` expanded to scalar operations, common subexpressions merged (``VectorForm.whole``);
    :class:`CompilerUnavailable` beyond :data:`VECTOR_MAX_INSTRUCTIONS`."""
    fx = jac.expand()
    if fx.n_instructions() > VECTOR_MAX_INSTRUCTIONS:
        raise CompilerUnavailable(f"{jac.name()} has {fx.n_instructions()} instructions expanded; no vector build")
    return _with_cse(fx, f"{jac.name()}_vec")


def _vector_library(fn: ca.Function):
    """The sample Jacobians (``fn``: :func:`_whole_sample_form`) compiled with ``casadi_real`` a vector of
    doubles, one sample per lane (:func:`calibopt.sim.batch.vector_code`; glibc's vector math for sin and cos
    where the CPU has it, built for this CPU). :class:`CompilerUnavailable` where there is no lane-wise form.

    Measured on the realistic_leo fit (3298 samples of 5 RK4 steps, AVX-512): 2.9 ms for the Jacobians against
    18.2 ms for the scalar loop, which made the trajectory too; with the trajectory (5.6 ms) 2.2x per pass.
    """
    lanes = cpu_vector_width()
    mvec = vector_math_lanes(lanes)
    sizes = [fn.nnz_out(i) for i in range(fn.n_out())]
    src = vector_code(fn, lanes, mvec) + _VECTOR_DRIVER.format(
        sizes=", ".join(map(str, sizes)), nx=fn.nnz_in(0), np=fn.nnz_in(1), nu=fn.nnz_in(2),
        **{f"s{i}": v for i, v in enumerate(sizes)}, fname=fn.name(), sz_arg=fn.sz_arg(), sz_res=fn.sz_res(),
        sz_iw=fn.sz_iw(), sz_w=fn.sz_w())
    return default_cache().library(src, {"co_jac_vec": ("lpplpppdP", "i")}, native=True,
                                   libs=("-lmvec",) if mvec else ())


#: The stepwise lane-wise Jacobians' driver (a str.format template): calibopt/codegen/c/sample_map_stepwise_driver.c.
_STEPWISE_DRIVER = c_source("sample_map_stepwise_driver.c")


#: A sample's Jacobians chained step by step on vectors (a str.format template):
#: calibopt/codegen/c/sample_map_step_chain.c.
_STEP_CHAIN = c_source("sample_map_step_chain.c")


def _step_chain(fs: ca.Function) -> str:
    """``co_chain`` (and ``co_vmm``) for the one-step Jacobian function ``fs`` (:func:`_stepwise_vector_library`)."""
    return _STEP_CHAIN.format(step=fs.name(), step_arg=fs.sz_arg(), step_res=fs.sz_res())


def _stepwise_vector_library(fs: ca.Function, fg: ca.Function, n_sub: int):
    """The sample Jacobians lane-wise (one sample per lane) with the RK4 steps chained in C: the model's one-step
    Jacobians (``fs``, :func:`_step_jacobian` expanded) and its signals (``fg``) compiled with ``casadi_real`` a vector,
    the products ``Gx = J_n ... J_1`` etc. written out in the driver. For models whose whole-sample expansion is
    beyond :data:`VECTOR_MAX_INSTRUCTIONS` (the finite loop: 99,000 instructions, 75 s of gcc): one step of it
    is 11,700 (a few seconds). :class:`CompilerUnavailable` where there is no lane-wise form."""
    lanes = cpu_vector_width()
    mvec = vector_math_lanes(lanes)
    nx, ne = fs.nnz_in(0), fs.size2_out(2)
    src = vector_code((fg, fs), lanes, mvec) + _STEPWISE_DRIVER.format(
        nx=nx, ne=ne, np=fs.nnz_in(1), nu=fs.nnz_in(2), nsub=n_sub, chain=_step_chain(fs),
        sizes=", ".join(map(str, (nx, 2, 2 * nx, 2 * ne, nx * nx, nx * ne, nx * 2, nx * nx))),
        sig=fg.name(), step=fs.name(), sig_arg=fg.sz_arg(), sig_res=fg.sz_res(), step_arg=fs.sz_arg(),
        step_res=fs.sz_res(), iw=max(fg.sz_iw(), fs.sz_iw()), w=max(fg.sz_w(), fs.sz_w()))
    return default_cache().library(src, {"co_jac_vec": ("lpplpppdP", "i")}, native=True,
                                   libs=("-lmvec",) if mvec else ())


def reference_trajectory(fns: SampleFunctions, x0: np.ndarray, p: np.ndarray, U: np.ndarray, y: np.ndarray,
                         rec: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Propagate the sample map from ``x0``: states ``(N+1, nx)`` and noise-free signals ``(N, 2)``.

    ``p``: the parameters, one vector or one per sample ``(N, n_par)`` (gains that change from stop to stop).
    """
    n = U.shape[0]
    x = np.empty((n + 1, fns.nx))
    recf = channel_flags(rec)
    if fns.lib is not None:
        h0 = np.empty((n, 2))
        x0c, pc, Uc, yc = (np.ascontiguousarray(a, dtype=float) for a in (x0, p, U, y))
        status = fns.lib.co_ref_loop(n, as_ptr(x0c), as_ptr(pc), _stride(pc), as_ptr(Uc), as_ptr(yc), as_ptr(recf),
                                     h, as_ptr(x), as_ptr(h0))
        if status:
            raise SolverError("the compiled estimation model reported an evaluation error (a non-finite state)")
        return x, h0
    x[0] = x0
    xs, hs = _fold(fns, n)(x0, p.T if p.ndim == 2 else p, U.T, y.T, recf.T, h)
    x[1:] = np.array(xs).T
    return x, np.array(hs).T


def channel_flags(rec: np.ndarray) -> np.ndarray:
    """``(N, 2)`` float flags of the recorded readings (eps, mu) per sample, C-contiguous, from per-sample flags
    ``(N,)`` (both readings) or per-reading flags ``(N, 2)`` (a row with one of them recorded)."""
    r = np.asarray(rec, dtype=float)
    if r.ndim == 1:
        r = np.repeat(r[:, None], 2, axis=1)
    return np.ascontiguousarray(r)


def _stride(p: np.ndarray) -> int:
    """Doubles between the parameter vectors of consecutive samples: 0 for one vector for all."""
    return p.shape[1] if p.ndim == 2 else 0


_FOLDS: dict[tuple[str, int], ca.Function] = {}


def _fold(fns: SampleFunctions, n: int) -> ca.Function:
    """``mapaccum`` of the compiled sample map over ``n`` samples (the state is accumulated)."""
    key = (fns.ref.name(), n)
    if key not in _FOLDS:
        if len(_FOLDS) > 16:
            _FOLDS.clear()
        _FOLDS[key] = fns.ref.mapaccum("co_ref_fold", n, [0], [0])
    return _FOLDS[key]


def jacobian_buffers(fns: SampleFunctions, x: np.ndarray, p: np.ndarray, U: np.ndarray, y: np.ndarray,
                     rec: np.ndarray, h: float) -> dict[str, np.ndarray]:
    """The compiled Jacobians of samples ``0 .. N-1`` at states ``x[:N]`` as the generated code writes them:
    ``(N, cols, rows)`` (column-major per sample). Needs the compiled library (``fns.lib``)."""
    n = U.shape[0]
    bufs = {k: np.empty((n, c, r)) for k, (r, c) in _jac_shapes(fns).items()}
    ptrs = ptr_array([bufs[k] for k in JAC_OUTPUTS])
    recf = channel_flags(rec)
    xc, pc, Uc, yc = (np.ascontiguousarray(a, dtype=float) for a in (x[:n], p, U, y))
    loop = fns.vlib.co_jac_vec if fns.vlib is not None else fns.lib.co_jac_loop
    status = loop(n, as_ptr(xc), as_ptr(pc), _stride(pc), as_ptr(Uc), as_ptr(yc), as_ptr(recf), h, ptrs)
    if status:
        raise SolverError("the compiled estimation model reported an evaluation error (a non-finite state)")
    return bufs


def jacobian_buffers_along(fns: SampleFunctions, x0: np.ndarray, p: np.ndarray, U: np.ndarray, y: np.ndarray,
                           rec: np.ndarray, h: float) -> dict[str, np.ndarray]:
    """:func:`jacobian_buffers` along the trajectory they make from ``x0`` (``x_next`` of each sample is the next
    one's state): the reference trajectory and its Jacobians in one pass. With the lane-wise library the trajectory
    is made first (:func:`reference_trajectory`), then its Jacobians several samples at a time; ``x_next`` is the
    trajectory's."""
    n = U.shape[0]
    if fns.vlib is not None:
        xs, _ = reference_trajectory(fns, x0, p, U, y, rec, h)
        bufs = jacobian_buffers(fns, xs, p, U, y, rec, h)
        bufs["x_next"][:, 0, :] = xs[1:]
        return bufs
    bufs = {k: np.empty((n, c, r)) for k, (r, c) in _jac_shapes(fns).items()}
    ptrs = ptr_array([bufs[k] for k in JAC_OUTPUTS])
    recf = channel_flags(rec)
    xc, pc, Uc, yc = (np.ascontiguousarray(a, dtype=float) for a in (x0, p, U, y))
    if fns.lib.co_jac_seq(n, as_ptr(xc), as_ptr(pc), _stride(pc), as_ptr(Uc), as_ptr(yc), as_ptr(recf), h, ptrs):
        raise SolverError("the compiled estimation model reported an evaluation error (a non-finite state)")
    return bufs


def _jac_shapes(fns: SampleFunctions) -> dict[str, tuple[int, int]]:
    nx, ne = fns.nx, len(fns.columns)
    return {"x_next": (nx, 1), "h0": (2, 1), "Hx": (2, nx), "Hp": (2, ne), "Gx": (nx, nx), "Gp": (nx, ne),
            "Gn": (nx, 2), "Qg": (nx, nx)}


def jacobians_along(fns: SampleFunctions, x: np.ndarray, p: np.ndarray, U: np.ndarray, y: np.ndarray,
                    rec: np.ndarray, h: float) -> dict[str, np.ndarray]:
    """Jacobians of every sample at states ``x[:N]`` (arrays with the sample index first)."""
    n = U.shape[0]
    nx = fns.nx
    ne = len(fns.columns)
    recf = channel_flags(rec)
    if fns.lib is not None:
        out_c = {k: v.transpose(0, 2, 1) for k, v in jacobian_buffers(fns, x, p, U, y, rec, h).items()}
        out_c["x_next"], out_c["h0"] = out_c["x_next"][:, :, 0], out_c["h0"][:, :, 0]
        return out_c
    out = fns.jac.map(n)(x[:n].T, p.T if p.ndim == 2 else p, U.T, y.T, recf.T, h)

    def stack(m: ca.DM, rows: int, cols: int) -> np.ndarray:
        # map concatenates the per-sample results horizontally: (rows, n * cols)
        return np.array(m).reshape(rows, n, cols).transpose(1, 0, 2)

    return {
        "x_next": np.array(out[0]).T,
        "h0": np.array(out[1]).T,
        "Hx": stack(out[2], 2, nx),
        "Hp": stack(out[3], 2, ne),
        "Gx": stack(out[4], nx, nx),
        "Gp": stack(out[5], nx, ne),
        "Gn": stack(out[6], nx, 2),
        "Qg": stack(out[7], nx, nx),
    }
