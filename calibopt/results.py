"""Every result calibopt returns, in one module: the JSON contracts and the objects that carry them.

Two kinds, as scipy has both ``OptimizeResult`` (a mapping) and typed records:

- **Mappings** (:class:`ResultMapping`): a ``dict`` with keys readable as attributes, the scipy
  ``OptimizeResult`` habit; the keys are what ``calibopt run`` / ``design`` / ``estimate --json`` write.
  Private data (the flights, the Monte Carlo draws, the residual series) live under ``_`` keys that
  :meth:`ResultMapping.to_dict` and the JSON writer drop. :class:`EstimateResult` (and one subclass per
  method), :class:`RunResult`, :class:`DesignResult`.
- **Typed records** (frozen dataclasses with ``to_dict``): the fixed-shape parts of the contracts, built
  as objects and read as attributes (the report reads ``arm.rms_ci95_rad``, never a string path):
  :class:`ArmSummary` (one Monte Carlo arm), :class:`FailedDraws`, :class:`VariantRecord` and
  :class:`DesignRecord` (the ``design.json`` file). :func:`calibopt.outputs.finite_json` writes a record
  through its ``to_dict``, so the JSON is the record's fields in their declared order.

All values are SI (rad, rad/s, s) unless the key names another unit (``_deg``, ``_deg_s``); the frames keep
the units in their column names.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from calibopt.model.names import AXES, COMBO_KEYS
from calibopt.outputs import plain_data

#: ``status`` of a usable estimate.
STATUS_OK = "ok"
#: ``status`` of a fit that did not converge or that the data rejected (its numbers are not an estimate).
STATUS_FAILED = "failed"


class Record:
    """Mixin of the typed records: :meth:`to_dict` gives the fields in declared order (fields that are None and
    listed in ``_OPTIONAL`` are left out, as the contract omits them)."""

    _OPTIONAL: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        out = {}
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            v = getattr(self, f.name)
            if v is None and f.name in self._OPTIONAL:
                continue
            out[f.name] = plain_data(v)
        return out

    @classmethod
    def keys(cls) -> tuple[str, ...]:
        """The contract's keys (the fields' names, in order)."""
        return tuple(f.name for f in dataclasses.fields(cls))  # type: ignore[arg-type]


@dataclass(frozen=True)
class ArmSummary(Record):
    """One arm of a design's Monte Carlo (a design flown and estimated by one method): the RMS over the draws
    that gave an answer of the excess attitude error at yaw 0 per axis [rad], its 95 % interval, the failures."""

    method: str
    #: the closed form's averaging window [s] chosen (the best trial window), as text; None for lsq
    window_s: str | None
    n_draws: int
    n_failed_fits: int
    n_draws_attempted: int
    failed_fraction: float
    #: why draws failed: reason -> count
    failure_reasons: dict[str, int]
    rms_rad: dict[str, float]
    rms_ci95_rad: dict[str, tuple[float, float]]
    #: RMS estimation error of each combination [rad]
    rms_combination: dict[str, float]

    @property
    def failed(self) -> FailedDraws:
        return FailedDraws(self.n_failed_fits, self.n_draws_attempted, self.failed_fraction, self.failure_reasons)


@dataclass(frozen=True)
class FailedDraws(Record):
    """The draws of an arm that gave no answer (every RMS is over the others): ``design.json``'s record."""

    n_failed: int
    n_draws: int
    failed_fraction: float
    reasons: dict[str, int]


@dataclass(frozen=True)
class VariantRecord(Record):
    """One noise variant of a design study as ``design.json`` records it."""

    design: dict[str, Any]
    criterion: dict[str, Any]
    predicted_rms_rad: dict[str, float]
    monte_carlo_rms_rad: dict[str, dict[str, float]]
    monte_carlo_failed_draws: dict[str, FailedDraws]
    monte_carlo_flags: list[str]
    ratio_optimised_lsq_to_closed_form: dict[str, float]
    ratio_monte_carlo_to_predicted: dict[str, dict[str, float | None]]

    @classmethod
    def of(cls, v: dict[str, Any]) -> VariantRecord:
        """From a variant of the design study's results (``results["variants"][label]``)."""
        mc: dict[str, ArmSummary] = v["monte_carlo"]
        return cls(v["design"], v["criterion"], v["predicted_rms_rad"], {a: m.rms_rad for a, m in mc.items()},
                   {a: m.failed for a, m in mc.items()}, v["monte_carlo_flags"],
                   v["ratio_optimised_lsq_to_closed_form"], v["ratio_monte_carlo_to_predicted"])


