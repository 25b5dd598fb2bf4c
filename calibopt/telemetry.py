"""Telemetry CSV files: columns ``t_s``, ``psi_p_<unit>``, ``eps_<unit>``, ``mu_<unit>``, optional ``lam_<unit>``.

``<unit>`` is one of rad, deg, arcmin, arcsec. Times must be strictly increasing
(gaps are allowed). Cells reading ``nan`` are missing samples: those rows are
dropped and counted. Anything else that is not a number is an error naming the
row (the file's line number) and column. Stops are found from ``psi_p``: runs of
at least two consecutive samples with the same program yaw.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from calibopt.errors import TelemetryError
from calibopt.units import ANGLE_UNITS

#: Two consecutive samples belong to one stop if their program yaw differs by less [rad].
STOP_YAW_TOL_RAD = 1e-6
SIGNALS = ("psi_p", "eps", "mu", "lam")
_NAN_TOKENS = {"nan", "NaN", "NAN"}


@dataclass(frozen=True)
class Telemetry:
    """Telemetry in SI units (rad, s) after dropping missing samples."""

    t_s: np.ndarray
    psi_p_rad: np.ndarray
    eps_rad: np.ndarray
    mu_rad: np.ndarray
    lam_rad: np.ndarray
    n_dropped_nan: int
    lam_recorded: bool

    def stop_segments(self) -> list[tuple[int, int]]:
        """``[first, last)`` sample ranges where the program yaw is constant (>= 2 samples)."""
        same = np.abs(np.diff(self.psi_p_rad)) <= STOP_YAW_TOL_RAD
        out, start = [], 0
        for i, s in enumerate(np.append(same, False)):
            if not s:
                if i + 1 - start >= 2:
                    out.append((start, i + 1))
                start = i + 1
        return out


def _column(df: pd.DataFrame, base: str, required: bool) -> tuple[str, float] | None:
    found = [(c, ANGLE_UNITS[c[len(base) + 1:]]) for c in df.columns
             if c.startswith(base + "_") and c[len(base) + 1:] in ANGLE_UNITS]
    if len(found) > 1:
        raise TelemetryError(f"column {base}: given in several units ({', '.join(c for c, _ in found)}); keep one")
    if not found and required:
        raise TelemetryError(f"missing column {base}_<unit> (unit one of {', '.join(ANGLE_UNITS)}); "
                             f"columns found: {', '.join(df.columns)}")
    return found[0] if found else None


def read_telemetry(path: str | Path) -> Telemetry:
    """Read and check a telemetry CSV (raises :class:`TelemetryError` with the row and fix)."""
    p = Path(path)
    if not p.is_file():
        raise TelemetryError(f"{p}: file not found (check the path)")
    try:
        df = pd.read_csv(p, dtype=str, keep_default_na=False, skipinitialspace=True)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise TelemetryError(f"{p}: not a readable CSV ({str(exc).splitlines()[0]})") from None
    df.columns = [c.strip() for c in df.columns]
    if "phase" in df.columns or any(c.startswith(("roll_", "yaw_", "pitch_")) for c in df.columns):
        raise TelemetryError(f"{p}: this looks like calibopt's timeseries.csv (decimated flight record with "
                             "phase/attitude columns), not telemetry; give a telemetry_pass<k>.csv")
    if "t_s" not in df.columns:
        raise TelemetryError(f"{p}: missing column t_s (time in seconds); columns found: {', '.join(df.columns)}")
    cols = {"t_s": ("t_s", 1.0)}
    for base in SIGNALS:
        c = _column(df, base, required=base != "lam")
        if c is not None:
            cols[base] = c
    values: dict[str, np.ndarray] = {}
    nan_rows = np.zeros(len(df), dtype=bool)
    for key, (col, factor) in cols.items():
        raw = df[col].str.strip()
        is_nan = raw.isin(_NAN_TOKENS).to_numpy()
        num = pd.to_numeric(raw.where(~is_nan, "nan"), errors="coerce").to_numpy(dtype=float)
        bad = np.flatnonzero(np.isnan(num) & ~is_nan)
        if bad.size:
            r = bad[0]
            raise TelemetryError(f"{p}: row {r + 2}, column {col}: {df[col].iloc[r]!r} is not a number "
                                 "(write a number, or nan for a missing sample)")
        inf = np.flatnonzero(np.isinf(num))
        if inf.size:
            r = inf[0]
            raise TelemetryError(f"{p}: row {r + 2}, column {col}: {df[col].iloc[r]!r} is not finite "
                                 "(write a number, or nan for a missing sample)")
        nan_rows |= is_nan
        values[key] = num * factor
        if key in ("eps", "mu", "lam"):
            big = np.flatnonzero(np.abs(values[key]) > np.pi / 2)
            if big.size:
                r = big[0]
                raise TelemetryError(f"{p}: row {r + 2}, column {col}: {df[col].iloc[r]} is not a correction signal "
                                     "of the gyrocompass (|value| > 90 deg; check the unit suffix of the column)")
    keep = ~nan_rows
    t = values["t_s"][keep]
    if t.size < 2:
        raise TelemetryError(f"{p}: fewer than 2 usable samples (record more telemetry)")
    dt = np.diff(t)
    if np.any(dt <= 0):
        i = int(np.flatnonzero(dt <= 0)[0]) + 1
        row = int(np.flatnonzero(keep)[i]) + 2
        what = "duplicated" if dt[i - 1] == 0 else "earlier than the row before"
        raise TelemetryError(f"{p}: row {row}: time t_s = {t[i]:g} is {what} (times must be strictly increasing; "
                             "sort the file and remove repeated samples)")
    psi, eps, mu = (values[k][keep] for k in ("psi_p", "eps", "mu"))
    lam_recorded = "lam" in values
    lam = values["lam"][keep] if lam_recorded else eps * np.cos(psi) + mu * np.sin(psi)  # eq. (9)
    return Telemetry(t, psi, eps, mu, lam, int(nan_rows.sum()), lam_recorded)


def write_telemetry(path: Path, t_s: np.ndarray, psi_p_rad: np.ndarray, eps_rad: np.ndarray,
                    mu_rad: np.ndarray, lam_rad: np.ndarray) -> None:
    """Write telemetry in rad with full precision (the format :func:`read_telemetry` reads)."""
    pd.DataFrame({"t_s": t_s, "psi_p_rad": psi_p_rad, "eps_rad": eps_rad, "mu_rad": mu_rad,
                  "lam_rad": lam_rad}).to_csv(path, index=False, float_format="%.17g")
