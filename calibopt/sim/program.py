"""Program yaw ``psi_p(t)``: stops joined by rate-limited slews, flown with fixed-step RK4.

A program is piecewise linear in time. Its boundaries (knots) either lie on the RK4 step grid (the
aligned programs calibopt used to fly only) or anywhere (the commands a spacecraft flies: a 148.3 deg
slew at 1 deg/s lasts 148.3 s). Inside a step that holds a knot the program input of the step is
*moment matched* (:func:`rk4_yaw_input`), so that RK4 integrates the kinked input as exactly as a smooth one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from calibopt.choices import SlewDirection
from calibopt.model.gyrocompass import N_ORBIT_INPUTS, N_PROGRAM_INPUTS, ORBIT_INPUT_COLUMNS


@dataclass(frozen=True)
class Stop:
    """One yaw stop: program yaw [rad] held for ``dwell_s`` [s], reached by a slew turning ``direction``."""

    yaw_rad: float
    dwell_s: float
    direction: SlewDirection = SlewDirection.SHORTEST


@dataclass(frozen=True)
class Segment:
    """A piece of the program on the step grid: steps ``[first_step, last_step)``."""

    kind: str  # "stop" or "slew"
    first_step: int
    last_step: int
    yaw_start_rad: float
    yaw_end_rad: float
    stop_index: int  # index into the stop list for a stop, -1 for a slew
    #: exact start and end [s] from the program's first step (on the step grid for an aligned program;
    #: a stop's steps ``[first_step, last_step)`` are then the whole steps inside ``[t_start_s, t_end_s]``)
    t_start_s: float
    t_end_s: float


#: Knots closer than this to a step boundary [s] are taken as on it (round-off of the times).
KNOT_TOL_S = 1e-9


def _moments_to_rk4(m0: np.ndarray, m1: np.ndarray, m2: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Values at t, t + h/2, t + h whose RK4 quadrature matches three moments of an input over one step.

    For ``x' = A x + B u(t)`` one RK4 step adds ``h B (u0 + 4 um + u1) / 6 + h^2 A B (u0 + 2 um) / 6
    + h^3 A^2 B (u0 + um) / 12 + O(h^4)``; the exact solution adds ``h B m0 + h^2 A B m1 + h^3 A^2 B m2 + ...``
    with ``m0 = int u``, ``m1 = int (1 - s) u``, ``m2 = int (1 - s)^2 u / 2`` over ``s = (t' - t) / h`` in [0, 1].
    Equating the three terms gives the values returned; for an input linear in time they are its point values.
    """
    um = 6.0 * m1 - 12.0 * m2
    u0 = 24.0 * m2 - 6.0 * m1
    u1 = 6.0 * m0 - 18.0 * m1 + 24.0 * m2
    return u0, um, u1


