"""Unit conversion at the boundary (YAML, CSV, CLI, reports); the library works in rad, rad/s, s."""

from __future__ import annotations

import math

#: Angle units accepted in user files, as factors to rad.
ANGLE_UNITS: dict[str, float] = {
    "rad": 1.0,
    "deg": math.pi / 180.0,
    "arcmin": math.pi / (180.0 * 60.0),
    "arcsec": math.pi / (180.0 * 3600.0),
}
#: Angular-rate units accepted in user files, as factors to rad/s.
RATE_UNITS: dict[str, float] = {
    "rad_s": 1.0,
    "deg_s": math.pi / 180.0,
    "deg_h": math.pi / (180.0 * 3600.0),
    "arcsec_s": math.pi / (180.0 * 3600.0),
}

#: Angle random walk units (angle per sqrt(time)), as factors to rad/sqrt(s).
ARW_UNITS: dict[str, float] = {
    "rad_sqrt_s": 1.0,
    "deg_sqrt_h": math.pi / 180.0 / 60.0,
    "arcsec_sqrt_h": math.pi / (180.0 * 3600.0) / 60.0,
}
#: Rate random walk units (rate per sqrt(time)), as factors to rad/s/sqrt(s).
RRW_UNITS: dict[str, float] = {
    "rad_s_sqrt_s": 1.0,
    "deg_h_sqrt_h": math.pi / (180.0 * 3600.0) / 60.0,
}

ARCMIN = ANGLE_UNITS["arcmin"]
ARCSEC = ANGLE_UNITS["arcsec"]
DEG = ANGLE_UNITS["deg"]
DEG_PER_H = RATE_UNITS["deg_h"]

def yaw_deg_text(deg: float, digits: int = 2) -> str:
    """A yaw [deg] for a message: wrapped to [0, 360) (a program's unwrapped 604 deg is the attitude 244 deg)."""
    w = float(deg) % 360.0
    return f"{0.0 if round(w, digits) == 360.0 else w:.{digits}f}"


#: Earth's gravitational parameter [km^3/s^2] and equatorial radius [km] (WGS-84).
MU_EARTH_KM3_S2 = 398600.4418
R_EARTH_KM = 6378.137


def circular_orbit_rate_rad_s(altitude_km: float) -> float:
    """Orbital rate [rad/s] of a circular orbit at ``altitude_km`` above the equatorial radius."""
    a = R_EARTH_KM + altitude_km
    return math.sqrt(MU_EARTH_KM3_S2 / a**3)
