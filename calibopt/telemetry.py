"""Telemetry: the samples of one flight in SI units, as every estimator takes them.

:class:`Telemetry` holds ``t_s``, ``psi_p_rad``, ``eps_rad``, ``mu_rad``, ``lam_rad`` (read-only vectors, the
rows where both readings were recorded), what reading them dropped or recovered, and the rows with one reading
(:class:`PartialRows`); :func:`stop_runs` finds the stops from the program yaw. The CSV files it is read from and
written to are :mod:`calibopt.telemetry_csv`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from calibopt.errors import TelemetryError

#: Two consecutive samples belong to one stop if their program yaw differs by less [rad].
STOP_YAW_TOL_RAD = 1e-6


def _read_only_copies(obj, names: tuple[str, ...]) -> dict[str, np.ndarray]:
    """``obj``'s fields ``names`` as read-only float vectors (copies); a TelemetryError naming a field that is not
    numbers."""
    arrays = {}
    for name in names:
        try:
            a = np.array(getattr(obj, name), dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise TelemetryError(f"{type(obj).__name__}.{name}: not an array of numbers") from None
        a.flags.writeable = False
        arrays[name] = a
    return arrays


@dataclass(frozen=True)
class PartialRows:
    """Rows with one of the two readings recorded: ``t_s``, ``psi_p_rad`` and ``eps_rad``, ``mu_rad`` (NaN where
    missing, exactly one per row). The lsq estimator uses the recorded one as a measurement and as the loop's known
    input, the missing one as a gap (:mod:`calibopt.estimation.kalman`); the stop averages do not use them."""

    t_s: np.ndarray
    psi_p_rad: np.ndarray
    eps_rad: np.ndarray
    mu_rad: np.ndarray

    def __post_init__(self):
        arrays = _read_only_copies(self, ("t_s", "psi_p_rad", "eps_rad", "mu_rad"))
        n = arrays["t_s"].size
        if any(a.size != n for a in arrays.values()):
            raise TelemetryError("PartialRows: every signal needs one value per time")
        if not (np.isfinite(arrays["t_s"]).all() and np.isfinite(arrays["psi_p_rad"]).all()):
            raise TelemetryError("PartialRows: t_s and psi_p_rad must be finite")
        if np.any(np.isnan(arrays["eps_rad"]) == np.isnan(arrays["mu_rad"])):
            raise TelemetryError("PartialRows: every row has exactly one of eps_rad, mu_rad recorded (NaN the other)")
        for name, a in arrays.items():
            object.__setattr__(self, name, a)

    @property
    def size(self) -> int:
        return int(self.t_s.size)


@dataclass(frozen=True)
class Telemetry:
    """Telemetry in SI units (rad, s) after dropping missing samples (``partial``: the rows that kept one reading)."""

    t_s: np.ndarray
    psi_p_rad: np.ndarray
    eps_rad: np.ndarray
    mu_rad: np.ndarray
    lam_rad: np.ndarray
    n_dropped_nan: int
    lam_recorded: bool
    #: largest shift [s] of a time stamp snapped onto the sample grid (``time_tolerance_s``)
    time_snapped_max_s: float = 0.0
    #: the flown program from a command table (``--maneuver``): knot times [s, on ``t_s``'s clock] and yaws
    #: [rad, unwrapped] (and, with acceleration-limited slews, each piece's acceleration [rad/s^2]); None: the
    #: program is found from ``psi_p`` (:func:`calibopt.estimation.grid.program_knots`)
    program_knots: tuple[np.ndarray, ...] | None = None
    #: rows whose one missing signal (eps, mu or lam) was filled from the other two, eq. (9) (:func:`recover_from_lam`)
    n_recovered: int = 0
    #: the first row's instant as ISO 8601 UTC (``...Z``) when the file's times are absolute (UTC, TAI or GPS
    #: time stamps), else None; ``t_s`` counts SI seconds from it (a leap second inside a UTC span counts)
    epoch_utc: str | None = None
    #: the time scale of the file's time stamps (``utc``, ``tai``, ``gps``), None for relative seconds
    time_scale: str | None = None
    #: rows inside the record with one of eps, mu recorded (the other missing and not recoverable from lam);
    #: None when there are none. They are not in the arrays above (whole samples only).
    partial: PartialRows | None = None
    #: rows inside the record with the program yaw but neither reading (an Earth-sensor blind window, the yaw
    #: still commanded on board): ``(t [s], psi_p [rad])``, for the program between the samples only (a slew in the
    #: blind window is placed from them); None when there are none
    program_samples: tuple[np.ndarray, np.ndarray] | None = None

    def __post_init__(self):
        """Telemetry made through the API is checked as a file is (the same messages), and its arrays are read-only
        copies: a result cannot be changed behind the estimator's back."""
        arrays = _read_only_copies(self, ("t_s", "psi_p_rad", "eps_rad", "mu_rad", "lam_rad"))
        for name, a in arrays.items():
            if not np.isfinite(a).all():
                k = int(np.argmax(~np.isfinite(a)))
                raise TelemetryError(f"Telemetry.{name}: sample {k} is not a finite number (drop missing samples, "
                                     "as calibopt.read_telemetry does)")
        n = arrays["t_s"].size
        unequal = [k for k, a in arrays.items() if a.size != n]
        if unequal:
            raise TelemetryError(f"Telemetry.{unequal[0]}: {arrays[unequal[0]].size} samples against {n} times "
                                 "(every signal has one value per time)")
        if n < 2:
            raise TelemetryError(f"Telemetry: {n} sample(s); an estimate needs a record")
        d = np.diff(arrays["t_s"])
        if np.any(d <= 0):
            k = int(np.argmax(d <= 0)) + 1
            raise TelemetryError(f"Telemetry.t_s: sample {k} (t = {arrays['t_s'][k]:g} s) is not after the one "
                                 "before it (times must increase)")
        for name, a in arrays.items():
            object.__setattr__(self, name, a)
        if self.partial is not None:
            if not isinstance(self.partial, PartialRows):
                raise TelemetryError("Telemetry.partial: a PartialRows, or None")
            tp = self.partial.t_s
            if tp.size and (tp[0] <= arrays["t_s"][0] or tp[-1] >= arrays["t_s"][-1]
                            or np.any(np.diff(tp) <= 0) or np.isin(tp, arrays["t_s"]).any()):
                raise TelemetryError("Telemetry.partial: its times must increase, lie inside the record and differ "
                                     "from every whole sample's")
            if not tp.size:
                object.__setattr__(self, "partial", None)
        if self.program_samples is not None:
            try:
                ts_, ps_ = (np.array(a, dtype=float).reshape(-1) for a in self.program_samples)
            except (TypeError, ValueError):
                raise TelemetryError("Telemetry.program_samples: (times, yaws) arrays of numbers, or None") from None
            if ts_.size != ps_.size or not (np.isfinite(ts_).all() and np.isfinite(ps_).all()) or (
                    ts_.size and (np.any(np.diff(ts_) <= 0) or ts_[0] <= arrays["t_s"][0]
                                  or ts_[-1] >= arrays["t_s"][-1])):
                raise TelemetryError("Telemetry.program_samples: finite times and yaws, one each, the times "
                                     "increasing and inside the record")
            ts_.flags.writeable = ps_.flags.writeable = False
            object.__setattr__(self, "program_samples", (ts_, ps_) if ts_.size else None)

    def rows(self, a: int, b: int) -> Telemetry:
        """The whole rows ``a .. b-1`` and the partial rows between the first and the last of them."""
        mask = np.zeros(self.t_s.size, dtype=bool)
        mask[a:b] = True
        return self.keep(mask)

    def keep(self, mask: np.ndarray) -> Telemetry:
        """The whole rows where ``mask`` is true (the others become missing samples); partial rows kept as they
        are between the first and last row kept."""
        mask = np.asarray(mask, dtype=bool)
        t = self.t_s[mask]
        part = self.partial
        if part is not None and t.size:
            inside = (part.t_s > t[0]) & (part.t_s < t[-1])
            part = PartialRows(*(getattr(part, k)[inside] for k in ("t_s", "psi_p_rad", "eps_rad", "mu_rad")))
        return replace(self, t_s=t, psi_p_rad=self.psi_p_rad[mask], eps_rad=self.eps_rad[mask],
                       mu_rad=self.mu_rad[mask], lam_rad=self.lam_rad[mask], partial=part)

    def nominal(self) -> Telemetry:
        """The same rows with every recorded signal zero (the nominal trajectory's telemetry: information)."""
        part = self.partial
        if part is not None:
            part = PartialRows(part.t_s, part.psi_p_rad, part.eps_rad * 0.0, part.mu_rad * 0.0)  # NaN stays NaN
        z = np.zeros_like(self.t_s)
        return replace(self, eps_rad=z, mu_rad=z, lam_rad=z, partial=part)

    @property
    def n_partial(self) -> int:
        """Rows with one reading recorded (:class:`PartialRows`)."""
        return 0 if self.partial is None else self.partial.size

    def stop_segments(self) -> list[tuple[int, int]]:
        """``[first, last)`` sample ranges where the program yaw is constant (>= 2 samples)."""
        return stop_runs(self.psi_p_rad)


def stop_runs(psi_rad: np.ndarray) -> list[tuple[int, int]]:
    """``[first, last)`` ranges of consecutive samples of ``psi_rad`` at one yaw (>= 2 samples, within
    :data:`STOP_YAW_TOL_RAD` of their neighbours)."""
    same = np.abs(np.diff(psi_rad)) <= STOP_YAW_TOL_RAD
    # a run of equal neighbours same[a:b] is the samples [a, b + 1)
    edges = np.diff(np.concatenate([[0], same.astype(np.int8), [0]]))
    return [(int(a), int(b) + 1) for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1))]
