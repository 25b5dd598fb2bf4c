"""The paper's four-position calibration: stop averages and the closed form of eq. (14).

At each yaw stop (0, 90, 180, 270 deg) the correction signals ``eps, mu, lam``
are averaged by the paper's recursive mean ``x_n = (x_{n-1} (n-1) + z_n) / n``
over the end of the stop, then eq. (14) gives the five identifiable combinations:

    lam_0 = eps_0,  lam_90 = mu_90,  lam_180 = -eps_180,  lam_270 = -mu_270
    phi_gamma - dx = (lam_0  - lam_180) / 2 * (w0 + k2) / w0
    phi_theta - dz = (lam_90 - lam_270) / 2 * (w0 + k2) / w0
    Dx = -(eps_90 + eps_270) / 2 * k1
    Dz = -(mu_0 + mu_180) / 2 * k3
    Dy = (lam_0 + lam_90 + lam_180 + lam_270) / 4 * (w0 + k2)

They follow from the steady state of eq. (12) at the four angles (derivation in
``docs/physics.md``; checked against the CasADi model in ``tests/test_model.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calibopt.errors import NEEDS_FOUR_POSITION, NEEDS_ONE_GAIN_SET, TelemetryError
from calibopt.estimation.orbit_signal import orbit_signal_record, orbit_signals
from calibopt.model.linear import linearise
from calibopt.results import FourPositionResult
from calibopt.sections import EstimationSpec
from calibopt.telemetry import Telemetry
from calibopt.units import yaw_deg_text

#: The four yaw stops of the method [deg].
FOUR_POSITION_ANGLES_DEG = (0, 90, 180, 270)
#: How far a telemetry stop may sit from 0/90/180/270 deg and still count [deg].
ANGLE_MATCH_TOL_DEG = 1.0


def recursive_mean(z: np.ndarray) -> np.ndarray:
    """Running estimates ``x_n = (x_{n-1} (n-1) + z_n) / n`` along axis 0 (the last is the mean).

    Written as ``x_n = x_{n-1} + (z_n - x_{n-1}) / n``, the same recursion in a form
    that does not grow ``x (n-1)``; evaluated as a cumulative sum.
    """
    z = np.asarray(z, dtype=float)
    n = np.arange(1, z.shape[0] + 1).reshape((-1,) + (1,) * (z.ndim - 1))
    return np.cumsum(z, axis=0) / n


@dataclass(frozen=True)
class StopAverage:
    """Averaged signals [rad] over one stop's window."""

    yaw_deg: float
    eps_rad: float
    mu_rad: float
    lam_rad: float
    n_samples: int
    t_start_s: float
    t_end_s: float


def nearest_position(yaw_rad: float) -> int | None:
    """The four-position angle (deg) within :data:`ANGLE_MATCH_TOL_DEG` of ``yaw_rad``, else None."""
    deg = np.rad2deg(yaw_rad) % 360.0
    for a in FOUR_POSITION_ANGLES_DEG:
        if abs((deg - a + 180.0) % 360.0 - 180.0) <= ANGLE_MATCH_TOL_DEG:
            return a
    return None


def corrections(stops: dict[int, StopAverage], k1: float, k2: float, k3: float, w0_rad_s: float) -> dict[str, float]:
    """Eq. (14): the five corrections [rad, rad/s] from the four stop averages."""
    missing = [a for a in FOUR_POSITION_ANGLES_DEG if a not in stops]
    if missing:
        raise TelemetryError(
            f"four-position method needs stops at 0, 90, 180, 270 deg; none found at {missing} deg "
            "(fly those stops or use another method)", reason=NEEDS_FOUR_POSITION)
    lam = {a: stops[a].lam_rad for a in FOUR_POSITION_ANGLES_DEG}
    eps = {a: stops[a].eps_rad for a in FOUR_POSITION_ANGLES_DEG}
    mu = {a: stops[a].mu_rad for a in FOUR_POSITION_ANGLES_DEG}
    gain_lam = (w0_rad_s + k2) / w0_rad_s
    return {
        "ehs_roll_rad": (lam[0] - lam[180]) / 2 * gain_lam,
        "ehs_pitch_rad": (lam[90] - lam[270]) / 2 * gain_lam,
        "gyro_drift_x_rad_s": -(eps[90] + eps[270]) / 2 * k1,
        "gyro_drift_y_rad_s": (lam[0] + lam[90] + lam[180] + lam[270]) / 4 * (w0_rad_s + k2),
        "gyro_drift_z_rad_s": -(mu[0] + mu[180]) / 2 * k3,
    }


