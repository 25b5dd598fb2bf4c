"""The models a robust design plans over (``design.robust`` with ``design.uncertain``): what the team does not
know yet, as a small weighted set of studies.

The prior is uniform over each declared range and the ranges independent:

* ``noise_scale: [low, high]``: every noise sigma times ``k`` (:meth:`calibopt.sim.noise.NoiseModel.scaled`);
* ``gyro_scale_factor_ppm: s``: the gyro scale factors' 1-sigma between the declared
  (``priors.gyro_scale_factor_ppm``, often 0) and ``s``; the estimator then carries them as nuisance with that
  prior (as its scale-factor probe does when the telemetry shows them), which costs the combinations information;
* ``loop_natural_frequency_percent`` / ``loop_damping_percent``: the attitude loop's ``wn`` and ``zeta`` off by up
  to that share (a finite loop; :func:`loop_varied` turns them into the model's ``tau = 1 / (2 zeta wn)``,
  ``K = wn / (2 zeta)``).

``expected`` minimises the criterion's expectation over the prior: the tensor 3-point Gauss-Legendre rule of each
range (exact for a criterion of degree 5 per range) while that is at most 9 models (1 or 2 ranges), else 9 Latin
hypercube samples of the prior (seeded by the design's seed) with equal weights. ``worst`` minimises the maximum
over the nominal model and the extremes: the corners of the ranges while they are at most 4 (1 or 2 ranges), else
both ends of each range with the others nominal. So 3-9 models, each an exact information of the flown maneuver
(the estimator's own filter) in the scores, and in the NLP the design model of its noise and scale-factor prior
(the design model's loop is the ideal one: a loop off nominal enters through the exact scores the multistart
and the symmetric sweep choose by).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, replace

import numpy as np

from calibopt.choices import RobustMode
from calibopt.model.gyrocompass import Stabilisation
from calibopt.sections import LoopSpec, Study, Uncertainty

#: The most models of the tensor rule (``expected``) before the sampled set takes over; the size of that set.
MAX_TENSOR_MODELS = 9
#: The most corners of the ranges (``worst``) before the ends of each range take over.
MAX_CORNERS = 4

_GL3_NODES = (-math.sqrt(0.6), 0.0, math.sqrt(0.6))  # on [-1, 1]
_GL3_WEIGHTS = (5.0 / 18.0, 8.0 / 18.0, 5.0 / 18.0)  # sum 1: the mean over a uniform prior


@dataclass(frozen=True)
class Scenario:
    """One model of the set: its departures from the declared study and its weight (the weights sum to 1)."""

    noise_scale: float = 1.0
    #: the gyro scale factors' 1-sigma (dimensionless) the estimator carries; None: the declared one
    scale_factor_prior: float | None = None
    natural_frequency_factor: float = 1.0
    damping_factor: float = 1.0
    weight: float = 1.0

    def scale_factor_sigma(self, declared: float) -> float:
        """The scale factors' 1-sigma of this model: its own, else the ``declared`` one (``priors``)."""
        return declared if self.scale_factor_prior is None else self.scale_factor_prior

    def applied(self, study: Study) -> Study:
        """``study`` as this model has it (noise scaled, the scale-factor prior, the loop varied)."""
        out = study.with_noise_scaled(self.noise_scale)
        if self.scale_factor_prior is not None:
            out = replace(out, priors=replace(out.priors, gyro_scale_factor=self.scale_factor_prior))
        if (self.natural_frequency_factor, self.damping_factor) != (1.0, 1.0):
            out = replace(out, loop=loop_varied(out.loop, self.natural_frequency_factor, self.damping_factor))
        return out

    def as_dict(self, declared_sf_prior: float) -> dict:
        return {"weight": self.weight, "noise_scale": self.noise_scale,
                "gyro_scale_factor_ppm": self.scale_factor_sigma(declared_sf_prior) * 1e6,
                "loop_natural_frequency_factor": self.natural_frequency_factor,
                "loop_damping_factor": self.damping_factor}


NOMINAL = Scenario()


