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
import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from calibopt.codegen.cache import external
from calibopt.estimation.problem import param_map
from calibopt.model.linear import input_driven_model, linearise, scale_factor_columns
from calibopt.model.names import COMBO_KEYS

N_NUIS = 3  #: initial attitude error (roll, yaw, pitch), nuisance
N_PAR = len(COMBO_KEYS)


@dataclass(frozen=True)
class NoiseDensities:
    """Continuous-time noise of the design model (SI units): the densities of the study's one noise model
    (:class:`calibopt.sim.noise.NoiseModel`; scaled through :meth:`~calibopt.sim.noise.NoiseModel.scaled`, then
    read again). The design model has no bias-instability or periodic term."""

    ehs_white_rad: float  # 1 sigma per EHS sample
    sample_period_s: float
    markov_rad: float = 0.0
    markov_time_s: float = float("inf")
    gyro_arw_rad_sqrt_s: float = 0.0
    telemetry_every: int = 1

    @classmethod
    def from_study(cls, study) -> NoiseDensities:
        n = study.noise
        ts = study.sample_grid.sample_period_s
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


@dataclass(frozen=True)
class _Layout:
    """Structure of the design filter's state ``(P, M, I)``: what the compiled sub-step is specialised on.

    ``M`` (sensitivity of the filtered state to the unknowns) has ``n_free`` columns without forcing (initial-state
    directions), then ``n_sf`` gyro scale-factor columns and the five combinations, both forced by the model.
    """

    gm: bool  # Earth-sensor Gauss-Markov error as two filter states
    closed: bool  # telemetry decimated below the loop rate: the closed-loop matrix, the inputs unrecorded
    n_free: int
    n_sf: int = 0

    @property
    def nz(self) -> int:
        return 3 + (2 if self.gm else 0)

    @property
    def n_th(self) -> int:
        return self.n_free + self.n_sf + N_PAR

    @property
    def size(self) -> int:
        return self.nz * self.nz + self.nz * self.n_th + self.n_th * self.n_th

    @property
    def tag(self) -> str:
        return f"{'gm' if self.gm else 'w'}{'c' if self.closed else 'o'}{self.n_free}s{self.n_sf}"

    def unpack(self, z):
        """``P, M, I`` from the packed state (column-major, any CasADi type)."""
        nz, nt = self.nz, self.n_th
        a, b = nz * nz, nz * nz + nz * nt
        return ca.reshape(z[:a], nz, nz), ca.reshape(z[a:b], nz, nt), ca.reshape(z[b:], nt, nt)

    def pack(self, P, M, I):
        return ca.vertcat(ca.vec(P), ca.vec(M), ca.vec(I))


#: The sub-step's parameters: w0 [rad/s], gains k1..k3 [1/s], white EHS density sigma^2 T_s [rad^2 s], gyro angle
#: random walk density [rad^2/s], Gauss-Markov sigma [rad] and time [s], telemetry decimation (samples).
N_SUB_PAR = 9


def _sub_parameters(w0, gains, noise: NoiseDensities):
    """The sub-step's parameter vector (:data:`N_SUB_PAR`; MX where the gains are design variables)."""
    tau = noise.markov_time_s if noise.markov_rad > 0 else 1.0
    return ca.vertcat(w0, gains[0], gains[1], gains[2], noise.ehs_white_rad**2 * noise.sample_period_s,
                      noise.gyro_arw_rad_sqrt_s**2, noise.markov_rad, tau, float(noise.telemetry_every))


