"""Estimate the five calibration corrections from recorded telemetry."""

from __future__ import annotations

from typing import Any

from calibopt import four_position as fp
from calibopt.config import Study
from calibopt.errors import TelemetryError
from calibopt.telemetry import Telemetry

#: Estimation methods of ``calibopt estimate``; the first is the default.
METHODS = ("lsq", "four-position")


def estimate_four_position(tel: Telemetry, study: Study) -> dict[str, Any]:
    """Eq. (14) on stop averages of recorded signals (``calibration.window_s`` or half of each stop)."""
    segments = tel.stop_segments()
    if not segments:
        raise TelemetryError("no yaw stop found in psi_p (a stop is >= 2 consecutive samples at the same yaw); "
                             "record the stops of the maneuver")
    averages = fp.average_stops(tel.t_s, tel.psi_p_rad, tel.eps_rad, tel.mu_rad, tel.lam_rad, segments,
                                study.window_s)
    used = fp.by_position(averages)
    corr = fp.corrections(used, study.gains.k1, study.gains.k2, study.gains.k3, study.w0_rad_s)
    return {
        "method": "four-position",
        "corrections": corr,
        "stops": [s.__dict__ for s in averages],
        "n_samples": int(tel.t_s.size),
        "n_dropped_nan": tel.n_dropped_nan,
        "w0_rad_s": study.w0_rad_s,
        "gains_1_s": {"k1": study.gains.k1, "k2": study.gains.k2, "k3": study.gains.k3},
        "window_s": study.window_s,
    }


def estimate_lsq(tel: Telemetry, study: Study, identifiability: bool = True) -> dict[str, Any]:
    """Least squares on every sample (:mod:`calibopt.estimation.lsq`) with the identifiability checks.

    Fails (:class:`calibopt.estimation.lsq.IdentifiabilityError`) before solving when the
    stops cannot determine all five combinations; appends the full-set analysis.
    """
    from calibopt.estimation import identifiability as ident
    from calibopt.estimation import lsq

    lsq.check_stops(tel)
    ident.require_stop_identifiable(tel, study)
    out = lsq.estimate_lsq(tel, study)
    if identifiability:
        out["identifiability"] = ident.analyse(tel, study)
    return out


def estimate(tel: Telemetry, study: Study, method: str = METHODS[0]) -> dict[str, Any]:
    """Dispatch on ``method`` (:data:`METHODS`)."""
    if method == "lsq":
        return estimate_lsq(tel, study)
    if method == "four-position":
        return estimate_four_position(tel, study)
    raise ValueError(f"unknown method {method!r}; use one of {', '.join(METHODS)}")
