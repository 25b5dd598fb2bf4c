"""``calibopt noise-fit``: noise terms from the Allan deviation of a static log."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import calibopt
from calibopt import noise_fit as nf
from calibopt.cli._common import _force_option
from calibopt.errors import OutputError
from calibopt.outputs import check_user_file as _check_user_file
from calibopt.outputs import write_together as _write_together


def command(args: argparse.Namespace) -> int:
    target = Path(args.yaml)
    _check_user_file(target, [Path(args.log)], "--yaml", args.force, "noise.yaml")
    if args.plot:
        if Path(args.plot).suffix.lower() != ".png":
            raise OutputError(f"--plot {args.plot}: give a .png file name")
        _check_user_file(args.plot, [Path(args.log), target], "--plot", args.force, "allan.png")
    fit = calibopt.fit_noise(args.log, args.sensor)
    log, sec = fit.log, fit.noise_section
    for w in fit.warnings:
        print(f"calibopt: warning: {log.path}: {w}", file=sys.stderr)
    text = nf.yaml_text(fit, log)
    # both outputs made beside their targets first, then renamed: they appear together or not at all
    _write_together([*([(Path(args.plot), lambda tmp: nf.plot(fit, tmp))] if args.plot else []), (target, text)])
    print(f"calibopt: {args.sensor} noise from {log.data.shape[0]} samples every {log.sample_period_s:g} s: "
          + ", ".join(f"{k} {v:.4g}" for k, v in sec.items()) + f"; wrote {target}"
          + (f" and {args.plot}" if args.plot else ""))
    return 0


def add_parser(sub) -> None:
    """Register the command and its options on the subcommand parser ``sub``."""
    nfit = sub.add_parser("noise-fit", help="fit noise terms to the Allan deviation of a static sensor log")
    _force_option(nfit, "--yaml / --plot")
    nfit.add_argument("log", help="static log CSV: t_s, wx_<rate>, wy_<rate>, wz_<rate> (gyro) or t_s, "
                                  "eps_<angle>, mu_<angle> (ehs)")
    nfit.add_argument("--sensor", required=True, choices=["gyro", "ehs"], help="which sensor the log is from")
    nfit.add_argument("--yaml", required=True, help="write the fitted noise: section here")
    nfit.add_argument("--plot", help="write a PNG of the Allan deviation and the fit here")
    nfit.set_defaults(func=command)
