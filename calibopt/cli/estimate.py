"""``calibopt estimate``: the corrections from a telemetry file, with their report and corrections.csv."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import calibopt
from calibopt import guards
from calibopt.choices import Method, values
from calibopt.cli._common import (
    _force_option,
    _memory_option,
    _read_telemetry,
    _telemetry_options,
)
from calibopt.errors import OutputError, ResultError
from calibopt.ops import corrections as oc
from calibopt.outputs import check_json_target as _check_json_target
from calibopt.outputs import check_output_dir as _check_output_dir
from calibopt.outputs import check_user_file as _check_user_file
from calibopt.outputs import finite_json
from calibopt.outputs import write_json as _write_json
from calibopt.outputs import write_together as _write_together


def command(args: argparse.Namespace) -> int:
    study = calibopt.load_study(args.config, need_maneuver=False)
    _check_json_target(args.json, [Path(args.telemetry), Path(args.config)], args.force)
    if args.report:
        _check_output_dir(Path(args.report), [Path(args.telemetry), Path(args.config)])
    if args.corrections:
        folder = Path(args.corrections)
        if folder.exists() and not folder.is_dir():
            raise OutputError(f"--corrections {folder} is a file; give a folder (corrections.json and "
                              "corrections.csv are written in it)")
        if folder.is_dir():
            for name in ("corrections.json", "corrections.csv"):
                _check_user_file(folder / name, [Path(args.telemetry), Path(args.config)], "--corrections",
                                 args.force, name)
    tel = _read_telemetry(args, study)
    if args.method == Method.LSQ.value:
        guards.check(guards.telemetry_estimate(tel, study.estimation_spec()), args.max_memory,
                        "least squares on this telemetry", "estimate a shorter span of telemetry at a time")
    result = calibopt.estimate(tel, study.estimation_spec(), args.method)
    if tel.epoch_utc is not None:  # the absolute time of the record's t = 0, kept in every output
        result["telemetry_epoch_utc"] = tel.epoch_utc
        result["telemetry_time_scale"] = tel.time_scale
    if "orbit" in result:
        from calibopt.report.orbit_text import orbit_model

        print(f"calibopt: orbit: {orbit_model(result['orbit'])}", file=sys.stderr)
    for w in result.get("warnings", []):
        print(f"calibopt: warning: {w}", file=sys.stderr)
    if not result.success:
        if not args.keep_failed:
            raise ResultError(f"{args.method}: {result['message']}; nothing written (--keep-failed writes the "
                              "failed fit with status: failed)")
        _write_json(result, args.json, [Path(args.telemetry), Path(args.config)], args.force)
        print(f"calibopt: error: {args.method}: {result['message']}; wrote the failed fit (status: failed)",
              file=sys.stderr)
        return ResultError.exit_code

    rec = calibopt.corrections(result, study, args.telemetry)
    if args.report:  # calibopt's own output folder: the report, the result and the corrections, together
        calibopt.write_estimate(result, study, Path(args.report), args.telemetry)
    if args.corrections:
        folder = Path(args.corrections)
        folder.mkdir(parents=True, exist_ok=True)
        _write_together([(folder / "corrections.json", finite_json(rec, "corrections.json")),
                         (folder / "corrections.csv", oc.csv_text(rec))])
    if args.json or not (args.report or args.corrections):  # printed when it goes nowhere else
        _write_json(result, args.json, [Path(args.telemetry), Path(args.config)], args.force)
    if args.json or args.corrections or args.report:
        wrote = ", ".join(str(p) for p in (args.json, args.corrections and Path(args.corrections) / "corrections.csv",
                                           args.report and f"{args.report}/") if p)
        print(f"calibopt: {args.method}: {oc.console_text(rec)}; wrote {wrote}")
    return 0


def add_parser(sub) -> None:
    """Register the command and its options on the subcommand parser ``sub``."""
    est = sub.add_parser("estimate", help="estimate corrections from a telemetry CSV")
    _force_option(est, "--json / --corrections")
    est.add_argument("telemetry", help="CSV with t_s, psi_p_<unit>, eps_<unit>, mu_<unit> [, lam_<unit>]")
    est.add_argument("--config", required=True, help="study-style YAML (orbit, gyrocompass.gains)")
    est.add_argument("--method", default=Method.LSQ.value, choices=values(Method),
                     help="lsq: least squares on every sample (default); four-position: the paper's eq. (14)")
    est.add_argument("--json", help="write the result here (default: print it)")
    est.add_argument("--report", metavar="DIR",
                     help="write report.html and report.pdf (residuals over time, their autocorrelation and "
                          "histogram, the estimates' correlation, the slew test), estimate.json and the corrections "
                          "into this output folder (replaced whole; never a folder calibopt did not write)")
    est.add_argument("--corrections", metavar="DIR",
                     help="write corrections.json and corrections.csv (the on-board parameters to upload, in the "
                          "study's units, with 1 and 3 sigma) in this folder")
    est.add_argument("--keep-failed", action="store_true",
                     help="write a fit that failed too (status: failed, no sigmas); the exit code stays 4")
    est.add_argument("--maneuver", metavar="CSV",
                     help="the flown command table (maneuver.csv: exact slew times, on the telemetry's clock); "
                          "default: the slews' start and end found from the psi_p samples")
    _telemetry_options(est)
    _memory_option(est)
    est.set_defaults(func=command)
