"""The report of one estimate from telemetry (``calibopt estimate --report DIR``): the corrections with their
uncertainty, the whitened residuals over time, their autocorrelation and histogram (a right model gives white,
unit-variance, Gaussian residuals), the estimates' correlation matrix and the slew test's outcome. HTML and PDF
from the same figures; it reads the result, never estimates."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from jinja2 import Environment, FileSystemLoader, select_autoescape  # noqa: E402
from matplotlib.backends.backend_pdf import PdfPages  # noqa: E402

from calibopt.choices import SlewHandling  # noqa: E402
from calibopt.report.study import _png, key_value_page, text_lines  # noqa: E402

#: Lags of the autocorrelation plot [samples].
MAX_LAG = 60


def _series(result: dict[str, Any]) -> dict[str, np.ndarray] | None:
    r = result.get("_residuals")
    return None if not r else {k: np.asarray(v, dtype=float) for k, v in r.items()}


def autocorrelation(x: np.ndarray, max_lag: int = MAX_LAG) -> np.ndarray:
    """Sample autocorrelation of ``x`` at lags 0..``max_lag`` (mean removed)."""
    x = np.asarray(x, dtype=float) - np.mean(x)
    d = float(x @ x)
    n = min(max_lag, x.size - 1)
    return np.array([1.0] + [float(x[k:] @ x[:-k]) / d if d > 0 else 0.0 for k in range(1, n + 1)])


def figure_residuals(res: dict[str, np.ndarray]):
    fig, axs = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
    for ax, s in zip(axs, ("eps", "mu")):
        ax.plot(res["t_s"], res[s], ".", ms=1.5, color="C0")
        for k in (-3, 3):
            ax.axhline(k, color="C3", ls="--", lw=0.8)
        ax.set_ylabel(f"{s} [sigma]")
        lim = max(4.0, float(np.max(np.abs(res[s]))) * 1.05)
        ax.set_ylim(-lim, lim)
        ax.grid(alpha=0.3)
    axs[0].set_title("whitened residuals (innovations / their predicted sigma); dashed: 3 sigma", fontsize=9)
    axs[-1].set_xlabel("t [s]")
    fig.tight_layout()
    return fig


def figure_autocorrelation_and_histogram(res: dict[str, np.ndarray]):
    fig, axs = plt.subplots(1, 2, figsize=(10, 3.6))
    n = res["eps"].size
    for s, c in (("eps", "C0"), ("mu", "C1")):
        ac = autocorrelation(res[s])
        axs[0].plot(np.arange(ac.size), ac, "o-", ms=2, lw=0.8, color=c, label=s)
    band = 2 / math.sqrt(max(n, 1))
    axs[0].axhspan(-band, band, color="0.85", zorder=0, label="white: 95 % band")
    axs[0].set_xlabel("lag [samples]")
    axs[0].set_ylabel("autocorrelation")
    axs[0].set_title("autocorrelation of the whitened residuals", fontsize=9)
    axs[0].legend(fontsize=7)
    axs[0].grid(alpha=0.3)
    both = np.concatenate([res["eps"], res["mu"]])
    lim = max(4.0, float(np.quantile(np.abs(both), 0.999)))
    bins = np.linspace(-lim, lim, 61)
    axs[1].hist(both, bins=bins, density=True, color="C0", alpha=0.6, label="eps and mu")
    x = np.linspace(-lim, lim, 300)
    axs[1].plot(x, np.exp(-0.5 * x * x) / math.sqrt(2 * math.pi), "k-", lw=1, label="N(0, 1)")
    axs[1].set_xlabel("whitened residual [sigma]")
    axs[1].set_title("histogram against the unit normal", fontsize=9)
    axs[1].legend(fontsize=7)
    fig.tight_layout()
    return fig


def figure_correlation(result: dict[str, Any]):
    cov = result.get("covariance")
    fig, ax = plt.subplots(figsize=(5.6, 4.6))
    if not cov:
        ax.axis("off")
        ax.text(0.5, 0.5, f"{result.get('method')} gives no covariance", ha="center", transform=ax.transAxes)
        return fig
    m = np.asarray(cov["matrix"], dtype=float)
    s = np.sqrt(np.diag(m))
    corr = m / np.outer(s, s)
    keys = [k.replace("_rad_s", "").replace("_rad", "") for k in cov["keys"]]
    im = ax.imshow(corr, vmin=-1, vmax=1, cmap="RdBu_r")
    ax.set_xticks(range(len(keys)), keys, rotation=35, ha="right", fontsize=7)
    ax.set_yticks(range(len(keys)), keys, fontsize=7)
    for i in range(len(keys)):
        for j in range(len(keys)):
            ax.text(j, i, f"{corr[i, j]:.2f}", ha="center", va="center", fontsize=6.5)
    fig.colorbar(im, ax=ax, shrink=0.8)
    ax.set_title("correlation of the estimates", fontsize=9)
    fig.tight_layout()
    return fig


def slew_text(result: dict[str, Any]) -> str:
    sl = result.get("slews")
    if not sl:
        return "the slews: not tested (this method uses the stops only)"
    t = sl.get("test")
    if not t:
        return f"the slews: {sl['used']} (estimation.slews: {sl.get('requested', sl['used'])}; no test asked)"
    return (f"the slew test (is the slew model consistent with the stops?): p = {t['p_value']:.3g} against alpha "
            f"{t['alpha']:g}; the fit used {sl['used']}"
            + (" (the telemetry rejected the slew model: the stops alone)"
               if sl["used"] == SlewHandling.RESET.value else ""))


def summary_rows(result: dict[str, Any], corrections: dict[str, Any]) -> list[tuple[str, str]]:
    rows = [("method", f"{result.get('method')} ({result.get('status')}: {result.get('message', '')})")]
    if result.get("telemetry_epoch_utc"):
        rows.append(("telemetry epoch", f"{result['telemetry_epoch_utc']} ({result.get('telemetry_time_scale')} "
                                        "time stamps)"))
    rows.append(("samples", f"{result.get('n_samples')} ({result.get('n_samples_used', result.get('n_samples'))} "
                            "used)"))
    r = result.get("residuals")
    if r:
        rows.append(("residuals", f"chi2 per sample {r['chi2_per_sample']:.3f}; lag-1 autocorrelation eps "
                                  f"{r['eps']['lag1_autocorrelation']:.3f}, mu {r['mu']['lag1_autocorrelation']:.3f}"))
    rows.append(("slews", slew_text(result)))
    for p in corrections["parameters"]:
        pm = "" if p["sigma"] is None else f" ± {p['sigma']:.4g} (3σ {p['three_sigma']:.4g})"
        rows.append((p["parameter"], f"{p['correction']:+.5g}{pm} {p['unit']}"))
    rows.append(("sign convention", corrections["sign_convention"]))
    return rows


def write_estimate_report(result: dict[str, Any], corrections: dict[str, Any], out: Path, title: str) -> None:
    """``report.html`` and ``report.pdf`` of an estimate into ``out``."""
    res = _series(result)
    figs = []
    if res is not None and res["eps"].size > 1:
        figs += [figure_residuals(res), figure_autocorrelation_and_histogram(res)]
    figs.append(figure_correlation(result))
    rows = summary_rows(result, corrections)
    warnings = list(result.get("warnings", []))
    env = Environment(loader=FileSystemLoader(Path(__file__).parent / "templates"),
                      autoescape=select_autoescape(["html"]))
    html = env.get_template("estimate.html").render(
        title=title, rows=rows, warnings=warnings, images=[_png(f) for f in figs],
        no_residuals=res is None, method=result.get("method"))
    (out / "report.html").write_text(html, encoding="utf-8")
    with PdfPages(out / "report.pdf", metadata={"Title": title}) as pdf:
        fig, ax, y = key_value_page(title, rows, warnings)
        if res is None:
            text_lines(ax, y - 0.01, f"{result.get('method')} gives no residual series (lsq does).", None, 8.5)
        pdf.savefig(fig)
        for f in figs:
            pdf.savefig(f)
    plt.close("all")
