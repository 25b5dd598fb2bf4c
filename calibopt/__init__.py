"""calibopt: design and run the in-flight calibration of a 3D orbital gyrocompass.

The public API (documented in ``docs/api.md``)::

    import calibopt
    study = calibopt.load_study("studies/paper_fig3.yaml")
    run = calibopt.run_calibration(study)             # fly, calibrate, verify (plain data)
    tel = calibopt.read_telemetry("reports/paper_fig3/telemetry_pass1.csv")
    est = calibopt.estimate(tel, study, "lsq")        # an LsqResult: check est.success
    ident = calibopt.identify(study)                  # what the study's maneuver can determine
"""

from __future__ import annotations

import os
import warnings
from importlib import resources as _resources

from calibopt import examples as _examples
from calibopt import folders
from calibopt import noise_fit as _nf
from calibopt._version import __version__
from calibopt.calibration import design_telemetry, run_study
from calibopt.calibration import simulate_telemetry as _sim
from calibopt.choices import Backend, Executor, Loss, Method, SlewHandling, values  # noqa: E402
from calibopt.codegen.cache import default_cache as _default_cache
from calibopt.config import load_study as _load_file
from calibopt.config import study_from_dict as _from
from calibopt.design.adaptive import Truth, fly_adaptive
from calibopt.design.export import DesignFile, design_from_mapping, read_design, window_note
from calibopt.design.export import with_design as _with
from calibopt.design.replan import design_of
from calibopt.design.replan import replan as _replan
from calibopt.design.run import run_design as _run
from calibopt.errors import (  # noqa: E402
    CalibOptError,
    CompileError,
    ConfigError,
    DesignError,
    IdentifiabilityError,
    OutputError,
    ResourceError,
    ResultError,
    SolverError,
    TelemetryError,
)
from calibopt.estimation import estimate as _estimate
from calibopt.estimation import identifiability as ident
from calibopt.examples import load_example as _load_example
from calibopt.ops import corrections as oc
from calibopt.ops.maneuver import ManeuverExport
from calibopt.ops.maneuver import export as _export
from calibopt.progress import reporter, stage
from calibopt.results import DesignResult, ResultMapping, RunResult
from calibopt.sections import EstimationSpec, Study  # noqa: E402
from calibopt.sim import files as _files
from calibopt.telemetry import Telemetry
from calibopt.telemetry_csv import read_telemetry as _read


def load_study(path, need_maneuver: bool = True) -> Study:
    """Load and check a study YAML file (raises :class:`ConfigError` naming the field and the fix)."""
    if not isinstance(path, (str, os.PathLike)):
        raise ConfigError("path", f"expected a file path, got {type(path).__name__}", "give the study's YAML path")
    return _load_file(path, need_maneuver=need_maneuver)


def load_example(name: str, need_maneuver: bool = True) -> Study:
    """An example study shipped with calibopt (``calibopt init --list``: paper_fig3, realistic_leo)."""
    return _load_example(name, need_maneuver)


def study_from_dict(data, name: str = "study", need_maneuver: bool = True, base_dir=None) -> Study:
    """Check a study given as a mapping (the parsed YAML) and return a :class:`Study`; files it names
    (``orbit.omm``, ``orbit.ephemeris``) are relative to ``base_dir`` (default: the working directory)."""

    if not isinstance(name, str):
        raise ConfigError("name", f"expected text, got {type(name).__name__}", "give the study's name as text")
    return _from(data, default_name=name, need_maneuver=need_maneuver, base_dir=base_dir)


def read_telemetry(path, columns=None, units=None, time_tolerance_s=None, sample_period_s=None, time_scale=None):
    """Read and check a telemetry CSV (raises :class:`TelemetryError` naming the row, column and fix).

    ``columns``: calibopt's signal -> the file's column (``{"t_s": "time_utc", "eps": "roll_arcsec"}`` or
    ``"t_s=time_utc,eps=roll_arcsec"``); ``units``: angle unit of columns without a suffix (``"deg"`` or
    per signal); ``time_tolerance_s``: snap jittered time stamps onto the sample grid (of
    ``sample_period_s`` when given); ISO-8601 times and empty cells (missing samples) are read as they come:
    ``time_scale`` ``utc`` / ``tai`` / ``gps`` (default from the time column's name: ``t_utc``, ``t_tai``, ``t_gps``,
    ``t_gps_s`` for GPS seconds), the first row's instant kept as ``Telemetry.epoch_utc``.
    """

    if not isinstance(path, (str, os.PathLike)):
        raise TelemetryError(f"path: expected a file path, got {type(path).__name__}")
    return _read(path, columns=columns, units=units, time_tolerance_s=time_tolerance_s,
                 sample_period_s=sample_period_s, time_scale=time_scale)


