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

from calibopt.model.names import AXES  # noqa: E402
from calibopt.report import orbit_text  # noqa: E402
from calibopt.report.study import _png  # noqa: E402
from calibopt.units import ARCSEC  # noqa: E402


def _arms(v: dict[str, Any]) -> list[str]:
    """The compared designs of a variant, in the campaign's order."""
    return list(v["monte_carlo"])


def _program_curve(design: dict[str, Any]) -> tuple[list[float], list[float]]:
    t, y = [0.0], [design["stops"][0]["yaw_deg"]]
    rate = design["slew_rate_deg_s"]
    for i, s in enumerate(design["stops"]):
        if i:
            d = (s["yaw_deg"] - y[-1] + 180) % 360 - 180
            t.append(t[-1] + abs(d) / rate)
            y.append(y[-1] + d)
        t.append(t[-1] + s["dwell_s"])
        y.append(y[-1])
    return t, y


def figure_maneuver(results):
    fig, ax = plt.subplots(figsize=(10, 3.6))
    v = results["variants"]["realistic"]
    fp = next(s for s in v["sweep"] if s["label"] == "in sequence n=4")["design"]
    for d, lab, st in ((v["design"], "optimised design", "-"), (fp, "four-position (same time)", "--")):
        t, y = _program_curve(d)
        ax.plot(t, y, st, lw=1.5, label=lab)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("program yaw ψp [deg]")
    ax.set_title("Calibration maneuvers (stops joined by rate-limited slews), total time "
                 f"{v['design']['total_time_s']:.0f} s")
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
            mc = np.array([m["rms_rad"][a] / ARCSEC for a in AXES])
            ci = np.array([m["rms_ci95_rad"][a] for a in AXES]).T / ARCSEC
            off = (k - (len(arms) - 1) / 2) * w
            ax.bar(x + off, mc, w * 0.92, label=f"{arm} (Monte Carlo)", yerr=[mc - ci[0], ci[1] - mc], capsize=2,
                   error_kw={"lw": 0.8})
            if arm in v["predicted"]:
                pr = [np.nan if v["predicted"][arm][a] is None else v["predicted"][arm][a] / ARCSEC for a in AXES]
                ax.plot(x + off, pr, "k_", ms=12, mew=2)
        ax.set_xticks(x, AXES)
        ax.set_yscale("log")
        ax.set_ylabel("RMS excess error [arcsec]")
        ax.set_title(f"{name.replace('_', ' ')}: bars 95 % intervals, black marks = predicted", fontsize=9)
        ax.grid(alpha=0.3, axis="y")
    axs[0][0].legend(fontsize=7)
    fig.tight_layout()
    return fig


def figure_pareto(results):
    v = results["variants"]["realistic"]
    p = [q for q in (v.get("pareto") or []) if q["criterion"] is not None]
    expected = results["criterion_name"] == "expected_error"  # only then is sqrt(criterion) an angle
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
            rows.append({"variant": name, "design / estimator": arm, "window [s]": mc["window_s"] or "–",
                         "draws": str(mc["n_draws"]) + f" ({mc.get('n_failed_fits', 0)} failed)",
                         **{f"MC {a} [″] (95 %)": _with_interval(mc, a) for a in AXES},
                         **{f"pred. {a} [″]": (f"{pr[a] / ARCSEC:.2f}" if pr and pr[a] is not None else "–")
                            for a in AXES}})
    return rows


def _with_interval(mc: dict[str, Any], axis: str) -> str:
    lo, hi = (x / ARCSEC for x in mc["rms_ci95_rad"][axis])
    return f"{mc['rms_rad'][axis] / ARCSEC:.2f} ({lo:.2f}–{hi:.2f})"


def _stability_text(st: dict[str, Any]) -> str:
    zr, zp = st["damping_roll_yaw_pitch_yaw"]
    return (f"damping ratio {zr:.3f} (roll-yaw, yaw 0) and {zp:.3f} (pitch-yaw, yaw 90 deg); largest real part of the "
            f"closed-loop eigenvalues over all yaw angles {st['max_real_part_1_s']:.3g} 1/s; smallest damping "
            f"{st['min_damping']:.3f}")


def _wrapped(texts: list[str], width: int = 95) -> list[str]:
    """Lines of at most ``width`` characters for the PDF's text pages (continuations indented)."""
    import textwrap

    return [line for t in texts for line in textwrap.wrap(t, width, subsequent_indent="   ")]


def write_design_report(results: dict[str, Any], study_raw: dict[str, Any], out: Path) -> None:
    figs = [figure_maneuver(results), figure_rms(results), figure_pareto(results)]
    env = Environment(loader=FileSystemLoader(Path(__file__).parent / "templates"),
                      autoescape=select_autoescape(["html"]))
    html = env.get_template("design.html").render(
        r=results, v=results["variants"]["realistic"], rows=_rows(results), images=[_png(f) for f in figs],
        stability=_stability_text(results["variants"]["realistic"]["stability"]),
        inputs_yaml=yaml.safe_dump(study_raw, sort_keys=False), arcsec=ARCSEC, math=math, axes=AXES,
        orbit_model=orbit_text.orbit_model(results.get("orbit", {})),
        onboard=orbit_text.onboard(results.get("orbit", {}), results.get("orbit", {}).get("mean_motion_rad_s", 0.0)))
    (out / "report.html").write_text(html, encoding="utf-8")
    with PdfPages(out / "report.pdf", metadata={"Title": f"calibopt design: {results['study']}"}) as pdf:
        pdf.savefig(_summary_page(results))
        pdf.savefig(_table_page(results))
        for f in figs:
            pdf.savefig(f)
    plt.close("all")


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
        failed = {a: mc["n_failed_fits"] for a, mc in vv["monte_carlo"].items() if mc.get("n_failed_fits")}
        lines.append("   failed draws (every RMS is over the rest): "
                     + (", ".join(f"{a} {n}" for a, n in failed.items()) if failed else "none"))
        lines += [f"   FLAG: {f}" for f in vv.get("monte_carlo_flags", [])]
        bsv = vv["criterion"]["best_symmetric_value"]
        lines.append(f"   criterion {vv['criterion']['value']:.4g} rad^2; best symmetric "
                     + (f"{bsv:.4g} ({vv['criterion']['best_symmetric']})" if bsv is not None else "none fits"))
    ax.text(0, 1, "\n".join(lines), va="top", family="monospace", fontsize=7, transform=ax.transAxes)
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
