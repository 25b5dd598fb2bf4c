"""The command table of a design as operations fly it (``calibopt maneuver``; docs/operations.md).

The table holds the whole window: the **entry slew** from the operational attitude (``start_yaw``, default yaw 0)
to the first stop, the calibration flight exactly as the design's Monte Carlo flies it
(:func:`calibopt.sim.program.flown_program`: slews of ``|delta| / rate`` the short way, stops of their dwells,
the last stop running on to a whole sample), and the **exit slew** back to ``end_yaw``. Both transition slews count
in the design's budget ``design.t_max_s`` (:func:`calibopt.design.maneuvers.window_s`).

Times: ``t_start_s`` / ``t_end_s`` count from the start of the first stop, the calibration record's ``t = 0`` (the
clock of the telemetry calibopt writes, of the orbit's ``t = 0`` and of ``calibopt estimate --maneuver``), so the
entry slew has negative times; ``t_start_utc`` / ``t_end_utc`` give the absolute times when an epoch is known.
Yaws are wrapped to [-180, 180) deg; a slew's direction is the sign of its ``rate_deg_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from datetime import datetime, timedelta
from typing import Any

import numpy as np
import pandas as pd

from calibopt.choices import SlewDirection
from calibopt.design.maneuvers import transition_s
from calibopt.errors import ConfigError
from calibopt.ops.attitude import body_quaternions
from calibopt.sections import Maneuver
from calibopt.sim.program import (
    SlewProfile,
    YawProgram,
    append_phases,
    flown_program,
    knot_yaw,
    profiled_knots,
    slew_delta,
    slew_duration_s,
    slew_profile,
)
from calibopt.timescales import utc_text

#: The contract columns of ``maneuver.csv`` (always), then the UTC columns (when an epoch is known), then the
#: commanded attitude at the row's end as quaternions (scalar last, passive; body w.r.t. the orbital frame, and
#: w.r.t. the inertial frame named in ``inertial_frame`` when the orbit's orientation is known).
BASE_COLUMNS = ("t_start_s", "t_end_s", "kind", "yaw_start_deg", "yaw_end_deg", "rate_deg_s", "direction",
                "accel_deg_s2", "coast_s")
UTC_COLUMNS = ("t_start_utc", "t_end_utc")
ORBITAL_Q_COLUMNS = ("q1_orbital", "q2_orbital", "q3_orbital", "qc_orbital")
INERTIAL_Q_COLUMNS = ("q1_inertial", "q2_inertial", "q3_inertial", "qc_inertial", "inertial_frame")


def wrap_deg(deg: np.ndarray | float) -> np.ndarray:
    """Angles [deg] wrapped to [-180, 180)."""
    return np.mod(np.asarray(deg, dtype=float) + 180.0, 360.0) - 180.0


@dataclass(frozen=True)
class Epoch:
    """The UTC time of the record's ``t = 0`` (the first stop's start) and where it came from."""

    first_stop_utc: datetime
    source: str

    def at(self, t_s: float) -> datetime:
        return self.first_stop_utc + timedelta(seconds=float(t_s))


def study_epoch(study, entry_s: float | None = None) -> Epoch | None:
    """The UTC of a study's record ``t = 0`` (the first stop's start), or None when the study gives none:
    ``maneuver.start_utc`` (the entry slew's command) plus the entry slew (``entry_s``; default the slew from the
    operational start yaw to the first stop), else the orbit's epoch."""
    man = study.maneuver
    if man.start_utc is not None:
        if entry_s is None:
            entry_s = transition_s(man.operational_start_yaw_rad, man.stops_rad[0], man.slew_rate_rad_s,
                                   man.direction_into(0), man.slew_acceleration_rad_s2) if man.stops_rad else 0.0
        return Epoch(man.start_utc + timedelta(seconds=entry_s), "maneuver.start_utc (the entry slew's command)")
    orbit = study.loop.orbit
    if orbit is not None and orbit.epoch_utc is not None:
        return Epoch(orbit.epoch_utc, "the orbit's epoch (t = 0 of the record: the first stop's start)")
    return None


