"""Linearisation of the closed loop about a yaw stop, by CasADi (ideal stabilisation).

The nonlinear loop of :mod:`calibopt.model.gyrocompass` is rewritten in error
coordinates ``a = (roll, yaw, pitch)`` of ``E = C_bo R_y(psi_p)^T`` (the body
relative to the ideal program attitude): ``E' = -[w_e x] E`` with
``w_e = w_rel - E (0, psi_p', 0)`` and ``a' = B(a)^-1 w_e`` (:func:`frames.euler_rate_matrix`).
This is exact, so its Jacobian at ``a = 0`` and zero instrument errors is the
linear model ``a' = A(psi) a + B(psi) e``. docs/paper.md eq. (12) is that model with
``a = (beta, alpha, theta)`` (tested in ``tests/test_model.py``).

The linear signals are ``s = (eps, mu, lam) = C a + D e``; the steady state at a
stop is ``a_ss = -A^-1 B e`` and ``s_ss = (D - C A^-1 B) e = G(psi) e``: the
paper's Table 1 for any yaw angle.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache, lru_cache

import casadi as ca
import numpy as np

from calibopt.model import frames
from calibopt.model.gyrocompass import (
    ERROR_NAMES,
    PARAM_INDEX,
    PARAM_NAMES,
    _params,
    _rel_rate,
    body_rate_from_signals,
    body_rate_ideal,
)

#: Error states of the linear model (rad).
ERROR_STATE_NAMES = ("roll", "yaw", "pitch")
#: Rows of the signal map (rad).
SIGNAL_NAMES = ("eps", "mu", "lam")


@dataclass(frozen=True)
class LinearStopModel:
    """``a' = A a + B e``, ``s = C a + D e`` at one yaw stop, and the steady signal map ``G``.

    ``e`` is ordered as :data:`calibopt.model.gyrocompass.ERROR_NAMES`.
    """

    psi_rad: float
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray

    @property
    def G(self) -> np.ndarray:
        """Steady-state signals per unit error, ``D - C A^-1 B`` (3 x n_errors)."""
        return self.D - self.C @ np.linalg.solve(self.A, self.B)

    def steady_state(self, errors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Steady attitude error ``a_ss`` and signals ``s_ss`` [rad] for error vector ``errors``."""
        a_ss = -np.linalg.solve(self.A, self.B @ errors)
        return a_ss, self.C @ a_ss + self.D @ errors


@cache
def _error_functions() -> tuple[ca.Function, ca.Function]:
    a = ca.SX.sym("a", 3)  # (roll, yaw, pitch) error angles
    p = ca.SX.sym("p", len(PARAM_NAMES))
    psi = ca.SX.sym("psi_p")
    psi_dot = ca.SX.sym("psi_p_dot")
    noise = ca.SX.zeros(5)
    prm = _params(p)
    e_dcm = frames.dcm_from_ypr(a[0], a[1], a[2])
    c_bo = e_dcm @ frames.rot_y(psi)
    w_body, sig = body_rate_ideal(c_bo, prm, psi, psi_dot, noise)
    w_e = _rel_rate(c_bo, w_body, prm) - e_dcm @ ca.vertcat(0, psi_dot, 0)
    a_dot = ca.solve(frames.euler_rate_matrix(a[0], a[2]), w_e)
    s = ca.vertcat(sig["eps"], sig["mu"], sig["lam"])
    f = ca.Function("error_ode", [a, p, psi, psi_dot], [a_dot], ["a", "p", "psi_p", "psi_p_dot"], ["a_dot"])
    g = ca.Function("error_signals", [a, p, psi], [s], ["a", "p", "psi_p"], ["s"])

    e = p[: len(ERROR_NAMES)]
    jac = ca.Function(
        "error_jacobians",
        [a, p, psi],
        [ca.jacobian(f(a, p, psi, 0), a), ca.jacobian(f(a, p, psi, 0), e),
         ca.jacobian(g(a, p, psi), a), ca.jacobian(g(a, p, psi), e)],
        ["a", "p", "psi_p"], ["A", "B", "C", "D"],
    )
    return f, jac


