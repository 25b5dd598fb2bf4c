"""HTML and PDF report of a design study (``calibopt design``); reads saved results, never simulates."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import yaml  # noqa: E402
from jinja2 import Environment, FileSystemLoader, select_autoescape  # noqa: E402
from matplotlib.backends.backend_pdf import PdfPages  # noqa: E402

from calibopt.choices import Criterion  # noqa: E402
from calibopt.model.names import AXES  # noqa: E402
from calibopt.parallel import beside  # noqa: E402
from calibopt.report import orbit_text  # noqa: E402
from calibopt.report.review import review_data  # noqa: E402
from calibopt.report.study import _png, text_lines  # noqa: E402
from calibopt.results import ArmSummary, arm_summary  # noqa: E402
from calibopt.units import ARCSEC  # noqa: E402


def _arms(v: dict[str, Any]) -> list[str]:
    """The compared designs of a variant, in the campaign's order."""
    return list(v["monte_carlo"])


def _program_curve(design: dict[str, Any]) -> tuple[list[float], list[float]]:
    """Time [s] and unwrapped yaw [deg] of a design as flown: the entry slew from ``start_yaw_deg``, the stops
    and slews, the exit slew to ``end_yaw_deg`` (the whole window, t = 0 at the first command)."""
    rate = design["slew_rate_deg_s"]
    first = design["stops"][0]["yaw_deg"]
    t, y = [0.0], [first]
    if design.get("start_yaw_deg") is not None:
        d = (first - design["start_yaw_deg"] + 180) % 360 - 180
        t, y = [0.0, abs(d) / rate], [first - d, first]
    for i, s in enumerate(design["stops"]):
        if i:
            d = (s["yaw_deg"] - y[-1] + 180) % 360 - 180
            t.append(t[-1] + abs(d) / rate)
            y.append(y[-1] + d)
        t.append(t[-1] + s["dwell_s"])
        y.append(y[-1])
    if design.get("end_yaw_deg") is not None:
        d = (design["end_yaw_deg"] - y[-1] + 180) % 360 - 180
        t.append(t[-1] + abs(d) / rate)
        y.append(y[-1] + d)
    return t, y


