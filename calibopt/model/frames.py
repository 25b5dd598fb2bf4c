"""Rotation helpers on CasADi symbols (the only place frames are defined).

Conventions (docs/physics.md, "Frames"):

* Orbital frame X0 Y0 Z0: Y0 up along the radius vector, X0 along the motion,
  Z0 = -orbit normal; it turns at ``w_O = (0, 0, -w0)`` in its own axes.
* All matrices here are *passive* direction-cosine matrices ``C_ba`` that map a
  vector's components in frame ``a`` to its components in frame ``b``.
* A small passive rotation by angles ``a = (roll, yaw, pitch)`` about (X, Y, Z) is
  ``I - [a x]``; this is the paper's PSK matrix
  ``[[1, theta, -alpha], [-theta, 1, beta], [alpha, -beta, 1]]`` with
  ``a = (beta, alpha, theta)``.
* Attitude angles use the paper's sequence yaw (about Y) -> pitch (about Z) ->
  roll (about X): ``C = R_x(roll) R_z(pitch) R_y(yaw)``.
"""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np


def skew(v: ca.SX) -> ca.SX:
    """Return the cross-product matrix ``[v x]`` so that ``[v x] w = v x w``."""
    return ca.vertcat(
        ca.horzcat(0, -v[2], v[1]),
        ca.horzcat(v[2], 0, -v[0]),
        ca.horzcat(-v[1], v[0], 0),
    )


def rot_x(angle_rad: ca.SX) -> ca.SX:
    """Passive rotation about X (roll) by ``angle_rad``."""
    c, s = ca.cos(angle_rad), ca.sin(angle_rad)
    return ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, c, s), ca.horzcat(0, -s, c))


def rot_y(angle_rad: ca.SX) -> ca.SX:
    """Passive rotation about Y (yaw) by ``angle_rad``: ``[[c,0,-s],[0,1,0],[s,0,c]]``."""
    c, s = ca.cos(angle_rad), ca.sin(angle_rad)
    return ca.vertcat(ca.horzcat(c, 0, -s), ca.horzcat(0, 1, 0), ca.horzcat(s, 0, c))


def rot_z(angle_rad: ca.SX) -> ca.SX:
    """Passive rotation about Z (pitch) by ``angle_rad``."""
    c, s = ca.cos(angle_rad), ca.sin(angle_rad)
    return ca.vertcat(ca.horzcat(c, s, 0), ca.horzcat(-s, c, 0), ca.horzcat(0, 0, 1))


def dcm_from_ypr(roll_rad: ca.SX, yaw_rad: ca.SX, pitch_rad: ca.SX) -> ca.SX:
    """DCM of the yaw -> pitch -> roll sequence, ``R_x(roll) R_z(pitch) R_y(yaw)``."""
    return rot_x(roll_rad) @ rot_z(pitch_rad) @ rot_y(yaw_rad)


def ypr_from_dcm(dcm: ca.SX) -> ca.SX:
    """Angles ``(roll, yaw, pitch)`` [rad] of ``dcm = R_x(roll) R_z(pitch) R_y(yaw)``.

    Row 0 of the product is ``(cp*cy, sp, -cp*sy)`` and column 1 is
    ``(sp, cr*cp, -sr*cp)``, which gives the three angles below.
    """
    pitch = ca.asin(dcm[0, 1])
    yaw = ca.atan2(-dcm[0, 2], dcm[0, 0])
    roll = ca.atan2(-dcm[2, 1], dcm[1, 1])
    return ca.vertcat(roll, yaw, pitch)


def dcm_from_quat(q: ca.SX) -> ca.SX:
    """Passive DCM of the unit quaternion ``q = (q0, q1, q2, q3)`` (scalar first).

    ``C = (q0^2 - |qv|^2) I + 2 qv qv^T - 2 q0 [qv x]`` (Shuster 1993, eq. 161),
    evaluated on ``q / |q|`` so a slightly unnormalised state still gives a rotation.
    """
    qn = q / ca.norm_2(q)
    q0, qv = qn[0], qn[1:4]
    return (q0**2 - ca.dot(qv, qv)) * ca.SX.eye(3) + 2 * (qv @ qv.T) - 2 * q0 * skew(qv)


def quat_rate(q: ca.SX, w_rel_rad_s: ca.SX) -> ca.SX:
    """Quaternion derivative for body rate ``w_rel`` relative to the reference frame.

    ``qv' = (q0 w - w x qv)/2``, ``q0' = -(w . qv)/2`` (Shuster 1993, eq. 305), which
    makes ``C' = -[w x] C`` for the DCM of :func:`dcm_from_quat`.
    """
    q0, qv = q[0], q[1:4]
    dq0 = -0.5 * ca.dot(w_rel_rad_s, qv)
    dqv = 0.5 * (q0 * w_rel_rad_s - ca.cross(w_rel_rad_s, qv))
    return ca.vertcat(dq0, dqv)


