"""Result of an estimator, in the scipy habit: a mapping with attribute access, ``status``, ``message``, ``success``.

The keys are the JSON contract of ``calibopt estimate --json`` (docs/study-format.md);
:meth:`EstimateResult.to_dict` gives that plain data. Callers check :attr:`success`
before they use ``corrections``.
"""

from __future__ import annotations

from calibopt.results import ResultMapping

#: ``status`` of a usable result.
STATUS_OK = "ok"
#: ``status`` of a fit that did not converge (its numbers are not an estimate).
STATUS_FAILED = "failed"


class EstimateResult(ResultMapping):
    """Plain data of one estimate (``method``, ``corrections``, ``sigma``, ...), keys readable as attributes."""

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
