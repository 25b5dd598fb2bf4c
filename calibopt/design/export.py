"""From design to flight: read a ``design.json``, fly it, export it as a command table and a study.

A design file (written by ``calibopt design`` or by hand) gives the stops (``yaw_deg``, ``dwell_s``),
the calibration ``gains`` (k1, k2, k3 [1/s]) and ``slew_rate_deg_s``. It is flown as a spacecraft
flies its commands (:func:`calibopt.sim.program.flown_program`): each slew at the rate
limit for ``|delta| / rate`` seconds the short way round, each stop for its dwell, from the first stop's
yaw, wherever that puts the boundaries; the table ``maneuver.csv`` gives their exact times, and
``calibopt estimate --maneuver maneuver.csv`` reads them back (:func:`calibopt.ops.commands.read_table`).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from calibopt.choices import SlewDirection, values
from calibopt.config.checks import _check_physics
from calibopt.errors import ConfigError
from calibopt.results import DesignRecord, VariantRecord
from calibopt.sections import Gains, Maneuver, Study

_FIX = "give the design.json that calibopt design wrote"
#: The keys of a design file (``design_json``; the maneuver is ``stops``, ``gains``, ``slew_rate_deg_s``,
#: ``total_time_s``, the rest is the record of the design study that made it).
DESIGN_KEYS = DesignRecord.keys()
#: The keys of one stop of a design file (``direction``: the way the slew into it turns, default shortest).
STOP_KEYS = ("yaw_deg", "dwell_s", "direction")
#: The keys whose content ``maneuver_sha256`` covers (a hand edit of the maneuver is noticed).
MANEUVER_KEYS = ("stops", "gains", "slew_rate_deg_s", "total_time_s", "start_yaw_deg", "end_yaw_deg",
                 "exit_direction", "slew_acceleration_deg_s2")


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
    #: the attitudes [rad] of the entry and exit slews (``start_yaw_deg`` / ``end_yaw_deg``); None: not given
    start_yaw_rad: float | None = None
    end_yaw_rad: float | None = None
    #: the design's sample grid: RK4 step and Earth-sensor sample period [s] (None: not given)
    dt_s: float | None = None
    sample_period_s: float | None = None
    #: the way each slew turns (one per stop: the slew into it, stop 0's the entry slew; None: the short way each)
    #: and the exit slew's
    directions: tuple[SlewDirection, ...] | None = None
    exit_direction: SlewDirection = SlewDirection.SHORTEST
    #: the slews' acceleration limit [rad/s^2] (None: the study's)
    slew_acceleration_rad_s2: float | None = None

    @property
    def edited_note(self) -> str:
        return (f"{self.path}: the maneuver was edited after calibopt design wrote it (its maneuver_sha256 does not "
                "match): the design's recorded predictions and Monte Carlo do not apply to it (calibopt identify "
                "--design recomputes the prediction for the maneuver as it is now)")

    def maneuver(self, study: Study) -> Maneuver:
        """The design's maneuver; what the design leaves out (slew rate) comes from ``study``."""
        rate = self.slew_rate_rad_s if self.slew_rate_rad_s is not None else study.maneuver.slew_rate_rad_s
        gains = None if self.gains is None else (self.gains,) * len(self.stops_rad)
        m = study.maneuver
        return Maneuver(self.stops_rad, self.dwells_s, rate, gains,
                        m.start_yaw_rad if self.start_yaw_rad is None else self.start_yaw_rad,
                        m.end_yaw_rad if self.end_yaw_rad is None else self.end_yaw_rad, m.start_utc,
                        self.directions, self.exit_direction,
                        m.slew_acceleration_rad_s2 if self.slew_acceleration_rad_s2 is None
                        else self.slew_acceleration_rad_s2)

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
    body = {k: d.get(k) for k in MANEUVER_KEYS if k in d or k in MANEUVER_KEYS[:4]}  # older files: no entry/exit
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def design_from_mapping(d: Any, where: str = "design", sha256: str | None = None) -> DesignFile:
    """Check a design given as a mapping (``design.json``'s content, or a :class:`DesignResult`): as strict as a
    study (an unknown or duplicated key, a stop with more than yaw and dwell: one line naming it)."""
    if not isinstance(d, dict):
        raise ConfigError(where, "expected a JSON object with stops", _FIX)
    if "stops" not in d and isinstance(d.get("design"), dict):  # the results of calibopt design
        d = design_json(d).to_dict()
    if sha256 is None:
        sha256 = hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()
    p = where
    for k in d:
        if k not in DESIGN_KEYS:
            raise _unknown(str(k), DESIGN_KEYS, p)
    stops = d.get("stops")
    if not isinstance(stops, list) or len(stops) < 1:
        raise ConfigError(f"{p}: stops", "expected a non-empty list of {yaw_deg, dwell_s}", "fix the design file")
    yaws, dwells, directions = [], [], []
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
        directions.append(_direction(s.get("direction", SlewDirection.SHORTEST.value), f"{p}: stops[{i}].direction"))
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
    ends = [None if d.get(k) is None else math.radians(_num(d[k], f"{p}: {k}")) for k in ("start_yaw_deg",
                                                                                         "end_yaw_deg")]
    grid = [None if d.get(k) is None else _num(d[k], f"{p}: {k}", positive=True) for k in ("dt_s",
                                                                                          "ehs_sample_period_s")]
    exit_dir = _direction(d.get("exit_direction", SlewDirection.SHORTEST.value), f"{p}: exit_direction")
    acc = d.get("slew_acceleration_deg_s2")
    acc = None if acc is None else math.radians(_num(acc, f"{p}: slew_acceleration_deg_s2", positive=True))
    return DesignFile(p, sha256, tuple(yaws), tuple(dwells), gains, rate, total, edited, *ends, *grid,
                      tuple(directions) if any(x is not SlewDirection.SHORTEST for x in directions) else None,
                      exit_dir, acc)


