"""The orbit's own signal: what the declared orbit alone puts into eps, mu, lam along a record.

Eq. (14) and the generalised Table 1 read the stop averages as the steady state of the instrument errors on the
paper's orbit (a constant ``w0``, about the orbit normal, known on board). On an eccentric or J2 orbit, or with an
on-board rate that is not the true one, the loop is also driven by the orbit itself: the frame's rate about the
normal varies (``nu'``, ``|r x v| / r^2``), J2 turns it about the local vertical at ``r a_h / h`` (up to 0.31 deg/h
at 500 km, 51.6 deg: a gyrocompass reads it as a yaw drift), and ``w0 - w0_hat`` turns the program frame against
the orbital one. To first order in the errors the loop is linear, so the signal of the errors is the recorded
signal less the orbit's: the noise-free response of calibopt's model with every instrument error zero, flown
along the record's own program (its yaw and slews, its gains per stop, its times on the orbit) from a settled
start. :func:`orbit_signals` computes it; the four-position and stop-average estimators subtract its stop
averages before eq. (14) (docs/physics.md, "The real Earth").
"""

from __future__ import annotations

import numpy as np

from calibopt.estimation import kalman
from calibopt.estimation.problem import base_params, jacobian_columns, problem_grid
from calibopt.estimation.sample_map import reference_trajectory, sample_functions
from calibopt.model.gyrocompass import build_model
from calibopt.model.names import COMBO_KEYS
from calibopt.sections import EstimationSpec
from calibopt.sim.simulator import initial_state
from calibopt.telemetry import Telemetry


def orbit_signals(tel: Telemetry, spec: EstimationSpec) -> np.ndarray | None:
    """``(N, 3)``: the noise-free ``eps, mu, lam`` [rad] of the declared orbit alone at the telemetry's samples
    (module docstring), or None on the paper's orbit (where it is zero)."""
    if not spec.loop.orbit_drives_loop:
        return None

    grid = problem_grid(tel, spec)  # the estimator's own grid and parameters, every error zero
    p = base_params(tel, grid, spec)
    loop = spec.loop
    # the sample map the estimator compiles for the five combinations (its reference pass, no Jacobians)
    fns = sample_functions(loop.stabilisation, grid.n_sub, jacobian_columns(COMBO_KEYS, loop.stabilisation),
                           loop.onboard_kinematics)
    x = initial_state(build_model(loop.stabilisation, loop.onboard_kinematics), float(grid.psi_rad[0]))
    n = grid.t_s.size
    h0 = np.empty((n, 2))
    free = np.zeros(n)  # no sample drives the loop: the model's own signals do
    for c in range(0, n, kalman.CHUNK_NODES):
        d = min(c + kalman.CHUNK_NODES, n)
        xs, hs = reference_trajectory(fns, x, p[c:d] if p.ndim == 2 else p, grid.program_input(c, d),
                                      np.zeros((d - c, 2)), free[c:d], grid.h_s)
        h0[c:d], x = hs, xs[-1]
    rows = np.flatnonzero(grid.whole)  # the telemetry's whole rows, in order
    eps, mu = h0[rows, 0], h0[rows, 1]
    return np.column_stack([eps, mu, eps * np.cos(tel.psi_p_rad) + mu * np.sin(tel.psi_p_rad)])


def orbit_signal_record(removed: list[tuple[float, float, float]], effect: dict[str, float]) -> dict:
    """What the estimators say they removed: the largest stop average of the orbit's signal [rad] and what it
    would have put into each combination [rad, rad/s]."""
    return {"removed": True, "max_abs_stop_average_rad": float(np.max(np.abs(removed))) if removed else 0.0,
            "effect_on_corrections": {k: float(v) for k, v in effect.items()}}
