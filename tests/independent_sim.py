"""An independent simulator of the gyrocompass in flight, for checking calibopt's estimator from outside.

Nothing here comes from calibopt's model: the spacecraft's orbit is integrated in inertial axes (RK4 on
position and velocity, started from the Keplerian elements; two-body, or with the Earth's J2 from the gradient
of its potential, z along the Earth's axis, ``j2=True`` with an inclination and RAAN), the
orbital frame is built from the position and velocity at every instant (Y0 = r/|r|, Z0 = -h/|h|,
X0 = Y0 x Z0), the body attitude is a direction-cosine matrix relative to inertial axes, and the
attitude loop is a rigid body with an angular-acceleration command (a PD law on the gyrocompass
error, natural frequency wn and damping zeta) or ideal rate following. The instruments are those
of the paper: the Earth sensor reads roll ``atan2(-v_z, v_y)`` and pitch ``asin(v_x)`` of the local
vertical in its axes plus biases and noise (eq. 10); the gyros ``(I + S)(I - [delta x]) w + D + n``
(eq. 11); the on-board gyrocompass is eq. (9), its orbital rate a constant, the instantaneous one
(``|r x v| / |r|^2``, what navigation would supply) or the orbital frame's whole angular velocity from navigation
(``onboard_rate="navigation_vector"``: from the time derivative of the frame's DCM built from r, v and the
acceleration). The flight software propagates its frame as eq. (9)'s small-angle vector Delta or as a rotation
(``kinematics="rotation"``: the DCM of the body relative to its frame, ``C' = -[w_m x] C + C [(w_p - c) x]``,
Delta its yaw -> pitch -> roll angles, the loop commanding the frame's rate in body axes).

Vectorised over draws; telemetry rows are the signals at every Earth-sensor sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

MU_KM3_S2 = 398600.4418


def _skew(v):
    z = np.zeros(v.shape[:-1])
    return np.stack([np.stack([z, -v[..., 2], v[..., 1]], -1), np.stack([v[..., 2], z, -v[..., 0]], -1),
                     np.stack([-v[..., 1], v[..., 0], z], -1)], -2)


def _ry(a):
    """Passive rotation about Y by ``a`` (components in the rotated frame)."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])


def _rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])


def _rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass
class Spacecraft:
    """Errors are per draw arrays ``(n,)`` or ``(n, 3)``; SI units."""

    n: int
    mean_motion_rad_s: float
    eccentricity: float = 0.0
    argument_of_perigee_rad: float = 0.0
    mean_anomaly_rad: float = 0.0
    gains: tuple[float, float, float] = (0.03, 0.2, 0.03)
    onboard_navigation: bool = False
    loop: str = "ideal"  # ideal | second_order
    inclination_rad: float = 0.0
    raan_rad: float = 0.0
    j2: bool = False
    onboard_rate: str = ""  # constant | navigation | navigation_vector ("": from onboard_navigation)
    kinematics: str = "small_angle"  # small_angle | rotation
    wn_rad_s: float = 0.2
    zeta: float = 0.7
    ehs_bias: np.ndarray = None  # (n, 2) roll, pitch
    mount: np.ndarray = None  # (n, 3) rho_x, rho_y, rho_z
    misalignment: np.ndarray = None  # (n, 3)
    drift: np.ndarray = None  # (n, 3)
    scale: np.ndarray = None  # (n, 3)
    ehs_white_rad: float = 0.0
    ehs_gm_rad: float = 0.0
    ehs_gm_time_s: float = 300.0
    arw_rad_sqrt_s: float = 0.0
    seed: int = 0
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        z = np.zeros
        self.ehs_bias = z((self.n, 2)) if self.ehs_bias is None else np.asarray(self.ehs_bias, float)
        self.mount = z((self.n, 3)) if self.mount is None else np.asarray(self.mount, float)
        self.misalignment = z((self.n, 3)) if self.misalignment is None else np.asarray(self.misalignment, float)
        self.drift = z((self.n, 3)) if self.drift is None else np.asarray(self.drift, float)
        self.scale = z((self.n, 3)) if self.scale is None else np.asarray(self.scale, float)
        if not self.onboard_rate:
            self.onboard_rate = "navigation" if self.onboard_navigation else "constant"


J2 = 1.08263e-3
R_KM = 6378.137


def _gravity(r, j2):
    """Two-body + J2: the gradient of ``U = mu/r (1 - J2 (R/r)^2 (3 sin^2(lat) - 1) / 2)`` (z: the Earth's axis),
    written out: ``dU/dr_i`` with ``s = z/r``."""
    rn = np.linalg.norm(r)
    a = -MU_KM3_S2 * r / rn**3
    if j2:
        x, y, z = r
        s2 = (z / rn) ** 2
        f = 1.5 * J2 * MU_KM3_S2 * R_KM**2 / rn**5
        a = a + f * np.array([x * (5 * s2 - 1), y * (5 * s2 - 1), z * (5 * s2 - 3)])
    return a


