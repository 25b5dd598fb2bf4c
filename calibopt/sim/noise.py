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

Draws come from one counter-based generator (SplitMix64 hashing, Box-Muller; C in the Monte
Carlo loop, NumPy here, bitwise equal), so draw ``i`` of seed ``s`` is the same noise in a single
flight, in ``simulate_telemetry`` and in a Monte Carlo campaign, on every machine and backend.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np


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

    def scaled(self, k: float) -> NoiseModel:
        """Every sigma times ``k`` (a robust design's "the noise is k times the declared"): the EHS white and
        Gauss-Markov terms, the periodic amplitudes, the gyro white, angle random walk, bias instability and bias
        random walk; the correlation times and the sample period unchanged."""
        if k == 1.0:
            return self
        per = self.periodic
        return replace(self, ehs_white_rad=self.ehs_white_rad * k, ehs_markov_rad=self.ehs_markov_rad * k,
                       periodic=None if per is None else replace(per, roll_rad=per.roll_rad * k,
                                                                 pitch_rad=per.pitch_rad * k),
                       gyro_white_rad_s=self.gyro_white_rad_s * k, gyro_arw_rad_sqrt_s=self.gyro_arw_rad_sqrt_s * k,
                       gyro_bias_markov_rad_s=self.gyro_bias_markov_rad_s * k,
                       gyro_bias_random_walk_rad_s_sqrt_s=self.gyro_bias_random_walk_rad_s_sqrt_s * k)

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

    def discrete(self, dt_s: float, w0_rad_s: float = 0.0, t0_s: float = 0.0) -> DiscreteNoise:
        """The model discretised for RK4 steps of ``dt_s`` and its EHS samples (the one place this is done)."""
        per = self.periodic
        m = self.steps_per_sample(dt_s)
        gm_a, _ = gauss_markov(self.ehs_markov_time_s, m * dt_s) if self.ehs_markov_rad else (0.0, 0.0)
        b_a, _ = gauss_markov(self.gyro_bias_markov_time_s, dt_s) if self.gyro_bias_markov_rad_s else (0.0, 0.0)
        return DiscreteNoise(
            self.ehs_white_rad, self.ehs_markov_rad, gm_a,
            per.roll_rad if per else 0.0, per.pitch_rad if per else 0.0,
            per.roll_phase_rad if per else 0.0, per.pitch_phase_rad if per else 0.0,
            float(per.harmonic) if per else 1.0, per.u0_rad if per else 0.0, w0_rad_s, t0_s,
            self.gyro_step_sigma_rad_s(dt_s), self.gyro_bias_markov_rad_s, b_a,
            self.gyro_bias_random_walk_rad_s_sqrt_s * math.sqrt(dt_s), m)

    def generate(self, seed: int, sample: int, n_steps: int, dt_s: float, w0_rad_s: float,
                 t0_s: float = 0.0) -> np.ndarray | None:
        """Noise of draw ``sample`` of ``seed``, ``(n_steps, 5)`` per RK4 step (:data:`NOISE_NAMES`), None if zero.

        The counter-based generator: every deviate is a pure function of ``(seed, sample, stream,
        counter)``, bitwise the same as the compiled Monte Carlo loop draws for campaign sample
        ``sample`` (:mod:`calibopt.sim.batch`), so "draw i of seed s" is one noise everywhere.
        EHS errors change at the first step of every sample and are held over it; ``t0_s`` is the
        flight's start time (for the periodic term).
        """
        if self.is_zero:
            return None
        return _generate(self, int(seed), int(sample), n_steps, dt_s, w0_rad_s, t0_s)


@dataclass(frozen=True)
class DiscreteNoise:
    """A :class:`NoiseModel` per RK4 step / EHS sample: the constants the generators (C and NumPy) use."""

    ehs_white: float
    gm_sigma: float
    gm_a: float  # EHS Gauss-Markov: g+ = a g + sqrt(1 - a^2) sigma w, per EHS sample
    per_roll: float
    per_pitch: float
    ph_roll: float
    ph_pitch: float
    per_n: float
    per_u0: float
    w0: float
    t0: float
    gyro_sigma: float  # white rate noise per RK4 step
    bias_gm_sigma: float
    bias_a: float  # gyro bias Gauss-Markov, per RK4 step
    bias_rw: float  # gyro bias random walk increment per RK4 step (1 sigma)
    m: int  # RK4 steps per EHS sample


