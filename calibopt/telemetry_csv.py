"""Telemetry CSV files (:func:`read_telemetry`, :func:`write_telemetry`).

Columns ``t_s``, ``psi_p_<unit>``, ``eps_<unit>``, ``mu_<unit>``, optional ``lam_<unit>``.

``<unit>`` is one of rad, deg, arcmin, arcsec. Times must be strictly increasing
(gaps are allowed); they are seconds, or ISO-8601 UTC time stamps (``2026-12-14T10:00:00.25Z``;
read as seconds since the first row). Empty cells and cells reading ``nan`` are missing
samples: those rows are dropped and counted, except that a row missing one of ``eps``, ``mu`` with ``lam`` recorded
is completed by eq. (9) (the loop used those very signals; :func:`recover_from_lam`), and a row with one of ``eps``,
``mu`` still missing keeps the other (:class:`PartialRows`: the lsq estimator uses it). Anything else that is not
a number is an error naming the row (the file's line number) and column. Stops are found from ``psi_p``:
runs of at least two consecutive samples with the same program yaw.

Telemetry as a ground segment writes it: ``columns`` maps calibopt's signals to the file's
column names (``{"t_s": "time_s", "psi_p": "yaw_deg", "eps": "roll_arcsec"}``; the unit comes
from the file column's suffix, from a suffix on the signal (``eps_arcsec: roll``), or from
``units`` (one angle unit for every column without a suffix, or one per signal)), and
``time_tolerance_s`` snaps time stamps jittered around the loop's sample grid onto it
(beyond the tolerance the worst row is named).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from calibopt.errors import TelemetryError
from calibopt.telemetry import PartialRows, Telemetry
from calibopt.timescales import TIME_SCALES, absolute_seconds, is_iso, scale_of_column, shift_epoch
from calibopt.units import ANGLE_UNITS

#: calibopt's angle signals (a column ``<signal>_<unit>``).
SIGNALS = ("psi_p", "eps", "mu", "lam")
_NAN_TOKENS = {"nan", "NaN", "NAN"}
#: Units of the time column, as factors to s.
TIME_UNITS: dict[str, float] = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "min": 60.0}
_MISSING_TOKENS = _NAN_TOKENS | {"", "NA", "N/A", "null", "NULL", "None"}


def _split_unit(name: str, units: dict[str, float]) -> tuple[str, str | None]:
    """``("eps", "arcsec")`` for ``eps_arcsec``; ``(name, None)`` without a known unit suffix."""
    for u in sorted(units, key=len, reverse=True):
        if name.endswith("_" + u) and len(name) > len(u) + 1:
            return name[: -len(u) - 1], u
    return name, None


def parse_mapping(text: str | dict | None, what: str) -> dict[str, str]:
    """``a=b,c=d`` (or a mapping) as a dict of text; errors name ``what``."""
    if text is None:
        return {}
    if isinstance(text, dict):
        items = list(text.items())
        for k, v in items:
            if not isinstance(k, str) or not isinstance(v, str):
                raise TelemetryError(f"{what}: {k!r}: {v!r} is not a name mapped to a name (both text, e.g. "
                                     "{'eps': 'roll_arcsec'})")
    else:
        items = []
        for part in str(text).split(","):
            if not part.strip():
                continue
            if "=" not in part:
                raise TelemetryError(f"{what}: {part.strip()!r} is not NAME=VALUE (write e.g. "
                                     "t_s=time_s,psi_p=yaw_deg,eps=roll_arcsec,mu=pitch_arcsec)")
            k, v = part.split("=", 1)
            items.append((k, v))
    out = {}
    for k, v in items:
        k, v = str(k).strip(), str(v).strip()
        if not k or not v:
            raise TelemetryError(f"{what}: empty name in {k!r}={v!r}")
        if k in out:
            raise TelemetryError(f"{what}: {k} is given twice ({k}={out[k]} and {k}={v}); keep one")
        out[k] = v
    return out


def _signal_of(name: str) -> tuple[str, str | None] | None:
    """The calibopt signal a mapping key names (with its unit suffix, if any), or None."""
    if name in ("t", "t_s", "time"):
        return "t_s", None
    base, unit = _split_unit(name, {**ANGLE_UNITS, **TIME_UNITS})
    if base == "t":
        return ("t_s", unit) if unit in TIME_UNITS else None
    if base in SIGNALS and (unit is None or unit in ANGLE_UNITS):
        return base, unit
    return None


def _resolve_columns(df_cols: list[str], columns: dict[str, str], units: dict[str, str], p: Path
                     ) -> dict[str, tuple[str, str | None]]:
    """``signal -> (file column, unit or None)`` for every signal found."""
    found: dict[str, tuple[str, str | None]] = {}
    for key, col in columns.items():
        sig = _signal_of(key)
        if sig is None and _signal_of(col) is not None:  # written the other way round: file_column=signal
            key, col = col, key
            sig = _signal_of(key)
        if sig is None:
            raise TelemetryError(f"--columns / telemetry.columns: {key!r} is not a calibopt signal "
                                 "(map t_s, psi_p, eps, mu or lam to the file's column names)")
        if col not in df_cols:
            raise TelemetryError(f"{p}: --columns / telemetry.columns maps {key} to column {col!r}, which the file "
                                 f"does not have; columns found: {', '.join(df_cols)}")
        base, unit = sig
        if base in found:
            raise TelemetryError(f"--columns / telemetry.columns: {base} is mapped twice; keep one")
        taken = [b for b, (c, _) in found.items() if c == col]
        if taken:
            raise TelemetryError(f"--columns / telemetry.columns: column {col!r} is mapped to both {taken[0]} and "
                                 f"{base}; one file column is one signal (map {base} to its own column)")
        if unit is None:
            _, unit = _split_unit(col, TIME_UNITS if base == "t_s" else ANGLE_UNITS)
        found[base] = (col, unit)
    mapped = {c for c, _ in found.values()}
    split = {c: _split_unit(c, ANGLE_UNITS) for c in df_cols}
    for base in ("t_s", *SIGNALS):
        if base in found:
            continue
        if base == "t_s":
            for c in ("t_s", "t_utc", "time_utc", "utc", "t_tai", "time_tai", "tai", "t_gps", "time_gps", "gps",
                      "t_gps_s"):
                if c in df_cols and c not in mapped:
                    found["t_s"] = (c, "s" if c in ("t_s", "t_gps_s") else None)
                    break
            continue
        hits = [c for c in df_cols if c not in mapped and split[c][0] == base and split[c][1] is not None]
        if not hits and base in df_cols and base not in mapped:
            hits = [base]
        if len(hits) > 1:
            raise TelemetryError(f"column {base}: given in several units ({', '.join(hits)}); keep one")
        if hits:
            found[base] = (hits[0], split[hits[0]][1])
    if "t_s" not in found:
        raise TelemetryError(f"{p}: missing column t_s (time in seconds, or ISO-8601 UTC in t_utc); columns found: "
                             f"{', '.join(df_cols)} (map another name with --columns t_s=<column>)")
    for base in ("psi_p", "eps", "mu"):
        if base not in found:
            # a ground segment's names (yaw / roll / pitch): say which mapping they most likely mean
            guess = {b: next((c for c in df_cols if c.lower().startswith(w)), None)
                     for b, w in (("psi_p", "yaw"), ("eps", "roll"), ("mu", "pitch"))}
            hint = ("these look like a ground segment's columns: --columns "
                    + ",".join(f"{b}={c}" for b, c in guess.items() if c and b not in found)
                    if any(c and b not in found for b, c in guess.items()) else
                    f"map another name with --columns {base}=<column>")
            raise TelemetryError(f"{p}: missing column {base}_<unit> (calibopt expects t_s, psi_p_<angle>, "
                                 f"eps_<angle>, mu_<angle> and optionally lam_<angle>, unit one of "
                                 f"{', '.join(ANGLE_UNITS)}); columns found: {', '.join(df_cols)} ({hint})")
    default_unit = units.get("*")
    for base, (col, unit) in list(found.items()):
        if base == "t_s":
            continue
        u = unit or units.get(base) or default_unit
        if u is None:
            raise TelemetryError(f"{p}: column {col} ({base}) has no unit suffix; name it {base}_<unit> or give "
                                 f"--units {base}=<unit> (one of {', '.join(ANGLE_UNITS)})")
        found[base] = (col, u)  # a suffix is an angle unit by construction, and _units checked the rest
    return found


def _units(units: str | dict | None) -> dict[str, str]:
    """``--units deg`` (every angle column without a suffix) or ``eps=arcsec,mu=arcsec``."""
    if units is None:
        return {}
    if isinstance(units, str) and "=" not in units:
        u = units.strip()
        if u not in ANGLE_UNITS:
            raise TelemetryError(f"--units / telemetry.units: {u!r} is not an angle unit "
                                 f"(one of {', '.join(ANGLE_UNITS)}, or eps=arcsec,mu=arcsec)")
        return {"*": u}
    out = parse_mapping(units, "--units / telemetry.units")
    for k, u in out.items():
        if k not in SIGNALS:
            raise TelemetryError(f"--units / telemetry.units: {k!r} is not an angle signal "
                                 f"(one of {', '.join(SIGNALS)})")
        if u not in ANGLE_UNITS:
            raise TelemetryError(f"--units / telemetry.units: {k}={u!r} is not an angle unit "
                                 f"(one of {', '.join(ANGLE_UNITS)})")
    return out


def snap_to_grid(t_s: np.ndarray, tolerance_s: float, sample_period_s: float | None, where: str
                 ) -> tuple[np.ndarray, float]:
    """Time stamps jittered around a regular grid put on it: ``(snapped, largest shift [s])``.

    The grid is ``t0 + k T``: ``T`` the sample period (given, or the median spacing refined by
    least squares over the rows), ``t0`` the median phase of the rows. A row further than
    ``tolerance_s`` from the grid is an error naming it.
    """
    if t_s.size < 2:
        return t_s, 0.0
    T = float(sample_period_s) if sample_period_s else float(np.median(np.diff(t_s)))
    if not T > 0:
        raise TelemetryError(f"{where}: cannot find the sample grid (median time step {T:g} s)")
    if tolerance_s >= T / 2:
        raise TelemetryError(f"--time-tolerance {tolerance_s:g} s is not below half the sample period "
                             f"({T:g} s): rows could snap to the wrong sample; give a smaller tolerance")
    k = np.rint((t_s - t_s[0]) / T)
    if not sample_period_s and k[-1] > 0:  # refine the period over the whole record
        T = float(np.polyfit(k, t_s, 1)[0])
        k = np.rint((t_s - t_s[0]) / T)
    t0 = float(np.median(t_s - k * T))
    snapped = t0 + k * T
    off = np.abs(t_s - snapped)
    i = int(np.argmax(off))
    if off[i] > tolerance_s:
        n_bad = int((off > tolerance_s).sum())
        raise TelemetryError(f"{where}: {n_bad} row(s) are more than --time-tolerance {tolerance_s:g} s from the "
                             f"{T:.6g} s sample grid; the worst, t_s = {t_s[i]:.6f}, is {off[i]:.3g} s off "
                             "(raise the tolerance if that is jitter, or resample the telemetry)")
    if np.any(np.diff(k) <= 0):
        j = int(np.flatnonzero(np.diff(k) <= 0)[0]) + 1
        raise TelemetryError(f"{where}: t_s = {t_s[j]:.6f} snaps onto the same sample as the row before "
                             "(two rows within one sample period; remove the repeated sample)")
    return snapped, float(off.max())


def _scaled(key: str, num: np.ndarray, unit: str | None) -> np.ndarray:
    return num * (TIME_UNITS[unit] if key == "t_s" else ANGLE_UNITS[unit]) if unit else num


#: pandas 3 parses floats exactly by default; pandas 2 does with the round-trip parser
_EXACT_FLOATS = {} if int(pd.__version__.split(".")[0]) >= 3 else {"float_precision": "round_trip"}


def _read_numeric(p: Path, cols: dict[str, tuple[str, str | None]]):
    """The signals' columns read straight as numbers (pandas' C parser; pandas 3 converts exactly, tested): a
    1,000,000-row file costs its arrays, not a Python string per cell. None when any cell is unusual (not a
    number, not finite, an ISO time, a signal out of range): :func:`_read_checked` then reads the file again
    cell by cell and names the row and the fix."""
    wanted = {col for col, _ in cols.values()}
    try:
        df = pd.read_csv(p, usecols=lambda c: c.strip() in wanted, dtype=float, na_values=sorted(_MISSING_TOKENS),
                         keep_default_na=False, skipinitialspace=True, **_EXACT_FLOATS)
    except (ValueError, TypeError, OverflowError, pd.errors.ParserError, UnicodeDecodeError):
        return None
    df.columns = [c.strip() for c in df.columns]
    if sorted(df.columns) != sorted(wanted) or df.columns.duplicated().any():
        return None
    values: dict[str, np.ndarray] = {}
    nan_rows = np.zeros(len(df), dtype=bool)
    for key, (col, unit) in cols.items():
        num = df[col].to_numpy(dtype=float)
        if np.isinf(num).any():
            return None
        nan_rows |= np.isnan(num)
        values[key] = _scaled(key, num, unit)
        if key in ("eps", "mu", "lam") and np.any(np.abs(values[key]) > np.pi / 2):
            return None
    return values, nan_rows


def _read_checked(p: Path, cols: dict[str, tuple[str, str | None]]):
    """Every cell as text, checked one by one (the reader behind the errors of :func:`read_telemetry`)."""
    try:
        df = pd.read_csv(p, dtype=str, keep_default_na=False, skipinitialspace=True)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise TelemetryError(f"{p}: not a readable CSV ({str(exc).splitlines()[0]})") from None
    df.columns = [c.strip() for c in df.columns]
    values: dict[str, np.ndarray] = {}
    nan_rows = np.zeros(len(df), dtype=bool)
    for key, (col, unit) in cols.items():
        raw = df[col].str.strip()
        is_nan = raw.isin(_MISSING_TOKENS).to_numpy()
        num = pd.to_numeric(raw.where(~is_nan, "nan"), errors="coerce").to_numpy(dtype=float)
        bad = np.flatnonzero(np.isnan(num) & ~is_nan)
        if key == "t_s" and bad.size and is_iso(raw.iloc[bad[0]]):
            num, bad = absolute_seconds(raw, is_nan, col, p, "utc")[0], np.array([], dtype=int)
            unit = "s"
        if bad.size:
            r = bad[0]
            raise TelemetryError(f"{p}: row {r + 2}, column {col}: {df[col].iloc[r]!r} is not a number "
                                 "(write a number, or leave the cell empty for a missing sample)")
        inf = np.flatnonzero(np.isinf(num))
        if inf.size:
            r = inf[0]
            raise TelemetryError(f"{p}: row {r + 2}, column {col}: {df[col].iloc[r]!r} is not finite "
                                 "(write a number, or leave the cell empty for a missing sample)")
        nan_rows |= is_nan
        values[key] = _scaled(key, num, unit)
        if key in ("eps", "mu", "lam"):
            big = np.flatnonzero(np.abs(values[key]) > np.pi / 2)
            if big.size:
                r = big[0]
                raise TelemetryError(f"{p}: row {r + 2}, column {col}: {df[col].iloc[r]} is not a correction signal "
                                     "of the gyrocompass (|value| > 90 deg; check the unit suffix of the column)")
    return values, nan_rows


#: A missing ``eps`` (``mu``) is recovered from ``lam`` only where ``|cos psi_p|`` (``|sin psi_p|``) is at least this:
#: the rounding of the file's digits grows by its inverse.
RECOVER_MIN_FACTOR = 0.1


def recover_from_lam(values: dict[str, np.ndarray]) -> int:
    """Fill, in place, the one missing signal of a row from the two others by eq. (9), ``lam = eps cos psi_p +
    mu sin psi_p``: the loop was driven by the very ``eps``, ``mu`` the recorded ``lam`` was made of, so the filled
    value is the one the loop used (exact to the file's rounding), and the row counts as a whole sample (its loop input
    known) instead of a gap. Returns the number of rows filled."""
    psi, eps, mu, lam = (values[k] for k in ("psi_p", "eps", "mu", "lam"))
    ok = ~np.isnan(values["t_s"]) & ~np.isnan(psi)
    c, s_ = np.cos(psi), np.sin(psi)
    with np.errstate(invalid="ignore", divide="ignore"):
        e = ok & np.isnan(eps) & ~np.isnan(mu) & ~np.isnan(lam) & (np.abs(c) >= RECOVER_MIN_FACTOR)
        eps[e] = (lam[e] - mu[e] * s_[e]) / c[e]
        m = ok & np.isnan(mu) & ~np.isnan(eps) & ~np.isnan(lam) & (np.abs(s_) >= RECOVER_MIN_FACTOR)
        mu[m] = (lam[m] - eps[m] * c[m]) / s_[m]
        lm = ok & np.isnan(lam) & ~np.isnan(eps) & ~np.isnan(mu)
        lam[lm] = eps[lm] * c[lm] + mu[lm] * s_[lm]
    return int(e.sum() + m.sum() + lm.sum())


def read_telemetry(path: str | Path, columns: str | dict | None = None, units: str | dict | None = None,
                   time_tolerance_s: float | None = None, sample_period_s: float | None = None,
                   time_scale: str | None = None) -> Telemetry:
    """Read and check a telemetry CSV (raises :class:`TelemetryError` with the row and fix).

    ``columns``, ``units``: see the module docstring; ``time_tolerance_s``: snap jittered time
    stamps onto the sample grid (of ``sample_period_s`` when given, else found from the rows);
    ``time_scale``: ``utc``, ``tai`` or ``gps`` for absolute time stamps (default: from the time column's name,
    ``t_utc`` / ``t_tai`` / ``t_gps``; ISO stamps in a column of another name are UTC).
    """
    if time_scale is not None and time_scale not in TIME_SCALES:
        raise TelemetryError(f"--time-scale / telemetry.time_scale: {time_scale!r} is not one of "
                             f"{', '.join(TIME_SCALES)}")
    p = Path(path)
    if not p.is_file():
        raise TelemetryError(f"{p}: file not found (check the path)")
    try:
        header = [c.strip() for c in pd.read_csv(p, nrows=0, dtype=str, skipinitialspace=True).columns]
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise TelemetryError(f"{p}: not a readable CSV ({str(exc).splitlines()[0]})") from None
    if "phase" in header and any(c.startswith(("roll_", "yaw_", "pitch_")) for c in header):
        raise TelemetryError(f"{p}: this looks like calibopt's timeseries.csv (decimated flight record with "
                             "phase/attitude columns), not telemetry; give a telemetry_pass<k>.csv")
    cols = _resolve_columns(header, parse_mapping(columns, "--columns / telemetry.columns"), _units(units), p)
    t_col = cols["t_s"][0]
    scale = time_scale or scale_of_column(t_col)
    epoch = None
    if scale is None:  # ISO stamps in a column of another name are UTC (the first rows tell)
        first = next((v for v in _text_column(p, t_col, nrows=50) if v not in _MISSING_TOKENS), None)
        if first is not None and pd.isna(pd.to_numeric(first, errors="coerce")) and is_iso(first):
            scale = "utc"
    if scale is not None:  # absolute time stamps: SI seconds from the first, and its instant
        raw = _text_column(p, t_col)
        t_abs, epoch = absolute_seconds(raw, raw.isin(_MISSING_TOKENS).to_numpy(), t_col, p, scale)
        rest = {k: v for k, v in cols.items() if k != "t_s"}
        fast = _read_numeric(p, rest)
        values, nan_rows = fast if fast is not None else _read_checked(p, rest)
        values["t_s"] = t_abs
        nan_rows = nan_rows | np.isnan(t_abs)
    else:
        fast = _read_numeric(p, cols)
        values, nan_rows = fast if fast is not None else _read_checked(p, cols)
    n_recovered = 0
    if "lam" in values:
        n_recovered = recover_from_lam(values)
        nan_rows = np.any([np.isnan(v) for v in values.values()], axis=0)
    keep = ~nan_rows
    # rows that keep one reading: time and yaw known, one of eps / mu recorded, inside the whole samples' span
    one = ~np.isnan(values["t_s"]) & ~np.isnan(values["psi_p"]) & (np.isnan(values["eps"]) != np.isnan(values["mu"]))
    # rows with the program yaw but neither reading (the Earth sensor blind, the yaw still commanded): the program
    # between the samples only
    prog_only = (~np.isnan(values["t_s"]) & ~np.isnan(values["psi_p"]) & np.isnan(values["eps"])
                 & np.isnan(values["mu"]))
    kept = np.flatnonzero(keep)
    if kept.size:
        one[:kept[0]] = one[kept[-1] + 1:] = False
        prog_only[:kept[0]] = prog_only[kept[-1] + 1:] = False
    used = keep | one | prog_only
    t = values["t_s"][used]
    if int(keep.sum()) < 2:
        raise TelemetryError(f"{p}: fewer than 2 usable samples (record more telemetry)")
    dt = np.diff(t)
    if np.any(dt <= 0):
        i = int(np.flatnonzero(dt <= 0)[0]) + 1
        row = int(np.flatnonzero(used)[i]) + 2
        what = "duplicated" if dt[i - 1] == 0 else "earlier than the row before"
        raise TelemetryError(f"{p}: row {row}: time t_s = {t[i]:g} is {what} (times must be strictly increasing; "
                             "sort the file and remove repeated samples)")
    if epoch is not None and t[0] != 0.0:  # the first row was dropped: the epoch is the first kept row's
        epoch, t = shift_epoch(epoch, float(t[0])), t - t[0]
    snapped = 0.0
    if time_tolerance_s is not None:
        if not (isinstance(time_tolerance_s, (int, float)) and time_tolerance_s >= 0):
            raise TelemetryError(f"--time-tolerance must be a number of seconds >= 0, got {time_tolerance_s!r}")
        t, snapped = snap_to_grid(t, float(time_tolerance_s), sample_period_s, str(p))
    whole = keep[used]
    psi, eps, mu = (values[k][keep] for k in ("psi_p", "eps", "mu"))
    lam_recorded = "lam" in values
    lam = values["lam"][keep] if lam_recorded else eps * np.cos(psi) + mu * np.sin(psi)  # eq. (9)
    partial = None
    if one.any():
        partial = PartialRows(t[one[used]], *(values[k][one] for k in ("psi_p", "eps", "mu")))
    program = (t[prog_only[used]], values["psi_p"][prog_only]) if prog_only.any() else None
    return Telemetry(t[whole], psi, eps, mu, lam, int(nan_rows.sum() - one.sum()), lam_recorded, snapped,
                     n_recovered=n_recovered, epoch_utc=epoch, time_scale=scale, partial=partial,
                     program_samples=program)


def _text_column(p: Path, col: str, nrows: int | None = None) -> pd.Series:
    return pd.read_csv(p, usecols=lambda c: c.strip() == col, dtype=str, keep_default_na=False,
                       skipinitialspace=True, nrows=nrows).iloc[:, 0].str.strip()


def write_telemetry(path: Path, t_s: np.ndarray, psi_p_rad: np.ndarray, eps_rad: np.ndarray,
                    mu_rad: np.ndarray, lam_rad: np.ndarray) -> None:
    """Write telemetry in rad with full precision (the format :func:`read_telemetry` reads)."""
    pd.DataFrame({"t_s": t_s, "psi_p_rad": psi_p_rad, "eps_rad": eps_rad, "mu_rad": mu_rad,
                  "lam_rad": lam_rad}).to_csv(path, index=False, float_format="%.17g")
