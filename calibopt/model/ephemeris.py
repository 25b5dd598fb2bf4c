"""Where the spacecraft is: trajectories the orbital frame is built from (J2 propagation, SGP4, ephemeris files).

A *path* gives the inertial position ``r`` [km], velocity ``v`` [km/s] and gravity acceleration ``a`` [km/s^2]
at any time ``t_s`` [s from the orbit's t = 0] of its span (``state_km(t_s) -> (r, v, a)``, each ``(..., 3)``);
:func:`calibopt.model.j2.frame_rate_rad_s` turns them into the orbital frame's angular velocity. Three kinds:

* :class:`J2Path`: osculating elements at t = 0 integrated with point-mass + J2 gravity (RK4 in inertial axes,
  10 s steps, knots every 20 s, extended on demand either side of t = 0), read between knots by cubic Hermite
  interpolation of ``r`` (with ``v``) and of ``v`` (with ``a``): 4 mm and 5e-9 km/s on a LEO orbit.
* :class:`Sgp4Path`: a TLE or an OMM propagated by SGP4 (the ``sgp4`` library, TEME axes), evaluated at every
  requested time; ``a`` is point-mass + J2 gravity at the SGP4 position (the out-of-plane acceleration that turns
  the frame about the vertical; SGP4's J3/J4 and drag terms move it by well under 1 %, ``tests/test_j2.py``).
* :class:`HermitePath` from an ephemeris: CSV ``t_s,x_m,y_m,z_m,vx_m_s,vy_m_s,vz_m_s`` (metres, inertial axes) or
  a CCSDS OEM (KVN or XML, read with the ``oem`` library), interpolated as above with ``a`` the J2 gravity at each
  sample; the span is the ephemeris's own, and a record outside it is an error.

Gravity: :func:`calibopt.model.j2.acceleration` (z along the Earth's axis: the inertial frame of an ephemeris
should be an Earth-centred one, GCRF/EME2000/TEME; their axes differ by well under a degree).
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, field
from datetime import datetime, timedelta, timezone

import numpy as np

from calibopt.model.j2 import J2_EARTH, acceleration, rk4_step

#: Columns of an ephemeris CSV (SI: s, m, m/s).
EPHEMERIS_COLUMNS = ("t_s", "x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s")
#: A time outside a path's span by less than this [s] is taken as inside it (the telemetry clock's rounding).
SPAN_TOLERANCE_S = 1e-6
_J2000 = datetime(2000, 1, 1, 12, tzinfo=timezone.utc)


def _hermite(t: np.ndarray, tk: np.ndarray, p: np.ndarray, dp: np.ndarray) -> np.ndarray:
    """Cubic Hermite interpolation of ``p`` (with its derivative ``dp`` at the knots ``tk``) at ``t``."""
    k = np.clip(np.searchsorted(tk, t, side="right") - 1, 0, tk.size - 2)
    h = (tk[k + 1] - tk[k])[..., None]
    tau = ((t - tk[k])[..., None]) / h
    t2, t3 = tau * tau, tau * tau * tau
    return ((2 * t3 - 3 * t2 + 1) * p[k] + (t3 - 2 * t2 + tau) * h * dp[k]
            + (-2 * t3 + 3 * t2) * p[k + 1] + (t3 - t2) * h * dp[k + 1])


@dataclass(eq=False)
class HermitePath:
    """A trajectory sampled at increasing times ``t_s`` (``r_km``, ``v_km_s``, ``(N, 3)``), interpolated between
    them (module docstring); ``a`` is the J2 gravity at each position."""

    t_s: np.ndarray
    r_km: np.ndarray
    v_km_s: np.ndarray
    source: str = "ephemeris"
    j2: float = J2_EARTH
    a_km_s2: np.ndarray = field(init=False)
    #: the inertial frame of the samples (an OEM's REF_FRAME), None when not known
    frame: str | None = field(default=None, init=False)

    def __post_init__(self):
        self.t_s = np.asarray(self.t_s, dtype=float)
        self.r_km = np.asarray(self.r_km, dtype=float).reshape(-1, 3)
        self.v_km_s = np.asarray(self.v_km_s, dtype=float).reshape(-1, 3)
        if self.t_s.size < 2 or self.r_km.shape[0] != self.t_s.size or self.v_km_s.shape[0] != self.t_s.size:
            raise ValueError("an ephemeris needs at least two samples of t, position and velocity")
        if not (np.isfinite(self.t_s).all() and np.isfinite(self.r_km).all() and np.isfinite(self.v_km_s).all()):
            raise ValueError("the ephemeris holds a value that is not a finite number")
        if np.any(np.diff(self.t_s) <= 0):
            k = int(np.argmax(np.diff(self.t_s) <= 0))
            raise ValueError(f"the ephemeris times are not increasing (sample {k + 2}: t = {self.t_s[k + 1]:g} s "
                             f"after {self.t_s[k]:g} s)")
        radius = np.linalg.norm(self.r_km, axis=1)
        if np.any(radius < 6000.0) or np.any(radius > 1e6):
            raise ValueError(f"the positions are {radius.min():.4g} to {radius.max():.4g} km from the Earth's "
                             "centre: not an Earth orbit in km (an ephemeris CSV is in metres)")
        self.a_km_s2 = acceleration(self.r_km, self.j2)

    @property
    def span_s(self) -> tuple[float, float]:
        return float(self.t_s[0]), float(self.t_s[-1])

    def check_covers(self, t_lo_s: float, t_hi_s: float) -> None:
        """Raise ``ValueError`` unless the path covers ``[t_lo, t_hi]``."""
        a, b = self.span_s
        if t_lo_s < a - SPAN_TOLERANCE_S or t_hi_s > b + SPAN_TOLERANCE_S:
            raise ValueError(f"the ephemeris covers t = {a:g} to {b:g} s, the record {t_lo_s:g} to {t_hi_s:g} s")

    def state_km(self, t_s: np.ndarray | float):
        t = np.asarray(t_s, dtype=float)
        self.check_covers(float(np.min(t, initial=self.t_s[0])), float(np.max(t, initial=self.t_s[0])))
        r = _hermite(t, self.t_s, self.r_km, self.v_km_s)
        v = _hermite(t, self.t_s, self.v_km_s, self.a_km_s2)
        return r, v, acceleration(r, self.j2)

    def describe(self) -> str:
        a, b = self.span_s
        return f"{self.source}, {self.t_s.size} samples over t = {a:g} to {b:g} s"


class J2Path:
    """Osculating state ``(r0, v0)`` at t = 0 propagated with point-mass + J2 gravity (module docstring)."""

    #: knot spacing and RK4 step [s]
    KNOT_S = 20.0
    STEP_S = 10.0

    def __init__(self, r0_km: np.ndarray, v0_km_s: np.ndarray, j2: float = J2_EARTH):
        self.r0_km = np.asarray(r0_km, dtype=float)
        self.v0_km_s = np.asarray(v0_km_s, dtype=float)
        self.j2 = j2
        y0 = np.concatenate([self.r0_km, self.v0_km_s])
        self._fwd = [y0]  # knots at 0, +K, +2K, ...
        self._bwd = [y0]  # knots at 0, -K, -2K, ...
        self._arrays = None  # (n_lo, n_hi, tk, ys, ak) of the knots made so far

    def _extend(self, knots: list, n: int, sign: float) -> None:
        h = sign * self.STEP_S
        y = knots[-1]
        steps = round(self.KNOT_S / self.STEP_S)
        while len(knots) <= n:
            for _ in range(steps):
                y = rk4_step(y, h, self.j2)
            knots.append(y)

    def _knots(self, lo: float, hi: float):
        """The knot arrays covering ``[lo, hi]`` (made once, extended when a later call reaches further)."""
        n_hi, n_lo = max(1, math.ceil(hi / self.KNOT_S) + 1), max(1, math.ceil(-lo / self.KNOT_S) + 1)
        arr = self._arrays
        if arr is None or n_lo > arr[0] or n_hi > arr[1]:
            n_lo, n_hi = max(n_lo, arr[0] if arr else 0), max(n_hi, arr[1] if arr else 0)
            self._extend(self._fwd, n_hi, 1.0)
            self._extend(self._bwd, n_lo, -1.0)
            ys = np.array(self._bwd[n_lo:0:-1] + self._fwd[: n_hi + 1])
            tk = self.KNOT_S * np.arange(-n_lo, n_hi + 1, dtype=float)
            self._arrays = arr = (n_lo, n_hi, tk, ys, acceleration(ys[:, :3], self.j2))
        return arr[2:]

    def state_km(self, t_s: np.ndarray | float):
        t = np.asarray(t_s, dtype=float)
        if not np.isfinite(t).all():
            raise ValueError("the orbit is asked for at a time that is not a finite number")
        tk, ys, ak = self._knots(float(np.min(t, initial=0.0)), float(np.max(t, initial=0.0)))
        r = _hermite(t, tk, ys[:, :3], ys[:, 3:])
        v = _hermite(t, tk, ys[:, 3:], ak)
        return r, v, acceleration(r, self.j2)

    def describe(self) -> str:
        return "point-mass + J2 gravity, RK4 in inertial axes from the osculating elements at t = 0"


class Sgp4Path:
    """A TLE or OMM propagated by SGP4 (``sgp4`` library, TEME axes; module docstring); t = 0 at ``t0_utc``."""

    def __init__(self, satrec, t0_utc: datetime, label: str, j2: float = J2_EARTH):
        self.sat = satrec
        self.t0_utc = t0_utc
        self.label = label
        self.j2 = j2
        days = (t0_utc - _J2000).total_seconds() / 86400.0
        self._jd0 = 2451545.0 + math.floor(days)
        self._fr0 = days - math.floor(days)

    @property
    def epoch_utc(self) -> datetime:
        return satrec_epoch_utc(self.sat)

    def state_km(self, t_s: np.ndarray | float):
        t = np.asarray(t_s, dtype=float)
        flat = t.reshape(-1)
        if not np.isfinite(flat).all():
            raise ValueError("the orbit is asked for at a time that is not a finite number")
        fr = self._fr0 + flat / 86400.0
        err, r, v = self.sat.sgp4_array(np.full(flat.size, self._jd0), fr)
        if np.any(err):
            k = int(np.argmax(err != 0))
            raise ValueError(f"SGP4 fails at t = {flat[k]:g} s (error code {int(err[k])}: the elements do not hold "
                             "there, e.g. the orbit has decayed)")
        r = r.reshape(*t.shape, 3)
        return r, v.reshape(*t.shape, 3), acceleration(r, self.j2)

    def describe(self) -> str:
        return (f"SGP4 ({self.label}, epoch {self.epoch_utc.isoformat(timespec='seconds')}; t = 0 at "
                f"{self.t0_utc.isoformat(timespec='seconds')})").replace("+00:00", "Z")


def satrec_epoch_utc(sat) -> datetime:
    """The epoch of a ``sgp4`` ``Satrec`` as a UTC ``datetime``."""
    return _J2000 + timedelta(days=sat.jdsatepoch + sat.jdsatepochF - 2451545.0)


def satrec_from_tle(line1: str, line2: str):
    """A ``sgp4`` ``Satrec`` of a two-line element set (``ValueError`` with sgp4's explanation)."""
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
    _check_satrec(sat)
    return sat


def _check_satrec(sat) -> None:
    if sat.error:
        raise ValueError(f"sgp4 rejects the elements (error code {sat.error})")
    if not (math.isfinite(sat.no_kozai) and sat.no_kozai > 0):
        raise ValueError(f"the mean motion is {sat.no_kozai * 1440 / (2 * math.pi):g} rev/day (not an orbit)")


#: The OMM fields sgp4 needs (CCSDS 502.0-B-3, mean elements and TLE parameters).
OMM_FIELDS = ("EPOCH", "MEAN_MOTION", "ECCENTRICITY", "INCLINATION", "RA_OF_ASC_NODE", "ARG_OF_PERICENTER",
              "MEAN_ANOMALY", "NORAD_CAT_ID", "BSTAR", "MEAN_MOTION_DOT", "MEAN_MOTION_DDOT")
_OMM_DEFAULTS = {"CLASSIFICATION_TYPE": "U", "OBJECT_ID": "UNKNOWN", "EPHEMERIS_TYPE": "0",
                 "ELEMENT_SET_NO": "999", "REV_AT_EPOCH": "0"}


def read_omm(path: str) -> dict[str, str]:
    """The fields of the first element set of an OMM file: JSON (CelesTrak's, a record or a list of records),
    XML (CCSDS NDM/XML, read by ``sgp4.omm.parse_xml``), CSV (``sgp4.omm.parse_csv``) or KVN (``KEY = value``
    lines). Raises ``ValueError`` naming what is missing."""
    from sgp4 import omm

    with open(path, encoding="utf-8") as f:
        text = f.read()
    head = text.lstrip()[:1]
    try:
        if head in "[{" and head:
            data = json.loads(text)
            records = data if isinstance(data, list) else [data]
        elif head == "<":
            records = list(omm.parse_xml(io.StringIO(text)))
        elif "=" in text.split("\n", 1)[0] or "CCSDS_OMM_VERS" in text:
            rec: dict[str, str] = {}
            for line in text.splitlines():
                if "=" in line and not line.lstrip().startswith("COMMENT"):
                    k, v = line.split("=", 1)
                    rec[k.strip().upper()] = v.split("[")[0].strip()
            records = [rec]
        else:
            records = list(csv.DictReader(io.StringIO(text)))
    except (ValueError, SyntaxError, AttributeError) as exc:  # JSON / XML syntax
        raise ValueError(f"not an OMM in JSON, XML, CSV or KVN ({type(exc).__name__}: {exc})") from None
    if not records or not isinstance(records[0], dict):
        raise ValueError("holds no element set")
    rec = {str(k).upper(): ("" if v is None else str(v)) for k, v in records[0].items()}
    missing = [k for k in OMM_FIELDS if not rec.get(k)]
    if missing:
        raise ValueError(f"the element set has no {', '.join(missing)}")
    return rec


def satrec_from_omm(fields: dict[str, str]):
    """A ``sgp4`` ``Satrec`` of OMM fields (``sgp4.omm.initialize``)."""
    from sgp4 import omm
    from sgp4.api import Satrec

    rec = {**_OMM_DEFAULTS, **{k: v for k, v in fields.items() if v != ""}}
    epoch = rec["EPOCH"].replace("Z", "")
    if "." not in epoch:
        epoch += ".000000"
    rec["EPOCH"] = epoch
    if not rec["OBJECT_ID"][2:]:
        rec["OBJECT_ID"] = "UNKNOWN"
    sat = Satrec()
    try:
        omm.initialize(sat, rec)
    except (ValueError, KeyError, ArithmeticError) as exc:
        raise ValueError(f"sgp4 cannot read the element set ({type(exc).__name__}: {exc})") from None
    _check_satrec(sat)
    return sat


def read_ephemeris_csv(path: str) -> HermitePath:
    """An ephemeris CSV (:data:`EPHEMERIS_COLUMNS`, SI units) as a :class:`HermitePath` (km internally)."""
    import pandas as pd

    try:
        df = pd.read_csv(path, comment="#")
    except (ValueError, OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"cannot be read as CSV ({type(exc).__name__}: {exc})") from None
    cols = [str(c).strip() for c in df.columns]
    missing = [c for c in EPHEMERIS_COLUMNS if c not in cols]
    if missing:
        raise ValueError(f"has no column {', '.join(missing)} (columns: {', '.join(cols) or 'none'}; an ephemeris "
                         f"CSV has {','.join(EPHEMERIS_COLUMNS)})")
    df.columns = cols
    try:
        data = df[list(EPHEMERIS_COLUMNS)].to_numpy(dtype=float)
    except (ValueError, TypeError):
        raise ValueError("holds a value that is not a number") from None
    return HermitePath(data[:, 0], data[:, 1:4] / 1000.0, data[:, 4:7] / 1000.0, source=f"ephemeris {path}")


def read_oem(path: str, t0_utc: datetime | None = None) -> tuple[HermitePath, datetime]:
    """A CCSDS OEM (KVN or XML; the ``oem`` library) as a :class:`HermitePath`, t = 0 at ``t0_utc`` (default: the
    first state's epoch). Positions in km and velocities in km/s, as the OEM standard has them."""
    from oem import OrbitEphemerisMessage

    try:
        msg = OrbitEphemerisMessage.open(path)
    except Exception as exc:  # noqa: BLE001 - the library raises many kinds for a bad file
        raise ValueError(f"is not an OEM the oem library reads ({type(exc).__name__}: {exc})") from None
    states = list(msg.states)
    if len(states) < 2:
        raise ValueError("holds fewer than two states")
    centers = {str(s.center).upper() for s in states}
    if centers - {"EARTH"}:
        raise ValueError(f"is centred on {', '.join(sorted(centers))}, not the Earth")
    epochs = [s.epoch for s in states]
    start = epochs[0].utc.to_datetime(timezone=timezone.utc)
    t0 = t0_utc or start
    # SI seconds between epochs (astropy: a leap second inside the span counts), then the offset of t0
    t = np.array([(e - epochs[0]).sec for e in epochs]) + (start - t0).total_seconds()
    r = np.array([s.position for s in states], dtype=float)
    v = np.array([s.velocity for s in states], dtype=float)
    frames = {str(s.frame).upper() for s in states}
    out = HermitePath(t, r, v, source=f"OEM {path}")
    out.frame = frames.pop() if len(frames) == 1 else None
    return out, t0
