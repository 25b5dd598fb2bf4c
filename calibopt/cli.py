"""Command line: ``calibopt run``, ``estimate``, ``identify``, ``design``, ``maneuver``, ``init``, ``noise-fit``,
``cache``.

The CLI parses arguments, calls the library and writes files; a failure prints
one line ``calibopt: error: ...`` and exits with code 2 (bad input) or 3 (the
telemetry cannot determine some combinations), having written nothing.
"""

from __future__ import annotations

import argparse
import hashlib
import math
import os
import sys
import time
import warnings
from importlib import resources
from pathlib import Path

import numpy as np

from calibopt._version import __version__
from calibopt.choices import Executor, Method, values
from calibopt.errors import CalibOptError, OutputError, ResultError
from calibopt.outputs import check_json_target as _check_json_target
from calibopt.outputs import check_output_dir as _check_output_dir
from calibopt.outputs import check_user_file as _check_user_file
from calibopt.outputs import finite_json  # noqa: F401 - re-exported (tests, scripts)
from calibopt.outputs import publish as _publish
from calibopt.outputs import release_locks as _release_locks
from calibopt.outputs import safe_name as _safe_name
from calibopt.outputs import staging as _staging
from calibopt.outputs import temporary_beside as _temporary_beside
from calibopt.outputs import write_json as _write_json
from calibopt.outputs import write_text as _write_text
from calibopt.outputs import write_together as _write_together
from calibopt.units import ARCMIN

DEFAULT_STUDY = "paper_fig3"


def cmd_run(args: argparse.Namespace) -> int:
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


def _read_design_said(path):
    """:func:`~calibopt.design.export.read_design`, with a warning line when its maneuver was edited by hand."""
    from calibopt.design.export import read_design

    d = read_design(path)
    if d.edited:
        print(f"calibopt: warning: {d.edited_note}", file=sys.stderr)
    return d


def cmd_estimate(args: argparse.Namespace) -> int:
    from calibopt.config import load_study
    from calibopt.estimation import estimate

    study = load_study(args.config, need_maneuver=False)
    _check_json_target(args.json, [Path(args.telemetry), Path(args.config)], args.force)
    if args.report:
        _check_output_dir(Path(args.report), [Path(args.telemetry), Path(args.config)])
    if args.corrections:
        folder = Path(args.corrections)
        if folder.exists() and not folder.is_dir():
            raise OutputError(f"--corrections {folder} is a file; give a folder (corrections.json and "
                              "corrections.csv are written in it)")
        if folder.is_dir():
            for name in ("corrections.json", "corrections.csv"):
                _check_user_file(folder / name, [Path(args.telemetry), Path(args.config)], "--corrections",
                                 args.force, name)
    tel = _read_telemetry(args, study)
    if args.method == Method.LSQ.value:
        from calibopt import guards

        guards.check(guards.telemetry_estimate(tel, study.estimation_spec()), args.max_memory,
                        "least squares on this telemetry", "estimate a shorter span of telemetry at a time")
    result = estimate(tel, study.estimation_spec(), args.method)
    if tel.epoch_utc is not None:  # the absolute time of the record's t = 0, kept in every output
        result["telemetry_epoch_utc"] = tel.epoch_utc
        result["telemetry_time_scale"] = tel.time_scale
    if "orbit" in result:
        from calibopt.report.orbit_text import orbit_model

        print(f"calibopt: orbit: {orbit_model(result['orbit'])}", file=sys.stderr)
    for w in result.get("warnings", []):
        print(f"calibopt: warning: {w}", file=sys.stderr)
    if not result.success:
        if not args.keep_failed:
            raise ResultError(f"{args.method}: {result['message']}; nothing written (--keep-failed writes the "
                              "failed fit with status: failed)")
        _write_json(result, args.json, [Path(args.telemetry), Path(args.config)], args.force)
        print(f"calibopt: error: {args.method}: {result['message']}; wrote the failed fit (status: failed)",
              file=sys.stderr)
        return ResultError.exit_code
    from calibopt.ops import corrections as oc

    rec = oc.from_estimate(result, study.raw, args.telemetry)
    if args.report:  # calibopt's own output folder: the report, the result and the corrections, together
        from calibopt.report.estimate import write_estimate_report

        with _staging(Path(args.report)) as tmp_name:
            tmp = Path(tmp_name)
            (tmp / "estimate.json").write_text(finite_json(result, "estimate.json"))
            (tmp / "corrections.json").write_text(finite_json(rec, "corrections.json"))
            (tmp / "corrections.csv").write_text(oc.csv_text(rec))
            write_estimate_report(result, rec, tmp, f"calibopt estimate: {Path(args.telemetry).name}")
            _publish(tmp, Path(args.report))
    if args.corrections:
        folder = Path(args.corrections)
        folder.mkdir(parents=True, exist_ok=True)
        _write_together([(folder / "corrections.json", finite_json(rec, "corrections.json")),
                         (folder / "corrections.csv", oc.csv_text(rec))])
    if args.json or not (args.report or args.corrections):  # printed when it goes nowhere else
        _write_json(result, args.json, [Path(args.telemetry), Path(args.config)], args.force)
    if args.json or args.corrections or args.report:
        wrote = ", ".join(str(p) for p in (args.json, args.corrections and Path(args.corrections) / "corrections.csv",
                                           args.report and f"{args.report}/") if p)
        print(f"calibopt: {args.method}: {oc.console_text(rec)}; wrote {wrote}")
    return 0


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
    if tel.time_snapped_max_s:
        print(f"calibopt: {args.telemetry}: time stamps snapped onto the sample grid (largest shift "
              f"{tel.time_snapped_max_s:.3g} s)", file=sys.stderr)
    if getattr(args, "maneuver", None):
        from calibopt.estimation.grid import with_program
        from calibopt.ops.commands import read_table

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


