"""Command line: ``calibopt run``, ``estimate``, ``identify``, ``design``, ``cache``.

The CLI parses arguments, calls the library and writes files; a failure prints
one line ``calibopt: error: ...`` and exits with code 2 (bad input) or 3 (the
telemetry cannot determine some combinations), having written nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import warnings
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from calibopt import __version__
from calibopt.choices import Executor, Method, values
from calibopt.errors import CalibOptError, OutputError

DEFAULT_STUDY = "paper_fig3"
OUTPUT_MARKER = ".calibopt-output"


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items() if not str(k).startswith("_")}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def _check_output_dir(out: Path, inputs: list[Path]) -> None:
    """Refuse a folder that holds the user's inputs or files calibopt did not write."""
    out_r = out.resolve()
    for p in inputs:
        if p.resolve().parent == out_r or p.resolve() == out_r:
            raise OutputError(f"--out {out} holds the input {p}; choose a separate output folder")
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out} is a file; give a folder")
    if out.is_dir() and any(out.iterdir()) and not (out / OUTPUT_MARKER).exists():
        raise OutputError(f"--out {out} is a non-empty folder that calibopt did not create; "
                          "give a new or empty folder")


def _publish(tmp: Path, out: Path) -> None:
    """Move the finished files from ``tmp`` into ``out`` (created if needed)."""
    out.mkdir(parents=True, exist_ok=True)
    (tmp / OUTPUT_MARKER).write_text(f"written by calibopt {__version__}\n")
    for f in tmp.iterdir():
        os.replace(f, out / f.name)


def _staging(out: Path) -> tempfile.TemporaryDirectory:
    parent = out.resolve().parent
    parent.mkdir(parents=True, exist_ok=True)
    return tempfile.TemporaryDirectory(dir=parent, prefix=".calibopt-tmp-")


def cmd_run(args: argparse.Namespace) -> int:
    from calibopt.calibration import run_study, timeseries_frame
    from calibopt.config import load_study, study_from_dict
    from calibopt.report import write_reports
    from calibopt.telemetry import write_telemetry

    if args.study is None:
        text = resources.files("calibopt").joinpath(f"studies/{DEFAULT_STUDY}.yaml").read_text()
        import yaml

        study = study_from_dict(yaml.safe_load(text), DEFAULT_STUDY)
        inputs: list[Path] = []
    else:
        study = load_study(args.study)
        inputs = [Path(args.study)]
    out = Path(args.out) if args.out else Path("reports") / study.name
    _check_output_dir(out, inputs)
    results = run_study(study)
    ts = timeseries_frame(results, study.simulation.record_every)
    with _staging(out) as tmp_name:
        tmp = Path(tmp_name)
        for p in results["passes"]:
            write_telemetry(tmp / f"telemetry_pass{p['pass']}.csv", **p["_telemetry"])
        ts.to_csv(tmp / "timeseries.csv", index=False, float_format="%.10g")
        (tmp / "results.json").write_text(json.dumps(_jsonable(results), indent=2))
        write_reports(results, ts, study.raw, tmp)
        _publish(tmp, out)
    for w in results["warnings"]:
        print(f"calibopt: warning: {w}")
    post = results["post_calibration_error_rad"]
    print(f"calibopt: {study.name}: post-calibration errors at yaw 0 [arcmin]: "
          + ", ".join(f"{k} {np.rad2deg(v) * 60:+.4f}" for k, v in post.items()) + f"; wrote {out}/")
    return 0


def _write_json(result: dict, target: str | None, inputs: list[Path]) -> None:
    """Write ``result`` to ``target`` atomically (or print it); never over an input file."""
    text = json.dumps(_jsonable(result), indent=2)
    if not target:
        print(text)
        return
    out = Path(target)
    for p in inputs:
        if p.resolve() == out.resolve():
            raise OutputError(f"--json {out} is an input file; choose another name")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, out)


def cmd_estimate(args: argparse.Namespace) -> int:
    from calibopt.config import load_study
    from calibopt.estimation import estimate
    from calibopt.telemetry import read_telemetry

    study = load_study(args.config, need_maneuver=False)
    tel = read_telemetry(args.telemetry)
    result = estimate(tel, study.estimation_spec(), args.method)
    if not result.success:
        print(f"calibopt: warning: {result['message']}", file=sys.stderr)
    _write_json(result, args.json, [Path(args.telemetry), Path(args.config)])
    if args.json:
        corr = result["corrections"]
        sig = result.get("sigma", {})
        print(f"calibopt: {args.method}: " + ", ".join(
            f"{k} {_fmt(k, v)}" + (f" +- {_fmt(k, sig[k])}" if k in sig else "") for k, v in corr.items())
            + f"; wrote {args.json}")
    return 0


def _fmt(key: str, value: float) -> str:
    """A correction in the engineer's units: arcsec for angles, deg/h for rates."""
    if key.endswith("_rad_s"):
        return f"{np.rad2deg(value) * 3600:.4g} deg/h"
    return f"{np.rad2deg(value) * 3600:.4g} arcsec"


