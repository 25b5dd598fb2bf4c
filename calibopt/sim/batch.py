"""Monte Carlo at the machine's limit: the RK4 step compiled for W samples at once, noise drawn in C.

The CasADi-generated RK4 step (:mod:`calibopt.model.gyrocompass`) is compiled with its
floating-point type replaced by a GCC vector of ``W`` doubles, so one call advances
``W`` samples (one per lane; transcendental functions are applied per lane with libm, so
a lane's result does not depend on its neighbours). A C loop runs over time and over
groups of ``W`` samples, threaded with OpenMP.

Noise is generated inside the loop from a counter-based generator: every normal deviate
is a pure function of ``(seed, global sample index, stream, counter)`` (SplitMix64
hashing, Box-Muller), so results are bitwise identical for any thread count or batch
split (``sample_offset`` places a chunk in the campaign). The noise model and the generator
are those of :mod:`calibopt.sim.noise` (EHS white + Gauss-Markov + periodic per EHS sample,
gyro white rate noise and bias instability per step); :meth:`NoiseModel.generate` is the
same generator in NumPy (bitwise equal, tested), used by single flights.

Statistics are accumulated in the loop: per-window means of the outputs (e.g. the stop
averages of eps, mu, lam), the mean of the outputs over the last ``tail_steps`` steps
(the steady attitude error), the final state, and on request a decimated trace
(e.g. the telemetry rows) - never whole trajectories unless asked.
"""

from __future__ import annotations

import ctypes
import re
from dataclasses import dataclass
from functools import cache

import casadi as ca
import numpy as np

from calibopt.codegen import CompilerUnavailable, as_long_ptr, as_ptr, default_cache, warn_once
from calibopt.codegen.sources import c_source
from calibopt.errors import SolverError
from calibopt.model.gyrocompass import (
    OUTPUT_NAMES,
    PARAM_NAMES,
    Kinematics,
    Stabilisation,
    build_model,
    model_kinematics,
)
from calibopt.sim.noise import NoiseModel
from calibopt.sim.program import YawProgram
from calibopt.sim.simulator import Simulator

#: Samples per vector (lanes): 8 doubles, one AVX-512 register (gcc splits it on smaller ISAs).
LANES = 8

#: The SIMD lanes' header of the batched simulator (a str.format template): calibopt/codegen/c/batch_vector_header.c.
_VEC_HEADER = c_source("batch_vector_header.c")

#: The batched Monte Carlo driver (a str.format template): calibopt/codegen/c/batch_driver.c.
_DRIVER = c_source("batch_driver.c")

#: Windows per run at most (stop averages).
MAX_WINDOWS = 64


class _CoNoise(ctypes.Structure):
    _fields_ = [(name, ctypes.c_double) for name in (
        "ehs_white", "gm_sigma", "gm_a", "per_roll", "per_pitch", "ph_roll", "ph_pitch", "per_n", "per_u0", "w0",
        "t0", "gyro_sigma", "bias_gm_sigma", "bias_a", "bias_rw")] + [("m", ctypes.c_long)]


def _c_noise(noise: NoiseModel, dt_s: float, w0_rad_s: float, t0_s: float = 0.0) -> _CoNoise:
    """The generator's constants in C (:meth:`NoiseModel.discrete`, the same ones the NumPy twin uses)."""
    d = noise.discrete(dt_s, w0_rad_s, t0_s)
    return _CoNoise(*(getattr(d, name) for name, _ in _CoNoise._fields_))


def vector_code(fn: ca.Function | tuple[ca.Function, ...], lanes: int, mvec: int = 0) -> str:
    """C source of CasADi's code for the SX function ``fn`` (or several, one source) with ``casadi_real`` a vector
    of ``lanes`` doubles (one evaluation per lane; ``mvec`` as :func:`vector_source`). :class:`CompilerUnavailable`
    when the code has conditionals (no lane-wise form)."""
    # casadi_real is the code generator's own option; what C cannot do with a vector type (broadcast a
    # scalar constant on assignment, a ternary on a NULL input, a scalar default) is rewritten below.
    cg = ca.CodeGenerator("calibopt_vec.c", {"with_header": False, "verbose": False, "casadi_real": "co_vec"})
    fns = fn if isinstance(fn, tuple) else (fn,)
    for f in fns:
        cg.add(f)
    src = cg.dump()
    src = src.replace("#include <math.h>\n", "#include <math.h>\n" + _VEC_HEADER.format(w=lanes, mvec=mvec), 1)
    src = re.sub(r"arg\[(\d+)\]\? (arg\[\1\]\[\d+\]) : 0", r"\2", src)  # inputs are never NULL here
    src = re.sub(r"(\ba\d+)=(-?\d[0-9.]*(?:e[-+]?\d+)?);", r"\1=CO_B(\2);", src)  # constants: broadcast
    # default_in() returns casadi_real
    src = re.sub(r"(_default_in\(casadi_int i\) \{\s*switch \(i\) \{\s*default: return )0;", r"\1CO_B(0.0);", src)
    for i, f in enumerate(fns):
        body = src.split(f"static int casadi_f{i}(", 1)[1].split("\n}\n", 1)[0]
        if "?" in body:
            raise CompilerUnavailable(f"the generated {f.name()} has conditionals; no vector build")
    return src


