"""Result of an estimator, in the scipy habit: a mapping with attribute access, ``status``, ``message``, ``success``.

The keys are the JSON contract of ``calibopt estimate --json`` (docs/study-format.md);
:meth:`EstimateResult.to_dict` gives that plain data. Callers check :attr:`success`
before they use ``corrections``.
"""

from __future__ import annotations

from typing import Any

#: ``status`` of a usable result.
STATUS_OK = "ok"
#: ``status`` of a fit that did not converge (its numbers are not an estimate).
STATUS_FAILED = "failed"


class EstimateResult(dict):
    """Plain data of one estimate (``method``, ``corrections``, ``sigma``, ...), keys readable as attributes."""

    def __getattr__(self, name: str) -> Any:
        try:
            return self[name]
        except KeyError:
            raise AttributeError(name) from None

    @property
    def success(self) -> bool:
        return self.get("status", STATUS_OK) == STATUS_OK

    def to_dict(self) -> dict[str, Any]:
        """The JSON contract: a plain dict (private ``_`` keys dropped)."""
        return {k: v for k, v in self.items() if not str(k).startswith("_")}

    def to_frame(self):
        """The corrections (and 1 sigma where known) as a pandas DataFrame, one row per combination."""
        import pandas as pd

        sig = self.get("sigma", {})
        return pd.DataFrame({"combination": list(self["corrections"]),
                             "estimate": list(self["corrections"].values()),
                             "sigma": [sig.get(k) for k in self["corrections"]]}).set_index("combination")


class LsqResult(EstimateResult):
    """Result of the least-squares estimator (:func:`calibopt.estimation.lsq.estimate_lsq`)."""


class FourPositionResult(EstimateResult):
    """Result of the paper's closed form, eq. (14) (:func:`.four_position.estimate_four_position`)."""
