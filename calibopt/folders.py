"""What each command writes into its own output folder: a calibration run's, a design study's, an estimate's.

Each folder is made in a staging folder beside its target and published whole (:mod:`calibopt.outputs`: the
previous one replaced only when calibopt wrote it, never an input, nothing left behind by a failure). The CLI
commands and the API (:func:`calibopt.write_run`, :func:`calibopt.write_design`, :func:`calibopt.write_estimate`)
call these: one writer per folder.
"""

from __future__ import annotations

import contextlib
import hashlib
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

from calibopt.design.export import design_from_mapping, design_json, designed_study
from calibopt.ops import corrections as oc
from calibopt.ops.maneuver import export_design
from calibopt.outputs import check_output_dir, finite_json, publish, release_lock, staging
from calibopt.results import timeseries_frame
from calibopt.sections import Study
from calibopt.telemetry_csv import write_telemetry


@contextlib.contextmanager
def _folder(out: str | Path, inputs) -> Iterator[Path]:
    """The staging folder of ``out`` (checked: not an input, calibopt's own or new, locked), published whole when
    the block ends without an error; the lock released if this call took it."""
    out = Path(out)
    took = check_output_dir(out, list(inputs))
    try:
        with staging(out) as tmp_name:
            tmp = Path(tmp_name)
            yield tmp
            publish(tmp, out)
    finally:
        if took:
            release_lock(out)


def write_run(results: dict[str, Any], study: Study, out: str | Path, inputs: tuple[Path, ...] = ()) -> dict[str, Any]:
    """A calibration run's folder: the telemetry of each pass, ``timeseries.csv``, ``results.json``, the
    corrections to upload (``corrections.json``, ``corrections.csv``), ``report.html`` and ``report.pdf``.
    ``results``: :func:`calibopt.run_calibration`'s; ``inputs``: files the folder must not be. Returns the
    corrections record."""
    from calibopt.report import write_reports

    ts = timeseries_frame(results, study.simulation.record_every)
    corrections = oc.from_run(results, study.raw)
    with _folder(out, inputs) as tmp:
        for p in results["passes"]:
            write_telemetry(tmp / f"telemetry_pass{p['pass']}.csv", **p["_telemetry"])
        ts.to_csv(tmp / "timeseries.csv", index=False, float_format="%.10g")
        (tmp / "results.json").write_text(finite_json(results, "results.json"))
        (tmp / "corrections.json").write_text(finite_json(corrections, "corrections.json"))
        (tmp / "corrections.csv").write_text(oc.csv_text(corrections))
        write_reports(results, ts, study.raw, tmp)
    return corrections


def write_design(results: dict[str, Any], study: Study, out: str | Path, inputs: tuple[Path, ...] = ()) -> None:
    """A design study's folder: ``design.json`` (the chosen maneuver), its command table ``maneuver.csv`` (what
    ``calibopt maneuver design.json --csv`` writes), ``designed_study.yaml`` (the study flying it),
    ``results.json``, ``mc.csv`` (every Monte Carlo draw) and the report. ``results``: :func:`calibopt.run_design`'s
    (the Monte Carlo frame under ``_mc``)."""
    import yaml

    from calibopt.report.design import write_design_report

    mc = results["_mc"]
    dj = design_json(results)
    design_file = design_from_mapping(dj.to_dict(), "design.json")
    man = design_file.maneuver(study)
    table = export_design(design_file, study).table
    designed = designed_study(study.raw, man if results["gains_matter"] else replace(man, stop_gains=None),
                              name=f"{study.name}_designed")
    dj_text = finite_json(dj, "design.json")
    with _folder(out, inputs) as tmp:
        (tmp / "design.json").write_text(dj_text)
        table.to_csv(tmp / "maneuver.csv", index=False, float_format="%.15g")
        (tmp / "designed_study.yaml").write_text(
            f"# {study.name} with the maneuver chosen by calibopt design (design.json); run: calibopt run <this file>\n"
            + yaml.safe_dump(designed, sort_keys=False))
        (tmp / "results.json").write_text(finite_json(results, "results.json"))
        mc.to_csv(tmp / "mc.csv", index=False, float_format="%.10g")
        write_design_report(results, study.raw, tmp, hashlib.sha256(dj_text.encode()).hexdigest())


