"""The nonlinear 3D orbital gyrocompass in CasADi, built once and frozen.

This module is the only place that creates CasADi symbols for the closed loop.
Everything numeric (simulator, linearisation, estimation) consumes the frozen
:class:`GyrocompassModel` and its ``casadi.Function`` objects.

Physics (equation numbers of the source paper, see ``docs/physics.md``):

* true attitude: quaternion of the body relative to the orbital frame, with
  ``C' = -[w_rel x] C`` and ``w_rel = w_body - C (0, 0, -w0)`` (no small angles);
* Earth horizon sensor, eq. (10): the sensor frame is the body turned by the
  mounting error ``rho``; it reads roll and pitch of the true local vertical in its
  axes (``theta_h = asin(v_x)``, ``gamma_h = atan2(-v_z, v_y)``) plus its biases
  ``e_gamma``, ``e_theta`` and noise;
* rate gyros, eq. (11): ``(p, q, r) = (I + S)(I - [delta x]) w + D + noise``;
* on-board gyrocompass, eq. (9): correction signals
  ``eps = gamma_h - d_gamma``, ``mu = theta_h - d_theta``,
  ``lam = eps cos(psi_p) + mu sin(psi_p)``, correction vector
  ``c = (k1 eps, -k2 lam, k3 mu)``, program-frame rate
  ``w_p = R_y(psi_p) (0, 0, -w0_hat) + (0, psi_p', 0)`` and
  ``Delta' = Delta x w_p + c + (p, q, r) - w_p``;
* stabilisation: "ideal" (Delta = 0, the body turns so that the corrected gyro
  reading equals ``w_p - c``) or "finite" (a first-order rate loop of time constant
  ``tau`` and an attitude gain on Delta, so Delta is a real state).

Calibration corrections estimated by the four-position method are subtracted
from the readings on board: ``gamma_h - c_roll``, ``theta_h - c_pitch``,
``(p, q, r) - D_hat``.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from functools import cache

import casadi as ca

from calibopt.model import frames

#: Parameters of the simulator, in order (SI units: rad, rad/s, 1/s, dimensionless).
PARAM_NAMES: tuple[str, ...] = (
    "ehs_mount_x_rad",  # rho_x, eq. (10)
    "ehs_mount_y_rad",  # rho_y (does not enter the reading)
    "ehs_mount_z_rad",  # rho_z
    "ehs_bias_roll_rad",  # e_gamma
    "ehs_bias_pitch_rad",  # e_theta
    "gyro_misalignment_x_rad",  # delta_x, eq. (11)
    "gyro_misalignment_y_rad",
    "gyro_misalignment_z_rad",
    "gyro_drift_x_rad_s",  # D_x
    "gyro_drift_y_rad_s",
    "gyro_drift_z_rad_s",
    "gyro_scale_factor_x",  # S_x (dimensionless, default 0)
    "gyro_scale_factor_y",
    "gyro_scale_factor_z",
    "k1_1_s",  # gyrocompass gains, eq. (9)
    "k2_1_s",
    "k3_1_s",
    "w0_rad_s",  # true orbital rate
    "w0_onboard_rad_s",  # on-board computed orbital rate
    "corr_ehs_roll_rad",  # calibration corrections subtracted on board
    "corr_ehs_pitch_rad",
    "corr_gyro_drift_x_rad_s",
    "corr_gyro_drift_y_rad_s",
    "corr_gyro_drift_z_rad_s",
    "stab_gain_1_s",  # finite stabilisation: attitude gain on Delta
    "stab_inv_tau_1_s",  # finite stabilisation: 1 / rate-loop time constant
)
#: The instrument errors (a prefix of :data:`PARAM_NAMES`).
ERROR_NAMES: tuple[str, ...] = PARAM_NAMES[:14]
#: The finite attitude loop's parameters, estimable as nuisance (``estimation.fit_stabilisation``).
LOOP_PARAM_NAMES: tuple[str, ...] = ("stab_gain_1_s", "stab_inv_tau_1_s")
#: Noise inputs, held constant over one integration step.
NOISE_NAMES: tuple[str, ...] = (
    "ehs_roll_noise_rad",
    "ehs_pitch_noise_rad",
    "gyro_x_noise_rad_s",
    "gyro_y_noise_rad_s",
    "gyro_z_noise_rad_s",
)
#: Orbital-frame input at one instant [rad/s]: the offsets of the orbital frame's angular velocity relative to
#: inertial space (in its own axes X0, Y0, Z0) from the paper's ``(0, 0, -w0)``, then of the on-board
#: gyrocompass's orbital-frame rate from ``(0, 0, -w0_hat)`` (:mod:`calibopt.model.orbit`). All zero on a
#: point-mass circular orbit; an eccentric one moves the Z components; J2 adds the Y component (the frame turning
#: about the local vertical, ``r a_h / h``, :mod:`calibopt.model.j2`).
ORBIT_INPUT_NAMES: tuple[str, ...] = (
    *(f"w_orbit_{a}_offset_rad_s" for a in "xyz"),
    *(f"w_orbit_onboard_{a}_offset_rad_s" for a in "xyz"),
)
#: Columns of the orbital-frame input at one instant.
N_ORBIT_INPUTS = len(ORBIT_INPUT_NAMES)
#: Program input of one RK4 step: yaw and yaw rate at t, t + h/2, t + h, then the orbital-frame
#: offsets at the same three instants.
PROGRAM_INPUT_NAMES: tuple[str, ...] = (
    "psi_p_rad@t",
    "psi_p_dot_rad_s@t",
    "psi_p_rad@t+h/2",
    "psi_p_dot_rad_s@t+h/2",
    "psi_p_rad@t+h",
    "psi_p_dot_rad_s@t+h",
    *(f"{name}@{at}" for at in ("t", "t+h/2", "t+h") for name in ORBIT_INPUT_NAMES),
)
#: First column of the orbital-frame input of each RK4 node (t, t + h/2, t + h) in the program input.
ORBIT_INPUT_COLUMNS: tuple[int, int, int] = (6, 6 + N_ORBIT_INPUTS, 6 + 2 * N_ORBIT_INPUTS)
#: Columns of the program input per RK4 step.
N_PROGRAM_INPUTS = len(PROGRAM_INPUT_NAMES)
#: Outputs recorded at every step (rad): attitude error of the body relative to
#: the ideal program attitude R_y(psi_p) (yaw -> pitch -> roll angles), and the
#: on-board correction signals of eq. (9).
OUTPUT_NAMES: tuple[str, ...] = ("roll", "yaw", "pitch", "eps", "mu", "lam")

PARAM_INDEX = {name: i for i, name in enumerate(PARAM_NAMES)}


class Kinematics(str, Enum):
    """How the on-board software propagates its frame against the body (``Delta`` of eq. 9; finite loop only)."""

    SMALL_ANGLE = "small_angle"  #: eq. (9) as printed: ``Delta' = Delta x w_p + c + (p, q, r) - w_p``
    #: the on-board frame kept as a rotation (flight software's DCM or quaternion) with the same corrections;
    #: ``Delta`` are the yaw -> pitch -> roll angles of the body relative to it
    ROTATION = "rotation"


class Stabilisation(str, Enum):
    """How the attitude controller follows the program frame."""

    IDEAL = "ideal"  #: Delta = 0: the body follows the program frame exactly
    FINITE = "finite"  #: first-order rate loop plus attitude gain; Delta is a state


@dataclass(frozen=True)
class GyrocompassModel:
    """Frozen CasADi functions of the closed loop; see the module docstring.

    ``ode(x, p, psi_p, psi_p_dot, noise, w_orb) -> xdot`` (``w_orb``: :data:`ORBIT_INPUT_NAMES`);
    ``outputs(x, p, psi_p, noise) -> y`` (:data:`OUTPUT_NAMES`);
    ``step(x, p, u, noise, dt) -> (x_next, y_at_t)``: one classical RK4 step, where
    ``u`` holds the program yaw and rate at t, t + dt/2 and t + dt, then the orbital-rate
    offsets at the same instants (:data:`PROGRAM_INPUT_NAMES`).
    """

    stabilisation: Stabilisation
    state_names: tuple[str, ...]
    ode: ca.Function
    outputs: ca.Function
    step: ca.Function
    kinematics: Kinematics = Kinematics.SMALL_ANGLE

    @property
    def nx(self) -> int:
        return len(self.state_names)


def _params(p: ca.SX) -> dict[str, ca.SX]:
    return {name: p[i] for i, name in enumerate(PARAM_NAMES)}


def _gyro_matrix(prm: dict[str, ca.SX]) -> ca.SX:
    """``(I + S)(I - [delta x])`` of eq. (11)."""
    delta = ca.vertcat(
        prm["gyro_misalignment_x_rad"], prm["gyro_misalignment_y_rad"], prm["gyro_misalignment_z_rad"]
    )
    scale = ca.diag(
        ca.vertcat(
            1 + prm["gyro_scale_factor_x"], 1 + prm["gyro_scale_factor_y"], 1 + prm["gyro_scale_factor_z"]
        )
    )
    return scale @ (ca.SX.eye(3) - frames.skew(delta))


def _drift(prm: dict[str, ca.SX], prefix: str = "") -> ca.SX:
    return ca.vertcat(*(prm[f"{prefix}gyro_drift_{ax}_rad_s"] for ax in "xyz"))


def ehs_reading(c_bo: ca.SX, prm: dict[str, ca.SX], noise: ca.SX) -> tuple[ca.SX, ca.SX]:
    """Roll and pitch read by the Earth horizon sensor, eq. (10), nonlinear [rad].

    The local vertical ``Y0`` in sensor axes is ``C_sb C_bo (0, 1, 0)`` with the
    mounting rotation ``C_sb = R_x(rho_x) R_z(rho_z) R_y(rho_y)``; for small angles
    the reading is ``gamma + rho_x + e_gamma`` and ``theta + rho_z + e_theta``.
    """
    c_sb = frames.dcm_from_ypr(prm["ehs_mount_x_rad"], prm["ehs_mount_y_rad"], prm["ehs_mount_z_rad"])
    v = c_sb @ c_bo[:, 1]
    gamma_h = ca.atan2(-v[2], v[1]) + prm["ehs_bias_roll_rad"] + noise[0]
    theta_h = ca.asin(v[0]) + prm["ehs_bias_pitch_rad"] + noise[1]
    return gamma_h, theta_h


def onboard(
    c_bo: ca.SX, delta_stab: ca.SX, prm: dict[str, ca.SX], psi: ca.SX, psi_dot: ca.SX, noise: ca.SX
) -> dict[str, ca.SX]:
    """The on-board gyrocompass algorithm, eq. (9), with calibration corrections."""
    gamma_h, theta_h = ehs_reading(c_bo, prm, noise)
    eps = gamma_h - prm["corr_ehs_roll_rad"] - delta_stab[0]
    mu = theta_h - prm["corr_ehs_pitch_rad"] - delta_stab[2]
    return {"eps": eps, "mu": mu, **loop_command(eps, mu, prm, psi, psi_dot)}


def loop_command(eps: ca.SX, mu: ca.SX, prm: dict[str, ca.SX], psi: ca.SX, psi_dot: ca.SX) -> dict[str, ca.SX]:
    """Eq. (9) from the correction signals ``eps``, ``mu``: ``lam``, the correction vector ``c`` and ``w_p``."""
    lam = eps * ca.cos(psi) + mu * ca.sin(psi)
    corr = ca.vertcat(prm["k1_1_s"] * eps, -prm["k2_1_s"] * lam, prm["k3_1_s"] * mu)
    w_o_hat = prm.get("w_orbit_onboard", ca.vertcat(0, 0, -prm["w0_onboard_rad_s"]))
    w_p = frames.rot_y(psi) @ w_o_hat + ca.vertcat(0, psi_dot, 0)
    return {"lam": lam, "corr": corr, "w_p": w_p}


def body_rate_ideal(
    c_bo: ca.SX, prm: dict[str, ca.SX], psi: ca.SX, psi_dot: ca.SX, noise: ca.SX
) -> tuple[ca.SX, dict[str, ca.SX]]:
    """Absolute body rate [rad/s] under ideal stabilisation (Delta = 0 in eq. 9).

    The controller turns the body so that the corrected gyro reading equals
    ``w_p - c``: ``(I + S)(I - [delta x]) w + D + n - D_hat = w_p - c``.
    """
    sig = onboard(c_bo, ca.SX.zeros(3), prm, psi, psi_dot, noise)
    return _ideal_rate(sig, prm, noise[2:5]), sig


def _ideal_rate(cmd: dict[str, ca.SX], prm: dict[str, ca.SX], gyro_noise: ca.SX) -> ca.SX:
    """Solve ``(I + S)(I - [delta x]) w + D + n - D_hat = w_p - c`` for the body rate ``w``."""
    rhs = cmd["w_p"] - cmd["corr"] + _drift(prm, "corr_") - _drift(prm) - gyro_noise
    return ca.solve(_gyro_matrix(prm), rhs)


def body_rate_from_signals(prm: dict[str, ca.SX], eps: ca.SX, mu: ca.SX, psi: ca.SX, psi_dot: ca.SX) -> ca.SX:
    """Absolute body rate under ideal stabilisation when the loop is driven by given signals ``eps``, ``mu``.

    The input-driven form of the loop (docs/estimation.md): the recorded correction signals are
    the loop's input, whatever the sensor error in them.
    """
    return _ideal_rate(loop_command(eps, mu, prm, psi, psi_dot), prm, ca.SX.zeros(3))


def _rel_rate(c_bo: ca.SX, w_body: ca.SX, prm: dict[str, ca.SX]) -> ca.SX:
    """Body rate relative to the orbital frame, in body axes (the frame turns at ``prm["w_orbit"]`` in its own axes,
    ``(0, 0, -w0)`` on the paper's orbit)."""
    return w_body - c_bo @ prm.get("w_orbit", ca.vertcat(0, 0, -prm["w0_rad_s"]))


def _attitude_error(c_bo: ca.SX, psi: ca.SX) -> ca.SX:
    """(roll, yaw, pitch) of ``E = C_bo R_y(psi_p)^T``: body relative to the ideal program attitude."""
    return frames.ypr_from_dcm(c_bo @ frames.rot_y(psi).T)


def _build(stabilisation: Stabilisation, kinematics: Kinematics) -> GyrocompassModel:
    p = ca.SX.sym("p", len(PARAM_NAMES))
    psi = ca.SX.sym("psi_p")
    psi_dot = ca.SX.sym("psi_p_dot")
    noise = ca.SX.sym("noise", len(NOISE_NAMES))
    w_orb = ca.SX.sym("w_orb", N_ORBIT_INPUTS)
    prm = _params(p)
    # the orbital frame's rate and the on-board one at this instant (orbit.py): the paper's (0, 0, -w0) + 0 on a
    # point-mass circular orbit
    prm["w_orbit"] = ca.vertcat(0, 0, -prm["w0_rad_s"]) + w_orb[0:3]
    prm["w_orbit_onboard"] = ca.vertcat(0, 0, -prm["w0_onboard_rad_s"]) + w_orb[3:6]
    if stabilisation is Stabilisation.IDEAL:
        state_names = ("q0", "q1", "q2", "q3")
        x = ca.SX.sym("x", 4)
        c_bo = frames.dcm_from_quat(x)
        w_body, sig = body_rate_ideal(c_bo, prm, psi, psi_dot, noise)
        xdot = frames.quat_rate(x, _rel_rate(c_bo, w_body, prm))
    else:
        rotation = kinematics is Kinematics.ROTATION
        # small_angle: Delta itself; rotation: 4 x the modified Rodrigues parameters of the body relative to the
        # on-board frame (equal to Delta to first order)
        frame_names = ("s_gamma", "s_psi", "s_theta") if rotation else ("d_gamma", "d_psi", "d_theta")
        state_names = ("q0", "q1", "q2", "q3", *frame_names, "wx", "wy", "wz")
        x = ca.SX.sym("x", 10)
        c_bo = frames.dcm_from_quat(x[0:4])
        w_body = x[7:10]
        if rotation:
            sigma = x[4:7] / 4
            c_bp = frames.dcm_from_mrp(sigma)  # the body relative to the on-board frame
            delta_stab = frames.ypr_from_dcm(c_bp)
        else:
            delta_stab = x[4:7]
        sig = onboard(c_bo, delta_stab, prm, psi, psi_dot, noise)
        gyro = _gyro_matrix(prm)
        measured = gyro @ w_body + _drift(prm) + noise[2:5] - _drift(prm, "corr_")
        # the rate the loop commands: the on-board frame's (w_p - c), in body axes with the rotation kept on board
        frame_rate = c_bp @ (sig["w_p"] - sig["corr"]) if rotation else sig["w_p"] - sig["corr"]
        command = frame_rate - prm["stab_gain_1_s"] * delta_stab
        w_target = ca.solve(gyro, command + _drift(prm, "corr_") - _drift(prm) - noise[2:5])
        if rotation:
            # the on-board frame turns at w_p - c in its own axes, the body at the measured rate: the body's rate
            # relative to it in body axes, and the MRP kinematics (eq. 9 is its first order in Delta)
            d_frame = frames.mrp_rate_matrix(sigma) @ (measured - frame_rate)
        else:
            d_frame = ca.cross(delta_stab, sig["w_p"]) + sig["corr"] + measured - sig["w_p"]  # eq. (9)
        d_w = prm["stab_inv_tau_1_s"] * (w_target - w_body)
        xdot = ca.vertcat(frames.quat_rate(x[0:4], _rel_rate(c_bo, w_body, prm)), d_frame, d_w)
    y = ca.vertcat(_attitude_error(c_bo, psi), sig["eps"], sig["mu"], sig["lam"])

    ode = ca.Function("gyrocompass_ode", [x, p, psi, psi_dot, noise, w_orb], [xdot],
                      ["x", "p", "psi_p", "psi_p_dot", "noise", "w_orb"], ["xdot"])
    outputs = ca.Function("gyrocompass_outputs", [x, p, psi, noise], [y],
                          ["x", "p", "psi_p", "noise"], ["y"])

    # One classical RK4 step; the program input gives psi_p and its rate at the three
    # RK4 nodes, so a slew that starts or ends on a step boundary is integrated exactly
    # as smooth as the program is inside the step.
    u = ca.SX.sym("u", len(PROGRAM_INPUT_NAMES))
    dt = ca.SX.sym("dt")
    o_t, o_mid, o_end = (u[c: c + N_ORBIT_INPUTS] for c in ORBIT_INPUT_COLUMNS)
    k1 = ode(x, p, u[0], u[1], noise, o_t)
    k2 = ode(x + 0.5 * dt * k1, p, u[2], u[3], noise, o_mid)
    k3 = ode(x + 0.5 * dt * k2, p, u[2], u[3], noise, o_mid)
    k4 = ode(x + dt * k3, p, u[4], u[5], noise, o_end)
    x_next = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    step = ca.Function("gyrocompass_rk4_step", [x, p, u, noise, dt], [x_next, outputs(x, p, u[0], noise)],
                       ["x", "p", "u", "noise", "dt"], ["x_next", "y"])
    return GyrocompassModel(stabilisation, state_names, ode, outputs, step, kinematics)


def estimable_names(stabilisation: Stabilisation | str) -> tuple[str, ...]:
    """The parameters the estimator has Jacobians for: the instrument errors, and the loop's with finite
    stabilisation (in this order; a prefix of them is :data:`ERROR_NAMES`)."""
    return ERROR_NAMES + (LOOP_PARAM_NAMES if Stabilisation(stabilisation) is Stabilisation.FINITE else ())


def estimable_index(stabilisation: Stabilisation | str) -> list[int]:
    """Positions of :func:`estimable_names` in :data:`PARAM_NAMES`."""
    return [PARAM_INDEX[n] for n in estimable_names(stabilisation)]


def model_kinematics(stabilisation: Stabilisation | str, kinematics: Kinematics | str | None) -> Kinematics:
    """The kinematics a model is built with: ideal stabilisation has no on-board frame state (Delta = 0), so both
    forms are the same model there and share it."""
    if Stabilisation(stabilisation) is Stabilisation.IDEAL or kinematics is None:
        return Kinematics.SMALL_ANGLE
    return Kinematics(kinematics)


def model_tag(stabilisation: Stabilisation | str, kinematics: Kinematics | str | None = None) -> str:
    """A model's name in generated code and caches: ``ideal``, ``finite``, ``finite_rotation``."""
    kin = model_kinematics(stabilisation, kinematics)
    return Stabilisation(stabilisation).value + ("_rotation" if kin is Kinematics.ROTATION else "")


@cache
def _cached_model(stabilisation: Stabilisation, kinematics: Kinematics) -> GyrocompassModel:
    return _build(stabilisation, kinematics)


def build_model(stabilisation: Stabilisation | str = Stabilisation.IDEAL,
                kinematics: Kinematics | str | None = None) -> GyrocompassModel:
    """Return the frozen closed-loop model for a stabilisation mode and on-board kinematics (built once per
    process)."""
    stab = Stabilisation(stabilisation)
    return _cached_model(stab, model_kinematics(stab, kinematics))
