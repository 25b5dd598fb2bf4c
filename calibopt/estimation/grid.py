"""The estimator's time grid: one node per Earth-sensor sample of the on-board loop.

Telemetry rows sit on this grid; samples the telemetry lacks (gaps in time, NaN rows
dropped, telemetry decimated below the loop rate) are nodes marked *missing*, where the
loop's input is unknown and the filter models it as noise.

The program yaw is piecewise linear. A spacecraft's slews start and end between samples (a
148.3 deg slew at 1 deg/s lasts 148.3 s): :func:`program_knots` finds each boundary from the
recorded ``psi_p`` samples (the samples inside a constant-rate slew lie on one line; where it
meets the stop's yaw is the boundary, far below a sample's length), or a command table gives them
(``Telemetry.program_knots``). The RK4 steps that hold a boundary get moment-matched inputs
(:func:`calibopt.sim.program.rk4_yaw_input`), the others the program's point values.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, replace

import numpy as np

from calibopt.errors import TelemetryError
from calibopt.model.gyrocompass import N_ORBIT_INPUTS, N_PROGRAM_INPUTS, ORBIT_INPUT_COLUMNS
from calibopt.sim.program import knot_yaw, program_input, slew_profile
from calibopt.telemetry import Telemetry, stop_runs

#: Relative tolerance of a time step against a whole number of sample periods.
GRID_TOL = 1e-3


@dataclass(frozen=True)
class Grid:
    """Nodes ``t_s`` (N,), program yaw ``psi_rad`` (N,, unwrapped), signals ``y`` (N, 2: eps, mu),
    ``rec`` (recorded flags: a node with at least one reading), ``partial`` (N, 2) the recorded readings of each node
    (None: every recorded node has both; :attr:`channels`), RK4 step ``h_s`` (``n_sub`` steps per sample), and the
    RK4 program input :meth:`program_input` (yaw, rate and the orbital-rate offsets at the three RK4 instants of
    every step, :data:`~calibopt.model.gyrocompass.PROGRAM_INPUT_NAMES`), computed on demand for a range of nodes: a
    long record never holds all of it (24 ``n_sub`` numbers per node). The orbital-frame offsets of a time-varying orbit
    are computed once per grid when they fit in :data:`ORBIT_CACHE_BYTES` (each Gauss-Newton iteration asks for
    the program input again)."""

    t_s: np.ndarray
    psi_rad: np.ndarray
    y: np.ndarray
    rec: np.ndarray
    sample_period_s: float
    n_sub: int
    h_s: float
    orbit_rates: object = None  # OrbitRates, or None on a circular orbit
    #: ``(times [s], yaws [rad])`` of the program when a boundary lies between samples (:func:`program_knots`);
    #: None when the program is linear between nodes
    knots: tuple[np.ndarray, ...] | None = None
    #: slews whose ends :func:`program_knots` could not place (left linear between their outer samples)
    program_notes: tuple[str, ...] = ()
    #: (N, 2) bool: which of eps, mu each node recorded (rows of :class:`~calibopt.telemetry.PartialRows` have one);
    #: None when every recorded node has both. Read through :attr:`channels` (which also honours ``rec``).
    partial: np.ndarray | None = None

    def __post_init__(self):
        object.__setattr__(self, "_orbit_cache", None)
        object.__setattr__(self, "_input_cache", {})
        ch = np.repeat(np.asarray(self.rec, dtype=float)[:, None], 2, axis=1)
        if self.partial is not None:
            ch *= self.partial
        ch.flags.writeable = False
        object.__setattr__(self, "_channels", ch)  # made once: every pass and chunk reads it

    @property
    def program_digest(self) -> str:
        """A digest of what the program input and the loop's inputs are made of: the nodes, the program yaw and its
        knots, the readings recorded (two grids with one digest, RK4 step and orbit fly the same loop inputs; made
        once)."""
        cached = self.__dict__.get("_digest")
        if cached is None:
            digest = hashlib.blake2b(digest_size=16)
            for a in (self.t_s, self.psi_rad, self.channels, *(self.knots or ())):
                digest.update(np.ascontiguousarray(a, dtype=float).tobytes())
                digest.update(b"|")
            cached = digest.hexdigest()
            object.__setattr__(self, "_digest", cached)
        return cached

    def share_inputs(self, other: Grid) -> None:
        """Use ``other``'s kept program inputs and orbital-frame offsets from now on: a grid of the same program on
        the same nodes (fits in lockstep, :func:`calibopt.estimation.lockstep.grid_key`), whose inputs are equal."""
        object.__setattr__(self, "_input_cache", other._input_cache)
        if other._orbit_cache is not None:
            object.__setattr__(self, "_orbit_cache", other._orbit_cache)

    @property
    def n_recorded(self) -> int:
        return int(self.rec.sum())

    @property
    def channels(self) -> np.ndarray:
        """``(N, 2)`` float flags of the readings (eps, mu) each node recorded: what drove the loop as recorded
        (input-driven) and what is measured; 0 where the reading is missing (a gap in that channel). Read-only."""
        return self._channels

    @property
    def measured(self) -> np.ndarray:
        """``(n_recorded, 2)`` bool: which reading of each recorded node is a measurement (the rows of the whitened
        innovations that carry data; the others are zero)."""
        return self.channels[np.asarray(self.rec, dtype=bool)] > 0

    @property
    def whole(self) -> np.ndarray:
        """``(N,)`` bool: the nodes that recorded both readings (the telemetry's whole rows, where still used)."""
        return self.channels.sum(axis=1) == 2

    @property
    def n_partial(self) -> int:
        """Recorded nodes with one reading."""
        return int(np.count_nonzero(self.channels.sum(axis=1) == 1))

    def _orbit_offsets(self, a: int, b: int) -> np.ndarray:
        """``(b - a, n_sub, 3, N_ORBIT_INPUTS)``: the orbital-frame offsets at every sub-step's three RK4 nodes."""
        n, ns = self.t_s.size, self.n_sub
        if self._orbit_cache is None and n * ns * 3 * N_ORBIT_INPUTS * 8 <= ORBIT_CACHE_BYTES:
            object.__setattr__(self, "_orbit_cache", self._orbit_offsets_of(0, n))
        if self._orbit_cache is not None:
            return self._orbit_cache[a:b]
        return self._orbit_offsets_of(a, b)

    def _orbit_offsets_of(self, a: int, b: int) -> np.ndarray:
        h, ns = self.h_s, self.n_sub
        frac = (np.arange(ns)[:, None] + np.array([0.0, 0.5, 1.0])[None, :]) * h  # (n_sub, 3)
        # the steps after the last node lead to no sample (their state is never read): they take the last node's
        # inputs, so the orbit need only be known over the record itself (an ephemeris ending at its last sample)
        t = np.minimum(self.t_s[a:b, None, None] + frac[None], self.t_s[-1])
        return self.orbit_rates.offsets_rad_s(t)

    @property
    def U(self) -> np.ndarray:
        """The program input of every node ``(N, 12 n_sub)`` (:meth:`program_input`)."""
        return self.program_input(0, self.t_s.size)

    def program_input(self, a: int, b: int) -> np.ndarray:
        """``(b - a, 24 n_sub)``: the RK4 program input of nodes ``a .. b-1`` (the yaw linear between nodes, or the
        program's knots with the steps that hold one moment matched). Kept for the next Gauss-Newton pass (which asks
        for the same ranges) while the grid's inputs fit in :data:`INPUT_CACHE_BYTES`; read-only."""
        key = (int(a), int(b))
        cached = self._input_cache.get(key)
        if cached is not None:
            return cached
        U = self._program_input(a, b)
        held = sum(u.nbytes for u in self._input_cache.values())
        if held + U.nbytes <= INPUT_CACHE_BYTES:
            U.flags.writeable = False
            self._input_cache[key] = U
        return U

    def _program_input(self, a: int, b: int) -> np.ndarray:
        n = self.t_s.size
        if self.knots is not None:
            return self._program_input_knots(a, b)
        psi = self.psi_rad[a:b]
        psi_next = self.psi_rad[a + 1:b + 1] if b < n else np.append(self.psi_rad[a + 1:], self.psi_rad[-1])
        rate = (psi_next - psi) / self.sample_period_s
        nu, h = N_PROGRAM_INPUTS, self.h_s
        U = np.zeros((b - a, nu * self.n_sub))
        no = N_ORBIT_INPUTS
        orb = self._orbit_offsets(a, b) if self.orbit_rates is not None else None
        for s in range(self.n_sub):
            for c, (c0, frac) in enumerate(zip(ORBIT_INPUT_COLUMNS, (0.0, 0.5, 1.0))):
                U[:, nu * s + 2 * c] = psi + rate * (s + frac) * h
                U[:, nu * s + 2 * c + 1] = rate
                if orb is not None:
                    U[:, nu * s + c0: nu * s + c0 + no] = orb[:, s, c]
        return U

    def _program_input_knots(self, a: int, b: int) -> np.ndarray:
        nu, h, ns = N_PROGRAM_INPUTS, self.h_s, self.n_sub
        t = (self.t_s[a:b, None] + h * np.arange(ns)[None, :]).ravel()
        U = np.zeros((b - a, ns, nu))
        U[:, :, :6] = program_input(self.knots, t, h).reshape(b - a, ns, 6)
        if self.orbit_rates is not None:
            no = N_ORBIT_INPUTS
            orb = self._orbit_offsets(a, b)
            for c, c0 in enumerate(ORBIT_INPUT_COLUMNS):
                U[:, :, c0: c0 + no] = orb[:, :, c]
        return U.reshape(b - a, ns * nu)


#: Largest memory [bytes] a grid keeps the orbital-frame offsets of all its nodes in (beyond it: per chunk).
ORBIT_CACHE_BYTES = 64 * 2**20
#: Largest memory [bytes] a grid keeps its RK4 program inputs in between Gauss-Newton passes (3.2 MB for the 3300 s
#: of realistic_leo at 5 steps per sample; 2.1 ms of its 17 ms pass, measured)
INPUT_CACHE_BYTES = 64 * 2**20
#: A slew boundary closer than this to a sample [s] is taken as on it.
KNOT_SNAP_S = 1e-6
#: Largest deviation [rad] of a slew's samples from one line for it to be taken as a constant-rate slew
#: (4"; samples printed to 0.001 deg are within 0.0005 deg = 1.8").
SLEW_LINE_TOL_RAD = 2e-5


@dataclass(frozen=True)
class Knots:
    """A piecewise-linear program found from the samples: knot times [s] and yaws [rad], and what was found."""

    t_s: np.ndarray
    psi_rad: np.ndarray
    #: boundaries placed between samples
    n_placed: int
    #: slews whose boundaries could not be placed (left linear between their outer samples)
    unplaced: tuple[str, ...]
    #: each piece's acceleration [rad/s^2] when the slews are acceleration-limited, else None
    acc_rad_s2: np.ndarray | None = None

    def as_tuple(self) -> tuple[np.ndarray, ...]:
        return (self.t_s, self.psi_rad) if self.acc_rad_s2 is None else (self.t_s, self.psi_rad, self.acc_rad_s2)


def profile_program_knots(t_s: np.ndarray, psi_rad: np.ndarray, slew_rate_rad_s: float,
                          slew_accel_rad_s2: float) -> Knots:
    """:func:`program_knots` of acceleration-limited slews (``maneuver.slew_acceleration_<unit>``): each slew's
    profile is known but for its start, which the samples inside it give (each sample's time less the time the
    profile takes to its yaw, averaged); the knots are the slews' phases (accelerate, coast, decelerate), each
    piece with its acceleration. A slew whose samples are not on its profile, or with none inside, stays linear
    between its outer samples and is named in ``unplaced``."""
    t = np.asarray(t_s, float)
    psi = np.asarray(psi_rad, float)
    runs = stop_runs(psi)
    kt, ky, ka = [float(t[0])], [float(psi[0])], []
    placed, unplaced = 0, []

    def add(tk: float, yk: float, acc: float) -> None:
        if tk <= kt[-1] + KNOT_SNAP_S:  # a boundary on the last knot: that knot is it
            kt[-1], ky[-1] = max(kt[-1], tk), yk
            return
        kt.append(tk)
        ky.append(yk)
        ka.append(acc)

    for (_, l0), (f1, _) in zip(runs[:-1], runs[1:]):
        ia, ib = l0 - 1, f1
        ya, yb = float(psi[ia]), float(psi[ib])
        inside = np.arange(ia + 1, ib)
        prof, sgn = slew_profile(yb - ya, slew_rate_rad_s, slew_accel_rad_s2), math.copysign(1.0, yb - ya)
        where = f"the slew at t = {t[ia]:g}-{t[ib]:g} s"
        t_on = None
        if inside.size:
            t_on = float(np.mean(t[inside] - prof.time_to_turn_s(np.abs(psi[inside] - ya))))
            model = ya + sgn * prof.turned_rad(t[inside] - t_on)
            t_off = t_on + prof.duration_s
            if np.abs(model - psi[inside]).max() > SLEW_LINE_TOL_RAD:
                unplaced.append(f"{where} (its samples are not on the profile of maneuver.slew_rate and "
                                "slew_acceleration)")
                t_on = None
            elif not (t[ia] - 1e-3 <= t_on <= t[ia + 1] + 1e-3 and t[ib - 1] - 1e-3 <= t_off <= t[ib] + 1e-3):
                unplaced.append(f"{where} (its profile does not fit between the samples around it)")
                t_on = None
        elif t[ib] - t[ia] > 1.5 * float(np.median(np.diff(t))):
            unplaced.append(f"{where} (no sample inside it)")
        if t_on is None:
            add(float(t[ia]), ya, 0.0)
            add(float(t[ib]), yb, 0.0)
            continue
        t_on = min(max(t_on, float(t[ia])), float(t[ia + 1]))
        add(t_on, ya, 0.0)  # the stop, up to the slew's start
        for dt_, dy, acc in prof.phases():
            add(kt[-1] + dt_, ky[-1] + sgn * dy, sgn * acc)
        ky[-1] = yb
        placed += 1
    add(float(t[-1]), float(psi[-1]), 0.0)
    return Knots(np.array(kt), np.array(ky), placed, tuple(unplaced), np.array(ka))


def program_knots(t_s: np.ndarray, psi_rad: np.ndarray, slew_rate_rad_s: float | None = None) -> Knots:
    """The program through the recorded samples ``(t_s, psi_rad)`` (yaw unwrapped), with every slew's start and
    end placed where they are, between samples.

    Between the last sample of a stop (yaw ``a``) and the first of the next (yaw ``b``) the samples inside
    the slew lie on the line of its constant rate: the line's times at ``a`` and ``b`` are the slew's ends.
    With one sample inside, the commanded rate ``slew_rate_rad_s`` gives the line. A slew whose samples are
    not on one line (an acceleration-limited profile), or with no sample inside, stays linear between its
    outer samples (as it was flown if its ends are on samples) and is named in ``unplaced``.
    """
    t = np.asarray(t_s, float)
    psi = np.asarray(psi_rad, float)
    runs = stop_runs(psi)
    extra_t: list[float] = []
    extra_psi: list[float] = []
    unplaced = []
    dt = float(np.median(np.diff(t))) if t.size > 1 else 1.0
    for (_, l0), (f1, _) in zip(runs[:-1], runs[1:]):
        ia, ib = l0 - 1, f1  # last sample of the stop before, first of the stop after
        ya, yb = psi[ia], psi[ib]
        inside = np.arange(ia + 1, ib)
        where = f"the slew at t = {t[ia]:g}-{t[ib]:g} s"
        if inside.size >= 2:
            ti, yi = t[inside], psi[inside]
            A = np.column_stack([np.ones_like(ti), ti - ti.mean()])
            c, *_ = np.linalg.lstsq(A, yi, rcond=None)
            if c[1] == 0.0 or np.abs(A @ c - yi).max() > SLEW_LINE_TOL_RAD:
                unplaced.append(f"{where} (its samples are not on one line: not a constant-rate slew)")
                continue
            rate, c0, tm = c[1], c[0], ti.mean()
        elif inside.size == 1 and slew_rate_rad_s:
            rate = math.copysign(slew_rate_rad_s, yb - ya)
            tm, c0 = t[inside[0]], psi[inside[0]]
        else:
            if inside.size:
                unplaced.append(f"{where} (one sample inside it and no slew rate given)")
            elif t[ib] - t[ia] > 1.5 * dt:
                unplaced.append(f"{where} (no sample inside it)")
            continue
        t_on, t_off = tm + (ya - c0) / rate, tm + (yb - c0) / rate
        lo_ok = t[ia] - 1e-3 * dt <= t_on <= t[ia + 1] + 1e-3 * dt
        hi_ok = t[ib - 1] - 1e-3 * dt <= t_off <= t[ib] + 1e-3 * dt
        if not (lo_ok and hi_ok):
            unplaced.append(f"{where} (its line meets the stops' yaws outside the samples around it)")
            continue
        for tk, yk, lo, hi in ((t_on, ya, t[ia], t[ia + 1]), (t_off, yb, t[ib - 1], t[ib])):
            tk = min(max(tk, lo), hi)
            if min(tk - lo, hi - tk) > KNOT_SNAP_S:
                extra_t.append(tk)
                extra_psi.append(yk)
    kt = np.concatenate([t, extra_t])
    ky = np.concatenate([psi, extra_psi])
    order = np.argsort(kt, kind="stable")
    kt, ky = kt[order], ky[order]
    if kt.size > 2:  # only the knots where the rate changes
        slope = np.diff(ky) / np.maximum(np.diff(kt), 1e-300)
        keep = np.concatenate([[True], np.abs(np.diff(slope)) > 1e-9 * np.abs(slope[1:]) + 1e-15, [True]])
        kt, ky = kt[keep], ky[keep]
    return Knots(kt, ky, len(extra_t), tuple(unplaced))


def with_program(tel: Telemetry, knots: tuple[np.ndarray, np.ndarray], source: str = "the command table") -> Telemetry:
    """``tel`` with its program from a command table (knot times [s] on ``t_s``'s clock, yaws [rad]), checked
    against the recorded ``psi_p`` samples (a TelemetryError naming the worst sample when they disagree)."""
    knots = tuple(np.asarray(k, float) for k in knots)
    kt, ky = knots[0], knots[1]
    if tel.t_s[0] < kt[0] - 1e-6 or tel.t_s[-1] > kt[-1] + 1e-6:
        raise TelemetryError(f"{source} covers t = {kt[0]:g}-{kt[-1]:g} s, the telemetry t_s = {tel.t_s[0]:g}-"
                             f"{tel.t_s[-1]:g} s (the table's times count from the maneuver's start, as the "
                             "telemetry's t_s does when calibopt wrote it)")
    psi = np.unwrap(tel.psi_p_rad)
    model = knot_yaw(tel.t_s, knots)
    turns = np.round((model[0] - psi[0]) / (2 * np.pi)) * 2 * np.pi  # the table's yaw may start a turn away
    ky, model = ky - turns, model - turns
    dev = np.abs(model - psi)
    worst = int(np.argmax(dev))
    if dev[worst] > 1e-4:
        raise TelemetryError(f"{source} does not match the telemetry's psi_p: at t_s = {tel.t_s[worst]:g} s it "
                             f"gives {np.rad2deg(model[worst]):.4f} deg, the telemetry "
                             f"{np.rad2deg(psi[worst]):.4f} deg (give the table of the maneuver that was flown)")
    return replace(tel, psi_p_rad=psi, program_knots=(kt, ky, *knots[2:]))


#: Longest loop sample period calibopt accepts [s]: longer ones are times in the wrong unit.
MAX_SAMPLE_PERIOD_S = 10.0


def sample_period_from(tel: Telemetry) -> float:
    """The loop's sample period when not given: the most common spacing of the rows.

    Every row must then lie on that grid (:func:`build_grid` names the worst one that does not):
    a few rows off the grid cannot make the period look shorter.
    """
    dt = np.diff(tel.t_s)
    q = np.round(dt, 6)
    vals, counts = np.unique(q, return_counts=True)
    period = float(np.median(dt[q == vals[np.argmax(counts)]]))
    if period > MAX_SAMPLE_PERIOD_S:
        raise TelemetryError(f"the rows are {period:g} s apart: is t_s in seconds? (milliseconds would read as "
                             f"{period:g} s; calibopt takes loop sample periods up to {MAX_SAMPLE_PERIOD_S:g} s)")
    return period


def program_samples(tel: Telemetry) -> tuple[np.ndarray, np.ndarray]:
    """Times [s] and unwrapped program yaws [rad] of every row that recorded the yaw: the whole rows, the rows with
    one reading (``tel.partial``) and those with none (``tel.program_samples``), in time order."""
    parts = [(tel.t_s, tel.psi_p_rad)]
    if tel.partial is not None:
        parts.append((tel.partial.t_s, tel.partial.psi_p_rad))
    if tel.program_samples is not None:
        parts.append(tel.program_samples)
    if len(parts) == 1:
        return tel.t_s, np.unwrap(tel.psi_p_rad)
    t = np.concatenate([p[0] for p in parts])
    order = np.argsort(t, kind="stable")
    return t[order], np.unwrap(np.concatenate([p[1] for p in parts])[order])


def build_grid(tel: Telemetry, sample_period_s: float, dt_s: float, orbit_rates=None,
               slew_rate_rad_s: float | None = None, slew_accel_rad_s2: float | None = None) -> Grid:
    """Place the telemetry on the loop's sample grid; RK4 steps of at most ``dt_s``; the program's boundaries
    between samples from the samples (:func:`program_knots`, ``slew_rate_rad_s`` the commanded rate) or from
    the telemetry's command table.

    ``orbit_rates`` (:class:`~calibopt.model.orbit.OrbitRates`, None on a circular orbit): the
    orbital-rate offsets at the telemetry's times (``t_s`` counts from the orbit's t = 0).
    """
    ts = float(sample_period_s)
    k = _grid_index(tel.t_s, tel.t_s[0], ts)
    n = int(k[-1]) + 1
    if n > 20 * tel.t_s.size + 1000:
        raise TelemetryError(f"telemetry spans {n} loop samples of {ts:g} s but has only {tel.t_s.size} rows "
                             "(check noise.ehs_sample_period_s and the time column)")
    t = tel.t_s[0] + np.arange(n) * ts
    if orbit_rates is not None:  # the orbit must be known over the record (ConfigError naming its field)
        orbit_rates.orbit.check_span(float(t[0]), float(t[-1]))
    # the program yaw of every row that has it: whole rows, rows with one reading and rows with none (a blind window)
    t_prog, psi_prog = program_samples(tel)
    notes: tuple[str, ...] = ()
    if tel.program_knots is not None:  # a command table's program (checked against the samples)
        knots = tel.program_knots
    elif slew_accel_rad_s2 and slew_rate_rad_s:  # acceleration-limited slews: their profiles placed
        found = profile_program_knots(t_prog, psi_prog, slew_rate_rad_s, slew_accel_rad_s2)
        knots, notes = found.as_tuple(), found.unplaced
    else:
        found = program_knots(t_prog, psi_prog, slew_rate_rad_s)
        knots = (found.t_s, found.psi_rad) if found.n_placed else None
        notes = found.unplaced
    psi = np.interp(t, t_prog, psi_prog) if knots is None else knot_yaw(t, knots)
    y = np.zeros((n, 2))
    y[k, 0], y[k, 1] = tel.eps_rad, tel.mu_rad
    rec = np.zeros(n, dtype=bool)
    rec[k] = True
    partial = None
    if tel.partial is not None:  # rows with one reading: that channel recorded, the other a gap
        pr = tel.partial
        kp = _grid_index(pr.t_s, tel.t_s[0], ts)
        if rec[kp].any():
            i = int(np.flatnonzero(rec[kp])[0])
            raise TelemetryError(f"the row at t_s = {pr.t_s[i]:.6g} (one reading) falls on the loop sample of a whole "
                                 "row: two rows for one sample (check the time column)")
        have = np.column_stack([~np.isnan(pr.eps_rad), ~np.isnan(pr.mu_rad)])
        y[kp] = np.where(have, np.column_stack([pr.eps_rad, pr.mu_rad]), 0.0)
        rec[kp] = True
        partial = np.ones((n, 2), dtype=bool)
        partial[kp] = have
    n_sub = max(1, math.ceil(ts / dt_s - 1e-9))
    return Grid(t, psi, y, rec, ts, n_sub, ts / n_sub, orbit_rates, knots, notes, partial)


def _grid_index(t_s: np.ndarray, t0_s: float, ts: float) -> np.ndarray:
    """The loop sample of every row (``t0_s + k ts``); a TelemetryError naming the worst row off the grid."""
    rel = (t_s - t0_s) / ts
    k = np.rint(rel).astype(np.int64)
    off = np.abs(rel - k)
    bad = np.flatnonzero(off > GRID_TOL)
    if bad.size:
        i = int(bad[np.argmax(off[bad])])
        raise TelemetryError(
            f"{bad.size} row(s) are not on the loop's sample grid of {ts:g} s from t_s = {t0_s:g}; the worst, "
            f"t_s = {t_s[i]:.6g}, is {off[i] * ts:.3g} s off (set noise.ehs_sample_period_s to the on-board "
            "sample period; if the time stamps are jittered, --time-tolerance / telemetry.time_tolerance_s snaps them "
            "onto the grid)")
    return k
