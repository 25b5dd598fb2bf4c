"""HTML and PDF reports of a study run; they read saved results and never simulate."""

from __future__ import annotations

import base64
import io
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import yaml  # noqa: E402
from jinja2 import Environment, FileSystemLoader, select_autoescape  # noqa: E402
from matplotlib.backends.backend_pdf import PdfPages  # noqa: E402

from calibopt.choices import SlewHandling  # noqa: E402
from calibopt.errors import NEEDS_FOUR_POSITION, NEEDS_ONE_GAIN_SET, UNIDENTIFIABLE  # noqa: E402
from calibopt.model.names import AXES, COMBO_LABELS  # noqa: E402
from calibopt.report import orbit_text  # noqa: E402
from calibopt.units import ARCMIN, ARCSEC  # noqa: E402

_PHASE_COLOURS = {"verify": "#e8f4e8"}
_ANGLE_KEYS = ("ehs_roll_rad", "ehs_pitch_rad")
_LABELS = COMBO_LABELS


def _fmt(key: str, value: float | None) -> str:
    """A correction in the paper's units: arcmin for angles, arcsec/s for drifts."""
    if value is None:
        return "–"
    if key in _ANGLE_KEYS:
        return f"{value / ARCMIN:.4f}′"
    return f"{value / ARCSEC:.5f}″/s"


def corrections_table(results: dict[str, Any]) -> list[dict[str, str]]:
    """Rows: true, estimated after each pass and final error, in arcmin and arcsec/s."""
    rows = []
    truth = results.get("truth") or {}
    for key in _LABELS:
        row = {"quantity": _LABELS[key], "true": _fmt(key, truth.get(key))}
        for p in results["passes"]:
            row[f"pass {p['pass']}"] = _fmt(key, p["corrections"][key])
            row[f"error {p['pass']}"] = _fmt(key, p["correction_error"][key])
        rows.append(row)
    return rows


#: The estimators compared in the run report, lsq last.
METHODS_SHOWN = ("four-position", "stop-average", "lsq")


#: The run report's short "why not" of an estimator that gave nothing, by the error's ``reason``
#: (:attr:`calibopt.errors.CalibOptError.reason`, carried in the results beside the message).
WHY_NOT = {NEEDS_FOUR_POSITION: "needs 0/90/180/270°", NEEDS_ONE_GAIN_SET: "needs one set of gains",
           UNIDENTIFIABLE: "not identifiable"}


def _why_not(estimate: dict[str, Any]) -> str:
    """A short reason why an estimator gave nothing on a pass's telemetry."""
    if not estimate.get("error"):
        return "–"
    return WHY_NOT.get(estimate.get("reason"), "not computed")


def methods_table(results: dict[str, Any]) -> list[dict[str, str]]:
    """Rows: error of each estimator against the truth on the same telemetry, per pass (lsq with 1 sigma)."""
    rows = []
    for key in _LABELS:
        row = {"quantity": _LABELS[key]}
        for p in results["passes"]:
            for method in METHODS_SHOWN:
                e = p.get("estimates", {}).get(method, {})
                label = f"{method} error, pass {p['pass']}"
                if "error_vs_truth" not in e:
                    row[label] = _why_not(e)
                    continue
                text = _fmt(key, e["error_vs_truth"][key])
                if "sigma" in e:
                    text += f" ± {_fmt(key, e['sigma'][key])}"
                row[label] = text
        rows.append(row)
    row = {"quantity": "lsq: slews"}
    for p in results["passes"]:
        e = p.get("estimates", {}).get("lsq", {})
        for method in METHODS_SHOWN[:-1]:
            row[f"{method} error, pass {p['pass']}"] = ""
        sl = e.get("slews")
        text = "–"
        if sl:
            test = sl.get("test")
            text = sl["used"]
            if test:
                text += f" (test p = {test['p_value']:.2g}"
                if sl["used"] == SlewHandling.MODEL.value and test["p_value"] < test["alpha"]:
                    text += (f"; shift {test['max_shift_angle_equivalent_rad'] / ARCSEC:.2g}″ below "
                             f"{test['floor_angle_equivalent_rad'] / ARCSEC:.2g}″")
                text += ")"
        row[f"lsq error, pass {p['pass']}"] = text
    rows.append(row)
    return rows