def loop_varied(loop: LoopSpec, wn_factor: float, zeta_factor: float) -> LoopSpec:
    """The finite loop with its natural frequency and damping times the factors: from ``tau Delta'' + Delta' +
    K Delta`` (docs/physics.md, the finite loop), ``wn = sqrt(K / tau)``, ``zeta = 1 / (2 wn tau)``."""
    if loop.stabilisation is Stabilisation.IDEAL:
        raise ValueError("the ideal loop has no natural frequency or damping")
    wn = math.sqrt(loop.stab_attitude_gain_1_s / loop.stab_time_constant_s) * wn_factor
    zeta = 1.0 / (2.0 * math.sqrt(loop.stab_attitude_gain_1_s / loop.stab_time_constant_s)
                  * loop.stab_time_constant_s) * zeta_factor
    return replace(loop, stab_time_constant_s=1.0 / (2.0 * zeta * wn), stab_attitude_gain_1_s=wn / (2.0 * zeta))


def _ranges(u: Uncertainty, declared_sf_prior: float) -> list[tuple[str, float, float]]:
    """``(field of Scenario, low, high)`` of every declared range."""
    out = []
    if u.noise_scale is not None:
        out.append(("noise_scale", *map(float, u.noise_scale)))
    if u.gyro_scale_factor is not None:
        out.append(("scale_factor_prior", float(declared_sf_prior), float(u.gyro_scale_factor)))
    if u.loop_natural_frequency_fraction is not None:
        f = float(u.loop_natural_frequency_fraction)
        out.append(("natural_frequency_factor", 1.0 - f, 1.0 + f))
    if u.loop_damping_fraction is not None:
        f = float(u.loop_damping_fraction)
        out.append(("damping_factor", 1.0 - f, 1.0 + f))
    return out


def scenario_set(mode: RobustMode | None, u: Uncertainty, declared_sf_prior: float = 0.0,
                 seed: int = 0) -> tuple[Scenario, ...]:
    """The weighted models of ``mode`` over the prior ``u`` (module docstring); ``(NOMINAL,)`` without one."""
    ranges = _ranges(u, declared_sf_prior)
    if mode is None or not ranges:
        return (NOMINAL,)
    names = [r[0] for r in ranges]
    mid = [(lo + hi) / 2.0 for _, lo, hi in ranges]
    half = [(hi - lo) / 2.0 for _, lo, hi in ranges]
    d = len(ranges)
    if RobustMode(mode) is RobustMode.WORST:
        nominal = {n: None if n == "scale_factor_prior" else 1.0 for n in names}
        if 2 ** d <= MAX_CORNERS:
            points = [dict(zip(names, c)) for c in itertools.product(*[(lo, hi) for _, lo, hi in ranges])]
        else:
            points = [{**nominal, n: v} for n, lo, hi in ranges for v in (lo, hi)]
        points = [nominal] + points
        return tuple(_scenario(p, 1.0 / len(points)) for p in points)
    if 3 ** d <= MAX_TENSOR_MODELS:
        out = []
        for idx in itertools.product(range(3), repeat=d):
            w = float(np.prod([_GL3_WEIGHTS[i] for i in idx]))
            out.append(_scenario({n: m + h * _GL3_NODES[i] for n, m, h, i in zip(names, mid, half, idx)}, w))
        return tuple(out)
    from scipy.stats import qmc

    unit = qmc.LatinHypercube(d, seed=np.random.default_rng(seed)).random(MAX_TENSOR_MODELS)
    return tuple(_scenario({n: lo + (hi - lo) * float(x) for (n, lo, hi), x in zip(ranges, row)},
                           1.0 / MAX_TENSOR_MODELS) for row in unit)


def _scenario(values: dict, weight: float) -> Scenario:
    return Scenario(weight=weight, **{k: v for k, v in values.items() if v is not None})


#: The third entry of a draw's seed sequence for its model (``[seed, i]`` draws the instrument errors).
_MODEL_STREAM = 20261222


def draw_model(u: Uncertainty, declared_sf_prior: float, seed: int, i: int) -> Scenario:
    """The model of Monte Carlo draw ``i`` drawn from the prior ``u`` (uniform in each range, independent), from
    its own stream ``numpy.random.default_rng([seed, i, _MODEL_STREAM])``: a draw's instrument errors and noise
    stay those of the declared-model Monte Carlo."""
    rng = np.random.default_rng([seed, i, _MODEL_STREAM])
    return _scenario({n: float(rng.uniform(lo, hi)) for n, lo, hi in _ranges(u, declared_sf_prior)}, 1.0)