@dataclass(frozen=True)
class DesignRecord(Record):
    """The ``design.json`` file: the maneuver (``stops``, ``gains``, ``slew_rate_deg_s``, ``total_time_s``, the
    entry/exit attitudes; covered by ``maneuver_sha256``) and the record of the study that made it."""

    _OPTIONAL = ("start_yaw_deg", "end_yaw_deg", "exit_direction", "slew_acceleration_deg_s2", "data_gaps_s",
                 "keep_out_yaw_deg", "keep_out_slews", "replanned_from", "prefix")

    stops: list[dict[str, float]]
    gains: dict[str, float]
    slew_rate_deg_s: float
    total_time_s: float
    start_yaw_deg: float | None
    end_yaw_deg: float | None
    #: the way the exit slew turns when not the short way (``shortest`` / ``positive`` / ``negative``)
    exit_direction: str | None
    #: the slews' acceleration limit [deg/s^2] the design was flown with (trapezoid / triangle profiles)
    slew_acceleration_deg_s2: float | None
    maneuver_sha256: str
    dt_s: float
    ehs_sample_period_s: float
    criterion: dict[str, Any]
    predicted_rms_rad: dict[str, float]
    gains_matter: bool
    variants: dict[str, VariantRecord]
    seed: int
    calibopt_version: str
    #: the Earth sensor's known blind windows the design planned for [s from the window's start]: a record
    data_gaps_s: list[list[float]] | None = None
    #: the yaw ranges no stop may sit in, [from, to] deg
    keep_out_yaw_deg: list[list[float]] | None = None
    #: the slews kept out of those ranges too (each turns the way ``stops[i].direction`` says)
    keep_out_slews: bool | None = None
    #: a re-plan's (``calibopt replan``): the design file it re-planned (``file``, ``sha256``, ``maneuver_sha256``)
    replanned_from: dict[str, Any] | None = None
    #: a re-plan's: the flight so far it was fitted on (the telemetry file and its ``sha256``, the stops flown, the
    #: re-plan's start on the flight's clock, the fit and the noise check)
    prefix: dict[str, Any] | None = None


class ResultMapping(dict):
    """Plain data with attribute access; :meth:`to_dict` is the JSON contract."""

    def __getattr__(self, name: str) -> Any:
        try:
            return self[name]
        except KeyError:
            raise AttributeError(name) from None

    def to_dict(self) -> dict[str, Any]:
        """The JSON contract: a plain dict (private ``_`` keys dropped)."""
        return {k: v for k, v in self.items() if not str(k).startswith("_")}


class EstimateResult(ResultMapping):
    """Result of an estimator, in the scipy habit: ``method``, ``status``, ``message``, ``corrections``,
    ``sigma``, ... (the JSON of ``calibopt estimate --json``, docs/study-format.md), keys readable as attributes.
    Callers check :attr:`success` before they use ``corrections``."""

    @property
    def success(self) -> bool:
        return self.get("status", STATUS_OK) == STATUS_OK

    def to_frame(self):
        """The corrections (and 1 sigma where known) as a pandas DataFrame, one row per combination."""
        import pandas as pd

        sig = self.get("sigma", {})
        return pd.DataFrame({"combination": list(self["corrections"]),
                             "estimate": list(self["corrections"].values()),
                             "sigma": [sig.get(k) for k in self["corrections"]]}).set_index("combination")

    to_dataframe = to_frame

    def stop_averages_frame(self):
        """The averages of the correction signals at each stop (four-position / stop-average; eq. 13) [rad]."""
        import pandas as pd

        return pd.DataFrame(self.get("stops", []))


class LsqResult(EstimateResult):
    """Result of the least-squares estimator (:func:`calibopt.estimation.lsq.estimate_lsq`)."""


class FourPositionResult(EstimateResult):
    """Result of the paper's closed form, eq. (14) (:func:`.four_position.estimate_four_position`)."""


class StopAverageResult(EstimateResult):
    """Result of the generalised eq. (14) (:func:`calibopt.estimation.stop_average.estimate_stop_average`)."""