def eq15_table(results: dict[str, Any]) -> list[dict[str, str]]:
    rows = []
    for ax in AXES:
        pred = results["eq15_prediction_rad"][ax]
        row = {"axis": ax, "eq. (15): −δ": f"{pred / ARCMIN:.4f}′",
               "uncalibrated": f"{results['uncalibrated_error_rad'][ax] / ARCMIN:.4f}′"}
        for p in results["passes"]:
            v = p["post_calibration_error_rad"][ax]
            dev = f" ({(v - pred) / pred * 100:+.2f} %)" if pred else ""
            row[f"after pass {p['pass']}"] = f"{v / ARCMIN:.4f}′{dev}"
        rows.append(row)
    return rows


def _shade(ax, ts: pd.DataFrame) -> None:
    """Shade alternate calibration passes and the verification flight."""
    for i, (phase, g) in enumerate(ts.groupby("phase", sort=False)):
        colour = _PHASE_COLOURS.get(phase, "#f2f2f8" if i % 2 == 0 else "#ffffff")
        ax.axvspan(g.t_s.iloc[0], g.t_s.iloc[-1], color=colour, zorder=0)


def figure_errors(ts: pd.DataFrame, results: dict[str, Any]):
    """Fig. 3 of the paper: attitude errors through the maneuver(s) and after calibration."""
    fig, axs = plt.subplots(4, 1, figsize=(10, 9), sharex=True)
    axs[0].plot(ts.t_s, unwrapped_deg(ts.psi_p_deg), color="k", lw=1)  # no vertical line where a slew crosses 360
    axs[0].set_ylabel("program yaw ψp [deg]")
    for ax_name, ax in zip(AXES, axs[1:]):
        _shade(ax, ts)
        ax.plot(ts.t_s, ts[f"{ax_name}_arcmin"], lw=1, label=f"{ax_name} error")
        ax.axhline(results["eq15_prediction_rad"][ax_name] / ARCMIN, color="C3", ls="--", lw=1,
                   label="eq. (15): −δ")
        ax.set_ylabel(f"{ax_name} [arcmin]")
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
    for phase, g in ts.groupby("phase", sort=False):
        axs[0].text(g.t_s.iloc[0], axs[0].get_ylim()[1], f" {phase}", va="top", fontsize=8)
    axs[-1].set_xlabel("time [s]")
    fig.suptitle(f"{results['study']}: attitude errors (body vs program frame), calibration passes and verification")
    fig.tight_layout()
    return fig


def unwrapped_deg(deg) -> np.ndarray:
    """A yaw record [deg] without its 360 deg jumps (a slew across 0 / 360 drawn as the turn it is)."""
    return np.rad2deg(np.unwrap(np.deg2rad(np.asarray(deg, dtype=float))))


def is_four_position(stops_deg) -> bool:
    """The paper's four positions (0/90/180/270 deg in that order, modulo a turn)."""
    return len(stops_deg) == 4 and all(abs(((a - 90 * i) + 180) % 360 - 180) < 1e-6 for i, a in enumerate(stops_deg))


