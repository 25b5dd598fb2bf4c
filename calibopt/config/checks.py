"""Physics checks of a study before anything runs: a loop the integrator or the gyrocompass cannot represent
is refused with the YAML path and the fix (it would give NaN, not an answer)."""

from __future__ import annotations

import math

import numpy as np

from calibopt.errors import ConfigError
from calibopt.model.gyrocompass import ERROR_NAMES
from calibopt.model.linear import linearise
from calibopt.sections import (
    LoopSpec,
)
from calibopt.sim.noise import NoiseModel

#: Largest |lambda| dt of the loop that RK4 integrates stably (its real-axis limit is 2.785).
RK4_STABLE_LAMBDA_DT = 2.5
#: Largest steady attitude error (and initial error) in the gyrocompass's domain [deg].
MAX_ATTITUDE_ERROR_DEG = 20.0
#: Largest Earth-sensor noise, 1 sigma per sample [deg].
MAX_EHS_NOISE_DEG = 5.0


def _check_physics(loop: LoopSpec, errors: dict[str, float], attitude: tuple[float, float, float],
                   noise: NoiseModel, dt_s: float) -> None:
    """Refuse a study the loop or the integrator cannot represent (it would give NaN, not an answer)."""
    for name in ("gyro_scale_factor_x", "gyro_scale_factor_y", "gyro_scale_factor_z"):
        if abs(errors.get(name, 0.0)) > 0.1:
            raise ConfigError(f"errors.gyro.{name[5:]}_ppm", f"{errors[name] * 1e6:g} ppm is not a scale-factor error "
                              "of a working gyro", "give it in ppm (200 ppm = 0.02 %)")
    g = loop.gains
    e = np.array([errors.get(n, 0.0) for n in ERROR_NAMES])
    # the on-board orbital rate's error turns the program frame against the orbital frame about the orbit normal,
    # as a drift of that size would (eq. 9): the same domain check holds it (0.1 rad/s for 1.1e-3 flew to 37 deg)
    rate_error = loop.w0_onboard_rad_s - loop.w0_rad_s
    e[ERROR_NAMES.index("gyro_drift_z_rad_s")] += rate_error
    for psi in np.linspace(0.0, math.pi, 7):
        lin = linearise(float(psi), g.k1, g.k2, g.k3, loop.w0_rad_s)
        lam = np.linalg.eigvals(lin.A)
        if lam.real.max() > 0:
            raise ConfigError("gyrocompass.gains", f"the loop is unstable with k1, k2, k3 = {g.k1:g}, {g.k2:g}, "
                              f"{g.k3:g} 1/s (eigenvalue {lam[np.argmax(lam.real)]:.3g} 1/s at yaw "
                              f"{math.degrees(psi):.0f} deg)", "use positive gains of the paper's size (0.03, 0.2)")
        if np.abs(lam).max() * dt_s > RK4_STABLE_LAMBDA_DT:
            raise ConfigError("simulation.dt_s", f"{dt_s:g} s is too long for the gains (fastest loop mode "
                              f"{np.abs(lam).max():.3g} 1/s; RK4 needs |lambda| dt <= {RK4_STABLE_LAMBDA_DT})",
                              f"use dt_s <= {RK4_STABLE_LAMBDA_DT / np.abs(lam).max():.3g} or smaller gains")
        a_ss = lin.steady_state(e)[0]
        if np.abs(a_ss).max() > math.radians(MAX_ATTITUDE_ERROR_DEG):
            off = math.degrees(np.abs(a_ss).max())
            if abs(rate_error) * 10 > np.max(np.abs(e)) * 9:  # the rate error is the most of it
                raise ConfigError("gyrocompass.onboard_orbital_rate", f"{loop.w0_onboard_rad_s:.4g} rad/s against the "
                                  f"orbit's {loop.w0_rad_s:.4g} rad/s holds the attitude {off:.3g} deg off, outside "
                                  f"the gyrocompass's domain ({MAX_ATTITUDE_ERROR_DEG:g} deg)",
                                  "give the orbit's rate (or leave onboard_orbital_rate out: the mean motion)")
            raise ConfigError("errors", f"the instrument errors hold the attitude {off:.3g} deg off at yaw "
                              f"{math.degrees(psi):.0f} deg, outside the gyrocompass's domain "
                              f"({MAX_ATTITUDE_ERROR_DEG:g} deg)", "check the units of the errors (arcsec, deg/h)")
    if loop.stabilisation.value == "finite":
        fast = max(1.0 / loop.stab_time_constant_s, loop.stab_attitude_gain_1_s)
        if fast * dt_s > RK4_STABLE_LAMBDA_DT / 2:
            raise ConfigError("gyrocompass.stabilisation.time_constant_s", f"{loop.stab_time_constant_s:g} s is too "
                              f"short for simulation.dt_s = {dt_s:g} s", "use a time constant of at least a few dt_s")
    for name, v in zip(("roll", "yaw", "pitch"), attitude):
        if abs(v) > math.radians(MAX_ATTITUDE_ERROR_DEG):
            raise ConfigError(f"errors.initial_attitude.{name}", f"{math.degrees(v):.3g} deg is outside the "
                              f"gyrocompass's domain ({MAX_ATTITUDE_ERROR_DEG:g} deg)", "check the unit")
    for name, v in (("ehs_white", noise.ehs_white_rad), ("ehs_markov", noise.ehs_markov_rad)):
        if v > math.radians(MAX_EHS_NOISE_DEG):
            raise ConfigError(f"noise.{name}_<angle>", f"{math.degrees(v):.3g} deg (1 sigma) is not an Earth-sensor "
                              f"noise (at most {MAX_EHS_NOISE_DEG:g} deg)", "check the unit")
