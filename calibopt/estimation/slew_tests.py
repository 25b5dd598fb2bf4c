"""Tests of the slew model (``estimation.slews: auto``): slew-window chi2, likelihood ratio, Hausman."""

from __future__ import annotations

import math

import numpy as np

from calibopt.estimation.gauss_newton import Fit
from calibopt.estimation.problem import natural_scale
from calibopt.model.names import COMBO_KEYS
from calibopt.telemetry import Telemetry
from calibopt.units import ARCSEC

#: Significance level of the test of the slew model (``estimation.slews: auto``).
SLEW_TEST_ALPHA = 1e-3
#: ... and the smallest shift between the two estimates that matters (angle-equivalent: drifts
#: divided by w0): 0.01 arcsec, absolute (a floor relative to the estimates fell with them: in a second pass,
#: whose corrections are small, it let the test fire on round-off).
SLEW_TEST_FLOOR_RAD = 0.01 * ARCSEC
#: Residual RMS [rad] below which the telemetry is noise-free to the model's own accuracy: 1e-5 rad (2 arcsec).
#: The model's floor on noise-free telemetry is its second-order terms (the gyro-axis misalignment, unobservable to
#: first order, times the EHS biases and the attitude; measured: 2e-8 to 4e-8 rad for misalignments of 20-35 arcsec
#: with biases of 0.1 deg, 4.7e-6 rad for the paper's 3-7 arcmin with 1-1.5 deg) and the RK4 step; the finest EHS
#: is noisier (0.002 deg is 3.5e-5 rad). Below it every test of the model is "significant" on those terms, which no
#: noise hides: the tests are not made (estimation.gyro_misalignment_<unit> models the terms instead).
NOISE_FREE_RMS_RAD = 1e-5


def residual_rms_rad(fit_: Fit) -> float:
    """RMS of the fit's residuals in rad (the whitening unit times the residual scale, without the noise model's
    verdict: with the noise known the scale is measured too)."""
    f = fit_.fit
    s2 = f.rss / max(f.n_rows - f.theta.size, 1)
    return float(fit_.prob.noise.ehs_white_rad * np.sqrt(s2))


def noise_free(fit_: Fit) -> bool:
    """Whether the residuals are at the model's numerical floor (:data:`NOISE_FREE_RMS_RAD`)."""
    return residual_rms_rad(fit_) < NOISE_FREE_RMS_RAD


#: The Hausman test needs a reset fit precise enough for the linearised loop: its largest angle-equivalent 1-sigma
#: [rad] at most this (0.5 deg; realistic maneuvers give arcseconds to arcminutes).
HAUSMAN_MAX_SIGMA_RAD = math.radians(0.5)


def hausman(efficient: Fit, robust: Fit) -> dict[str, float]:
    """Hausman test of the slew model: ``d = theta_reset - theta_model``, ``H = d^T (C_r - C_m)^+ d``.

    Under the hypothesis that the slews are modelled right both estimates are consistent and the
    model's is efficient, so ``Cov(d) = C_r - C_m`` and ``H ~ chi2(rank)``. Both covariances use
    the residual variance of the reset fit (consistent either way).
    """
    from scipy.stats import chi2

    s2 = robust.scale2
    d = robust.theta - efficient.theta
    nat = natural_scale(COMBO_KEYS, efficient.prob.spec.loop.w0_rad_s)
    sig = float(np.max(np.sqrt(np.abs(np.diag(robust.cov_unscaled)) * s2) / nat))
    if sig > HAUSMAN_MAX_SIGMA_RAD:
        # the stops alone barely determine the combinations (a short record, a stop of a few samples): the reset
        # fit is far outside the loop's linear range, its covariance no measure of its error, and the statistic
        # meaningless (it rejected right slew models at p = 1e-14 on a re-plan's prefix of two stops)
        return {"statistic": None, "dof": 0, "p_value": 1.0,
                "note": f"not computed: the stops alone determine the combinations to {math.degrees(sig):.2g} deg "
                        "(angle-equivalent, 1 sigma), beyond the linear range the test rests on"}
    dc = (robust.cov_unscaled - efficient.cov_unscaled) * s2 / np.outer(nat, nat)
    w, v = np.linalg.eigh(0.5 * (dc + dc.T))
    keep = w > 1e-6 * max(float(w.max()), 1e-300)
    dn = v.T @ (d / nat)
    stat = float(np.sum(dn[keep] ** 2 / w[keep]))
    dof = int(keep.sum())
    return {"statistic": stat, "dof": dof, "p_value": float(chi2.sf(stat, dof)) if dof else 1.0}