def estimate(telemetry, study_or_spec, method: Method | str = Method.LSQ):
    """Estimate the five combinations from telemetry (``lsq`` or ``four-position``); returns an EstimateResult."""

    return _estimate(telemetry, study_or_spec, method)


def identify(study: Study, telemetry=None) -> dict:
    """Which errors the study's maneuver (or ``telemetry``'s yaw program) can determine (stop rank, full-set SVD)."""

    _check_study(study)
    _check_telemetry(telemetry, optional=True)
    if telemetry is None:
        telemetry = design_telemetry(study)
    return ident.analyse(telemetry, study.estimation_spec())


def simulate_telemetry(study: Study, n_draws: int = 1, seed: int | None = None) -> list:
    """Fly the study's maneuver ``n_draws`` times (noise draw ``i`` of ``seed``) and return the telemetry of each."""

    _check_study(study)
    n_draws = _check_int("n_draws", n_draws, 1)
    if seed is not None:
        seed = _check_int("seed", seed, 0)
    if not study.maneuver.defined:
        raise ConfigError("maneuver", "simulating telemetry needs stops and a dwell",
                          "give maneuver.stops_deg and dwell_s")
    return _sim(study, n_draws=n_draws, seed=seed)


def telemetry_table(study: Study, seed: int | None = None, ground_segment: bool = False):
    """One flight of the study's maneuver as the table ``calibopt simulate --out`` writes (a pandas DataFrame):
    ``t_s, psi_p_rad, eps_rad, mu_rad, lam_rad``, or with ``ground_segment`` as a ground segment gives it
    (``time_utc`` ISO 8601 UTC from the study's epoch, ``yaw_deg, roll_arcsec, pitch_arcsec``)."""

    _check_study(study)
    if seed is not None:
        seed = _check_int("seed", seed, 0)
    _check_bool("ground_segment", ground_segment)
    return _files.telemetry_frame(study, seed, ground_segment)


def static_log(study: Study, sensor: str = "gyro", duration_s: float = 4 * 3600.0, seed: int | None = None):
    """A static log of one sensor (``gyro`` or ``ehs``) at rest for ``duration_s`` [s] (the study's constant
    errors of that sensor plus its noise): the table ``calibopt simulate --static-log`` writes, the input of
    :func:`fit_noise`."""

    _check_study(study)
    _check_sensor(sensor)
    if isinstance(duration_s, bool) or not isinstance(duration_s, (int, float)) or not 0 < duration_s < float("inf"):
        raise CalibOptError(f"duration_s must be a positive number of seconds, got {duration_s!r}")
    if seed is not None:
        seed = _check_int("seed", seed, 0)
    return _files.static_log_frame(study, sensor, float(duration_s), seed)


def fit_noise(log, sensor: str):
    """Fit the noise terms of a static log (a CSV path: ``t_s`` and the sensor's axes with units in their names)
    by its Allan variance: a :class:`calibopt.noise_fit.Fit` (SI terms, the Allan deviations, warnings; its
    ``noise_section`` the study's ``noise:`` keys, what ``calibopt noise-fit --yaml`` writes)."""

    _check_sensor(sensor)
    if not isinstance(log, (str, os.PathLike)):
        raise CalibOptError(f"log: expected the path of a static log CSV, got {type(log).__name__}")
    return _nf.fit_log(_nf.read_log(log, sensor))


def export_maneuver(design, study=None, start_utc: str | None = None, time_resolution_s: float | None = None,
                    angle_resolution_deg: float | None = None, aem_step_s: float = 1.0, dt_s: float | None = None,
                    sample_period_s: float | None = None, aem: bool = False) -> ManeuverExport:
    """The design file ``design`` (a path) as operations fly it: ``.table`` the command table (``maneuver.csv``),
    ``.record`` its JSON record (conventions, epoch, rounding, prediction), ``.aem`` the CCSDS AEM text (with
    ``aem``), ``.notes``. ``study``: the study YAML the design belongs to (default: ``designed_study.yaml`` beside
    the design file); ``start_utc``: the UTC of the first command; the resolutions round the command times [s] and
    stop yaws [deg] (the prediction is recomputed)."""

    if not isinstance(design, (str, os.PathLike)):
        raise CalibOptError(f"design: expected the path of a design.json, got {type(design).__name__}")
    if study is not None and not isinstance(study, (str, os.PathLike)):
        raise CalibOptError(f"study: expected the path of the study YAML, got {type(study).__name__}")
    _check_bool("aem", aem)
    return _export(str(design), None if study is None else str(study), start_utc, time_resolution_s,
                   angle_resolution_deg, aem_step_s, dt_s, sample_period_s, want_aem=aem)


