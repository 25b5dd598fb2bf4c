"""Estimate the five calibration combinations from telemetry: one front end, one module per method.

``estimate(telemetry, spec, method)`` dispatches through :data:`METHODS` (the scipy
``solve_ivp`` habit); :class:`calibopt.sections.EstimationSpec` carries what an estimator
needs (loop, noise, options). Methods: ``lsq`` (:mod:`.lsq`), ``four-position``
(:mod:`.four_position`, the paper's eq. 14), ``stop-average`` (:mod:`.stop_average`, eq. 14 at any stops).
"""

from __future__ import annotations

from collections.abc import Callable

from calibopt.choices import Method
from calibopt.errors import CalibOptError
from calibopt.estimation.four_position import estimate_four_position
from calibopt.estimation.lsq import estimate_lsq
from calibopt.estimation.stop_average import estimate_stop_average
from calibopt.results import EstimateResult, FourPositionResult, LsqResult
from calibopt.sections import EstimationSpec, Study, as_spec
from calibopt.telemetry import Telemetry


def _lsq(tel: Telemetry, spec: EstimationSpec) -> LsqResult:
    return estimate_lsq(tel, spec)


def _four_position(tel: Telemetry, spec: EstimationSpec) -> FourPositionResult:
    return estimate_four_position(tel, spec)


def _stop_average(tel: Telemetry, spec: EstimationSpec) -> EstimateResult:
    return estimate_stop_average(tel, spec)


#: The estimators, by method; the first is the default of ``calibopt estimate``.
METHODS: dict[Method, Callable[[Telemetry, EstimationSpec], EstimateResult]] = {
    Method.LSQ: _lsq,
    Method.FOUR_POSITION: _four_position,
    Method.STOP_AVERAGE: _stop_average,
}


def estimate(tel: Telemetry, spec: EstimationSpec | Study, method: Method | str = Method.LSQ) -> EstimateResult:
    """Estimate the five combinations from ``tel`` by ``method`` (:data:`METHODS`).

    ``spec``: what the estimator needs (:meth:`calibopt.sections.Study.estimation_spec`), or a whole study.
    """

    spec = as_spec(spec)
    if not isinstance(tel, Telemetry):
        raise CalibOptError(f"expected Telemetry, got {type(tel).__name__} (read a file with calibopt.read_telemetry)")
    try:
        m = Method(method)
    except ValueError:
        raise CalibOptError(f"unknown method {method!r}; use one of {', '.join(x.value for x in Method)}") from None
    return METHODS[m](tel, spec)


__all__ = ["METHODS", "EstimateResult", "FourPositionResult", "LsqResult", "estimate"]
