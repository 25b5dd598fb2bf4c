"""``calibopt design``: optimise the maneuver and validate it by Monte Carlo against the four-position method."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import calibopt
from calibopt.choices import Executor, values
from calibopt.cli._common import (
    _draws,
)
from calibopt.design.campaign import check_scheduler
from calibopt.errors import CalibOptError
from calibopt.outputs import check_output_dir, safe_name


def command(args: argparse.Namespace) -> int:
    study = calibopt.load_study(args.study, need_maneuver=False)
    out = Path(args.out) if args.out else Path("reports") / f"{safe_name(study.name)}_design"
    check_output_dir(out, [Path(args.study)])  # before the optimisation: a design that cannot be written is not run
    if Executor(args.executor) is Executor.DASK:
        try:
            import dask.distributed  # noqa: F401
        except ImportError:
            raise CalibOptError("--executor dask needs Dask distributed (pip install 'calibopt[dask]')") from None
        if args.scheduler:
            check_scheduler(args.scheduler)  # before the optimisation, not after it
    results = calibopt.run_design(study, args.draws, args.executor, progress=True, gm_variant=not args.no_gm_variant,
                                  scheduler=args.scheduler)
    calibopt.write_design(results, study, out)
    r = results["variants"]["realistic"]["ratio_optimised_lsq_to_closed_form"]
    d = results["design"]
    rep = results["variants"]["realistic"].get("repeated_attitude")
    if rep:
        print(f"calibopt: note: {rep['note']}", file=sys.stderr)
    for name, v in results["variants"].items():
        for flag in v["monte_carlo_flags"]:
            print(f"calibopt: warning: Monte Carlo ({name}): {flag}", file=sys.stderr)
    print(f"calibopt: {study.name}: {len(d['stops'])} stops, {d['total_time_s']:.0f} s; "
          "optimised lsq / four-position closed form (Monte Carlo RMS): "
          + ", ".join(f"{k} {v:.3f}" for k, v in r.items()) + f"; wrote {out}/")
    return 0


def add_parser(sub) -> None:
    """Register the command and its options on the subcommand parser ``sub``."""
    des = sub.add_parser("design", help="optimise the calibration maneuver and validate it by Monte Carlo")
    des.add_argument("study", help="study YAML with design, priors and noise sections")
    des.add_argument("--out", help="output folder (default: reports/<study name>_design/)")
    des.add_argument("--draws", type=_draws, help="Monte Carlo draws, >= 2 (default: monte_carlo.draws, 200)")
    des.add_argument("--executor", choices=values(Executor), default=Executor.LOCAL.value,
                     help="local process pool (default) or Dask distributed")
    des.add_argument("--scheduler", help="Dask scheduler address (default: a LocalCluster)")
    des.add_argument("--no-gm-variant", action="store_true",
                     help="skip the comparison with the Earth-sensor Gauss-Markov term off")
    des.set_defaults(func=command)