@dataclass(frozen=True)
class CommandPlan:
    """A maneuver as flown: the calibration program (``t = 0`` at the first stop) and the entry / exit slews."""

    maneuver: Maneuver
    program: YawProgram
    start_yaw_rad: float | None
    end_yaw_rad: float | None
    #: the exit slew's command time [s] (the program's end, or later when rounded to the command resolution)
    exit_start_s: float

    @property
    def entry_s(self) -> float:
        """The entry slew's duration [s] (0 when there is none)."""
        return transition_s(self.start_yaw_rad, self.maneuver.stops_rad[0], self.maneuver.slew_rate_rad_s,
                            self.maneuver.direction_into(0), self.maneuver.slew_acceleration_rad_s2)

    @property
    def exit_s(self) -> float:
        """The exit slew's duration [s] (0 when there is none)."""
        return transition_s(self.program.segments[-1].yaw_end_rad, self.end_yaw_rad, self.maneuver.slew_rate_rad_s,
                            self.maneuver.exit_direction, self.maneuver.slew_acceleration_rad_s2)

    @property
    def t_first_s(self) -> float:
        """The table's first time (the entry slew's command) [s]."""
        return -self.entry_s

    @property
    def t_last_s(self) -> float:
        return self.exit_start_s + self.exit_s

    @property
    def window_s(self) -> float:
        """The whole window: entry slew, calibration, exit slew [s]."""
        return self.t_last_s - self.t_first_s

    def knots(self) -> tuple[np.ndarray, ...]:
        """``(times [s], unwrapped yaws [rad])`` of the whole table (piecewise linear in time); with an
        acceleration limit a third array, each piece's acceleration [rad/s^2] (every slew as its phases)."""
        rows = self.rows()
        acc = self.maneuver.slew_acceleration_rad_s2
        if acc:
            return profiled_knots(((r["kind"], r["t0"], r["t1"], r["y0"], r["y1"]) for r in rows),
                                  self.maneuver.slew_rate_rad_s, acc)
        kt = [rows[0]["t0"]] + [r["t1"] for r in rows]
        ky = [rows[0]["y0"]] + [r["y1"] for r in rows]
        return np.array(kt), np.array(ky)

    def rows(self) -> list[dict[str, Any]]:
        """One dict per row: kind, t0, t1 [s], y0, y1 [rad, unwrapped]."""
        rate = self.maneuver.slew_rate_rad_s
        segs = self.program.segments
        first = segs[0].yaw_start_rad
        out: list[dict[str, Any]] = []
        if self.entry_s > 0:
            d = slew_delta(first, self.start_yaw_rad, self.maneuver.direction_into(0))
            out.append({"kind": "slew", "t0": -self.entry_s, "t1": 0.0, "y0": first - d, "y1": first})
        for s in segs:
            out.append({"kind": s.kind, "t0": s.t_start_s, "t1": s.t_end_s, "y0": s.yaw_start_rad,
                        "y1": s.yaw_end_rad})
        out[-1]["t1"] = max(out[-1]["t1"], self.exit_start_s)  # a rounded exit command: the last stop holds on
        if self.exit_s > 0:
            y = segs[-1].yaw_end_rad
            d = slew_delta(self.end_yaw_rad, y, self.maneuver.exit_direction)
            out.append({"kind": "slew", "t0": out[-1]["t1"],
                        "t1": out[-1]["t1"] + slew_duration_s(d, rate, self.maneuver.slew_acceleration_rad_s2),
                        "y0": y, "y1": y + d})
        return out


def plan(maneuver: Maneuver, dt_s: float, steps_per_sample: int, start_yaw_rad: float | None,
         end_yaw_rad: float | None, exit_start_s: float | None = None) -> CommandPlan:
    """The command plan of ``maneuver`` flown on the grid ``dt_s`` x ``steps_per_sample``."""
    prog = flown_program(maneuver.stops(), maneuver.slew_rate_rad_s, dt_s, steps_per_sample,
                         slew_acceleration_rad_s2=maneuver.slew_acceleration_rad_s2)
    return CommandPlan(maneuver, prog, start_yaw_rad, end_yaw_rad,
                       prog.duration_s if exit_start_s is None else max(prog.duration_s, exit_start_s))


def rounded(p: CommandPlan, dt_s: float, steps_per_sample: int, time_resolution_s: float | None,
            angle_resolution_rad: float | None) -> CommandPlan:
    """``p`` with its commands on the spacecraft's resolution: every stop yaw a multiple of
    ``angle_resolution_rad``, every slew command (the end of a stop) a multiple of ``time_resolution_s`` after the
    first command. Each stop ends at its commanded end rounded to the nearest step of the resolution (at least one
    step of it long); the exit command is the calibration's end rounded up."""
    man = p.maneuver
    rate = man.slew_rate_rad_s
    yaws = list(man.stops_rad)
    if angle_resolution_rad:
        yaws = [round(y / angle_resolution_rad) * angle_resolution_rad for y in yaws]
        for i in range(1, len(yaws)):
            if abs(math.remainder(yaws[i] - yaws[i - 1], 2 * math.pi)) < 1e-12:
                raise ConfigError("--angle-resolution", f"stops {i} and {i + 1} round to the same yaw "
                                  f"{math.degrees(yaws[i]):g} deg", "give a finer angle resolution")
    dwells = list(man.dwells_s)
    entry = transition_s(p.start_yaw_rad, yaws[0], rate, man.direction_into(0), man.slew_acceleration_rad_s2)
    if time_resolution_s:
        res = time_resolution_s
        t = entry  # arrival at stop 1, from the first command
        for i in range(len(yaws)):
            end = round((t + dwells[i]) / res) * res
            if end - t < res:
                end = math.ceil((t + res) / res - 1e-9) * res
            dwells[i] = end - t
            if i + 1 < len(yaws):
                t = end + transition_s(yaws[i], yaws[i + 1], rate, man.direction_into(i + 1),
                                       man.slew_acceleration_rad_s2)
    out = plan(replace(man, stops_rad=tuple(yaws), dwells_s=tuple(dwells)), dt_s, steps_per_sample, p.start_yaw_rad,
               p.end_yaw_rad)
    if time_resolution_s:  # the exit command rounded up to the resolution (on the record's clock)
        res = time_resolution_s
        out = replace(out, exit_start_s=math.ceil((entry + out.program.duration_s) / res - 1e-9) * res - entry)
    return out


