"""``calibopt run``: fly a study: calibration passes, verification, reports, corrections."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

import calibopt
from calibopt import guards
from calibopt.cli._common import (
    DEFAULT_STUDY,
    _draws,
    _memory_option,
    _read_design_said,
)
from calibopt.design.export import window_note, with_design
from calibopt.errors import CalibOptError
from calibopt.ops import corrections as oc
from calibopt.outputs import check_output_dir, safe_name
from calibopt.units import ARCMIN, ARCSEC


def command(args: argparse.Namespace) -> int:
    if args.study is None:
        study = calibopt.load_example(DEFAULT_STUDY)
        inputs: list[Path] = []
    else:
        study = calibopt.load_study(args.study, need_maneuver=not args.design)
        inputs = [Path(args.study)]
    design = None
    note = None
    before = study
    if args.design:
        design = _read_design_said(args.design)
        study, before = with_design(study, design), study
        note = window_note(before, study)
        inputs.append(Path(args.design))
    out = Path(args.out) if args.out else Path("reports") / safe_name(study.name)
    adaptive_opts = (args.draws, args.truth_noise_scale, args.truth_loop_percent, args.truth_gap)
    if args.replan_at is None and any(v is not None for v in adaptive_opts):
        raise CalibOptError("--draws, --truth-noise-scale, --truth-loop-percent and --truth-gap go with --replan-at")
    if args.replan_at is not None and design is None:
        raise CalibOptError("--replan-at re-plans a design in flight: give it with --design design.json")
    check_output_dir(out, inputs)  # before the flight: a run that cannot write its folder does not fly
    if args.replan_at is not None:
        return _adaptive(args, before, design, out, inputs)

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


def _adaptive(args: argparse.Namespace, study, design, out: Path, inputs: list[Path]) -> int:
    """``--replan-at``: the design flown with re-plans in flight against it flown as planned, on the same draws."""
    rec = calibopt.run_adaptive(study, design, args.replan_at, draws=args.draws or 1,
                                truth_noise_scale=args.truth_noise_scale or 1.0,
                                truth_loop_percent=args.truth_loop_percent or 0.0,
                                truth_gaps_s=tuple(args.truth_gap or ()), progress=True)
    calibopt.write_adaptive(rec, study, out, inputs)
    f, a = rec["fixed"]["rms_rad"], rec["adaptive"]["rms_rad"]
    print(f"calibopt: {study.name}: re-planned at {', '.join(f'{t:g}' for t in rec['replan_at_s'])} s over "
          f"{rec['draws']} draw(s); RMS post-calibration excess error [arcsec] fixed / adaptive: "
          + ", ".join(f"{ax} {f[ax] / ARCSEC:.2f} / {a[ax] / ARCSEC:.2f}" for ax in f)
          + f" (a re-plan {rec['replan_s_mean']:.1f} s); wrote {out}/")
    return 0


def _times(text: str) -> tuple[float, ...]:
    try:
        out = tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected times in seconds separated by commas, got {text!r}") from None
    if not out or any(not math.isfinite(t) or t <= 0 for t in out) or list(out) != sorted(set(out)):
        raise argparse.ArgumentTypeError(f"expected increasing times > 0 s, e.g. 1200,2000; got {text!r}")
    return out


def _window(text: str) -> tuple[float, float]:
    try:
        a, b = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected FROM,TO in seconds, got {text!r}") from None
    if not (math.isfinite(a) and math.isfinite(b) and 0 <= a < b):
        raise argparse.ArgumentTypeError(f"expected 0 <= FROM < TO, got {text!r}")
    return a, b


def add_parser(sub) -> None:
    """Register the command and its options on the subcommand parser ``sub``."""
    run = sub.add_parser("run", help="run a calibration study (default: the embedded paper_fig3)")
    run.add_argument("study", nargs="?", help="study YAML (default: embedded paper_fig3)")
    run.add_argument("--out", help="output folder (default: reports/<study name>/)")
    run.add_argument("--design", help="fly this design.json's maneuver (stops, dwells, gains, slew rate)")
    run.add_argument("--replan-at", type=_times, metavar="T1[,T2...]",
                     help="fly the design in simulation with re-plans in flight at these times [s from the first "
                          "stop's start] (fly to T1, fit, re-plan, fly on), against it flown as planned")
    run.add_argument("--draws", type=_draws, help="with --replan-at: draws of both arms, >= 2 (default: one flight)")
    run.add_argument("--truth-noise-scale", type=float, metavar="K",
                     help="with --replan-at: the flight's every noise sigma K times the declared")
    run.add_argument("--truth-gap", type=_window, action="append", metavar="FROM,TO",
                     help="with --replan-at: the Earth sensor blind from FROM to TO [s from the window's start] "
                          "without the design having planned for it (repeat for more)")
    run.add_argument("--truth-loop-percent", type=float, metavar="P",
                     help="with --replan-at: the loop that flies P %% off the declared (a finite attitude loop's "
                          "natural frequency; with the ideal attitude loop the gyrocompass gains)")
    _memory_option(run)
    run.set_defaults(func=command)