def eq14_matrix(k1: float, k2: float, k3: float, w0_rad_s: float) -> np.ndarray:
    """Eq. (14) as a 5 x 12 matrix on signals ``(eps, mu, lam)`` at 0, 90, 180, 270 deg."""
    L = np.zeros((5, 12))
    col = {(a, s): 3 * i + j for i, a in enumerate(FOUR_POSITION_ANGLES_DEG) for j, s in enumerate("eml")}
    g = (w0_rad_s + k2) / w0_rad_s
    L[0, col[0, "l"]], L[0, col[180, "l"]] = g / 2, -g / 2
    L[1, col[90, "l"]], L[1, col[270, "l"]] = g / 2, -g / 2
    L[2, col[90, "e"]] = L[2, col[270, "e"]] = -k1 / 2
    for a in FOUR_POSITION_ANGLES_DEG:
        L[3, col[a, "l"]] = (w0_rad_s + k2) / 4
    L[4, col[0, "m"]] = L[4, col[180, "m"]] = -k3 / 2
    return L


def average_stops(t_s: np.ndarray, psi_rad: np.ndarray, eps: np.ndarray, mu: np.ndarray, lam: np.ndarray,
                  segments: list[tuple[int, int]], window_s: float | None) -> list[StopAverage]:
    """Recursive mean of the signals over the last ``window_s`` of each stop.

    ``segments`` are ``[first, last)`` sample ranges of the stops; ``window_s=None``
    averages the second half of each stop (the transient of the first half is
    left out). A stop with fewer than 2 samples in its window is an error.
    """
    out = []
    for first, last in segments:
        t_end = t_s[last - 1]
        t_from = (t_s[first] + t_end) / 2 if window_s is None else t_end - window_s
        sel = np.arange(first, last)[t_s[first:last] >= t_from - 1e-9]
        if sel.size < 2:
            raise TelemetryError(
                f"stop at yaw {yaw_deg_text(np.rad2deg(psi_rad[first]))} deg (t = {t_s[first]:g} s) has {sel.size} "
                "sample(s) in its averaging window (record longer stops or set calibration.window_s)")
        z = np.column_stack([eps[sel], mu[sel], lam[sel]])
        m = recursive_mean(z)[-1]
        out.append(StopAverage(float(np.rad2deg(psi_rad[first])), *map(float, m), int(sel.size),
                               float(t_s[sel[0]]), float(t_s[sel[-1]])))
    return out


def less_orbit(averages: list[StopAverage], orbit: list[StopAverage] | None) -> list[StopAverage]:
    """The stop averages less the orbit's own (:mod:`calibopt.estimation.orbit_signal`; None: unchanged)."""
    if orbit is None:
        return averages
    return [StopAverage(a.yaw_deg, a.eps_rad - o.eps_rad, a.mu_rad - o.mu_rad, a.lam_rad - o.lam_rad, a.n_samples,
                        a.t_start_s, a.t_end_s) for a, o in zip(averages, orbit)]


def orbit_averages(tel: Telemetry, spec: EstimationSpec, segments: list[tuple[int, int]]
                   ) -> list[StopAverage] | None:
    """The orbit's own signal averaged over the same windows (None on the paper's orbit)."""
    sig = orbit_signals(tel, spec)
    if sig is None:
        return None
    return average_stops(tel.t_s, tel.psi_p_rad, sig[:, 0], sig[:, 1], sig[:, 2], segments, spec.window_s)


def by_position(averages: list[StopAverage]) -> dict[int, StopAverage]:
    """Group stop averages by four-position angle; repeated stops at one angle are averaged."""
    groups: dict[int, list[StopAverage]] = {}
    for s in averages:
        a = nearest_position(np.deg2rad(s.yaw_deg))
        if a is not None:
            groups.setdefault(a, []).append(s)
    out = {}
    for a, ss in groups.items():
        n = sum(s.n_samples for s in ss)
        out[a] = StopAverage(float(a), *(float(np.mean([getattr(s, f) for s in ss]))
                                         for f in ("eps_rad", "mu_rad", "lam_rad")),
                             n, ss[0].t_start_s, ss[-1].t_end_s)
    return out