@dataclass(frozen=True)
class SlewProfile:
    """The time history of one rate- and acceleration-limited slew of ``|delta|`` [rad]: ``accel_s`` of constant
    acceleration to the peak rate, ``coast_s`` at it, ``accel_s`` of deceleration (a trapezoid; a triangle when
    ``coast_s`` is 0, the slew too short to reach the rate limit). Without an acceleration limit ``accel_s`` is 0
    and the slew is ``|delta| / rate`` at the rate limit."""

    accel_s: float
    coast_s: float
    peak_rate_rad_s: float
    accel_rad_s2: float

    @property
    def duration_s(self) -> float:
        return 2.0 * self.accel_s + self.coast_s

    def phases(self) -> list[tuple[float, float, float]]:
        """``(duration [s], turn [rad], acceleration [rad/s^2])`` of the phases that last: accelerate, coast at the
        peak rate, decelerate (unsigned: the slew's direction multiplies turn and acceleration)."""
        d_acc = 0.5 * self.accel_rad_s2 * self.accel_s**2
        return [(dt, dy, acc) for dt, dy, acc in ((self.accel_s, d_acc, self.accel_rad_s2),
                                                  (self.coast_s, self.peak_rate_rad_s * self.coast_s, 0.0),
                                                  (self.accel_s, d_acc, -self.accel_rad_s2)) if dt > 0.0]

    def turned_rad(self, tau_s: np.ndarray) -> np.ndarray:
        """How far [rad] the slew has turned ``tau_s`` [s] after its start."""
        tau = np.clip(tau_s, 0.0, self.duration_s)
        a, ta, v = self.accel_rad_s2, self.accel_s, self.peak_rate_rad_s
        d1 = 0.5 * a * ta**2
        return np.where(tau <= ta, 0.5 * a * tau**2,
                        np.where(tau <= ta + self.coast_s, d1 + v * (tau - ta),
                                 2 * d1 + v * self.coast_s - 0.5 * a * (self.duration_s - tau) ** 2))

    def time_to_turn_s(self, turn_rad: np.ndarray) -> np.ndarray:
        """The inverse of :meth:`turned_rad`: the time [s] after its start at which the slew has turned
        ``turn_rad``."""
        a, ta, v = self.accel_rad_s2, self.accel_s, self.peak_rate_rad_s
        d1 = 0.5 * a * ta**2
        total = 2 * d1 + v * self.coast_s
        s = np.clip(turn_rad, 0.0, total)
        return np.where(s <= d1, np.sqrt(2 * s / a),
                        np.where(s <= d1 + v * self.coast_s, ta + (s - d1) / max(v, 1e-300),
                                 self.duration_s - np.sqrt(np.maximum(2 * (total - s) / a, 0.0))))


def append_phases(kt: list, ky: list, ka: list, prof: SlewProfile, sign: float) -> None:
    """Append a slew's phases (:meth:`SlewProfile.phases`, turning the way ``sign`` says) to knot lists that end
    at the slew's start."""
    for dt, dy, acc in prof.phases():
        kt.append(kt[-1] + dt)
        ky.append(ky[-1] + sign * dy)
        ka.append(sign * acc)


def profiled_knots(pieces, rate_rad_s: float, accel_rad_s2: float) -> tuple[np.ndarray, ...]:
    """The knots ``(times [s], yaws [rad], accelerations [rad/s^2])`` of consecutive pieces ``(kind, t_start,
    t_end, yaw_start, yaw_end)`` (``kind`` ``stop`` or ``slew``) whose slews are acceleration-limited
    (:func:`slew_profile`): every slew as its phases, each ending where its piece does."""
    pieces = list(pieces)
    kt, ky, ka = [pieces[0][1]], [pieces[0][3]], []
    for kind, _t0, t1, y0, y1 in pieces:
        if kind == "slew" and y1 != y0:
            append_phases(kt, ky, ka, slew_profile(y1 - y0, rate_rad_s, accel_rad_s2), math.copysign(1.0, y1 - y0))
        else:
            kt.append(t1)
            ky.append(y1)
            ka.append(0.0)
        kt[-1], ky[-1] = t1, y1  # the phases end where the piece does (round-off)
    return np.array(kt), np.array(ky), np.array(ka)


def slew_profile(delta_rad: float, rate_rad_s: float, accel_rad_s2: float | None = None) -> SlewProfile:
    """The profile of a slew of ``delta_rad`` at the rate limit ``rate_rad_s`` [rad/s] and, when given, the
    acceleration limit ``accel_rad_s2`` [rad/s^2]: a trapezoid when ``|delta| >= rate^2 / accel`` (``accel_s =
    rate / accel``, ``coast_s = |delta| / rate - rate / accel``), else a triangle (``accel_s = sqrt(|delta| /
    accel)``, peak rate ``sqrt(accel |delta|)``)."""
    d = abs(float(delta_rad))
    if not accel_rad_s2:
        return SlewProfile(0.0, d / rate_rad_s, rate_rad_s, 0.0)
    if d >= rate_rad_s**2 / accel_rad_s2:
        ta = rate_rad_s / accel_rad_s2
        return SlewProfile(ta, d / rate_rad_s - ta, rate_rad_s, float(accel_rad_s2))
    ta = math.sqrt(d / accel_rad_s2)
    return SlewProfile(ta, 0.0, accel_rad_s2 * ta, float(accel_rad_s2))