def gauss_markov(tau_s: float, dt_s: float) -> tuple[float, float]:
    """First-order Gauss-Markov over ``dt_s``: ``(a, q)`` with ``x+ = a x + sqrt(q) sigma w``, ``a = exp(-dt/tau)``,
    ``q = 1 - a^2`` (stationary unit variance). Used by the generators, the estimator's filter and the design."""
    a = math.exp(-dt_s / tau_s)
    return a, 1.0 - a * a



_M1, _M2, _GOLD = np.uint64(0xBF58476D1CE4E5B9), np.uint64(0x94D049BB133111EB), np.uint64(0x9E3779B97F4A7C15)


def _mix(z: np.ndarray) -> np.ndarray:
    with np.errstate(over="ignore"):
        z = (z + _GOLD).astype(np.uint64)
        z = (z ^ (z >> np.uint64(30))) * _M1
        z = (z ^ (z >> np.uint64(27))) * _M2
        return z ^ (z >> np.uint64(31))


def _normal2(key: np.uint64, ctr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    c = np.asarray(ctr, dtype=np.uint64)
    with np.errstate(over="ignore"):
        a = _mix(key ^ _mix(np.uint64(2) * c))
        b = _mix(key ^ _mix(np.uint64(2) * c + np.uint64(1)))
    u1 = ((a >> np.uint64(11)).astype(float) + 0.5) * 2.0**-53
    u2 = ((b >> np.uint64(11)).astype(float) + 0.5) * 2.0**-53
    r = np.sqrt(-2.0 * np.log(u1))
    return r * np.cos(6.283185307179586 * u2), r * np.sin(6.283185307179586 * u2)


def _generate(noise: NoiseModel, seed: int, sample: int, n_steps: int, dt_s: float, w0_rad_s: float,
              t0_s: float) -> np.ndarray:
    """The counter-based generator of :mod:`calibopt.sim.batch`'s C loop, in NumPy (its reference twin)."""
    cn = noise.discrete(dt_s, w0_rad_s, t0_s)
    with np.errstate(over="ignore"):
        key = _mix(np.uint64(seed) ^ _mix(np.uint64(sample) + np.uint64(0x632BE59BD9B4E019)))
    m = cn.m
    n_samp = -(-n_steps // m)
    js = np.arange(n_samp, dtype=np.uint64)
    z0, z1 = _normal2(key, js)
    z2, z3 = _normal2(key, (np.uint64(1) << np.uint64(40)) + js)
    g = np.zeros((n_samp, 2))
    if cn.gm_sigma > 0:
        q = cn.gm_sigma * math.sqrt(1 - cn.gm_a**2)
        g[0] = cn.gm_sigma * z2[0], cn.gm_sigma * z3[0]
        for j in range(1, n_samp):
            g[j] = cn.gm_a * g[j - 1] + q * np.array([z2[j], z3[j]])
    t = cn.t0 + np.arange(n_samp) * m * dt_s
    ang = cn.per_n * (cn.per_u0 + cn.w0 * t)
    ehs = np.column_stack([cn.ehs_white * z0 + g[:, 0] + cn.per_roll * np.cos(ang + cn.ph_roll),
                           cn.ehs_white * z1 + g[:, 1] + cn.per_pitch * np.cos(ang + cn.ph_pitch)])
    out = np.zeros((n_steps, 5))
    out[:, :2] = np.repeat(ehs, m, axis=0)[:n_steps]
    k = np.arange(n_steps, dtype=np.uint64)
    if cn.gyro_sigma > 0:
        a0, a1 = _normal2(key, (np.uint64(2) << np.uint64(40)) + np.uint64(2) * k)
        a2, _ = _normal2(key, (np.uint64(2) << np.uint64(40)) + np.uint64(2) * k + np.uint64(1))
        out[:, 2:5] += cn.gyro_sigma * np.column_stack([a0, a1, a2])
    if cn.bias_gm_sigma > 0 or cn.bias_rw > 0:
        b0, b1 = _normal2(key, (np.uint64(3) << np.uint64(40)) + np.uint64(2) * k)
        b2, _ = _normal2(key, (np.uint64(3) << np.uint64(40)) + np.uint64(2) * k + np.uint64(1))
        z = np.column_stack([b0, b1, b2])
        b = np.zeros((n_steps, 3))
        if cn.bias_gm_sigma > 0:
            q = cn.bias_gm_sigma * math.sqrt(1 - cn.bias_a**2)
            b[0] = cn.bias_gm_sigma * z[0]
            for j in range(1, n_steps):
                b[j] = cn.bias_a * b[j - 1] + q * z[j]
        else:
            b[1:] = np.cumsum(cn.bias_rw * z[1:], axis=0)
        out[:, 2:5] += b
    return out
