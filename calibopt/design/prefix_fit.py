"""The fit of a flight so far (a re-plan's prefix, an adaptive flight's final fit): lsq with the noise checked.

Where the whitened residuals of lsq contradict the declared noise (their chi2 outside its two-sided
:data:`NOISE_ALPHA` range; the whitened innovations of a right model are unit-variance and white) every noise sigma
is re-scaled by ``k = sqrt(chi2 per sample)`` (the one scaling of the noise model,
:meth:`calibopt.sim.noise.NoiseModel.scaled`) and the telemetry fitted again."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from calibopt.design.maneuvers import design_spec
from calibopt.errors import IdentifiabilityError, ResultError
from calibopt.estimation import identifiability as ident
from calibopt.estimation.lsq import estimate_lsq
from calibopt.estimation.problem import natural_scale
from calibopt.model.names import COMBO_KEYS
from calibopt.sections import Study
from calibopt.telemetry import Telemetry

#: The residuals contradict the declared noise when their chi2 lies outside the two-sided range of this probability.
NOISE_ALPHA = 1e-3
#: Noise multipliers beyond this range (either way) are not a noise level but a model the data reject: an error.
NOISE_SCALE_RANGE = (0.2, 5.0)


@dataclass(frozen=True)
class PrefixFit:
    """The prefix's lsq fit with the noise as the data have it."""

    estimate: dict[str, Any] | None  #: the lsq result (None: the prefix cannot determine all five combinations)
    information: np.ndarray  #: of the five combinations [physical units]
    noise_scale: float  #: every declared noise sigma times this
    noise: dict[str, Any]  #: the record of the noise check
    study: Study  #: the study with the noise as re-estimated


def chi2_p_value(chi2_per_sample: float, n: int) -> float:
    """Two-sided p-value of ``n`` whitened residuals with this mean square, for a right noise model."""
    from scipy.stats import chi2

    x = chi2_per_sample * n
    return float(min(1.0, 2 * min(chi2.sf(x, n), chi2.cdf(x, n))))


def fit_noise_checked(tel: Telemetry, study: Study, gains: tuple[float, float, float] | None = None
                      ) -> tuple[dict[str, Any], float, dict[str, Any], Study]:
    """lsq of ``tel`` with the estimator the design plans for (the flight's ``gains`` when given), the noise
    re-estimated where the whitened residuals contradict the declared one (module docstring): ``(result, k, record
    of the check, the study with every noise sigma x k)``. A ``k`` outside :data:`NOISE_SCALE_RANGE` is a
    :class:`~calibopt.errors.ResultError`; a noise-free fit keeps the declared noise."""

    def spec_of(st: Study):
        spec = design_spec(st)
        return spec if gains is None else spec.with_gains(gains)

    est = estimate_lsq(tel, spec_of(study), analysis=False)
    c = float((est.get("residuals") or {}).get("chi2_per_sample", math.nan))
    n = max(int(2 * est["n_samples_used"]), 1)
    rec: dict[str, Any] = {"declared_chi2_per_sample": c, "n_residuals": n, "alpha": NOISE_ALPHA}
    k = 1.0
    quiet = any("noise-free" in w for w in est.get("warnings", []))
    if math.isfinite(c) and not quiet:
        p = chi2_p_value(c, n)
        rec["p_value"] = p
        if p < NOISE_ALPHA:
            k = math.sqrt(c)
            if not NOISE_SCALE_RANGE[0] <= k <= NOISE_SCALE_RANGE[1]:
                raise ResultError(f"the residuals are {k:.3g} times the declared noise: that is a model the data "
                                  "reject, not a noise level (check the study's noise, loop and gains against the "
                                  "spacecraft that flew)")
            study = study.with_noise_scaled(k)
            est = estimate_lsq(tel, spec_of(study), analysis=False)
            rec["refit_chi2_per_sample"] = float(est["residuals"]["chi2_per_sample"])
    rec.update({"re_estimated": k != 1.0, "scale": k})
    return est, k, rec, study


def fit_prefix(tel: Telemetry, study: Study) -> PrefixFit:
    """lsq on the prefix, the noise checked (:func:`fit_noise_checked`); a prefix too short for the five combinations
    gives the filter's information of its samples and no estimate."""
    try:
        est, k, rec, study = fit_noise_checked(tel, study)
    except IdentifiabilityError as exc:
        spec = design_spec(study)
        nat = natural_scale(COMBO_KEYS, spec.loop.w0_rad_s)
        info = ident.fisher_information(tel, spec, COMBO_KEYS) / np.outer(nat, nat)
        return PrefixFit(None, info, 1.0, {"re_estimated": False, "scale": 1.0,
                                           "note": f"the prefix cannot determine all five combinations ({exc}); its "
                                                   "information enters as it is, the noise as declared"}, study)
    if not est.success:
        raise ResultError(f"the fit of the prefix failed: {est['message']}; nothing to re-plan from")
    keys = est["covariance"]["keys"]
    idx = [keys.index(kk) for kk in COMBO_KEYS]
    cov = np.asarray(est["covariance"]["matrix"])[np.ix_(idx, idx)]
    fitted = (est.get("nuisance") or {}).get("stabilisation")
    if fitted is not None:
        # estimation.fit_stabilisation: the rest is planned for the attitude loop as fitted (the estimate as the
        # point the plan is made at; the estimator keeps the declared loop as its prior)
        study = replace(study, loop=replace(study.loop, stab_time_constant_s=float(fitted["time_constant_s"]),
                                            stab_attitude_gain_1_s=float(fitted["attitude_gain_1_s"])))
    return PrefixFit(est, np.linalg.inv(cov), k, rec, study)