def run_calibration(study: Study, progress: bool = False):
    """Fly the study's calibration passes and verification flights; a :class:`calibopt.results.RunResult`
    (the ``results.json`` mapping; ``.to_frame()`` per-pass corrections, ``.attitude_frame()``,
    ``.stop_averages_frame()``, ``.timeseries()``). ``progress``: a line per pass on stderr."""

    _check_study(study)
    _check_bool("progress", progress)
    if not study.maneuver.defined:
        raise ConfigError("maneuver", "a calibration run needs stops and a dwell",
                          "give maneuver.stops_deg and dwell_s")
    return RunResult(run_study(study, progress=stage if progress else None))


def corrections(result, study: Study, telemetry=None) -> dict:
    """The corrections to upload (``corrections.json``: the on-board parameters in the study's units, with 1 and 3
    sigma) of a :func:`run_calibration` result, or of an :func:`estimate` result (``telemetry``: the file it came
    from, recorded)."""

    _check_study(study)
    if not isinstance(result, dict):
        raise CalibOptError(f"result: expected a run or estimate result, got {type(result).__name__}")
    if "passes" in result:
        return oc.from_run(result, study.raw)
    return oc.from_estimate(result, study.raw, "" if telemetry is None else str(telemetry))


def write_run(result, study: Study, out) -> dict:
    """Write a :func:`run_calibration` result's folder ``out`` (what ``calibopt run`` writes: each pass's telemetry,
    ``timeseries.csv``, ``results.json``, the corrections, the reports), replaced whole; returns the corrections."""

    _check_study(study)
    if not isinstance(result, dict) or "passes" not in result or not any("_telemetry" in p for p in result["passes"]):
        raise CalibOptError("result: expected the result of calibopt.run_calibration in this session (it holds the "
                            "flights; one read back from results.json does not)")
    return folders.write_run(result, study, out)


def write_design(result, study: Study, out) -> None:
    """Write a :func:`run_design` result's folder ``out`` (what ``calibopt design`` writes: ``design.json``,
    ``maneuver.csv``, ``designed_study.yaml``, ``results.json``, ``mc.csv``, the report), replaced whole."""

    _check_study(study)
    if not isinstance(result, dict) or "_mc" not in result:
        raise CalibOptError("result: expected the result of calibopt.run_design in this session (it holds the "
                            "Monte Carlo draws)")
    folders.write_design(result, study, out)


def write_estimate(result, study: Study, out, telemetry=None) -> None:
    """Write an :func:`estimate` result's folder ``out`` (what ``calibopt estimate --report`` writes:
    ``estimate.json``, the corrections, the report), replaced whole; a failed fit is an error here."""

    if not isinstance(result, dict) or "corrections" not in result:
        raise CalibOptError(f"result: expected the result of calibopt.estimate, got {type(result).__name__}")
    if result.get("status", "ok") != "ok":
        raise ResultError(f"{result.get('method', 'the fit')}: {result.get('message', 'failed')}; nothing written")
    name = "telemetry" if telemetry is None else os.path.basename(str(telemetry))
    folders.write_estimate(result, corrections(result, study, telemetry), out, f"calibopt estimate: {name}")


def run_design(study: Study, draws: int | None = None, executor: str = "local", progress: bool = False,
               gm_variant: bool = True, scheduler: str | None = None):
    """Optimise the study's maneuver and validate it by Monte Carlo; a :class:`calibopt.results.DesignResult`
    (the ``results.json`` mapping; ``.to_frame()`` the compared designs, ``.monte_carlo`` every draw,
    ``.stops_frame()`` the chosen maneuver)."""

    _check_study(study)
    if draws is not None and (not isinstance(draws, int) or isinstance(draws, bool) or draws < 2):
        raise CalibOptError(f"draws must be an integer >= 2, got {draws!r}")

    if executor not in values(Executor):
        raise CalibOptError(f"executor must be one of {', '.join(values(Executor))}, got {executor!r}")
    _check_bool("progress", progress)
    _check_bool("gm_variant", gm_variant)
    if scheduler is not None and not isinstance(scheduler, str):
        raise CalibOptError(f"scheduler must be a Dask scheduler address (text), got {type(scheduler).__name__}")
    results, mc = _run(study, draws, executor, scheduler, progress=progress, gm_variant=gm_variant)
    return DesignResult({**results, "_mc": mc})


