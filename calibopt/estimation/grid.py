"""The estimator's time grid: one node per Earth-sensor sample of the on-board loop.

Telemetry rows sit on this grid; samples the telemetry lacks (gaps in time, NaN rows
dropped, telemetry decimated below the loop rate) are nodes marked *missing*, where the
loop's input is unknown and the filter models it as noise. The program yaw between
nodes is linear (it is, for slews that start and end on sample instants).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from calibopt.errors import TelemetryError
from calibopt.model.gyrocompass import N_PROGRAM_INPUTS
from calibopt.telemetry import Telemetry

#: Relative tolerance of a time step against a whole number of sample periods.
GRID_TOL = 1e-3


@dataclass(frozen=True)
class Grid:
    """Nodes ``t_s`` (N,), program yaw ``psi_rad`` (N,, unwrapped), signals ``y`` (N, 2: eps, mu),
    ``rec`` (recorded flags), RK4 step ``h_s`` (``n_sub`` steps per sample), and the RK4 program input
    :meth:`program_input` (yaw, rate and the orbital-rate offsets at the three RK4 instants of every step,
    :data:`~calibopt.model.gyrocompass.PROGRAM_INPUT_NAMES`), computed on demand for a range of nodes: a long
    record never holds all of it (12 ``n_sub`` numbers per node; issue 12)."""

    t_s: np.ndarray
    psi_rad: np.ndarray
    y: np.ndarray
    rec: np.ndarray
    sample_period_s: float
    n_sub: int
    h_s: float
    orbit_rates: object = None  # OrbitRates, or None on a circular orbit

    @property
    def n_recorded(self) -> int:
        return int(self.rec.sum())

    @property
    def U(self) -> np.ndarray:
        """The program input of every node ``(N, 12 n_sub)`` (:meth:`program_input`)."""
        return self.program_input(0, self.t_s.size)

    def program_input(self, a: int, b: int) -> np.ndarray:
        """``(b - a, 12 n_sub)``: the RK4 program input of nodes ``a .. b-1`` (the yaw is linear between nodes)."""
        n = self.t_s.size
        psi = self.psi_rad[a:b]
        psi_next = self.psi_rad[a + 1:b + 1] if b < n else np.append(self.psi_rad[a + 1:], self.psi_rad[-1])
        rate = (psi_next - psi) / self.sample_period_s
        t = self.t_s[a:b]
        nu, h = N_PROGRAM_INPUTS, self.h_s
        U = np.zeros((b - a, nu * self.n_sub))
        for s in range(self.n_sub):
            for c, frac in enumerate((0.0, 0.5, 1.0)):
                U[:, nu * s + 2 * c] = psi + rate * (s + frac) * h
                U[:, nu * s + 2 * c + 1] = rate
                if self.orbit_rates is not None:
                    U[:, nu * s + 6 + 2 * c: nu * s + 8 + 2 * c] = self.orbit_rates.offsets_rad_s(t + (s + frac) * h)
        return U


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


def build_grid(tel: Telemetry, sample_period_s: float, dt_s: float, orbit_rates=None) -> Grid:
    """Place the telemetry on the loop's sample grid; RK4 steps of at most ``dt_s``.

    ``orbit_rates`` (:class:`~calibopt.model.orbit.OrbitRates`, None on a circular orbit): the
    orbital-rate offsets at the telemetry's times (``t_s`` counts from the orbit's t = 0).
    """
    ts = float(sample_period_s)
    rel = (tel.t_s - tel.t_s[0]) / ts
    k = np.rint(rel).astype(np.int64)
    off = np.abs(rel - k)
    bad = np.flatnonzero(off > GRID_TOL)
    if bad.size:
        i = int(bad[np.argmax(off[bad])])
        raise TelemetryError(
            f"{bad.size} row(s) are not on the loop's sample grid of {ts:g} s from t_s = {tel.t_s[0]:g}; the worst, "
            f"t_s = {tel.t_s[i]:.6g}, is {off[i] * ts:.3g} s off (set noise.ehs_sample_period_s to the on-board "
            "sample period; if the time stamps are jittered, --time-tolerance / telemetry.time_tolerance_s snaps them "
            "onto the grid)")
    n = int(k[-1]) + 1
    if n > 20 * tel.t_s.size + 1000:
        raise TelemetryError(f"telemetry spans {n} loop samples of {ts:g} s but has only {tel.t_s.size} rows "
                             "(check noise.ehs_sample_period_s and the time column)")
    t = tel.t_s[0] + np.arange(n) * ts
    psi_rec = np.unwrap(tel.psi_p_rad)
    psi = np.interp(t, tel.t_s, psi_rec)
    y = np.zeros((n, 2))
    y[k, 0], y[k, 1] = tel.eps_rad, tel.mu_rad
    rec = np.zeros(n, dtype=bool)
    rec[k] = True
    n_sub = max(1, math.ceil(ts / dt_s - 1e-9))
    return Grid(t, psi, y, rec, ts, n_sub, ts / n_sub, orbit_rates)