def slew_duration_s(delta_rad: float, rate_rad_s: float, accel_rad_s2: float | None = None) -> float:
    """Duration [s] of a slew of ``delta_rad`` (:func:`slew_profile`)."""
    return slew_profile(delta_rad, rate_rad_s, accel_rad_s2).duration_s


def program_yaw(t_s, knot_t_s, knot_yaw_rad, knot_acc_rad_s2=None) -> np.ndarray:
    """The program yaw [rad] at ``t_s`` through the knots: piecewise linear, or piecewise quadratic with the
    constant acceleration ``knot_acc_rad_s2[i]`` [rad/s^2] on piece ``i`` (an acceleration-limited slew); constant
    outside the knots."""
    kt, ky = np.asarray(knot_t_s, float), np.asarray(knot_yaw_rad, float)
    if knot_acc_rad_s2 is None:
        return np.interp(t_s, kt, ky)
    ka = np.asarray(knot_acc_rad_s2, float)
    t = np.asarray(t_s, float)
    i = np.clip(np.searchsorted(kt, t, side="right") - 1, 0, kt.size - 2)
    dt = kt[i + 1] - kt[i]
    tau = np.clip(t - kt[i], 0.0, dt)
    v0 = (ky[i + 1] - ky[i]) / dt - 0.5 * ka[i] * dt
    return ky[i] + v0 * tau + 0.5 * ka[i] * tau**2


def program_rate(t_s, knot_t_s, knot_yaw_rad, knot_acc_rad_s2=None, side: str = "right") -> np.ndarray:
    """The program's yaw rate [rad/s] at ``t_s`` (0 outside the knots; at a knot the piece on ``side``)."""
    kt, ky = np.asarray(knot_t_s, float), np.asarray(knot_yaw_rad, float)
    ka = np.zeros(kt.size - 1) if knot_acc_rad_s2 is None else np.asarray(knot_acc_rad_s2, float)
    t = np.asarray(t_s, float)
    i = np.searchsorted(kt, t, side=side) - 1
    ok = (i >= 0) & (i < kt.size - 1)
    j = np.clip(i, 0, kt.size - 2)
    dt = kt[j + 1] - kt[j]
    v0 = (ky[j + 1] - ky[j]) / dt - 0.5 * ka[j] * dt
    return np.where(ok, v0 + ka[j] * (t - kt[j]), 0.0)


#: Gauss-Legendre nodes on [0, 1] and weights (3 points: exact for the degree-4 integrands of a quadratic piece)
_GL_X = 0.5 + 0.5 * np.array([-math.sqrt(0.6), 0.0, math.sqrt(0.6)])
_GL_W = np.array([5.0, 8.0, 5.0]) / 18.0


def _rk4_input_accelerated(kt: np.ndarray, ky: np.ndarray, ka: np.ndarray, t: np.ndarray, h_s: float) -> np.ndarray:
    """:func:`rk4_yaw_input` of a piecewise-quadratic program: point values in a step without a knot inside
    (the rate is continuous through an acceleration-limited slew), moment matched in one with a knot (the pieces'
    exact moments by 3-point Gauss-Legendre)."""
    out = np.empty((t.size, 6))
    for c, (frac, side) in enumerate(((0.0, "right"), (0.5, "right"), (1.0, "left"))):
        out[:, 2 * c] = program_yaw(t + frac * h_s, kt, ky, ka)
        out[:, 2 * c + 1] = program_rate(t + frac * h_s, kt, ky, ka, side)
    for k, cuts in _steps_holding_knots(kt, t, h_s):
        a = t[k]
        m = np.zeros((2, 3))
        for s0, s1 in zip(cuts[:-1], cuts[1:]):
            sv = s0 + (s1 - s0) * _GL_X
            tt = a + sv * h_s
            wts = np.array([np.ones(3), 1.0 - sv, 0.5 * (1.0 - sv) ** 2]) * _GL_W * (s1 - s0)
            m[0] += wts @ program_yaw(tt, kt, ky, ka)
            m[1] += wts @ program_rate(tt, kt, ky, ka)
        for r in range(2):
            u0, um, u1 = _moments_to_rk4(*m[r])
            out[k, r], out[k, 2 + r], out[k, 4 + r] = u0, um, u1
    return out


