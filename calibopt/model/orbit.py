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

The real Earth (``gravity: j2``, a TLE/OMM by SGP4, an ephemeris): the orbital frame built from the
position and velocity turns relative to inertial space at ``(0, r a_h / h, -h / r^2)`` in its own axes
(:mod:`calibopt.model.j2`): about the normal at ``|r x v| / r^2`` and about the local vertical at ``r a_h / h``
(``a_h`` the out-of-plane acceleration, J2's), from the trajectory of :mod:`calibopt.model.ephemeris`.

On board (``OnboardRateMode``): a constant rate about the normal (the mean motion, or a given value);
``navigation``: ``|r x v| / r^2`` about the normal from on-board navigation (exact); ``navigation_vector``: the
frame's full angular velocity from navigation.

The simulator and the estimator carry the orbital frame's rate and the on-board one as *offsets* (3-vectors in
the frame's axes) from the parameter vector's ``(0, 0, -w0_rad_s)`` (``w0_rad_s`` the mean motion) and
``(0, 0, -w0_onboard_rad_s)``, at the three RK4 nodes of every step
(:data:`calibopt.model.gyrocompass.ORBIT_INPUT_NAMES`); a point-mass circular orbit has zero offsets and
reproduces the paper's model bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

import numpy as np

from calibopt.errors import ConfigError
from calibopt.model import j2 as j2_model
from calibopt.model.ephemeris import (
    J2Path,
    Sgp4Path,
    read_omm,
    satrec_epoch_utc,
    satrec_from_omm,
    satrec_from_tle,
)
from calibopt.units import MU_EARTH_KM3_S2, R_EARTH_KM

#: Lowest perigee altitude calibopt accepts [km] (below it the orbit is not one a spacecraft flies).
MIN_PERIGEE_ALTITUDE_KM = 100.0
#: Highest apogee altitude calibopt accepts [km] (beyond it the Earth is too small for a horizon sensor's model).
MAX_APOGEE_ALTITUDE_KM = 100_000.0


class OnboardRateMode(str, Enum):
    """How the on-board gyrocompass knows the orbital rate ``w0_hat`` of eq. (9)."""

    CONSTANT = "constant"  #: a constant: the mean motion, or ``onboard_orbital_rate`` when given
    NAVIGATION = "navigation"  #: ``|r x v| / r^2`` about the normal from on-board navigation
    NAVIGATION_VECTOR = "navigation_vector"  #: the orbital frame's full angular velocity from navigation


class Gravity(str, Enum):
    """The force model of an orbit given by elements."""

    POINT_MASS = "point_mass"  #: the paper's Keplerian orbit
    J2 = "j2"  #: point mass + the Earth's J2 (:mod:`calibopt.model.j2`)


#: Knot spacing [s] of the cubic spline through the exact frame rates of a trajectory (:class:`OrbitRates`).
RATE_KNOT_S = 10.0
#: Time step of the scan for the largest out-of-plane rate of the orbital frame over a record [s].
OUT_OF_PLANE_SCAN_S = 10.0


@dataclass(frozen=True)
class Orbit:
    """An orbit: mean motion [rad/s], eccentricity, argument of perigee [rad], mean anomaly at t = 0 [rad], and
    for the real Earth the inclination and RAAN [rad] and the gravity model, or a trajectory (``path``: SGP4, an
    ephemeris; :mod:`calibopt.model.ephemeris`).

    ``source``: where the orbit came from (``"elements"``, ``"TLE <satnum> epoch <ISO>"``, ...). Elements are
    osculating at t = 0; with ``gravity = j2`` they are propagated (:class:`~calibopt.model.ephemeris.J2Path`).
    """

    mean_motion_rad_s: float
    eccentricity: float = 0.0
    argument_of_perigee_rad: float = 0.0
    mean_anomaly_at_t0_rad: float = 0.0
    source: str = "elements"
    gravity: Gravity = Gravity.POINT_MASS
    inclination_rad: float | None = None
    raan_rad: float = 0.0
    path: Any = field(default=None, compare=False, repr=False)
    #: the UTC instant of the orbit's t = 0 (``orbit.t0_utc``, the TLE/OMM epoch, the OEM's first state), or None
    epoch_utc: Any = field(default=None, compare=False)
    #: the inertial frame of the positions (CCSDS name: ``EME2000`` for elements, ``TEME`` for SGP4, an OEM's
    #: ``REF_FRAME``), None when not known (an ephemeris CSV, or no inclination: the orbital plane only)
    inertial_frame: str | None = field(default=None, compare=False)

    def __post_init__(self):
        object.__setattr__(self, "gravity", Gravity(self.gravity))
        if self.path is None and self.gravity is Gravity.J2:
            if self.inclination_rad is None:
                raise ValueError("a J2 orbit needs its inclination")
            r0, v0 = j2_model.state_from_elements(
                self.semi_major_axis_km, self.eccentricity, self.inclination_rad, self.raan_rad,
                self.argument_of_perigee_rad, float(self.true_anomaly_rad(0.0)))
            object.__setattr__(self, "path", J2Path(r0, v0))

    def inertial_state_km(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """Position [km] and velocity [km/s] ``(N, 3)`` in :attr:`inertial_frame` at ``t_s`` [s from t = 0]; None
        when the orbit's orientation is not known (no inclination)."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        if self.path is not None:
            r, v, _ = self.path.state_km(t)
            return np.asarray(r).reshape(-1, 3), np.asarray(v).reshape(-1, 3)
        if self.inclination_rad is None:
            return None
        nu = np.atleast_1d(self.true_anomaly_rad(t))
        rv = [j2_model.state_from_elements(self.semi_major_axis_km, self.eccentricity, self.inclination_rad,
                                           self.raan_rad, self.argument_of_perigee_rad, float(x)) for x in nu]
        return np.array([a for a, _ in rv]), np.array([b for _, b in rv])

    @property
    def keplerian(self) -> bool:
        """The paper's orbit: point-mass gravity, the frame turns about the orbit normal only."""
        return self.path is None

    @property
    def constant_rate(self) -> bool:
        """The orbital frame turns at the constant ``w0`` (point mass, circular): the paper's orbit."""
        return self.keplerian and self.circular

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
        if not self.keplerian:
            incl = "" if self.inclination_rad is None else (f", inclination {math.degrees(self.inclination_rad):.4g}"
                                                             f" deg, RAAN {math.degrees(self.raan_rad):.4g} deg")
            kind = f"e = {self.eccentricity:.6g}" if self.eccentricity else "circular"
            what = (self.path.describe() if hasattr(self.path, "describe") else "trajectory")
            return (f"{kind}, a = {self.semi_major_axis_km:.1f} km{incl}, mean motion {self.mean_motion_rad_s:.6e} "
                    f"rad/s; {what} ({self.source})")
        if self.circular:
            return (f"point mass (Kepler), circular, a = {self.semi_major_axis_km:.1f} km "
                    f"(altitude {self.perigee_altitude_km:.1f} km), "
                    f"w0 = {self.mean_motion_rad_s:.6e} rad/s ({self.source})")
        return (f"point mass (Kepler), e = {self.eccentricity:.6g}, a = {self.semi_major_axis_km:.1f} km (perigee "
                f"{self.perigee_altitude_km:.1f} km, apogee {self.apogee_altitude_km:.1f} km), mean motion "
                f"{self.mean_motion_rad_s:.6e} rad/s, argument of perigee "
                f"{math.degrees(self.argument_of_perigee_rad):.4g} deg, mean anomaly at t = 0 "
                f"{math.degrees(self.mean_anomaly_at_t0_rad):.4g} deg ({self.source})")

    def as_dict(self) -> dict[str, float | str]:
        return {"mean_motion_rad_s": self.mean_motion_rad_s, "eccentricity": self.eccentricity,
                "argument_of_perigee_rad": self.argument_of_perigee_rad,
                "mean_anomaly_at_t0_rad": self.mean_anomaly_at_t0_rad,
                "semi_major_axis_km": self.semi_major_axis_km, "perigee_altitude_km": self.perigee_altitude_km,
                "source": self.source, "gravity": self.gravity_label,
                "inclination_deg": None if self.inclination_rad is None else math.degrees(self.inclination_rad),
                "raan_deg": None if self.inclination_rad is None else math.degrees(self.raan_rad)}

    @property
    def gravity_label(self) -> str:
        """``point_mass``, ``j2``, or the propagator of a trajectory (``sgp4``, ``ephemeris``)."""
        if self.path is None or self.source == "elements":
            return self.gravity.value
        return "sgp4" if self.source.startswith(("TLE", "OMM")) else "ephemeris"

    def frame_rate_rad_s(self, t_s: np.ndarray | float) -> np.ndarray:
        """``(..., 3)``: the orbital frame's angular velocity relative to inertial space in its own axes [rad/s]
        (module docstring): ``(0, 0, -nu')`` on a Keplerian orbit."""
        t = np.asarray(t_s, dtype=float)
        if self.keplerian:
            out = np.zeros((*t.shape, 3))
            out[..., 2] = -self.rate_rad_s(t)
            return out
        r, v, a = self.path.state_km(t)
        return j2_model.frame_rate_rad_s(r, v, a)

    def max_out_of_plane_rate_rad_s(self, t_lo_s: float, t_hi_s: float) -> float:
        """The largest rate of the orbital frame about the local vertical over ``[t_lo, t_hi]`` [rad/s] (scanned
        every :data:`OUT_OF_PLANE_SCAN_S`)."""
        if self.keplerian:
            return 0.0
        return float(np.max(np.abs(self.frame_rate_rad_s(_scan_times(t_lo_s, t_hi_s))[:, 1])))

    @property
    def field(self) -> str:
        """The study field the orbit came from (for errors)."""
        if self.source.startswith("TLE"):
            return "orbit.tle"
        if self.source.startswith("OMM"):
            return "orbit.omm"
        return "orbit.ephemeris" if self.gravity_label == "ephemeris" else "orbit"

    def check_span(self, t_lo_s: float, t_hi_s: float) -> None:
        """Raise ``ConfigError`` (naming the orbit's field) unless the orbit is known over ``[t_lo, t_hi]``: an
        ephemeris must cover it, SGP4 must hold over it (checked every :data:`OUT_OF_PLANE_SCAN_S` s)."""
        if self.keplerian:
            return
        try:
            if hasattr(self.path, "check_covers"):
                self.path.check_covers(t_lo_s, t_hi_s)
            else:
                self.path.state_km(_scan_times(t_lo_s, t_hi_s))
        except ValueError as exc:
            raise ConfigError(self.field, str(exc).splitlines()[0],
                              "give an orbit that holds over the whole record (t counts from the orbit's t = 0)"
                              ) from None

    def rates(self, mode: OnboardRateMode) -> OrbitRates | None:
        """The time-varying orbital-frame rates the loop flies, None on the paper's constant-rate orbit."""
        return None if self.constant_rate else OrbitRates(self, OnboardRateMode(mode))


def _scan_times(t_lo_s: float, t_hi_s: float) -> np.ndarray:
    """Times every :data:`OUT_OF_PLANE_SCAN_S` (or closer) over ``[t_lo, t_hi]``, both ends included."""
    return np.linspace(t_lo_s, t_hi_s, max(2, math.ceil((t_hi_s - t_lo_s) / OUT_OF_PLANE_SCAN_S) + 1))


def orbit_from_tle(line1: str, line2: str, t0_utc: Any = None, sgp4: bool = True) -> Orbit:
    """The orbit of a NORAD two-line element set (parsed by ``sgp4``): propagated by SGP4 with t = 0 at ``t0_utc``
    (a ``datetime``; default the epoch), or with ``sgp4=False`` its two-body elements at the epoch.

    Raises ``ValueError`` with sgp4's explanation for a malformed set or a wrong checksum.
    """
    return orbit_from_satrec(satrec_from_tle(line1, line2), "TLE", t0_utc, sgp4)


def orbit_from_omm(path: str, t0_utc: Any = None) -> Orbit:
    """The orbit of an OMM file (JSON, XML, CSV or KVN; :func:`calibopt.model.ephemeris.read_omm`) by SGP4."""
    return orbit_from_satrec(satrec_from_omm(read_omm(path)), "OMM", t0_utc, True)


def orbit_from_satrec(sat: Any, kind: str, t0_utc: Any = None, sgp4: bool = True) -> Orbit:
    """The orbit of a ``sgp4`` ``Satrec`` (``kind``: TLE or OMM, for its label): by SGP4 from ``t0_utc`` (default
    its epoch), or its two-body elements at the epoch."""
    epoch = satrec_epoch_utc(sat)
    label = (f"{kind} {sat.satnum_str if hasattr(sat, 'satnum_str') else sat.satnum} epoch "
             f"{epoch.isoformat(timespec='seconds').replace('+00:00', 'Z')}")
    elements = dict(mean_motion_rad_s=sat.no_kozai / 60.0, eccentricity=float(sat.ecco),
                    argument_of_perigee_rad=float(sat.argpo), mean_anomaly_at_t0_rad=float(sat.mo))
    if not sgp4:
        return Orbit(**elements, source=label, epoch_utc=t0_utc or epoch)
    path = Sgp4Path(sat, t0_utc or epoch, label)
    return Orbit(**elements, source=label, gravity=Gravity.J2, inclination_rad=float(sat.inclo),
                 raan_rad=float(sat.nodeo), path=path, epoch_utc=t0_utc or epoch, inertial_frame="TEME")


def orbit_from_path(path: Any, source: str, t0_s: float = 0.0, epoch_utc: Any = None,
                    inertial_frame: str | None = None) -> Orbit:
    """The orbit of an ephemeris path; its mean motion from the osculating semi-major axis at ``t0_s``
    (vis-viva); ``epoch_utc`` and ``inertial_frame`` as :class:`Orbit` has them (None: not known)."""
    r, v, _ = path.state_km(np.array([t0_s]))
    rn, vn = float(np.linalg.norm(r)), float(np.linalg.norm(v))
    energy = vn * vn / 2 - MU_EARTH_KM3_S2 / rn
    if not energy < 0:
        raise ValueError(f"the state at t = {t0_s:g} s is not on a closed orbit (speed {vn:.4g} km/s at {rn:.6g} km)")
    a = -MU_EARTH_KM3_S2 / (2 * energy)
    h = np.cross(r[0], v[0])
    e_vec = np.cross(v[0], h) / MU_EARTH_KM3_S2 - r[0] / rn
    incl = math.acos(max(-1.0, min(1.0, h[2] / np.linalg.norm(h))))
    return Orbit(math.sqrt(MU_EARTH_KM3_S2 / a**3), float(np.linalg.norm(e_vec)), source=source,
                 gravity=Gravity.J2, inclination_rad=incl, raan_rad=math.atan2(h[0], -h[1]), path=path,
                 epoch_utc=epoch_utc, inertial_frame=inertial_frame)


@dataclass(frozen=True)
class OrbitRates:
    """The time-varying orbital-frame rates the loop flies, as offsets from the parameter vector's rates.

    True: ``w_O(t) = (0, 0, -w0_rad_s) + offsets[:3]`` (the frame's angular velocity in its own axes, ``w0_rad_s``
    the mean motion); on board: ``(0, 0, -w0_onboard_rad_s) + offsets[3:]`` (zero in ``constant`` mode; in the
    navigation modes ``w0_onboard_rad_s`` is the mean motion too, and the offsets are the normal part or the whole
    of the true ones).
    """

    orbit: Orbit
    mode: OnboardRateMode

    def __post_init__(self):
        object.__setattr__(self, "mode", OnboardRateMode(self.mode))

    @property
    def navigation(self) -> bool:
        return self.mode is not OnboardRateMode.CONSTANT

    def _frame_rate(self, t: np.ndarray) -> np.ndarray:
        """The frame rate of a trajectory at many times: exact at knots every :data:`RATE_KNOT_S` over their span and
        a cubic spline between (the rate varies over the orbit's period: 5e-15 rad/s from the exact, measured in
        ``tests/test_real_earth.py``), where the times are denser than the knots; exact otherwise."""
        lo, hi = float(np.min(t, initial=0.0)), float(np.max(t, initial=0.0))
        n_knots = math.ceil((hi - lo) / RATE_KNOT_S) + 1
        if t.size < 4 * n_knots or n_knots < 4:
            return self.orbit.frame_rate_rad_s(t)
        from scipy.interpolate import CubicSpline

        knots = np.linspace(lo, hi, n_knots)
        return CubicSpline(knots, self.orbit.frame_rate_rad_s(knots), axis=0)(t)

    def offsets_rad_s(self, t_s: np.ndarray) -> np.ndarray:
        """``(..., 6)``: true and on-board orbital-frame rate offsets [rad/s] at ``t_s`` [s from the orbit's t = 0]."""
        t = np.asarray(t_s, dtype=float)
        out = np.zeros((*t.shape, 6))
        n = self.orbit.mean_motion_rad_s
        if self.orbit.keplerian:
            if self.orbit.circular:
                return out
            out[..., 2] = -(self.orbit.rate_rad_s(t) - n)
        else:
            out[..., :3] = self._frame_rate(t)
            out[..., 2] += n
        if self.mode is OnboardRateMode.NAVIGATION:
            out[..., 5] = out[..., 2]
        elif self.mode is OnboardRateMode.NAVIGATION_VECTOR:
            out[..., 3:] = out[..., :3]
        return out
