"""``calibopt simulate``: a study's telemetry, or a static sensor log, as files."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import calibopt
from calibopt.cli._common import _positive_seconds
from calibopt.errors import CalibOptError
from calibopt.outputs import check_user_file as _check_user_file
from calibopt.outputs import write_text as _write_text
from calibopt.sim import files


def command(args: argparse.Namespace) -> int:
    if (args.out is None) == (args.static_log is None):
        raise CalibOptError("give --out FILE (the maneuver's telemetry) or --static-log FILE (a sensor at rest), "
                            "one of them")
    target = Path(args.out or args.static_log)
    flag = "--out" if args.out else "--static-log"
    _check_user_file(target, [Path(args.study)], flag, args.force, "telemetry.csv")
    study = calibopt.load_study(args.study, need_maneuver=args.out is not None)
    if args.out:
        df = calibopt.telemetry_table(study, args.seed, args.ground_segment)
        what = "ground-segment telemetry (time_utc, yaw_deg, roll_arcsec, pitch_arcsec)" if args.ground_segment \
            else "telemetry"
        if args.ground_segment:
            print(f"calibopt: time stamps from {files.epoch_of(study)[1]}", file=sys.stderr)
    else:
        df = calibopt.static_log(study, args.sensor, args.duration, args.seed)
        what = f"a static {args.sensor} log of {args.duration:g} s"
    _write_text(target, df.to_csv(index=False, float_format="%.12g"))
    print(f"calibopt: wrote {what}, {len(df)} rows, to {target} (seed "
          f"{study.seed if args.seed is None else args.seed})")
    return 0


def add_parser(sub) -> None:
    """Register the command and its options on the subcommand parser ``sub``."""
    sim = sub.add_parser("simulate", help="the telemetry of a study's maneuver, or a static sensor log, as files")
    sim.add_argument("study", help="study YAML")
    sim.add_argument("--out", help="write one flight's telemetry here (t_s, psi_p_rad, eps_rad, mu_rad, lam_rad)")
    sim.add_argument("--ground-segment", action="store_true",
                     help="write it as a ground segment does: time_utc (ISO 8601 UTC), yaw_deg, roll_arcsec, "
                          "pitch_arcsec")
    sim.add_argument("--static-log", metavar="FILE", help="write a static log for calibopt noise-fit instead")
    sim.add_argument("--sensor", choices=("gyro", "ehs"), default="gyro", help="the static log's sensor (gyro)")
    sim.add_argument("--duration", type=_positive_seconds, default=4 * 3600.0, metavar="S",
                     help="the static log's length [s] (default 4 h)")
    sim.add_argument("--seed", type=int, help="noise seed (default: the study's)")
    sim.add_argument("--force", action="store_true", help="replace the file named by --out / --static-log")
    sim.set_defaults(func=command)
