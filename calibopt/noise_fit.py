"""Noise terms from a static log: the Allan deviation (allantools) fitted with white, Gauss-Markov and
random-walk terms, written as a study's ``noise:`` section.

A gyro log has columns ``t_s`` and ``wx_<rate>``, ``wy_<rate>``, ``wz_<rate>`` (rates: rad_s, deg_s,
deg_h, arcsec_s); an Earth-sensor log ``t_s``, ``eps_<angle>``, ``mu_<angle>``. The sensor sits still,
so its output is a constant (the Earth rate and the bias, or the attitude) plus the noise; the Allan
variance removes the constant. Theoretical Allan variances (IEEE Std 952-1997 annex C; NIST SP 1065),
``tau = m T_s``:

* white rate noise (gyro angle random walk ``N`` [rad/sqrt(s)]): ``N^2 / tau``; EHS white noise
  ``sigma_w`` per sample of period ``T_s``: ``sigma_w^2 T_s / tau`` (the same law);
* first-order Gauss-Markov (``sigma``, correlation time ``T``):
  ``(2 sigma^2 T / tau) [1 - T / (2 tau) (3 - 4 exp(-tau/T) + exp(-2 tau/T))]``;
* rate random walk ``K`` [rad/s/sqrt(s)] (gyro only): ``K^2 tau / 3``.

The overlapping Allan variance of every axis is computed at about 4 averaging times per decade; the
axes are pooled (their mean Allan variance: the study's noise terms are one value for all axes) and
fitted by weighted least squares on ``log AVAR`` (weights from the equivalent degrees of freedom of
each point), for every subset of terms that contains the white noise; the subset with the smallest
Bayesian information criterion is kept. Each axis is also fitted alone and reported.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from calibopt.errors import TelemetryError
from calibopt.units import ANGLE_UNITS, ARW_UNITS, RATE_UNITS, RRW_UNITS

SENSORS = {"gyro": (("wx", "wy", "wz"), RATE_UNITS), "ehs": (("eps", "mu"), ANGLE_UNITS)}
#: Terms each sensor's fit may use; the white term is always in.
TERMS = {"gyro": ("white", "markov", "random_walk"), "ehs": ("white", "markov")}


@dataclass(frozen=True)
class Log:
    """A static log in SI units: samples ``(n, axes)`` [rad/s or rad], sample period [s]."""

    sensor: str
    axes: tuple[str, ...]
    data: np.ndarray
    sample_period_s: float
    path: str


@dataclass
class Fit:
    """Fitted terms (SI): ``white`` (N [rad/sqrt(s)] for the gyro, sigma per sample [rad] for the EHS),
    ``markov`` (sigma, T [s]), ``random_walk`` (K [rad/s/sqrt(s)]); the Allan deviation it was fitted to."""

    sensor: str
    sample_period_s: float
    terms: dict[str, Any]
    taus_s: np.ndarray
    adev: np.ndarray
    adev_model: np.ndarray
    bic: float
    per_axis: dict[str, dict[str, Any]] = field(default_factory=dict)
    #: axes whose noise disagrees with the others' beyond the statistical spread (one line each)
    warnings: list[str] = field(default_factory=list)
    #: the static log it was fitted to
    log: Log | None = None

    @property
    def noise_section(self) -> dict[str, float]:
        """The fitted terms as a study's ``noise:`` keys (:func:`noise_section`)."""
        return noise_section(self)


#: Sample-to-sample changes [SI: rad/s for a gyro, rad for the EHS] outside this range are not a sensor's noise in
#: the log's declared unit (a unit suffix wrong by many orders of magnitude, or values scaled to under/overflow).
NOISE_STEP_RANGE = (1e-15, 1e3)
#: An axis whose samples repeat the previous one more often than this holds no resolvable noise.
MAX_REPEATED_FRACTION = 0.5
#: Axes disagree when their Allan variance at the shortest averaging time differs by more than this many standard
#: deviations of its estimate (chi-square with the Allan variance's equivalent degrees of freedom).
AXIS_SPREAD_SIGMAS = 4.0