def vector_math_lanes(lanes: int) -> int:
    """The ``mvec`` argument of :func:`vector_code` for ``lanes``: glibc's vector math where it fits the CPU."""
    return lanes if lanes == cpu_vector_width() and lanes in (4, 8) and _has_libmvec() else 0


def vector_source(step: ca.Function, lanes: int, mvec: int = 0) -> str:
    """C source: CasADi's code for ``step`` with ``casadi_real`` a vector of ``lanes`` doubles, and the driver.

    ``mvec`` = 8 or 4 calls glibc's vector math library (libmvec, AVX-512 or AVX2) for the
    transcendental functions; 0 applies libm per lane (portable, bitwise equal to the scalar code).
    """
    src = vector_code(step, lanes, mvec)
    nx, np_ = step.size1_in(0), step.size1_in(1)
    return src + _DRIVER.format(nx=nx, np=np_, nu=step.size1_in(2),
                                ny=step.size1_out(1), fname=step.name(), sz_arg=step.sz_arg(),
                                sz_res=step.sz_res(), sz_iw=step.sz_iw(), sz_w=step.sz_w(),
                                max_win=MAX_WINDOWS)


@cache
def cpu_vector_width() -> int:
    """Doubles per SIMD register this CPU has (8 with AVX-512F, 4 with AVX2, else 2)."""
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((ln for ln in f if ln.startswith("flags")), "").split()
    except OSError:
        flags = []
    return 8 if "avx512f" in flags else 4 if "avx2" in flags else 2


@cache
def _has_libmvec() -> bool:
    import glob

    patterns = ("/lib*/*/libmvec.so*", "/usr/lib*/*/libmvec.so*", "/lib*/libmvec.so*")
    return any(glob.glob(pattern) for pattern in patterns)


@cache
def _library(stabilisation: Stabilisation, lanes: int, vector_math: bool,
             kinematics: Kinematics = Kinematics.SMALL_ANGLE):
    mvec = vector_math_lanes(lanes) if vector_math else 0
    src = vector_source(build_model(stabilisation, kinematics).step, lanes, mvec)
    return default_cache().library(src, {"calibopt_mc": ("lluldpppslLllppppi", "i")}, native=True,
                                   libs=("-lmvec",) if mvec else ())


def forget_libraries() -> None:
    """Forget the Monte Carlo libraries this process loaded (the next run builds or finds them again)."""
    _library.cache_clear()


@dataclass(frozen=True)
class MonteCarloResult:
    """Per-sample statistics: ``window_mean (n, n_win, 3)`` of (eps, mu, lam), ``tail_mean (n, 6)``
    of :data:`OUTPUT_NAMES` over the last steps, ``x_final (n, nx)``, optional ``trace (n, n_tr, 6)``."""

    window_mean: np.ndarray
    tail_mean: np.ndarray
    x_final: np.ndarray
    trace: np.ndarray | None
    trace_every: int

    def tail(self, name: str) -> np.ndarray:
        return self.tail_mean[:, OUTPUT_NAMES.index(name)]


