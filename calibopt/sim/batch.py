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

#: Samples per vector (lanes): 8 doubles, one AVX-512 register (gcc splits it on smaller ISAs).
LANES = 8

_VEC_HEADER = r"""
/* ---- calibopt: casadi_real is a vector of CO_W doubles (one Monte Carlo sample per lane) ---- */
#define CO_W {w}
#define CO_MVEC {mvec}
typedef double co_vec __attribute__((vector_size(8 * CO_W)));
#define CO_B(c) (((co_vec){{0}}) + (c))
#define CO_LANEWISE1(name, f) static inline co_vec name(co_vec x) {{ co_vec r; int i; \
  for (i = 0; i < CO_W; ++i) r[i] = f(x[i]); return r; }}
#if CO_MVEC == 8  /* glibc's libmvec, AVX-512: 8 lanes per call */
extern co_vec _ZGVeN8v_sin(co_vec); extern co_vec _ZGVeN8v_cos(co_vec); extern co_vec _ZGVeN8v_asin(co_vec);
extern co_vec _ZGVeN8v_acos(co_vec); extern co_vec _ZGVeN8v_tan(co_vec); extern co_vec _ZGVeN8v_exp(co_vec);
extern co_vec _ZGVeN8v_log(co_vec); extern co_vec _ZGVeN8vv_atan2(co_vec, co_vec);
#define co_vsin _ZGVeN8v_sin
#define co_vcos _ZGVeN8v_cos
#define co_vasin _ZGVeN8v_asin
#define co_vacos _ZGVeN8v_acos
#define co_vtan _ZGVeN8v_tan
#define co_vexp _ZGVeN8v_exp
#define co_vlog _ZGVeN8v_log
#define co_vatan2 _ZGVeN8vv_atan2
#elif CO_MVEC == 4  /* libmvec, AVX2: 4 lanes per call */
extern co_vec _ZGVdN4v_sin(co_vec); extern co_vec _ZGVdN4v_cos(co_vec); extern co_vec _ZGVdN4v_asin(co_vec);
extern co_vec _ZGVdN4v_acos(co_vec); extern co_vec _ZGVdN4v_tan(co_vec); extern co_vec _ZGVdN4v_exp(co_vec);
extern co_vec _ZGVdN4v_log(co_vec); extern co_vec _ZGVdN4vv_atan2(co_vec, co_vec);
#define co_vsin _ZGVdN4v_sin
#define co_vcos _ZGVdN4v_cos
#define co_vasin _ZGVdN4v_asin
#define co_vacos _ZGVdN4v_acos
#define co_vtan _ZGVdN4v_tan
#define co_vexp _ZGVdN4v_exp
#define co_vlog _ZGVdN4v_log
#define co_vatan2 _ZGVdN4vv_atan2
#else  /* portable: libm per lane */
CO_LANEWISE1(co_vsin, __builtin_sin)
CO_LANEWISE1(co_vcos, __builtin_cos)
CO_LANEWISE1(co_vasin, __builtin_asin)
CO_LANEWISE1(co_vacos, __builtin_acos)
CO_LANEWISE1(co_vtan, __builtin_tan)
CO_LANEWISE1(co_vexp, __builtin_exp)
CO_LANEWISE1(co_vlog, __builtin_log)
static inline co_vec co_vatan2(co_vec y, co_vec x) {{ co_vec r; int i;
  for (i = 0; i < CO_W; ++i) r[i] = __builtin_atan2(y[i], x[i]); return r; }}
#endif
CO_LANEWISE1(co_vsqrt, __builtin_sqrt)
CO_LANEWISE1(co_vfabs, __builtin_fabs)
#define sin(x) co_vsin(x)
#define cos(x) co_vcos(x)
#define asin(x) co_vasin(x)
#define acos(x) co_vacos(x)
#define sqrt(x) co_vsqrt(x)
#define fabs(x) co_vfabs(x)
#define tan(x) co_vtan(x)
#define exp(x) co_vexp(x)
#define log(x) co_vlog(x)
#define atan2(y, x) co_vatan2(y, x)
"""

