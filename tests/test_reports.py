"""The reports as a review board reads them: in a real headless browser (every image loads, no console error,
nothing overflows its box at 1280 px) and as PDF pages (nothing clipped, no text on text); the plot defects that were
found (the pass-2 stop averages drawn after the data, a yaw record's 360 deg jumps)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from report_checks import CHROMIUM, POPPLER, browser_check, pdf_problems

from calibopt.cli import main

REPO = Path(__file__).resolve().parents[1]


def _need(tool, name):
    if not tool:
        if os.environ.get("CALIBOPT_REQUIRE_REPORT_TOOLS"):
            pytest.fail(f"{name} is required here (CALIBOPT_REQUIRE_REPORT_TOOLS) and not installed")
        pytest.skip(f"{name} not installed (apt-get install chromium poppler-utils)")


def test_the_checkers_find_what_they_look_for(tmp_path):
    """A broken image, a box wider than the page, text on text and text off the page are found."""
    _need(CHROMIUM, "chromium")
    _need(POPPLER, "poppler-utils")
    bad = tmp_path / "bad.html"
    bad.write_text('<html><head></head><body><img src="missing.png"><div style="width:3000px">wide</div>'
                   "<script>console.error('boom')</script></body></html>")
    r = browser_check(bad)
    assert r["images"] == 1 and r["loaded"] == 0 and r["overflow"] and any("boom" in e for e in r["errors"])
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(8.27, 11.69))
    fig.text(0.1, 0.5, "overlapping words here", fontsize=10)
    fig.text(0.1, 0.502, "another sentence drawn on top", fontsize=10)
    fig.text(0.8, 0.2, "this line runs off the right edge of the page", fontsize=12)
    pdf = tmp_path / "bad.pdf"
    fig.savefig(pdf)
    found = pdf_problems(pdf)
    assert any("overlap" in p for p in found) and any("edge" in p or "outside" in p for p in found), found


def test_run_report_reads_right(paper_out):
    _need(CHROMIUM, "chromium")
    _need(POPPLER, "poppler-utils")
    r = browser_check(paper_out / "report.html")
    assert r["images"] == r["loaded"] >= 3 and not r["errors"] and not r["overflow"], r
    assert pdf_problems(paper_out / "report.pdf") == []
    html = (paper_out / "report.html").read_text()
    assert "four-position maneuver (paper, Fig. 3)" in html


def test_the_stop_averages_are_drawn_on_their_pass(paper_out):
    """Pass 2's averaging windows lie inside pass 2 (the pass offset was added twice: 16-22.5 ks after 15 ks)."""
    from calibopt.report.study import figure_signals, unwrapped_deg

    results = json.loads((paper_out / "results.json").read_text())
    ts = pd.read_csv(paper_out / "timeseries.csv")
    fig = figure_signals(ts, results)
    spans = ts.groupby("phase", sort=False).t_s.agg(["min", "max"])
    segs = np.concatenate([c.get_segments() for c in fig.axes[0].collections if hasattr(c, "get_segments")])
    assert len(segs) == sum(len(p["stop_averages"]) for p in results["passes"])
    step = float(np.median(np.diff(ts.t_s)))  # timeseries.csv is decimated
    for p in results["passes"]:
        lo, hi = spans.loc[f"pass{p['pass']}"]
        for s in p["stop_averages"]:
            assert lo <= s["t_start_s"] < s["t_end_s"] <= hi + step
    assert segs[:, :, 0].max() <= ts.t_s.max()
    # a yaw record crossing 360 deg is drawn as the turn it is
    assert np.allclose(unwrapped_deg([350.0, 359.0, 1.0, 10.0]), [350, 359, 361, 370])


def test_estimate_report(paper_out, tmp_path):
    _need(CHROMIUM, "chromium")
    _need(POPPLER, "poppler-utils")
    out = tmp_path / "est"
    assert main(["estimate", str(paper_out / "telemetry_pass1.csv"), "--config",
                 str(REPO / "studies" / "paper_fig3.yaml"), "--report", str(out)]) == 0
    for name in ("report.html", "report.pdf", "estimate.json", "corrections.json", "corrections.csv"):
        assert (out / name).is_file(), name
    r = browser_check(out / "report.html")
    assert r["images"] == r["loaded"] == 3 and not r["errors"] and not r["overflow"], r
    assert pdf_problems(out / "report.pdf") == []
    html = (out / "report.html").read_text()
    for needle in ("Whitened innovations", "autocorrelation", "Correlation of the estimates", "slew"):
        assert needle in html, needle
    assert "_residuals" not in (out / "estimate.json").read_text()  # the series is the report's, not the JSON's


def test_the_why_not_column_reads_the_errors_reason_not_its_message():
    """An estimator that gave nothing on a pass is explained by the error's ``reason`` (carried in the results
    beside the message): the message can be reworded without the report noticing."""
    import pickle

    from calibopt.errors import NEEDS_FOUR_POSITION, TelemetryError
    from calibopt.estimation.four_position import corrections
    from calibopt.report.study import methods_table

    with pytest.raises(TelemetryError) as exc:
        corrections({}, 0.03, 0.2, 0.03, 1e-3)
    assert exc.value.reason == NEEDS_FOUR_POSITION
    assert pickle.loads(pickle.dumps(exc.value)).reason == NEEDS_FOUR_POSITION  # from a pool worker as itself
    est = {"four-position": {"error": "reworded", "reason": NEEDS_FOUR_POSITION},
           "stop-average": {"error": "some other failure", "reason": None},
           "lsq": {"error": "cannot estimate (old words)", "reason": "unidentifiable"}}
    row = methods_table({"passes": [{"pass": 1, "estimates": est}]})[0]
    assert row["four-position error, pass 1"] == "needs 0/90/180/270°"
    assert row["stop-average error, pass 1"] == "not computed"
    assert row["lsq error, pass 1"] == "not identifiable"


def _fail_writing(path):
    path.write_text("half")
    raise ValueError("the disk is full")


def test_a_report_half_drawn_in_a_forked_child_that_fails_is_an_error_here(tmp_path):
    """calibopt.parallel.beside (the design report's PDF drawn beside its HTML): the child's failure reaches the
    parent as a CalibOptError naming it, after the parent's own part ran; a child that succeeds wrote its file."""
    from calibopt.errors import CalibOptError
    from calibopt.parallel import beside

    ran = []
    with pytest.raises(CalibOptError, match="_fail_writing .*ValueError: the disk is full"):
        with beside(_fail_writing, tmp_path / "a.txt"):
            ran.append(True)
    assert ran == [True]
    with beside(Path.write_text, tmp_path / "b.txt", "whole"):
        pass
    assert (tmp_path / "b.txt").read_text() == "whole"