def write_estimate(result: dict[str, Any], corrections: dict[str, Any], out: str | Path, title: str,
                   inputs: tuple[Path, ...] = ()) -> None:
    """An estimate's folder: ``estimate.json``, the corrections (``corrections.json``, ``corrections.csv``) and the
    report (residuals, their autocorrelation and histogram, the estimates' correlation, the slew test)."""
    from calibopt.report.estimate import write_estimate_report

    with _folder(out, inputs) as tmp:
        (tmp / "estimate.json").write_text(finite_json(result, "estimate.json"))
        (tmp / "corrections.json").write_text(finite_json(corrections, "corrections.json"))
        (tmp / "corrections.csv").write_text(oc.csv_text(corrections))
        write_estimate_report(result, corrections, tmp, title)


def write_replan(result: dict[str, Any], study: Study, out: str | Path, inputs: tuple[Path, ...] = ()) -> None:
    """A re-plan's folder: ``design.json`` (the remaining stops from the attitude at the end of the data, with
    ``replanned_from`` and the fitted ``prefix``), ``maneuver.csv`` (the whole flight's command table from the
    re-plan's start, on the flight's clock), ``designed_study.yaml`` (the study flying the remaining stops),
    ``replan.json`` (the fit, the noise check, the comparison and its Monte Carlo), ``mc.csv`` and
    ``report.html``. ``result``: :func:`calibopt.replan`'s."""
    import yaml

    from calibopt.report.replan import write_replan_report

    dj = result["design"]
    design_file = design_from_mapping(dj, "design.json")
    man = design_file.maneuver(study)
    whole = result["_whole"]
    table = export_design(design_from_mapping(whole.as_dict(), "the whole flight"), study).table
    t0 = result["prefix"]["t_replan_s"]
    table = table[table["t_end_s"] > t0 + 1e-9].reset_index(drop=True)
    table.loc[0, "t_start_s"] = max(float(table.loc[0, "t_start_s"]), t0)
    designed = designed_study(study.raw, replace(man, stop_gains=None), name=f"{study.name}_replanned")
    with _folder(out, inputs) as tmp:
        (tmp / "design.json").write_text(finite_json(dj, "design.json"))
        table.to_csv(tmp / "maneuver.csv", index=False, float_format="%.15g")
        (tmp / "designed_study.yaml").write_text(
            f"# {study.name} flying the re-planned rest (design.json) from the attitude at the end of the data\n"
            + yaml.safe_dump(designed, sort_keys=False))
        public = {k: v for k, v in result.items() if not k.startswith("_")}
        (tmp / "replan.json").write_text(finite_json(public, "replan.json"))
        if result.get("_mc") is not None:
            result["_mc"].to_csv(tmp / "mc.csv", index=False, float_format="%.10g")
        write_replan_report(public, tmp)



def write_adaptive(result: dict[str, Any], out: str | Path, inputs: tuple[Path, ...] = ()) -> None:
    """``calibopt run --replan-at``'s folder: ``results.json`` (both arms' RMS with intervals, draw 0's re-plans),
    ``mc.csv`` (every draw of both arms), ``design_flown.json`` (draw 0's flight as flown with its re-plans: the
    maneuver of a design file) and ``report.html``."""
    from calibopt.report.replan import write_adaptive_report

    public = {k: v for k, v in result.items() if not k.startswith("_")}
    flown = (public.get("draw_0") or {}).get("flown")
    with _folder(out, inputs) as tmp:
        (tmp / "results.json").write_text(finite_json(public, "results.json"))
        result["_mc"].to_csv(tmp / "mc.csv", index=False, float_format="%.10g")
        if flown is not None:
            (tmp / "design_flown.json").write_text(finite_json(flown, "design_flown.json"))
        write_adaptive_report(public, tmp)