def _model(psi, psi_dot, par, lay: _Layout, f=1.0):
    """``A, Gamma, Q, H, Pi, R`` of the continuous model at program yaw ``psi`` (SX), columns as ``lay``.

    The loop's matrices come from the one model (:func:`calibopt.model.linear.input_driven_model`,
    CasADi's Jacobians of the exact error ODE with the recorded signals as its input); the gyro scale
    factors' columns are ``B_s`` (:func:`calibopt.model.linear.scale_factor_columns`). ``f``: the share of
    the samples recorded (1; less in a data gap). Where a sample is not recorded the loop's input is unknown: the
    loop is closed through ``B_u H`` (and the Gauss-Markov and bias columns through ``B_u``) for the unrecorded
    share ``1 - f`` of the time, and the unrecorded share of the white noise drives it as process noise, as the
    estimator's filter takes a missing sample.
    """
    w0, gains = par[0], (par[1], par[2], par[3])
    r_white, q_arw, sig_m, tau, every = par[4], par[5], par[6], par[7], par[8]
    a_in, b_u, b_c, h_a, d_c = input_driven_model(psi, psi_dot, gains, w0)
    if lay.n_sf:
        b_c = ca.horzcat(scale_factor_columns(psi, psi_dot, gains, w0), b_c)
        d_c = ca.horzcat(ca.SX.zeros(2, lay.n_sf), d_c)
    q_a = q_arw * ca.SX.eye(3)
    # the share of the time the loop's inputs are unknown: 1 with decimated telemetry, else the unrecorded share
    closed = 1.0 if lay.closed else 1 - f
    a_aa = a_in + closed * (b_u @ h_a)
    q_a = q_a + b_u @ b_u.T * (r_white * (1 - f / every))
    # the forced columns: the drifts act on the attitude (B_c), the EHS biases on the signals (D_c),
    # which drive the loop through B_u where the loop's inputs are not recorded
    gam_a = ca.horzcat(ca.SX.zeros(3, lay.n_free), b_c + closed * (b_u @ d_c))
    pi_ = ca.horzcat(ca.SX.zeros(2, lay.n_free), d_c)
    if lay.gm:
        A = ca.blockcat([[a_aa, closed * b_u],
                         [ca.SX.zeros(2, 3), -1.0 / tau * ca.SX.eye(2)]])
        gam = ca.vertcat(gam_a, ca.SX.zeros(2, lay.n_th))
        Q = ca.diagcat(q_a, 2 * sig_m**2 / tau * ca.SX.eye(2))
        H = ca.horzcat(h_a, ca.SX.eye(2))
    else:
        A, gam, Q, H = a_aa, gam_a, q_a, h_a
    return A, gam, Q, H, pi_, r_white * every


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


def _substep_expr(z, s, par, lay: _Layout):
    """One sub-step of a Kalman filter whose measurements over the sub-step are lumped (SX).

    ``s = (psi, psi_dot, h, f)``: program yaw at the sub-step's middle [rad], yaw rate [rad/s], length [s], the
    fraction of its samples recorded (1; less where a data gap covers part of it). Over ``h`` the ``f h / T_s``
    samples are one measurement of covariance ``R / (f h)`` (exact for what changes slowly over ``h``; stable for
    any ``h``, unlike an explicit Riccati integration), then the exact time update of the linear model (Taylor
    series of the matrix exponential).
    """
    P, M, I = lay.unpack(z)
    psi, rate, h, f = s[0], s[1], s[2], s[3]
    A, gam, Q, H, Pi, R = _model(psi, rate, par, lay, f)
    # (a zero-length sub-step - a slew between stops the optimiser merges - measures nothing: finite, not 1/0)
    Rh = R / (h * f + 1e-12) * ca.SX.eye(2)
    E = H @ M + Pi
    S = H @ P @ H.T + Rh
    K = P @ H.T @ ca.inv(S)
    I = I + E.T @ ca.solve(S, E)
    M = M - K @ E
    IKH = ca.SX.eye(lay.nz) - K @ H
    P = IKH @ P @ IKH.T + K @ Rh @ K.T
    phi, phi_int = _expm_taylor(A * h)
    M = phi @ M + h * phi_int @ gam
    P = phi @ P @ phi.T + h * Q
    P = 0.5 * (P + P.T)
    return lay.pack(P, M, I)


@functools.cache
def _substep(lay: _Layout) -> ca.Function:
    """``(z, s, par) -> z``: :func:`_substep_expr` as CasADi-generated C with its forward and reverse derivatives
    (compiled once into the cache, :func:`calibopt.codegen.cache.external`); the CasADi virtual machine where there
    is no compiler."""

    z = ca.SX.sym("z", lay.size)
    s = ca.SX.sym("s", 4)
    par = ca.SX.sym("par", N_SUB_PAR)
    fn = ca.Function(f"co_design_substep_{lay.tag}", [z, s, par], [_substep_expr(z, s, par, lay)],
                     ["z", "s", "par"], ["z_next"], {"cse": True})
    return external(fn, derivatives=True)


@functools.cache
def _segment_function(lay: _Layout, n: int) -> ca.Function:
    return _substep(lay).mapaccum(n)