def cmd_identify(args: argparse.Namespace) -> int:
    from calibopt.config import load_study
    from calibopt.estimation import identifiability as ident

    if args.telemetry is not None and args.design is not None:
        raise CalibOptError("give --telemetry or --design, not both")
    need = args.telemetry is None and args.design is None
    study = load_study(args.study, need_maneuver=need)
    inputs = [Path(args.study)] + [Path(a) for a in (args.design, args.telemetry) if a is not None]
    _check_json_target(args.json, inputs, args.force)
    inputs = [Path(args.study)]
    if args.design is not None:
        from calibopt.design.export import with_design

        study = with_design(study, _read_design_said(args.design))
        inputs.append(Path(args.design))
    from calibopt import guards

    if args.telemetry is not None:
        tel = _read_telemetry(args, study)
        inputs.append(Path(args.telemetry))
        guards.check(guards.telemetry_estimate(tel, study.estimation_spec()), args.max_memory,
                     "the analysis of this telemetry", "analyse a shorter span of telemetry at a time")
    else:
        from calibopt.calibration import design_telemetry

        guards.check(guards.run_estimate(study), args.max_memory, "the analysis of this maneuver",
                     "check the maneuver's dwells and slew rate (its flight and its fit must fit in memory), or "
                     "raise simulation.dt_s")
        tel = design_telemetry(study)
    from calibopt.progress import stage

    stage(f"identify: the information of {tel.t_s.size} samples over {tel.t_s[-1] - tel.t_s[0]:.0f} s "
          "(the estimator's filter at the zero-error point: a few seconds per 10,000 samples; a model not in the "
          "compiled cache adds its compile once)")
    t0 = time.perf_counter()
    result = ident.analyse(tel, study.estimation_spec())
    stage(f"identify: analysed in {time.perf_counter() - t0:.1f} s")
    if args.telemetry is None:
        from calibopt.design.run import predict

        stage("identify: the predicted accuracy (the same filter with the study's noise)")
        stops_ok = not result["stops_combinations"]["n_unobservable"]
        result.update(predict(study) if stops_ok else {"predicted_note": "not predicted: the stops cannot determine "
                                                                          "the five combinations"})
    _write_json(result, args.json, inputs, args.force)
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
    man = _design_maneuver(dj)
    # the design's own command table: the one `calibopt maneuver design.json --csv` writes
    table = export_design(design_from_mapping(dj, "design.json"), study, args.study).table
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


def _design_maneuver(dj: dict):
    """The maneuver of a ``design.json`` mapping (SI units; the one reader of design files checks it)."""
    from calibopt.design.export import design_from_mapping
    from calibopt.sections import Maneuver

    d = design_from_mapping(dj, "design.json")
    return Maneuver(d.stops_rad, d.dwells_s, d.slew_rate_rad_s, (d.gains,) * len(d.stops_rad), d.start_yaw_rad,
                    d.end_yaw_rad)


