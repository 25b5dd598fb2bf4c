"""Fixed-step RK4 simulation of the nonlinear closed loop: compiled C, or the CasADi VM.

``Simulator.run`` integrates one maneuver; ``Simulator.run_batch`` integrates many
independent samples (own parameters, initial state and noise; one yaw program) in
one compiled call. Both return the outputs of
:data:`calibopt.model.gyrocompass.OUTPUT_NAMES` at the start of every ``decim``-th step.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import casadi as ca
import numpy as np

from calibopt.choices import Backend
from calibopt.codegen import CompilerUnavailable, as_ptr, default_cache, warn_once
from calibopt.errors import SolverError
from calibopt.model.frames import dcm_ypr, quat_from_dcm
from calibopt.model.gyrocompass import (
    NOISE_NAMES,
    OUTPUT_NAMES,
    PARAM_NAMES,
    GyrocompassModel,
    Kinematics,
    Stabilisation,
    build_model,
)
from calibopt.sim.program import YawProgram


def initial_state(
    model: GyrocompassModel, psi0_rad: float, error_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
) -> np.ndarray:
    """State with the body at program yaw ``psi0`` plus attitude error (roll, yaw, pitch) [rad].

    For finite stabilisation Delta starts at zero and the body rate at the
    orbital rate of the program frame.
    """
    q = quat_from_dcm(dcm_ypr(*error_rad) @ dcm_ypr(0.0, psi0_rad, 0.0))
    if model.stabilisation is Stabilisation.IDEAL:
        return q
    return np.concatenate([q, np.zeros(6)])


@dataclass(frozen=True)
class SimResult:
    """Outputs ``y[k, :]`` (rad, :data:`OUTPUT_NAMES`) at times ``t_s[k]`` and the final state."""

    t_s: np.ndarray
    y: np.ndarray
    x_final: np.ndarray
    backend: str

    def output(self, name: str) -> np.ndarray:
        return self.y[..., OUTPUT_NAMES.index(name)]


_DRIVER = r"""
/* ---- calibopt driver: loop over time steps and over samples ---- */
#include <string.h>
#ifdef _OPENMP
#include <omp.h>
#endif
#define CO_NX {nx}
#define CO_NP {np}
#define CO_NU {nu}
#define CO_NN {nn}
#define CO_NY {ny}
#define CO_SZ_ARG {sz_arg}
#define CO_SZ_RES {sz_res}
#define CO_SZ_IW {sz_iw}
#define CO_SZ_W {sz_w}

/* Integrate n_steps RK4 steps; keep y every `decim` steps (from step 0) and the final state. */
int calibopt_run(long n_steps, long decim, double dt, const double* x0, const double* p,
                 const double* u, const double* noise, double* y_out, double* x_final) {{
  double x[CO_NX], xn[CO_NX], y[CO_NY], zero_noise[CO_NN];
  const casadi_real* arg[CO_SZ_ARG + 1];
  casadi_real* res[CO_SZ_RES + 1];
  casadi_int iw[CO_SZ_IW + 1];
  casadi_real w[CO_SZ_W + 1];
  long k, k_out = 0;
  memset(zero_noise, 0, sizeof(zero_noise));
  memcpy(x, x0, sizeof(x));
  for (k = 0; k < n_steps; ++k) {{
    arg[0] = x; arg[1] = p; arg[2] = u + k * CO_NU;
    arg[3] = noise ? noise + k * CO_NN : zero_noise; arg[4] = &dt;
    res[0] = xn; res[1] = y;
    if ({fname}(arg, res, iw, w, 0)) return 1;
    if (k % decim == 0) {{ memcpy(y_out + k_out * CO_NY, y, sizeof(y)); ++k_out; }}
    memcpy(x, xn, sizeof(x));
  }}
  memcpy(x_final, x, sizeof(x));
  return 0;
}}