def _steps_holding_knots(kt: np.ndarray, t: np.ndarray, h_s: float):
    """``(k, cuts)`` for every RK4 step ``k`` (starting at ``t[k]``) with a knot strictly inside: ``cuts`` the
    step's pieces as fractions of it, ``[0, ..., 1]``."""
    inner = kt[1:-1] if kt.size > 2 else kt[:0]
    if inner.size and t.size:
        inner = inner[(inner > t.min()) & (inner < t.max() + h_s)]
    if not inner.size:
        return
    j = np.searchsorted(t, inner, side="right") - 1  # the step each inner knot falls in
    tj = t[np.clip(j, 0, None)]
    ok = (j >= 0) & (inner > tj + KNOT_TOL_S) & (inner < tj + h_s - KNOT_TOL_S)
    for k in np.unique(j[ok]):
        a = t[k]
        yield k, np.concatenate(([0.0], np.sort((inner[(inner > a) & (inner < a + h_s)] - a) / h_s), [1.0]))


def program_input(knots, t_start_s: np.ndarray, h_s: float) -> np.ndarray:
    """:func:`rk4_yaw_input` of ``knots``: ``(times, yaws)`` (piecewise linear) or ``(times, yaws, accelerations)``
    (piecewise quadratic: acceleration-limited slews)."""
    if len(knots) > 2 and knots[2] is not None and np.any(np.asarray(knots[2]) != 0.0):
        return _rk4_input_accelerated(np.asarray(knots[0], float), np.asarray(knots[1], float),
                                      np.asarray(knots[2], float), np.asarray(t_start_s, float), h_s)
    return rk4_yaw_input(knots[0], knots[1], t_start_s, h_s)


def knot_yaw(t_s, knots) -> np.ndarray:
    """The program yaw [rad] at ``t_s`` of ``knots`` (2- or 3-tuple, :func:`program_input`)."""
    return program_yaw(t_s, knots[0], knots[1], knots[2] if len(knots) > 2 else None)


def rk4_yaw_input(knot_t_s: np.ndarray, knot_yaw_rad: np.ndarray, t_start_s: np.ndarray, h_s: float) -> np.ndarray:
    """``(n, 6)``: yaw [rad] and yaw rate [rad/s] at t, t + h/2, t + h for RK4 steps starting at ``t_start_s``.

    The program is the piecewise-linear function through the knots (constant outside them). A step
    without a knot strictly inside gets the program's point values (the rate of the piece the step lies
    in); a step with one gets the moment-matched values of :func:`_moments_to_rk4`, computed from the
    exact integrals of the pieces (Simpson's rule is exact for the cubic integrands). The yaw and the rate
    are matched separately: both enter the loop (eq. 9) as given functions of time.
    """
    kt = np.asarray(knot_t_s, float)
    ky = np.asarray(knot_yaw_rad, float)
    t = np.asarray(t_start_s, float)
    slope = np.diff(ky) / np.diff(kt)

    def rate_of(tt, side):
        i = np.searchsorted(kt, tt, side=side) - 1
        return np.where((i >= 0) & (i < slope.size), slope[np.clip(i, 0, slope.size - 1)], 0.0)

    out = np.empty((t.size, 6))
    rate_mid = rate_of(t + 0.5 * h_s, "right")  # a step without a knot inside has one rate throughout
    for c, frac in enumerate((0.0, 0.5, 1.0)):
        out[:, 2 * c] = np.interp(t + frac * h_s, kt, ky)
        out[:, 2 * c + 1] = rate_mid
    # steps holding a knot strictly inside
    for k, cuts in _steps_holding_knots(kt, t, h_s):
        a = t[k]
        m = np.zeros((2, 3))
        for s0, s1 in zip(cuts[:-1], cuts[1:]):
            sm = 0.5 * (s0 + s1)
            rate = float(rate_of(np.array([a + sm * h_s]), "right")[0])  # constant on the piece
            for w, sv in ((1.0, s0), (4.0, sm), (1.0, s1)):
                wts = np.array([1.0, 1.0 - sv, 0.5 * (1.0 - sv) ** 2]) * w * (s1 - s0) / 6.0
                m[0] += wts * np.interp(a + sv * h_s, kt, ky)
                m[1] += wts * rate
        for r in range(2):
            u0, um, u1 = _moments_to_rk4(*m[r])
            out[k, r], out[k, 2 + r], out[k, 4 + r] = u0, um, u1
    return out


