"""The orbit: the rate at which the orbital frame turns, circular or eccentric (Kepler), and the on-board rate.

The orbital frame of the paper (``Y0`` the local vertical, ``Z0 = -`` orbit normal) turns about
the orbit normal at the rate of the true anomaly (two-body motion):

    nu' = n (1 + e cos nu)^2 / (1 - e^2)^(3/2),        n = sqrt(mu / a^3) the mean motion,

with ``nu`` from Kepler's equation ``M = E - e sin E``, ``M = M0 + n t`` and
``tan(nu/2) = sqrt((1 + e)/(1 - e)) tan(E/2)`` (any text on orbital mechanics, e.g. Vallado,
*Fundamentals of Astrodynamics*, sec. 2.2-2.3). For ``e = 0`` it is the constant ``w0 = n`` of the
paper; to first order in ``e`` it is ``n (1 + 2 e cos M)``: an orbital-rate variation of ``2 e n``
that a gyrocompass computing ``w0`` as a constant reads as a varying pitch-axis drift (eq. 9 with
``w0_hat != w0``).

The on-board gyrocompass uses either a constant rate (the mean motion, or a given value) or,
in ``navigation`` mode, the instantaneous rate that an on-board orbit propagator supplies
(modelled as exact).

The simulator and the estimator carry the time-varying rates as *offsets* from the parameter
vector's ``w0_rad_s`` (the mean motion) and ``w0_onboard_rad_s``, one pair per RK4 node
(:data:`calibopt.model.gyrocompass.ORBIT_INPUT_NAMES`); a circular orbit has zero offsets and
reproduces the circular model bit for bit. J2 and drag (nodal precession, apsidal motion)
are not modelled; a TLE gives the two-body elements at its epoch (t = 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np

from calibopt.units import MU_EARTH_KM3_S2, R_EARTH_KM

#: Lowest perigee altitude calibopt accepts [km] (below it the orbit is not one a spacecraft flies).
MIN_PERIGEE_ALTITUDE_KM = 100.0


class OnboardRateMode(str, Enum):
    """How the on-board gyrocompass knows the orbital rate ``w0_hat`` of eq. (9)."""

    CONSTANT = "constant"  #: a constant: the mean motion, or ``onboard_orbital_rate`` when given
    NAVIGATION = "navigation"  #: the instantaneous true-anomaly rate from on-board navigation


@dataclass(frozen=True)
class Orbit:
    """A Keplerian orbit: mean motion [rad/s], eccentricity, argument of perigee [rad], mean anomaly at t = 0 [rad].

    ``source``: where the elements came from (``"elements"`` or ``"tle <satnum> epoch <ISO>"``).
    """

    mean_motion_rad_s: float
    eccentricity: float = 0.0
    argument_of_perigee_rad: float = 0.0
    mean_anomaly_at_t0_rad: float = 0.0
    source: str = "elements"

    @property
    def semi_major_axis_km(self) -> float:
        return (MU_EARTH_KM3_S2 / self.mean_motion_rad_s**2) ** (1.0 / 3.0)

    @property
    def perigee_altitude_km(self) -> float:
        return self.semi_major_axis_km * (1.0 - self.eccentricity) - R_EARTH_KM

    @property
    def apogee_altitude_km(self) -> float:
        return self.semi_major_axis_km * (1.0 + self.eccentricity) - R_EARTH_KM

    @property
    def circular(self) -> bool:
        return self.eccentricity == 0.0

    def mean_anomaly_rad(self, t_s: np.ndarray | float) -> np.ndarray:
        return self.mean_anomaly_at_t0_rad + self.mean_motion_rad_s * np.asarray(t_s, dtype=float)

    def eccentric_anomaly_rad(self, t_s: np.ndarray | float) -> np.ndarray:
        """``E`` solving Kepler's equation ``M = E - e sin E`` (Newton, to machine precision)."""
        m = np.remainder(self.mean_anomaly_rad(t_s), 2.0 * math.pi)
        e = self.eccentricity
        big_e = m + e * np.sin(m) / (1.0 - e * np.cos(m)) if e < 0.8 else np.full_like(m, math.pi)
        for _ in range(30):
            step = (big_e - e * np.sin(big_e) - m) / (1.0 - e * np.cos(big_e))
            big_e = big_e - step
            if np.max(np.abs(step), initial=0.0) < 1e-15:
                break
        return big_e

    def true_anomaly_rad(self, t_s: np.ndarray | float) -> np.ndarray:
        """``nu(t)``, continuous in time (whole revolutions of ``M`` kept)."""
        m = self.mean_anomaly_rad(t_s)
        big_e = self.eccentric_anomaly_rad(t_s)
        e = self.eccentricity
        nu = 2.0 * np.arctan2(math.sqrt(1.0 + e) * np.sin(big_e / 2.0), math.sqrt(1.0 - e) * np.cos(big_e / 2.0))
        revs = m - np.remainder(m, 2.0 * math.pi)
        return revs + np.remainder(nu, 2.0 * math.pi)

    def rate_rad_s(self, t_s: np.ndarray | float) -> np.ndarray:
        """The orbital frame's rate ``nu'(t)`` [rad/s] (see the module docstring)."""
        if self.circular:
            return np.full(np.shape(t_s), self.mean_motion_rad_s)
        e = self.eccentricity
        nu = self.true_anomaly_rad(t_s)
        return self.mean_motion_rad_s * (1.0 + e * np.cos(nu)) ** 2 / (1.0 - e * e) ** 1.5

    def argument_of_latitude_rad(self, t_s: np.ndarray | float) -> np.ndarray:
        return self.argument_of_perigee_rad + self.true_anomaly_rad(t_s)

    def describe(self) -> str:
        if self.circular:
            return (f"circular, a = {self.semi_major_axis_km:.1f} km (altitude {self.perigee_altitude_km:.1f} km), "
                    f"w0 = {self.mean_motion_rad_s:.6e} rad/s ({self.source})")
        return (f"e = {self.eccentricity:.6g}, a = {self.semi_major_axis_km:.1f} km (perigee "
                f"{self.perigee_altitude_km:.1f} km, apogee {self.apogee_altitude_km:.1f} km), mean motion "
                f"{self.mean_motion_rad_s:.6e} rad/s, argument of perigee "
                f"{math.degrees(self.argument_of_perigee_rad):.4g} deg, mean anomaly at t = 0 "
                f"{math.degrees(self.mean_anomaly_at_t0_rad):.4g} deg ({self.source})")

    def as_dict(self) -> dict[str, float | str]:
        return {"mean_motion_rad_s": self.mean_motion_rad_s, "eccentricity": self.eccentricity,
                "argument_of_perigee_rad": self.argument_of_perigee_rad,
                "mean_anomaly_at_t0_rad": self.mean_anomaly_at_t0_rad,
                "semi_major_axis_km": self.semi_major_axis_km, "perigee_altitude_km": self.perigee_altitude_km,
                "source": self.source}


