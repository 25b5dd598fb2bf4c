"""The review board's page of a design report: requirement against prediction, Monte Carlo and the four-position
method, the margin, the assumptions, the design file and its hash, the version. The first page of the HTML and
of the PDF, from the same data (:func:`review_data`)."""

from __future__ import annotations

from datetime import datetime, timezone
from typing import Any

from calibopt.model.names import AXES
from calibopt.results import ArmSummary, arm_summary
from calibopt.units import ARCSEC, ARW_UNITS, DEG_PER_H


def _arcsec(x: float | None) -> str:
    return "–" if x is None else f"{x / ARCSEC:.1f}″"


def _ci(mc: ArmSummary, ax: str) -> str:
    lo, hi = mc.rms_ci95_rad[ax]
    return f"{mc.rms_rad[ax] / ARCSEC:.1f}″ ({lo / ARCSEC:.1f}–{hi / ARCSEC:.1f})"


def _noise_text(n: dict[str, Any] | None) -> str:
    if not n:
        return "as the study gives it (docs/study-format.md)"
    parts = []
    if n.get("ehs_white_rad"):
        parts.append(f"EHS white {n['ehs_white_rad'] / ARCSEC:.1f}″ per {n.get('ehs_sample_period_s') or 0:g} s sample")
    if n.get("ehs_markov_rad"):
        parts.append(f"EHS Gauss-Markov {n['ehs_markov_rad'] / ARCSEC:.1f}″, {n.get('ehs_markov_time_s'):g} s")
    if n.get("gyro_arw_rad_sqrt_s"):
        parts.append(f"gyro ARW {n['gyro_arw_rad_sqrt_s'] / ARW_UNITS['deg_sqrt_h']:.4g} deg/sqrt(h)")
    if n.get("gyro_bias_markov_rad_s"):
        parts.append(f"gyro bias Gauss-Markov {n['gyro_bias_markov_rad_s'] / DEG_PER_H:.3g} deg/h")
    if n.get("gyro_bias_random_walk_rad_s_sqrt_s"):
        parts.append("gyro bias random walk")
    return ", ".join(parts) or "none (noise-free)"


def review_data(results: dict[str, Any], design_sha256: str | None = None) -> dict[str, Any]:
    """Everything the review page shows, as plain text cells."""
    v = results["variants"]["realistic"]
    mc = {a: arm_summary(m) for a, m in v["monte_carlo"].items()}  # records, or a results.json read back
    pred = v["predicted"]
    req = results.get("requirement_rad")
    rows, worst = [], None
    for ax in AXES:
        p = pred["optimised lsq"][ax]
        hi = mc["optimised lsq"].rms_ci95_rad[ax][1]
        margin = None if req is None else req / max(p, hi)
        worst = margin if worst is None or (margin is not None and margin < worst) else worst
        rows.append({"axis": ax, "requirement": _arcsec(req), "predicted": _arcsec(p),
                     "Monte Carlo (95 %)": _ci(mc["optimised lsq"], ax),
                     "four-position closed form": _ci(mc["four-position closed form"], ax),
                     "four-position lsq": _ci(mc["four-position lsq"], ax),
                     "margin": "–" if margin is None else f"{margin:.2f}"})
    robust = []
    for ax in AXES:
        robust.append({"axis": ax, "optimised, stops only: predicted": _arcsec(pred["optimised lsq, stops only"][ax]),
                       "Monte Carlo": _ci(mc["optimised lsq, stops only"], ax),
                       "four-position, stops only: predicted": _arcsec(pred["four-position lsq, stops only"][ax]),
                       "Monte Carlo ": _ci(mc["four-position lsq, stops only"], ax)})
    if req is None:
        verdict = ("no requirement given (design.requirement_<angle>): the margin is not computed; the design's "
                   "predicted and Monte Carlo errors are above")
    elif worst >= 1.0:
        verdict = (f"MEETS the requirement of {req / ARCSEC:.1f}″ on every axis: smallest margin {worst:.2f} "
                   "(requirement over the larger of the prediction and the Monte Carlo's upper 95 % bound)")
    else:
        verdict = (f"DOES NOT MEET the requirement of {req / ARCSEC:.1f}″: smallest margin {worst:.2f} (requirement "
                   "over the larger of the prediction and the Monte Carlo's upper 95 % bound)")
    d = v["design"]
    failed = sum(m.n_failed_fits for m in mc.values())
    ratio = v["ratio_optimised_lsq_to_closed_form"]
    header = [("study", results["study"]), ("calibopt version", results["calibopt_version"]),
              ("design file", "design.json" + (f", sha256 {design_sha256}" if design_sha256 else "")),
              ("made", datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC") + f", seed {results['seed']}"),
              ("maneuver", ", ".join(f"{s['yaw_deg'] % 360:.1f}° for {s['dwell_s']:.0f} s" for s in d["stops"])
               + f"; window {d['total_time_s']:.1f} s of T_max {results['t_max_s']:.0f} s (entry slew from "
               f"{d.get('start_yaw_deg', 0.0):g}°, exit slew to {d.get('end_yaw_deg', 0.0):g}° included)"),
              ("against four-position", "optimised lsq / four-position closed form (Monte Carlo RMS): "
               + ", ".join(f"{a} {ratio[a]:.3f}" for a in AXES))]
    assumptions = [
        f"noise: {_noise_text(results.get('noise_model'))}",
        f"orbit: {results['orbit']['description']}" if results.get("orbit") else "orbit: as the study gives it",
        f"gains k1, k2, k3 = {d['gains']['k1']}, {d['gains']['k2']}, {d['gains']['k3']} 1/s; slews at "
        f"{d['slew_rate_deg_s']:g} deg/s",
        f"estimator: lsq on every sample with the slews modelled (the stops-only rows: the fallback when the telemetry "
        f"rejects the slew model); {results['n_draws']} Monte Carlo draws flown per design, errors drawn from the "
        f"study's priors, {failed} failed fit(s) over all arms",
        "error measure: RMS post-calibration attitude error at yaw 0 beyond the gyro-axis misalignment floor (eq. 15)",
        *[f"FLAG: {f}" for f in v.get("monte_carlo_flags", [])],
    ]
    return {"header": header, "rows": rows, "robust": robust, "verdict": verdict, "assumptions": assumptions,
            "meets": None if req is None else bool(worst >= 1.0)}