def replan(study: Study, design, telemetry, telemetry_path=None, draws: int | None = None, progress: bool = False):
    """Re-optimise the rest of a design from the telemetry of its flight so far (``calibopt replan``): the prefix
    fitted by lsq (the noise re-estimated where its residuals contradict the declared one), the remaining stops
    optimised in the budget left from the attitude at the end of the data, with the fit's information as the prior;
    compared with continuing as planned (predicted, and a Monte Carlo of both with ``draws``; 0 for none).
    ``design``: a design.json path (or its checked file); ``telemetry``: a CSV path or :class:`Telemetry`. Returns the
    ``replan.json`` mapping; ``["design"]`` is the remaining design file."""

    _check_study(study)
    _check_bool("progress", progress)
    if draws is not None and draws != 0:
        draws = _check_int("draws", draws, 2)
    d = design if isinstance(design, DesignFile) else None
    if d is None:
        if not isinstance(design, (str, os.PathLike)):
            raise CalibOptError(f"design: expected the path of a design.json, got {type(design).__name__}")
        d = read_design(design)
    if isinstance(telemetry, (str, os.PathLike)):
        telemetry_path = str(telemetry) if telemetry_path is None else telemetry_path
        telemetry = read_telemetry(telemetry)
    _check_telemetry(telemetry)
    return ResultMapping(_replan(study, d, telemetry, None if telemetry_path is None else str(telemetry_path),
                                 draws, progress=progress))


def write_replan(result, study: Study, out) -> None:
    """Write a :func:`replan` result's folder ``out`` (what ``calibopt replan`` writes: the remaining ``design.json``,
    ``maneuver.csv`` from the re-plan's start, ``designed_study.yaml``, ``replan.json``, ``mc.csv``, the report),
    replaced whole."""

    _check_study(study)
    if not isinstance(result, dict) or "_whole" not in result:
        raise CalibOptError("result: expected the result of calibopt.replan in this session")
    folders.write_replan(result, study, out)


def run_adaptive(study: Study, design, replan_at, draws: int = 1, truth_noise_scale: float = 1.0,
                 truth_loop_percent: float = 0.0, truth_gaps_s=(), progress: bool = False) -> dict:
    """Fly a design in simulation with re-plans in flight at ``replan_at`` [s from the first stop's start] (fly to T1,
    fit, re-plan, fly on) against it flown as planned, on the same ``draws`` draws (``calibopt run --replan-at``); the
    flight's truth may differ from the declared model (``truth_noise_scale``: every noise sigma times it;
    ``truth_loop_percent``: the loop that flies off by that share; ``truth_gaps_s``: ``[(from, to), ...]`` [s from the
    window's start] where the Earth sensor is blind unplanned). Returns the record (``fixed`` and ``adaptive`` RMS
    per axis with 95 % intervals; private ``_mc`` the rows per draw)."""
    _check_study(study)
    _check_bool("progress", progress)
    draws = _check_int("draws", draws, 1)
    d = design if isinstance(design, DesignFile) else read_design(design)
    try:
        times = tuple(float(t) for t in ([replan_at] if isinstance(replan_at, (int, float)) else replan_at))
    except (TypeError, ValueError):
        raise CalibOptError(f"replan_at: expected times in seconds, got {replan_at!r}") from None
    flown = _with(study, d)
    try:
        gaps = tuple((float(a), float(b)) for a, b in truth_gaps_s)
    except (TypeError, ValueError):
        raise CalibOptError(f"truth_gaps_s: expected (from, to) pairs in seconds, got {truth_gaps_s!r}") from None
    truth = Truth(float(truth_noise_scale), float(truth_loop_percent), gaps)
    if progress:
        stage(f"run: the design flown with re-plans at {', '.join(f'{t:g}' for t in times)} s and as planned, "
              f"{draws} draw(s)")
    rec, df = fly_adaptive(flown, design_of(flown, d), times, draws, truth,
                           progress=reporter("run: draws") if progress else None)
    return ResultMapping({**rec, "design_file": d.record(), "calibopt_version": __version__, "_mc": df})


