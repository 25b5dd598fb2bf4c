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

__version__ = "0.1.0"

from calibopt.choices import Backend, Loss, Method, SlewHandling  # noqa: E402
from calibopt.errors import (  # noqa: E402
    CalibOptError,
    CompileError,
    ConfigError,
    DesignError,
    IdentifiabilityError,
    OutputError,
    SolverError,
    TelemetryError,
)
from calibopt.sections import EstimationSpec, Study  # noqa: E402


def load_study(path, need_maneuver: bool = True) -> Study:
    """Load and check a study YAML file (raises :class:`ConfigError` naming the field and the fix)."""
    from calibopt.config import load_study as _load

    return _load(path, need_maneuver=need_maneuver)


def study_from_dict(data, name: str = "study", need_maneuver: bool = True) -> Study:
    """Check a study given as a mapping (the parsed YAML) and return a :class:`Study`."""
    from calibopt.config import study_from_dict as _from

    return _from(data, default_name=name, need_maneuver=need_maneuver)


def read_telemetry(path):
    """Read and check a telemetry CSV (raises :class:`TelemetryError` naming the row, column and fix)."""
    from calibopt.telemetry import read_telemetry as _read

    return _read(path)


def estimate(telemetry, study_or_spec, method: Method | str = Method.LSQ):
    """Estimate the five combinations from telemetry (``lsq`` or ``four-position``); returns an EstimateResult."""
    from calibopt.estimation import estimate as _estimate

    return _estimate(telemetry, study_or_spec, method)


def identify(study: Study, telemetry=None) -> dict:
    """Which errors the study's maneuver (or ``telemetry``'s yaw program) can determine (stop rank, full-set SVD)."""
    from calibopt.estimation import identifiability as ident

    _check_study(study)
    if telemetry is None:
        from calibopt.calibration import design_telemetry

        telemetry = design_telemetry(study)
    return ident.analyse(telemetry, study.estimation_spec())


def simulate_telemetry(study: Study, n_draws: int = 1, seed: int | None = None) -> list:
    """Fly the study's maneuver ``n_draws`` times (noise draw ``i`` of ``seed``) and return the telemetry of each."""
    from calibopt.calibration import simulate_telemetry as _sim

    _check_study(study)
    if not study.maneuver.defined:
        raise ConfigError("maneuver", "simulating telemetry needs stops and a dwell",
                          "give maneuver.stops_deg and dwell_s")
    return _sim(study, n_draws=n_draws, seed=seed)


def run_calibration(study: Study) -> dict:
    """Fly the study's calibration passes and verification flights; plain data (see ``results.json``)."""
    from calibopt.calibration import run_study

    _check_study(study)
    if not study.maneuver.defined:
        raise ConfigError("maneuver", "a calibration run needs stops and a dwell",
                          "give maneuver.stops_deg and dwell_s")
    return run_study(study)


def run_design(study: Study, draws: int | None = None, executor: str = "local", progress: bool = False):
    """Optimise the study's maneuver and validate it by Monte Carlo; returns ``(results, mc_frame)``."""
    from calibopt.design.run import run_design as _run

    _check_study(study)
    if draws is not None and (not isinstance(draws, int) or isinstance(draws, bool) or draws < 2):
        raise CalibOptError(f"draws must be an integer >= 2, got {draws!r}")
    return _run(study, draws, executor, progress=progress)


def _check_study(study) -> None:
    if not isinstance(study, Study):
        raise CalibOptError(f"expected a Study, got {type(study).__name__} (load one with calibopt.load_study)")


__all__ = [
    "Backend", "CalibOptError", "CompileError", "ConfigError", "DesignError", "EstimationSpec", "IdentifiabilityError",
    "Loss", "Method", "OutputError", "SlewHandling", "SolverError", "Study", "TelemetryError", "__version__",
    "estimate", "identify", "load_study", "read_telemetry", "run_calibration", "run_design", "simulate_telemetry",
    "study_from_dict",
]