/* Independent samples (own x0, p, noise; shared program u), threaded over samples. */
int calibopt_run_batch(long n_samples, long n_steps, long decim, double dt, const double* x0,
                       const double* p, const double* u, const double* noise, double* y_out,
                       double* x_final, int n_threads) {{
  long s, n_out = (n_steps + decim - 1) / decim;
  int status = 0;
#ifdef _OPENMP
  if (n_threads > 0) omp_set_num_threads(n_threads);
#pragma omp parallel for schedule(dynamic, 1) reduction(|:status)
#endif
  for (s = 0; s < n_samples; ++s) {{
    status |= calibopt_run(n_steps, decim, dt, x0 + s * CO_NX, p + s * CO_NP, u,
                           noise ? noise + s * n_steps * CO_NN : 0,
                           y_out + s * n_out * CO_NY, x_final + s * CO_NX);
  }}
  return status;
}}
"""


def generate_source(step: ca.Function) -> str:
    """C source: CasADi's code for ``step`` followed by the calibopt driver loops."""
    cg = ca.CodeGenerator("calibopt_step.c", {"with_header": False, "verbose": False})
    cg.add(step)
    nx, np_, nu, nn = (step.size1_in(i) for i in range(4))
    return cg.dump() + _DRIVER.format(
        nx=nx, np=np_, nu=nu, nn=nn, ny=step.size1_out(1), fname=step.name(),
        sz_arg=step.sz_arg(), sz_res=step.sz_res(), sz_iw=step.sz_iw(), sz_w=step.sz_w(),
    )




#: ctypes signatures of the driver (:func:`calibopt.codegen.cbuf.declare`).
_SIGNATURES = {"calibopt_run": ("lldpppppp", "i"), "calibopt_run_batch": ("llldppppppi", "i")}


@cache
def _library_for(stabilisation: Stabilisation, kinematics: Kinematics = Kinematics.SMALL_ANGLE):
    return default_cache().library(generate_source(build_model(stabilisation, kinematics).step), _SIGNATURES)


@cache
def _vm_loop(stabilisation: Stabilisation, n_steps: int,
             kinematics: Kinematics = Kinematics.SMALL_ANGLE) -> ca.Function:
    return build_model(stabilisation, kinematics).step.mapaccum("rk4_loop", n_steps)


@dataclass(frozen=True)
class _Piece:
    """Consecutive steps of a program (their RK4 inputs), flown as a program of their own."""

    u: np.ndarray
    dt_s: float
    t0_s: float = 0.0

    @property
    def n_steps(self) -> int:
        return self.u.shape[0]

    @property
    def segments(self):
        return ()

    def step_inputs(self) -> np.ndarray:
        return self.u

    def times_s(self) -> np.ndarray:
        return np.arange(self.n_steps) * self.dt_s


def _finite(res: SimResult) -> SimResult:
    """The result, or a SolverError naming when the loop left the finite numbers (it diverged)."""
    if np.isfinite(res.y).all() and np.isfinite(res.x_final).all():
        return res
    bad = np.argwhere(~np.isfinite(res.y))
    when = f" at t = {res.t_s[bad[0][-2]]:g} s" if bad.size else ""
    raise SolverError(f"the simulated loop diverged (non-finite attitude{when}): check gyrocompass.gains, the "
                      "errors and simulation.dt_s")


