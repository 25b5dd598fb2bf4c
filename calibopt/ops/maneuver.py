"""``calibopt maneuver``: a design file as the command table, JSON and CCSDS AEM operations upload
(docs/operations.md). The grid is the design's; the entry and exit slews, the epoch, the orbit and the prediction
for rounded commands come from the study (``--study``, else ``designed_study.yaml`` beside the design file)."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from datetime import timedelta
from pathlib import Path
from typing import Any

import numpy as np

from calibopt.config import load_study
from calibopt.design.export import read_design, repeated_attitude_note, with_design
from calibopt.design.run import predict
from calibopt.errors import CalibOptError, ConfigError
from calibopt.ops import commands as oc
from calibopt.ops.aem import aem_text
from calibopt.sections import Maneuver
from calibopt.sim.noise import NoiseModel
from calibopt.timescales import parse_utc, utc_text
from calibopt.units import ARCSEC

#: How the table's times and quaternions are to be read (in the JSON and the docs).
TIME_ORIGIN = ("t_start_s / t_end_s count from the start of the first stop (the calibration record's t = 0, the clock "
               "of the telemetry calibopt writes and of calibopt estimate --maneuver); the entry slew has negative "
               "times; *_utc columns are UTC")
QUATERNION_CONVENTION = ("scalar last (q1, q2, q3, qc), passive: C(q) = (qc^2 - |q|^2) I + 2 q q^T - 2 qc [q x] maps "
                         "a vector's components in the reference frame to the body frame (CCSDS A2B); the commanded "
                         "attitude at the row's end; orbital frame: the paper's X0 along the motion, Y0 up, Z0 = "
                         "-orbit normal, the body turned by the program yaw about Y0")


@dataclass
class ManeuverExport:
    """What ``calibopt maneuver`` writes: the table, its JSON record, the AEM text (None without an epoch)."""

    table: Any
    record: dict[str, Any]
    aem: str | None
    notes: list[str]


def _study_for(design_path: str, study_path: str | None):
    if study_path is None:
        beside = Path(design_path).parent / "designed_study.yaml"
        if not beside.is_file():
            return None, None
        study_path = str(beside)
    return load_study(study_path, need_maneuver=False), study_path


def _grid(d, dt_s: float | None, sample_period_s: float | None) -> tuple[float, float, int, str]:
    """The RK4 step and sample period [s], and the steps per sample: the design file's; the options only where the
    file has none."""
    out, source = [], []
    for name, given, flag, default in (("dt_s", d.dt_s, "--dt", 0.2),
                                       ("ehs_sample_period_s", d.sample_period_s, "--sample-period", 1.0)):
        opt = dt_s if flag == "--dt" else sample_period_s
        if given is not None:
            if opt is not None and abs(opt - given) > 1e-9 * given:
                raise CalibOptError(f"{flag} {opt:g} s differs from the design file's {name} {given:g} s (the table "
                                    f"is flown on the design's grid); leave {flag} out")
            out.append(given)
            source.append(f"{name} from the design file")
        else:
            out.append(default if opt is None else opt)
            source.append(f"{name} {'default' if opt is None else flag} (the design file gives none)")
    dt, ts = out
    try:
        m = NoiseModel(ehs_sample_period_s=ts).steps_per_sample(dt)  # the one check of the sample grid
    except ValueError:
        raise CalibOptError(f"the sample period {ts:g} s is not a whole multiple of the RK4 step {dt:g} s") from None
    return dt, ts, m, "; ".join(source)


def _epoch(start_utc: str | None, study, entry_s: float) -> oc.Epoch | None:
    if start_utc is not None:
        try:
            t = parse_utc(start_utc, "--start-utc")
        except ValueError as exc:
            raise CalibOptError(f"{exc}; give e.g. --start-utc 2026-12-18T10:00:00Z") from None
        return oc.Epoch(t + timedelta(seconds=entry_s), "--start-utc (the entry slew's command)")
    return None if study is None else oc.study_epoch(study, entry_s)


def export(design_path: str, study_path: str | None = None, start_utc: str | None = None,
           time_resolution_s: float | None = None, angle_resolution_deg: float | None = None,
           aem_step_s: float = 1.0, dt_s: float | None = None, sample_period_s: float | None = None,
           want_aem: bool = False) -> ManeuverExport:
    """The command table, its JSON record and (``want_aem``) the AEM of the design file at ``design_path``."""
    study, study_file = _study_for(design_path, study_path)
    return export_design(read_design(design_path), study, study_file, start_utc, time_resolution_s,
                         angle_resolution_deg, aem_step_s, dt_s, sample_period_s, want_aem)


def export_design(d, study=None, study_file: str | None = None, start_utc: str | None = None,
                  time_resolution_s: float | None = None, angle_resolution_deg: float | None = None,
                  aem_step_s: float = 1.0, dt_s: float | None = None, sample_period_s: float | None = None,
                  want_aem: bool = False) -> ManeuverExport:
    """:func:`export` of a checked design file ``d`` (:class:`~calibopt.design.export.DesignFile`) and its study."""
    notes = [d.edited_note] if d.edited else []
    if d.slew_rate_rad_s is None:
        raise ConfigError(f"{d.path}: slew_rate_deg_s", "is required to build the command table",
                          "add slew_rate_deg_s to the design file")
    dt, ts, m, grid_source = _grid(d, dt_s, sample_period_s)
    start, end = d.start_yaw_rad, d.end_yaw_rad
    for which, v in (("start", start), ("end", end)):
        if v is None:
            notes.append(f"the design file gives no {which}_yaw_deg: the {which} attitude is "
                         + ("the study's" if study is not None else "the operational yaw 0"))
    if start is None:
        start = 0.0 if study is None else study.maneuver.operational_start_yaw_rad
    if end is None:
        end = 0.0 if study is None else study.maneuver.operational_end_yaw_rad
    gains = None if d.gains is None else (d.gains,) * len(d.stops_rad)
    acc = d.slew_acceleration_rad_s2
    if acc is None and study is not None:
        acc = study.maneuver.slew_acceleration_rad_s2
    # the design's maneuver as flown: its slews' directions (round a keep-out) and acceleration limit too
    man = Maneuver(d.stops_rad, d.dwells_s, d.slew_rate_rad_s, gains, slew_directions=d.directions,
                   exit_direction=d.exit_direction, slew_acceleration_rad_s2=acc)
    designed = oc.plan(man, dt, m, start, end)
    flown = designed
    rounding: dict[str, Any] = {"time_resolution_s": time_resolution_s, "angle_resolution_deg": angle_resolution_deg}
    if time_resolution_s or angle_resolution_deg:
        flown = oc.rounded(designed, dt, m, time_resolution_s,
                           None if angle_resolution_deg is None else math.radians(angle_resolution_deg))
        dy = np.degrees(np.abs(np.array(flown.maneuver.stops_rad) - np.array(designed.maneuver.stops_rad)))
        dd = np.abs(np.array(flown.maneuver.dwells_s) - np.array(designed.maneuver.dwells_s))
        rounding.update({"max_yaw_change_deg": float(dy.max()), "max_dwell_change_s": float(dd.max()),
                         "window_change_s": flown.window_s - designed.window_s})
    epoch = _epoch(start_utc, study, flown.entry_s)
    orbit = None if study is None else study.loop.orbit
    table = oc.table(flown, epoch, orbit)
    if epoch is None and want_aem:
        raise CalibOptError("a CCSDS AEM needs absolute times: give --start-utc ISO (the entry slew's command), "
                            "maneuver.start_utc or orbit.t0_utc in the study (--study)")
    record: dict[str, Any] = {
        "design": d.record(), "study": study_file, "grid": {"dt_s": dt, "ehs_sample_period_s": ts,
                                                            "source": grid_source},
        "start_yaw_deg": math.degrees(start), "end_yaw_deg": math.degrees(end),
        "entry_slew_s": flown.entry_s, "exit_slew_s": flown.exit_s, "window_s": flown.window_s,
        "design_total_time_s": d.total_time_s,
        "epoch": None if epoch is None else {"first_command_utc": utc_text(epoch.at(flown.t_first_s)),
                                             "first_stop_utc": utc_text(epoch.first_stop_utc),
                                             "last_command_end_utc": utc_text(epoch.at(flown.t_last_s)),
                                             "source": epoch.source},
        "time_origin": TIME_ORIGIN, "quaternion_convention": QUATERNION_CONVENTION,
        "inertial_frame": None if "inertial_frame" not in table else orbit.inertial_frame,
        "rounding": rounding,
        "stops": [{"yaw_deg": float(oc.wrap_deg(math.degrees(y))), "dwell_s": float(w)}
                  for y, w in zip(flown.maneuver.stops_rad, flown.maneuver.dwells_s)],
    }
    if "inertial_frame" not in table:
        record["inertial_note"] = ("no inertial attitude: " + ("no study given (--study)" if study is None else
                                   "the orbit's orientation or frame is not known (give orbit.inclination_deg, a "
                                   "TLE/OMM or a CCSDS OEM)"))
    rep = repeated_attitude_note(flown.maneuver.stops_rad)
    if rep:
        record["repeated_attitude"] = rep
        notes.append(rep)
    if time_resolution_s or angle_resolution_deg:
        record["prediction"] = _prediction(study, d, designed.maneuver, flown.maneuver)
        notes.append(record["prediction"]["statement"])
    # a stop has no slew profile: its accel_deg_s2 / coast_s are empty cells in the CSV, null in the JSON
    record["rows"] = [{k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in row.items()}
                      for row in table.to_dict(orient="records")]
    aem = None
    if want_aem:
        name = study.name if study is not None else Path(d.path).stem
        aem = aem_text(flown, epoch, aem_step_s, name, orbit,
                       comments=(f"calibopt maneuver {d.path} (sha256 {d.sha256[:16]})",
                                 "planned attitude of the calibration maneuver: entry slew, stops, slews, exit slew"))
    return ManeuverExport(table, record, aem, notes)


def _prediction(study, d, designed: Maneuver, rounded: Maneuver) -> dict[str, Any]:
    """The design's prediction for the commands as designed and as rounded (the study's noise and loop)."""
    if study is None:
        raise CalibOptError("rounding the commands changes the maneuver, and its prediction needs the study: give "
                            "--study STUDY.yaml (calibopt uses designed_study.yaml beside the design file when it "
                            "is there)")
    base = with_design(study, d)
    out: dict[str, Any] = {}
    for label, man in (("as_designed", designed), ("as_commanded", rounded)):
        out[label] = predict(replace(base, maneuver=replace(base.maneuver, stops_rad=man.stops_rad,
                                                            dwells_s=man.dwells_s)))
    if "predicted_excess_rms_rad" not in out["as_designed"]:
        raise CalibOptError(out["as_designed"].get("predicted_note", "the study cannot predict the design"))
    a, b = out["as_designed"]["predicted_excess_rms_rad"], out["as_commanded"]["predicted_excess_rms_rad"]
    out["ratio_commanded_to_designed"] = {ax: b[ax] / a[ax] for ax in a}
    worst = max(out["ratio_commanded_to_designed"].values())
    out["statement"] = ("prediction recomputed for the rounded commands: post-calibration excess error "
                        + ", ".join(f"{ax} {b[ax] / ARCSEC:.3f}\" (designed {a[ax] / ARCSEC:.3f}\")" for ax in a)
                        + f"; worst ratio {worst:.4f}")
    return out