_DRIVER = r"""
/* ---- calibopt Monte Carlo driver ---- */
#include <stdint.h>
#include <string.h>
#ifdef _OPENMP
#include <omp.h>
#endif
#define CO_NX {nx}
#define CO_NP {np}
#define CO_NU {nu}
#define CO_NY {ny}
#define CO_MAX_WIN {max_win}
#define CO_SZ_ARG {sz_arg}
#define CO_SZ_RES {sz_res}
#define CO_SZ_IW {sz_iw}
#define CO_SZ_W {sz_w}

typedef struct {{
  double ehs_white, gm_sigma, gm_a, per_roll, per_pitch, ph_roll, ph_pitch, per_n, per_u0, w0, t0;
  double gyro_sigma, bias_gm_sigma, bias_a, bias_rw;
  long m;  /* RK4 steps per EHS sample */
}} co_noise;

static inline uint64_t co_mix(uint64_t z) {{
  z += 0x9E3779B97F4A7C15ull;
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  return z ^ (z >> 31);
}}
/* Two standard normal deviates per lane, a pure function of (key[lane], counter): Box-Muller on two
   hashed uniforms (53-bit). The hashing is integer code, the rest vector math. */
static inline void co_normal2(const uint64_t* key, uint64_t ctr, co_vec* z0, co_vec* z1) {{
  co_vec u1, u2, r;
  uint64_t c1 = co_mix(2 * ctr), c2 = co_mix(2 * ctr + 1);
  int lane;
  for (lane = 0; lane < CO_W; ++lane) {{
    u1[lane] = ((double)(co_mix(key[lane] ^ c1) >> 11) + 0.5) * 0x1.0p-53;
    u2[lane] = ((double)(co_mix(key[lane] ^ c2) >> 11) + 0.5) * 0x1.0p-53;
  }}
  r = co_vsqrt(-2.0 * co_vlog(u1));
  u2 = 6.283185307179586 * u2;
  *z0 = r * co_vcos(u2);
  *z1 = r * co_vsin(u2);
}}
#define CO_STREAM(s) ((uint64_t)(s) << 40)

/* One group of CO_W samples (indices s0 .. s0 + CO_W - 1 of the batch; the last group is padded). */
static int co_group(long s0, long n_samples, long sample_offset, uint64_t seed, long n_steps, double dt,
                    const double* x0, const double* p, const double* u, const co_noise* nz,
                    long n_win, const long* win, long tail_steps, long trace_every,
                    double* win_mean, double* tail_mean, double* x_final, double* trace) {{
  co_vec x[CO_NX], xn[CO_NX], pv[CO_NP], uv[CO_NU], nv[5], y[CO_NY], dtv, wsum[CO_MAX_WIN * 3], tsum[CO_NY];
  co_vec g0, g1, b0, b1, b2;
  const co_vec* arg[CO_SZ_ARG + 1];
  co_vec* res[CO_SZ_RES + 1];
  casadi_int iw[CO_SZ_IW + 1];
  co_vec w[CO_SZ_W + 1];
  uint64_t key[CO_W];
  long k, i, l, j, n_tr = 0, n_trace = trace_every > 0 ? (n_steps + trace_every - 1) / trace_every : 0;
  int lane;
  for (lane = 0; lane < CO_W; ++lane) {{
    long s = s0 + lane < n_samples ? s0 + lane : n_samples - 1;
    key[lane] = co_mix(seed ^ co_mix((uint64_t)(sample_offset + s) + 0x632BE59BD9B4E019ull));
    for (i = 0; i < CO_NX; ++i) x[i][lane] = x0[s * CO_NX + i];
    for (i = 0; i < CO_NP; ++i) pv[i][lane] = p[s * CO_NP + i];
  }}
  dtv = CO_B(dt);
  g0 = g1 = b0 = b1 = b2 = CO_B(0.0);
  for (i = 0; i < 3 * n_win; ++i) wsum[i] = CO_B(0.0);
  for (i = 0; i < CO_NY; ++i) tsum[i] = CO_B(0.0);
  for (i = 0; i < 5; ++i) nv[i] = CO_B(0.0);
  for (k = 0; k < n_steps; ++k) {{
    for (i = 0; i < CO_NU; ++i) uv[i] = CO_B(u[CO_NU * k + i]);
    if (nz) {{
      co_vec z0, z1, z2, z3;
      if (k % nz->m == 0) {{
        long js = k / nz->m;
        double t = nz->t0 + js * nz->m * dt;
        double pr = nz->per_roll * __builtin_cos(nz->per_n * (nz->per_u0 + nz->w0 * t) + nz->ph_roll);
        double pp = nz->per_pitch * __builtin_cos(nz->per_n * (nz->per_u0 + nz->w0 * t) + nz->ph_pitch);
        co_normal2(key, CO_STREAM(0) + js, &z0, &z1);
        if (nz->gm_sigma > 0) {{
          co_normal2(key, CO_STREAM(1) + js, &z2, &z3);
          if (js == 0) {{ g0 = nz->gm_sigma * z2; g1 = nz->gm_sigma * z3; }}
          else {{
            double q = nz->gm_sigma * __builtin_sqrt(1.0 - nz->gm_a * nz->gm_a);
            g0 = nz->gm_a * g0 + q * z2; g1 = nz->gm_a * g1 + q * z3;
          }}
        }}
        nv[0] = nz->ehs_white * z0 + g0 + pr;
        nv[1] = nz->ehs_white * z1 + g1 + pp;
      }}
      if (nz->bias_gm_sigma > 0 || nz->bias_rw > 0) {{
        co_normal2(key, CO_STREAM(3) + 2 * k, &z0, &z1);
        co_normal2(key, CO_STREAM(3) + 2 * k + 1, &z2, &z3);
        if (nz->bias_gm_sigma > 0) {{
          if (k == 0) {{ b0 = nz->bias_gm_sigma * z0; b1 = nz->bias_gm_sigma * z1; b2 = nz->bias_gm_sigma * z2; }}
          else {{
            double q = nz->bias_gm_sigma * __builtin_sqrt(1.0 - nz->bias_a * nz->bias_a);
            b0 = nz->bias_a * b0 + q * z0; b1 = nz->bias_a * b1 + q * z1; b2 = nz->bias_a * b2 + q * z2;
          }}
        }} else if (k > 0) {{
          b0 += nz->bias_rw * z0; b1 += nz->bias_rw * z1; b2 += nz->bias_rw * z2;
        }}
      }}
      nv[2] = b0; nv[3] = b1; nv[4] = b2;
      if (nz->gyro_sigma > 0) {{
        co_normal2(key, CO_STREAM(2) + 2 * k, &z0, &z1);
        co_normal2(key, CO_STREAM(2) + 2 * k + 1, &z2, &z3);
        nv[2] += nz->gyro_sigma * z0; nv[3] += nz->gyro_sigma * z1; nv[4] += nz->gyro_sigma * z2;
      }}
    }}
    arg[0] = x; arg[1] = pv; arg[2] = uv; arg[3] = nv; arg[4] = &dtv;
    res[0] = xn; res[1] = y;
    if ({fname}(arg, res, iw, w, 0)) return 1;
    for (l = 0; l < n_win; ++l)
      if (k >= win[2 * l] && k < win[2 * l + 1])
        for (i = 0; i < 3; ++i) wsum[3 * l + i] += y[3 + i];
    if (k >= n_steps - tail_steps)
      for (i = 0; i < CO_NY; ++i) tsum[i] += y[i];
    if (trace && k % trace_every == 0) {{
      for (lane = 0; lane < CO_W && s0 + lane < n_samples; ++lane)
        for (i = 0; i < CO_NY; ++i) trace[((s0 + lane) * n_trace + n_tr) * CO_NY + i] = y[i][lane];
      ++n_tr;
    }}
    memcpy(x, xn, sizeof(x));
  }}
  for (lane = 0; lane < CO_W && s0 + lane < n_samples; ++lane) {{
    long s = s0 + lane;
    for (i = 0; i < CO_NX; ++i) x_final[s * CO_NX + i] = x[i][lane];
    for (i = 0; i < CO_NY; ++i) tail_mean[s * CO_NY + i] = tail_steps > 0 ? tsum[i][lane] / tail_steps : 0.0;
    for (l = 0; l < n_win; ++l)
      for (j = 0; j < 3; ++j)
        win_mean[(s * n_win + l) * 3 + j] = wsum[3 * l + j][lane] / (double)(win[2 * l + 1] - win[2 * l]);
  }}
  return 0;
}}

int calibopt_mc(long n_samples, long sample_offset, unsigned long long seed, long n_steps, double dt,
                const double* x0, const double* p, const double* u, const co_noise* nz, long n_win,
                const long* win, long tail_steps, long trace_every, double* win_mean, double* tail_mean,
                double* x_final, double* trace, int n_threads) {{
  long n_groups = (n_samples + CO_W - 1) / CO_W, gi;
  int status = 0;
#ifdef _OPENMP
  if (n_threads > 0) omp_set_num_threads(n_threads);
#pragma omp parallel for schedule(dynamic, 1) reduction(|:status)
#endif
  for (gi = 0; gi < n_groups; ++gi)
    status |= co_group(gi * CO_W, n_samples, sample_offset, (uint64_t)seed, n_steps, dt, x0, p, u, nz, n_win,
                       win, tail_steps, trace_every, win_mean, tail_mean, x_final, trace);
  return status;
}}
"""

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