def _without_gains(man):
    from dataclasses import replace

    return replace(man, stop_gains=None)


def cmd_maneuver(args: argparse.Namespace) -> int:
    from calibopt.ops.maneuver import export

    targets = [(flag, getattr(args, flag.strip("-").replace("-", "_"))) for flag in ("--csv", "--json", "--aem")]
    targets = [(f, t) for f, t in targets if t]
    if not targets:
        raise CalibOptError("give at least one of --csv FILE, --json FILE, --aem FILE")
    names = [Path(t).resolve() for _, t in targets]
    if len(set(names)) < len(names):
        raise CalibOptError("--csv, --json and --aem must name different files")
    inputs = [Path(args.design)] + ([Path(args.study)] if args.study else [])
    for flag, t in targets:
        _check_user_file(t, inputs, flag, args.force, {"--csv": "maneuver.csv", "--json": "maneuver.json",
                                                        "--aem": "maneuver.aem"}[flag])
    out = export(args.design, args.study, args.start_utc, args.time_resolution, args.angle_resolution,
                 args.aem_step, args.dt, args.sample_period, want_aem=bool(args.aem))
    for note in out.notes:
        print(f"calibopt: note: {note}", file=sys.stderr)
    d_total = out.record["design_total_time_s"]
    if d_total is not None and out.record["window_s"] > d_total + out.record["grid"]["ehs_sample_period_s"]:
        print(f"calibopt: warning: the commands take {out.record['window_s']:.3f} s (entry and exit slews "
              f"included), the design file says total_time_s {d_total:g} s", file=sys.stderr)
    texts = {"--csv": lambda: out.table.to_csv(index=False, float_format="%.15g"),
             "--json": lambda: finite_json(out.record, "maneuver.json"), "--aem": lambda: out.aem}
    _write_together([(Path(t), texts[f]()) for f, t in targets])
    rec = out.record
    when = f", {rec['epoch']['first_command_utc']} to {rec['epoch']['last_command_end_utc']}" if rec["epoch"] else ""
    print(f"calibopt: {len(out.table)} rows (entry slew {rec['entry_slew_s']:.1f} s, exit slew "
          f"{rec['exit_slew_s']:.1f} s), window {rec['window_s']:.3f} s{when}; wrote "
          + ", ".join(t for _, t in targets))
    return 0


def cmd_noise_fit(args: argparse.Namespace) -> int:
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


def cmd_simulate(args: argparse.Namespace) -> int:
    from calibopt.config import load_study
    from calibopt.sim import files

    if (args.out is None) == (args.static_log is None):
        raise CalibOptError("give --out FILE (the maneuver's telemetry) or --static-log FILE (a sensor at rest), "
                            "one of them")
    target = Path(args.out or args.static_log)
    flag = "--out" if args.out else "--static-log"
    _check_user_file(target, [Path(args.study)], flag, args.force, "telemetry.csv")
    study = load_study(args.study, need_maneuver=args.out is not None)
    if args.out:
        df = files.telemetry_frame(study, args.seed, args.ground_segment)
        what = "ground-segment telemetry (time_utc, yaw_deg, roll_arcsec, pitch_arcsec)" if args.ground_segment \
            else "telemetry"
        if args.ground_segment:
            print(f"calibopt: time stamps from {files.epoch_of(study)[1]}", file=sys.stderr)
    else:
        df = files.static_log_frame(study, args.sensor, args.duration, args.seed)
        what = f"a static {args.sensor} log of {args.duration:g} s"
    _write_text(target, df.to_csv(index=False, float_format="%.12g"))
    print(f"calibopt: wrote {what}, {len(df)} rows, to {target} (seed "
          f"{study.seed if args.seed is None else args.seed})")
    return 0