#: The recorded fraction of a sub-step wholly inside a data gap: its measurement update is then nil to rounding
#: (``R / (f h)``), and every expression stays finite.
GAP_FLOOR = 1e-9


#: The width [s] over which the design model's gap edges are rounded (:func:`recorded_fraction`): a few samples, so
#: the optimiser's derivatives are continuous where a stop's end crosses a gap's edge.
GAP_EDGE_S = 2.0


def _smooth_max(x, y, w):
    """``max(x, y)`` rounded over ``w``: ``(x + y + sqrt((x - y)^2 + w^2)) / 2`` (above it by at most ``w / 2``)."""
    return 0.5 * (x + y + ca.sqrt((x - y) ** 2 + w * w))


def recorded_fraction(t_start, h, n: int, gaps: tuple[tuple[float, float], ...]):
    """``(1, n)``: the fraction of each of ``n`` sub-steps of ``h`` [s] from ``t_start`` [s] outside the data gaps
    ``gaps`` (``(start, end)`` [s], not overlapping); 1 without gaps. ``t_start``, ``h`` may be CasADi
    expressions of the design variables: the overlap ``max(0, min(b, g1) - max(a, g0))`` of a sub-step ``[a, b]``
    with a gap, its edges rounded over :data:`GAP_EDGE_S` (smooth in the design variables), so the optimiser sees
    a stop or slew lose information as it moves into a gap."""
    if not gaps:
        return ca.DM.ones(1, n)
    a = t_start + h * ca.DM(np.arange(n)).T
    b = a + h
    w = GAP_EDGE_S
    lost = 0
    for g0, g1 in gaps:
        inner = -_smooth_max(-b, -g1 * ca.DM.ones(1, n), w) - _smooth_max(a, g0 * ca.DM.ones(1, n), w)
        lost = lost + _smooth_max(inner, ca.DM.zeros(1, n), w)
    return ca.fmin(ca.fmax(1 - lost / (h + 1e-9), GAP_FLOOR), 1.0)


def _segment(z, psi0, rate, duration, n: int, par, lay: _Layout, t_start=0.0, gaps=()):
    """``n`` sub-steps of :func:`_substep_expr` over ``duration`` from yaw ``psi0`` at ``rate`` (a stop: 0),
    starting ``t_start`` [s] into the window (where its data gaps ``gaps`` are)."""
    h = duration / n
    mid = ca.DM(np.arange(n) + 0.5).T
    s = ca.vertcat(psi0 + rate * h * mid, ca.repmat(rate, 1, n), ca.repmat(h, 1, n),
                   recorded_fraction(t_start, h, n, gaps))
    # every non-accumulated input repeated explicitly, once per sub-step
    return _segment_function(lay, n)(z, s, ca.repmat(par, 1, n))[:, -1]


def slew_time_s(delta, rate_rad_s: float, accel_rad_s2: float | None):
    """Duration [s] of a slew of ``delta >= 0`` [rad, CasADi or float]: ``delta / rate``, or with an acceleration
    limit the trapezoid ``delta / rate + rate / accel`` (``delta >= rate^2 / accel``) or the triangle
    ``2 sqrt(delta / accel)`` (:func:`calibopt.sim.program.slew_profile`; continuous, with its slope, where they
    meet)."""
    if not accel_rad_s2:
        return delta / rate_rad_s
    return ca.if_else(delta >= rate_rad_s**2 / accel_rad_s2, delta / rate_rad_s + rate_rad_s / accel_rad_s2,
                      2 * ca.sqrt(delta / accel_rad_s2 + 1e-30))


def _profiled_slew(z, psi0, delta, sign, rate: float, accel: float, n: int, par, lay: _Layout, t_start, gaps):
    """``n`` sub-steps of an acceleration-limited slew of ``delta >= 0`` [rad] from ``psi0`` turning ``sign``: the
    trapezoid or triangle of :func:`calibopt.sim.program.slew_profile`, its yaw and rate at each sub-step's middle
    (:func:`_substep_expr`); returns the state and the slew's duration [s]."""
    ta = ca.if_else(delta >= rate**2 / accel, rate / accel, ca.sqrt(delta / accel + 1e-30))
    vp = accel * ta
    dur = slew_time_s(delta, rate, accel)
    h = dur / n
    tm = h * ca.DM(np.arange(n) + 0.5).T
    coast = 0.5 * accel * ta**2 + vp * (tm - ta)
    braking = delta - 0.5 * accel * (dur - tm)**2
    pos = ca.if_else(tm < ta, 0.5 * accel * tm**2, ca.if_else(tm < dur - ta, coast, braking))
    vel = ca.if_else(tm < ta, accel * tm, ca.if_else(tm < dur - ta, vp * ca.DM.ones(1, n), accel * (dur - tm)))
    s = ca.vertcat(psi0 + sign * pos, sign * vel, ca.repmat(h, 1, n), recorded_fraction(t_start, h, n, gaps))
    return _segment_function(lay, n)(z, s, ca.repmat(par, 1, n))[:, -1], dur


