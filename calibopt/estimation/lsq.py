"""Least-squares estimation of the five calibration combinations from every telemetry sample.

Unknowns: the five combinations that eq. (14) estimates (``ehs_roll = phi_gamma - dx``,
``ehs_pitch = phi_theta - dz``, ``Dx, Dy, Dz``; eqs. 10, 11, 15) plus nuisance: the
initial loop state and, when the spec has one, the coefficients of the EHS error
periodic in the argument of latitude. The model is the simulator's nonlinear closed
loop along the telemetry's own yaw program (any stops, any dwell, slews and
transients included), driven by the recorded correction signals
(:mod:`calibopt.estimation.sample_map`), weighted by the noise statistics through the
Kalman-filter innovations (:mod:`calibopt.estimation.kalman`).

Each Gauss-Newton iteration linearises about the current estimate and solves one
small least-squares problem with cvxpy + Clarabel: the whitened rows are first
reduced by a QR factorisation to an n x n triangle (n = number of unknowns), the
unknowns are scaled to order 1, optional bounds from instrument specs are imposed;
with ``loss: huber`` the full set of whitened innovations enters a Huber loss
instead. The reported covariance is the inverse Fisher information at the solution.

Representative of the unobservable directions: in the nonlinear model the five
combinations are carried by the EHS biases and the drifts, with EHS mounting and
gyro-axis misalignment zero (eq. 15: the misalignment itself cannot be estimated).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from calibopt.blas import one_blas_thread
from calibopt.choices import Loss, SlewHandling
from calibopt.errors import CalibOptError, IdentifiabilityError
from calibopt.estimation import identifiability as ident
from calibopt.estimation.gauss_newton import Fit, gauss_newton, gauss_newton_steps, run_steps
from calibopt.estimation.lockstep import run_lockstep
from calibopt.estimation.nullspace import unobservable
from calibopt.estimation.problem import (
    UNIT_SIGMA_RAD,
    Problem,
    check_stops,
    leading_nuisance,
    make_problem,
    nuisance_keys,
    reset_problem,
)
from calibopt.estimation.slew_tests import (
    NOISE_FREE_RMS_RAD,
    SLEW_TEST_ALPHA,
    estimate_shift,
    hausman,
    likelihood_ratio,
    noise_free,
    residual_rms_rad,
    slew_window_test,
)
from calibopt.model.frames import attitude_of
from calibopt.model.gyrocompass import LOOP_PARAM_NAMES
from calibopt.model.names import COMBO_KEYS, MISALIGNMENT_KEYS, SCALE_FACTOR_KEYS
from calibopt.results import STATUS_FAILED, STATUS_OK, LsqResult
from calibopt.sections import EstimationSpec, Study, as_spec
from calibopt.telemetry import Telemetry


@one_blas_thread()
def estimate_lsq(tel: Telemetry, spec: EstimationSpec | Study, analysis: bool = True) -> LsqResult:
    """Least squares on every sample, with the identifiability checks first (the one lsq entry point).

    Fails (:class:`calibopt.errors.IdentifiabilityError`) before solving when the stops cannot
    determine all five combinations; with ``analysis`` appends the full-set identifiability
    analysis (``identifiability``). Check :attr:`LsqResult.success` before using the corrections.
    """
    return run_steps(estimate_lsq_steps(tel, as_spec(spec), analysis))


@one_blas_thread()
def estimate_lsq_many(tels: Sequence[Telemetry], spec: EstimationSpec | Study, analysis: bool = False
                      ) -> list[LsqResult | Exception]:
    """:func:`estimate_lsq` of each telemetry, the fits in lockstep (:mod:`calibopt.estimation.lockstep`): those on
    one grid (a Monte Carlo's draws of one program) have their reference trajectories and their Kalman filter
    passes made together, one per SIMD lane. The same results as one by one (to the rounding of the trajectories);
    a fit that raised gives its exception in its place."""
    spec = as_spec(spec)
    return run_lockstep([estimate_lsq_steps(tel, spec, analysis) for tel in tels])


def estimate_lsq_steps(tel: Telemetry, spec: EstimationSpec, analysis: bool = True):
    """:func:`estimate_lsq` as a generator of the trajectories its first fit asks for
    (:func:`~calibopt.estimation.gauss_newton.gauss_newton_steps`); returns the result."""
    check_stops(tel)
    ident.require_stop_identifiable(tel, spec)
    out = yield from fit_lsq_steps(tel, spec)
    if analysis:
        out["identifiability"] = ident.analyse(tel, spec)
    return out


def fit_lsq(tel: Telemetry, spec: EstimationSpec) -> LsqResult:
    """Gauss-Newton on the nonlinear loop, each step a cvxpy + Clarabel least-squares problem (no pre-checks).
    :func:`fit_lsq_steps` run alone."""
    return run_steps(fit_lsq_steps(tel, spec))


def fit_lsq_steps(tel: Telemetry, spec: EstimationSpec):
    """:func:`fit_lsq` as a generator: the first fit's trajectory requests are yielded (the fits that test the
    slews, ``estimation.slews: auto``, run on their own).

    ``estimation.slews`` chooses how the slews enter (:class:`calibopt.config.EstimationOptions`);
    with ``auto`` the stops are also fitted alone, and the stop-only fit is taken when the smallest
    p of :func:`slew_window_test`, :func:`likelihood_ratio` and :func:`hausman` is below
    :data:`SLEW_TEST_ALPHA` and the estimates differ by more than the floor (:func:`estimate_shift`).
    """
    t_start = time.perf_counter()
    opts = spec.options
    nuis_keys = nuisance_keys(spec)
    mode = opts.slews
    n_stops = len(tel.stop_segments())
    if n_stops < 2:
        mode = SlewHandling.MODEL  # one stop: no slew between stops to doubt
    bounded = (any(v is not None for v in opts.bounds.values())
               or any(k not in MISALIGNMENT_KEYS for k in nuis_keys))
    slews: dict[str, Any] = {"mode": opts.slews}
    rejected = None
    if mode is SlewHandling.RESET:
        chosen = yield from gauss_newton_steps(reset_problem(tel, spec, nuis_keys + COMBO_KEYS), spec)
        slews["used"] = SlewHandling.RESET.value
    else:
        chosen = yield from gauss_newton_steps(make_problem(tel, spec, nuis_keys + COMBO_KEYS), spec)
        slews["used"] = SlewHandling.MODEL.value
        quiet = mode is SlewHandling.AUTO and chosen.converged and noise_free(chosen)
        if quiet:
            slews["test"] = None
            slews["note"] = (f"the telemetry is noise-free to the model's accuracy (residual RMS "
                             f"{residual_rms_rad(chosen):.2g} rad, below {NOISE_FREE_RMS_RAD:g} rad): the model of the "
                             "slews is kept untested (any test is 'significant' on the model's second-order terms)")
        elif mode is SlewHandling.AUTO and not bounded and chosen.converged:
            # do the slews show gyro scale factors the config does not declare? then keep the slews with them
            sf_spec, sf_fit, sf_test = _scale_factor_probe(tel, spec, chosen)
            slews["scale_factor_test"] = sf_test
            if sf_fit is not None:
                spec, chosen, nuis_keys = sf_spec, sf_fit, SCALE_FACTOR_KEYS
            if sf_fit is not None and noise_free(chosen):
                quiet = True  # noise-free once the scale factors are carried: nothing left for a test to see
                slews["test"] = None
                slews["note"] = (f"with the gyro scale factors carried the telemetry is noise-free to the model's "
                                 f"accuracy (residual RMS {residual_rms_rad(chosen):.2g} rad, below "
                                 f"{NOISE_FREE_RMS_RAD:g} rad): the model of the slews is kept untested")
        if quiet:
            pass
        elif mode is SlewHandling.AUTO and bounded:
            slews["test"] = None
            slews["note"] = ("with bounds or priors on nuisance parameters (scale factors, the attitude loop) the "
                             "estimates are not unbiased: the slew model is not tested")
        elif mode is SlewHandling.AUTO:
            try:
                stops_only = reset_problem(tel, spec, nuis_keys + COMBO_KEYS)
                carried_problem = replace(stops_only, reset_nodes=())  # the same samples, state carried
                robust = gauss_newton(stops_only, spec, warm=chosen)
            except (IdentifiabilityError, np.linalg.LinAlgError, CalibOptError) as exc:
                slews["test"] = None
                slews["note"] = f"the stops alone give no estimate ({exc}): the slew model is not tested"
            else:
                try:
                    carried = gauss_newton(carried_problem, spec, warm=chosen)
                    lr = (likelihood_ratio(carried, robust) if carried.converged and robust.converged else
                          {"p_value": 1.0, "note": "not computed: a fit did not converge"})
                except (IdentifiabilityError, np.linalg.LinAlgError, CalibOptError) as exc:
                    lr = {"p_value": 1.0, "note": f"not computed: {exc}"}
                test = hausman(chosen, robust)
                shift = estimate_shift(chosen, robust)
                win = slew_window_test(chosen, tel)
                p_value = min((v if math.isfinite(v) else 1.0)
                              for v in (test["p_value"], lr["p_value"], win["p_value"]))
                slews["test"] = {"name": "slews modelled vs loop state free at every stop: chi2 of the "
                                         "innovations in the slew windows, likelihood ratio on the stop samples, "
                                         "Hausman on the estimates (the smallest p decides)",
                                 "alpha": SLEW_TEST_ALPHA, "p_value": p_value, "likelihood_ratio": lr,
                                 "slew_windows": win, "hausman": test, **shift}
                apart = shift["max_shift_angle_equivalent_rad"] > shift["floor_angle_equivalent_rad"]
                if p_value < SLEW_TEST_ALPHA and apart and robust.converged:
                    chosen = robust
                    slews["used"] = SlewHandling.RESET.value
                    slews["note"] = ("the telemetry contradicts the model of the slews (p = "
                                     f"{p_value:.2g}); the estimate uses the stops only, with the loop "
                                     "state free at the start of every stop")
                elif p_value < SLEW_TEST_ALPHA and apart:
                    rejected = (f"the telemetry contradicts the model of the slews (p = {p_value:.2g}) and the fit "
                                "of the stops alone did not converge: no consistent estimate (check the "
                                "stabilisation mode and the gyro scale factors, or use estimation.slews: reset)")
    out = _report(chosen, tel)
    if mode is SlewHandling.AUTO and slews.get("used") == SlewHandling.RESET.value:
        # a fallback is never silent: one line wherever warnings go (stderr, the reports, the summary)
        out["warnings"].insert(0, f"the slew model was rejected (p = {slews['test']['p_value']:.2g} < "
                               f"{SLEW_TEST_ALPHA:g}): the estimate uses the stops only, with larger sigmas; check "
                               "the config against the spacecraft that flew (the gains of every stop, the "
                               "stabilisation mode, the gyro scale factors, the orbit) and the slews' timing "
                               "(--maneuver maneuver.csv)")
    sft = slews.get("scale_factor_test") or {}
    if sft.get("used"):
        ppm = ", ".join(f"{a} {v:+.0f}" for a, v in sft["scale_factors_ppm"].items())
        out["warnings"].append(f"the slews show gyro scale factors the config does not declare ({ppm} ppm, p = "
                               f"{sft['p_value']:.2g}): the estimate carries them as nuisance (declare "
                               "estimation.gyro_scale_factor_ppm with the gyros' spec)")
    elif sft.get("shift_per_100ppm_over_sigma") and sft["p_value"] >= SLEW_TEST_ALPHA:
        k, v = max(sft["shift_per_100ppm_over_sigma"].items(), key=lambda kv: kv[1])
        if v > SCALE_FACTOR_WARN_SIGMA:
            out["warnings"].append(f"the estimate leans on the gyro scale factors being zero: 100 ppm per axis, which "
                                   f"the telemetry cannot tell from none, would move {k} by {v:.1f} sigma (declare "
                                   "estimation.gyro_scale_factor_ppm with the gyros' spec)")
    if (not rejected and slews.get("used") == SlewHandling.RESET.value and mode is SlewHandling.AUTO
            and chosen.prob.weights_known
            and out["residuals"]["chi2_per_sample"] <= CHI2_REJECT):  # (beyond it, the plainer message below)
        rejected = _fallback_inconsistent(out["residuals"], slews["test"]["p_value"])
    if rejected:
        out["status"], out["message"] = STATUS_FAILED, rejected
    elif (out["status"] == STATUS_OK and chosen.prob.weights_known
          and out["residuals"]["chi2_per_sample"] > CHI2_REJECT):
        out["status"] = STATUS_FAILED
        out["message"] = (f"the data reject the model: the residuals are {out['residuals']['chi2_per_sample']:.3g} "
                          "times the variance the noise model predicts (check the noise section, the stabilisation "
                          "mode and the gains of the config against the spacecraft that flew)")
    if out["status"] != STATUS_OK:
        out.pop("sigma", None)  # a failed fit has no uncertainty to report
        out.pop("covariance", None)
    out["slews"] = slews
    out["run_time_s"] = time.perf_counter() - t_start
    return out


def _loop_report(loop, d: np.ndarray, cov: np.ndarray) -> dict[str, Any]:
    """The fitted finite loop (``estimation.fit_stabilisation``): gain K, time constant tau, and as engineers
    specify it, natural frequency ``wn = sqrt(K / tau)`` and damping ``zeta = 1 / (2 tau wn)`` (docs/physics.md)."""
    k = loop.stab_attitude_gain_1_s + float(d[0])
    inv_tau = 1.0 / loop.stab_time_constant_s + float(d[1])
    wn = math.sqrt(max(k * inv_tau, 0.0))
    zeta = inv_tau / (2.0 * wn) if wn > 0 else float("nan")
    # first-order propagation: dwn/wn = (dK/K + d(1/tau)/(1/tau)) / 2, dzeta/zeta = (d(1/tau)/(1/tau) - dK/K) / 2
    rel = cov / np.outer([k, inv_tau], [k, inv_tau])
    g_wn, g_zeta = np.array([0.5, 0.5]), np.array([-0.5, 0.5])
    sig = np.sqrt(np.diag(cov))
    return {"attitude_gain_1_s": k, "attitude_gain_sigma_1_s": float(sig[0]),
            "time_constant_s": 1.0 / inv_tau, "time_constant_sigma_s": float(sig[1]) / inv_tau**2,
            "natural_frequency_rad_s": wn, "natural_frequency_sigma_rad_s": float(math.sqrt(g_wn @ rel @ g_wn)) * wn,
            "damping": zeta, "damping_sigma": float(math.sqrt(g_zeta @ rel @ g_zeta)) * zeta,
            "prior": {"attitude_gain_1_s": loop.stab_attitude_gain_1_s, "time_constant_s": loop.stab_time_constant_s}}


def _report(fit_: Fit, tel: Telemetry) -> LsqResult:
    prob, keys, fit = fit_.prob, fit_.keys, fit_.fit
    spec = prob.spec
    nuis = leading_nuisance(prob.keys)
    sf_keys = [k for k in nuis if k in SCALE_FACTOR_KEYS]
    n_sf = len(sf_keys)
    mis_keys = [k for k in nuis if k in MISALIGNMENT_KEYS]
    loop_keys = [k for k in nuis if k in LOOP_PARAM_NAMES]
    rel_sv, _ = unobservable(fit.r22_nat, keys)
    scale2 = fit_.scale2
    nuis_cov = fit.cov[fit_.n_front:fit_.n_nuis, fit_.n_front:fit_.n_nuis] * scale2
    nuis_sigma = np.sqrt(np.diag(nuis_cov))
    cov = fit_.cov
    sigma = np.sqrt(np.diag(cov))
    info_nat = fit.r22_nat.T @ fit.r22_nat
    d = np.sqrt(np.diag(info_nat))
    cond = float(np.linalg.cond(info_nat / np.outer(d, d)))
    res = fit.residuals / math.sqrt(scale2)
    meas = prob.grid.measured
    diag = residual_diagnostics(res, meas)
    t_rec = prob.grid.t_s[np.asarray(prob.grid.rec, dtype=bool)]
    att = attitude_of(fit_.starts[0], float(prob.grid.psi_rad[0]))
    per = fit.theta[fit_.n_front - len(prob.periodic_keys):fit_.n_front]
    n_it = len(fit_.history)
    return LsqResult({
        "method": "lsq",
        "status": STATUS_OK if fit_.converged else STATUS_FAILED,
        "message": (f"Gauss-Newton converged in {n_it} iteration(s)" if fit_.converged else
                    f"Gauss-Newton did not converge in {n_it} iteration(s): the estimate is not trustworthy"),
        "corrections": dict(zip(keys, map(float, fit_.theta))),
        "sigma": dict(zip(keys, map(float, sigma))),
        "covariance": {"keys": list(keys), "matrix": cov.tolist()},
        "identifiable": True,
        "condition_number": cond,
        "condition_number_definition": "2-norm condition number of the five combinations' Fisher information "
                                       "(initial state and other nuisance marginalised), scaled to unit diagonal",
        "singular_values_relative": rel_sv.tolist(),
        "n_samples": int(tel.t_s.size + tel.n_partial),
        "n_samples_used": int(prob.grid.n_recorded),
        "n_dropped_nan": tel.n_dropped_nan,
        "n_recovered_from_lam": tel.n_recovered,
        "n_partial_rows": int(prob.grid.n_partial),
        "n_missing_samples": int(prob.grid.rec.size - prob.grid.n_recorded),
        "sample_period_s": prob.grid.sample_period_s,
        "rk4_step_s": prob.grid.h_s,
        "noise": _noise_report(prob, scale2),
        "loss": spec.options.loss,
        "n_outliers": len(fit_.outliers),
        "outlier_times_s": sorted(fit_.outliers),
        "bounds": {k: (None if math.isinf(b) else float(b)) for k, b in zip(keys, fit_.bound)},
        "converged": fit_.converged,
        "iterations": fit_.history,
        "residuals": diag,
        # the whitened innovations over time, for the estimate's report (a private key: not in the JSON)
        "_residuals": ({"t_s": t_rec, "eps": np.where(meas[:, 0], res[:, 0], np.nan),
                        "mu": np.where(meas[:, 1], res[:, 1], np.nan)}
                       if res.ndim == 2 and res.shape[0] == t_rec.size else None),
        "warnings": [*(f"the program's yaw between samples: {n}; it is taken as linear between the samples around it "
                       "(give the command table with --maneuver)" for n in prob.grid.program_notes),
                     *([NOISE_FREE_NOTE.format(rms=residual_rms_rad(fit_))] if noise_free(fit_) else
                       residual_warnings(diag, prob, res))],
        "nuisance": {
            "initial_attitude_rad": att,
            **({"periodic_ehs_error_rad": dict(zip(prob.periodic_keys, map(float, per)))}
               if prob.periodic_keys else {}),
            **({"gyro_scale_factor": {k: float(fit_.theta_all[nuis.index(k)]) for k in sf_keys},
                "gyro_scale_factor_sigma": {k: float(nuis_sigma[nuis.index(k)]) for k in sf_keys}} if n_sf else {}),
            **({"gyro_misalignment_rad": {k.split("_")[2]: float(fit_.theta_all[nuis.index(k)]) for k in mis_keys},
                "gyro_misalignment_sigma_rad": {k.split("_")[2]: float(nuis_sigma[nuis.index(k)]) for k in mis_keys}}
               if mis_keys else {}),
            **({"stabilisation": _loop_report(spec.loop, fit_.theta_all[[nuis.index(k) for k in loop_keys]],
                                              nuis_cov[np.ix_(*[[nuis.index(k) for k in loop_keys]] * 2)])}
               if loop_keys else {}),
        },
        "w0_rad_s": spec.loop.w0_rad_s,
        "orbit": spec.loop.orbit_record((float(prob.grid.t_s[0]), float(prob.grid.t_s[-1]))),
        "gains_1_s": spec.loop.gains.as_dict(),
    })



#: With the noise model known, a fit whose residuals exceed this many times the predicted variance is rejected.
CHI2_REJECT = 4.0
#: ``slews: auto`` falls back to the stops-only fit only when that fit is consistent with the noise model: its
#: whitened innovations no more than this chi2 per sample and lag-1 autocorrelation (a right model gives about
#: 1.0 and |0.03| on an hour of 1 Hz telemetry; a wrong orbit, loop or noise model leaves both far above).
FALLBACK_CHI2_MAX = 1.5
FALLBACK_LAG1_MAX = 0.2


#: The scale-factor probe of ``slews: auto``: the 1-sigma prior of the alternative fit (nearly free: 2000 ppm), and
#: the largest scale factor it takes for one (larger ones are another model error in disguise)
SCALE_FACTOR_PROBE_PRIOR = 2e-3
#: Smallest scale factor [ppm] on some axis for the probe's detection to count (a smaller one prints as 0 ppm).
SCALE_FACTOR_MIN_PPM = 0.5
#: Warn when 100 ppm of undeclared scale factors would move an estimate by more than this many sigma.
SCALE_FACTOR_WARN_SIGMA = 1.0


def _scale_factor_probe(tel: Telemetry, spec: EstimationSpec, plain: Fit) -> tuple[EstimationSpec, Fit | None, dict]:
    """Test the slew model without scale factors against the same model with the three gyro scale factors as
    nearly free nuisance (:data:`SCALE_FACTOR_PROBE_PRIOR`): likelihood ratio on all samples (chi2, 3 dof) and
    Hausman on the estimates, the smaller p decides, and the estimates must differ beyond the floor.

    Scale factors act on the slews at full size (200 ppm of a 90 deg slew is 65 arcsec of yaw), which a
    drift cannot absorb everywhere: without them the slew fit is biased (measured, 200 ppm on an independent
    simulator: Dy 5 sigma off with RMS z 5.1), often without the slew test rejecting it. Returns the spec and
    fit to keep (the fit is None when the plain model stands) and the test's record.
    """
    sf_spec = replace(spec, options=replace(spec.options, scale_factor_prior=SCALE_FACTOR_PROBE_PRIOR))
    # one Gauss-Newton step from the plain solution (the problem is nearly linear there): the test's statistics
    # cost one linearisation; the full fit is run only when the scale factors are taken
    one_step = replace(sf_spec, options=replace(sf_spec.options, max_iterations=1))
    try:
        sf_problem = make_problem(tel, sf_spec, SCALE_FACTOR_KEYS + COMBO_KEYS)
        alt = gauss_newton(sf_problem, one_step, warm=plain)
    except (IdentifiabilityError, np.linalg.LinAlgError, CalibOptError) as exc:
        return spec, None, {"note": f"not computed: {exc}"}
    from scipy.stats import chi2

    lr_stat = float(plain.fit.rss - alt.fit.rss)
    if not plain.prob.weights_known:
        lr_stat /= max(alt.scale2, 1e-300)
    lr = {"statistic": lr_stat, "dof": 3, "p_value": float(chi2.sf(max(lr_stat, 0.0), 3))}
    hs = hausman(plain, alt)
    shift = estimate_shift(plain, alt)
    p_value = min(v if math.isfinite(v) else 1.0 for v in (lr["p_value"], hs["p_value"]))
    sf = alt.theta_all[:3]
    sf_sig = np.sqrt(np.diag(alt.fit.cov)[alt.n_front:alt.n_nuis] * alt.scale2)
    # how far scale factors the config leaves out would move the plain estimate: the regression of the estimates
    # on the scale factors in the joint posterior, d theta / d S = C_tS C_SS^-1, for 100 ppm on every axis (RSS)
    c = alt.fit.cov * alt.scale2
    i_s, i_t = slice(alt.n_front, alt.n_nuis), slice(alt.n_nuis, None)
    with np.errstate(all="ignore"):
        sens = c[i_t, i_s] @ np.linalg.pinv(c[i_s, i_s])
    move = np.sqrt(((sens * 1e-4) ** 2).sum(axis=1)) / np.sqrt(np.diag(plain.cov))
    significant = (p_value < SLEW_TEST_ALPHA
                   and shift["max_shift_angle_equivalent_rad"] > shift["floor_angle_equivalent_rad"])
    # scale factors beyond what gyros have are another model error in disguise (an orbit, a loop): not taken
    plausible = bool(np.all(np.abs(sf) <= SCALE_FACTOR_PROBE_PRIOR))
    # a detection whose size rounds to nothing (under half a ppm on every axis, as the warning prints it) is none
    material = bool(np.max(np.abs(sf)) >= SCALE_FACTOR_MIN_PPM * 1e-6)
    used = significant and plausible and material
    test = {"name": "slew model without vs with gyro scale factors (nearly free, 2000 ppm prior): likelihood ratio "
                    "and Hausman (the smallest p decides)", "alpha": SLEW_TEST_ALPHA, "p_value": p_value,
            "likelihood_ratio": lr, "hausman": hs, **shift,
            "scale_factors_ppm": dict(zip("xyz", (sf * 1e6).tolist())),
            "scale_factors_sigma_ppm": dict(zip("xyz", (sf_sig * 1e6).tolist())), "used": bool(used),
            "shift_per_100ppm_over_sigma": dict(zip(COMBO_KEYS, move.tolist()))}
    if significant and plausible and not material:
        test["note"] = (f"the scale factors the slews show are below {SCALE_FACTOR_MIN_PPM:g} ppm on every axis: "
                        "no detection")
    if significant and not plausible:
        test["note"] = (f"the fit would need scale factors beyond {SCALE_FACTOR_PROBE_PRIOR * 1e6:.0f} ppm: not "
                        "gyro scale factors but another error of the model; not taken")
    if used:
        try:
            alt = gauss_newton(sf_problem, sf_spec, warm=alt)
        except (IdentifiabilityError, np.linalg.LinAlgError, CalibOptError) as exc:
            test.update(used=False, note=f"the fit with the scale factors failed: {exc}")
            return spec, None, test
        if not alt.converged:
            test.update(used=False, note="the fit with the scale factors did not converge")
            return spec, None, test
    return (sf_spec, alt, test) if used else (spec, None, test)


def _fallback_inconsistent(diag: dict[str, Any], p_slews: float) -> str | None:
    """Why the stops-only fallback is no consistent alternative either (None when it is)."""
    lag = max(diag["eps"]["lag1_autocorrelation"], diag["mu"]["lag1_autocorrelation"])
    chi2 = diag["chi2_per_sample"]
    if chi2 <= FALLBACK_CHI2_MAX and lag <= FALLBACK_LAG1_MAX:
        return None
    return (f"the telemetry contradicts the model of the slews (p = {p_slews:.2g}) and the stops alone do not fit "
            f"either (residuals {chi2:.3g} times the predicted variance, lag-1 autocorrelation {lag:.2f}; a right "
            f"model gives about 1 and 0): no consistent estimate (check the orbit: eccentricity and "
            "gyrocompass.onboard_orbital_rate_mode, the stabilisation mode, the gyro scale factors and the noise "
            "section against the spacecraft that flew)")
#: Said once, instead of the residual warnings, when the residuals are at the model's numerical floor.
NOISE_FREE_NOTE = ("the telemetry looks noise-free (residual RMS {rms:.2g} rad): the reported sigmas are the model's "
                   "numerical floor (its second-order terms and the RK4 step), not a noise level")
#: Residual diagnostics that contradict the noise model (warned, with the fix).
CHI2_WARN = 2.0  #: chi2 per sample with the noise known
LAG1_WARN = 0.5  #: lag-1 autocorrelation of the whitened innovations
OUTLIER_WARN_SIGMA = 8.0  #: a whitened innovation this large with the l2 loss (noise model known)
OUTLIER_WARN_SIGMA_ESTIMATED = 30.0  #: ... with the noise level estimated from the residuals themselves


def residual_warnings(diag: dict[str, Any], prob: Problem, res: np.ndarray) -> list[str]:
    """One line per way the residuals contradict the noise model, each with what to do."""
    out = []
    if prob.weights_known and diag["chi2_per_sample"] > CHI2_WARN:
        out.append(f"the residuals are {diag['chi2_per_sample']:.3g} times the variance the noise model predicts: "
                   "the reported sigmas are too small (declare the sensors' real noise in noise:, or the data has "
                   "unmodelled errors)")
    lag = max(diag["eps"]["lag1_autocorrelation"], diag["mu"]["lag1_autocorrelation"])
    if lag > LAG1_WARN:
        out.append(f"the residuals are correlated from sample to sample (lag-1 autocorrelation {lag:.3f}): the "
                   "reported sigmas are too small (declare the correlated noise, noise.ehs_markov_<unit> and "
                   "_time_s, or the telemetry has dynamics the model lacks)")
    if prob.spec.options.loss is not Loss.HUBER:
        big = np.max(np.abs(res), axis=1)
        limit = OUTLIER_WARN_SIGMA if prob.weights_known else OUTLIER_WARN_SIGMA_ESTIMATED
        if big.size and big.max() > limit:
            j = int(np.argmax(big))
            t = float(prob.grid.t_s[np.flatnonzero(prob.grid.rec)[j]])
            out.append(f"{int((big > limit).sum())} sample(s) lie more than {limit:g} sigma "
                       f"from the model (the worst, {big.max():.0f} sigma, at t_s = {t:g}): telemetry glitches move "
                       "the l2 estimate (use estimation.loss: huber)")
    return out


def residual_diagnostics(res: np.ndarray, measured: np.ndarray | None = None) -> dict[str, Any]:
    """Whitened innovations: should be zero-mean, unit-variance and white if the model is right (``measured``: the
    readings each row measured, :attr:`Grid.measured`; the rows of missing readings are left out)."""
    out = {}
    if measured is None or measured.shape != res.shape:
        measured = np.ones(res.shape, dtype=bool)
    for i, axis in enumerate(("eps", "mu")):
        r = res[measured[:, i], i]
        rc = r - r.mean()
        lag1 = float(rc[1:] @ rc[:-1] / (rc @ rc)) if rc.size > 1 and rc @ rc > 0 else 0.0
        out[axis] = {"mean": float(r.mean()), "std": float(r.std()), "lag1_autocorrelation": lag1,
                     "max_abs": float(np.max(np.abs(r))), "n_beyond_3sigma": int(np.sum(np.abs(r) > 3))}
    n = max(int(measured.sum()), 1)
    out["chi2_per_sample"] = float(res.ravel() @ res.ravel() / n)
    return out


def _noise_report(prob: Problem, scale2: float) -> dict[str, Any]:
    if prob.weights_known:
        return {"source": "config", **prob.spec.noise.describe()}
    return {"source": "estimated from residuals (the config gives no noise model): white EHS noise",
            "ehs_white_rad": float(UNIT_SIGMA_RAD * math.sqrt(scale2))}

