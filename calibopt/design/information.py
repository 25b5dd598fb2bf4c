"""Fisher information of a calibration maneuver, as a CasADi graph of the design variables.

The loop in input-driven form (docs/estimation.md), linearised (eq. 12 plus the slew
coupling, checked against CasADi's linearisation of the exact error ODE in the tests):

    b'  = -w0 c al - psi' th - k1 eps - Dx
    al' =  w0 (c b + s th)   + k2 lam - Dy
    th' = -w0 s al + psi' b  - k3 mu  - Dz,     (eps, mu) = (b + ehs_roll, th + ehs_pitch) + g + v,

with ``c, s = cos, sin(psi)``. The gains multiply recorded inputs only, so they drop
out of the information (every loop sample recorded). The Earth-sensor Gauss-Markov
error ``g`` is a filter state; gyro angle random walk is process noise. In continuous
time (samples of ``T_s`` much shorter than the loop's time constants) the white sensor
noise is a measurement of density ``sigma^2 T_s``, and the Kalman-Bucy filter's
sensitivities give the information

    P' = A P + P A^T + Q - P H^T R^-1 H P,   M' = A M + Gamma - P H^T R^-1 E,
    I' = E^T R^-1 E,                          E = H M + Pi,

with unknowns ``theta = (initial attitude (3, nuisance), ehs_roll, ehs_pitch, Dx, Dy, Dz)``.
Each stop is cut into ``n`` sub-steps of ``dwell / n`` (so the dwell is a smooth design
variable), each slew into sub-steps with ``psi`` moving at the rate limit; a sub-step is
one Kalman update with its samples lumped and the exact time update (``_kf_segment``). With telemetry
decimated below the loop rate the loop's inputs are unknown: the closed-loop matrix (with
the gains) is used and the unrecorded share of the white noise drives it as process noise.

The exact discrete information (the estimator's own Kalman filter along the real sample
grid, :func:`calibopt.estimation.identifiability.fisher_information`) is the reference
against which designs are finally compared.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import casadi as ca
import numpy as np

from calibopt.estimation.problem import param_map
from calibopt.model.linear import input_driven_model, linearise, scale_factor_columns
from calibopt.model.names import COMBO_KEYS

N_NUIS = 3  #: initial attitude error (roll, yaw, pitch), nuisance
N_PAR = len(COMBO_KEYS)


@dataclass(frozen=True)
class NoiseDensities:
    """Continuous-time noise of the design model (SI units)."""

    ehs_white_rad: float  # 1 sigma per EHS sample
    sample_period_s: float
    markov_rad: float = 0.0
    markov_time_s: float = float("inf")
    gyro_arw_rad_sqrt_s: float = 0.0
    telemetry_every: int = 1

    @classmethod
    def from_study(cls, study) -> NoiseDensities:
        n = study.noise
        ts = n.ehs_sample_period_s or study.simulation.dt_s
        return cls(n.ehs_white_rad or 1e-9, ts, n.ehs_markov_rad, n.ehs_markov_time_s,
                   float(np.hypot(n.gyro_arw_rad_sqrt_s, n.gyro_white_rad_s * np.sqrt(study.simulation.dt_s))),
                   study.simulation.telemetry_every)


def steady_error_map(gains_1_s: tuple[float, float, float], w0_rad_s: float) -> np.ndarray:
    """``S`` (3 x 5): steady attitude error (roll, yaw, pitch) at yaw 0 per unit correction error.

    A correction wrong by ``dc`` leaves the instrument error ``-dc`` in the loop; the steady
    state of eq. (12) at the operational gains is ``a = -A^-1 B e`` (:mod:`calibopt.model.linear`).
    """
    lin = linearise(0.0, *gains_1_s, w0_rad_s)
    return np.linalg.solve(lin.A, lin.B @ param_map(COMBO_KEYS))  # -A^-1 B (-dc)


def _model(psi, psi_dot, w0, gains, noise: NoiseDensities, n_sf: int = 0):
    """``A, Gamma, Q, H, Pi, R`` of the continuous model at program yaw ``psi`` (MX or float).

    The loop's matrices come from the one model (:func:`calibopt.model.linear.input_driven_model`,
    CasADi's Jacobians of the exact error ODE with the recorded signals as its input). ``n_sf = 3``
    adds the gyro scale factors as nuisance columns after the initial attitude (``B_s``,
    :func:`calibopt.model.linear.scale_factor_columns`).
    """
    a_in, b_u, b_c, h_a, d_c = input_driven_model(psi, psi_dot, gains, w0)
    if n_sf:
        b_c = ca.horzcat(scale_factor_columns(psi, psi_dot, gains, w0), b_c)
        d_c = ca.horzcat(ca.DM.zeros(2, n_sf), d_c)
    gm = noise.markov_rad > 0
    closed = noise.telemetry_every > 1
    r_white = noise.ehs_white_rad**2 * noise.sample_period_s
    q_a = noise.gyro_arw_rad_sqrt_s**2 * ca.DM.eye(3)
    if closed:
        a_aa = a_in + b_u @ h_a
        q_a = q_a + b_u @ b_u.T * (r_white * (1 - 1 / noise.telemetry_every))
    else:
        a_aa = a_in
    # the five combinations: the drifts act on the attitude (B_c), the EHS biases on the signals (D_c),
    # which drive the loop through B_u where the loop's inputs are not recorded
    gam_a = ca.horzcat(ca.DM.zeros(3, N_NUIS), b_c + (b_u @ d_c if closed else 0))
    pi_ = ca.horzcat(ca.DM.zeros(2, N_NUIS), d_c)
    if gm:
        A = ca.blockcat([[a_aa, b_u if closed else ca.DM.zeros(3, 2)],
                         [ca.DM.zeros(2, 3), -1.0 / noise.markov_time_s * ca.DM.eye(2)]])
        gam = ca.vertcat(gam_a, ca.DM.zeros(2, N_NUIS + n_sf + N_PAR))
        Q = ca.diagcat(q_a, 2 * noise.markov_rad**2 / noise.markov_time_s * ca.DM.eye(2))
        H = ca.horzcat(h_a, ca.DM.eye(2))
    else:
        A, gam, Q, H = a_aa, gam_a, q_a, h_a
    return A, gam, Q, H, pi_, r_white * noise.telemetry_every


def _expm_taylor(Ah, order: int = 6):
    """``exp(A h)`` and ``int_0^h exp(A s) ds / h`` by Taylor series (``|A h|`` is below 0.3 here)."""
    n = Ah.shape[0]
    term = ca.DM.eye(n)
    phi, psi_int = ca.DM.eye(n), ca.DM.eye(n)
    for k in range(1, order + 1):
        term = term @ Ah / k
        phi = phi + term
        psi_int = psi_int + term / (k + 1)
    return phi, psi_int


def _kf_segment(P, M, I, psi0, rate, duration, n, w0, gains, noise, embed=None, n_sf: int = 0):
    """``n`` sub-steps of a Kalman filter whose measurements over a sub-step are lumped.

    Over a sub-step of ``h`` the ``h / T_s`` samples are one measurement of covariance
    ``R / h`` (exact for what changes slowly over ``h``; stable for any ``h``, unlike an
    explicit Riccati integration), then the exact time update of the linear model.
    ``embed(gam, Pi)``: the model's columns (3 nuisance, 5 combinations) placed in a longer parameter
    vector (the stops-only problem, :func:`_stops_only_columns`).
    """
    h = duration / n
    for i in range(n):
        psi = psi0 + rate * (i + 0.5) * h
        A, gam, Q, H, Pi, R = _model(psi, rate, w0, gains, noise, n_sf)
        if embed is not None:
            gam, Pi = embed(gam, Pi)
        E = H @ M + Pi
        S = H @ P @ H.T + R / h * ca.DM.eye(2)
        K = P @ H.T @ ca.inv(S)
        I = I + E.T @ ca.solve(S, E)
        M = M - K @ E
        IKH = ca.DM.eye(P.shape[0]) - K @ H
        P = IKH @ P @ IKH.T + K @ (R / h * ca.DM.eye(2)) @ K.T
        phi, phi_int = _expm_taylor(A * h)
        M = phi @ M + h * phi_int @ gam
        P = phi @ P @ phi.T + h * Q
        P = 0.5 * (P + P.T)
    return P, M, I


def information_graph(psi, dwell, slew_rate_rad_s: float, w0_rad_s: float, gains, noise: NoiseDensities,
                      n_rk_stop: int = 32, n_rk_slew: int = 8, slew_signs=None, scale_factor_prior: float = 0.0):
    """Information (8 x 8: nuisance then the five combinations) of stops ``psi`` held ``dwell``.

    ``psi``, ``dwell``, ``gains`` may be CasADi MX (design variables). Slews go from stop to
    stop at ``slew_rate_rad_s``, upwards unless ``slew_signs[i] = -1``; their duration is
    ``|psi[i+1] - psi[i]| / rate`` (the optimiser keeps the yaws increasing, so it is smooth).
    ``scale_factor_prior > 0``: the gyro scale factors are nuisance unknowns with that 1-sigma prior
    (dimensionless), as the estimator takes them (``estimation.gyro_scale_factor_ppm``); they are
    marginalised and the information is that of the initial attitude and the combinations (8 x 8).
    """
    n = psi.shape[0] if hasattr(psi, "shape") else len(psi)
    n_sf = 3 if scale_factor_prior > 0 else 0
    n_th = N_NUIS + n_sf + N_PAR
    gm = noise.markov_rad > 0
    nz = 3 + (2 if gm else 0)
    P = ca.MX.zeros(nz, nz)
    if gm:
        P[3:, 3:] = noise.markov_rad**2 * ca.DM.eye(2)
    M = ca.MX.zeros(nz, n_th)
    M[:3, :N_NUIS] = ca.DM.eye(3)
    I = ca.MX.zeros(n_th, n_th)
    for i in range(n):
        if i > 0:
            d = psi[i] - psi[i - 1]
            sign = 1.0 if slew_signs is None else slew_signs[i - 1]
            dur = sign * d / slew_rate_rad_s
            P, M, I = _kf_segment(P, M, I, psi[i - 1], sign * slew_rate_rad_s, dur, n_rk_slew, w0_rad_s, gains,
                                  noise, n_sf=n_sf)
        P, M, I = _kf_segment(P, M, I, psi[i], 0.0, dwell[i], n_rk_stop, w0_rad_s, gains, noise, n_sf=n_sf)
    I = 0.5 * (I + I.T)
    if n_sf:
        # the prior on the scale factors, then marginalised (Schur complement): what the combinations keep
        sl = slice(N_NUIS, N_NUIS + n_sf)
        keep = list(range(N_NUIS)) + list(range(N_NUIS + n_sf, n_th))
        i_ss = I[sl, sl] + ca.DM.eye(n_sf) / scale_factor_prior**2
        I = I[keep, keep] - I[keep, sl] @ ca.solve(i_ss, I[sl, keep])
        I = 0.5 * (I + I.T)
    return I


def _propagate(P, duration, noise: NoiseDensities):
    """Time update of the Gauss-Markov block over a slew whose samples are not used (stops-only problem)."""
    if noise.markov_rad <= 0:
        return P
    a = ca.exp(-duration / noise.markov_time_s)
    out = ca.MX(P)
    out[3:, 3:] = a**2 * P[3:, 3:] + (1 - a**2) * noise.markov_rad**2 * ca.DM.eye(2)
    return out


def stops_only_information_graph(psi, dwell, slew_rate_rad_s: float, w0_rad_s: float, gains, noise: NoiseDensities,
                                 n_rk_stop: int = 32, slew_signs=None):
    """Information (5 x 5, every nuisance marginalised) of the stops alone: the ``reset`` problem.

    As :func:`calibopt.estimation.problem.reset_problem` poses it: the slews' samples are not used
    and the loop state at the start of every stop is a new nuisance unknown (3 per stop); the
    Earth-sensor Gauss-Markov error is one process through the whole maneuver (a slew only lets it
    decorrelate). What the design keeps when the estimator has to fall back to the stops.
    """
    n = psi.shape[0] if hasattr(psi, "shape") else len(psi)
    gm = noise.markov_rad > 0
    nz = 3 + (2 if gm else 0)
    n_th = N_NUIS * n + N_PAR
    P = ca.MX.zeros(nz, nz)
    if gm:
        P[3:, 3:] = noise.markov_rad**2 * ca.DM.eye(2)
    M = ca.MX.zeros(nz, n_th)
    I = ca.MX.zeros(n_th, n_th)
    for i in range(n):
        if i > 0:
            sign = 1.0 if slew_signs is None else slew_signs[i - 1]
            P = _propagate(P, sign * (psi[i] - psi[i - 1]) / slew_rate_rad_s, noise)
        # the loop state at the stop's start is the stop's own nuisance: known given it, no cross terms
        M = ca.vertcat(ca.horzcat(ca.DM.zeros(3, N_NUIS * i), ca.DM.eye(3), ca.DM.zeros(3, n_th - N_NUIS * (i + 1))),
                       M[3:, :])
        if gm:
            P = ca.blockcat([[ca.DM.zeros(3, 3), ca.DM.zeros(3, 2)], [ca.DM.zeros(2, 3), P[3:, 3:]]])
        else:
            P = ca.MX.zeros(3, 3)
        P, M, I = _kf_segment(P, M, I, psi[i], 0.0, dwell[i], n_rk_stop, w0_rad_s, gains, noise,
                              embed=functools.partial(_stops_only_columns, n_stops=n))
    I = 0.5 * (I + I.T)
    k = N_NUIS * n
    inn = I[:k, :k] + 1e-30 * ca.DM.eye(k)
    return I[k:, k:] - I[k:, :k] @ ca.solve(inn, I[:k, k:])


def _stops_only_columns(gam, Pi, n_stops: int):
    """The combinations' columns of ``Gamma``, ``Pi`` in the stops-only parameter vector (3 nuisance per stop,
    then the five combinations): the initial-state columns are the stops' own, set at each reset."""
    return (ca.horzcat(ca.MX.zeros(gam.shape[0], N_NUIS * n_stops), gam[:, N_NUIS:]),
            ca.horzcat(ca.MX.zeros(2, N_NUIS * n_stops), Pi[:, N_NUIS:]))