def figure_maneuver(results):
    fig, ax = plt.subplots(figsize=(10, 3.6))
    v = results["variants"]["realistic"]
    fp = next(s for s in v["sweep"] if s["label"] == "in sequence n=4")["design"]
    for d, lab, st in ((v["design"], "optimised design", "-"), (fp, "four-position (same time)", "--")):
        t, y = _program_curve(d)
        ax.plot(t, y, st, lw=1.5, label=lab)
    for i, (a, b) in enumerate(results.get("data_gaps_s") or []):
        ax.axvspan(a, b, color="0.6", alpha=0.35, lw=0, label="data gap (Earth sensor blind)" if i == 0 else None)
    if results.get("keep_out_yaw_deg"):
        lo, hi = ax.get_ylim()
        first = True
        for a, b in results["keep_out_yaw_deg"]:
            for k in range(math.floor((lo - b) / 360), math.ceil((hi - a) / 360) + 1):
                ax.axhspan(a + 360 * k, b + 360 * k, color="tab:red", alpha=0.12, lw=0,
                           label="keep-out (no stop)" if first else None)
                first = False
        ax.set_ylim(lo, hi)
    ax.set_xlabel("time from the first command [s]")
    ax.set_ylabel("program yaw ψp [deg]")
    ax.set_title("Calibration maneuvers (stops joined by rate-limited slews; entry and exit slews from and to the "
                 f"operational yaw), window {v['design']['total_time_s']:.0f} s", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    return fig


def figure_rms(results):
    variants = list(results["variants"])
    fig, axs = plt.subplots(1, len(variants), figsize=(10, 3.8), squeeze=False)
    for ax, name in zip(axs[0], variants):
        v = results["variants"][name]
        x = np.arange(3)
        arms = _arms(v)
        w = 0.8 / len(arms)
        for k, arm in enumerate(arms):
            m = v["monte_carlo"][arm]
            mc = np.array([m.rms_rad[a] / ARCSEC for a in AXES])
            ci = np.array([m.rms_ci95_rad[a] for a in AXES]).T / ARCSEC
            off = (k - (len(arms) - 1) / 2) * w
            ax.bar(x + off, mc, w * 0.92, label=f"{arm} (Monte Carlo)", yerr=[mc - ci[0], ci[1] - mc], capsize=2,
                   error_kw={"lw": 0.8})
            if arm in v["predicted"]:
                pr = [np.nan if v["predicted"][arm][a] is None else v["predicted"][arm][a] / ARCSEC for a in AXES]
                ax.plot(x + off, pr, "k_", ms=12, mew=2)
        ax.set_xticks(x, AXES)
        ax.set_yscale("log")
        _plain_ticks(ax, "y")
        ax.set_ylabel("RMS excess error [arcsec]")
        ax.set_title(f"{name.replace('_', ' ')}: bars 95 % intervals, black marks = predicted", fontsize=9)
        ax.grid(alpha=0.3, axis="y")
    handles, labels = axs[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=7, frameon=False)  # below: hides no bar
    fig.tight_layout(rect=(0, 0.14, 1, 1))
    return fig


def _plain_ticks(ax, which: str = "both") -> None:
    """Tick labels of a log axis as plain numbers (20, 30, 2000), not 2x10^1."""
    from matplotlib.ticker import FuncFormatter

    def label(val, _):
        lead = f"{val:e}"[0]  # the first significant digit: 1, 2, 3 and 5 labelled, the rest left blank
        return f"{val:g}" if lead in "1235" else ""

    fmt = FuncFormatter(label)
    for a in ((ax.xaxis, ax.yaxis) if which == "both" else (ax.yaxis,) if which == "y" else (ax.xaxis,)):
        a.set_major_formatter(fmt)
        a.set_minor_formatter(fmt)


def figure_pareto(results):
    v = results["variants"]["realistic"]
    p = [q for q in (v.get("pareto") or []) if q["criterion"] is not None]
    expected = results["criterion_name"] == Criterion.EXPECTED_ERROR.value  # only then is sqrt(crit) an angle
    fig, ax = plt.subplots(figsize=(10, 4))

    def shown(c):
        return math.sqrt(c) / ARCSEC if expected else c

    if p:
        t = [q["t_max_s"] for q in p]
        plot = ax.loglog if expected else ax.semilogx
        plot(t, [shown(q["criterion"]) for q in p], "o-", label="optimised design (lsq)")
        fp4 = [(q["t_max_s"], q["criterion_four_position_lsq"]) for q in p if q["criterion_four_position_lsq"]]
        if fp4:
            plot([a for a, _ in fp4], [shown(c) for _, c in fp4], "s--", label="four-position, lsq")
        floor = [q.get("gauss_markov_floor", 0.0) for q in p]
        if expected and any(floor):
            tt = np.geomspace(min(t), max(t), 60)
            r = results["variants"]["realistic"]["criterion"]
            f_t = [math.sqrt(r["gauss_markov_floor"] * (1 + results["t_max_s"] / (2 * _tau(results)))
                             / (1 + x / (2 * _tau(results)))) / ARCSEC for x in tt]
            ax.loglog(tt, f_t, "k:", lw=1.2, label="Gauss-Markov floor: no design goes below (bound)")
    ax.axvline(results["t_max_s"], color="k", lw=0.8)
    _plain_ticks(ax, "both" if expected else "x")
    ax.set_xlabel("time budget T_max incl. slews [s]")
    ax.set_ylabel("sqrt(criterion) [arcsec]" if expected else f"criterion {results['criterion_name']}")
    ax.set_title("Trade of the criterion against time (Pareto sweep over T_max)")
    ax.grid(alpha=0.3, which="both")
    if p:
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, "no Pareto sweep (design.pareto_t_max_s not given)", ha="center", transform=ax.transAxes)
    fig.tight_layout()
    return fig


def _tau(results) -> float:
    return float(results.get("ehs_markov_time_s") or 300.0)


def _rows(results):
    rows = []
    for name, v in results["variants"].items():
        for arm in _arms(v):
            mc = v["monte_carlo"][arm]
            pr = v["predicted"].get(arm)
            rows.append({"variant": name, "design / estimator": arm, "window [s]": mc.window_s or "–",
                         "draws": f"{mc.n_draws} ({mc.n_failed_fits} failed)",
                         **{f"MC {a} [″] (95 %)": _with_interval(mc, a) for a in AXES},
                         **{f"pred. {a} [″]": (f"{pr[a] / ARCSEC:.2f}" if pr and pr[a] is not None else "–")
                            for a in AXES}})
    return rows


def _with_interval(mc: ArmSummary, axis: str) -> str:
    lo, hi = (x / ARCSEC for x in mc.rms_ci95_rad[axis])
    return f"{mc.rms_rad[axis] / ARCSEC:.2f} ({lo:.2f}–{hi:.2f})"


