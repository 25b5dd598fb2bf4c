"""The report of a re-plan (``calibopt replan``): the flight so far and its fit, the noise check, the yaw program as
planned and as re-planned, and the comparison of the two (predicted post-calibration error of the whole flight and
the Monte Carlo of both). HTML and PDF from the same figure and rows; it reads the record, never re-plans."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from jinja2 import Environment, FileSystemLoader, select_autoescape  # noqa: E402
from matplotlib.backends.backend_pdf import PdfPages  # noqa: E402

from calibopt.model.names import AXES  # noqa: E402
from calibopt.report.study import _png, key_value_page, text_lines  # noqa: E402
from calibopt.units import ARCSEC  # noqa: E402


def _arcsec(x: float | None) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x / ARCSEC:.2f}"


def comparison_rows(r: dict[str, Any]) -> list[dict[str, str]]:
    """One row per plan: the predicted RMS excess error per axis [arcsec] and, with a Monte Carlo, its RMS with the
    95 % interval."""
    mc = (r.get("monte_carlo") or {}).get("arms", {})
    rows = []
    for key, label, arm in (("as_planned", "continue as planned", "as planned lsq"),
                            ("replanned", "re-plan", "re-planned lsq")):
        row = {"plan": label, "criterion": f"{r[key]['criterion']:.4g}"}
        for ax in AXES:
            row[f"predicted {ax} [\"]"] = _arcsec(r[key]["predicted_rms_rad"][ax])
            m = mc.get(arm)
            lo, hi = (None, None) if m is None else m["rms_ci95_rad"][ax]
            row[f"Monte Carlo {ax} [\"]"] = "-" if m is None else (
                f"{_arcsec(m['rms_rad'][ax])} ({_arcsec(lo)}-{_arcsec(hi)})")
        rows.append(row)
    return rows


def summary_rows(r: dict[str, Any]) -> list[tuple[str, str]]:
    p, n, f = r["prefix"], r["noise"], r["fit"]
    stops = ", ".join(f"{s['yaw_deg']:.1f} deg x {s['dwell_s']:.0f} s" for s in p["stops_flown"])
    rest = ", ".join(f"{s['yaw_deg']:.1f} deg x {s['dwell_s']:.0f} s" for s in r["remaining"]["stops"])
    out = [("re-planned from", f"{r['replanned_from']['file']} (sha256 {r['replanned_from']['sha256'][:16]})"),
           ("telemetry", f"{p['telemetry']['file']}: {p['n_samples']} samples to t = {p['t_data_end_s']:.1f} s"),
           ("flown so far", f"{stops} ({p['stops_complete']} stop(s) complete)"),
           ("re-plan starts", f"t = {p['t_replan_s']:.1f} s at yaw {p['yaw_at_replan_deg']:.2f} deg; "
                              f"{r['budget']['remaining_s']:.0f} s of the {r['budget']['t_max_s']:.0f} s budget left"),
           ("fit of the flight so far", f"{f['status']}" + (f", chi2 per sample {f['chi2_per_sample']:.3f}, slews "
                                                            f"{f['slews']}" if "chi2_per_sample" in f else "")),
           ("noise", (f"re-estimated: every sigma x {n['scale']:.3f} (the declared noise gave chi2 per sample "
                      f"{n['declared_chi2_per_sample']:.3f}, p = {n['p_value']:.2g})") if n.get("re_estimated") else
            n.get("note") or f"as declared (chi2 per sample {n.get('declared_chi2_per_sample', float('nan')):.3f}, "
                             f"p = {n.get('p_value', float('nan')):.2g})"),
           ("remaining stops", rest + (" (the plan kept: the re-plan was not better)" if r["kept_plan"] else "")),
           ("re-plan time", f"{r['replan_s']:.1f} s (fit {r['fit_s']:.1f} s)")]
    return out


def _program(stops_flown, remaining, t0: float, rate_deg_s: float):
    """Times [s] and yaws [deg] of a stops list flown from ``t0`` (slews at the rate limit, the short way)."""
    t, y = [t0], [stops_flown[0]["yaw_deg"]]
    for i, s in enumerate(remaining):
        if i or abs(s["yaw_deg"] - y[-1]) > 1e-9:
            d = (s["yaw_deg"] - y[-1] + 180.0) % 360.0 - 180.0
            t.append(t[-1] + abs(d) / rate_deg_s)
            y.append(y[-1] + d)
        t.append(t[-1] + s["dwell_s"])
        y.append(y[-1])
    return t, y


def figure_programs(r: dict[str, Any]):
    p = r["prefix"]
    rate = r["remaining"]["slew_rate_deg_s"]
    fig, ax = plt.subplots(figsize=(8.0, 3.4))
    flown = p["stops_flown"]
    tf, yf = _program(flown[:1], flown, 0.0, rate)
    ax.plot(tf, yf, color="black", lw=2, label="flown (telemetry)")
    t0 = p.get("current_stop_start_s", tf[-1])  # the rest's first stop is the current one, from its start
    planned = r.get("rest_as_planned")
    if planned is not None:
        tp, yp = _program([{"yaw_deg": yf[-1]}], planned["stops"], t0, rate)
        ax.plot(tp, yp, color="grey", lw=1.2, ls="--", label="rest as planned")
    tr, yr = _program([{"yaw_deg": yf[-1]}], r["remaining"]["stops"], t0, rate)
    ax.plot(tr, yr, color="#1f77b4", lw=1.5, label="re-planned rest")
    ax.axvline(p["t_replan_s"], color="grey", ls=":", lw=1)
    ax.set_xlabel("time from the first stop [s]")
    ax.set_ylabel("program yaw [deg]")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def write_replan_report(r: dict[str, Any], out: Path) -> None:
    """``report.html`` and ``report.pdf`` of a re-plan into ``out``."""
    title = "calibopt replan"
    rows, comp = summary_rows(r), comparison_rows(r)
    fig = figure_programs(r)
    env = Environment(loader=FileSystemLoader(Path(__file__).parent / "templates"),
                      autoescape=select_autoescape(["html"]))
    html = env.get_template("replan.html").render(title=title, rows=rows, comparison=comp,
                                                   columns=list(comp[0]), image=_png(fig),
                                                   draws=(r.get("monte_carlo") or {}).get("draws"))
    (out / "report.html").write_text(html, encoding="utf-8")
    with PdfPages(out / "report.pdf", metadata={"Title": title}) as pdf:
        page, ax, y = key_value_page(title, rows)
        y -= 0.02
        ax.text(0, y, "Predicted and Monte Carlo RMS post-calibration excess error [arcsec] (95 % interval)",
                fontsize=9, weight="bold", transform=ax.transAxes, va="top")
        y -= 0.025
        for row in comp:
            y = text_lines(ax, y, "; ".join(f"{k}: {v}" for k, v in row.items()), None, 8) - 0.006
        pdf.savefig(page)
        pdf.savefig(fig)
    plt.close("all")


def adaptive_rows(r: dict[str, Any]) -> list[dict[str, str]]:
    """Fixed and adaptive: the RMS excess error per axis [arcsec] with the 95 % interval, draws and failures."""
    rows = []
    for arm, label in (("fixed", "as planned (fixed)"), ("adaptive", "re-planned in flight (adaptive)")):
        a = r[arm]
        row = {"design": label, "draws": f"{a['n_draws']} ({a['n_failed']} failed)"}
        for ax in AXES:
            lo, hi = a["rms_ci95_rad"][ax]
            row[f"{ax} [\"]"] = f"{_arcsec(a['rms_rad'][ax])} ({_arcsec(lo)}-{_arcsec(hi)})"
        rows.append(row)
    rows.append({"design": "adaptive / fixed", "draws": "",
                 **{f"{ax} [\"]": f"{r['ratio_adaptive_to_fixed'][ax]:.3f}" for ax in AXES}})
    return rows


def write_adaptive_report(r: dict[str, Any], out: Path) -> None:
    """``report.html`` of ``calibopt run --replan-at``."""
    rows = adaptive_rows(r)
    t = r["truth"]
    facts = [("design", f"{r['design_file']['file']} (sha256 {r['design_file']['sha256'][:16]})"),
             ("re-planned at", ", ".join(f"{x:g} s" for x in r["replan_at_s"]) + " from the first stop's start"),
             ("truth", f"every noise sigma x {t['noise_scale']:g}"
                       + (f"; {t['loop_varied']} {t['loop_percent']:+g} %" if t["loop_varied"] else "")
                       + "".join(f"; the Earth sensor blind {a:g}-{b:g} s, unplanned" for a, b in
                                 t.get("unplanned_gaps_s", []))
                       + " (the estimator and the re-plans assume the declared model)"),
             ("draws", f"{r['draws']} (seed {r['seed']}); a re-plan took {r['replan_s_mean']:.1f} s on average")]
    env = Environment(loader=FileSystemLoader(Path(__file__).parent / "templates"),
                      autoescape=select_autoescape(["html"]))
    html = env.get_template("adaptive.html").render(title="calibopt run --replan-at", rows=facts, table=rows,
                                                     columns=list(rows[0]))
    (out / "report.html").write_text(html, encoding="utf-8")