class Simulator:
    """RK4 simulator of one stabilisation mode on a chosen backend.

    ``backend``: ``"compiled"`` (C generated by CasADi, gcc, cached), ``"vm"`` (the
    CasADi virtual machine) or ``"auto"`` (compiled, or the VM with a one-line
    warning when no C compiler works).
    """

    def __init__(self, stabilisation: Stabilisation | str = Stabilisation.IDEAL, backend: Backend | str = Backend.AUTO,
                 kinematics: Kinematics | str | None = None):
        backend = Backend(backend)
        self.model = build_model(stabilisation, kinematics)
        self._lib = None
        if backend in (Backend.AUTO, Backend.COMPILED):
            try:
                self._lib = _library_for(self.model.stabilisation, self.model.kinematics)
            except CompilerUnavailable as exc:
                if backend is Backend.COMPILED:
                    raise
                warn_once(f"calibopt: warning: {exc}; using the CasADi virtual machine (slower)")
        self.backend = "compiled" if self._lib is not None else "vm"

    def _check(self, program: YawProgram, params: np.ndarray, noise: np.ndarray | None, batch: bool):
        n_par = len(PARAM_NAMES)
        if params.shape[-1] != n_par or (params.ndim == 2) != batch:
            raise ValueError(f"params must have shape {'(n, ' if batch else '('}{n_par}), got {params.shape}")
        if noise is not None:
            want = (*params.shape[:-1], program.n_steps, len(NOISE_NAMES))
            if noise.shape != want:
                raise ValueError(f"noise must have shape {want}, got {noise.shape}")

    def run(
        self,
        program: YawProgram,
        params: np.ndarray,
        x0: np.ndarray | None = None,
        noise: np.ndarray | None = None,
        decim: int = 1,
        schedule: list[tuple[int, np.ndarray]] | None = None,
    ) -> SimResult:
        """Integrate one maneuver; ``noise`` is ``(n_steps, 5)`` per-step noise or None.

        ``schedule``: ``[(first_step, params), ...]`` (increasing steps): the parameters change at those
        steps (gains that differ from stop to stop); ``params`` hold before the first.
        """
        if schedule:
            return self._run_scheduled(program, params, x0, noise, decim, schedule)
        params = np.ascontiguousarray(params, dtype=float)
        self._check(program, params, noise, batch=False)
        x0 = initial_state(self.model, program.segments[0].yaw_start_rad) if x0 is None else x0
        x0 = np.ascontiguousarray(x0, dtype=float)
        u = np.ascontiguousarray(program.step_inputs())
        n = program.n_steps
        t = program.times_s()[::decim]
        if self._lib is not None:
            y = np.empty((len(t), len(OUTPUT_NAMES)))
            xf = np.empty(self.model.nx)
            nz = None if noise is None else np.ascontiguousarray(noise, dtype=float)
            status = self._lib.calibopt_run(n, decim, program.dt_s, *map(as_ptr, (x0, params, u, nz, y, xf)))
            if status:
                raise SolverError("the compiled RK4 step reported an evaluation error (a non-finite state)")
            return _finite(SimResult(t, y, xf, "compiled"))
        nz = np.zeros((n, len(NOISE_NAMES))) if noise is None else noise
        xs, ys = _vm_loop(self.model.stabilisation, n, self.model.kinematics)(x0, params, u.T, nz.T, program.dt_s)
        return _finite(SimResult(t, np.array(ys).T[::decim].copy(), np.array(xs)[:, -1].copy(), "vm"))

    def _run_scheduled(self, program, params, x0, noise, decim, schedule) -> SimResult:
        """The flight in pieces of constant parameters, each continuing from the last state (same steps)."""
        if decim != 1:
            raise ValueError("a parameter schedule is flown with decim = 1")
        x0 = initial_state(self.model, program.segments[0].yaw_start_rad) if x0 is None else x0
        starts = [0] + [k for k, _ in schedule] + [program.n_steps]
        plist = [params] + [p for _, p in schedule]
        u = np.ascontiguousarray(program.step_inputs())
        ys, x = [], np.ascontiguousarray(x0, dtype=float)
        for a, b, p in zip(starts[:-1], starts[1:], plist):
            if b <= a:
                continue
            piece = _Piece(u[a:b], program.dt_s, program.t0_s + a * program.dt_s)
            r = self.run(piece, p, x, None if noise is None else noise[a:b])
            ys.append(r.y)
            x = r.x_final
        return SimResult(program.times_s(), np.concatenate(ys), x, self.backend)

    def run_batch(
        self,
        program: YawProgram,
        params: np.ndarray,
        x0: np.ndarray | None = None,
        noise: np.ndarray | None = None,
        decim: int = 1,
        n_threads: int = 0,
    ) -> SimResult:
        """Integrate ``n`` samples: ``params (n, n_par)``, ``x0 (n, nx)``, ``noise (n, n_steps, 5)``.

        Returns ``y`` of shape ``(n, n_out, 6)``; ``n_threads = 0`` uses OpenMP's default.
        """
        params = np.ascontiguousarray(np.atleast_2d(params), dtype=float)
        self._check(program, params, noise, batch=True)
        n_samples = params.shape[0]
        if x0 is None:
            x0 = np.tile(initial_state(self.model, program.segments[0].yaw_start_rad), (n_samples, 1))
        x0 = np.ascontiguousarray(x0, dtype=float)
        t = program.times_s()[::decim]
        if self._lib is None:
            runs = [self.run(program, params[i], x0[i], None if noise is None else noise[i], decim)
                    for i in range(n_samples)]
            return SimResult(t, np.stack([r.y for r in runs]), np.stack([r.x_final for r in runs]), "vm")
        u = np.ascontiguousarray(program.step_inputs())
        y = np.empty((n_samples, len(t), len(OUTPUT_NAMES)))
        xf = np.empty((n_samples, self.model.nx))
        nz = None if noise is None else np.ascontiguousarray(noise, dtype=float)
        status = self._lib.calibopt_run_batch(
            n_samples, program.n_steps, decim, program.dt_s,
            *map(as_ptr, (x0, params, u, nz, y, xf)), n_threads,
        )
        if status:
            raise SolverError("the compiled RK4 step reported an evaluation error (a non-finite state)")
        return _finite(SimResult(t, y, xf, "compiled"))