def _stability_text(st: dict[str, Any]) -> str:
    zr, zp = st["damping_roll_yaw_pitch_yaw"]
    return (f"damping ratio {zr:.3f} (roll-yaw, yaw 0) and {zp:.3f} (pitch-yaw, yaw 90 deg); largest real part of the "
            f"closed-loop eigenvalues over all yaw angles {st['max_real_part_1_s']:.3g} 1/s; smallest damping "
            f"{st['min_damping']:.3f}")


def _wrapped(texts: list[str], width: int = 95) -> list[str]:
    """Lines of at most ``width`` characters for the PDF's text pages (continuations indented)."""
    import textwrap

    return [line for t in texts for line in textwrap.wrap(t, width, subsequent_indent="   ")]


def write_design_report(results: dict[str, Any], study_raw: dict[str, Any], out: Path,
                        design_sha256: str | None = None) -> None:
    """``report.html`` and ``report.pdf`` of a design study: the review board's page first (:mod:`review`)."""
    figs = [figure_maneuver(results), figure_rms(results), figure_pareto(results)]
    rv = review_data(results, design_sha256)
    # the PDF is drawn by a forked copy of this process while this one draws the HTML's images (each is half of
    # the report's time); serially where there is no fork
    with beside(_write_pdf, results, rv, figs, out):
        _write_html(results, study_raw, rv, figs, out)
    plt.close("all")


def _write_html(results: dict[str, Any], study_raw: dict[str, Any], rv: dict[str, Any], figs: list, out: Path) -> None:
    env = Environment(loader=FileSystemLoader(Path(__file__).parent / "templates"),
                      autoescape=select_autoescape(["html"]))
    html = env.get_template("design.html").render(
        r=results, v=results["variants"]["realistic"], rows=_rows(results), images=[_png(f) for f in figs], rv=rv,
        robust_rows=robust_rows(results), prior_rows=prior_rows(results),
        stability=_stability_text(results["variants"]["realistic"]["stability"]),
        inputs_yaml=yaml.safe_dump(study_raw, sort_keys=False), arcsec=ARCSEC, math=math, axes=AXES,
        orbit_model=orbit_text.orbit_model(results.get("orbit", {})),
        onboard=orbit_text.onboard(results.get("orbit", {}), results.get("orbit", {}).get("mean_motion_rad_s", 0.0)))
    (out / "report.html").write_text(html, encoding="utf-8")


def _write_pdf(results: dict[str, Any], rv: dict[str, Any], figs: list, out: Path) -> None:
    with PdfPages(out / "report.pdf", metadata={"Title": f"calibopt design: {results['study']}"}) as pdf:
        pdf.savefig(_review_page(rv))
        pdf.savefig(_summary_page(results))
        pdf.savefig(_table_page(results))
        if robust_rows(results):
            pdf.savefig(_robust_page(results))
        for f in figs:
            pdf.savefig(f)


def robust_rows(results: dict[str, Any]) -> list[dict[str, str]]:
    """The robust design against the nominal optimum and the four-position maneuver (``variants.realistic.robust``):
    the exact criterion in the declared model, expected over the prior and in the worst case, and each against the
    four-position maneuver's; no rows without a robust design."""
    rb = results["variants"]["realistic"].get("robust")
    if not rb:
        return []
    fp = rb["designs"]["four-position"]
    rows = []
    for name, label in (("robust", f"robust ({rb['mode']}, chosen)"), ("optimised", "optimised (declared model)"),
                        ("four-position", "four-position")):
        d = rb["designs"][name]
        row = {"design": label, "stops [deg]": ", ".join(f"{s['yaw_deg']:.1f}" for s in d["design"]["stops"])}
        for k in ("nominal", "expected", "worst"):
            x, ref = d[k], fp[k]
            row[k] = "-" if x is None else (f"{x:.4g}" + (f" ({x / ref:.2f}x 4-pos)" if ref and name != "four-position"
                                                          else ""))
        rows.append(row)
    return rows


def prior_rows(results: dict[str, Any]) -> list[dict[str, str]]:
    """The Monte Carlo with each draw's truth from the prior (``robust.monte_carlo_prior``): per arm the RMS excess
    error with its 95 % interval and the prediction over the prior; no rows without it."""
    mp = (results["variants"]["realistic"].get("robust") or {}).get("monte_carlo_prior")
    if not mp:
        return []
    rows = []
    for arm, m in mp["monte_carlo"].items():
        m, pr = arm_summary(m), mp["predicted_rms_rad"].get(arm)
        rows.append({"design / estimator": arm, "draws": f"{m.n_draws} ({m.n_failed_fits} failed)",
                     **{f"MC {a} [″] (95 %)": _with_interval(m, a) for a in AXES},
                     **{f"pred. {a} [″]": f"{pr[a] / ARCSEC:.2f}" if pr else "–" for a in AXES}})
    return rows


