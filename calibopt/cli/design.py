"""``calibopt design``: optimise the maneuver and validate it by Monte Carlo against the four-position method."""

from __future__ import annotations

import argparse
import hashlib
import sys
from pathlib import Path

from calibopt.choices import Executor, values
from calibopt.cli._common import (
    _draws,
)
from calibopt.errors import CalibOptError
from calibopt.outputs import check_output_dir as _check_output_dir
from calibopt.outputs import finite_json
from calibopt.outputs import publish as _publish
from calibopt.outputs import safe_name as _safe_name
from calibopt.outputs import staging as _staging


def command(args: argparse.Namespace) -> int:
    from calibopt.config import load_study
    from calibopt.design import design_json, run_design
    from calibopt.report.design import write_design_report

    study = load_study(args.study, need_maneuver=False)
    out = Path(args.out) if args.out else Path("reports") / f"{_safe_name(study.name)}_design"
    _check_output_dir(out, [Path(args.study)])
    if Executor(args.executor) is Executor.DASK:
        try:
            import dask.distributed  # noqa: F401
        except ImportError:
            raise CalibOptError("--executor dask needs Dask distributed (pip install 'calibopt[dask]')") from None
        if args.scheduler:
            from calibopt.design.campaign import check_scheduler

            check_scheduler(args.scheduler)  # before the optimisation, not after it
    results, mc = run_design(study, args.draws, args.executor, args.scheduler, gm_variant=not args.no_gm_variant)
    from calibopt.design.export import design_from_mapping, designed_study
    from calibopt.ops.maneuver import export_design

    dj = design_json(results)
    design_file = design_from_mapping(dj, "design.json")
    man = design_file.maneuver(study)
    # the design's own command table: the one `calibopt maneuver design.json --csv` writes
    table = export_design(design_file, study, args.study).table
    import yaml

    designed = designed_study(study.raw, man if results["gains_matter"] else _without_gains(man),
                              name=f"{study.name}_designed")
    dj_text = finite_json(dj, "design.json")
    with _staging(out) as tmp_name:
        tmp = Path(tmp_name)
        (tmp / "design.json").write_text(dj_text)
        table.to_csv(tmp / "maneuver.csv", index=False, float_format="%.15g")
        (tmp / "designed_study.yaml").write_text(
            f"# {study.name} with the maneuver chosen by calibopt design (design.json); run: calibopt run <this file>\n"
            + yaml.safe_dump(designed, sort_keys=False))
        (tmp / "results.json").write_text(finite_json(results, "results.json"))
        mc.to_csv(tmp / "mc.csv", index=False, float_format="%.10g")
        write_design_report(results, study.raw, tmp, hashlib.sha256(dj_text.encode()).hexdigest())
        _publish(tmp, out)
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


def _without_gains(man):
    from dataclasses import replace

    return replace(man, stop_gains=None)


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
