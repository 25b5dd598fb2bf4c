"""An independent simulator of the paper's linear eq. (12), for telemetry calibopt did not make.

Eq. (12) as restated in the paper's English version (beta = roll, alpha = yaw, theta = pitch
errors, eps = beta + phi_gamma, mu = theta + phi_theta, lam = eps cos psi + mu sin psi):

    beta'  = -w0 alpha cos psi - k1 eps - dy w0 cos psi - Dx
    alpha' =  w0 (beta cos psi + theta sin psi) + k2 lam + w0 (dz sin psi + dx cos psi) - Dy
    theta' = -w0 alpha sin psi - k3 mu - dy w0 sin psi - Dz

with the program yaw psi(t) of stops joined by rate-limited slews taken as a slowly varying
parameter: the equation has no term in psi', so during a slew the attitude error does not
rotate with the body as the nonlinear kinematics make it do. The white Earth-sensor noise of
each 1 s sample is held over the sample and drives the loop (the signals recorded at the
sample's start). Plain numpy RK4; nothing of calibopt is used.
"""

from __future__ import annotations

import numpy as np

DEG = np.pi / 180
ARCSEC = DEG / 3600


def simulate(stops_deg, dwells_s, w0, gains, phi, delta, drift, x0, sigma_rad=0.0, seed=0,
             slew_rate_rad_s=DEG, sample_s=1.0, dt_s=0.1):
    """Telemetry columns ``t_s, psi_p_rad, eps_rad, mu_rad`` (arrays) of one maneuver."""
    k1, k2, k3 = gains
    pg, pt = phi
    dx, dy, dz = delta
    Dx, Dy, Dz = drift
    rng = np.random.default_rng(seed)
    prog = []  # program yaw per sample: the slew advances by at most rate * sample_s per sample
    psi = stops_deg[0] * DEG
    for a, dwell in zip(stops_deg, dwells_s):
        a = a * DEG
        while abs(psi - a) > 1e-12:
            psi += np.clip(a - psi, -slew_rate_rad_s * sample_s, slew_rate_rad_s * sample_s)
            prog.append(psi)
        prog += [psi] * int(round(dwell / sample_s))

    def f(x, c, s, ne, nm):
        b, al, th = x
        eps, mu = b + pg + ne, th + pt + nm
        lam = eps * c + mu * s
        return np.array([-w0 * al * c - k1 * eps - dy * w0 * c - Dx,
                         w0 * (b * c + th * s) + k2 * lam + w0 * (dz * s + dx * c) - Dy,
                         -w0 * al * s - k3 * mu - dy * w0 * s - Dz])

    x = np.array(x0, dtype=float)
    out = np.empty((len(prog), 4))
    n_sub = int(round(sample_s / dt_s))
    for j, ps in enumerate(prog):
        ne, nm = sigma_rad * rng.standard_normal(2)
        c, s = np.cos(ps), np.sin(ps)
        out[j] = (j * sample_s, ps, x[0] + pg + ne, x[2] + pt + nm)
        for _ in range(n_sub):
            a1 = f(x, c, s, ne, nm)
            a2 = f(x + dt_s / 2 * a1, c, s, ne, nm)
            a3 = f(x + dt_s / 2 * a2, c, s, ne, nm)
            a4 = f(x + dt_s * a3, c, s, ne, nm)
            x = x + dt_s / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
    return out.T