def _layout(noise: NoiseDensities, scale_factors: bool) -> _Layout:
    return _Layout(noise.markov_rad > 0, noise.telemetry_every > 1, N_NUIS, 3 if scale_factors else 0)


def _initial_state(lay: _Layout, noise: NoiseDensities):
    """The design filter's state at the flight's start: the Gauss-Markov error stationary, the initial attitude
    unknown (its columns of ``M`` the identity), no information yet."""
    P = ca.DM.zeros(lay.nz, lay.nz)
    if lay.gm:
        P[3:, 3:] = noise.markov_rad**2 * ca.DM.eye(2)
    M = ca.DM.zeros(lay.nz, lay.n_th)
    M[:3, :N_NUIS] = ca.DM.eye(3)
    return lay.pack(P, M, ca.DM.zeros(lay.n_th, lay.n_th))


def _slew(z, psi_from, delta, sign, rate: float, accel: float | None, n_rk: int, par, lay: _Layout, t, gaps):
    """A slew of ``delta >= 0`` from ``psi_from`` turning ``sign``: ``(state, time after it)``."""
    if accel:
        z, dur = _profiled_slew(z, psi_from, delta, sign, rate, accel, n_rk, par, lay, t, gaps)
    else:
        dur = delta / rate
        z = _segment(z, psi_from, sign * rate, dur, n_rk, par, lay, t, gaps)
    return z, t + dur


def _propagate(z, t, psi, dwell, rate: float, accel: float | None, n_rk_stop: int, n_rk_slew: int, slew_signs, par,
               lay: _Layout, gaps):
    """The stops ``psi`` held ``dwell`` and the slews between them from state ``z`` at ``t``: ``(state, time)``."""
    n = psi.shape[0] if hasattr(psi, "shape") else len(psi)
    for i in range(n):
        if i > 0:
            sign = 1.0 if slew_signs is None else slew_signs[i - 1]
            z, t = _slew(z, psi[i - 1], sign * (psi[i] - psi[i - 1]), sign, rate, accel, n_rk_slew, par, lay, t, gaps)
        z = _segment(z, psi[i], 0.0, dwell[i], n_rk_stop, par, lay, t, gaps)
        t = t + dwell[i]
    return z, t


def state_after(psi, dwell, slew_rate_rad_s: float, w0_rad_s: float, gains, noise: NoiseDensities,
                scale_factors: bool, t_first: float = 0.0, gaps: tuple[tuple[float, float], ...] = (),
                slew_acceleration_rad_s2: float | None = None, slew_signs=None, n_rk_stop: int = 32,
                n_rk_slew: int = 8) -> tuple[float, ...]:
    """The design filter's state (packed ``P, M, I``) after the stops ``psi`` held ``dwell`` from the flight's start
    (numbers): where a re-plan's rest continues from (``information_graph(start=...)``)."""
    lay = _layout(noise, scale_factors)
    par = _sub_parameters(w0_rad_s, gains, noise)
    z, _ = _propagate(_initial_state(lay, noise), t_first, list(psi), list(dwell), slew_rate_rad_s,
                      slew_acceleration_rad_s2, n_rk_stop, n_rk_slew, slew_signs, par, lay, gaps)
    return tuple(float(v) for v in np.array(ca.evalf(z)).ravel())