def cmd_init(args: argparse.Namespace) -> int:
    from calibopt import examples

    if args.list:
        for name, desc in examples.list_examples().items():
            print(f"{name:16s} {desc}")
        print(f"{'(default)':16s} a commented template of every section (calibopt init FILE)")
        print("write one with: calibopt init --example NAME FILE.yaml; the tutorial notebook with: calibopt init "
              "--notebook FILE.ipynb")
        return 0
    if args.notebook:
        target = Path(args.notebook)
        if target.suffix.lower() != ".ipynb":
            raise OutputError(f"{target}: give a .ipynb file name")
        if target.exists():
            raise OutputError(f"{target} exists; calibopt init never overwrites a file (choose a new name)")
        _write_text(target, resources.files("calibopt").joinpath("notebooks/tutorial.ipynb").read_text())
        print(f"calibopt: wrote the tutorial notebook to {target}; open it with: jupyter lab {target}")
        return 0
    if args.file is None:
        raise CalibOptError("init needs a FILE to write (or --list to see the examples, --notebook FILE for the "
                            "tutorial)")
    target = Path(args.file)
    if target.suffix.lower() not in (".yaml", ".yml"):
        raise OutputError(f"{target}: give a .yaml file name")
    if target.exists():
        raise OutputError(f"{target} exists; calibopt init never overwrites a file (choose a new name)")
    text = examples.example_text(args.example) if args.example else examples.template_text(target.stem)
    _write_text(target, text)
    what = f"the example {args.example}" if args.example else "a commented template study"
    print(f"calibopt: wrote {what} to {target}; run it with: calibopt run {target}")
    return 0


def cmd_cache(args: argparse.Namespace) -> int:
    from calibopt.codegen import default_cache

    cache = default_cache()
    entries = cache.entries()
    if args.action == "clear":
        size = sum(e.size_bytes for e in entries) / 1024
        builds = sorted(d.name for d in cache.directory.glob(".build-*"))
        if not entries and not builds:
            print(f"calibopt: nothing to remove in {cache.directory}")
            return 0
        names = [e.path.name for e in entries] + builds
        print(f"calibopt: cache clear removes from {cache.directory}: " + ", ".join(names[:20])
              + (f", ... ({len(names) - 20} more)" if len(names) > 20 else ""))
        if not args.yes:
            if not sys.stdin.isatty():
                raise CalibOptError(f"cache clear would remove {len(entries)} file(s) ({size:.1f} KiB) from "
                                    f"{cache.directory}; add --yes to confirm")
            answer = input(f"remove {len(entries)} compiled file(s) ({size:.1f} KiB) from {cache.directory}, "
                           "shared by every calibopt on this machine? [y/N] ")
            if answer.strip().lower() not in ("y", "yes"):
                print("calibopt: nothing removed")
                return 0
        n = cache.clear()
        print(f"calibopt: removed {n} file(s) and build folder(s) calibopt wrote in {cache.directory} "
              f"({size:.1f} KiB); they are rebuilt when needed")
        return 0
    print(f"cache directory: {cache.directory}")
    print(f"compiler: {cache.compiler or 'none (CasADi virtual machine fallback)'}")
    print(f"files: {len(entries)}, {sum(e.size_bytes for e in entries) / 1024:.1f} KiB")
    bad = dict(cache.damaged())
    for e in entries:
        note = f"  (damaged: {bad[e.path]}; rebuilt on next use)" if e.path in bad else ""
        print(f"  {e.path.name}  {e.size_bytes / 1024:.1f} KiB{note}")
    return 0


