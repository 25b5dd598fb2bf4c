"""Program yaw ``psi_p(t)``: stops joined by rate-limited slews on a fixed time grid."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from calibopt.model.gyrocompass import N_PROGRAM_INPUTS


@dataclass(frozen=True)
class Stop:
    """One yaw stop: program yaw [rad] held for ``dwell_s`` [s]."""

    yaw_rad: float
    dwell_s: float


@dataclass(frozen=True)
class Segment:
    """A piece of the program on the step grid: steps ``[first_step, last_step)``."""

    kind: str  # "stop" or "slew"
    first_step: int
    last_step: int
    yaw_start_rad: float
    yaw_end_rad: float
    stop_index: int  # index into the stop list for a stop, -1 for a slew


@dataclass(frozen=True)
class YawProgram:
    """A yaw program sampled for fixed-step RK4.

    Every segment starts and ends on a step boundary: dwell times are rounded to
    whole steps and a slew lasts the smallest whole number of steps that keeps its
    rate at or below ``slew_rate_rad_s``. Inside a step the program is therefore a
    polynomial of degree <= 1 and RK4 integrates it without a kink. A slew goes the
    short way round (``+`` at exactly 180 deg); the yaw is kept unwrapped.
    """

    stops: tuple[Stop, ...]
    slew_rate_rad_s: float
    dt_s: float
    segments: tuple[Segment, ...]
    #: the orbit's time-varying rates (:class:`calibopt.model.orbit.OrbitRates`), None on a circular orbit
    orbit_rates: Any = None
    #: time of the program's first step on the orbit's clock [s] (the orbit's t = 0 is its epoch)
    t0_s: float = 0.0

    def on_orbit(self, orbit_rates: Any, t0_s: float = 0.0) -> YawProgram:
        """The same program flown from ``t0_s`` [s] on an orbit with time-varying rates (None: circular)."""
        return replace(self, orbit_rates=orbit_rates, t0_s=float(t0_s))

    @classmethod
    def build(cls, stops: list[Stop] | tuple[Stop, ...], slew_rate_rad_s: float, dt_s: float,
              align_steps: int = 1) -> YawProgram:
        """Program of ``stops``; with ``align_steps = m`` every segment spans a multiple of m steps.

        Aligning to the steps of one Earth-sensor sample keeps every stop and slew
        boundary on a sample instant, so telemetry sampled per EHS reading sees the
        program exactly (it is linear between samples).
        """
        if not stops:
            raise ValueError("a yaw program needs at least one stop")
        if slew_rate_rad_s <= 0 or dt_s <= 0:
            raise ValueError("slew rate and time step must be positive")
        segments: list[Segment] = []
        step = 0
        yaw = float(stops[0].yaw_rad)
        for i, stop in enumerate(stops):
            if i > 0:
                delta = math.remainder(stop.yaw_rad - yaw, 2 * math.pi)
                if math.isclose(abs(delta), math.pi):
                    delta = math.pi
                n_slew = math.ceil(abs(delta) / (slew_rate_rad_s * dt_s) - 1e-9)
                n_slew = -(-n_slew // align_steps) * align_steps
                if n_slew > 0:
                    segments.append(Segment("slew", step, step + n_slew, yaw, yaw + delta, -1))
                    step += n_slew
                    yaw += delta
            n_dwell = max(1, round(stop.dwell_s / (dt_s * align_steps))) * align_steps
            segments.append(Segment("stop", step, step + n_dwell, yaw, yaw, i))
            step += n_dwell
        return cls(tuple(stops), float(slew_rate_rad_s), float(dt_s), tuple(segments))

    @property
    def n_steps(self) -> int:
        return self.segments[-1].last_step

    @property
    def duration_s(self) -> float:
        return self.n_steps * self.dt_s

    def stop_segments(self) -> list[Segment]:
        return [s for s in self.segments if s.kind == "stop"]

    def step_inputs(self) -> np.ndarray:
        """RK4 program input per step, ``(n_steps, 12)`` (:data:`~calibopt.model.gyrocompass.PROGRAM_INPUT_NAMES`):
        yaw [rad] and rate [rad/s] at t, t+h/2, t+h, then the orbital-rate offsets [rad/s] at the same instants."""
        u = np.zeros((self.n_steps, N_PROGRAM_INPUTS))
        h = self.dt_s
        if self.orbit_rates is not None:
            t = self.t0_s + np.arange(self.n_steps) * h
            for col, frac in enumerate((0.0, 0.5, 1.0)):
                u[:, 6 + 2 * col: 8 + 2 * col] = self.orbit_rates.offsets_rad_s(t + frac * h)
        for seg in self.segments:
            n = seg.last_step - seg.first_step
            rate = (seg.yaw_end_rad - seg.yaw_start_rad) / (n * h)
            k = np.arange(n, dtype=float)
            for col, frac in enumerate((0.0, 0.5, 1.0)):
                u[seg.first_step : seg.last_step, 2 * col] = seg.yaw_start_rad + rate * (k + frac) * h
                u[seg.first_step : seg.last_step, 2 * col + 1] = rate
        return u

    def times_s(self) -> np.ndarray:
        """Start time [s] of every step."""
        return np.arange(self.n_steps) * self.dt_s
