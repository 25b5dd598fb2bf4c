"""What the commands share: number types of the options, the telemetry and memory options, the design-file and
telemetry readers with their warning lines."""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np

from calibopt.design.export import read_design
from calibopt.estimation.grid import with_program
from calibopt.ops.commands import read_table

DEFAULT_STUDY = "paper_fig3"


def _force_option(p: argparse.ArgumentParser, files: str) -> None:
    """``--force``: replace the user-named ``files`` (e.g. ``--json``) when they exist; the one wording of the rule."""
    p.add_argument("--force", action="store_true",
                   help=f"replace a file named by {files} that exists (without it calibopt never overwrites a file "
                        "you name)")


def _read_design_said(path):
    """:func:`~calibopt.design.export.read_design`, with a warning line when its maneuver was edited by hand."""

    d = read_design(path)
    if d.edited:
        print(f"calibopt: warning: {d.edited_note}", file=sys.stderr)
    return d


def _read_telemetry(args: argparse.Namespace, study):
    """The telemetry file with the study's ``telemetry`` options, overridden by the command line's."""
    tel = study.telemetry.read(args.telemetry, study.noise.ehs_sample_period_s, columns=args.columns,
                               units=args.units, time_tolerance_s=args.time_tolerance,
                               time_scale=args.time_scale)
    if tel.n_dropped_nan:
        print(f"calibopt: {args.telemetry}: {tel.n_dropped_nan} row(s) with empty or nan cells read as missing "
              "samples", file=sys.stderr)
    if tel.n_recovered:
        print(f"calibopt: {args.telemetry}: {tel.n_recovered} row(s) missing one of eps, mu, lam completed from the "
              "other two by eq. (9) (the signals the loop used)", file=sys.stderr)
    if tel.n_partial:
        print(f"calibopt: {args.telemetry}: {tel.n_partial} row(s) with one of eps, mu recorded: lsq uses that reading "
              "(the stop averages skip the rows)", file=sys.stderr)
    if tel.time_snapped_max_s:
        print(f"calibopt: {args.telemetry}: time stamps snapped onto the sample grid (largest shift "
              f"{tel.time_snapped_max_s:.3g} s)", file=sys.stderr)
    if getattr(args, "maneuver", None):
        tel = with_program(tel, read_table(args.maneuver), args.maneuver)
    return tel


def _telemetry_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--columns", help="map calibopt's signals to the file's columns, e.g. t_s=time_s,psi_p=yaw_deg,"
                                     "eps=roll_arcsec,mu=pitch_arcsec (units from the column suffix)")
    p.add_argument("--units", help="angle unit of columns without a unit suffix: deg, or per signal eps=arcsec,...")
    p.add_argument("--time-tolerance", type=_seconds, metavar="S",
                   help="snap time stamps within S seconds of the sample grid onto it (refuses rows further off)")
    p.add_argument("--time-scale", choices=("utc", "tai", "gps"),
                   help="the scale of absolute time stamps (default: from the time column's name, t_utc / t_tai / "
                        "t_gps; ISO stamps are UTC otherwise); leap seconds from astropy.time")


def _memory_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--max-memory", type=_gigabytes, metavar="GB",
                   help="refuse a run whose estimated peak memory exceeds this (default: 80 %% of the memory "
                        "available now)")


def _number_type(unit: str, allow_zero: bool):
    """An argparse type: a finite number of ``unit`` > 0 (``>= 0`` with ``allow_zero``), else a one-line error."""
    bound = ">= 0" if allow_zero else "> 0"

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {unit}, got {text!r}") from None
        if not (math.isfinite(v) and (v >= 0 if allow_zero else v > 0)):
            raise argparse.ArgumentTypeError(f"expected a finite number of {unit} {bound}, got {text!r}")
        return v

    return parse



_gigabytes = _number_type("gigabytes", allow_zero=False)



_seconds = _number_type("seconds", allow_zero=True)



_positive_seconds = _number_type("seconds", allow_zero=False)


def _fmt(key: str, value: float) -> str:
    """A correction in the engineer's units: arcsec for angles, deg/h for rates."""
    if key.endswith("_rad_s"):
        return f"{np.rad2deg(value) * 3600:.4g} deg/h"
    return f"{np.rad2deg(value) * 3600:.4g} arcsec"


def _draws(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number of draws, got {text!r}") from None
    if n < 2:
        raise argparse.ArgumentTypeError(f"needs at least 2 draws for an RMS, got {n}")
    return n