def orbit_from_tle(line1: str, line2: str) -> Orbit:
    """The two-body elements of a NORAD two-line element set at its epoch (parsed by ``sgp4``).

    Raises ``ValueError`` with sgp4's explanation for a malformed set or a wrong checksum.
    """
    from sgp4 import io
    from sgp4.api import Satrec
    from sgp4.earth_gravity import wgs72

    line1, line2 = line1.rstrip(), line2.rstrip()
    io.verify_checksum(line1, line2)
    try:
        rev_per_day = float(line2[52:63])
    except ValueError:
        rev_per_day = math.nan  # sgp4's format check below names the field
    if rev_per_day == rev_per_day and not rev_per_day > 0:
        raise ValueError(f"the mean motion is {rev_per_day:g} rev/day (not an orbit)")
    try:
        io.twoline2rv(line1, line2, wgs72)  # format checks with sgp4's own messages
        sat = Satrec.twoline2rv(line1, line2)
    except ArithmeticError as exc:
        raise ValueError(f"sgp4 cannot initialise the elements ({type(exc).__name__}: {exc})") from None
    if sat.error:
        raise ValueError(f"sgp4 rejects the elements (error code {sat.error})")
    if not (math.isfinite(sat.no_kozai) and sat.no_kozai > 0):
        raise ValueError(f"the mean motion is {sat.no_kozai * 1440 / (2 * math.pi):g} rev/day (not an orbit)")
    from datetime import datetime, timedelta, timezone

    jd = sat.jdsatepoch + sat.jdsatepochF
    epoch = datetime(2000, 1, 1, 12, tzinfo=timezone.utc) + timedelta(days=jd - 2451545.0)
    return Orbit(mean_motion_rad_s=sat.no_kozai / 60.0, eccentricity=float(sat.ecco),
                 argument_of_perigee_rad=float(sat.argpo), mean_anomaly_at_t0_rad=float(sat.mo),
                 source=f"TLE {sat.satnum_str if hasattr(sat, 'satnum_str') else sat.satnum} epoch "
                        f"{epoch.isoformat(timespec='seconds').replace('+00:00', 'Z')}")


@dataclass(frozen=True)
class OrbitRates:
    """The time-varying orbital rates the loop flies, as offsets from the parameter vector's rates.

    ``w0_true(t) = w0_rad_s + offsets[0]``, ``w0_hat(t) = w0_onboard_rad_s + offsets[1]``; with
    ``w0_rad_s`` the mean motion. In ``navigation`` mode ``w0_onboard_rad_s`` is the mean motion too
    and the on-board offset equals the true one.
    """

    orbit: Orbit
    navigation: bool

    def offsets_rad_s(self, t_s: np.ndarray) -> np.ndarray:
        """``(..., 2)``: true and on-board rate offsets [rad/s] at ``t_s`` [s from the orbit's t = 0]."""
        t = np.asarray(t_s, dtype=float)
        out = np.zeros((*t.shape, 2))
        if not self.orbit.circular:
            d = self.orbit.rate_rad_s(t) - self.orbit.mean_motion_rad_s
            out[..., 0] = d
            if self.navigation:
                out[..., 1] = d
        return out