def information_graph(psi, dwell, slew_rate_rad_s: float, w0_rad_s: float, gains, noise: NoiseDensities,
                      n_rk_stop: int = 32, n_rk_slew: int = 8, slew_signs=None, scale_factor_prior: float = 0.0,
                      t_first=0.0, gaps: tuple[tuple[float, float], ...] = (), raw_scale_factors: bool = False,
                      slew_acceleration_rad_s2: float | None = None, start=None):
    """Information (8 x 8: nuisance then the five combinations) of stops ``psi`` held ``dwell``.

    ``psi``, ``dwell``, ``gains`` may be CasADi MX (design variables). Slews go from stop to
    stop at ``slew_rate_rad_s``, upwards unless ``slew_signs[i] = -1``; their duration is
    ``|psi[i+1] - psi[i]| / rate`` (the optimiser keeps the yaws increasing, so it is smooth).
    ``scale_factor_prior > 0``: the gyro scale factors are nuisance unknowns with that 1-sigma prior
    (dimensionless), as the estimator takes them (``estimation.gyro_scale_factor_ppm``); they are
    marginalised and the information is that of the initial attitude and the combinations (8 x 8).
    Each stop is ``n_rk_stop`` sub-steps, each slew ``n_rk_slew`` (:func:`_substep_expr`). ``t_first``: the first
    stop's start [s] from the window's start (the entry slew; MX in the NLP); ``gaps``: the data gaps [s] from the
    window's start (:func:`recorded_fraction`). ``raw_scale_factors``: the scale factors' columns kept and no prior
    on them (11 x 11: initial attitude, scale factors, combinations), for :func:`scenario_marginals`.
    ``slew_acceleration_rad_s2``: the slews' acceleration limit (trapezoid or triangle profiles,
    :func:`_profiled_slew`); None: at the rate limit throughout. ``start``: ``(state, psi_from, psi_to)``, a flight
    so far (:func:`state_after`, its last stop at ``psi_from``) these stops continue, from the slew into ``psi_to``
    (the first stop's yaw, fixed) the short way; ``t_first`` and the gaps then count from that slew's start.
    """
    lay = _layout(noise, scale_factor_prior > 0 or raw_scale_factors)
    n_th, n_sf = lay.n_th, lay.n_sf
    par = _sub_parameters(w0_rad_s, gains, noise)
    if start is None:
        z, t = _initial_state(lay, noise), t_first
    else:
        # the flight so far's filter state, then the slew from its last stop into the first of these (the short way)
        z, t = ca.DM(start[0]), 0.0
        delta = math.remainder(float(start[2]) - float(start[1]), 2 * math.pi)
        z, t = _slew(z, float(start[2]) - delta, abs(delta), 1.0 if delta >= 0 else -1.0, slew_rate_rad_s,
                     slew_acceleration_rad_s2, n_rk_slew, par, lay, t, gaps)
    z, t = _propagate(z, t, psi, dwell, slew_rate_rad_s, slew_acceleration_rad_s2, n_rk_stop, n_rk_slew, slew_signs,
                      par, lay, gaps)
    I = lay.unpack(z)[2]
    I = 0.5 * (I + I.T)
    if raw_scale_factors:
        return I
    if n_sf:
        # the prior on the scale factors, then marginalised (Schur complement): what the combinations keep
        sl = slice(N_NUIS, N_NUIS + n_sf)
        keep = list(range(N_NUIS)) + list(range(N_NUIS + n_sf, n_th))
        i_ss = I[sl, sl] + ca.DM.eye(n_sf) / scale_factor_prior**2
        I = I[keep, keep] - I[keep, sl] @ ca.solve(i_ss, I[sl, keep])
        I = 0.5 * (I + I.T)
    return I