def _frame_rate(r, v, a):
    """The orbital frame's angular velocity in its own axes from the derivative of its DCM: ``C' = -[w x] C``
    with the rows of C (X0, Y0, Z0) differentiated from r, v, a."""
    rn = np.linalg.norm(r)
    y0 = r / rn
    dy0 = (v - (v @ y0) * y0) / rn
    h = np.cross(r, v)
    hn = np.linalg.norm(h)
    dh = np.cross(r, a)
    z0 = -h / hn
    dz0 = -(dh - (dh @ (h / hn)) * (h / hn)) / hn
    x0 = np.cross(y0, z0)
    dx0 = np.cross(dy0, z0) + np.cross(y0, dz0)
    c = np.stack([x0, y0, z0])
    dc = np.stack([dx0, dy0, dz0])
    wx = -dc @ c.T  # [w x]
    return np.array([wx[2, 1], wx[0, 2], wx[1, 0]])


def _angles(c):
    """(roll, yaw, pitch) of ``C = R_x(roll) R_z(pitch) R_y(yaw)`` for a stack of DCMs."""
    return np.stack([np.arctan2(-c[:, 2, 1], c[:, 1, 1]), np.arctan2(-c[:, 0, 2], c[:, 0, 0]),
                     np.arcsin(np.clip(c[:, 0, 1], -1, 1))], -1)


def _kepler_state(n_rad_s, e, argp, m0):
    """Position and velocity [km, km/s] in the orbit plane (x toward the node line, z the orbit normal)."""
    a = (MU_KM3_S2 / n_rad_s**2) ** (1 / 3)
    big_e = m0
    for _ in range(50):
        big_e -= (big_e - e * math.sin(big_e) - m0) / (1 - e * math.cos(big_e))
    nu = 2 * math.atan2(math.sqrt(1 + e) * math.sin(big_e / 2), math.sqrt(1 - e) * math.cos(big_e / 2))
    p = a * (1 - e * e)
    r = p / (1 + e * math.cos(nu))
    u = argp + nu
    pos = r * np.array([math.cos(u), math.sin(u), 0.0])
    vr, vt = math.sqrt(MU_KM3_S2 / p) * e * math.sin(nu), math.sqrt(MU_KM3_S2 / p) * (1 + e * math.cos(nu))
    vel = vr * np.array([math.cos(u), math.sin(u), 0.0]) + vt * np.array([-math.sin(u), math.cos(u), 0.0])
    return pos, vel


def _orbital_frame(r, v):
    """Rows X0, Y0, Z0 in inertial components (a passive DCM inertial -> orbital) and the frame's rate."""
    y0 = r / np.linalg.norm(r)
    h = np.cross(r, v)
    z0 = -h / np.linalg.norm(h)
    x0 = np.cross(y0, z0)
    return np.stack([x0, y0, z0]), np.linalg.norm(h) / (r @ r)


