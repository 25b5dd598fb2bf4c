"""Resource guards: the memory a run or a fit will need, estimated from the study before anything is allocated.

The estimates are linear models of the peak resident memory measured on this machine (``calibopt run`` /
``calibopt estimate`` at several sizes; the estimator's terms re-measured 2026-12-15 after it was made to stream):

* simulation: about 0.3 kB per RK4 step of every flight the run keeps (states, outputs, the record);
* least squares (L2, the default): about 0.24 kB per node of the loop's sample grid (grid, reference trajectory,
  innovations), plus its whitened rows in float32 (2 signals x 4 bytes per unknown per node) up to
  :data:`ROWS_BUDGET_BYTES` (beyond it they are made again for the residuals
  instead of kept). The sample Jacobians, the program input and the QR work one chunk of nodes at a time; the
  stops-only fit (``slews: auto|reset``) has 3 (ideal) or 9 (finite) loop-state unknowns per stop. With the Huber
  loss every row is kept in float64 and copied by the conic solver: 2 x 8 bytes per unknown per node, three times;
* the interpreter, CasADi, cvxpy and the libraries: about 250 MB.

Measured: 1,000,000 rows of 10 Hz telemetry, four stops (17 unknowns in the stops-only fit): 538 MB.

A run whose estimate exceeds the limit (``--max-memory``, default 80 % of the memory available
now) is refused with the numbers before it starts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from calibopt.choices import Loss
from calibopt.errors import ResourceError
from calibopt.model.gyrocompass import Stabilisation

BASE_BYTES = 250e6
SIM_BYTES_PER_STEP = 300.0
LSQ_BYTES_PER_NODE = 240.0
#: The L2 fit keeps its whitened rows (float32) for the residuals up to this size; beyond it (long records with many
#: stops: the stops-only problem has 3 or 9 unknowns per stop) they are made again once for the final residuals,
#: so the memory of a fit does not grow with the number of stops (used by :mod:`calibopt.estimation.gauss_newton`).
ROWS_BUDGET_BYTES = 256e6
#: share of the memory available now that a run may plan to use by default
DEFAULT_SHARE = 0.8


@dataclass(frozen=True)
class Estimate:
    """Predicted peak memory [bytes] and what it is made of."""

    bytes: float
    sim_steps: int
    lsq_nodes: int
    lsq_unknowns: int

    def describe(self) -> str:
        parts = []
        if self.sim_steps:
            parts.append(f"{self.sim_steps:,} simulation steps")
        if self.lsq_nodes:
            parts.append(f"a least-squares fit over {self.lsq_nodes:,} loop samples with {self.lsq_unknowns} unknowns")
        return f"about {self.bytes / 1e9:.2f} GB ({', '.join(parts)})"


def lsq_bytes(n_nodes: int, n_stops: int, finite: bool, n_extra: int = 0, huber: bool = False
              ) -> tuple[float, int]:
    """Peak bytes of one least-squares fit and its number of unknowns (the stops-only problem, the larger)."""

    n_t0 = 9 if finite else 3
    unknowns = 5 + n_extra + n_t0 * max(1, n_stops)
    if huber:
        rows = 3 * 2 * 8 * unknowns * n_nodes
    else:
        rows = min(2 * 4 * unknowns * n_nodes, ROWS_BUDGET_BYTES)
    return n_nodes * LSQ_BYTES_PER_NODE + rows, unknowns


def available_bytes() -> float | None:
    """``MemAvailable`` of ``/proc/meminfo`` (None where there is none)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024
    except OSError:  # pragma: no cover - not Linux
        return None
    return None


def limit_bytes(max_memory_gb: float | None) -> float | None:
    """The limit: ``--max-memory`` [GB], else 80 % of the memory available now."""
    if max_memory_gb is not None:
        return max_memory_gb * 1e9
    avail = available_bytes()
    return None if avail is None else DEFAULT_SHARE * avail


def run_estimate(study) -> Estimate:
    """Peak memory of ``calibopt run`` on ``study`` (every pass's flight kept, one fit at a time)."""
    dt = study.simulation.dt_s
    man = study.maneuver
    slew = sum(abs(math.remainder(b - a, 2 * math.pi)) for a, b in zip(man.stops_rad, man.stops_rad[1:]))
    maneuver_s = sum(man.dwells_s) + slew / man.slew_rate_rad_s
    passes = study.calibration.passes
    steps = int((passes * maneuver_s + (passes + 1) * study.calibration.verify_s) / dt)
    ts = study.sample_grid.sample_period_s
    nodes = int(maneuver_s / (ts * study.simulation.telemetry_every))
    fit, unknowns = lsq_bytes(nodes, len(man.stops_rad), study.loop.stabilisation is Stabilisation.FINITE,
                              (3 if study.estimation.scale_factor_prior is not None else 0)
                              + (2 if study.estimation.fit_stabilisation else 0), study.estimation.loss is Loss.HUBER)
    return Estimate(BASE_BYTES + SIM_BYTES_PER_STEP * steps + fit, steps, nodes, unknowns)


def telemetry_estimate(tel, spec) -> Estimate:
    """Peak memory of ``calibopt estimate`` (lsq) on telemetry ``tel``."""
    ts = spec.noise.ehs_sample_period_s
    if ts is None:
        import numpy as np

        d = np.diff(tel.t_s)
        ts = float(np.median(d)) if d.size else 1.0
    nodes = int((tel.t_s[-1] - tel.t_s[0]) / ts) + 1 if tel.t_s.size else 0
    fit, unknowns = lsq_bytes(nodes, len(tel.stop_segments()), spec.loop.stabilisation is Stabilisation.FINITE,
                              (3 if spec.options.scale_factor_prior is not None else 0)
                              + (2 if spec.options.fit_stabilisation else 0), spec.options.loss is Loss.HUBER)
    return Estimate(BASE_BYTES + fit, 0, nodes, unknowns)


def check(estimate: Estimate, max_memory_gb: float | None, what: str, fix: str) -> None:
    """Refuse ``what`` when its estimate exceeds the limit (ResourceError naming both and the fix)."""
    limit = limit_bytes(max_memory_gb)
    if limit is not None and estimate.bytes > limit:
        source = f"--max-memory {max_memory_gb:g} GB" if max_memory_gb is not None else \
            f"{DEFAULT_SHARE:.0%} of the {available_bytes() / 1e9:.1f} GB available now; --max-memory sets it"
        raise ResourceError(f"{what} would need {estimate.describe()}, more than the limit of {limit / 1e9:.2f} GB "
                            f"({source}); {fix}")
