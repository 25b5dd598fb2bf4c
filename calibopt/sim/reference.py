"""A reference integrator: scipy's ``solve_ivp`` on the same CasADi ODE, restarted at every segment.

Used as the test oracle for the compiled RK4 and as the peer in the benchmark.
Restarting at segment boundaries keeps the kinks of the yaw program out of the
adaptive steps.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from calibopt.model.gyrocompass import N_ORBIT_INPUTS, GyrocompassModel
from calibopt.sim.program import YawProgram


def solve_ivp_segments(model: GyrocompassModel, program: YawProgram, params: np.ndarray, x0: np.ndarray,
                       method: str = "DOP853", rtol: float = 1e-12, atol: float = 1e-14) -> list[np.ndarray]:
    """Noise-free states at the end of every segment of ``program`` (one per segment)."""
    x = np.asarray(x0, dtype=float)
    zero = np.zeros(5)
    rates = program.orbit_rates
    states = []
    for seg in program.segments:
        t0, t1 = seg.t_start_s, seg.t_end_s
        rate = (seg.yaw_end_rad - seg.yaw_start_rad) / (t1 - t0)

        def rhs(t, xx, yaw0=seg.yaw_start_rad, rate=rate, t0=t0):
            w_orb = np.zeros(N_ORBIT_INPUTS) if rates is None else rates.offsets_rad_s(program.t0_s + t)
            return np.array(model.ode(xx, params, yaw0 + rate * (t - t0), rate, zero, w_orb)).ravel()

        x = solve_ivp(rhs, (t0, t1), x, method=method, rtol=rtol, atol=atol).y[:, -1]
        states.append(x)
    return states