def fly(sc: Spacecraft, stops_rad, dwells_s, slew_rate_rad_s, dt_s=0.2, sample_s=1.0, exact_slews=False):
    """Fly the stops; return telemetry (t_s, psi_p_rad, eps_rad (n, N), mu_rad, lam_rad) per EHS sample.

    ``exact_slews``: the slews last exactly ``|delta| / rate`` and the stops their dwell, so the boundaries fall
    between samples and steps, as a spacecraft's commands do; a step that holds a boundary is integrated as two
    RK4 sub-steps split there (the program is smooth inside each). Otherwise every boundary is on a sample.
    """
    rng = np.random.default_rng(sc.seed)
    n = sc.n
    m = round(sample_s / dt_s)
    # the yaw program as knots (times, yaws) of a piecewise-linear function
    kt, ky = [0.0], [float(stops_rad[0])]
    yaw, t = float(stops_rad[0]), 0.0
    for i, (s, d) in enumerate(zip(stops_rad, dwells_s)):
        if i:
            delta = math.remainder(s - yaw, 2 * math.pi)
            if exact_slews:
                dur = abs(delta) / slew_rate_rad_s
            else:
                dur = dt_s * m * math.ceil(abs(delta) / (slew_rate_rad_s * dt_s * m) - 1e-9)
            if dur:
                t, yaw = t + dur, yaw + delta
                kt.append(t)
                ky.append(yaw)
        t += d if exact_slews else dt_s * m * max(1, round(d / (dt_s * m)))
        kt.append(t)
        ky.append(yaw)
    n_steps = m * math.ceil(t / (dt_s * m) - 1e-9)
    kt[-1] = n_steps * dt_s
    kt, ky = np.array(kt), np.array(ky)
    slopes = np.diff(ky) / np.diff(kt)

    def psi_at(tt):
        return float(np.interp(tt, kt, ky))

    def rate_in(ta, tb):
        """The program's rate on [ta, tb] (no knot inside)."""
        i = int(np.clip(np.searchsorted(kt, 0.5 * (ta + tb)) - 1, 0, slopes.size - 1))
        return float(slopes[i])

    k1, k2, k3 = sc.gains
    G = (1 + sc.scale)[:, :, None] * (np.eye(3) - _skew(sc.misalignment))
    Ginv = np.linalg.inv(G)
    c_sb = np.stack([_rx(a) @ _rz(c) @ _ry(b) for a, b, c in sc.mount])
    w0_const = sc.mean_motion_rad_s

    pos, vel = _kepler_state(sc.mean_motion_rad_s, sc.eccentricity, sc.argument_of_perigee_rad, sc.mean_anomaly_rad)
    # the orbit plane into inertial axes: node line at RAAN, tilted by the inclination (active rotations)
    ci, si, co, so = math.cos(sc.inclination_rad), math.sin(sc.inclination_rad), math.cos(sc.raan_rad), \
        math.sin(sc.raan_rad)
    rot = np.array([[co, -so, 0.0], [so, co, 0.0], [0.0, 0.0, 1.0]]) @ np.array([[1.0, 0.0, 0.0], [0.0, ci, -si],
                                                                                 [0.0, si, ci]])
    pos, vel = rot @ pos, rot @ vel
    rotation = sc.kinematics == "rotation"

    def accel(r):
        return _gravity(r, sc.j2)

    # initial attitude: the body on the program frame R_y(psi0) of the orbital frame
    c_oi, _ = _orbital_frame(pos, vel)
    c_bi = np.tile(_ry(ky[0]) @ c_oi, (n, 1, 1))
    # gyrocompass error: Delta (second-order loop, small angles) or the DCM of the body relative to the frame
    delta = np.tile(np.eye(3), (n, 1, 1)) if rotation else np.zeros((n, 3))
    w = None
    gm = sc.ehs_gm_rad * rng.standard_normal((n, 2))
    a_gm = math.exp(-sample_s / sc.ehs_gm_time_s) if sc.ehs_gm_rad else 0.0
    t_rows, psi_rows, eps_rows, mu_rows = [], [], [], []
    ehs_noise = np.zeros((n, 2))

    def signals(c_bi_, r_, d_):
        v = np.einsum("nij,nj->ni", c_sb, np.einsum("nij,j->ni", c_bi_, r_ / np.linalg.norm(r_)))
        gam = np.arctan2(-v[:, 2], v[:, 1]) + sc.ehs_bias[:, 0] + ehs_noise[:, 0]
        th = np.arcsin(v[:, 0]) + sc.ehs_bias[:, 1] + ehs_noise[:, 1]
        d_ = _angles(d_) if rotation else d_
        return gam - d_[:, 0], th - d_[:, 2]

    def command(eps, mu, ps, pd, r_, v_):
        lam = eps * math.cos(ps) + mu * math.sin(ps)
        corr = np.stack([k1 * eps, -k2 * lam, k3 * mu], -1)
        if sc.onboard_rate == "navigation_vector":
            w_o = _frame_rate(r_, v_, accel(r_))
        else:
            w0h = _orbital_frame(r_, v_)[1] if sc.onboard_rate == "navigation" else w0_const
            w_o = np.array([0.0, 0.0, -w0h])
        w_p = _ry(ps) @ w_o + np.array([0.0, pd, 0.0])
        return corr, w_p, lam

    def body_rate_ideal(eps, mu, ps, pd, r_, v_, gyro_n):
        corr, w_p, _ = command(eps, mu, ps, pd, r_, v_)
        return np.einsum("nij,nj->ni", Ginv, w_p - corr - sc.drift - gyro_n)

    def deriv(c_bi_, d_, w_, r_, v_, ps, pd, gyro_n):
        eps, mu = signals(c_bi_, r_, d_)
        corr, w_p, _ = command(eps, mu, ps, pd, r_, v_)
        if sc.loop == "ideal":
            w_b = np.einsum("nij,nj->ni", Ginv, w_p - corr - sc.drift - gyro_n)
            dw, dd = np.zeros_like(w_), np.zeros_like(d_)
        else:
            w_b = w_
            meas = np.einsum("nij,nj->ni", G, w_b) + sc.drift + gyro_n
            if rotation:
                w_frame = w_p - corr  # the on-board frame's rate in its own axes
                dd = -np.einsum("nij,njk->nik", _skew(meas), d_) + np.einsum("nij,njk->nik", d_, _skew(w_frame))
                err = _angles(d_)
                w_cmd = np.einsum("nij,nj->ni", d_, w_frame)  # in body axes
            else:
                dd = np.cross(d_, w_p) + corr + meas - w_p  # eq. (9)
                err, w_cmd = d_, w_p - corr
            # PD on the gyrocompass error: the measured rate tracks the frame's, the angle Delta -> 0
            dw = -sc.wn_rad_s**2 * err - 2 * sc.zeta * sc.wn_rad_s * (meas - w_cmd)
        dc = -np.einsum("nij,njk->nik", _skew(w_b), c_bi_)
        return dc, dd, dw

    if sc.loop != "ideal" and not sc.extra.get("start_at_rest"):
        eps, mu = signals(c_bi, pos, delta)
        w = body_rate_ideal(eps, mu, ky[0], rate_in(0.0, dt_s), pos, vel, np.zeros((n, 3)))
    else:
        w = np.zeros((n, 3))
    gyro_n = np.zeros((n, 3))
    h = dt_s
    for k in range(n_steps):
        if k % m == 0:  # a new Earth-sensor sample: its error is held over the sample
            if k:
                gm = a_gm * gm + sc.ehs_gm_rad * math.sqrt(1 - a_gm * a_gm) * rng.standard_normal((n, 2))
            ehs_noise = sc.ehs_white_rad * rng.standard_normal((n, 2)) + gm
            eps, mu = signals(c_bi, pos, delta)
            t_rows.append(k * h)
            psi_rows.append(psi_at(k * h))
            eps_rows.append(eps)
            mu_rows.append(mu)
        gyro_n = sc.arw_rad_sqrt_s / math.sqrt(h) * rng.standard_normal((n, 3))
        ta = k * h
        cuts = [ta] + [float(x) for x in kt if ta + 1e-9 < x < ta + h - 1e-9] + [ta + h]
        for a, b in zip(cuts[:-1], cuts[1:]):
            c_bi, delta, w, pos, vel = _rk4(deriv, accel, c_bi, delta, w, pos, vel, psi_at(a), rate_in(a, b),
                                            b - a, gyro_n)
        if k % 50 == 49:  # keep the DCMs orthonormal
            u, _, vt = np.linalg.svd(c_bi)
            c_bi = u @ vt
            if rotation:
                u, _, vt = np.linalg.svd(delta)
                delta = u @ vt
    eps = np.array(eps_rows).T
    mu = np.array(mu_rows).T
    psi_r = np.array(psi_rows)
    return np.array(t_rows), psi_r, eps, mu, eps * np.cos(psi_r) + mu * np.sin(psi_r)