def _robust_page(results):
    """The robust comparison and the models it planned over, on a page of its own."""
    rb = results["variants"]["realistic"]["robust"]
    fig = plt.figure(figsize=(8.27, 11.69))
    ax = fig.add_axes([0.06, 0.04, 0.88, 0.92])
    ax.axis("off")
    ax.text(0, 1.0, f"Robust design ({rb['mode']})", fontsize=14, weight="bold", transform=ax.transAxes, va="top")
    prior = ", ".join(f"{k} {x}" for k, x in rb["uncertain"].items())
    y = text_lines(ax, 0.965, f"Prior (design.uncertain): {prior}. The exact criterion [rad^2] of each design in the "
                   "declared model, expected over the prior, and in the worst model of the nominal one and the "
                   "prior's extremes.", 100, 8.5)
    y = _page_table(ax, robust_rows(results), y - 0.01, 7)
    ax.text(0, y, f"The {len(rb['models'])} models the design planned over", fontsize=9, transform=ax.transAxes,
            va="top")
    models = [{"weight": f"{m['weight']:.4f}", "noise x": f"{m['noise_scale']:.3f}",
               "scale factor [ppm]": f"{m['gyro_scale_factor_ppm']:.1f}",
               "loop wn x": f"{m['loop_natural_frequency_factor']:.3f}",
               "loop zeta x": f"{m['loop_damping_factor']:.3f}",
               **{n: ("-" if rb["designs"][n]["per_model"][i] is None else f"{rb['designs'][n]['per_model'][i]:.4g}")
                  for n in ("robust", "optimised", "four-position")}}
              for i, m in enumerate(rb["models"])]
    y = _page_table(ax, models, y - 0.022, 7)
    if prior_rows(results):
        ax.text(0, y, "Monte Carlo with each draw's truth from the prior (the estimator assumes the declared model); "
                "predicted: over the prior, each model known", fontsize=9, transform=ax.transAxes, va="top")
        _page_table(ax, prior_rows(results), y - 0.022, 6)
    return fig


def _page_table(ax, rows: list[dict[str, str]], y: float, fontsize: float = 7.5) -> float:
    """A table from ``y`` down (axes fraction), columns sized to their text; returns the next free ``y``."""
    import textwrap

    cols = list(rows[0])
    labels = ["\n".join(textwrap.wrap(c.strip(), 16)) for c in cols]
    n_head = max(lab.count("\n") + 1 for lab in labels)
    row_h = 0.024
    h = row_h * (len(rows) + n_head)
    t = ax.table(cellText=[[r[c] for c in cols] for r in rows], colLabels=labels, cellLoc="center",
                 bbox=[0.0, y - h, 1.0, h])
    t.auto_set_font_size(False)
    t.set_fontsize(fontsize)
    for (r, _), cell in t.get_celld().items():  # the header row as tall as its wrapped lines
        cell.set_height(row_h * n_head / h if r == 0 else row_h / h)
    return y - h - 0.02


def _review_page(rv: dict[str, Any]):
    """Page 1 for a review board: what was required, predicted and flown, the margin, the assumptions."""
    fig = plt.figure(figsize=(8.27, 11.69))
    ax = fig.add_axes([0.06, 0.04, 0.88, 0.92])
    ax.axis("off")
    ax.text(0, 1.0, "Review summary", fontsize=15, weight="bold", transform=ax.transAxes, va="top")
    y = 0.955
    for k, val in rv["header"]:
        ax.text(0, y, k, fontsize=8.5, transform=ax.transAxes, va="top", weight="bold")
        y = text_lines(ax, y, val, 85, 8.5, x=0.22)
    y -= 0.01
    colour = {True: "#006000", False: "#b00000", None: "#444444"}[rv["meets"]]
    y = text_lines(ax, y, rv["verdict"], 88, 9.5, color=colour, weight="bold") - 0.01
    ax.text(0, y, "RMS excess post-calibration error (beyond the misalignment floor), arcsec", fontsize=9,
            transform=ax.transAxes, va="top")
    y = _page_table(ax, rv["rows"], y - 0.022, 7)
    ax.text(0, y, "Robustness: the stops alone (the estimator's fallback when the telemetry rejects the slew model)",
            fontsize=9, transform=ax.transAxes, va="top")
    y = _page_table(ax, rv["robust"], y - 0.022, 7)
    ax.text(0, y, "Assumptions", fontsize=10, weight="bold", transform=ax.transAxes, va="top")
    y -= 0.022
    for a in rv["assumptions"]:
        y = text_lines(ax, y, "• " + a, 110, 8, color="#b00000" if a.startswith("FLAG") else "#222222") - 0.004
    return fig


