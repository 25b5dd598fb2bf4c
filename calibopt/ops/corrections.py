"""Corrections ready to upload: ``corrections.json`` and ``corrections.csv`` from ``calibopt run`` and ``estimate``.

Each on-board parameter of the gyrocompass (eq. 9) in the units the study uses, with its 1 and 3 sigma and the
correlation matrix. The sign convention: a correction is the estimated combination of eq. (14) (EHS roll
``phi_gamma - delta_x``, EHS pitch ``phi_theta - delta_z``, the three gyro drifts); it is **added** to the on-board
correction parameter that was active when the telemetry was recorded, which the loop **subtracts** from the EHS
roll / pitch reading (``eps = gamma - corr_roll``) and from the gyro's measured rate (``omega - corr_D``).

Over several passes (``calibopt run``) every pass measured what was left after the corrections before it, with its
own noise: the combined estimate of the total correction is the information-weighted mean of the passes'
``on-board value + increment`` (``(sum C_k^-1)^-1 sum C_k^-1 x_k``, covariance ``(sum C_k^-1)^-1``), not only the
last increment.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from calibopt.model.names import COMBO_KEYS, is_rate
from calibopt.units import ANGLE_UNITS, RATE_UNITS

#: ``corrections.csv`` rows: the on-board parameter and the combination it corrects (the contract's names).
PARAMETERS: tuple[tuple[str, str], ...] = (
    ("ehs_roll_bias", "ehs_roll_rad"), ("ehs_pitch_bias", "ehs_pitch_rad"), ("gyro_drift_x", "gyro_drift_x_rad_s"),
    ("gyro_drift_y", "gyro_drift_y_rad_s"), ("gyro_drift_z", "gyro_drift_z_rad_s"))
#: ``corrections.csv`` columns (the contract).
CSV_COLUMNS = ("parameter", "correction", "unit", "sigma", "three_sigma")
SIGN_CONVENTION = ("correction = the estimated combination (eq. 14: EHS roll phi_gamma - delta_x, EHS pitch phi_theta "
                   "- delta_z, gyro drifts Dx Dy Dz); ADD it to the on-board correction parameter that was active when "
                   "the telemetry was recorded; the gyrocompass SUBTRACTS that parameter from the EHS roll / pitch "
                   "reading (eps = gamma - corr) and from the gyro's measured rate (omega - corr_D), eq. 9")
#: How each unit is written in the files.
UNIT_LABEL = {"rad": "rad", "deg": "deg", "arcmin": "arcmin", "arcsec": "arcsec", "rad_s": "rad/s", "deg_s": "deg/s",
              "deg_h": "deg/h", "arcsec_s": "arcsec/s"}


def config_units(raw: dict[str, Any] | None) -> tuple[str, str]:
    """The angle and rate units the study writes its EHS biases and gyro drifts in (``errors``, ``priors``, the
    estimation bounds), default arcsec and deg/h."""
    angle = rate = None

    def scan(d: Any, keys: tuple[str, ...], table: dict[str, float]) -> str | None:
        if not isinstance(d, dict):
            return None
        for k in d:
            for base in keys:
                if str(k).startswith(base + "_") and str(k)[len(base) + 1:] in table:
                    return str(k)[len(base) + 1:]
        return None

    raw = raw or {}
    errors = raw.get("errors") or {}
    priors = raw.get("priors") or {}
    bounds = (raw.get("estimation") or {}).get("bounds") or {}
    for d, keys in ((errors.get("ehs"), ("bias_roll", "bias_pitch", "mount_roll", "mount_pitch")),
                    (priors, ("ehs_bias",)), (bounds, ("ehs_roll", "ehs_pitch"))):
        angle = angle or scan(d, keys, ANGLE_UNITS)
    for d, keys in ((errors.get("gyro"), ("drift_x", "drift_y", "drift_z")), (priors, ("gyro_drift",)),
                    (bounds, ("gyro_drift_x", "gyro_drift_y", "gyro_drift_z"))):
        rate = rate or scan(d, keys, RATE_UNITS)
    return angle or "arcsec", rate or "deg_h"


def combine(passes: list[tuple[dict[str, float], np.ndarray | None]]) -> tuple[dict[str, float], np.ndarray | None]:
    """The combined estimate of ``[(x_k, C_k)]`` (each pass's on-board value plus its increment, rad / rad/s, and
    its covariance): the information-weighted mean; the last ``x_k`` when a pass has no covariance."""
    if any(c is None for _, c in passes):
        return passes[-1][0], passes[-1][1]
    info = sum(np.linalg.inv(c) for _, c in passes)
    cov = np.linalg.inv(info)
    x = cov @ sum(np.linalg.solve(c, np.array([xk[k] for k in COMBO_KEYS])) for xk, c in passes)
    return dict(zip(COMBO_KEYS, map(float, x))), cov


def covariance_of(result: dict[str, Any]) -> np.ndarray | None:
    """The 5 x 5 covariance of the combinations in an estimator's result (None when it gives none)."""
    c = result.get("covariance")
    if not c:
        return None
    keys = list(c["keys"])
    m = np.asarray(c["matrix"], dtype=float)
    if any(k not in keys for k in COMBO_KEYS):
        return None
    idx = [keys.index(k) for k in COMBO_KEYS]
    return m[np.ix_(idx, idx)]


