"""The numbers that judge a design: the criteria of its information matrix (expected post-calibration error,
A, D, E, modified E) and the stability of its calibration gains (eq. 12)."""

from __future__ import annotations

import math

import numpy as np

from calibopt.choices import Criterion
from calibopt.model.linear import linearise


def criterion_value(info: np.ndarray, criterion: Criterion, S: np.ndarray, W: np.ndarray, w0: float) -> float:
    """Numeric value of ``criterion`` for a 5 x 5 information matrix (physical units)."""
    nat = np.array([1.0, 1.0, w0, w0, w0])
    try:
        if criterion is Criterion.EXPECTED_ERROR:
            return float(np.trace(W @ S @ np.linalg.solve(info, S.T)))
        fn = info * np.outer(nat, nat)
        lam = np.linalg.eigvalsh(fn)
        if lam[0] <= 0:
            return math.inf
        if criterion is Criterion.A:
            return float(np.sum(1 / lam))
        if criterion is Criterion.D:
            return float(-np.sum(np.log(lam)))
        if criterion is Criterion.E:
            return float(-lam[0])
        return float(lam[-1] / lam[0])
    except np.linalg.LinAlgError:
        return math.inf


def damping(gains: tuple[float, float, float], w0: float) -> tuple[float, float]:
    """Damping ratios of the roll-yaw (yaw 0) and pitch-yaw (yaw 90 deg) loops of eq. (12)."""
    k1, k2, k3 = gains
    wn = math.sqrt(w0 * (w0 + k2))
    return k1 / (2 * wn), k3 / (2 * wn)


def stability_margin(gains: tuple[float, float, float], w0: float, n_psi: int = 37) -> dict[str, float]:
    """Largest real part and smallest damping of the closed loop's eigenvalues over all yaw angles."""
    worst_re, worst_zeta = -math.inf, math.inf
    for psi in np.linspace(0, math.pi, n_psi):
        ev = np.linalg.eigvals(linearise(psi, *gains, w0).A)
        worst_re = max(worst_re, float(ev.real.max()))
        osc = ev[np.abs(ev.imag) > 1e-12]
        if osc.size:
            worst_zeta = min(worst_zeta, float(np.min(-osc.real / np.abs(osc))))
    return {"max_real_part_1_s": worst_re, "min_damping": worst_zeta if math.isfinite(worst_zeta) else 1.0}
