"""From design to flight: read a ``design.json``, fly it, export it as a command table and a study.

A design file (written by ``calibopt design`` or by hand) gives the stops (``yaw_deg``, ``dwell_s``),
the calibration ``gains`` (k1, k2, k3 [1/s]) and ``slew_rate_deg_s``. It is flown as a spacecraft
flies its commands (:meth:`calibopt.sim.program.YawProgram.build` with ``exact``): each slew at the rate
limit for ``|delta| / rate`` seconds the short way round, each stop for its dwell, from the first stop's
yaw, wherever that puts the boundaries; the table ``maneuver.csv`` gives their exact times, and
``calibopt estimate --maneuver maneuver.csv`` reads them back (:func:`read_maneuver_table`).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from calibopt.errors import ConfigError
from calibopt.sections import Gains, Maneuver, Study
from calibopt.sim.program import YawProgram

_FIX = "give the design.json that calibopt design wrote"
#: The keys of a design file (``design_json``; the maneuver is ``stops``, ``gains``, ``slew_rate_deg_s``,
#: ``total_time_s``, the rest is the record of the design study that made it).
DESIGN_KEYS = ("stops", "gains", "slew_rate_deg_s", "total_time_s", "dt_s", "ehs_sample_period_s", "criterion",
               "predicted_rms_rad", "gains_matter", "variants", "seed", "calibopt_version", "maneuver_sha256")
#: The keys of one stop of a design file.
STOP_KEYS = ("yaw_deg", "dwell_s")
#: The keys whose content ``maneuver_sha256`` covers (a hand edit of the maneuver is noticed).
MANEUVER_KEYS = ("stops", "gains", "slew_rate_deg_s", "total_time_s")
#: Columns of ``maneuver.csv`` (the contract).
MANEUVER_COLUMNS = ("t_start_s", "t_end_s", "kind", "yaw_start_deg", "yaw_end_deg", "rate_deg_s")


@dataclass(frozen=True)
class DesignFile:
    """A checked design file, in SI units."""

    path: str
    sha256: str
    stops_rad: tuple[float, ...]
    dwells_s: tuple[float, ...]
    gains: Gains | None
    slew_rate_rad_s: float | None
    total_time_s: float | None
    #: the maneuver was changed after ``calibopt design`` wrote the file (its ``maneuver_sha256`` does not match)
    edited: bool = False

    @property
    def edited_note(self) -> str:
        return (f"{self.path}: the maneuver was edited after calibopt design wrote it (its maneuver_sha256 does not "
                "match): the design's recorded predictions and Monte Carlo do not apply to it (calibopt identify "
                "--design recomputes the prediction for the maneuver as it is now)")

    def maneuver(self, study: Study) -> Maneuver:
        """The design's maneuver; what the design leaves out (slew rate) comes from ``study``."""
        rate = self.slew_rate_rad_s if self.slew_rate_rad_s is not None else study.maneuver.slew_rate_rad_s
        gains = None if self.gains is None else (self.gains,) * len(self.stops_rad)
        return Maneuver(self.stops_rad, self.dwells_s, rate, gains)

    def record(self) -> dict[str, str]:
        return {"file": self.path, "sha256": self.sha256}


