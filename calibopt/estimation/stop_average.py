"""The paper's method at any stops: eq. (14) generalised to a least-squares fit of the stop averages.

At each stop the correction signals are averaged over the end of the stop (the paper's
recursive mean, :func:`calibopt.estimation.four_position.average_stops`). In the steady state
of eq. (12) at a stop of yaw ``psi`` the averages are ``(eps, mu) = G(psi) c``, with ``c`` the
five combinations and ``G`` the generalised Table 1 (:class:`calibopt.model.linear.LinearStopModel`,
CasADi's linearisation of the one model). With stops at three or more angles that determine
``c`` (checked: :func:`calibopt.estimation.identifiability.require_stop_identifiable`) the averages
of all stops are fitted by least squares (equal weights: the minimum-variance left inverse for
independent, equally noisy averages, the Gauss-Markov theorem).

At 0/90/180/270 deg the fit is eq. (14): on any eight averages, noisy or not, the least-squares
solution equals the paper's closed form (tested to 1e-13 on random averages), so this is the
paper's method, generalised. Like eq. (14) it assumes every transient has died out at the end
of each stop: short stops give it large errors (the EHS terms are amplified by (w0 + k2) / w0).
"""

from __future__ import annotations

import numpy as np

from calibopt.errors import TelemetryError
from calibopt.estimation.four_position import average_stops, less_orbit, orbit_averages, settling_warnings
from calibopt.estimation.identifiability import require_stop_identifiable
from calibopt.estimation.orbit_signal import orbit_signal_record
from calibopt.estimation.problem import natural_scale, param_map
from calibopt.model.linear import linearise
from calibopt.model.names import COMBO_KEYS
from calibopt.results import StopAverageResult
from calibopt.sections import EstimationSpec
from calibopt.telemetry import Telemetry


def steady_signal_map(psi_rad: float, spec: EstimationSpec, gains=None) -> np.ndarray:
    """``(2, 5)``: steady ``(eps, mu)`` at a stop of yaw ``psi_rad`` per unit combination (generalised Table 1)."""
    g = gains or spec.loop.gains
    return linearise(psi_rad, g.k1, g.k2, g.k3, spec.loop.w0_rad_s).G[:2] @ param_map(COMBO_KEYS)


def fit_stop_averages(psi_rad, eps_mu_rad: np.ndarray, spec: EstimationSpec,
                      gains: list | None = None) -> tuple[dict[str, float], np.ndarray]:
    """Least squares of ``(eps, mu) = G(psi) c`` over the stops (each with its ``gains``): corrections, residuals."""
    gains = gains or [None] * len(psi_rad)
    G = np.vstack([steady_signal_map(float(a), spec, g) for a, g in zip(psi_rad, gains)])
    y = np.asarray(eps_mu_rad, dtype=float).reshape(-1)
    nat = natural_scale(COMBO_KEYS, spec.loop.w0_rad_s)  # unknowns of order 1 together
    xs, *_ = np.linalg.lstsq(G * nat, y, rcond=None)
    corr = xs * nat
    return dict(zip(COMBO_KEYS, map(float, corr))), y - G @ corr


def estimate_stop_average(tel: Telemetry, spec: EstimationSpec) -> StopAverageResult:
    """Least squares of the generalised Table 1 on the stop averages (any >= 3 determining stop angles)."""

    segments = tel.stop_segments()
    if not segments:
        raise TelemetryError("no yaw stop found in psi_p (a stop is >= 2 consecutive samples at the same yaw); "
                             "record the stops of the maneuver")
    require_stop_identifiable(tel, spec)
    averages = average_stops(tel.t_s, tel.psi_p_rad, tel.eps_rad, tel.mu_rad, tel.lam_rad, segments, spec.window_s)
    orbit = orbit_averages(tel, spec, segments)
    net = less_orbit(averages, orbit)
    psi = [np.deg2rad(s.yaw_deg) for s in averages]
    gains = spec.gains_of_stops(len(segments))
    corr, res = fit_stop_averages(psi, np.array([[s.eps_rad, s.mu_rad] for s in net]), spec, gains)
    extra = {}
    if orbit is not None:
        raw, _ = fit_stop_averages(psi, np.array([[s.eps_rad, s.mu_rad] for s in averages]), spec, gains)
        extra["orbit_signal"] = orbit_signal_record([(o.eps_rad, o.mu_rad, o.lam_rad) for o in orbit],
                                                    {k: raw[k] - corr[k] for k in corr})
    dof = res.size - len(COMBO_KEYS)
    return StopAverageResult({
        "method": "stop-average",
        "status": "ok",
        "message": f"least squares of the generalised Table 1 on {len(averages)} stop averages"
                   + (" less the orbit's own signal" if orbit else ""),
        "corrections": corr,
        **extra,
        "stops": [s.__dict__ for s in averages],
        "residual_rms_rad": float(np.sqrt(res @ res / res.size)),
        "dof": int(dof),
        "n_samples": int(tel.t_s.size),
        "n_dropped_nan": tel.n_dropped_nan + tel.n_partial,  # the stop averages take whole rows only
        "n_recovered_from_lam": tel.n_recovered,
        "w0_rad_s": spec.loop.w0_rad_s,
        "orbit": spec.loop.orbit_record((float(tel.t_s[0]), float(tel.t_s[-1]))),
        "gains_1_s": spec.loop.gains.as_dict(),
        "window_s": spec.window_s,
        "warnings": settling_warnings(tel, segments, averages, spec.gains_of_stops(len(segments)),
                                      spec.loop.w0_rad_s),
    })