@dataclass(frozen=True)
class YawProgram:
    """A yaw program sampled for fixed-step RK4.

    Aligned (the default of :meth:`build`): every segment starts and ends on a step boundary, dwell
    times are rounded to whole steps and a slew lasts the smallest whole number of steps that keeps its
    rate at or below ``slew_rate_rad_s``; inside a step the program is then a polynomial of degree <= 1.
    Exact (``exact=True``): the commands as a spacecraft flies them, a slew lasts ``|delta| / rate`` and
    a stop its dwell, boundaries anywhere (the program's ``knots``; the last stop runs on to a whole
    sample). A slew goes the short way round (``+`` at exactly 180 deg); the yaw is kept unwrapped.
    """

    stops: tuple[Stop, ...]
    slew_rate_rad_s: float
    dt_s: float
    segments: tuple[Segment, ...]
    #: the orbit's time-varying rates (:class:`calibopt.model.orbit.OrbitRates`), None on a circular orbit
    orbit_rates: Any = None
    #: time of the program's first step on the orbit's clock [s] (the orbit's t = 0 is its epoch)
    t0_s: float = 0.0
    #: ``(times [s] from the first step, yaws [rad])`` of an exact program whose boundaries are not all on the
    #: step grid; None when they are (the program is then linear inside every step)
    #: (with acceleration-limited slews a third tuple, each piece's acceleration [rad/s^2])
    knots: tuple[tuple[float, ...], ...] | None = None

    def on_orbit(self, orbit_rates: Any, t0_s: float = 0.0) -> YawProgram:
        """The same program flown from ``t0_s`` [s] on an orbit with time-varying rates (None: circular); the orbit
        must be known over the whole flight (a ``ConfigError`` naming the orbit's field otherwise)."""
        if orbit_rates is not None:
            orbit_rates.orbit.check_span(float(t0_s), float(t0_s) + self.duration_s)
        return replace(self, orbit_rates=orbit_rates, t0_s=float(t0_s))

    @classmethod
    def build(cls, stops: list[Stop] | tuple[Stop, ...], slew_rate_rad_s: float, dt_s: float,
              align_steps: int = 1, exact: bool = False, slew_acceleration_rad_s2: float | None = None) -> YawProgram:
        """Program of ``stops``; with ``align_steps = m`` every segment spans a multiple of m steps.

        Aligning to the steps of one Earth-sensor sample keeps every stop and slew
        boundary on a sample instant, so telemetry sampled per EHS reading sees the
        program exactly (it is linear between samples). With ``exact`` the slews last
        ``|delta| / slew_rate_rad_s`` and the stops ``dwell_s``, wherever that puts the
        boundaries; the program ends on a whole multiple of ``align_steps`` steps.
        """
        if not stops:
            raise ValueError("a yaw program needs at least one stop")
        if slew_rate_rad_s <= 0 or dt_s <= 0:
            raise ValueError("slew rate and time step must be positive")
        if exact or slew_acceleration_rad_s2:
            return cls._build_exact(tuple(stops), float(slew_rate_rad_s), float(dt_s), align_steps,
                                    slew_acceleration_rad_s2 or None)
        segments: list[Segment] = []
        step = 0
        yaw = float(stops[0].yaw_rad)
        for i, stop in enumerate(stops):
            if i > 0:
                delta = slew_delta(stop.yaw_rad, yaw, stop.direction)
                n_slew = math.ceil(abs(delta) / (slew_rate_rad_s * dt_s) - 1e-9)
                n_slew = -(-n_slew // align_steps) * align_steps
                if n_slew > 0:
                    segments.append(Segment("slew", step, step + n_slew, yaw, yaw + delta, -1,
                                            step * dt_s, (step + n_slew) * dt_s))
                    step += n_slew
                    yaw += delta
            n_dwell = max(1, round(stop.dwell_s / (dt_s * align_steps))) * align_steps
            segments.append(Segment("stop", step, step + n_dwell, yaw, yaw, i, step * dt_s, (step + n_dwell) * dt_s))
            step += n_dwell
        return cls(tuple(stops), float(slew_rate_rad_s), float(dt_s), tuple(segments))

    @classmethod
    def _build_exact(cls, stops: tuple[Stop, ...], rate: float, h: float, align_steps: int,
                     accel: float | None = None) -> YawProgram:
        # (kind, t_start, t_end, yaw_start, yaw_end, stop index) with exact times
        pieces: list[tuple[str, float, float, float, float, int]] = []
        t, yaw = 0.0, float(stops[0].yaw_rad)
        for i, stop in enumerate(stops):
            if i > 0:
                delta = slew_delta(stop.yaw_rad, yaw, stop.direction)
                if delta != 0.0:
                    dur = slew_duration_s(delta, rate, accel)
                    pieces.append(("slew", t, t + dur, yaw, yaw + delta, -1))
                    t, yaw = t + dur, yaw + delta
            pieces.append(("stop", t, t + float(stop.dwell_s), yaw, yaw, i))
            t += float(stop.dwell_s)
        n_steps = math.ceil(t / (h * align_steps) - 1e-9) * align_steps
        kind, t0, _, y0, y1, i = pieces[-1]
        pieces[-1] = (kind, t0, n_steps * h, y0, y1, i)  # the last stop runs on to a whole sample

        def on_grid(x: float) -> bool:
            return abs(x / h - round(x / h)) * h <= KNOT_TOL_S

        # a stop holds the whole steps inside it; a slew the steps between its two stops (a step that
        # holds a boundary belongs to the slew), so the segments' steps are contiguous
        stop_steps = {j: (math.ceil(p[1] / h - 1e-9), math.floor(p[2] / h + 1e-9))
                      for j, p in enumerate(pieces) if p[0] == "stop"}
        for j, (first, last) in stop_steps.items():
            if last <= first:
                raise ValueError(f"stop {pieces[j][5] + 1}: a dwell of {pieces[j][2] - pieces[j][1]:g} s holds no "
                                 f"whole time step of {h:g} s")
        fixed = []
        for j, (kind, a, b, y0, y1, i) in enumerate(pieces):
            first, last = stop_steps[j] if kind == "stop" else (stop_steps[j - 1][1], stop_steps[j + 1][0])
            fixed.append(Segment(kind, first, last, y0, y1, i, a, b))
        knots = None
        if accel:  # every slew as its phases (accelerate, coast, decelerate), each of constant acceleration
            knots = tuple(tuple(map(float, k)) for k in profiled_knots((p[:5] for p in pieces), rate, accel))
        elif not all(on_grid(p[1]) and on_grid(p[2]) for p in pieces):
            kt = [pieces[0][1]] + [p[2] for p in pieces]
            ky = [pieces[0][3]] + [p[4] for p in pieces]
            knots = (tuple(kt), tuple(ky))
        return cls(stops, rate, h, tuple(fixed), knots=knots)

    @property
    def n_steps(self) -> int:
        return self.segments[-1].last_step

    @property
    def duration_s(self) -> float:
        return self.n_steps * self.dt_s

    def stop_segments(self) -> list[Segment]:
        return [s for s in self.segments if s.kind == "stop"]

    def step_inputs(self) -> np.ndarray:
        """RK4 program input per step, ``(n_steps, 24)`` (:data:`~calibopt.model.gyrocompass.PROGRAM_INPUT_NAMES`):
        yaw [rad] and rate [rad/s] at t, t+h/2, t+h (moment matched in a step that holds a boundary of an exact
        program, :func:`rk4_yaw_input`), then the orbital-frame rate offsets [rad/s] at the same instants."""
        u = np.zeros((self.n_steps, N_PROGRAM_INPUTS))
        h = self.dt_s
        if self.orbit_rates is not None:
            t = self.t0_s + np.arange(self.n_steps) * h
            for c0, frac in zip(ORBIT_INPUT_COLUMNS, (0.0, 0.5, 1.0)):
                u[:, c0: c0 + N_ORBIT_INPUTS] = self.orbit_rates.offsets_rad_s(t + frac * h)
        if self.knots is not None:
            u[:, :6] = program_input(self.knots, np.arange(self.n_steps) * h, h)
            return u
        for seg in self.segments:
            n = seg.last_step - seg.first_step
            rate = (seg.yaw_end_rad - seg.yaw_start_rad) / (n * h)
            k = np.arange(n, dtype=float)
            for col, frac in enumerate((0.0, 0.5, 1.0)):
                u[seg.first_step : seg.last_step, 2 * col] = seg.yaw_start_rad + rate * (k + frac) * h
                u[seg.first_step : seg.last_step, 2 * col + 1] = rate
        return u

    def yaw_at_steps(self) -> np.ndarray:
        """The program yaw [rad] at the start of every step (what the telemetry's ``psi_p`` records)."""
        if self.knots is not None:
            return knot_yaw(np.arange(self.n_steps) * self.dt_s, self.knots)
        return self.step_inputs()[:, 0]

    def knot_table(self) -> tuple[np.ndarray, ...]:
        """The program's boundaries as a command table gives them to the estimator (``Telemetry.program_knots``):
        times [s] on the record's clock (``t0_s`` at the first step) and yaws [rad, unwrapped] (piecewise linear
        between them; with acceleration-limited slews a third array, each piece's acceleration [rad/s^2])."""
        if self.knots is not None:
            kt, *rest = (np.array(k, float) for k in self.knots)
        else:
            segs = self.segments
            kt = np.array([segs[0].t_start_s] + [s.t_end_s for s in segs])
            rest = [np.array([segs[0].yaw_start_rad] + [s.yaw_end_rad for s in segs])]
        return (self.t0_s + kt, *rest)

    def times_s(self) -> np.ndarray:
        """Start time [s] of every step."""
        return np.arange(self.n_steps) * self.dt_s


def slew_delta(target_rad: float, yaw_rad: float, direction: SlewDirection = SlewDirection.SHORTEST) -> float:
    """The yaw change [rad] of the slew from ``yaw_rad`` to ``target_rad`` turning ``direction``: the short way
    round (``+pi`` at exactly 180 deg), or the whole way up (``(0, 2 pi)``) or down (``(-2 pi, 0)``); 0 when the
    two are one attitude."""
    delta = math.remainder(target_rad - yaw_rad, 2 * math.pi)
    if math.isclose(abs(delta), math.pi):
        delta = math.pi
    if direction is SlewDirection.POSITIVE and delta < 0.0:
        return delta + 2 * math.pi
    if direction is SlewDirection.NEGATIVE and delta > 0.0:
        return delta - 2 * math.pi
    return delta


def flown_program(stops: list[Stop] | tuple[Stop, ...], slew_rate_rad_s: float, dt_s: float, steps_per_sample: int,
                  orbit_rates: Any = None, t0_s: float = 0.0,
                  slew_acceleration_rad_s2: float | None = None) -> YawProgram:
    """The one builder of a program as a spacecraft flies its commands (every flight, design and command table uses
    it): each slew at the rate limit for ``|delta| / slew_rate_rad_s`` the short way round (or the way its stop's
    ``direction`` says), accelerating and decelerating at ``slew_acceleration_rad_s2`` when given
    (:func:`slew_profile`), each stop for its dwell, wherever that puts the boundaries (:meth:`YawProgram.build`
    ``exact``); the program ends on a whole Earth-sensor
    sample (``steps_per_sample`` RK4 steps of ``dt_s``) and is flown from ``t0_s`` [s] on the orbit's clock
    (``orbit_rates``: None for a circular orbit)."""
    prog = YawProgram.build(stops, slew_rate_rad_s, dt_s, align_steps=steps_per_sample, exact=True,
                            slew_acceleration_rad_s2=slew_acceleration_rad_s2)
    return prog.on_orbit(orbit_rates, t0_s)