def figure_post(ts: pd.DataFrame, results: dict[str, Any]):
    """The verification flight at yaw 0 after the last pass, zoomed on eq. (15)."""
    v = ts[ts.phase == "verify"]
    fig, axs = plt.subplots(1, 3, figsize=(10, 3.2))
    for ax_name, ax in zip(AXES, axs):
        pred = results["eq15_prediction_rad"][ax_name] / ARCMIN
        ax.plot(v.t_s - v.t_s.iloc[0], v[f"{ax_name}_arcmin"], lw=1)
        ax.axhline(pred, color="C3", ls="--", lw=1, label="−δ")
        # scale to the whole trace and -delta, with a margin: nothing clipped
        y = v[f"{ax_name}_arcmin"].to_numpy()
        lo, hi = min(pred, float(np.min(y))), max(pred, float(np.max(y)))
        pad = max(0.15 * (hi - lo), 0.05 * max(abs(lo), abs(hi)), 0.05)
        ax.set_ylim(lo - pad, hi + pad)
        ax.set_title(f"{ax_name}: {results['post_calibration_error_rad'][ax_name] / ARCMIN:.3f}′ (−δ = {pred:.3f}′)",
                     fontsize=9)
        ax.set_xlabel("time after calibration [s]")
        ax.grid(alpha=0.3)
    axs[0].set_ylabel("error [arcmin]")
    fig.tight_layout()
    return fig


def figure_signals(ts: pd.DataFrame, results: dict[str, Any]):
    """Correction signals during the passes, with the averaging windows."""
    cal = ts[ts.phase != "verify"]
    fig, axs = plt.subplots(3, 1, figsize=(10, 6.5), sharex=True)
    for s, ax in zip(("eps", "mu", "lam"), axs):
        _shade(ax, cal)
        ax.plot(cal.t_s, cal[f"{s}_arcsec"], lw=1)
        ax.set_ylabel(f"{s} [arcsec]")
        ax.grid(alpha=0.3)
        lim = max(1.0, float(cal[f"{s}_arcsec"].abs().quantile(0.98)))
        ax.set_ylim(-1.2 * lim, 1.2 * lim)
    for p in results["passes"]:  # the averages' windows are on the flight's clock already (as timeseries.csv)
        for stop in p["stop_averages"]:
            for ax, s in zip(axs, ("eps_rad", "mu_rad", "lam_rad")):
                ax.hlines(stop[s] / ARCSEC, stop["t_start_s"], stop["t_end_s"], color="C3", lw=2)
    axs[0].set_title("correction signals; red: recursive mean over each stop's averaging window", fontsize=9)
    axs[-1].set_xlabel("time [s]")
    fig.tight_layout()
    return fig


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    return base64.b64encode(buf.getvalue()).decode()


def _onboard(results: dict[str, Any]) -> str:
    return orbit_text.onboard(results.get("orbit", {}), results["w0_rad_s"])


def _summary(results: dict[str, Any]) -> list[tuple[str, str]]:
    m = results["maneuver"]
    g = results["gains_1_s"]
    return [
        ("study", results["study"]),
        ("calibopt version", results["calibopt_version"]),
        ("seed", str(results["seed"])),
        ("simulator backend", results["backend"]),
        ("orbit", results["orbit"]["description"] if "orbit" in results else f"w0 = {results['w0_rad_s']:.6e} rad/s"),
        ("orbit model", orbit_text.orbit_model(results.get("orbit", {}))),
        *([("the orbit's own attitude error at yaw 0", ", ".join(
            f"{k} {v / ARCMIN:+.3f}'" for k, v in results["orbit_attitude_error_rad"].items())
            + " (in the post-calibration error; no correction removes it)")]
          if max(map(abs, (results.get("orbit_attitude_error_rad") or {}).values()), default=0.0) > 1e-3 * ARCMIN
          else []),
        ("on-board orbital rate", _onboard(results)),
        ("gains k1, k2, k3", f"{g['k1']}, {g['k2']}, {g['k3']} 1/s"),
        *([("design file", f"{results['design_file']['file']} (sha256 {results['design_file']['sha256'][:16]}...): "
            "its maneuver is the one flown")] if results.get("design_file") else []),
        ("stops", ", ".join(f"{a % 360:.4g}°" for a in m["stops_deg"])),
        ("dwell per stop / averaging window", (f"{m['dwell_s']:g} s" if not isinstance(m["dwell_s"], list)
                                               else ", ".join(f"{d:g}" for d in m["dwell_s"]) + " s") + " / "
         + (f"{m['window_s']:g} s" if m["window_s"] else "second half of each stop")),
        ("slew rate, step", f"{m['slew_rate_deg_s']:g} °/s, dt = {m['dt_s']:g} s"),
        ("duration of one pass", f"{m['duration_per_pass_s']:g} s"),
        ("passes", str(len(results["passes"]))),
        ("corrections applied from", results.get("calibration_method", "four-position")),
        ("run time", f"{results['run_time_s']:.2f} s"),
    ]


