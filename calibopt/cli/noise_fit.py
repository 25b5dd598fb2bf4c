"""``calibopt noise-fit``: noise terms from the Allan deviation of a static log."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from calibopt.errors import OutputError
from calibopt.outputs import check_user_file as _check_user_file
from calibopt.outputs import temporary_beside as _temporary_beside


def command(args: argparse.Namespace) -> int:
    from calibopt import noise_fit as nf

    log = nf.read_log(args.log, args.sensor)
    target = Path(args.yaml)
    _check_user_file(target, [Path(args.log)], "--yaml", args.force, "noise.yaml")
    if args.plot:
        if Path(args.plot).suffix.lower() != ".png":
            raise OutputError(f"--plot {args.plot}: give a .png file name")
        _check_user_file(args.plot, [Path(args.log), target], "--plot", args.force, "allan.png")
    fit = nf.fit_log(log)
    for w in fit.warnings:
        print(f"calibopt: warning: {log.path}: {w}", file=sys.stderr)
    text = nf.yaml_text(fit, log)
    # both outputs made beside their targets first, then renamed: they appear together or not at all
    made: list[tuple[Path, Path]] = []
    try:
        if args.plot:
            tmp_png = _temporary_beside(Path(args.plot), ".png")
            made.append((tmp_png, Path(args.plot)))
            nf.plot(fit, tmp_png)
        tmp_yaml = _temporary_beside(target)
        made.append((tmp_yaml, target))
        tmp_yaml.write_text(text)
        for tmp, dest in made:
            os.replace(tmp, dest)
    except BaseException:
        for tmp, _ in made:
            tmp.unlink(missing_ok=True)
        raise
    sec = nf.noise_section(fit)
    print(f"calibopt: {args.sensor} noise from {log.data.shape[0]} samples every {log.sample_period_s:g} s: "
          + ", ".join(f"{k} {v:.4g}" for k, v in sec.items()) + f"; wrote {target}"
          + (f" and {args.plot}" if args.plot else ""))
    return 0


def add_parser(sub) -> None:
    """Register the command and its options on the subcommand parser ``sub``."""
    nfit = sub.add_parser("noise-fit", help="fit noise terms to the Allan deviation of a static sensor log")
    nfit.add_argument("--force", action="store_true",
                     help="replace a file named by --yaml / --plot that exists "
                          "(without it calibopt never overwrites a file you name)")
    nfit.add_argument("log", help="static log CSV: t_s, wx_<rate>, wy_<rate>, wz_<rate> (gyro) or t_s, "
                                  "eps_<angle>, mu_<angle> (ehs)")
    nfit.add_argument("--sensor", required=True, choices=["gyro", "ehs"], help="which sensor the log is from")
    nfit.add_argument("--yaml", required=True, help="write the fitted noise: section here")
    nfit.add_argument("--plot", help="write a PNG of the Allan deviation and the fit here")
    nfit.set_defaults(func=command)