def vector_code(fn: ca.Function, lanes: int, mvec: int = 0) -> str:
    """C source of CasADi's code for the SX function ``fn`` with ``casadi_real`` a vector of ``lanes`` doubles (one
    evaluation per lane; ``mvec`` as :func:`vector_source`). :class:`CompilerUnavailable` when the code has
    conditionals (no lane-wise form)."""
    # casadi_real is the code generator's own option; what C cannot do with a vector type (broadcast a
    # scalar constant on assignment, a ternary on a NULL input, a scalar default) is rewritten below.
    cg = ca.CodeGenerator("calibopt_vec.c", {"with_header": False, "verbose": False, "casadi_real": "co_vec"})
    cg.add(fn)
    src = cg.dump()
    src = src.replace("#include <math.h>\n", "#include <math.h>\n" + _VEC_HEADER.format(w=lanes, mvec=mvec), 1)
    src = re.sub(r"arg\[(\d+)\]\? (arg\[\1\]\[\d+\]) : 0", r"\2", src)  # inputs are never NULL here
    src = re.sub(r"(\ba\d+)=(-?\d[0-9.]*(?:e[-+]?\d+)?);", r"\1=CO_B(\2);", src)  # constants: broadcast
    # default_in() returns casadi_real
    src = re.sub(r"(_default_in\(casadi_int i\) \{\s*switch \(i\) \{\s*default: return )0;", r"\1CO_B(0.0);", src)
    body = src.split("static int casadi_f0(", 1)[1].split("\n}\n", 1)[0]
    if "?" in body:
        raise CompilerUnavailable(f"the generated {fn.name()} has conditionals; no vector build")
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
    from calibopt.sim.simulator import Simulator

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