def stops_only_information_graph(psi, dwell, slew_rate_rad_s: float, w0_rad_s: float, gains, noise: NoiseDensities,
                                 n_rk_stop: int = 32, slew_signs=None, t_first=0.0,
                                 gaps: tuple[tuple[float, float], ...] = (),
                                 slew_acceleration_rad_s2: float | None = None):
    """Information (5 x 5, every nuisance marginalised) of the stops alone: the ``reset`` problem.

    As :func:`calibopt.estimation.problem.reset_problem` poses it: the slews' samples are not used
    and the loop state at the start of every stop is a new nuisance unknown (3 per stop); the
    Earth-sensor Gauss-Markov error is one process through the whole maneuver (a slew only lets it
    decorrelate). What the design keeps when the estimator has to fall back to the stops.

    The unknowns are ``theta = (loop state at each stop's start (3 per stop), the five combinations)``. Within
    stop ``i`` the filter's sensitivity is ``M(t) = U(t) T_i`` (superposition: ``M`` and ``E = H M + Pi`` are
    affine in the initial ``M``): ``U`` has ten local columns - the three loop-state directions (the stop's own
    nuisance), the two Gauss-Markov directions (``T_i``'s rows there are the Gauss-Markov rows of ``M`` at the
    stop's start, which carry every earlier stop's nuisance and the combinations) and the five forced
    combinations - so one compiled sub-step of fixed size serves any number of stops, and
    ``I += T_i^T I_local T_i``. ``t_first``, ``gaps``: as :func:`information_graph`.
    """
    n = psi.shape[0] if hasattr(psi, "shape") else len(psi)
    gm = noise.markov_rad > 0
    n_gm = 2 if gm else 0
    lay = _Layout(gm, noise.telemetry_every > 1, N_NUIS + n_gm)
    par = _sub_parameters(w0_rad_s, gains, noise)
    n_th = N_NUIS * n + N_PAR
    p_gm = noise.markov_rad**2 * ca.DM.eye(2) if gm else None  # covariance of the Gauss-Markov states
    m_gm = ca.DM.zeros(2, n_th) if gm else None  # their rows of M in the global unknowns
    I = ca.DM.zeros(n_th, n_th)
    M0 = ca.DM.zeros(lay.nz, lay.n_th)
    M0[:, :lay.nz] = ca.DM.eye(lay.nz)
    t = t_first
    for i in range(n):
        if i > 0:
            sign = 1.0 if slew_signs is None else slew_signs[i - 1]
            dur = slew_time_s(sign * (psi[i] - psi[i - 1]), slew_rate_rad_s, slew_acceleration_rad_s2)
            t = t + dur
            if gm:  # the slew: the Gauss-Markov states decorrelate, their samples unused
                a = ca.exp(-dur / noise.markov_time_s)
                p_gm = a**2 * p_gm + (1 - a**2) * noise.markov_rad**2 * ca.DM.eye(2)
        T = ca.DM.zeros(lay.n_th, n_th)
        T[:N_NUIS, N_NUIS * i:N_NUIS * (i + 1)] = ca.DM.eye(3)
        T[lay.n_free:, N_NUIS * n:] = ca.DM.eye(N_PAR)
        if gm:
            T = ca.vertcat(T[:N_NUIS, :], m_gm, T[lay.n_free:, :])
            P0 = ca.blockcat([[ca.DM.zeros(3, 3), ca.DM.zeros(3, 2)], [ca.DM.zeros(2, 3), p_gm]])
        else:
            P0 = ca.DM.zeros(3, 3)
        z = _segment(lay.pack(P0, M0, ca.DM.zeros(lay.n_th, lay.n_th)), psi[i], 0.0, dwell[i], n_rk_stop, par, lay,
                     t, gaps)
        t = t + dwell[i]
        P, U, I_loc = lay.unpack(z)
        I = I + T.T @ I_loc @ T
        if gm:
            p_gm = P[3:, 3:]
            m_gm = U[3:, :] @ T
    I = 0.5 * (I + I.T)
    k = N_NUIS * n
    inn = I[:k, :k] + 1e-30 * ca.DM.eye(k)
    return I[k:, k:] - I[k:, :k] @ ca.solve(inn, I[:k, k:])


def stops_only_information_function(n_stops: int, slew_rate_rad_s: float, w0_rad_s: float, gains,
                                    noise: NoiseDensities, n_rk_stop: int = 32,
                                    gaps: tuple[tuple[float, float], ...] = (),
                                    slew_acceleration_rad_s2: float | None = None, slew_signs=None) -> ca.Function:
    """``F(psi[n], dwell[n], t_first) -> stops-only information (5 x 5)`` as a CasADi Function (``t_first``: the
    first stop's start [s] from the window's start, where the data gaps ``gaps`` are counted from)."""
    psi = ca.MX.sym("psi", n_stops)
    dwell = ca.MX.sym("dwell", n_stops)
    t_first = ca.MX.sym("t_first")
    info = stops_only_information_graph(psi, dwell, slew_rate_rad_s, w0_rad_s, gains, noise, n_rk_stop=n_rk_stop,
                                        t_first=t_first, gaps=gaps, slew_acceleration_rad_s2=slew_acceleration_rad_s2,
                                        slew_signs=slew_signs)
    return ca.Function(f"stops_only_info_{n_stops}", [psi, dwell, t_first], [info], ["psi", "dwell", "t_first"],
                       ["info"])