def write_reports(results: dict[str, Any], ts: pd.DataFrame, study_raw: dict[str, Any], out: Path) -> None:
    """Write ``report.html`` (self-contained) and ``report.pdf`` into ``out``."""
    figs = [figure_errors(ts, results), figure_post(ts, results), figure_signals(ts, results)]
    raw = dict(study_raw)
    note = ""
    if results.get("design_file"):  # the maneuver flown is the design's: show it, not the YAML's stops
        m = results["maneuver"]
        dwells = m["dwell_s"] if isinstance(m["dwell_s"], list) else [m["dwell_s"]] * len(m["stops_deg"])
        raw["maneuver"] = {"stops": [{"yaw_deg": float(a), "dwell_s": float(d)}
                                     for a, d in zip(m["stops_deg"], dwells)],
                           "slew_rate_deg_s": m["slew_rate_deg_s"]}
        note = (f"# maneuver: from the design file {results['design_file']['file']} "
                f"(sha256 {results['design_file']['sha256']}), not this study's own stops\n")
    inputs_yaml = note + yaml.safe_dump(raw, sort_keys=False)
    stops = results["maneuver"]["stops_deg"]
    if results.get("design_file"):
        maneuver_label = f"designed maneuver ({results['design_file']['file']})"
    elif is_four_position(stops):
        maneuver_label = "four-position maneuver (paper, Fig. 3)"
    else:
        maneuver_label = f"maneuver ({len(stops)} stops)"
    ctab, etab, mtab = corrections_table(results), eq15_table(results), methods_table(results)
    env = Environment(loader=FileSystemLoader(Path(__file__).parent / "templates"),
                      autoescape=select_autoescape(["html"]))
    html = env.get_template("study.html").render(
        r=results, summary=_summary(results), ctab=ctab, etab=etab, mtab=mtab, images=[_png(f) for f in figs],
        inputs_yaml=inputs_yaml, maneuver_label=maneuver_label,
    )
    (out / "report.html").write_text(html, encoding="utf-8")
    with PdfPages(out / "report.pdf", metadata={"Title": f"calibopt: {results['study']}"}) as pdf:
        pdf.savefig(_text_page(results, ctab, etab))
        pdf.savefig(_methods_page(results, mtab))
        for f in figs:
            pdf.savefig(f)
        pdf.savefig(_inputs_page(inputs_yaml))
    plt.close("all")


def _table(ax, rows: list[dict[str, str]], y: float, title: str, height: float) -> None:
    ax.text(0.0, y, title, fontsize=11, weight="bold", transform=ax.transAxes)
    cols = list(rows[0])
    t = ax.table(cellText=[[r[c] for c in cols] for r in rows], colLabels=cols, loc="upper left",
                 bbox=[0.0, y - 0.02 - height, 1.0, height], cellLoc="center")
    t.auto_set_font_size(False)
    t.set_fontsize(7)