def _num(value: Any, where: str, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(where, f"expected a finite number, got {value!r}", "fix the design file")
    if positive and value <= 0:
        raise ConfigError(where, f"must be > 0, got {value!r}", "fix the design file")
    return float(value)


def read_design(path: str | Path) -> DesignFile:
    """Read and check a design file (raises :class:`ConfigError` naming the field)."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(str(p), "design file not found", _FIX)
    raw = p.read_bytes()
    try:
        d = json.loads(raw, object_pairs_hook=_no_duplicates(str(p)))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(str(p), f"not valid JSON ({exc})", _FIX) from None
    except RecursionError:
        raise ConfigError(str(p), "nested too deeply to be a design file", _FIX) from None
    return design_from_mapping(d, str(p), hashlib.sha256(raw).hexdigest())


def _no_duplicates(where: str):
    def hook(pairs):
        seen = set()
        for k, _ in pairs:
            if k in seen:
                raise ConfigError(f"{where}: {k}", "is given twice in one object (JSON keeps the last silently)",
                                  "keep one of them")
            seen.add(k)
        return dict(pairs)

    return hook


def _unknown(key: str, known: tuple[str, ...], where: str) -> ConfigError:
    import difflib

    near = difflib.get_close_matches(key, known, 1, 0.6)
    hint = f"did you mean {near[0]}?" if near else f"a design file has {', '.join(known)}"
    if key.startswith("slew_rate"):
        hint = "the design file's slew rate is slew_rate_deg_s (deg/s)"
    return ConfigError(f"{where}: {key}", "unknown key (calibopt would ignore it)", hint)


def maneuver_sha256(d: dict[str, Any]) -> str:
    """The checksum of a design file's maneuver (:data:`MANEUVER_KEYS`, canonical JSON)."""
    body = {k: d.get(k) for k in MANEUVER_KEYS}
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def design_from_mapping(d: Any, where: str = "design", sha256: str | None = None) -> DesignFile:
    """Check a design given as a mapping (``design.json``'s content, or a :class:`DesignResult`): as strict as a
    study (an unknown or duplicated key, a stop with more than yaw and dwell: one line naming it)."""
    if not isinstance(d, dict):
        raise ConfigError(where, "expected a JSON object with stops", _FIX)
    if "stops" not in d and isinstance(d.get("design"), dict):  # the results of calibopt design

        d = design_json(d)
    if sha256 is None:
        sha256 = hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()
    p = where
    for k in d:
        if k not in DESIGN_KEYS:
            raise _unknown(str(k), DESIGN_KEYS, p)
    stops = d.get("stops")
    if not isinstance(stops, list) or len(stops) < 1:
        raise ConfigError(f"{p}: stops", "expected a non-empty list of {yaw_deg, dwell_s}", "fix the design file")
    yaws, dwells = [], []
    for i, s in enumerate(stops):
        if not isinstance(s, dict) or "yaw_deg" not in s or "dwell_s" not in s:
            raise ConfigError(f"{p}: stops[{i}]", f"expected {{yaw_deg, dwell_s}}, got {s!r}", "fix the design file")
        for k in s:
            if k not in STOP_KEYS:
                if k == "gains":
                    raise ConfigError(f"{p}: stops[{i}].gains", "per-stop gains are not part of a design file "
                                      "(calibopt would fly the design's gains)", "give the per-stop gains in the "
                                      "study's maneuver.stops records, or one set as the design's gains")
                raise _unknown(str(k), STOP_KEYS, f"{p}: stops[{i}]")
        yaws.append(math.radians(_num(s["yaw_deg"], f"{p}: stops[{i}].yaw_deg")))
        dwells.append(_num(s["dwell_s"], f"{p}: stops[{i}].dwell_s", positive=True))
    gains = None
    if d.get("gains") is not None:
        g = d["gains"]
        if not isinstance(g, dict) or set(g) != {"k1", "k2", "k3"}:
            raise ConfigError(f"{p}: gains", f"expected {{k1, k2, k3}}, got {g!r}", "fix the design file")
        gains = Gains(*(_num(g[k], f"{p}: gains.{k}", positive=True) for k in ("k1", "k2", "k3")))
    rate = d.get("slew_rate_deg_s")
    rate = None if rate is None else math.radians(_num(rate, f"{p}: slew_rate_deg_s", positive=True))
    total = d.get("total_time_s")
    total = None if total is None else _num(total, f"{p}: total_time_s", positive=True)
    edited = "maneuver_sha256" in d and d["maneuver_sha256"] != maneuver_sha256(d)
    return DesignFile(p, sha256, tuple(yaws), tuple(dwells), gains, rate, total, edited)


def with_design(study: Study, design: DesignFile) -> Study:
    """``study`` flying the design's maneuver (stops, dwells, gains, slew rate); everything else the study's."""
    man = design.maneuver(study)
    shortest = min(man.dwells_s)
    if shortest < 2 * study.simulation.dt_s:
        raise ConfigError(f"{design.path}: stops", f"a dwell of {shortest:g} s is shorter than two time steps",
                          "fix the design file or lower simulation.dt_s")
    from calibopt.config.checks import _check_physics

    for g in {study.loop.gains, *(man.stop_gains or ())} - {None}:  # the design's gains get the study's checks
        try:
            _check_physics(study.loop.with_gains(g), study.errors, study.initial_attitude_rad, study.noise,
                           study.simulation.dt_s)
        except ConfigError as exc:
            raise ConfigError(f"{design.path}: gains", f"{g.as_tuple()} 1/s: {exc.problem}", exc.fix) from None
    cal = study.calibration
    if cal.window_s is not None and cal.window_s > shortest:
        cal = replace(cal, window_s=None)  # the averaging window cannot be longer than a stop (window_note says so)
    return replace(study, maneuver=man, calibration=cal)


def window_note(study: Study, flown: Study) -> str | None:
    """The line that says :func:`with_design` set the study's averaging window aside (None when it did not)."""
    before, after = study.calibration.window_s, flown.calibration.window_s
    if before is None or after is not None:
        return None
    return (f"calibration.window_s {before:g} s is longer than the design's shortest dwell "
            f"({min(flown.maneuver.dwells_s):g} s): the stop averages (four-position, stop-average) use the second "
            "half of each stop instead (results.json window_s: null); give a window no longer than the shortest "
            "dwell to average over it")


def flown_program(maneuver: Maneuver, dt_s: float, steps_per_sample: int) -> YawProgram:
    """The yaw program that flies ``maneuver`` as commanded (slews of ``|delta| / rate``, boundaries anywhere; the
    program ends on a sample)."""
    return YawProgram.build(maneuver.stops(), maneuver.slew_rate_rad_s, dt_s, align_steps=steps_per_sample,
                            exact=True)


def maneuver_table(program: YawProgram) -> pd.DataFrame:
    """The time-tagged command table: one row per segment (``maneuver.csv``, :data:`MANEUVER_COLUMNS`)."""
    rows = []
    for seg in program.segments:
        t0, t1 = seg.t_start_s, seg.t_end_s
        y0, y1 = math.degrees(seg.yaw_start_rad), math.degrees(seg.yaw_end_rad)
        rows.append({"t_start_s": t0, "t_end_s": t1, "kind": seg.kind, "yaw_start_deg": y0, "yaw_end_deg": y1,
                     "rate_deg_s": 0.0 if seg.kind == "stop" else (y1 - y0) / (t1 - t0)})
    return pd.DataFrame(rows, columns=list(MANEUVER_COLUMNS))


def read_maneuver_table(path) -> tuple[np.ndarray, np.ndarray]:
    """The program of a command table (``maneuver.csv``, :data:`MANEUVER_COLUMNS`) as knots: times [s] from
    the maneuver's start and yaws [rad, unwrapped]. Rows must be contiguous in time and in yaw."""
    where = str(path)
    try:
        df = pd.read_csv(path)
    except (OSError, ValueError) as exc:
        raise ConfigError(where, f"cannot read the command table: {exc}",
                          "give the maneuver.csv that calibopt wrote") from None
    missing = [c for c in ("t_start_s", "t_end_s", "kind", "yaw_start_deg", "yaw_end_deg") if c not in df.columns]
    if missing or df.empty:
        raise ConfigError(where, f"the command table lacks the column(s) {', '.join(missing) or '(no rows)'}",
                          f"a maneuver.csv has the columns {', '.join(MANEUVER_COLUMNS)}")
    cols = {}
    for c in ("t_start_s", "t_end_s", "yaw_start_deg", "yaw_end_deg"):
        v = pd.to_numeric(df[c], errors="coerce").to_numpy(float)
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:
            raise ConfigError(f"{where}: row {bad[0] + 1}, {c}", "is not a finite number", "fix the command table")
        cols[c] = v
    t0, t1 = cols["t_start_s"], cols["t_end_s"]
    y0, y1 = np.deg2rad(cols["yaw_start_deg"]), np.deg2rad(cols["yaw_end_deg"])
    kinds = df["kind"].astype(str).str.strip().to_numpy()
    for i, k in enumerate(kinds):
        if k not in ("stop", "slew"):
            raise ConfigError(f"{where}: row {i + 1}, kind", f"is {k!r}", "each row is a stop or a slew")
    if np.any(t1 <= t0):
        i = int(np.flatnonzero(t1 <= t0)[0])
        raise ConfigError(f"{where}: row {i + 1}", "ends before it starts", "t_end_s must exceed t_start_s")
    if np.any(np.abs(t0[1:] - t1[:-1]) > 1e-6):
        i = int(np.flatnonzero(np.abs(t0[1:] - t1[:-1]) > 1e-6)[0]) + 1
        raise ConfigError(f"{where}: row {i + 1}, t_start_s", "does not start where the row before ends",
                          "the rows of a command table follow each other")
    dy = np.abs(np.remainder(y0[1:] - y1[:-1] + np.pi, 2 * np.pi) - np.pi)
    if np.any(dy > 1e-6):
        i = int(np.flatnonzero(dy > 1e-6)[0]) + 1
        raise ConfigError(f"{where}: row {i + 1}, yaw_start_deg", "is not where the row before ends",
                          "the rows of a command table follow each other")
    stop = kinds == "stop"
    if np.any(stop & (np.abs(y1 - y0) > 1e-9)):
        i = int(np.flatnonzero(stop & (np.abs(y1 - y0) > 1e-9))[0])
        raise ConfigError(f"{where}: row {i + 1}", "is a stop whose yaw changes", "a stop holds one yaw")
    kt = np.concatenate([[t0[0]], t1])
    return kt, np.unwrap(np.concatenate([[y0[0]], y1]))


def designed_study(raw: dict[str, Any], maneuver: Maneuver, name: str | None = None) -> dict[str, Any]:
    """The study file ``raw`` with ``maneuver`` written in (per-stop records), runnable by ``calibopt run``."""
    out = json.loads(json.dumps(raw))  # a deep copy of plain data
    stops = []
    for i, (y, d) in enumerate(zip(maneuver.stops_rad, maneuver.dwells_s)):
        rec: dict[str, Any] = {"yaw_deg": float(math.degrees(y)), "dwell_s": float(d)}
        if maneuver.stop_gains is not None and maneuver.stop_gains[i] is not None:
            rec["gains"] = maneuver.stop_gains[i].as_dict()
        stops.append(rec)
    out["maneuver"] = {"stops": stops, "slew_rate_deg_s": float(math.degrees(maneuver.slew_rate_rad_s))}
    cal = out.get("calibration") or {}
    if cal.get("window_s") is not None and cal["window_s"] > min(maneuver.dwells_s):
        cal = {k: v for k, v in cal.items() if k != "window_s"}  # second half of each stop
    if cal:
        out["calibration"] = cal
    if name:
        out["name"] = name
    return out


def design_json(results: dict[str, Any]) -> dict[str, Any]:
    """The ``design.json`` contract."""
    d = results["design"]
    man = {"stops": d["stops"], "gains": d["gains"], "slew_rate_deg_s": d["slew_rate_deg_s"],
           "total_time_s": d["total_time_s"]}
    return {**man, "maneuver_sha256": maneuver_sha256(man), "dt_s": results["dt_s"],
            "ehs_sample_period_s": results["sample_period_s"], "criterion": results["criterion"],
            "predicted_rms_rad": results["predicted_rms_rad"],
            "gains_matter": results["gains_matter"],
            "variants": {k: {"design": v["design"], "criterion": v["criterion"],
                             "predicted_rms_rad": v["predicted_rms_rad"],
                             "monte_carlo_rms_rad": {a: m["rms_rad"] for a, m in v["monte_carlo"].items()},
                             # every RMS is over the draws that gave an answer: the failed ones beside it
                             "monte_carlo_failed_draws": {
                                 a: {"n_failed": m["n_failed_fits"], "n_draws": m["n_draws_attempted"],
                                     "failed_fraction": m["failed_fraction"], "reasons": m["failure_reasons"]}
                                 for a, m in v["monte_carlo"].items()},
                             "monte_carlo_flags": v["monte_carlo_flags"],
                             "ratio_optimised_lsq_to_closed_form": v["ratio_optimised_lsq_to_closed_form"],
                             "ratio_monte_carlo_to_predicted": v["ratio_monte_carlo_to_predicted"]}
                         for k, v in results["variants"].items()},
            "seed": results["seed"], "calibopt_version": results["calibopt_version"]}