def _direction(value: Any, where: str) -> SlewDirection:
    try:
        return SlewDirection(value)
    except ValueError:
        raise ConfigError(where, f"is {value!r}", f"give one of {', '.join(values(SlewDirection))}") from None


def with_design(study: Study, design: DesignFile) -> Study:
    """``study`` flying the design's maneuver (stops, dwells, gains, slew rate); everything else the study's."""
    man = design.maneuver(study)
    shortest = min(man.dwells_s)
    if shortest < 2 * study.simulation.dt_s:
        raise ConfigError(f"{design.path}: stops", f"a dwell of {shortest:g} s is shorter than two time steps",
                          "fix the design file or lower simulation.dt_s")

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


def designed_study(raw: dict[str, Any], maneuver: Maneuver, name: str | None = None) -> dict[str, Any]:
    """The study file ``raw`` with ``maneuver`` written in (per-stop records), runnable by ``calibopt run``."""
    out = json.loads(json.dumps(raw))  # a deep copy of plain data
    stops = []
    for i, (y, d) in enumerate(zip(maneuver.stops_rad, maneuver.dwells_s)):
        rec: dict[str, Any] = {"yaw_deg": float(math.degrees(y)), "dwell_s": float(d)}
        if maneuver.direction_into(i) is not SlewDirection.SHORTEST:
            rec["direction"] = maneuver.direction_into(i).value
        if maneuver.stop_gains is not None and maneuver.stop_gains[i] is not None:
            rec["gains"] = maneuver.stop_gains[i].as_dict()
        stops.append(rec)
    out["maneuver"] = {"stops": stops, "slew_rate_deg_s": float(math.degrees(maneuver.slew_rate_rad_s))}
    for key, v in (("start_yaw_deg", maneuver.start_yaw_rad), ("end_yaw_deg", maneuver.end_yaw_rad)):
        if v is not None:
            out["maneuver"][key] = float(math.degrees(v))
    if maneuver.exit_direction is not SlewDirection.SHORTEST:
        out["maneuver"]["exit_direction"] = maneuver.exit_direction.value
    if maneuver.slew_acceleration_rad_s2:
        out["maneuver"]["slew_acceleration_deg_s2"] = float(math.degrees(maneuver.slew_acceleration_rad_s2))
    start_utc = (raw.get("maneuver") or {}).get("start_utc")
    if start_utc is not None:
        out["maneuver"]["start_utc"] = start_utc
    cal = out.get("calibration") or {}
    if cal.get("window_s") is not None and cal["window_s"] > min(maneuver.dwells_s):
        cal = {k: v for k, v in cal.items() if k != "window_s"}  # second half of each stop
    if cal:
        out["calibration"] = cal
    else:
        out.pop("calibration", None)
    if name:
        out["name"] = name
    return out


def design_json(results: dict[str, Any]) -> DesignRecord:
    """The ``design.json`` contract (:class:`calibopt.results.DesignRecord`) of a design study's results."""
    d = results["design"]
    man = {"stops": d["stops"], "gains": d["gains"], "slew_rate_deg_s": d["slew_rate_deg_s"],
           "total_time_s": d["total_time_s"],
           **{k: d[k] for k in ("start_yaw_deg", "end_yaw_deg", "exit_direction", "slew_acceleration_deg_s2")
              if d.get(k) is not None}}
    return DesignRecord(**{"start_yaw_deg": None, "end_yaw_deg": None, "exit_direction": None,
                           "slew_acceleration_deg_s2": None, **man},
                        maneuver_sha256=maneuver_sha256(man),
                        dt_s=results["dt_s"], ehs_sample_period_s=results["sample_period_s"],
                        criterion=results["criterion"], predicted_rms_rad=results["predicted_rms_rad"],
                        gains_matter=results["gains_matter"],
                        variants={k: VariantRecord.of(v) for k, v in results["variants"].items()},
                        seed=results["seed"], calibopt_version=results["calibopt_version"],
                        data_gaps_s=results.get("data_gaps_s") or None,
                        keep_out_yaw_deg=results.get("keep_out_yaw_deg") or None,
                        keep_out_slews=results.get("keep_out_slews") or None)


def repeated_attitude_note(stops_rad: tuple[float, ...]) -> str | None:
    """Why a design may end at its first stop's attitude (+-360 deg): said, not hidden."""
    if len(stops_rad) < 3 or abs(math.remainder(stops_rad[-1] - stops_rad[0], 2 * math.pi)) > math.radians(0.05):
        return None
    sweep = math.degrees(stops_rad[-1] - stops_rad[0])
    return (f"the last stop is the first stop's attitude again ({math.degrees(stops_rad[0]):.1f} deg, {sweep:+.0f} deg "
            "of yaw later). The slews between them sweep the whole circle, and a second visit "
            "of one attitude after the others separates the drifts (a ramp of the yaw error) from the biases (a "
            "constant): it is a stop like the others, flown, estimated and predicted as one")