def estimate_shift(efficient: Fit, robust: Fit) -> dict[str, float]:
    """How far apart the two estimates are, against the floor below which a difference does not
    count (:data:`SLEW_TEST_FLOOR_RAD`; angle-equivalent units)."""
    d = robust.theta - efficient.theta
    nat = natural_scale(COMBO_KEYS, efficient.prob.spec.loop.w0_rad_s)
    return {"max_shift_over_sigma": float(np.max(np.abs(d) / np.sqrt(np.diag(robust.cov)))),
            "max_shift_angle_equivalent_rad": float(np.max(np.abs(d) / nat)),
            "floor_angle_equivalent_rad": float(SLEW_TEST_FLOOR_RAD)}


def likelihood_ratio(carried: Fit, robust: Fit) -> dict[str, float]:
    """Likelihood-ratio test on the stop samples: state carried through the slews vs free at each stop.

    Both fits use the same samples (the stops); the free fit has ``q = n_t x (stops - 1)`` more
    unknowns. With the noise known, ``chi2_carried - chi2_free ~ chi2(q)`` under the hypothesis
    that the slews are modelled right; with the noise level estimated from the residuals the
    F statistic ``(d chi2 / q) / (chi2_free / (n - p))`` is used. It does not need the free
    fit to be precise, as the Hausman test does; neither is more powerful in every case measured.
    """
    from scipy.stats import chi2, f

    q = robust.fit.theta.size - carried.fit.theta.size
    d = carried.fit.rss - robust.fit.rss
    if robust.prob.weights_known:
        return {"statistic": float(d), "dof": int(q), "p_value": float(chi2.sf(d, q)) if q > 0 else 1.0}
    dof2 = max(robust.fit.n_rows - robust.fit.theta.size, 1)
    fstat = (d / max(q, 1)) / max(robust.fit.rss / dof2, 1e-300)
    return {"statistic": float(fstat), "dof": int(q), "dof_residual": int(dof2),
            "p_value": float(f.sf(fstat, q, dof2)) if q > 0 else 1.0}


#: Seconds after the end of a slew that belong to its window in :func:`slew_window_test`.
SLEW_WINDOW_AFTER_S = 200.0


def slew_window_test(fit_: Fit, tel: Telemetry) -> dict[str, float]:
    """Goodness of fit of the slew model where it acts: the slews and the first
    :data:`SLEW_WINDOW_AFTER_S` of every later stop.

    The whitened innovations of the modelled fit are N(0, 1) if the model is right; their chi2
    over the slew windows is tested against ``chi2(2 n)`` with the noise known, or (noise level
    estimated) their mean square against that of the remaining samples by an F test.
    """
    from scipy.stats import chi2, f

    g = fit_.prob.grid
    t = g.t_s[np.flatnonzero(g.rec)]
    segs = tel.stop_segments()
    in_window = np.ones(t.size, dtype=bool)
    for i, (first, last) in enumerate(segs):
        start = tel.t_s[first] + (SLEW_WINDOW_AFTER_S if i > 0 else 0.0)
        in_window &= ~((t >= start) & (t <= tel.t_s[last - 1]))
    in_window &= t >= tel.t_s[segs[0][0]]  # before the first stop: the initial transient, not a slew
    res = fit_.fit.residuals
    meas = g.measured  # the readings each row measured (a partial row's missing one has a zero row)
    n_w = int(in_window.sum())
    if n_w == 0 or n_w == t.size:
        return {"statistic": 0.0, "n_samples": n_w, "p_value": 1.0}
    c_w = float(np.sum(res[in_window] ** 2))
    d_w, d_r = int(meas[in_window].sum()), int(meas[~in_window].sum())
    if fit_.prob.weights_known:
        return {"statistic": c_w, "dof": d_w, "n_samples": n_w, "p_value": float(chi2.sf(c_w, d_w))}
    c_r = float(np.sum(res[~in_window] ** 2))
    fstat = (c_w / d_w) / max(c_r / d_r, 1e-300)
    return {"statistic": fstat, "dof": d_w, "dof_residual": d_r, "n_samples": n_w,
            "p_value": float(f.sf(fstat, d_w, d_r))}