def table(p: CommandPlan, epoch: Epoch | None = None, orbit: Any = None) -> pd.DataFrame:
    """The command table (:data:`BASE_COLUMNS`, then UTC and quaternion columns): one row per segment."""
    rows = p.rows()
    rate, acc = p.maneuver.slew_rate_rad_s, p.maneuver.slew_acceleration_rad_s2
    y1 = np.array([r["y1"] for r in rows])
    data: dict[str, Any] = {
        "t_start_s": [r["t0"] for r in rows], "t_end_s": [r["t1"] for r in rows], "kind": [r["kind"] for r in rows],
        "yaw_start_deg": wrap_deg(np.degrees([r["y0"] for r in rows])),
        "yaw_end_deg": wrap_deg(np.degrees(y1)),
        "rate_deg_s": [0.0 if r["kind"] == "stop" else
                       math.degrees(_peak_rate(r, rate, acc)) for r in rows],
        # the way each slew turns (the sign of its rate): a slew round a keep-out range may be the long way
        "direction": ["" if r["kind"] == "stop" else (SlewDirection.POSITIVE.value if r["y1"] > r["y0"]
                                                      else SlewDirection.NEGATIVE.value) for r in rows],
        # the slew's profile: its acceleration limit [deg/s^2] (0: the rate steps to the limit) and its time at
        # the peak rate [s] (0 for a triangle); the accelerating and decelerating phases are (t_end - t_start -
        # coast_s) / 2 each
        "accel_deg_s2": [math.nan if r["kind"] == "stop" else math.degrees(acc or 0.0) for r in rows],
        "coast_s": [math.nan if r["kind"] == "stop" else
                    (slew_profile(r["y1"] - r["y0"], rate, acc).coast_s if acc else r["t1"] - r["t0"]) for r in rows],
    }
    if epoch is not None:
        data["t_start_utc"] = [utc_text(epoch.at(r["t0"])) for r in rows]
        data["t_end_utc"] = [utc_text(epoch.at(r["t1"])) for r in rows]
    t1 = np.array([r["t1"] for r in rows])
    state = inertial_state(orbit, t1)
    q_orb, _, q_in = body_quaternions(y1, *(state or (None, None)), continuous_signs=False)  # each row qc >= 0
    for j, c in enumerate(ORBITAL_Q_COLUMNS):
        data[c] = q_orb[:, j]
    if q_in is not None:
        for j, c in enumerate(INERTIAL_Q_COLUMNS[:4]):
            data[c] = q_in[:, j]
        data["inertial_frame"] = orbit.inertial_frame
    return pd.DataFrame(data)


def inertial_state(orbit: Any, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The orbit's inertial position and velocity at ``t_s`` [s, the orbit's clock], or None when the orbit's
    orientation or frame is not known (no inclination, an ephemeris CSV)."""
    if orbit is None or orbit.inertial_frame is None:
        return None
    try:
        return orbit.inertial_state_km(np.asarray(t_s, dtype=float))
    except ValueError as exc:
        raise ConfigError("orbit", f"does not cover the maneuver's window: {str(exc).splitlines()[0]}",
                          "give an ephemeris that covers the entry and exit slews too") from None


def samples(p: CommandPlan, step_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Times [s] every ``step_s`` from the table's first to its last time (both included) and the program yaw
    [rad, unwrapped] at them."""
    knots = p.knots()
    kt = knots[0]
    n = int(math.floor((kt[-1] - kt[0]) / step_s + 1e-9))
    t = kt[0] + step_s * np.arange(n + 1)
    if kt[-1] - t[-1] > 1e-9:
        t = np.append(t, kt[-1])
    return t, knot_yaw(t, knots)


def _peak_rate(r: dict[str, Any], rate_rad_s: float, accel_rad_s2: float | None) -> float:
    """A slew row's signed commanded (peak) rate [rad/s]; without an acceleration limit its mean rate."""
    d = r["y1"] - r["y0"]
    if accel_rad_s2:
        return math.copysign(slew_profile(d, rate_rad_s, accel_rad_s2).peak_rate_rad_s, d)
    return d / (r["t1"] - r["t0"])


