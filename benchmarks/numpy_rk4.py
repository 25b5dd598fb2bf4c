"""The closed loop written by hand in numpy, RK4 vectorised over Monte Carlo samples (a peer).

An independent transcription of ``calibopt.model.gyrocompass`` (ideal stabilisation):
the way a user would write it without CasADi. Used by ``bench_sim.py`` and checked
against the compiled simulator in ``tests/test_batch.py``.
"""

from __future__ import annotations

import numpy as np

from calibopt.model.gyrocompass import PARAM_INDEX as I  # noqa: N812


def _rx(a):
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, s], -1), np.stack([z, -s, c], -1)], -2)


def _ry(a):
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, z, -s], -1), np.stack([z, o, z], -1), np.stack([s, z, c], -1)], -2)


def _rz(a):
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, s, z], -1), np.stack([-s, c, z], -1), np.stack([z, z, o], -1)], -2)


def _skew(v):
    z = np.zeros(v.shape[:-1])
    return np.stack([np.stack([z, -v[..., 2], v[..., 1]], -1), np.stack([v[..., 2], z, -v[..., 0]], -1),
                     np.stack([-v[..., 1], v[..., 0], z], -1)], -2)


def dcm(q):
    """Passive DCM of scalar-first quaternions ``q (n, 4)`` (Shuster 1993, eq. 161)."""
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    q0, qv = q[..., 0], q[..., 1:]
    eye = np.eye(3)
    return ((q0**2 - (qv * qv).sum(-1))[..., None, None] * eye + 2 * qv[..., :, None] * qv[..., None, :]
            - 2 * q0[..., None, None] * _skew(qv))


class Model:
    """Vectorised ODE and outputs for parameters ``p (n, 26)`` (constant parts precomputed)."""

    def __init__(self, p: np.ndarray):
        p = np.atleast_2d(p)
        self.p = p
        self.c_sb = _rx(p[:, I["ehs_mount_x_rad"]]) @ _rz(p[:, I["ehs_mount_z_rad"]]) @ _ry(p[:, I["ehs_mount_y_rad"]])
        delta = p[:, [I[f"gyro_misalignment_{a}_rad"] for a in "xyz"]]
        scale = 1 + p[:, [I[f"gyro_scale_factor_{a}"] for a in "xyz"]]
        self.g_inv = np.linalg.inv(scale[:, :, None] * (np.eye(3) - _skew(delta)))
        self.drift = p[:, [I[f"gyro_drift_{a}_rad_s"] for a in "xyz"]] - p[:, [I[f"corr_gyro_drift_{a}_rad_s"]
                                                                               for a in "xyz"]]
        self.k = p[:, [I["k1_1_s"], I["k2_1_s"], I["k3_1_s"]]]

    def signals(self, q, psi, noise):
        p = self.p
        c = dcm(q)
        v = np.einsum("nij,nj->ni", self.c_sb, c[:, :, 1])
        eps = np.arctan2(-v[:, 2], v[:, 1]) + p[:, I["ehs_bias_roll_rad"]] + noise[:, 0] - p[:, I["corr_ehs_roll_rad"]]
        mu = np.arcsin(v[:, 0]) + p[:, I["ehs_bias_pitch_rad"]] + noise[:, 1] - p[:, I["corr_ehs_pitch_rad"]]
        return c, eps, mu, eps * np.cos(psi) + mu * np.sin(psi)

    def ode(self, q, psi, psi_dot, noise):
        p = self.p
        c, eps, mu, lam = self.signals(q, psi, noise)
        corr = np.stack([self.k[:, 0] * eps, -self.k[:, 1] * lam, self.k[:, 2] * mu], -1)
        w0h = p[:, I["w0_onboard_rad_s"]]
        w_p = np.stack([np.sin(psi) * w0h, np.full_like(w0h, psi_dot), -np.cos(psi) * w0h], -1)
        w = np.einsum("nij,nj->ni", self.g_inv, w_p - corr - self.drift - noise[:, 2:5])
        w_rel = w + c[:, :, 2] * p[:, I["w0_rad_s"]][:, None]
        q0, qv = q[:, :1], q[:, 1:]
        return np.concatenate([-0.5 * (w_rel * qv).sum(-1, keepdims=True),
                               0.5 * (q0 * w_rel - np.cross(w_rel, qv))], -1)

    def outputs(self, q, psi, noise):
        c, eps, mu, lam = self.signals(q, psi, noise)
        e = c @ _ry(np.full(q.shape[0], psi)).transpose(0, 2, 1)
        return np.stack([np.arctan2(-e[:, 2, 1], e[:, 1, 1]), np.arctan2(-e[:, 0, 2], e[:, 0, 0]),
                         np.arcsin(e[:, 0, 1]), eps, mu, lam], -1)


def run(program, p: np.ndarray, x0: np.ndarray, noise: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """RK4 over the program for all samples: final states ``(n, 4)`` and final outputs ``(n, 6)``.

    ``noise``: ``(n, n_steps, 5)`` or ``(n_steps, 5)`` shared, or None.
    """
    m = Model(p)
    x = np.array(np.broadcast_to(x0, (m.p.shape[0], 4)), dtype=float)
    u = program.step_inputs()
    h = program.dt_s
    zero = np.zeros((m.p.shape[0], 5))
    for k in range(program.n_steps):
        nz = zero if noise is None else (noise[:, k] if noise.ndim == 3 else np.broadcast_to(noise[k], zero.shape))
        k1 = m.ode(x, u[k, 0], u[k, 1], nz)
        k2 = m.ode(x + 0.5 * h * k1, u[k, 2], u[k, 3], nz)
        k3 = m.ode(x + 0.5 * h * k2, u[k, 2], u[k, 3], nz)
        k4 = m.ode(x + h * k3, u[k, 4], u[k, 5], nz)
        x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    last = zero if noise is None else (noise[:, -1] if noise.ndim == 3 else np.broadcast_to(noise[-1], zero.shape))
    return x, m.outputs(x, program.segments[-1].yaw_end_rad, last)
