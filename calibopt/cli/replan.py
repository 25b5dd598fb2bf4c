"""``calibopt replan``: fit the telemetry of a design's flight so far and re-optimise the rest of it."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import calibopt
from calibopt.cli._common import _draws, _positive_seconds, _read_design_said, _read_telemetry, _telemetry_options
from calibopt.outputs import check_output_dir, safe_name
from calibopt.units import ARCSEC


def command(args: argparse.Namespace) -> int:
    study = calibopt.load_study(args.study, need_maneuver=False)
    inputs = [Path(args.study), Path(args.design), Path(args.telemetry)]
    out = Path(args.out) if args.out else Path("reports") / f"{safe_name(study.name)}_replan"
    check_output_dir(out, inputs)  # before the re-plan: one that cannot be written is not made
    design = _read_design_said(args.design)
    tel = _read_telemetry(args, study)
    if args.until is not None:
        tel = tel.keep(tel.t_s <= args.until + 1e-9)
    result = calibopt.replan(study, design, tel, telemetry_path=args.telemetry, draws=args.draws, progress=True)
    calibopt.write_replan(result, study, out)
    a, b = result["as_planned"]["predicted_rms_rad"], result["replanned"]["predicted_rms_rad"]
    if result["noise"].get("re_estimated"):
        print(f"calibopt: warning: the telemetry contradicts the declared noise (p = {result['noise']['p_value']:.2g}):"
              f" every noise sigma x {result['noise']['scale']:.3f} for the fit and the re-plan", file=sys.stderr)
    verdict = "the plan is kept (the re-plan is not better)" if result["kept_plan"] else "re-planned"
    print(f"calibopt: {study.name}: {verdict}; {len(result['remaining']['stops'])} stop(s) from t = "
          f"{result['prefix']['t_replan_s']:.1f} s in the {result['budget']['remaining_s']:.0f} s left; predicted "
          "RMS [arcsec] as planned / re-planned: "
          + ", ".join(f"{ax} {a[ax] / ARCSEC:.2f} / {b[ax] / ARCSEC:.2f}" for ax in a)
          + f" ({result['replan_s']:.1f} s); wrote {out}/")
    return 0


def add_parser(sub) -> None:
    """Register the command and its options on the subcommand parser ``sub``."""
    p = sub.add_parser("replan", help="re-optimise the rest of a design from the telemetry of its flight so far")
    p.add_argument("study", help="the study YAML the design belongs to (its designed_study.yaml does)")
    p.add_argument("--design", required=True, help="the design.json being flown")
    p.add_argument("--telemetry", required=True, help="telemetry CSV of the flight so far (t = 0 at the first stop)")
    p.add_argument("--out", help="output folder (default: reports/<study name>_replan/)")
    p.add_argument("--until", type=_positive_seconds, metavar="S",
                   help="use the telemetry up to S seconds only (a what-if of the data ending there)")
    p.add_argument("--draws", type=_draws, help="Monte Carlo draws of both plans, >= 2 (default: monte_carlo.draws)")
    _telemetry_options(p)
    p.set_defaults(func=command)
