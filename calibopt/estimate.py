"""Estimate the five calibration corrections from recorded telemetry."""

from __future__ import annotations

from typing import Any

from calibopt import four_position as fp
from calibopt.config import Study
from calibopt.errors import TelemetryError
from calibopt.telemetry import Telemetry

METHODS = ("four-position",)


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
