"""Every closed set of choices in calibopt, as an Enum (the YAML and CLI spell the values)."""

from __future__ import annotations

from enum import Enum


class Method(str, Enum):
    """Estimators of the five combinations (``calibopt estimate --method``, ``calibration.method``)."""

    LSQ = "lsq"  #: least squares on every telemetry sample (calibopt.estimation.lsq)
    FOUR_POSITION = "four-position"  #: the paper's closed form, eq. (14), on stop averages
    STOP_AVERAGE = "stop-average"  #: eq. (14) generalised: least squares of the stop averages at any stops


class SlewHandling(str, Enum):
    """How the least-squares fit uses the slews (``estimation.slews``)."""

    AUTO = "auto"  #: model the slews unless the telemetry contradicts the model (three tests)
    MODEL = "model"  #: the loop is modelled through the slews
    RESET = "reset"  #: stops only, the loop state free at the start of every stop


class Loss(str, Enum):
    """Loss on the whitened innovations (``estimation.loss``)."""

    L2 = "l2"  #: Gaussian likelihood
    HUBER = "huber"  #: robust; samples beyond two thresholds are treated as not recorded


class RobustMode(str, Enum):
    """How a robust design combines the criterion over its models (``design.robust`` over ``design.uncertain``, or
    ``design.robust_mode`` over the noise multipliers ``design.robust_noise_scales``)."""

    AVERAGE = "average"  #: mean over the listed noise multipliers (``robust_mode``)
    EXPECTED = "expected"  #: the expectation over the prior (``robust``: a quadrature or sampled set of models)
    WORST = "worst"  #: maximum over the models (epigraph form)


class OptimiseGains(str, Enum):
    """Whether the design optimises the calibration gains (``design.optimise_gains``)."""

    AUTO = "auto"  #: only where they matter (telemetry decimated below the loop rate)
    YES = "yes"
    NO = "no"


class Backend(str, Enum):
    """Simulator backend (``simulation.backend``)."""

    AUTO = "auto"  #: compiled C, or the CasADi VM with a warning when no compiler works
    COMPILED = "compiled"  #: CasADi-generated C compiled by gcc (cached)
    VM = "vm"  #: the CasADi virtual machine


class Executor(str, Enum):
    """Where Monte Carlo chunks run (``calibopt design --executor``)."""

    LOCAL = "local"  #: a local process pool
    DASK = "dask"  #: Dask distributed


class Criterion(str, Enum):
    """Design criteria on the five combinations' information ``F`` (initial state marginalised).

    * ``expected_error``: ``trace(W S F^-1 S^T)`` [rad^2], the expected squared post-calibration
      attitude error beyond the misalignment floor (``S``: steady error map at the operational
      gains, :func:`calibopt.design.information.steady_error_map`; ``W``: axis weights);
    * ``A``: ``trace(Fn^-1)``; ``D``: ``-log det Fn``; ``E``: ``-lambda_min(Fn)``;
      ``modified_E``: ``lambda_max(Fn) / lambda_min(Fn)`` - with ``Fn`` the information in
      angle-equivalent units (rates divided by ``w0``). All are minimised.
    """

    EXPECTED_ERROR = "expected_error"
    A = "A"
    D = "D"
    E = "E"
    MODIFIED_E = "modified_E"


class SlewDirection(str, Enum):
    """Which way a slew turns (a stop record's ``direction``: the slew into that stop; ``maneuver.exit_direction``
    the slew after the last stop)."""

    SHORTEST = "shortest"  #: the short way round (+180 deg at exactly 180 deg)
    POSITIVE = "positive"  #: increasing yaw, however far (e.g. round a keep-out range)
    NEGATIVE = "negative"  #: decreasing yaw


def values(enum: type[Enum]) -> tuple[str, ...]:
    """The spelled values of an Enum, in declaration order."""
    return tuple(m.value for m in enum)