def run_monte_carlo(
    program: YawProgram,
    params: np.ndarray,
    x0: np.ndarray,
    noise: NoiseModel | None,
    seed: int,
    w0_rad_s: float,
    stabilisation: Stabilisation | str = Stabilisation.IDEAL,
    windows: list[tuple[int, int]] | None = None,
    tail_steps: int = 0,
    trace_every: int = 0,
    n_threads: int = 0,
    sample_offset: int = 0,
    lanes: int | None = None,
    vector_math: bool = True,
    kinematics: Kinematics | str | None = None,
) -> MonteCarloResult:
    """Fly ``n = len(params)`` samples of one yaw program with noise drawn in compiled code.

    ``windows``: ``[first, last)`` step ranges whose mean of (eps, mu, lam) is kept per sample;
    ``tail_steps``: the mean of all outputs over the last steps; ``trace_every > 0`` keeps the
    outputs every that many steps (from step 0). Sample ``i`` draws its noise as campaign sample
    ``sample_offset + i`` of ``seed``. ``lanes`` defaults to the CPU's SIMD width (at least 4);
    ``vector_math=False`` uses libm per lane (bitwise equal to :class:`Simulator`, slower). ``kinematics``: the
    on-board frame's (:class:`~calibopt.model.gyrocompass.Kinematics`; finite stabilisation).
    """
    lanes = lanes or max(4, cpu_vector_width())
    kin = model_kinematics(stabilisation, kinematics)
    try:
        lib = _library(Stabilisation(stabilisation), lanes, vector_math, kin)
    except CompilerUnavailable as exc:
        warn_once(f"calibopt: warning: {exc}; Monte Carlo on the CasADi virtual machine (much slower)")
        lib = None
    params = np.ascontiguousarray(np.atleast_2d(params), dtype=float)
    n = params.shape[0]
    if params.shape[1] != len(PARAM_NAMES):
        raise ValueError(f"params must have shape (n, {len(PARAM_NAMES)})")
    x0 = np.ascontiguousarray(np.broadcast_to(x0, (n, np.shape(x0)[-1])), dtype=float)
    windows = windows or []
    if len(windows) > MAX_WINDOWS:
        raise ValueError(f"at most {MAX_WINDOWS} windows")
    win = np.ascontiguousarray(np.array(windows, dtype=np.int64).reshape(-1, 2))
    if np.any(win[:, 1] <= win[:, 0]) or np.any(win < 0) or np.any(win > program.n_steps):
        raise ValueError("windows must be non-empty step ranges inside the program")
    u = np.ascontiguousarray(program.step_inputs())
    nx = x0.shape[1]
    wm = np.zeros((n, len(windows), 3))
    tm = np.zeros((n, len(OUTPUT_NAMES)))
    xf = np.zeros((n, nx))
    n_tr = -(-program.n_steps // trace_every) if trace_every > 0 else 0
    trace = np.zeros((n, n_tr, len(OUTPUT_NAMES))) if trace_every > 0 else None
    cn = _c_noise(noise, program.dt_s, w0_rad_s) if noise is not None and not noise.is_zero else None
    if lib is None:
        return _run_vm(program, params, x0, noise if cn is not None else None, seed, w0_rad_s, stabilisation, win,
                       tail_steps, trace_every, sample_offset, kin)
    status = lib.calibopt_mc(
        n, sample_offset, seed & 0xFFFFFFFFFFFFFFFF, program.n_steps, program.dt_s,
        as_ptr(x0), as_ptr(params), as_ptr(u), ctypes.byref(cn) if cn is not None else None, len(windows),
        as_long_ptr(win), tail_steps, trace_every, as_ptr(wm), as_ptr(tm), as_ptr(xf), as_ptr(trace), n_threads)
    if status:
        raise SolverError("the compiled Monte Carlo step reported an evaluation error")
    return MonteCarloResult(wm, tm, xf, trace, trace_every)


def _run_vm(program, params, x0, noise, seed, w0_rad_s, stabilisation, win, tail_steps, trace_every, offset,
            kinematics=None):
    """The same statistics from the CasADi virtual machine and the numpy generator (no C compiler)."""

    sim = Simulator(stabilisation, backend="vm", kinematics=kinematics)
    n = params.shape[0]
    wm, tm, xf, traces = np.zeros((n, len(win), 3)), np.zeros((n, len(OUTPUT_NAMES))), [], []
    for i in range(n):
        nz = None if noise is None else noise.generate(seed, offset + i, program.n_steps, program.dt_s, w0_rad_s)
        r = sim.run(program, params[i], x0[i], nz)
        for j, (a, b) in enumerate(win):
            wm[i, j] = r.y[a:b, 3:6].mean(axis=0)
        if tail_steps:
            tm[i] = r.y[-tail_steps:].mean(axis=0)
        xf.append(r.x_final)
        if trace_every > 0:
            traces.append(r.y[::trace_every])
    return MonteCarloResult(wm, tm, np.array(xf), np.array(traces) if trace_every > 0 else None, trace_every)