def marginal(info, ridge: float = 0.0):
    """Information of the five combinations with the initial attitude marginalised (Schur complement)."""
    inn = info[:N_NUIS, :N_NUIS] + ridge * ca.DM.eye(N_NUIS)
    return info[N_NUIS:, N_NUIS:] - info[N_NUIS:, :N_NUIS] @ ca.solve(inn, info[:N_NUIS, N_NUIS:])


def information_function(n_stops: int, slew_rate_rad_s: float, w0_rad_s: float, gains, noise: NoiseDensities,
                         gains_free: bool = False, **kw) -> ca.Function:
    """``F(psi[n], dwell[n], gains[3], t_first) -> marginal information (5 x 5)`` as a CasADi Function (``kw``: of
    :func:`information_graph`, e.g. ``scale_factor_prior``, ``gaps``; ``t_first``: the first stop's start [s]
    from the window's start, where the data gaps are counted from)."""
    psi = ca.MX.sym("psi", n_stops)
    dwell = ca.MX.sym("dwell", n_stops)
    g = ca.MX.sym("gains", 3)
    t_first = ca.MX.sym("t_first")
    gains_used = (g[0], g[1], g[2]) if gains_free else gains
    info = information_graph(psi, dwell, slew_rate_rad_s, w0_rad_s, gains_used, noise, t_first=t_first, **kw)
    return ca.Function(f"co_design_info_{n_stops}", [psi, dwell, g, t_first], [marginal(info, 1e-30)],
                       ["psi", "dwell", "gains", "t_first"], ["info"])


def raw_information_function(n_stops: int, slew_rate_rad_s: float, w0_rad_s: float, gains, noise: NoiseDensities,
                             scale_factors: bool, gains_free: bool = False, **kw) -> ca.Function:
    """``F(psi[n], dwell[n], gains[3], t_first) -> information`` before any prior or marginalisation: 8 x 8 (initial
    attitude, combinations), or with ``scale_factors`` 11 x 11 (initial attitude, the three gyro scale factors with no
    prior, combinations); the input of :func:`scenario_marginals`."""
    psi = ca.MX.sym("psi", n_stops)
    dwell = ca.MX.sym("dwell", n_stops)
    g = ca.MX.sym("gains", 3)
    t_first = ca.MX.sym("t_first")
    gains_used = (g[0], g[1], g[2]) if gains_free else gains
    info = information_graph(psi, dwell, slew_rate_rad_s, w0_rad_s, gains_used, noise, t_first=t_first,
                             raw_scale_factors=scale_factors, **kw)
    return ca.Function(f"co_design_raw_info_{n_stops}", [psi, dwell, g, t_first], [info],
                       ["psi", "dwell", "gains", "t_first"], ["info"])


def scenario_marginals(raw, scales: list[tuple[float, float]], scale_factors: bool) -> list:
    """The combinations' information (5 x 5) in each model ``(k, sigma_sf)`` from one raw information ``raw``
    (:func:`raw_information_function`, CasADi or NumPy): every noise sigma times ``k`` scales every covariance of the
    linear Gaussian model by ``k^2`` (the filter's gains unchanged), so the data's information by ``1 / k^2``; the
    scale factors' prior ``1 / sigma_sf^2`` is then added and they are marginalised with the initial attitude (Schur
    complement), as :func:`information_graph` and :func:`marginal` do one model at a time. ``sigma_sf = 0``: the
    scale factors known (their columns dropped)."""
    out = []
    for k, sf in scales:
        info = raw / (k * k)
        if scale_factors and sf > 0:
            prior = ca.DM.zeros(info.shape[0], info.shape[1])
            for j in range(N_NUIS, N_NUIS + 3):
                prior[j, j] = 1.0 / sf**2
            info = info + prior
            n_nuis = N_NUIS + 3
        elif scale_factors:
            keep = list(range(N_NUIS)) + list(range(N_NUIS + 3, info.shape[0]))
            info = info[keep, keep]
            n_nuis = N_NUIS
        else:
            n_nuis = N_NUIS
        inn = info[:n_nuis, :n_nuis] + 1e-30 * ca.DM.eye(n_nuis)
        out.append(info[n_nuis:, n_nuis:] - info[n_nuis:, :n_nuis] @ ca.solve(inn, info[:n_nuis, n_nuis:]))
    return out

