"""``calibopt run``: fly a study: calibration passes, verification, reports, corrections."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

import calibopt
from calibopt import guards
from calibopt.cli._common import (
    DEFAULT_STUDY,
    _memory_option,
    _read_design_said,
)
from calibopt.design.export import window_note, with_design
from calibopt.ops import corrections as oc
from calibopt.outputs import check_output_dir, safe_name
from calibopt.units import ARCMIN


def command(args: argparse.Namespace) -> int:
    if args.study is None:
        study = calibopt.load_example(DEFAULT_STUDY)
        inputs: list[Path] = []
    else:
        study = calibopt.load_study(args.study, need_maneuver=not args.design)
        inputs = [Path(args.study)]
    design = None
    note = None
    if args.design:
        design = _read_design_said(args.design)
        study, before = with_design(study, design), study
        note = window_note(before, study)
        inputs.append(Path(args.design))
    out = Path(args.out) if args.out else Path("reports") / safe_name(study.name)
    check_output_dir(out, inputs)  # before the flight: a run that cannot write its folder does not fly

    guards.check(guards.run_estimate(study), args.max_memory, "this run",
                 "shorten maneuver.dwell_s or calibration.verify_s, raise simulation.dt_s, or fly fewer stops")
    results = calibopt.run_calibration(study, progress=True)
    if design is not None:
        results["design_file"] = design.record()
    if note is not None:  # said with the run's other warnings: on stderr, in results.json and the report
        results["warnings"] = [note, *results["warnings"]]
    corrections = calibopt.write_run(results, study, out)

    for w in results["warnings"]:
        print(f"calibopt: warning: {w}", file=sys.stderr)
    post = results["post_calibration_error_rad"]
    print(f"calibopt: {study.name}: post-calibration errors at yaw 0 [arcmin]: "
          + ", ".join(f"{k} {np.rad2deg(v) * 60:+.4f}" for k, v in post.items()) + f"; wrote {out}/")
    print(f"calibopt: {oc.console_text(corrections)} ({out / 'corrections.csv'})")
    orbit_part = results.get("orbit_attitude_error_rad") or {}
    if max(map(abs, orbit_part.values()), default=0.0) > 1e-3 * ARCMIN:
        print("calibopt: of these, the orbit alone holds [arcmin]: " + ", ".join(
            f"{k} {np.rad2deg(v) * 60:+.4f}" for k, v in results["orbit_attitude_error_rad"].items())
            + " (no calibration removes it: the frame's rates the flight software does not know, e.g. J2's turning "
              "about the vertical; gyrocompass.onboard_orbital_rate_mode: navigation_vector knows them)")
    return 0


def add_parser(sub) -> None:
    """Register the command and its options on the subcommand parser ``sub``."""
    run = sub.add_parser("run", help="run a calibration study (default: the embedded paper_fig3)")
    run.add_argument("study", nargs="?", help="study YAML (default: embedded paper_fig3)")
    run.add_argument("--out", help="output folder (default: reports/<study name>/)")
    run.add_argument("--design", help="fly this design.json's maneuver (stops, dwells, gains, slew rate)")
    _memory_option(run)
    run.set_defaults(func=command)