def check_axes(log: Log) -> None:
    """Refuse an axis with no noise (stuck, dead, or noise below the file's printed resolution) or with values no
    sensor's noise has in the declared unit: one error naming the axis."""
    for j, ax in enumerate(log.axes):
        col = log.data[:, j]
        d = np.diff(col)
        repeated = float(np.mean(d == 0.0))
        if repeated > MAX_REPEATED_FRACTION:
            what = "is constant" if repeated == 1.0 else (
                f"repeats its previous value in {100 * repeated:.0f} % of the samples (its noise is below the "
                "file's printed resolution)")
            raise TelemetryError(f"{log.path}: axis {ax} {what}: there is no noise to fit (a stuck or dead "
                                 "sensor, or too few printed digits); remove the axis or log more digits")
        big = float(np.max(np.abs(d)))
        step = big * float(np.std(d / big)) if 0 < big < math.inf else big  # scaled: no overflow at 1e300
        lo, hi = NOISE_STEP_RANGE
        if not (lo <= step <= hi):
            raise TelemetryError(f"{log.path}: axis {ax} changes by {step:.3g} (SI) from sample to sample: not a "
                                 f"sensor's noise in the declared unit (expected {lo:g} to {hi:g}); check the "
                                 "column's unit suffix")


def read_log(path: str | Path, sensor: str) -> Log:
    """Read a static log CSV (errors name the column or row and the fix)."""
    if sensor not in SENSORS:
        raise TelemetryError(f"--sensor must be gyro or ehs, got {sensor!r}")
    p = Path(path)
    if not p.is_file():
        raise TelemetryError(f"{p}: file not found (check the path)")
    try:
        df = pd.read_csv(p, skipinitialspace=True)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise TelemetryError(f"{p}: not a readable CSV ({str(exc).splitlines()[0]})") from None
    df.columns = [str(c).strip() for c in df.columns]
    bases, units = SENSORS[sensor]
    if "t_s" not in df.columns:
        raise TelemetryError(f"{p}: missing column t_s (time in seconds); columns found: {', '.join(df.columns)}")
    cols = []
    for b in bases:
        hits = [c for c in df.columns if c.startswith(b + "_") and c[len(b) + 1:] in units]
        if len(hits) != 1:
            what = "missing" if not hits else f"given in several units ({', '.join(hits)})"
            raise TelemetryError(f"{p}: column {b}_<unit> {what} (a {sensor} log has t_s, "
                                 f"{', '.join(x + '_<unit>' for x in bases)}; unit one of {', '.join(units)}); "
                                 f"columns found: {', '.join(df.columns)}")
        cols.append(hits[0])
    try:
        t = df["t_s"].to_numpy(dtype=float)
        data = np.column_stack([df[c].to_numpy(dtype=float) * units[c[len(b) + 1:]] for b, c in zip(bases, cols)])
    except ValueError:
        raise TelemetryError(f"{p}: a cell of t_s or {', '.join(cols)} is not a number") from None
    bad = np.flatnonzero(~np.isfinite(np.column_stack([t, data])).all(axis=1))
    if bad.size:
        raise TelemetryError(f"{p}: row {bad[0] + 2} has an empty or non-finite cell (a static log for the Allan "
                             "deviation must be complete; cut the record at the gap)")
    if t.size < 100:
        raise TelemetryError(f"{p}: {t.size} rows; an Allan-deviation fit needs a long static log (thousands of "
                             "samples, many times the longest correlation time)")
    dt = np.diff(t)
    ts = float(np.median(dt))
    if not ts > 0 or np.any(np.abs(dt - ts) > 0.01 * ts):
        i = int(np.argmax(np.abs(dt - ts))) + 1 if ts > 0 else 1
        raise TelemetryError(f"{p}: row {i + 2}: the log is not evenly sampled (step {dt[i - 1]:g} s against "
                             f"{ts:g} s); the Allan deviation needs a regular record without gaps")
    return Log(sensor, bases, data, ts, str(p))