def _summary_page(results):
    fig = plt.figure(figsize=(8.27, 11.69))
    ax = fig.add_axes([0.05, 0.03, 0.9, 0.94])
    ax.axis("off")
    v = results["variants"]["realistic"]
    lines = [f"calibopt design: {results['study']}", "",
             f"Monte Carlo: {results['n_draws']} draws flown per design (--draws overrides monte_carlo.draws)",
             f"criterion: {results['criterion_name']}; T_max = {results['t_max_s']:.0f} s including slews",
             *(_wrapped([f"orbit: {results['orbit']['description']}", orbit_text.orbit_model(results["orbit"]),
                         "on-board orbital rate: " + orbit_text.onboard(results["orbit"],
                                                                        results["orbit"]["mean_motion_rad_s"])])
               if "orbit" in results else []),
             "gains: " + ("optimised (telemetry decimated below the loop rate)" if results["gains_matter"] else
                          "not a design variable: every loop sample is recorded,"),
             "" if results["gains_matter"] else "       so the lsq information does not depend on them",
             *([("data gaps (Earth sensor blind; missing samples in the design model, the prediction and the "
                 "Monte Carlo): " + ", ".join(f"{a:g}-{b:g} s" for a, b in results["data_gaps_s"]))]
               if results.get("data_gaps_s") else []),
             *([("keep-out yaw (no stop; slews may pass): " + ", ".join(f"{a:g} to {b:g} deg"
                                                                         for a, b in results["keep_out_yaw_deg"])
                 + (" - the four-position maneuver has stops in them (the paper's reference, not flyable here)"
                    if results.get("four_position_in_keep_out_deg") else ""))]
               if results.get("keep_out_yaw_deg") else []),
             "", "chosen maneuver:"]
    for s in v["design"]["stops"]:
        lines.append(f"   yaw {s['yaw_deg']:8.2f} deg   dwell {s['dwell_s']:8.1f} s")
    lines += [f"   total {v['design']['total_time_s']:.1f} s incl. slews at {v['design']['slew_rate_deg_s']} deg/s", ""]
    for name, vv in results["variants"].items():
        r = vv["ratio_optimised_lsq_to_closed_form"]
        m = vv["ratio_monte_carlo_to_predicted"]["optimised lsq"]
        lines.append(f"{name}:")
        lines.append("   optimised lsq / four-position closed form (MC RMS): "
                     + ", ".join(f"{a} {r[a]:.3f}" for a in AXES))
        lines.append("   Monte Carlo / predicted (optimised lsq): " + ", ".join(f"{a} {m[a]:.2f}" for a in AXES))
        failed = {a: mc.n_failed_fits for a, mc in vv["monte_carlo"].items() if mc.n_failed_fits}
        lines.append("   failed draws (every RMS is over the rest): "
                     + (", ".join(f"{a} {n}" for a, n in failed.items()) if failed else "none"))
        lines += [f"   FLAG: {f}" for f in vv.get("monte_carlo_flags", [])]
        bsv = vv["criterion"]["best_symmetric_value"]
        lines.append(f"   criterion {vv['criterion']['value']:.4g} rad^2; best symmetric "
                     + (f"{bsv:.4g} ({vv['criterion']['best_symmetric']})" if bsv is not None else "none fits"))
    y = 1.0
    for line in lines:
        y = text_lines(ax, y, line.strip() if line.startswith("   ") else line, 110, 8,
                       x=0.03 if line.startswith("   ") else 0.0)
    return fig


def _table_page(results):
    """The comparison table on a landscape page of its own, columns sized to their text (nothing clipped)."""
    rows = _rows(results)
    cols = list(rows[0])
    fig = plt.figure(figsize=(11.69, 8.27))
    ax = fig.add_axes([0.03, 0.05, 0.94, 0.88])
    ax.axis("off")
    ax.set_title(f"RMS excess post-calibration error beyond the misalignment floor: Monte Carlo with 95 % interval "
                 f"({results['n_draws']} draws flown, the same for every design) and predicted", fontsize=9, loc="left")
    t = ax.table(cellText=[[r[c] for c in cols] for r in rows], colLabels=cols, loc="upper left", cellLoc="center")
    t.auto_set_font_size(False)
    t.set_fontsize(6.5)
    t.auto_set_column_width(list(range(len(cols))))
    t.scale(1.0, 1.4)
    return fig