def cmd_identify(args: argparse.Namespace) -> int:
    from calibopt.config import load_study
    from calibopt.estimation import identifiability as ident
    from calibopt.telemetry import read_telemetry

    need = args.telemetry is None
    study = load_study(args.study, need_maneuver=need)
    if args.telemetry is not None:
        tel = read_telemetry(args.telemetry)
        inputs = [Path(args.study), Path(args.telemetry)]
    else:
        from calibopt.calibration import design_telemetry

        tel = design_telemetry(study)
        inputs = [Path(args.study)]
    result = ident.analyse(tel, study.estimation_spec())
    _write_json(result, args.json, inputs)
    stops, full = result["stops_combinations"], result["full_set"]
    print(f"calibopt: stops at {', '.join(f'{a:.1f}' for a in result['stop_angles_deg'])} deg; "
          f"full set: {full['n_unobservable']} unobservable direction(s): {'; '.join(full['unobservable_directions'])}"
          f"; five combinations: " + ("all determined by the stops" if not stops["n_unobservable"] else
                                      "NOT determined: " + "; ".join(stops["unobservable_directions"])))
    return 0 if not stops["n_unobservable"] else 3


def cmd_design(args: argparse.Namespace) -> int:
    from calibopt.config import load_study
    from calibopt.design import design_json, run_design
    from calibopt.report.design import write_design_report

    study = load_study(args.study, need_maneuver=False)
    out = Path(args.out) if args.out else Path("reports") / f"{study.name}_design"
    _check_output_dir(out, [Path(args.study)])
    if args.executor == "dask":
        try:
            import dask.distributed  # noqa: F401
        except ImportError:
            raise CalibOptError("--executor dask needs Dask distributed (pip install 'calibopt[dask]')") from None
    results, mc = run_design(study, args.draws, args.executor, args.scheduler, gm_variant=not args.no_gm_variant)
    with _staging(out) as tmp_name:
        tmp = Path(tmp_name)
        (tmp / "design.json").write_text(json.dumps(_jsonable(design_json(results)), indent=2))
        (tmp / "results.json").write_text(json.dumps(_jsonable(results), indent=2, default=str))
        mc.to_csv(tmp / "mc.csv", index=False, float_format="%.10g")
        write_design_report(results, study.raw, tmp)
        _publish(tmp, out)
    r = results["variants"]["realistic"]["ratio_optimised_lsq_to_closed_form"]
    d = results["design"]
    print(f"calibopt: {study.name}: {len(d['stops'])} stops, {d['total_time_s']:.0f} s; "
          "optimised lsq / four-position closed form (Monte Carlo RMS): "
          + ", ".join(f"{k} {v:.3f}" for k, v in r.items()) + f"; wrote {out}/")
    return 0


def cmd_cache(args: argparse.Namespace) -> int:
    from calibopt.codegen import default_cache

    cache = default_cache()
    if args.action == "clear":
        n = cache.clear()
        print(f"calibopt: removed {n} file(s) from {cache.directory}")
        return 0
    entries = cache.entries()
    print(f"cache directory: {cache.directory}")
    print(f"compiler: {cache.compiler or 'none (CasADi virtual machine fallback)'}")
    print(f"files: {len(entries)}, {sum(e.size_bytes for e in entries) / 1024:.1f} KiB")
    for e in entries:
        print(f"  {e.path.name}  {e.size_bytes / 1024:.1f} KiB")
    return 0


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2
        self.exit(2, f"calibopt: error: {message} (see calibopt {self.prog.split()[-1]} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="calibopt", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"calibopt {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    run = sub.add_parser("run", help="run a calibration study (default: the embedded paper_fig3)")
    run.add_argument("study", nargs="?", help="study YAML (default: embedded paper_fig3)")
    run.add_argument("--out", help="output folder (default: reports/<study name>/)")
    run.set_defaults(func=cmd_run)
    est = sub.add_parser("estimate", help="estimate corrections from a telemetry CSV")
    est.add_argument("telemetry", help="CSV with t_s, psi_p_<unit>, eps_<unit>, mu_<unit> [, lam_<unit>]")
    est.add_argument("--config", required=True, help="study-style YAML (orbit, gyrocompass.gains)")
    est.add_argument("--method", default=Method.LSQ.value, choices=values(Method),
                     help="lsq: least squares on every sample (default); four-position: the paper's eq. (14)")
    est.add_argument("--json", help="write the result here (default: print it)")
    est.set_defaults(func=cmd_estimate)
    des = sub.add_parser("design", help="optimise the calibration maneuver and validate it by Monte Carlo")
    des.add_argument("study", help="study YAML with design, priors and noise sections")
    des.add_argument("--out", help="output folder (default: reports/<study name>_design/)")
    des.add_argument("--draws", type=int, help="Monte Carlo draws (default: monte_carlo.draws, 200)")
    des.add_argument("--executor", choices=values(Executor), default=Executor.LOCAL.value,
                     help="local process pool (default) or Dask distributed")
    des.add_argument("--scheduler", help="Dask scheduler address (default: a LocalCluster)")
    des.add_argument("--no-gm-variant", action="store_true",
                     help="skip the comparison with the Earth-sensor Gauss-Markov term off")
    des.set_defaults(func=cmd_design)
    idn = sub.add_parser("identify", help="which errors a maneuver (study) or a telemetry file can determine")
    idn.add_argument("study", help="study YAML (its maneuver is analysed unless --telemetry is given)")
    idn.add_argument("--telemetry", help="analyse this telemetry CSV's yaw program instead")
    idn.add_argument("--json", help="write the analysis here (default: print it)")
    idn.set_defaults(func=cmd_identify)
    cache = sub.add_parser("cache", help="inspect or clear the compiled-code cache")
    cache.add_argument("action", choices=["info", "clear"])
    cache.set_defaults(func=cmd_cache)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("default")
            return args.func(args)
    except CalibOptError as exc:
        print(f"calibopt: error: {exc}", file=sys.stderr)
        return exc.exit_code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