def error_ode() -> ca.Function:
    """The exact error-coordinate ODE ``a' = f(a, p, psi_p, psi_p_dot)`` (ideal stabilisation)."""
    return _error_functions()[0]


def nominal_params(k1: float, k2: float, k3: float, w0: float) -> np.ndarray:
    """Parameter vector with zero instrument errors and corrections, on-board ``w0`` exact."""
    p = np.zeros(len(PARAM_NAMES))
    p[PARAM_INDEX["k1_1_s"]], p[PARAM_INDEX["k2_1_s"]], p[PARAM_INDEX["k3_1_s"]] = k1, k2, k3
    p[PARAM_INDEX["w0_rad_s"]] = p[PARAM_INDEX["w0_onboard_rad_s"]] = w0
    return p


def linearise(psi_rad: float, k1: float, k2: float, k3: float, w0_rad_s: float) -> LinearStopModel:
    """Linear model at a yaw stop ``psi_rad`` by CasADi's exact Jacobians at zero error (its matrices read-only)."""
    return LinearStopModel(float(psi_rad), *_linear_matrices(float(psi_rad), float(k1), float(k2), float(k3),
                                                            float(w0_rad_s)))


@lru_cache(maxsize=4096)
def _linear_matrices(psi_rad: float, k1: float, k2: float, k3: float, w0_rad_s: float) -> tuple[np.ndarray, ...]:
    """``A, B, C, D`` of :func:`linearise`, kept: a Monte Carlo asks them of the same stops in every draw (the
    identifiability check, the stop averages' fit), 0.25 ms of CasADi each."""
    jac = _error_functions()[1]
    out = tuple(np.array(m) for m in jac(np.zeros(3), nominal_params(k1, k2, k3, w0_rad_s), psi_rad))
    for m in out:
        m.flags.writeable = False
    return out


def eq12_matrices(psi_rad: float, k1: float, k2: float, k3: float, w0: float) -> tuple[np.ndarray, ...]:
    """``A, B, C, D`` of eq. (12) (docs/paper.md) written out by hand (the paper's form).

    State ``(beta, alpha, theta)``, errors in :data:`ERROR_NAMES` order; with
    ``phi_gamma = rho_x + e_gamma``, ``phi_theta = rho_z + e_theta``:
    ``beta'  = -w0 c alpha - k1 (beta + phi_gamma) - dy w0 c - Dx``,
    ``alpha' = w0 (c beta + s theta) + k2 lam + w0 (dz s + dx c) - Dy``,
    ``theta' = -w0 s alpha - k3 (theta + phi_theta) - dy w0 s - Dz``,
    ``lam = (beta + phi_gamma) c + (theta + phi_theta) s``.
    """
    c, s = np.cos(psi_rad), np.sin(psi_rad)
    n = len(ERROR_NAMES)
    i = {name: j for j, name in enumerate(ERROR_NAMES)}
    C = np.array([[1.0, 0, 0], [0, 0, 1.0], [c, 0, s]])
    D = np.zeros((3, n))
    for row, (name_r, name_b) in enumerate([("ehs_mount_x_rad", "ehs_bias_roll_rad"),
                                            ("ehs_mount_z_rad", "ehs_bias_pitch_rad")]):
        D[row, i[name_r]] = D[row, i[name_b]] = 1.0
    D[2] = c * D[0] + s * D[1]
    A = np.array([[-k1, -w0 * c, 0.0], [w0 * c + k2 * c, 0.0, w0 * s + k2 * s], [0.0, -w0 * s, -k3]])
    B = np.zeros((3, n))
    B[0] = -k1 * D[0]
    B[0, i["gyro_misalignment_y_rad"]] = -w0 * c
    B[0, i["gyro_drift_x_rad_s"]] = -1.0
    B[1] = k2 * D[2]
    B[1, i["gyro_misalignment_z_rad"]] = w0 * s
    B[1, i["gyro_misalignment_x_rad"]] = w0 * c
    B[1, i["gyro_drift_y_rad_s"]] = -1.0
    B[2] = -k3 * D[1]
    B[2, i["gyro_misalignment_y_rad"]] = -w0 * s
    B[2, i["gyro_drift_z_rad_s"]] = -1.0
    return A, B, C, D