#: Eq. (14) (and the stop-average fit) assume the loop has settled at every stop: the averaging window should start
#: this many time constants of the loop's slowest mode after the stop begins (e^-5: 0.7 % of a slew's transient
#: left; measured: 300 s dwells averaged over their second half turned roll -6.35' into -102.4' without a word).
SETTLE_TIME_CONSTANTS = 5.0


def settling_warnings(tel: Telemetry, segments: list[tuple[int, int]], averages: list[StopAverage], gains,
                      w0_rad_s: float) -> list[str]:
    """A warning when an averaging window starts before the loop has settled (the slowest eigenvalue of the
    linearised loop, eqs. 11-12, at the stop's yaw and gains); none when every stop is settled."""

    worst = None
    for (first, _), avg, g in zip(segments, averages, gains):
        lam = np.linalg.eigvals(linearise(np.deg2rad(avg.yaw_deg), g.k1, g.k2, g.k3, w0_rad_s).A)
        tau = 1.0 / max(-float(np.max(lam.real)), 1e-300)
        lead = avg.t_start_s - float(tel.t_s[first])
        if lead < SETTLE_TIME_CONSTANTS * tau and (worst is None or lead / tau < worst[0]):
            worst = (lead / tau, avg.yaw_deg, lead, tau)
    if worst is None:
        return []
    ratio, yaw, lead, tau = worst
    return [f"the averaging window of the stop at yaw {yaw_deg_text(yaw, 1)} deg starts {lead:.0f} s after the stop "
            "begins, "
            f"{ratio:.1f} time constants of the loop's slowest mode ({tau:.0f} s): the stop averages assume a "
            f"settled loop ({SETTLE_TIME_CONSTANTS:g} time constants, {SETTLE_TIME_CONSTANTS * tau:.0f} s), so these "
            "corrections carry the slews' transient (fly longer dwells or a shorter calibration.window_s, or use "
            "lsq, which models the transient)"]


def estimate_four_position(tel: Telemetry, spec: EstimationSpec) -> FourPositionResult:
    """Eq. (14) on stop averages of recorded signals (``calibration.window_s`` or half of each stop)."""
    segments = tel.stop_segments()
    if not segments:
        raise TelemetryError("no yaw stop found in psi_p (a stop is >= 2 consecutive samples at the same yaw); "
                             "record the stops of the maneuver")
    averages = average_stops(tel.t_s, tel.psi_p_rad, tel.eps_rad, tel.mu_rad, tel.lam_rad, segments, spec.window_s)
    flown = spec.gains_of_stops(len(segments))
    if any(x != flown[0] for x in flown):
        raise TelemetryError("eq. (14) takes one set of gains, but the stops fly different ones (maneuver.stops "
                             "gains); use --method stop-average or lsq", reason=NEEDS_ONE_GAIN_SET)
    g = flown[0]
    orbit = orbit_averages(tel, spec, segments)
    corr = corrections(by_position(less_orbit(averages, orbit)), g.k1, g.k2, g.k3, spec.loop.w0_rad_s)
    extra = {}
    if orbit is not None:
        raw = corrections(by_position(averages), g.k1, g.k2, g.k3, spec.loop.w0_rad_s)
        extra["orbit_signal"] = orbit_signal_record([(o.eps_rad, o.mu_rad, o.lam_rad) for o in orbit],
                                                    {k: raw[k] - corr[k] for k in corr})
    return FourPositionResult({
        "method": "four-position",
        "status": "ok",
        "message": "eq. (14) on the stop averages" + (" less the orbit's own signal" if orbit else ""),
        "corrections": corr,
        **extra,
        "stops": [s.__dict__ for s in averages],
        "n_samples": int(tel.t_s.size),
        "n_dropped_nan": tel.n_dropped_nan + tel.n_partial,  # the stop averages take whole rows only
        "n_recovered_from_lam": tel.n_recovered,
        "w0_rad_s": spec.loop.w0_rad_s,
        "orbit": spec.loop.orbit_record((float(tel.t_s[0]), float(tel.t_s[-1]))),
        "gains_1_s": g.as_dict(),
        "window_s": spec.window_s,
        "warnings": settling_warnings(tel, segments, averages, flown, spec.loop.w0_rad_s),
    })