def _rk4(deriv, accel, c_bi, delta, w, pos, vel, ps0, rate, h, gyro_n):
    """One RK4 step of (attitude, Delta, body rate) with the orbit's own RK4 states at the nodes; the program
    yaw ``ps0 + rate t`` is linear over the step."""
    r1, v1 = pos, vel
    ar1 = accel(r1)
    r2, v2 = pos + 0.5 * h * v1, vel + 0.5 * h * ar1
    ar2 = accel(r2)
    r3, v3 = pos + 0.5 * h * v2, vel + 0.5 * h * ar2
    ar3 = accel(r3)
    r4, v4 = pos + h * v3, vel + h * ar3
    ar4 = accel(r4)
    psm, ps1 = ps0 + 0.5 * h * rate, ps0 + h * rate
    a1 = deriv(c_bi, delta, w, r1, v1, ps0, rate, gyro_n)
    a2 = deriv(c_bi + 0.5 * h * a1[0], delta + 0.5 * h * a1[1], w + 0.5 * h * a1[2], r2, v2, psm, rate, gyro_n)
    a3 = deriv(c_bi + 0.5 * h * a2[0], delta + 0.5 * h * a2[1], w + 0.5 * h * a2[2], r3, v3, psm, rate, gyro_n)
    a4 = deriv(c_bi + h * a3[0], delta + h * a3[1], w + h * a3[2], r4, v4, ps1, rate, gyro_n)
    return (c_bi + h / 6 * (a1[0] + 2 * a2[0] + 2 * a3[0] + a4[0]),
            delta + h / 6 * (a1[1] + 2 * a2[1] + 2 * a3[1] + a4[1]),
            w + h / 6 * (a1[2] + 2 * a2[2] + 2 * a3[2] + a4[2]),
            pos + h / 6 * (v1 + 2 * v2 + 2 * v3 + v4),
            vel + h / 6 * (ar1 + 2 * ar2 + 2 * ar3 + ar4))
