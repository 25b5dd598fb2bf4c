"""Time: absolute instants in UTC, TAI and GPS time stamps, written and read as ISO 8601 (the one home of time
formats). calibopt works in SI seconds from a record's first instant; leap seconds come from ``astropy.time``."""

from __future__ import annotations

from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pandas as pd

from calibopt.errors import TelemetryError


def parse_utc(text: str, what: str = "the time") -> datetime:
    """An ISO 8601 UTC time (``2026-12-18T09:30:00Z``; a time without a zone is UTC)."""
    try:
        d = datetime.fromisoformat(str(text).strip().replace("Z", "+00:00"))
    except ValueError:
        raise ValueError(f"{what} {text!r} is not an ISO 8601 time (e.g. 2026-12-18T09:30:00Z)") from None
    return d.replace(tzinfo=timezone.utc) if d.tzinfo is None else d.astimezone(timezone.utc)


def utc_text(t: datetime) -> str:
    """ISO 8601 UTC with milliseconds and a ``Z`` (``2026-12-18T10:00:00.250Z``)."""
    return t.astimezone(timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"


#: Time scales of absolute time stamps (``--time-scale``, ``telemetry.time_scale``, or the column name's suffix).
TIME_SCALES = ("utc", "tai", "gps")
#: GPS time runs 19 s behind TAI (no leap seconds since 1980-01-06).
GPS_BEHIND_TAI_S = 19.0


def scale_of_column(name: str) -> str | None:
    """``utc`` / ``tai`` / ``gps`` for a time column named ``t_utc``, ``time_tai``, ``gps``, ``t_gps_s``, ...; else
    None."""
    n = name.strip().lower()
    for sc in TIME_SCALES:
        if n in (sc, f"t_{sc}", f"time_{sc}", f"t_{sc}_s", f"time_{sc}_s") or n.endswith("_" + sc):
            return sc
    return None


def epoch_text(t) -> str:
    return t.utc.isot + "Z"


def absolute_seconds(raw: pd.Series, missing: np.ndarray, col: str, p: Path, scale: str
                     ) -> tuple[np.ndarray, str | None]:
    """ISO-8601 time stamps in ``scale`` (UTC, TAI or GPS; or GPS seconds since 1980-01-06 as numbers) as SI
    seconds since the first one (missing cells NaN) and the first one's instant in UTC. Leap seconds from
    ``astropy.time`` (its bundled IERS table): a UTC span across one counts it, TAI and GPS have none.
    ``missing``: the cells that hold no time (their seconds are NaN)."""
    from astropy.time import Time, TimeDelta

    if not (~missing).any():
        return np.full(len(raw), np.nan), None
    vals = raw[~missing]
    numeric = pd.to_numeric(vals, errors="coerce")
    if numeric.notna().all():
        if scale != "gps":
            raise TelemetryError(f"{p}: column {col}: numbers in the {scale.upper()} scale are ambiguous; give ISO "
                                 "8601 time stamps, GPS seconds since 1980-01-06 (--time-scale gps), or relative "
                                 "seconds (t_s)")
        num = numeric.to_numpy(dtype=float)
        sec = np.full(len(raw), np.nan)
        sec[~missing] = num - num[0]
        return sec, epoch_text(Time(num[0], format="gps"))
    text = vals.str.replace("Z", "", regex=False).str.replace("z", "", regex=False)
    sec = np.full(len(raw), np.nan)
    try:
        ts = pd.to_datetime(text, format="ISO8601")
        if getattr(ts.dt, "tz", None) is not None:
            ts = ts.dt.tz_convert("UTC").dt.tz_localize(None)
        naive = (ts - ts.iloc[0]).dt.total_seconds().to_numpy(dtype=float)
        first, last = ts.iloc[0].isoformat(), ts.iloc[-1].isoformat()
    except (ValueError, TypeError, OverflowError):
        naive = None  # e.g. a leap second 23:59:60, which pandas cannot hold: astropy reads every stamp
        first = last = None
    try:
        if naive is None:
            t_all = Time(list(text), format="isot", scale="utc" if scale == "utc" else "tai")
            sec[~missing] = (t_all - t_all[0]).sec
            t0 = t_all[0]
        else:
            t0 = Time(first, format="isot", scale="utc" if scale == "utc" else "tai")
            sec[~missing] = naive
            if scale == "utc":  # a leap second inside the span: the stamps' differences are short by it
                t1 = Time(last, format="isot", scale="utc")
                if abs((t1 - t0).sec - naive[-1]) > 1e-6:
                    t_all = Time(list(ts.dt.strftime("%Y-%m-%dT%H:%M:%S.%f")), format="isot", scale="utc")
                    sec[~missing] = (t_all - t_all[0]).sec
    except ValueError as exc:
        bad = next((i for i, v in enumerate(raw) if not missing[i] and not is_iso(v)), 0)
        raise TelemetryError(f"{p}: row {bad + 2}, column {col}: {raw.iloc[bad]!r} is neither seconds nor an "
                             f"ISO-8601 {scale.upper()} time ({str(exc).splitlines()[0][:80]})") from None
    if scale == "gps":
        t0 = t0 + TimeDelta(GPS_BEHIND_TAI_S, format="sec")
    return sec, epoch_text(t0)


def is_iso(v: str) -> bool:
    try:
        pd.Timestamp(v)
    except (ValueError, TypeError):
        return False
    return True


def si_seconds(t0: datetime, t1: datetime) -> float:
    """SI seconds from ``t0`` to ``t1`` (UTC instants; a leap second between them counts, ``astropy.time``)."""
    from astropy.time import Time

    a, b = (Time(t.astimezone(timezone.utc).replace(tzinfo=None), scale="utc") for t in (t0, t1))
    return float((b - a).to_value("s"))


def shift_epoch(epoch_utc: str, seconds: float) -> str:
    """``epoch_utc`` plus ``seconds`` (SI), as ISO 8601 UTC."""
    from astropy.time import Time, TimeDelta

    return epoch_text(Time(epoch_utc.rstrip("Z"), format="isot", scale="utc") + TimeDelta(seconds, format="sec"))