#: Columns of the input-driven model's parameter map: the five combinations (model.names.COMBO_KEYS).
_COMBO_ERROR_COLUMNS = ("ehs_bias_roll_rad", "ehs_bias_pitch_rad", "gyro_drift_x_rad_s", "gyro_drift_y_rad_s",
                        "gyro_drift_z_rad_s")


@cache
def _input_driven_function() -> ca.Function:
    """``(psi, psi_dot, k1, k2, k3, w0) -> (A_in, B_u, B_c, H, D_c)`` of the input-driven error model at zero error.

    The loop driven by recorded signals ``u = (eps, mu)`` (ideal stabilisation):
    ``a' = A_in a + B_u u + B_c c`` and ``(eps, mu) = H a + D_c c + n_ehs``, with ``c`` the five
    combinations (EHS biases and drifts carry them, eq. 15). All by CasADi's exact Jacobians of
    the exact error-coordinate ODE (:func:`error_ode`), the EHS noise entering through ``u``.
    """
    a = ca.SX.sym("a", 3)
    u = ca.SX.sym("u", 2)
    psi, psi_dot = ca.SX.sym("psi_p"), ca.SX.sym("psi_p_dot")
    k = ca.SX.sym("k", 3)
    w0 = ca.SX.sym("w0")
    p = ca.SX.zeros(len(PARAM_NAMES))
    for name, v in (("k1_1_s", k[0]), ("k2_1_s", k[1]), ("k3_1_s", k[2]), ("w0_rad_s", w0),
                    ("w0_onboard_rad_s", w0)):
        p[PARAM_INDEX[name]] = v
    c = ca.SX.sym("c", len(_COMBO_ERROR_COLUMNS))
    for j, name in enumerate(_COMBO_ERROR_COLUMNS):
        p[PARAM_INDEX[name]] = c[j]
    sf = ca.SX.sym("sf", 3)  # gyro scale factors (eq. 11, S)
    for j, a_ in enumerate("xyz"):
        p[PARAM_INDEX[f"gyro_scale_factor_{a_}"]] = sf[j]
    prm = _params(p)
    e_dcm = frames.dcm_from_ypr(a[0], a[1], a[2])
    c_bo = e_dcm @ frames.rot_y(psi)
    w_body = body_rate_from_signals(prm, u[0], u[1], psi, psi_dot)
    w_e = _rel_rate(c_bo, w_body, prm) - e_dcm @ ca.vertcat(0, psi_dot, 0)
    a_dot = ca.solve(frames.euler_rate_matrix(a[0], a[2]), w_e)
    _, sig = body_rate_ideal(c_bo, prm, psi, psi_dot, ca.SX.zeros(5))
    h = ca.vertcat(sig["eps"], sig["mu"])
    point = ca.vertcat(a, u, c, sf)
    outs = [ca.jacobian(a_dot, a), ca.jacobian(a_dot, u), ca.jacobian(a_dot, c), ca.jacobian(h, a), ca.jacobian(h, c),
            ca.jacobian(a_dot, sf)]
    outs = [ca.substitute(o, point, ca.SX.zeros(point.shape[0])) for o in outs]
    return ca.Function("input_driven_model", [psi, psi_dot, k, w0], outs,
                       ["psi_p", "psi_p_dot", "gains", "w0"], ["A_in", "B_u", "B_c", "H", "D_c", "B_s"])


def input_driven_model(psi, psi_dot, gains, w0_rad_s):
    """``A_in, B_u, B_c, H, D_c`` of the input-driven error model (see :func:`_input_driven_function`).

    Arguments may be numbers or CasADi MX (the design's variables); the matrices come back as
    the same kind.
    """
    return _input_driven_function()(psi, psi_dot, ca.vertcat(*gains), w0_rad_s)[:5]


def scale_factor_columns(psi, psi_dot, gains, w0_rad_s):
    """``B_s``: the attitude-error rate per unit gyro scale factor (x, y, z) in the input-driven model at zero
    error; about ``-diag(w_p)``, ``w_p`` the program frame's rate (eq. 9): the slews' yaw rate acts at full size."""
    return _input_driven_function()(psi, psi_dot, ca.vertcat(*gains), w0_rad_s)[5]