class RunResult(ResultMapping):
    """What :func:`calibopt.run_calibration` returns (the ``results.json`` of ``calibopt run``)."""

    def to_frame(self):
        """Per-pass corrections: one row per (pass, combination) with the increment the pass estimated,
        its 1 sigma (lsq), the cumulative correction applied, the truth and the remaining error."""
        import pandas as pd

        rows = []
        for p in self["passes"]:
            est = p["estimates"].get(self["calibration_method"], {})
            sig = est.get("sigma", {}) if isinstance(est, dict) else {}
            for k in COMBO_KEYS:
                rows.append({"pass": p["pass"], "combination": k, "increment": p["increment"][k],
                             "sigma": sig.get(k), "correction": p["corrections"][k], "truth": self["truth"][k],
                             "error": p["correction_error"][k]})
        return pd.DataFrame(rows).set_index(["pass", "combination"])

    to_dataframe = to_frame

    def attitude_frame(self):
        """Attitude errors at yaw 0 [rad] by axis: before calibration, after each pass, eq. (15)'s prediction."""
        import pandas as pd

        cols = {"uncalibrated": self["uncalibrated_error_rad"]}
        for p in self["passes"]:
            cols[f"after_pass{p['pass']}"] = p["post_calibration_error_rad"]
        cols["eq15_prediction"] = self["eq15_prediction_rad"]
        return pd.DataFrame(cols).loc[list(AXES)].rename_axis("axis")

    def stop_averages_frame(self):
        """The recursive-mean averages of the correction signals at each stop of each pass (eq. 13) [rad]."""
        import pandas as pd

        rows = [{"pass": p["pass"], **s} for p in self["passes"] for s in p["stop_averages"]]
        return pd.DataFrame(rows)

    def timeseries(self, every: int = 5):
        """The decimated flight record (``timeseries.csv``) as a DataFrame."""
        if "_flights" not in self:
            raise AttributeError("this result holds no flight record (it was read back from JSON)")
        return timeseries_frame(self, every)


def arm_summary(m: ArmSummary | dict[str, Any]) -> ArmSummary:
    """An arm's summary as the record (a ``results.json`` read back holds it as plain data)."""
    return m if isinstance(m, ArmSummary) else ArmSummary(**{k: m[k] for k in ArmSummary.keys()})


class DesignResult(ResultMapping):
    """What :func:`calibopt.run_design` returns (the ``results.json`` of ``calibopt design``); built from that file's
    content too (``DesignResult({**json.load(f), "_mc": pandas.read_csv(mc_csv)})``): the Monte Carlo arms are
    :class:`ArmSummary` records either way."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        for v in self.get("variants", {}).values():
            if isinstance(v, dict) and "monte_carlo" in v:
                v["monte_carlo"] = {a: arm_summary(m) for a, m in v["monte_carlo"].items()}

    @property
    def monte_carlo(self):
        """Every Monte Carlo draw (``mc.csv``): one row per (variant, arm, draw)."""
        return self["_mc"]

    def to_frame(self):
        """The compared designs: one row per (variant, arm) with the Monte Carlo RMS excess attitude error
        per axis [rad], its 95 % interval, the number of draws and of failed fits."""
        import pandas as pd

        rows = []
        for variant, v in self["variants"].items():
            for arm, m in v["monte_carlo"].items():
                row = {"variant": variant, "arm": arm, "method": m.method, "n_draws": m.n_draws,
                       "n_failed_fits": m.n_failed_fits}
                for ax in AXES:
                    row[f"rms_{ax}_rad"] = m.rms_rad[ax]
                    lo, hi = m.rms_ci95_rad[ax]
                    row[f"rms_{ax}_ci95_lo_rad"], row[f"rms_{ax}_ci95_hi_rad"] = lo, hi
                rows.append(row)
        return pd.DataFrame(rows).set_index(["variant", "arm"])

    to_dataframe = to_frame

    def stops_frame(self):
        """The chosen maneuver: one row per stop (yaw [deg], dwell [s])."""
        import pandas as pd

        return pd.DataFrame(self["design"]["stops"])


def timeseries_frame(results: dict, every: int):
    """Decimated time series of all flights (calibration passes, then verification): ``timeseries.csv``."""
    import pandas as pd

    frames = []
    for f in results["_flights"]:
        r = f.result
        sl = slice(None, None, every)
        frames.append(pd.DataFrame({
            "t_s": f.t0_s + r.t_s[sl],
            "phase": f.phase,
            "psi_p_deg": np.mod(np.rad2deg(f.program.yaw_at_steps()), 360.0)[sl],
            **{f"{ax}_arcmin": np.rad2deg(r.output(ax)[sl]) * 60 for ax in AXES},
            **{f"{s}_arcsec": np.rad2deg(r.output(s)[sl]) * 3600 for s in ("eps", "mu", "lam")},
        }))
    return pd.concat(frames, ignore_index=True)