def stops_only_information_function(n_stops: int, slew_rate_rad_s: float, w0_rad_s: float, gains,
                                    noise: NoiseDensities, n_rk_stop: int = 32) -> ca.Function:
    """``F(psi[n], dwell[n]) -> stops-only information (5 x 5)`` as a CasADi Function."""
    psi = ca.MX.sym("psi", n_stops)
    dwell = ca.MX.sym("dwell", n_stops)
    info = stops_only_information_graph(psi, dwell, slew_rate_rad_s, w0_rad_s, gains, noise, n_rk_stop=n_rk_stop)
    return ca.Function(f"stops_only_info_{n_stops}", [psi, dwell], [info], ["psi", "dwell"], ["info"])


def marginal(info, ridge: float = 0.0):
    """Information of the five combinations with the initial attitude marginalised (Schur complement)."""
    inn = info[:N_NUIS, :N_NUIS] + ridge * ca.DM.eye(N_NUIS)
    return info[N_NUIS:, N_NUIS:] - info[N_NUIS:, :N_NUIS] @ ca.solve(inn, info[:N_NUIS, N_NUIS:])


def information_function(n_stops: int, slew_rate_rad_s: float, w0_rad_s: float, gains, noise: NoiseDensities,
                         gains_free: bool = False, **kw) -> ca.Function:
    """``F(psi[n], dwell[n], gains[3]) -> marginal information (5 x 5)`` as a CasADi Function (``kw``: of
    :func:`information_graph`, e.g. ``scale_factor_prior``)."""
    psi = ca.MX.sym("psi", n_stops)
    dwell = ca.MX.sym("dwell", n_stops)
    g = ca.MX.sym("gains", 3)
    gains_used = (g[0], g[1], g[2]) if gains_free else gains
    info = information_graph(psi, dwell, slew_rate_rad_s, w0_rad_s, gains_used, noise, **kw)
    return ca.Function(f"co_design_info_{n_stops}", [psi, dwell, g], [marginal(info, 1e-30)],
                       ["psi", "dwell", "gains"], ["info"])
