"""Instrument noise models, drawn from an explicit seed and fed to the simulator per step.

The on-board loop takes one Earth-sensor (EHS) reading every ``ehs_sample_period_s``
(an integer number of RK4 steps); the reading's error is held over that period and
drives the gyrocompass exactly as it enters the telemetry (the recorded ``eps``, ``mu``
are the signals the loop used). Error terms, per axis (roll, pitch of the EHS;
x, y, z of the gyros), all in SI units:

* EHS white noise: independent between samples, ``ehs_white_rad`` (1 sigma per sample);
* EHS first-order Gauss-Markov error: stationary ``ehs_markov_rad`` (1 sigma) and
  correlation time ``ehs_markov_time_s``; per sample ``g+ = a g + sqrt(1 - a^2) sigma w``,
  ``a = exp(-T_s / tau)``;
* EHS systematic error periodic in the argument of latitude ``u = u0 + w0 t``
  (IR-radiance effects): ``A cos(n u + phase)`` per axis;
* gyro angle random walk ``N`` [rad/sqrt(s)]: white rate noise of 1 sigma ``N / sqrt(dt)``
  per step (so the angle error grows as ``N sqrt(t)``); ``gyro_white_rad_s`` is the same
  kind of noise given directly as 1 sigma per step;
* gyro bias instability: a Gauss-Markov rate error (``gyro_bias_markov_rad_s``,
  ``gyro_bias_markov_time_s``) or a rate random walk ``K`` [rad/s/sqrt(s)]
  (``b+ = b + K sqrt(dt) w``), stepped every RK4 step.

The draw order is fixed (EHS white, EHS Gauss-Markov, gyro white, gyro bias), so a seed
gives the same noise on every machine and backend.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from calibopt.model.gyrocompass import NOISE_NAMES


@dataclass(frozen=True)
class PeriodicError:
    """EHS error ``A cos(n u + phase)`` in roll and pitch, ``u = u0 + w0 t`` the argument of latitude."""

    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    roll_phase_rad: float = 0.0
    pitch_phase_rad: float = 0.0
    harmonic: int = 1
    u0_rad: float = 0.0

    def values(self, t_s: np.ndarray, w0_rad_s: float) -> np.ndarray:
        """``(len(t), 2)`` error [rad] at times ``t_s``."""
        u = self.harmonic * (self.u0_rad + w0_rad_s * np.asarray(t_s, dtype=float))
        return np.column_stack([self.roll_rad * np.cos(u + self.roll_phase_rad),
                                self.pitch_rad * np.cos(u + self.pitch_phase_rad)])


@dataclass(frozen=True)
class NoiseModel:
    """Noise of the EHS and the gyros (SI units); see the module docstring for each term."""

    ehs_sample_period_s: float | None = None  # None: one sample per RK4 step
    ehs_white_rad: float = 0.0
    ehs_markov_rad: float = 0.0
    ehs_markov_time_s: float = math.inf
    periodic: PeriodicError | None = None
    gyro_white_rad_s: float = 0.0
    gyro_arw_rad_sqrt_s: float = 0.0
    gyro_bias_markov_rad_s: float = 0.0
    gyro_bias_markov_time_s: float = math.inf
    gyro_bias_random_walk_rad_s_sqrt_s: float = 0.0

    @property
    def is_zero(self) -> bool:
        return not (self.ehs_white_rad or self.ehs_markov_rad or self.periodic or self.gyro_white_rad_s
                    or self.gyro_arw_rad_sqrt_s or self.gyro_bias_markov_rad_s
                    or self.gyro_bias_random_walk_rad_s_sqrt_s)

    def steps_per_sample(self, dt_s: float) -> int:
        """RK4 steps per EHS sample (``ehs_sample_period_s`` is a multiple of ``dt_s``)."""
        if self.ehs_sample_period_s is None:
            return 1
        m = round(self.ehs_sample_period_s / dt_s)
        if m < 1 or abs(m * dt_s - self.ehs_sample_period_s) > 1e-9 * self.ehs_sample_period_s:
            raise ValueError(f"EHS sample period {self.ehs_sample_period_s} s is not a multiple of dt {dt_s} s")
        return m

    def gyro_step_sigma_rad_s(self, dt_s: float) -> float:
        """1 sigma of the white gyro rate noise per RK4 step (ARW and per-step white combined)."""
        return math.hypot(self.gyro_white_rad_s, self.gyro_arw_rad_sqrt_s / math.sqrt(dt_s))

    def describe(self) -> dict[str, float | dict | None]:
        """The model as plain data (for results and estimation output)."""
        out: dict[str, float | dict | None] = {
            "ehs_sample_period_s": self.ehs_sample_period_s,
            "ehs_white_rad": self.ehs_white_rad,
            "ehs_markov_rad": self.ehs_markov_rad,
            "ehs_markov_time_s": None if math.isinf(self.ehs_markov_time_s) else self.ehs_markov_time_s,
            "gyro_white_rad_s": self.gyro_white_rad_s,
            "gyro_arw_rad_sqrt_s": self.gyro_arw_rad_sqrt_s,
            "gyro_bias_markov_rad_s": self.gyro_bias_markov_rad_s,
            "gyro_bias_markov_time_s": (None if math.isinf(self.gyro_bias_markov_time_s)
                                        else self.gyro_bias_markov_time_s),
            "gyro_bias_random_walk_rad_s_sqrt_s": self.gyro_bias_random_walk_rad_s_sqrt_s,
            "periodic": None if self.periodic is None else dict(self.periodic.__dict__),
        }
        return out

    def generate(self, rng: np.random.Generator, n_steps: int, dt_s: float, w0_rad_s: float,
                 t0_s: float = 0.0) -> np.ndarray | None:
        """Noise of one flight, ``(n_steps, 5)`` per RK4 step (:data:`NOISE_NAMES`), or None if zero.

        EHS errors change at the first step of every sample and are held over it;
        ``t0_s`` is the flight's start time (for the periodic term).
        """
        if self.is_zero:
            return None
        m = self.steps_per_sample(dt_s)
        n_samp = -(-n_steps // m)
        ehs = np.zeros((n_samp, 2))
        if self.ehs_white_rad:
            ehs += self.ehs_white_rad * rng.standard_normal((n_samp, 2))
        if self.ehs_markov_rad:
            ehs += markov(rng, n_samp, 2, self.ehs_markov_rad, m * dt_s / self.ehs_markov_time_s)
        if self.periodic is not None:
            ehs += self.periodic.values(t0_s + np.arange(n_samp) * m * dt_s, w0_rad_s)
        out = np.zeros((n_steps, len(NOISE_NAMES)))
        out[:, 0:2] = np.repeat(ehs, m, axis=0)[:n_steps]
        sig = self.gyro_step_sigma_rad_s(dt_s)
        if sig:
            out[:, 2:5] += sig * rng.standard_normal((n_steps, 3))
        if self.gyro_bias_markov_rad_s:
            out[:, 2:5] += markov(rng, n_steps, 3, self.gyro_bias_markov_rad_s, dt_s / self.gyro_bias_markov_time_s)
        if self.gyro_bias_random_walk_rad_s_sqrt_s:
            walk = self.gyro_bias_random_walk_rad_s_sqrt_s * math.sqrt(dt_s) * rng.standard_normal((n_steps, 3))
            out[:, 2:5] += np.cumsum(walk, axis=0) - walk  # starts at zero: the constant part is the drift
        return out


def markov(rng: np.random.Generator, n: int, n_axes: int, sigma: float, dt_over_tau: float) -> np.ndarray:
    """Stationary first-order Gauss-Markov sequence ``(n, n_axes)`` of 1 sigma ``sigma``."""
    from scipy.signal import lfilter  # imported here: scipy.signal takes a second to import

    a = math.exp(-dt_over_tau)
    w = rng.standard_normal((n, n_axes)) * sigma
    w[1:] *= math.sqrt(1.0 - a * a)
    return lfilter([1.0], [1.0, -a], w, axis=0)
