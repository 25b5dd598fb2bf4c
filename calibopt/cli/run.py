"""``calibopt run``: fly a study: calibration passes, verification, reports, corrections."""

from __future__ import annotations

import argparse
import sys
from importlib import resources
from pathlib import Path

import numpy as np

from calibopt.cli._common import (
    DEFAULT_STUDY,
    _memory_option,
    _read_design_said,
)
from calibopt.outputs import check_output_dir as _check_output_dir
from calibopt.outputs import finite_json
from calibopt.outputs import publish as _publish
from calibopt.outputs import safe_name as _safe_name
from calibopt.outputs import staging as _staging
from calibopt.units import ARCMIN


def command(args: argparse.Namespace) -> int:
    from calibopt.calibration import run_study
    from calibopt.config import load_study, study_from_dict
    from calibopt.report import write_reports
    from calibopt.results import timeseries_frame
    from calibopt.telemetry import write_telemetry

    if args.study is None:
        from calibopt.config import parse_yaml

        text = resources.files("calibopt").joinpath(f"studies/{DEFAULT_STUDY}.yaml").read_text()
        study = study_from_dict(parse_yaml(text, DEFAULT_STUDY), DEFAULT_STUDY)
        inputs: list[Path] = []
    else:
        study = load_study(args.study, need_maneuver=not args.design)
        inputs = [Path(args.study)]
    design = None
    note = None
    if args.design:
        from calibopt.design.export import window_note, with_design

        design = _read_design_said(args.design)
        study, before = with_design(study, design), study
        note = window_note(before, study)
        inputs.append(Path(args.design))
    out = Path(args.out) if args.out else Path("reports") / _safe_name(study.name)
    _check_output_dir(out, inputs)
    from calibopt import guards

    guards.check(guards.run_estimate(study), args.max_memory, "this run",
                    "shorten maneuver.dwell_s or calibration.verify_s, raise simulation.dt_s, or fly fewer stops")
    from calibopt.progress import stage

    results = run_study(study, progress=stage)
    if design is not None:
        results = {**results, "design_file": design.record()}
    if note is not None:  # said with the run's other warnings: on stderr, in results.json and the report
        results = {**results, "warnings": [note, *results["warnings"]]}
    ts = timeseries_frame(results, study.simulation.record_every)
    from calibopt.ops import corrections as oc

    corrections = oc.from_run(results, study.raw)
    with _staging(out) as tmp_name:
        tmp = Path(tmp_name)
        for p in results["passes"]:
            write_telemetry(tmp / f"telemetry_pass{p['pass']}.csv", **p["_telemetry"])
        ts.to_csv(tmp / "timeseries.csv", index=False, float_format="%.10g")
        (tmp / "results.json").write_text(finite_json(results, "results.json"))
        (tmp / "corrections.json").write_text(finite_json(corrections, "corrections.json"))
        (tmp / "corrections.csv").write_text(oc.csv_text(corrections))
        write_reports(results, ts, study.raw, tmp)
        _publish(tmp, out)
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
