"""``calibopt maneuver``: a design file as the command table, its JSON record and the CCSDS AEM."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import calibopt
from calibopt.cli._common import (
    _force_option,
    _number_type,
    _positive_seconds,
)
from calibopt.errors import CalibOptError
from calibopt.outputs import check_user_file as _check_user_file
from calibopt.outputs import finite_json
from calibopt.outputs import write_together as _write_together


def command(args: argparse.Namespace) -> int:
    targets = [(flag, getattr(args, flag.strip("-").replace("-", "_"))) for flag in ("--csv", "--json", "--aem")]
    targets = [(f, t) for f, t in targets if t]
    if not targets:
        raise CalibOptError("give at least one of --csv FILE, --json FILE, --aem FILE")
    names = [Path(t).resolve() for _, t in targets]
    if len(set(names)) < len(names):
        raise CalibOptError("--csv, --json and --aem must name different files")
    inputs = [Path(args.design)] + ([Path(args.study)] if args.study else [])
    for flag, t in targets:
        _check_user_file(t, inputs, flag, args.force, {"--csv": "maneuver.csv", "--json": "maneuver.json",
                                                        "--aem": "maneuver.aem"}[flag])
    out = calibopt.export_maneuver(args.design, args.study, args.start_utc, args.time_resolution,
                                   args.angle_resolution, args.aem_step, args.dt, args.sample_period,
                                   aem=bool(args.aem))
    for note in out.notes:
        print(f"calibopt: note: {note}", file=sys.stderr)
    d_total = out.record["design_total_time_s"]
    if d_total is not None and out.record["window_s"] > d_total + out.record["grid"]["ehs_sample_period_s"]:
        print(f"calibopt: warning: the commands take {out.record['window_s']:.3f} s (entry and exit slews "
              f"included), the design file says total_time_s {d_total:g} s", file=sys.stderr)
    texts = {"--csv": lambda: out.table.to_csv(index=False, float_format="%.15g"),
             "--json": lambda: finite_json(out.record, "maneuver.json"), "--aem": lambda: out.aem}
    _write_together([(Path(t), texts[f]()) for f, t in targets])
    rec = out.record
    when = f", {rec['epoch']['first_command_utc']} to {rec['epoch']['last_command_end_utc']}" if rec["epoch"] else ""
    print(f"calibopt: {len(out.table)} rows (entry slew {rec['entry_slew_s']:.1f} s, exit slew "
          f"{rec['exit_slew_s']:.1f} s), window {rec['window_s']:.3f} s{when}; wrote "
          + ", ".join(t for _, t in targets))
    return 0


def add_parser(sub) -> None:
    """Register the command and its options on the subcommand parser ``sub``."""
    man = sub.add_parser("maneuver", help="the design as operations fly it: command table (CSV, JSON) and CCSDS AEM")
    _force_option(man, "--csv / --json / --aem")
    man.add_argument("design", help="design.json (written by calibopt design, or by hand)")
    man.add_argument("--csv", help="write the command table here (t_start_s,t_end_s,kind,yaw_start_deg,yaw_end_deg,"
                                   "rate_deg_s,direction,accel_deg_s2,coast_s, then t_start_utc,t_end_utc and "
                                   "quaternions)")
    man.add_argument("--json", help="write the table with its conventions, epoch and rounding here")
    man.add_argument("--aem", help="write a CCSDS Attitude Ephemeris Message (KVN) of the planned attitude here")
    man.add_argument("--study", help="the study the design belongs to (default: designed_study.yaml beside the "
                                     "design file): entry/exit attitudes, epoch, orbit, prediction")
    man.add_argument("--start-utc", metavar="ISO", help="UTC of the first command (the entry slew), e.g. "
                                                        "2026-12-18T10:00:00Z")
    man.add_argument("--time-resolution", type=_positive_seconds, metavar="S",
                     help="round every command time to a multiple of S seconds (the prediction is recomputed)")
    man.add_argument("--angle-resolution", type=_number_type("deg", False), metavar="DEG",
                     help="round every stop yaw to a multiple of DEG degrees (the prediction is recomputed)")
    man.add_argument("--aem-step", type=_positive_seconds, default=1.0, metavar="S",
                     help="time step of the AEM's attitude lines [s] (default 1)")
    man.add_argument("--dt", type=_positive_seconds, default=None,
                     help="RK4 step [s], only for a design file without dt_s (default 0.2)")
    man.add_argument("--sample-period", type=_positive_seconds, default=None,
                     help="Earth-sensor sample period [s], only for a design file without ehs_sample_period_s "
                          "(default 1.0)")
    man.set_defaults(func=command)