def _avar_terms(taus: np.ndarray, ts: float, terms: dict[str, Any]) -> np.ndarray:
    """The model Allan variance at ``taus`` [s] (module docstring)."""
    out = np.zeros_like(taus)
    if "white" in terms:
        w = terms["white"]
        out += (w**2 * ts if terms.get("_per_sample") else w**2) / taus
    if "markov" in terms:
        s, T = terms["markov"]
        x = taus / T
        with np.errstate(over="ignore", invalid="ignore"):
            bracket = np.where(x < 1e-3, x**2 / 3 - x**3 / 4,
                               1 - (3 - 4 * np.exp(-x) + np.exp(-2 * x)) / (2 * x))
        out += 2 * s**2 * T / taus * bracket
    if "random_walk" in terms:
        out += terms["random_walk"] ** 2 * taus / 3
    return out


#: Averaging times per decade of the Allan deviation (about octaves: neighbouring points share less data).
PER_DECADE = 4


def allan(data: np.ndarray, ts: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Overlapping Allan variance of each column at ~PER_DECADE averaging times per decade:
    ``(taus, avar (k, axes), edf)``."""
    import allantools

    n = data.shape[0]
    m = np.unique(np.round(np.logspace(0, math.log10(max(2, n // 5)), PER_DECADE * max(1, int(math.log10(n)) + 1))))
    m = m[m <= n // 5].astype(int)
    avars = []
    for j in range(data.shape[1]):
        taus, ad, _, _ = allantools.oadev(data[:, j], rate=1.0 / ts, data_type="freq", taus=m * ts)
        avars.append(ad**2)
    taus = np.asarray(taus)
    mm = np.rint(taus / ts)
    edf = (3 * (n - 1) / (2 * mm) - 2 * (n - 2) / n) * 4 * mm**2 / (4 * mm**2 + 5)  # white FM, Howe et al. 1981
    return taus, np.column_stack(avars), np.maximum(edf, 1.0)


def _fit_subset(taus, avar, rel, ts, subset, per_sample):
    from scipy.optimize import least_squares

    k = len(taus)
    w0 = math.sqrt(avar[0] * taus[0] / (ts if per_sample else 1.0))

    def unpack(x):
        terms: dict[str, Any] = {"white": math.exp(x[0]), "_per_sample": per_sample}
        i = 1
        if "markov" in subset:
            terms["markov"] = (math.exp(x[i]), math.exp(x[i + 1]))
            i += 2
        if "random_walk" in subset:
            terms["random_walk"] = math.exp(x[i])
        return terms

    def resid(x):
        return (np.log(_avar_terms(taus, ts, unpack(x))) - np.log(avar)) / rel

    starts = []
    T_grid = np.logspace(math.log10(max(taus[0], 2 * ts)), math.log10(taus[-1]), 7) if "markov" in subset else [None]
    for T in T_grid:
        x = [math.log(w0)]
        if "markov" in subset:
            j = int(np.argmin(np.abs(taus - 1.89 * T)))
            excess = max(avar[j] - w0**2 * (ts if per_sample else 1.0) / taus[j], 0.05 * avar[j])
            x += [math.log(math.sqrt(excess) / 0.617), math.log(T)]
        if "random_walk" in subset:
            x.append(math.log(math.sqrt(max(3 * avar[-1] / taus[-1], 1e-300))))
        starts.append(np.array(x))
    lo = np.full(len(starts[0]), -200.0)
    hi = np.full(len(starts[0]), 50.0)
    if "markov" in subset:  # the correlation time stays within the averaging times the log can see
        lo[2], hi[2] = math.log(ts / 10), math.log(10 * taus[-1])
    best = None
    for x0 in starts:
        r = least_squares(resid, np.clip(x0, lo + 1e-9, hi - 1e-9), bounds=(lo, hi), method="trf")
        if best is None or r.cost < best.cost:
            best = r
    chi2 = 2 * best.cost
    bic = chi2 + len(best.x) * math.log(k)
    return unpack(best.x), bic


def fit_avar(taus: np.ndarray, avar: np.ndarray, edf: np.ndarray, ts: float, sensor: str) -> tuple[dict, float]:
    """The chosen subset of terms and its BIC: the fewest parameters among the visible fits within BIC_MARGIN
    of the lowest BIC."""
    rel = np.sqrt(2.0 / edf)
    per_sample = sensor == "ehs"
    extra = TERMS[sensor][1:]
    fits = []
    for r in range(len(extra) + 1):
        for subset in itertools.combinations(extra, r):
            terms, bic = _fit_subset(taus, avar, rel, ts, set(subset), per_sample)
            if _visible(terms, taus, ts):
                fits.append((_n_params(terms), bic, terms))
    lowest = min(b for _, b, _ in fits)
    # the fewest parameters among the models the data do not reject against the best (BIC within 10,
    # "very strong" evidence in Kass & Raftery 1995): a long Gauss-Markov is not preferred to a random walk
    n, bic, terms = min((f for f in fits if f[1] <= lowest + BIC_MARGIN), key=lambda f: (f[0], f[1]))
    return terms, bic


#: A model with more terms must beat the simpler one's Bayesian information criterion by this much.
BIC_MARGIN = 10.0


def _n_params(terms: dict) -> int:
    return 1 + 2 * ("markov" in terms) + ("random_walk" in terms)


#: A term is kept only where it makes at least this share of the model's Allan variance at some averaging time.
MIN_SHARE = 0.1


def _visible(terms: dict, taus: np.ndarray, ts: float) -> bool:
    """Every term beside the white noise shows in the log: a share of at least MIN_SHARE somewhere, and a
    Gauss-Markov term peaks (at 1.89 T) inside the averaging times (else it is a random walk or white noise)."""
    total = _avar_terms(taus, ts, terms)
    for k in ("markov", "random_walk"):
        if k in terms:
            one = _avar_terms(taus, ts, {k: terms[k]})
            if np.max(one / total) < MIN_SHARE:
                return False
    if "markov" in terms and not taus[0] <= 1.8926 * terms["markov"][1] <= taus[-1]:
        return False
    return True


def fit_log(log: Log) -> Fit:
    """Fit the pooled Allan variance of the log's axes (and each axis alone, for the record); axes without noise
    are refused (:func:`check_axes`), axes that disagree are said."""
    check_axes(log)
    taus, avar, edf = allan(log.data, log.sample_period_s)
    if taus.size < 6:
        raise TelemetryError(f"{log.path}: too short for an Allan-deviation fit ({taus.size} averaging times)")
    pooled = avar.mean(axis=1)
    terms, bic = fit_avar(taus, pooled, edf * avar.shape[1], log.sample_period_s, log.sensor)
    per_axis = {}
    for j, ax in enumerate(log.axes):
        t_ax, _ = fit_avar(taus, avar[:, j], edf, log.sample_period_s, log.sensor)
        per_axis[ax] = t_ax
    model = _avar_terms(taus, log.sample_period_s, terms)
    return Fit(log.sensor, log.sample_period_s, terms, taus, np.sqrt(pooled), np.sqrt(model), bic, per_axis,
               _disagreeing_axes(log, avar, edf, per_axis), log)


def _disagreeing_axes(log: Log, avar: np.ndarray, edf: np.ndarray, per_axis: dict) -> list[str]:
    """One line per axis whose Allan variance at the shortest averaging time is off the axes' median by more than
    :data:`AXIS_SPREAD_SIGMAS` standard deviations of the estimate (``sqrt(2 / edf)`` relative)."""
    if avar.shape[1] < 2:
        return []
    out = []
    a0, rel = avar[0], math.sqrt(2.0 / float(edf[0]))
    for j, ax in enumerate(log.axes):
        others = float(np.median(a0))
        z = (a0[j] / others - 1.0) / (rel * math.sqrt(2.0))
        if abs(z) > AXIS_SPREAD_SIGMAS:
            out.append(f"axis {ax}'s noise at {np.sqrt(a0[j] / others):.3g}x the axes' median (Allan deviation at "
                       f"the shortest averaging time; {abs(z):.0f} standard deviations of the estimate): the pooled "
                       f"value describes none of them well; its own fit: {_describe(per_axis[ax], log.sensor)}")
    return out


def noise_section(fit: Fit) -> dict[str, float]:
    """The fitted terms as a study's ``noise:`` keys (the units engineers read)."""
    t = fit.terms
    deg, deg_h = ANGLE_UNITS["deg"], RATE_UNITS["deg_h"]
    if fit.sensor == "gyro":
        out = {"gyro_arw_deg_sqrt_h": t["white"] / ARW_UNITS["deg_sqrt_h"]}
        if "markov" in t:
            out["gyro_bias_markov_deg_h"] = t["markov"][0] / deg_h
            out["gyro_bias_markov_time_s"] = t["markov"][1]
        if "random_walk" in t:
            out["gyro_bias_random_walk_deg_h_sqrt_h"] = t["random_walk"] / RRW_UNITS["deg_h_sqrt_h"]
        return {k: float(f"{v:.4g}") for k, v in out.items()}
    out = {"ehs_sample_period_s": fit.sample_period_s, "ehs_white_deg": t["white"] / deg}
    if "markov" in t:
        out["ehs_markov_deg"] = t["markov"][0] / deg
        out["ehs_markov_time_s"] = t["markov"][1]
    return {k: float(f"{v:.4g}") for k, v in out.items()}


def _describe(terms: dict, sensor: str) -> str:
    sec = noise_section(Fit(sensor, 1.0, terms, np.zeros(0), np.zeros(0), np.zeros(0), 0.0))
    return ", ".join(f"{k} {v:.4g}" for k, v in sec.items() if k != "ehs_sample_period_s")


HEADER = "# noise: fitted by calibopt noise-fit"


def yaml_text(fit: Fit, log: Log) -> str:
    """The ``noise:`` section with comments stating the log, the fit and each axis alone."""
    import yaml

    lines = [f"{HEADER} from {log.path} ({log.data.shape[0]} samples every {log.sample_period_s:g} s, "
             f"{log.data.shape[0] * log.sample_period_s / 3600:.3g} h)",
             "# to the overlapping Allan deviation of the axes pooled; terms kept by the Bayesian information "
             "criterion.",
             "# each axis alone: " + "; ".join(f"{ax}: {_describe(t, fit.sensor)}" for ax, t in fit.per_axis.items()),
             "# copy the section into the study (keys as docs/study-format.md gives them)"]
    return "\n".join(lines) + "\n" + yaml.safe_dump({"noise": noise_section(fit)}, sort_keys=False)


def plot(fit: Fit, path: Path) -> None:
    """The Allan deviation of the log, the fitted model and its terms."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    gyro = fit.sensor == "gyro"
    scale = 1 / RATE_UNITS["deg_h"] if gyro else 1 / ANGLE_UNITS["arcsec"]
    unit = "deg/h" if gyro else "arcsec"
    fig, ax = plt.subplots(figsize=(7, 4.5))
    ax.loglog(fit.taus_s, fit.adev * scale, "o", ms=4, color="k", label="log (axes pooled)")
    tt = np.logspace(math.log10(fit.taus_s[0]), math.log10(fit.taus_s[-1]), 200)
    ax.loglog(tt, np.sqrt(_avar_terms(tt, fit.sample_period_s, fit.terms)) * scale, "-", color="C3", lw=2,
              label="fit")
    names = {"white": "angle random walk" if gyro else "white noise", "markov": "Gauss-Markov",
             "random_walk": "rate random walk"}
    for k in ("white", "markov", "random_walk"):
        if k in fit.terms:
            one = {k: fit.terms[k], "_per_sample": fit.terms.get("_per_sample")}
            ax.loglog(tt, np.sqrt(_avar_terms(tt, fit.sample_period_s, one)) * scale, "--", lw=1, label=names[k])
    ax.set_xlabel("averaging time tau [s]")
    ax.set_ylabel(f"Allan deviation [{unit}]")
    ax.set_title(f"{fit.sensor} noise fit: " + _describe(fit.terms, fit.sensor), fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
