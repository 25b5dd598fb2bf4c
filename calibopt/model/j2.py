"""The real Earth's orbit: two-body motion with the J2 zonal harmonic, and the orbital frame's full rotation.

The paper's gyrocompass (eq. 9) assumes a Keplerian orbit: the orbital frame turns about the orbit normal only,
at ``w0``. Under J2 the out-of-plane acceleration ``a_h`` turns the orbital plane, and the frame turns about the
local vertical as well. With ``r, v`` inertial position and velocity, ``h = r x v`` and the acceleration ``a``,
the frame ``Y0 = r / |r|`` (local vertical), ``Z0 = -h / |h|`` (minus the orbit normal), ``X0 = Y0 x Z0``
(calibopt's orbital frame, docs/physics.md) rotates relative to inertial space at (Vallado, *Fundamentals of
Astrodynamics*, 4th ed., sec. 3.3 for the LVLH frame; derivation below)

    omega = (h / r^2) h_hat + (r a_h / h) r_hat,        a_h = a . h_hat

i.e. in the frame's own axes ``(X0, Y0, Z0)``: ``(0, r a_h / h, -h / r^2)``. The normal part is eq. (9)'s
``w0`` (``|r x v| / r^2``, exact for any orbit); the vertical part is what a gyrocompass reads as a yaw drift.

Derivation: ``d r_hat/dt = (v - (v . r_hat) r_hat) / r = omega x r_hat`` gives the in-plane part;
``d h_hat/dt = (r x a - (h_hat . (r x a)) h_hat) / h``; with ``a = a_r r_hat + a_t t_hat + a_h h_hat`` only
``a_h`` turns the normal: ``r x (a_h h_hat) = -r a_h t_hat`` (``t_hat = h_hat x r_hat``), so
``d h_hat/dt = -(r a_h / h) t_hat = omega x h_hat`` with ``omega . r_hat = r a_h / h``.

Units: km, km/s, km/s^2, s, rad (the Earth's constants of :mod:`calibopt.units`, WGS-84).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from calibopt.units import MU_EARTH_KM3_S2, R_EARTH_KM

#: The Earth's second zonal harmonic (EGM96 / WGS-84, unnormalised).
J2_EARTH = 1.08263e-3


def acceleration(r_km: np.ndarray, j2: float = J2_EARTH) -> np.ndarray:
    """Gravity [km/s^2] at inertial positions ``r_km`` (``(..., 3)``, z along the Earth's axis): point mass plus J2.

    ``a = -mu r / r^3 - (3/2) J2 mu R^2 / r^5 [(1 - 5 z^2/r^2) x, (1 - 5 z^2/r^2) y, (3 - 5 z^2/r^2) z]``
    (Vallado, eq. 8-30).
    """
    r = np.asarray(r_km, dtype=float)
    rn2 = np.sum(r * r, axis=-1, keepdims=True)
    rn = np.sqrt(rn2)
    a = -MU_EARTH_KM3_S2 * r / (rn2 * rn)
    if j2:
        z2 = r[..., 2:3] ** 2 / rn2
        k = -1.5 * j2 * MU_EARTH_KM3_S2 * R_EARTH_KM**2 / (rn2 * rn2 * rn)
        a = a + k * np.concatenate([(1 - 5 * z2) * r[..., 0:1], (1 - 5 * z2) * r[..., 1:2],
                                    (3 - 5 * z2) * r[..., 2:3]], axis=-1)
    return a


def state_from_elements(a_km: float, e: float, i_rad: float, raan_rad: float, argp_rad: float,
                        nu_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """Inertial position [km] and velocity [km/s] of osculating elements (true anomaly ``nu``; for a circular
    orbit ``argp + nu`` is the argument of latitude)."""
    p = a_km * (1 - e * e)
    r = p / (1 + e * math.cos(nu_rad))
    r_pf = np.array([r * math.cos(nu_rad), r * math.sin(nu_rad), 0.0])
    v_pf = math.sqrt(MU_EARTH_KM3_S2 / p) * np.array([-math.sin(nu_rad), e + math.cos(nu_rad), 0.0])
    co, so = math.cos(raan_rad), math.sin(raan_rad)
    ci, si = math.cos(i_rad), math.sin(i_rad)
    cw, sw = math.cos(argp_rad), math.sin(argp_rad)
    R = np.array([[co * cw - so * sw * ci, -co * sw - so * cw * ci, so * si],
                  [so * cw + co * sw * ci, -so * sw + co * cw * ci, -co * si],
                  [sw * si, cw * si, ci]])
    return R @ r_pf, R @ v_pf


@dataclass(frozen=True)
class Trajectory:
    """An orbit sampled at ``t_s``: inertial position, velocity and gravity acceleration (``(N, 3)``)."""

    t_s: np.ndarray
    r_km: np.ndarray
    v_km_s: np.ndarray
    a_km_s2: np.ndarray

    def frame_rate_rad_s(self) -> np.ndarray:
        """``(N, 3)``: the orbital frame's angular velocity relative to inertial space, in its own axes
        ``(X0, Y0, Z0)``: ``(0, r a_h / h, -h / r^2)`` (module docstring)."""
        return frame_rate_rad_s(self.r_km, self.v_km_s, self.a_km_s2)


def frame_rate_rad_s(r_km: np.ndarray, v_km_s: np.ndarray, a_km_s2: np.ndarray) -> np.ndarray:
    """The orbital frame's angular velocity in its own axes ``(X0, Y0, Z0)`` [rad/s] (module docstring)."""
    h = np.cross(r_km, v_km_s)
    hn = np.linalg.norm(h, axis=-1)
    rn = np.linalg.norm(r_km, axis=-1)
    a_h = np.sum(a_km_s2 * h, axis=-1) / hn
    out = np.zeros(np.shape(r_km))
    out[..., 1] = rn * a_h / hn
    out[..., 2] = -hn / rn**2
    return out


def orbital_frame(r_km: np.ndarray, v_km_s: np.ndarray) -> np.ndarray:
    """``(N, 3, 3)``: rows ``X0, Y0, Z0`` in inertial components (``Y0 = r/|r|``, ``Z0 = -h/|h|``)."""
    y0 = r_km / np.linalg.norm(r_km, axis=-1, keepdims=True)
    h = np.cross(r_km, v_km_s)
    z0 = -h / np.linalg.norm(h, axis=-1, keepdims=True)
    x0 = np.cross(y0, z0)
    return np.stack([x0, y0, z0], axis=-2)


def rk4_step(y: np.ndarray, h_s: float, j2: float = J2_EARTH) -> np.ndarray:
    """One classical RK4 step of the state ``y = (r [km], v [km/s])`` under :func:`acceleration`."""
    def f(z):
        return np.concatenate([z[3:], acceleration(z[:3], j2)])

    k1 = f(y)
    k2 = f(y + 0.5 * h_s * k1)
    k3 = f(y + 0.5 * h_s * k2)
    k4 = f(y + h_s * k3)
    return y + (h_s / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)


def propagate(r0_km: np.ndarray, v0_km_s: np.ndarray, t_s: np.ndarray, j2: float = J2_EARTH,
              max_step_s: float = 10.0) -> Trajectory:
    """Integrate the orbit from ``(r0, v0)`` at ``t = 0`` to the times ``t_s`` (increasing, >= 0): classical RK4
    with steps of at most ``max_step_s`` landing on every requested time (10 s steps hold a LEO orbit to a
    millimetre over a day: the error of RK4 per orbit is of order ``(n h)^4``)."""
    t = np.asarray(t_s, dtype=float)
    if t.ndim != 1 or (t.size and (t[0] < 0 or np.any(np.diff(t) < 0))):
        raise ValueError("t_s must be non-negative and increasing")

    y = np.concatenate([np.asarray(r0_km, float), np.asarray(v0_km_s, float)])
    now = 0.0
    out = np.empty((t.size, 6))
    for k, tk in enumerate(t):
        span = tk - now
        if span > 0:
            n = max(1, math.ceil(span / max_step_s - 1e-12))
            h = span / n
            for _ in range(n):
                y = rk4_step(y, h, j2)
            now = tk
        out[k] = y
    r, v = out[:, :3], out[:, 3:]
    return Trajectory(t, r, v, acceleration(r, j2))


def nodal_regression_rad_s(a_km: float, e: float, i_rad: float, j2: float = J2_EARTH) -> float:
    """Secular rate of the right ascension of the ascending node under J2 (Vallado, eq. 9-41):
    ``-(3/2) n J2 (R / p)^2 cos i``."""
    n = math.sqrt(MU_EARTH_KM3_S2 / a_km**3)
    p = a_km * (1 - e * e)
    return -1.5 * n * j2 * (R_EARTH_KM / p) ** 2 * math.cos(i_rad)
