"""For the engineer at the desk: init and the shipped examples, datasheet noise, noise-fit, progress, frames."""

import math
import re

import numpy as np
import pandas as pd
import pytest
import yaml
from scipy.signal import lfilter
from test_api import _schema_leaves

from calibopt import ConfigError, study_from_dict
from calibopt.cli import main
from calibopt.config import GM_ADEV_PEAK_RATIO, GM_ADEV_PEAK_TAU_RATIO, SCHEMA, Quantity, parse_yaml
from calibopt.examples import example_text, list_examples, template_text
from calibopt.noise_fit import _avar_terms, fit_log, read_log
from calibopt.progress import reporter
from calibopt.results import RunResult
from calibopt.units import ANGLE_UNITS, ARW_UNITS, RATE_UNITS


def test_template_shows_every_key_of_the_schema_and_is_a_valid_study():
    text = template_text("desk")
    data = parse_yaml(text)
    study = study_from_dict(data)
    assert study.name == "desk" and study.maneuver.defined and study.design.t_max_s
    uncommented = "\n".join(ln.split("#", 1)[1] if ln.lstrip().startswith("#") else ln for ln in text.splitlines())
    missing = []
    for path, kind in _schema_leaves(SCHEMA):
        key = path.rsplit(".", 1)[-1]
        pat = rf"\b{re.escape(key)}" + (r"_[a-z0-9_]+\s*:" if isinstance(kind, Quantity) and kind.records is None
                                         else r"\s*:")
        if not re.search(pat, uncommented):
            missing.append(path)
    assert not missing, f"keys missing from the template: {missing}"


def test_init_writes_the_template_and_every_example_never_overwrites(tmp_path, capsys, repo):
    shipped = sorted(p.stem for p in (repo / "calibopt" / "studies").glob("*.yaml"))
    assert sorted(list_examples()) == shipped and {"paper_fig3", "realistic_leo"} <= set(shipped)
    # the studies are stored once: the checkout's studies/ is a link to the wheel's copies
    assert (repo / "studies").is_symlink() and (repo / "studies").resolve() == (repo / "calibopt" / "studies").resolve()
    for name in shipped:
        assert (repo / "studies" / f"{name}.yaml").read_text() == example_text(name)
    assert main(["init", "--list"]) == 0
    out = capsys.readouterr().out
    assert all(name in out for name in shipped)
    target = tmp_path / "mine.yaml"
    assert main(["init", str(target)]) == 0
    assert study_from_dict(parse_yaml(target.read_text())).name == "mine"
    before = target.read_text()
    assert main(["init", str(target), "--example", "paper_fig3"]) == 2
    assert target.read_text() == before and "never overwrites" in capsys.readouterr().err
    assert main(["init", str(tmp_path / "p.yaml"), "--example", "realistic_leo"]) == 0
    assert (tmp_path / "p.yaml").read_text() == example_text("realistic_leo")
    assert main(["init", str(tmp_path / "q.yaml"), "--example", "nope"]) == 2
    assert "choose one of" in capsys.readouterr().err and not (tmp_path / "q.yaml").exists()


def test_datasheet_noise_terms_are_the_model_terms_they_stand_for():
    base = {"orbit": {"w0_rad_s": 1.1e-3}, "gyrocompass": {"gains": {"k1": 0.03, "k2": 0.2, "k3": 0.03}}}
    nested = study_from_dict({**base, "noise": {
        "gyro": {"arw_deg_sqrt_h": 0.002, "bias_instability_deg_h": 0.003, "bias_instability_averaging_time_s": 400},
        "ehs": {"accuracy_deg": 0.06, "accuracy_sigma_level": 3, "sample_rate_hz": 5}}}, need_maneuver=False).noise
    flat = study_from_dict({**base, "noise": {
        "gyro_arw_deg_sqrt_h": 0.002, "gyro_bias_instability_deg_h": 0.003,
        "gyro_bias_instability_averaging_time_s": 400, "ehs_accuracy_deg": 0.06, "ehs_accuracy_sigma_level": 3,
        "ehs_sample_rate_hz": 5}}, need_maneuver=False).noise
    assert nested == flat
    assert nested.ehs_white_rad == pytest.approx(0.02 * ANGLE_UNITS["deg"]) and nested.ehs_sample_period_s == 0.2
    assert nested.gyro_arw_rad_sqrt_s == pytest.approx(0.002 * ARW_UNITS["deg_sqrt_h"])
    # the Gauss-Markov model's Allan deviation has its floor... its peak where and as the datasheet says
    taus = np.logspace(1, 4, 4001)
    adev = np.sqrt(_avar_terms(taus, 1.0, {"markov": (nested.gyro_bias_markov_rad_s,
                                                      nested.gyro_bias_markov_time_s)}))
    assert adev.max() == pytest.approx(0.003 * RATE_UNITS["deg_h"], rel=1e-6)
    assert taus[np.argmax(adev)] == pytest.approx(400, rel=3e-3)
    assert GM_ADEV_PEAK_RATIO == pytest.approx(0.6174, abs=1e-4) and GM_ADEV_PEAK_TAU_RATIO == pytest.approx(1.893,
                                                                                                            abs=1e-3)
    with pytest.raises(ConfigError, match="noise.gyro.arw.*twice"):
        study_from_dict({**base, "noise": {"gyro_arw_deg_sqrt_h": 0.002, "gyro": {"arw_deg_sqrt_h": 0.002}}},
                        need_maneuver=False)
    with pytest.raises(ConfigError, match="gyro_bias_instability"):
        study_from_dict({**base, "noise": {"gyro_bias_instability_deg_h": 0.003, "gyro_bias_markov_deg_h": 0.01,
                                           "gyro_bias_markov_time_s": 100}}, need_maneuver=False)