def read_table(path) -> tuple[np.ndarray, ...]:
    """The program of a command table (``maneuver.csv``, :data:`BASE_COLUMNS`) as knots: times [s] on the
    record's clock and yaws [rad, unwrapped], and with acceleration-limited slews (``accel_deg_s2``, ``coast_s``)
    each piece's acceleration [rad/s^2]. Rows must be contiguous in time and in yaw (modulo a turn)."""
    where = str(path)
    try:
        df = pd.read_csv(path)
    except (OSError, ValueError) as exc:
        raise ConfigError(where, f"cannot read the command table: {exc}",
                          "give the maneuver.csv that calibopt wrote") from None
    missing = [c for c in ("t_start_s", "t_end_s", "kind", "yaw_start_deg", "yaw_end_deg") if c not in df.columns]
    if missing or df.empty:
        raise ConfigError(where, f"the command table lacks the column(s) {', '.join(missing) or '(no rows)'}",
                          f"a maneuver.csv has the columns {', '.join(BASE_COLUMNS)}")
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
    # each row's turn the way its direction (or else the sign of its rate) says, the short way round when the table
    # says neither (yaws may be wrapped; a slew round a keep-out range may be the long way)
    turn = np.remainder(y1 - y0 + np.pi, 2 * np.pi) - np.pi
    sign = np.zeros(turn.size)
    if "rate_deg_s" in df.columns:
        rate = pd.to_numeric(df["rate_deg_s"], errors="coerce").to_numpy(float)
        sign = np.where(np.isfinite(rate), np.sign(rate), 0.0)
    if "direction" in df.columns:
        d = df["direction"].fillna("").astype(str).str.strip().to_numpy()
        for i in np.flatnonzero((d != "") & (kinds == "slew")):
            if d[i] not in (SlewDirection.POSITIVE.value, SlewDirection.NEGATIVE.value):
                raise ConfigError(f"{where}: row {i + 1}, direction", f"is {d[i]!r}",
                                  "a slew turns positive or negative (empty for a stop)")
            sign[i] = 1.0 if d[i] == SlewDirection.POSITIVE.value else -1.0
    slew = (kinds == "slew") & (np.abs(turn) > 1e-12)
    turn = np.where(slew & (sign > 0) & (turn < 0), turn + 2 * np.pi, turn)
    turn = np.where(slew & (sign < 0) & (turn > 0), turn - 2 * np.pi, turn)
    kt = np.concatenate([[t0[0]], t1])
    ky = y0[0] + np.concatenate([[0.0], np.cumsum(turn)])
    acc = (pd.to_numeric(df["accel_deg_s2"], errors="coerce").to_numpy(float) if "accel_deg_s2" in df.columns
           else np.zeros(turn.size))
    profiled = slew & np.isfinite(acc) & (acc > 0)
    if not profiled.any():
        return kt, ky
    # acceleration-limited slews: each as its phases (accelerate, coast at the peak rate, decelerate)
    coast = (pd.to_numeric(df["coast_s"], errors="coerce").to_numpy(float) if "coast_s" in df.columns
             else np.full(turn.size, np.nan))
    out_t, out_y, out_a = [kt[0]], [ky[0]], []
    for i in range(turn.size):
        if not profiled[i]:
            out_t.append(kt[i + 1])
            out_y.append(ky[i + 1])
            out_a.append(0.0)
            continue
        dur, c = t1[i] - t0[i], coast[i]
        if not (np.isfinite(c) and 0.0 <= c < dur):
            raise ConfigError(f"{where}: row {i + 1}, coast_s", f"is {c!r} for a slew of {dur:g} s with an "
                              "acceleration limit", "give the time at the peak rate, 0 <= coast_s < the slew's "
                              "duration (0 for a triangle profile)")
        ta = 0.5 * (dur - c)
        a_rad = math.radians(float(acc[i]))
        if abs(a_rad * ta * (ta + c) - abs(turn[i])) > 1e-6 * max(abs(turn[i]), 1e-9):
            raise ConfigError(f"{where}: row {i + 1}", f"its profile (accel {acc[i]:g} deg/s^2, coast {c:g} s over "
                              f"{dur:g} s) turns {math.degrees(a_rad * ta * (ta + c)):.6g} deg, the row "
                              f"{math.degrees(abs(turn[i])):.6g} deg", "fix accel_deg_s2 / coast_s / the times")
        append_phases(out_t, out_y, out_a, SlewProfile(ta, c, a_rad * ta, a_rad), math.copysign(1.0, turn[i]))
        out_t[-1], out_y[-1] = kt[i + 1], ky[i + 1]
    return np.array(out_t), np.array(out_y), np.array(out_a)