def record(total: dict[str, float], cov: np.ndarray | None, raw: dict[str, Any] | None, method: str, source: str,
           reference: str, passes: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    """The ``corrections.json`` mapping: every on-board parameter in the study's units, sigma, 3 sigma, the
    correlation matrix, the sign convention, where it came from."""
    angle, rate = config_units(raw)
    rows = []
    for name, key in PARAMETERS:
        unit = rate if is_rate(key) else angle
        f = (RATE_UNITS if is_rate(key) else ANGLE_UNITS)[unit]
        i = COMBO_KEYS.index(key)
        sig = None if cov is None else math.sqrt(max(float(cov[i, i]), 0.0)) / f
        rows.append({"parameter": name, "correction": total[key] / f, "unit": UNIT_LABEL[unit], "sigma": sig,
                     "three_sigma": None if sig is None else 3 * sig, "combination": key, "si_value": total[key]})
    out: dict[str, Any] = {"method": method, "source": source, "reference": reference,
                           "sign_convention": SIGN_CONVENTION, "parameters": rows}
    if cov is not None:
        s = np.sqrt(np.diag(cov))
        out["correlation"] = {"parameters": [n for n, _ in PARAMETERS],
                              "matrix": (cov / np.outer(s, s)).round(6).tolist()}
    else:
        out["uncertainty_note"] = f"{method} gives no covariance (the least squares, method lsq, does)"
    if passes:
        out["passes"] = passes
    return out


def csv_text(rec: dict[str, Any]) -> str:
    """``corrections.csv``: :data:`CSV_COLUMNS`, one row per on-board parameter (sigma cells empty only for a method
    without an uncertainty)."""
    lines = [",".join(CSV_COLUMNS)]
    for r in rec["parameters"]:
        sig = "" if r["sigma"] is None else f"{r['sigma']:.10g}"
        three = "" if r["three_sigma"] is None else f"{r['three_sigma']:.10g}"
        lines.append(f"{r['parameter']},{r['correction']:.10g},{r['unit']},{sig},{three}")
    return "\n".join(lines) + "\n"


def console_text(rec: dict[str, Any]) -> str:
    """One line: every correction in the study's units with its 1 sigma."""
    parts = []
    for r in rec["parameters"]:
        pm = "" if r["sigma"] is None else f" +- {r['sigma']:.3g}"
        parts.append(f"{r['parameter']} {r['correction']:+.4g}{pm} {r['unit']}")
    text = "corrections to add on board" + ("" if "uncertainty_note" in rec else " (1 sigma)") + ": " + ", ".join(parts)
    return text + (f" ({rec['uncertainty_note']})" if "uncertainty_note" in rec else "")


def from_run(results: dict[str, Any], raw: dict[str, Any] | None) -> dict[str, Any]:
    """``corrections.json`` of a ``calibopt run``: the passes' combined estimate of the total correction (from the
    on-board values before pass 1, zero in the simulation), each pass's increment and on-board value after it."""
    method = results["calibration_method"]
    passes, rows = [], []
    for p in results["passes"]:
        est = p["estimates"].get(method) or {}
        cov = covariance_of(est)
        passes.append((dict(p["corrections"]), cov))
        rows.append({"pass": p["pass"], "increment": dict(p["increment"]), "on_board_after": dict(p["corrections"]),
                     "sigma": None if cov is None else dict(zip(COMBO_KEYS, map(float, np.sqrt(np.diag(cov)))))})
    total, cov = combine(passes)
    n = len(passes)
    src = (f"calibopt run, {n} pass{'es' if n > 1 else ''} of {method}"
           + (": the passes' combined estimate (information-weighted)" if n > 1 and cov is not None else ""))
    rec = record(total, cov, raw, method, src, "the on-board correction parameters before pass 1 (zero in the "
                 "simulation): the values to set on board", rows)
    last = results["passes"][-1]["corrections"]
    rec["change_from_last_pass"] = {k: total[k] - last[k] for k in COMBO_KEYS}
    return rec


def from_estimate(result: dict[str, Any], raw: dict[str, Any] | None, telemetry: str) -> dict[str, Any]:
    """``corrections.json`` of ``calibopt estimate``: the increments to add to the on-board values active while
    ``telemetry`` was recorded."""
    rec = record(dict(result["corrections"]), covariance_of(result), raw, result["method"],
                 f"calibopt estimate {telemetry}", "the on-board correction parameters active while the telemetry "
                 "was recorded: add each correction to its parameter")
    rec["telemetry_epoch_utc"] = result.get("telemetry_epoch_utc")
    return rec
