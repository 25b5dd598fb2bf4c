"""The commanded attitude as operations take it: quaternions of the body with respect to the orbital frame and to
an inertial frame (numpy; the CasADi model's frames are :mod:`calibopt.model.frames`).

Conventions (docs/physics.md, "Frames"; docs/operations.md):

* The orbital frame X0 Y0 Z0 of the paper: Y0 up along the radius vector, X0 along the motion in the local
  horizontal plane, Z0 = -orbit normal. In CCSDS terms (RTN: R = r/|r|, N = h/|h|, T = N x R) it is
  X0 = T, Y0 = R, Z0 = -N.
* The commanded body frame at program yaw ``psi`` is the orbital frame turned by ``psi`` about Y0 (the paper's
  yaw, eq. 9): the passive DCM ``C_bo = R_y(psi)``.
* A quaternion ``(q1, q2, q3, qc)`` is scalar last and *passive* (Shuster 1993): ``C(q) = (qc^2 - |q|^2) I +
  2 q q^T - 2 qc [q x]`` maps a vector's components in the reference frame to its components in the body
  frame (CCSDS ``ATTITUDE_DIR = A2B`` with A the reference frame, B the body). A yaw ``psi`` about Y0 is
  ``(0, sin(psi/2), 0, cos(psi/2))`` with respect to the orbital frame.
"""

from __future__ import annotations

import numpy as np

#: ``C_{orbital <- RTN}``: the paper's orbital axes in RTN components (rows X0 = T, Y0 = R, Z0 = -N).
C_ORBITAL_FROM_RTN = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def dcm_yaw(psi_rad: np.ndarray) -> np.ndarray:
    """``(N, 3, 3)`` passive rotations about Y by ``psi_rad`` (:func:`calibopt.model.frames.rot_y`)."""
    psi = np.atleast_1d(np.asarray(psi_rad, dtype=float))
    c, s = np.cos(psi), np.sin(psi)
    out = np.zeros((psi.size, 3, 3))
    out[:, 0, 0], out[:, 0, 2], out[:, 1, 1], out[:, 2, 0], out[:, 2, 2] = c, -s, 1.0, s, c
    return out


def quat_from_dcm(C: np.ndarray) -> np.ndarray:
    """``(N, 4)`` scalar-last passive quaternions of ``(N, 3, 3)`` DCMs (Shepperd's method: the largest of the
    four squared components first, so every branch is well conditioned); ``qc >= 0``."""
    C = np.asarray(C, dtype=float).reshape(-1, 3, 3)
    tr = np.trace(C, axis1=1, axis2=2)
    cand = np.stack([1 + 2 * C[:, 0, 0] - tr, 1 + 2 * C[:, 1, 1] - tr, 1 + 2 * C[:, 2, 2] - tr, 1 + tr], axis=1)
    k = np.argmax(cand, axis=1)
    q = np.zeros((C.shape[0], 4))
    # off-diagonal sums and differences of the passive DCM (C = (qc^2 - |q|^2) I + 2 q q^T - 2 qc [q x])
    d12, d20, d01 = C[:, 1, 2] - C[:, 2, 1], C[:, 2, 0] - C[:, 0, 2], C[:, 0, 1] - C[:, 1, 0]
    s01, s02, s12 = C[:, 0, 1] + C[:, 1, 0], C[:, 0, 2] + C[:, 2, 0], C[:, 1, 2] + C[:, 2, 1]
    for b in range(4):
        m = k == b
        if not m.any():
            continue
        r = np.sqrt(cand[m, b])  # 2 |component b|
        if b == 3:
            q[m] = np.stack([d12[m] / r, d20[m] / r, d01[m] / r, r / 1.0], axis=1) / 2
        elif b == 0:
            q[m] = np.stack([r, s01[m] / r, s02[m] / r, d12[m] / r], axis=1) / 2
        elif b == 1:
            q[m] = np.stack([s01[m] / r, r, s12[m] / r, d20[m] / r], axis=1) / 2
        else:
            q[m] = np.stack([s02[m] / r, s12[m] / r, r, d01[m] / r], axis=1) / 2
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return np.where(q[:, 3:4] < 0, -q, q) + 0.0  # + 0.0: no -0 in what is written


def dcm_from_quat(q: np.ndarray) -> np.ndarray:
    """``(N, 3, 3)`` passive DCMs of scalar-last quaternions (the inverse of :func:`quat_from_dcm`)."""
    q = np.asarray(q, dtype=float).reshape(-1, 4)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    v, w = q[:, :3], q[:, 3]
    out = (w**2 - np.sum(v * v, axis=1))[:, None, None] * np.eye(3) + 2 * v[:, :, None] * v[:, None, :]
    sk = np.zeros_like(out)
    sk[:, 0, 1], sk[:, 0, 2], sk[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    sk[:, 1, 0], sk[:, 2, 0], sk[:, 2, 1] = v[:, 2], -v[:, 1], v[:, 0]
    return out - 2 * w[:, None, None] * sk


def continuous(q: np.ndarray) -> np.ndarray:
    """``q`` with signs flipped so that consecutive quaternions are on the same side (no jump between ``q`` and
    ``-q``, the same attitude: an interpolating reader then takes the short way)."""
    q = np.array(q, dtype=float)
    for i in range(1, len(q)):
        if np.dot(q[i], q[i - 1]) < 0:
            q[i] = -q[i]
    return q


def rtn_from_inertial(r_km: np.ndarray, v_km_s: np.ndarray) -> np.ndarray:
    """``(N, 3, 3)`` ``C_{RTN <- inertial}``: rows R = r/|r|, T = N x R, N = (r x v)/|r x v|."""
    r = np.asarray(r_km, dtype=float).reshape(-1, 3)
    v = np.asarray(v_km_s, dtype=float).reshape(-1, 3)
    R = r / np.linalg.norm(r, axis=1, keepdims=True)
    h = np.cross(r, v)
    N = h / np.linalg.norm(h, axis=1, keepdims=True)
    T = np.cross(N, R)
    return np.stack([R, T, N], axis=1)


def body_quaternions(psi_rad: np.ndarray, r_km: np.ndarray | None = None, v_km_s: np.ndarray | None = None,
                     continuous_signs: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """At program yaws ``psi_rad``: the body's quaternion with respect to the orbital frame, to RTN, and (with the
    orbit's inertial position and velocity at the same instants) to the inertial frame; each ``(N, 4)``,
    sign-continuous along the samples (an ephemeris), or each with ``qc >= 0`` (``continuous_signs=False``: rows
    of a table)."""
    signs = continuous if continuous_signs else (lambda q: q)
    c_bo = dcm_yaw(psi_rad)
    c_b_rtn = c_bo @ C_ORBITAL_FROM_RTN
    q_in = None
    if r_km is not None:
        q_in = signs(quat_from_dcm(c_b_rtn @ rtn_from_inertial(r_km, v_km_s)))
    return signs(quat_from_dcm(c_bo)), signs(quat_from_dcm(c_b_rtn)), q_in