def key_value_page(title: str, rows, warnings=()):
    """An A4 page: ``title``, the ``warnings`` in red, then ``rows`` of ``(key, text)``; returns ``(figure, axes,
    y)`` with ``y`` the height [axes fraction] below the last row."""
    fig = plt.figure(figsize=(8.27, 11.69))
    ax = fig.add_axes([0.06, 0.04, 0.88, 0.92])
    ax.axis("off")
    ax.text(0, 1.0, title, fontsize=14, weight="bold", transform=ax.transAxes, va="top")
    y = 0.955
    for w in warnings:
        y = text_lines(ax, y, "Warning: " + w, None, 8, color="#b00000") - 0.004
    for k, v in rows:
        ax.text(0, y, k, fontsize=8.5, transform=ax.transAxes, va="top", weight="bold")
        y = text_lines(ax, y, v, None, 8.5, x=0.25) - 0.002
    return fig, ax, y


def text_lines(ax, y: float, text: str, width: int | None, fontsize: float, x: float = 0.0, **kw) -> float:
    """``text`` wrapped from ``(x, y)`` (axes fraction) down, at ``width`` characters or (None) at what fits between
    ``x`` and the axes' right edge in this font size; returns the next free ``y``, so blocks never overlap."""
    import textwrap

    fig = ax.figure
    box = ax.get_position()
    height_pt = box.height * fig.get_figheight() * 72
    step = fontsize * 1.4 / height_pt
    fits = int((1.0 - x) * box.width * fig.get_figwidth() * 72 / (0.68 * fontsize))  # DejaVu Sans, with room
    for line in textwrap.wrap(text, min(width or fits, fits)) or [""]:
        ax.text(x, y, line, fontsize=fontsize, transform=ax.transAxes, va="top", **kw)
        y -= step
    return y


def _text_page(results, ctab, etab):
    fig = plt.figure(figsize=(8.27, 11.69))
    ax = fig.add_axes([0.06, 0.04, 0.88, 0.92])
    ax.axis("off")
    ax.text(0, 1.0, f"calibopt report: {results['study']}", fontsize=15, weight="bold", transform=ax.transAxes)
    y = 0.96
    for w in results.get("warnings", []):
        y = text_lines(ax, y, "Warning: " + w, 110, 8, color="#b00000") - 0.004
    for k, v in _summary(results):
        ax.text(0, y, k, fontsize=9, transform=ax.transAxes, va="top")
        y = text_lines(ax, y, v, 62, 9, x=0.42)
    _table(ax, ctab, y - 0.03, "Corrections (eq. 14): true, estimated (cumulative) and error per pass", 0.2)
    _table(ax, etab, y - 0.3, "Eq. (15) check: steady errors at yaw 0 after calibration", 0.12)
    ax.text(0, y - 0.48, "Eq. (15): with exact corrections the errors settle at roll = −δx, yaw = −δy, "
            "pitch = −δz;\nthe limit is the gyro-axis misalignment. Deviations are given in per cent of −δ.",
            fontsize=8, transform=ax.transAxes)
    return fig


def _methods_page(results, mtab):
    fig = plt.figure(figsize=(11.69, 8.27))  # landscape: a column per estimator and pass
    ax = fig.add_axes([0.04, 0.04, 0.92, 0.92])
    ax.axis("off")
    _table(ax, mtab, 0.98, "Every estimator on the same telemetry: four-position (eq. 14), stop-average (eq. 14 at "
           "any stops), lsq", 0.35)
    ax.text(0, 0.58, f"Corrections applied after each pass: {results.get('calibration_method', 'four-position')}.\n"
            "Errors are against the combinations still in the instruments at the start of the pass; lsq uses every\n"
            "sample (transients and slews included; the stops only where 'lsq: slews' says reset) with the noise\n"
            "model as weights, 1 sigma from its covariance.",
            fontsize=8, transform=ax.transAxes, va="top")
    return fig


def _inputs_page(inputs_yaml: str):
    fig = plt.figure(figsize=(8.27, 11.69))
    fig.text(0.06, 0.96, "Study inputs (as given)", fontsize=13, weight="bold")
    lines = inputs_yaml.splitlines()[:90]
    fig.text(0.06, 0.93, "\n".join(lines), fontsize=7, family="monospace", va="top")
    return fig