def write_adaptive(result, study: Study, out, inputs=()) -> None:
    """Write a :func:`run_adaptive` result's folder ``out``: ``results.json``, ``mc.csv`` (both arms per draw),
    ``design_flown.json`` (draw 0's flight with its re-plans, a design file) and ``report.html``, replaced whole."""
    _check_study(study)
    if not isinstance(result, dict) or "_mc" not in result or "adaptive" not in result:
        raise CalibOptError("result: expected the result of calibopt.run_adaptive in this session")
    folders.write_adaptive(result, out, tuple(inputs))


def with_design(study: Study, design) -> Study:
    """``study`` flying a design's maneuver (stops, dwells, gains, slew rate); ``design`` is a
    :class:`calibopt.results.DesignResult`, the mapping of a ``design.json``, or the path of one."""

    _check_study(study)
    if isinstance(design, (str, os.PathLike)):
        d = read_design(design)
    elif isinstance(design, dict):
        d = design_from_mapping(design)
    else:
        raise CalibOptError(f"design: expected a DesignResult, a design.json mapping or a path, got "
                            f"{type(design).__name__}")
    if d.edited:
        warnings.warn(d.edited_note, stacklevel=2)
    flown = _with(study, d)
    if (note := window_note(study, flown)) is not None:
        warnings.warn(note, stacklevel=2)
    return flown


def list_examples() -> dict:
    """``name -> description`` of every example study shipped with calibopt (``calibopt init --list``)."""
    return _examples.list_examples()


def example_text(name: str) -> str:
    """The YAML text of the shipped example study ``name`` (``calibopt init --example NAME``)."""
    return _examples.example_text(name)


def template_text(name: str = "my_study") -> str:
    """A commented template study of every section, named ``name`` (``calibopt init FILE``)."""
    return _examples.template_text(name)


def tutorial_notebook_text() -> str:
    """The tutorial notebook (JSON text; ``calibopt init --notebook FILE``)."""
    return _resources.files("calibopt").joinpath("notebooks/tutorial.ipynb").read_text()


def compiled_cache():
    """The machine's cache of compiled C (``calibopt cache``): ``.directory``, ``.compiler``, ``.entries()``,
    ``.damaged()``, ``.clear()``; shared by every calibopt on the machine (``CALIBOPT_CACHE_DIR``)."""
    return _default_cache()


def _check_int(name: str, value, lowest: int) -> int:
    """``value`` as a Python int (numpy integers too), or a one-line error."""
    import numbers

    import numpy as np

    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral) or value < lowest:
        raise CalibOptError(f"{name} must be an integer >= {lowest}, got {value!r}")
    return int(value)


def _check_bool(name: str, value) -> None:
    if not isinstance(value, bool):
        raise CalibOptError(f"{name} must be True or False, got {value!r}")


def _check_sensor(sensor) -> None:
    if sensor not in ("gyro", "ehs"):
        raise CalibOptError(f"sensor must be 'gyro' or 'ehs', got {sensor!r}")


def _check_telemetry(telemetry, optional: bool = False) -> None:
    if telemetry is None and optional:
        return
    if not isinstance(telemetry, Telemetry):
        raise CalibOptError(f"telemetry: expected Telemetry, got {type(telemetry).__name__} "
                            "(read a file with calibopt.read_telemetry)")


def _check_study(study) -> None:
    if not isinstance(study, Study):
        raise CalibOptError(f"expected a Study, got {type(study).__name__} (load one with calibopt.load_study)")


__all__ = [
    "Backend", "CalibOptError", "CompileError", "ConfigError", "DesignError", "EstimationSpec", "IdentifiabilityError",
    "Loss", "Method", "OutputError", "ResourceError", "ResultError", "SlewHandling", "SolverError", "Study",
    "TelemetryError", "__version__",
    "compiled_cache", "corrections", "estimate", "example_text", "export_maneuver", "fit_noise", "identify",
    "list_examples", "load_example", "load_study", "read_telemetry", "replan", "run_adaptive", "run_calibration",
    "run_design",
    "simulate_telemetry", "static_log", "study_from_dict", "telemetry_table", "template_text",
    "tutorial_notebook_text", "with_design", "write_adaptive", "write_design", "write_estimate", "write_replan",
    "write_run",
]