def _gm(n, ts, sigma, T, rng):
    a = math.exp(-ts / T)
    x = lfilter([1.0], [1.0, -a], rng.standard_normal(n) * sigma * math.sqrt(1 - a * a))
    return x + rng.standard_normal() * sigma * a ** np.arange(1, n + 1)  # stationary from the first sample


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """Synthetic static logs: a gyro (10 Hz, 12 h; ARW 0.002 deg/sqrt(h), GM bias 0.02 deg/h, 300 s; an Earth
    rate and a bias on top) and an Earth sensor (1 Hz, 24 h; white 0.02 deg, GM 0.01 deg, 300 s)."""
    d = tmp_path_factory.mktemp("logs")
    rng = np.random.default_rng(11)
    ts, n = 0.1, 12 * 36000
    cols = {"t_s": np.arange(n) * ts}
    for a in ("wx", "wy", "wz"):
        w = (rng.standard_normal(n) * 0.002 * ARW_UNITS["deg_sqrt_h"] / math.sqrt(ts)
             + _gm(n, ts, 0.02 * RATE_UNITS["deg_h"], 300.0, rng) + 4e-5)
        cols[f"{a}_deg_s"] = w / RATE_UNITS["deg_s"]
    pd.DataFrame(cols).to_csv(d / "gyro.csv", index=False, float_format="%.12g")
    n = 24 * 3600
    ehs = {"t_s": np.arange(n) * 1.0, **{f"{a}_arcsec": (0.2 + rng.standard_normal(n) * 0.02
                                                          + _gm(n, 1.0, 0.01, 300.0, rng)) * 3600
                                         for a in ("eps", "mu")}}
    pd.DataFrame(ehs).to_csv(d / "ehs.csv", index=False, float_format="%.12g")
    return d


def test_noise_fit_recovers_the_terms_of_a_synthetic_log_within_10_percent(logs, tmp_path, capsys):
    out, png = tmp_path / "noise.yaml", tmp_path / "adev.png"
    assert main(["noise-fit", str(logs / "gyro.csv"), "--sensor", "gyro", "--yaml", str(out), "--plot", str(png)]) == 0
    noise = yaml.safe_load(out.read_text())["noise"]
    assert set(noise) == {"gyro_arw_deg_sqrt_h", "gyro_bias_markov_deg_h", "gyro_bias_markov_time_s"}
    assert noise["gyro_arw_deg_sqrt_h"] == pytest.approx(0.002, rel=0.02)
    assert noise["gyro_bias_markov_deg_h"] == pytest.approx(0.02, rel=0.10)
    assert noise["gyro_bias_markov_time_s"] == pytest.approx(300, rel=0.20)  # T is the hardest: ~140 T of data
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    base = {"orbit": {"w0_rad_s": 1.1e-3}, "gyrocompass": {"gains": {"k1": 0.03, "k2": 0.2, "k3": 0.03}}}
    study_from_dict({**base, **yaml.safe_load(out.read_text())}, need_maneuver=False)  # a study takes it as it is
    fit = fit_log(read_log(logs / "ehs.csv", "ehs"))
    w, (s, T) = fit.terms["white"], fit.terms["markov"]
    assert w / ANGLE_UNITS["deg"] == pytest.approx(0.02, rel=0.02)
    assert s / ANGLE_UNITS["deg"] == pytest.approx(0.01, rel=0.10) and T == pytest.approx(300, rel=0.20)
    # never over a file the user names, unless --force; a bad log is one line
    mine = tmp_path / "mine.yaml"
    mine.write_text("noise: {}\n")
    capsys.readouterr()
    assert main(["noise-fit", str(logs / "ehs.csv"), "--sensor", "ehs", "--yaml", str(mine)]) == 2
    assert mine.read_text() == "noise: {}\n" and "never overwrites a file you name" in capsys.readouterr().err
    assert main(["noise-fit", str(logs / "ehs.csv"), "--sensor", "ehs", "--yaml", str(mine), "--force"]) == 0
    assert mine.read_text().startswith("# noise: fitted by calibopt noise-fit")
    assert main(["noise-fit", str(logs / "ehs.csv"), "--sensor", "gyro", "--yaml", str(tmp_path / "x.yaml")]) == 2
    assert "column wx_<unit> missing" in capsys.readouterr().err and not (tmp_path / "x.yaml").exists()