def euler_rate_matrix(roll_rad: ca.SX, pitch_rad: ca.SX) -> ca.SX:
    """Matrix ``B`` with ``w = B (roll', yaw', pitch')`` for ``R_x R_z R_y`` angles.

    ``w = e_x roll' + R_x(roll) e_z pitch' + R_x(roll) R_z(pitch) e_y yaw'`` in the
    rotated frame's axes.
    """
    rx = rot_x(roll_rad)
    col_roll = ca.DM([1, 0, 0])
    col_pitch = rx @ ca.DM([0, 0, 1])
    col_yaw = rx @ rot_z(pitch_rad) @ ca.DM([0, 1, 0])
    return ca.horzcat(col_roll, col_yaw, col_pitch)


def dcm_from_mrp(sigma: ca.SX) -> ca.SX:
    """Passive DCM of modified Rodrigues parameters ``sigma`` (Schaub & Junkins, *Analytical Mechanics of Space
    Systems*, eq. 3.152): ``C = I + (8 [s x]^2 - 4 (1 - s.s) [s x]) / (1 + s.s)^2``; ``I - 4 [sigma x]`` to first
    order, so ``4 sigma`` are the small rotation angles of ``I - [a x]``."""
    s2 = ca.dot(sigma, sigma)
    sk = skew(sigma)
    return ca.SX.eye(3) + (8 * sk @ sk - 4 * (1 - s2) * sk) / (1 + s2) ** 2


def mrp_rate_matrix(sigma: ca.SX) -> ca.SX:
    """``B`` of ``sigma' = B w / 4`` for the passive DCM of :func:`dcm_from_mrp` and the rate ``w`` of the rotated
    frame relative to the reference in its own axes (Schaub & Junkins, eq. 3.163):
    ``B = (1 - s.s) I + 2 [s x] + 2 s s^T``."""
    return (1 - ca.dot(sigma, sigma)) * ca.SX.eye(3) + 2 * skew(sigma) + 2 * sigma @ sigma.T


def quat_mul_left(dq: ca.SX, q: ca.SX) -> ca.SX:
    """Hamilton product ``dq (x) q`` (scalar first)."""
    w1, v1, w2, v2 = dq[0], dq[1:4], q[0], q[1:4]
    return ca.vertcat(w1 * w2 - ca.dot(v1, v2), w1 * v2 + w2 * v1 + ca.cross(v1, v2))


# --------------------------------------------------------------------------- numeric evaluation
# The numeric layers evaluate the symbolic definitions above (never a NumPy copy of them).


@functools.cache
def _numeric() -> dict[str, ca.Function]:
    r, y, p = ca.SX.sym("roll"), ca.SX.sym("yaw"), ca.SX.sym("pitch")
    m = ca.SX.sym("dcm", 3, 3)
    q = ca.SX.sym("q", 4)
    d = ca.SX.sym("d", 3)
    small = quat_mul_left(ca.vertcat(1, 0.5 * d), q)
    jac = ca.substitute(ca.jacobian(small, d), d, ca.SX.zeros(3))
    return {
        "dcm_ypr": ca.Function("dcm_ypr", [r, y, p], [dcm_from_ypr(r, y, p)]),
        "ypr": ca.Function("ypr_from_dcm", [m], [ypr_from_dcm(m)]),
        "dcm_quat": ca.Function("dcm_from_quat", [q], [dcm_from_quat(q)]),
        "retract": ca.Function("quat_retract", [q, d], [small / ca.norm_2(small)]),
        "left_jac": ca.Function("quat_left_jacobian", [q], [jac]),
    }


def dcm_ypr(roll_rad: float, yaw_rad: float, pitch_rad: float) -> np.ndarray:
    """Numeric :func:`dcm_from_ypr`."""
    return np.array(_numeric()["dcm_ypr"](roll_rad, yaw_rad, pitch_rad))


def ypr(dcm: np.ndarray) -> np.ndarray:
    """Numeric :func:`ypr_from_dcm`: ``(roll, yaw, pitch)`` [rad]."""
    return np.array(_numeric()["ypr"](dcm)).ravel()


def quat_left_jacobian(q: np.ndarray) -> np.ndarray:
    """``(4, 3)``: derivative of ``(1, d/2) (x) q`` with respect to a small body rotation ``d`` at 0."""
    return np.array(_numeric()["left_jac"](q))


def quat_retract(q: np.ndarray, d: np.ndarray) -> np.ndarray:
    """``normalise((1, d/2) (x) q)``: ``q`` turned by the small rotation ``d`` [rad]."""
    return np.array(_numeric()["retract"](q, d)).ravel()


def quat_from_dcm(dcm: np.ndarray) -> np.ndarray:
    """Scalar-first quaternion whose passive DCM (:func:`dcm_from_quat`) is ``dcm``.

    The passive DCM of a quaternion is the transpose of its active rotation matrix.
    """
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(np.asarray(dcm).T).as_quat()
    qq = np.array([w, x, y, z])
    return qq if w >= 0 else -qq


def attitude_of(x0: np.ndarray, psi0_rad: float) -> dict[str, float]:
    """(roll, yaw, pitch) [rad] of the body attitude (quaternion ``x0[:4]``) relative to the program frame."""
    e = np.array(_numeric()["dcm_quat"](x0[:4])) @ dcm_ypr(0.0, psi0_rad, 0.0).T
    roll, yaw, pitch = ypr(e)
    return {"roll": float(roll), "yaw": float(yaw), "pitch": float(pitch)}
