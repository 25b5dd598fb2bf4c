"""Result objects of the public API: mappings (the JSON contracts) that convert to pandas.

Each is a ``dict`` in the scipy ``OptimizeResult`` habit (keys readable as attributes); the keys
are what ``calibopt run`` / ``calibopt design`` write to ``results.json``. Private data (the
flights, the Monte Carlo draws) live under ``_`` keys that :meth:`ResultMapping.to_dict` drops.
All values are SI (rad, rad/s, s); the frames keep the units in their column names.
"""

from __future__ import annotations

from typing import Any

from calibopt.model.names import AXES, COMBO_KEYS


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


class DesignResult(ResultMapping):
    """What :func:`calibopt.run_design` returns (the ``results.json`` of ``calibopt design``)."""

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
                row = {"variant": variant, "arm": arm, "method": m["method"], "n_draws": m["n_draws"],
                       "n_failed_fits": m["n_failed_fits"]}
                for ax in AXES:
                    row[f"rms_{ax}_rad"] = m["rms_rad"][ax]
                    lo, hi = m["rms_ci95_rad"][ax]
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
    import numpy as np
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