def _draws(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number of draws, got {text!r}") from None
    if n < 2:
        raise argparse.ArgumentTypeError(f"needs at least 2 draws for an RMS, got {n}")
    return n


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2
        self.exit(2, f"calibopt: error: {message} (see calibopt {self.prog.split()[-1]} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="calibopt", description="Design and run the in-flight calibration of a 3D orbital "
                                                  "gyrocompass (Earth horizon sensor + rate gyros).")
    parser.add_argument("--version", action="version", version=f"calibopt {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    run = sub.add_parser("run", help="run a calibration study (default: the embedded paper_fig3)")
    run.add_argument("study", nargs="?", help="study YAML (default: embedded paper_fig3)")
    run.add_argument("--out", help="output folder (default: reports/<study name>/)")
    run.add_argument("--design", help="fly this design.json's maneuver (stops, dwells, gains, slew rate)")
    _memory_option(run)
    run.set_defaults(func=cmd_run)
    est = sub.add_parser("estimate", help="estimate corrections from a telemetry CSV")
    est.add_argument("--force", action="store_true",
                     help="replace a file named by --json that exists "
                          "(without it calibopt never overwrites a file you name)")
    est.add_argument("telemetry", help="CSV with t_s, psi_p_<unit>, eps_<unit>, mu_<unit> [, lam_<unit>]")
    est.add_argument("--config", required=True, help="study-style YAML (orbit, gyrocompass.gains)")
    est.add_argument("--method", default=Method.LSQ.value, choices=values(Method),
                     help="lsq: least squares on every sample (default); four-position: the paper's eq. (14)")
    est.add_argument("--json", help="write the result here (default: print it)")
    est.add_argument("--report", metavar="DIR",
                     help="write report.html and report.pdf (residuals over time, their autocorrelation and "
                          "histogram, the estimates' correlation, the slew test), estimate.json and the corrections "
                          "into this output folder (replaced whole; never a folder calibopt did not write)")
    est.add_argument("--corrections", metavar="DIR",
                     help="write corrections.json and corrections.csv (the on-board parameters to upload, in the "
                          "study's units, with 1 and 3 sigma) in this folder")
    est.add_argument("--keep-failed", action="store_true",
                     help="write a fit that failed too (status: failed, no sigmas); the exit code stays 4")
    est.add_argument("--maneuver", metavar="CSV",
                     help="the flown command table (maneuver.csv: exact slew times, on the telemetry's clock); "
                          "default: the slews' start and end found from the psi_p samples")
    _telemetry_options(est)
    _memory_option(est)
    est.set_defaults(func=cmd_estimate)
    des = sub.add_parser("design", help="optimise the calibration maneuver and validate it by Monte Carlo")
    des.add_argument("study", help="study YAML with design, priors and noise sections")
    des.add_argument("--out", help="output folder (default: reports/<study name>_design/)")
    des.add_argument("--draws", type=_draws, help="Monte Carlo draws, >= 2 (default: monte_carlo.draws, 200)")
    des.add_argument("--executor", choices=values(Executor), default=Executor.LOCAL.value,
                     help="local process pool (default) or Dask distributed")
    des.add_argument("--scheduler", help="Dask scheduler address (default: a LocalCluster)")
    des.add_argument("--no-gm-variant", action="store_true",
                     help="skip the comparison with the Earth-sensor Gauss-Markov term off")
    des.set_defaults(func=cmd_design)
    idn = sub.add_parser("identify", help="which errors a maneuver (study) or a telemetry file can determine")
    idn.add_argument("--force", action="store_true",
                     help="replace a file named by --json that exists "
                          "(without it calibopt never overwrites a file you name)")
    idn.add_argument("study", help="study YAML (its maneuver is analysed unless --telemetry is given)")
    idn.add_argument("--telemetry", help="analyse this telemetry CSV's yaw program instead")
    idn.add_argument("--design", help="analyse this design.json's maneuver (and predict its accuracy)")
    idn.add_argument("--json", help="write the analysis here (default: print it)")
    _telemetry_options(idn)
    _memory_option(idn)
    idn.set_defaults(func=cmd_identify)
    man = sub.add_parser("maneuver", help="the design as operations fly it: command table (CSV, JSON) and CCSDS AEM")
    man.add_argument("--force", action="store_true",
                     help="replace a file named by --csv / --json / --aem that exists "
                          "(without it calibopt never overwrites a file you name)")
    man.add_argument("design", help="design.json (written by calibopt design, or by hand)")
    man.add_argument("--csv", help="write the command table here (t_start_s,t_end_s,kind,yaw_start_deg,yaw_end_deg,"
                                   "rate_deg_s, then t_start_utc,t_end_utc and quaternions)")
    man.add_argument("--json", help="write the table with its conventions, epoch and rounding here")
    man.add_argument("--aem", help="write a CCSDS Attitude Ephemeris Message (KVN) of the planned attitude here")
    man.add_argument("--study", help="the study the design belongs to (default: designed_study.yaml beside the "
                                     "design file): entry/exit attitudes, epoch, orbit, prediction")
    man.add_argument("--start-utc", metavar="ISO", help="UTC of the first command (the entry slew), e.g. "
                                                        "2026-12-18T10:00:00Z")
    man.add_argument("--time-resolution", type=_positive_seconds, metavar="S",
                     help="round every command time to a multiple of S seconds (the prediction is recomputed)")
    man.add_argument("--angle-resolution", type=_number_type("deg", False), metavar="DEG",
                     help="round every stop yaw to a multiple of DEG degrees (the prediction is recomputed)")
    man.add_argument("--aem-step", type=_positive_seconds, default=1.0, metavar="S",
                     help="time step of the AEM's attitude lines [s] (default 1)")
    man.add_argument("--dt", type=_positive_seconds, default=None,
                     help="RK4 step [s], only for a design file without dt_s (default 0.2)")
    man.add_argument("--sample-period", type=_positive_seconds, default=None,
                     help="Earth-sensor sample period [s], only for a design file without ehs_sample_period_s "
                          "(default 1.0)")
    man.set_defaults(func=cmd_maneuver)
    sim = sub.add_parser("simulate", help="the telemetry of a study's maneuver, or a static sensor log, as files")
    sim.add_argument("study", help="study YAML")
    sim.add_argument("--out", help="write one flight's telemetry here (t_s, psi_p_rad, eps_rad, mu_rad, lam_rad)")
    sim.add_argument("--ground-segment", action="store_true",
                     help="write it as a ground segment does: time_utc (ISO 8601 UTC), yaw_deg, roll_arcsec, "
                          "pitch_arcsec")
    sim.add_argument("--static-log", metavar="FILE", help="write a static log for calibopt noise-fit instead")
    sim.add_argument("--sensor", choices=("gyro", "ehs"), default="gyro", help="the static log's sensor (gyro)")
    sim.add_argument("--duration", type=_positive_seconds, default=4 * 3600.0, metavar="S",
                     help="the static log's length [s] (default 4 h)")
    sim.add_argument("--seed", type=int, help="noise seed (default: the study's)")
    sim.add_argument("--force", action="store_true", help="replace the file named by --out / --static-log")
    sim.set_defaults(func=cmd_simulate)
    nfit = sub.add_parser("noise-fit", help="fit noise terms to the Allan deviation of a static sensor log")
    nfit.add_argument("--force", action="store_true",
                     help="replace a file named by --yaml / --plot that exists "
                          "(without it calibopt never overwrites a file you name)")
    nfit.add_argument("log", help="static log CSV: t_s, wx_<rate>, wy_<rate>, wz_<rate> (gyro) or t_s, "
                                  "eps_<angle>, mu_<angle> (ehs)")
    nfit.add_argument("--sensor", required=True, choices=["gyro", "ehs"], help="which sensor the log is from")
    nfit.add_argument("--yaml", required=True, help="write the fitted noise: section here")
    nfit.add_argument("--plot", help="write a PNG of the Allan deviation and the fit here")
    nfit.set_defaults(func=cmd_noise_fit)
    ini = sub.add_parser("init", help="write a commented template study (or an example) to start from")
    ini.add_argument("file", nargs="?", help="the study YAML to write (never overwritten)")
    ini.add_argument("--example", help="write this example study instead of the template (see --list)")
    ini.add_argument("--list", action="store_true", help="list the example studies shipped with calibopt")
    ini.add_argument("--notebook", metavar="FILE", help="write the tutorial notebook (study to calibrated "
                                                        "spacecraft) here instead")
    ini.set_defaults(func=cmd_init)
    cache = sub.add_parser("cache", help="inspect or clear the compiled-code cache")
    cache.add_argument("action", choices=["info", "clear"])
    cache.add_argument("--yes", action="store_true", help="clear without asking")
    cache.set_defaults(func=cmd_cache)
    return parser


def _terminate(signum, frame):  # SIGTERM: unwind like Ctrl-C, so staging folders and pools are cleaned up
    raise SystemExit(128 + signum)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    import signal
    import threading

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _terminate)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("default")
            try:
                return args.func(args)
            finally:
                _release_locks()
    except CalibOptError as exc:
        print(f"calibopt: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:  # Ctrl-C: one line, the shell's code for SIGINT (staging folders already removed)
        print("calibopt: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `calibopt cache info | head -1`: the reader has gone, so has our output
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0
    except OSError as exc:
        # writing the results failed after the checks passed (the disk filled up, the folder went away): one line;
        # the staging folder has been removed by its context manager, the previous output set is untouched
        if exc.filename is None:
            raise
        print(f"calibopt: error: {exc.filename}: {exc.strerror or exc} (check the path, its permissions and the "
              "free space)", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