def test_progress_off_a_terminal_is_a_line_per_10_percent_with_time_left(capsys):
    cb = reporter("Monte Carlo (test)", tty=False)
    for k in range(1, 41):
        cb(k, 40)
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines[0] == "calibopt: Monte Carlo (test): started (40 to do)"
    assert len(lines) == 11 and "(100 %)" in lines[-1] and lines[-1].endswith("done")
    assert all("s left" in ln for ln in lines[1:-1])


def test_progress_lines_from_threads_never_run_together(capsys, run_threads_racing):
    """The design's noise variants report from threads of their own: every line whole, on a line of its own
    (print's two writes, the text and its newline, came apart)."""
    from calibopt.progress import stage

    def talker(k):
        def talk():
            for i in range(2500):
                stage(f"thread {k} line {i}")
        return talk

    run_threads_racing([talker(k) for k in range(4)])
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 10000
    assert all(re.fullmatch(r"calibopt: thread \d line \d+", ln) for ln in lines)


def test_run_results_convert_to_frames(paper_results):
    r = RunResult(paper_results)
    f = r.to_frame()
    assert list(f.index.names) == ["pass", "combination"] and len(f) == 5 * len(r["passes"])
    np.testing.assert_allclose(f["error"], f["correction"] - f["truth"], atol=1e-15)
    last = f.xs(len(r["passes"]), level="pass")
    for k, v in r["corrections"].items():
        assert last.loc[k, "correction"] == v
    a = r.attitude_frame()
    assert list(a.index) == ["roll", "yaw", "pitch"]
    assert a["eq15_prediction"]["roll"] == r["eq15_prediction_rad"]["roll"]
    s = r.stop_averages_frame()
    assert len(s) == 4 * len(r["passes"])


def _gyro_log(path, n=20000, ts=0.1, scale=(1.0, 1.0, 1.0), stuck=None, factor=1.0, seed=3):
    rng = np.random.default_rng(seed)
    cols = {"t_s": np.arange(n) * ts}
    for a, s in zip(("wx", "wy", "wz"), scale):
        w = rng.standard_normal(n) * s * 0.002 * ARW_UNITS["deg_sqrt_h"] / math.sqrt(ts) + 4e-5
        cols[f"{a}_deg_s"] = (np.full(n, 1e-3) if a == stuck else w / RATE_UNITS["deg_s"]) * factor
    pd.DataFrame(cols).to_csv(path, index=False, float_format="%.12g")
    return path


@pytest.mark.parametrize("kind, says", [("stuck", "axis wy is constant"), ("tiny", "axis wx changes by"),
                                        ("huge", "axis wx changes by")])
def test_noise_fit_refuses_an_axis_without_noise(tmp_path, capsys, kind, says):
    """A stuck gyro gave gyro_arw 4.2e-31, exit 0; values scaled by 1e-300 or 1e300 ended in tracebacks."""
    log = _gyro_log(tmp_path / "g.csv", stuck="wy" if kind == "stuck" else None,
                    factor={"stuck": 1.0, "tiny": 1e-300, "huge": 1e300}[kind])
    code = main(["noise-fit", str(log), "--sensor", "gyro", "--yaml", str(tmp_path / "n.yaml")])
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert code == 2 and says in err and not (tmp_path / "n.yaml").exists()


def test_noise_fit_says_which_axis_disagrees(tmp_path, capsys):
    """One axis 3x noisier was pooled in silence (the others' ARW then off by tens of percent)."""
    log = _gyro_log(tmp_path / "g.csv", scale=(1.0, 3.0, 1.0))
    assert main(["noise-fit", str(log), "--sensor", "gyro", "--yaml", str(tmp_path / "n.yaml")]) == 0
    err = capsys.readouterr().err
    assert "axis wy's noise at 3" in err and "axis wx" not in err.split("axis wy")[0]
    ok = _gyro_log(tmp_path / "ok.csv")
    assert main(["noise-fit", str(ok), "--sensor", "gyro", "--yaml", str(tmp_path / "m.yaml")]) == 0
    assert "warning" not in capsys.readouterr().err
