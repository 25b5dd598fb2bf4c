"""One test per failure mode: a clear one-line error and the right exit code, nothing written, no traceback."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from calibopt.cli import finite_json, main
from calibopt.errors import ResultError

BASE = {"name": "e", "orbit": {"w0_rad_s": 1.1068e-3}, "gyrocompass": {"gains": {"k1": 0.03, "k2": 0.2, "k3": 0.03}},
        "maneuver": {"stops_deg": [0, 90, 180, 270], "dwell_s": 200}, "calibration": {"passes": 1, "verify_s": 300}}


def _run(tmp_path, capsys, text: str | bytes, *extra) -> tuple[int, str]:
    p = tmp_path / "s.yaml"
    p.write_bytes(text if isinstance(text, bytes) else text.encode())
    out = tmp_path / "out"
    code = main(["run", str(p), "--out", str(out), *extra])
    err = capsys.readouterr().err
    assert not out.exists(), "a failed run writes nothing"
    assert "Traceback" not in err
    return code, err


def _with(**sections) -> str:
    d = json.loads(json.dumps(BASE))
    for k, v in sections.items():
        d[k] = {**d.get(k, {}), **v} if isinstance(v, dict) else v
    return yaml.safe_dump(d)


@pytest.mark.parametrize("text, match", [
    (_with() + "seed: 1\nseed: 2\n", "key 'seed' is given twice"),
    (_with() + "noise:\n  ehs_white_deg: 2e-2\n", "exponents without a sign"),
    (_with(gyrocompass={"gains": {"k1": 1.0e6, "k2": 0.2, "k3": 0.03}}), "simulation.dt_s.*too long for the gains"),
    (_with(errors={"ehs": {"bias_roll_deg": 90}}), "outside the gyrocompass's domain"),
    (_with(noise={"ehs_white_deg": 1.0e+6}), r"noise.ehs_white_<angle>.*not an Earth-sensor noise"),
    (_with(errors={"gyro": {"scale_factor_x_ppm": -1.0e+6}}), "scale_factor_x_ppm"),
    (_with(gyrocompass={"stabilisation": {"mode": "finite", "time_constant_s": 0.01}}), "time_constant_s.*too short"),
], ids=["duplicate-key", "yaml11-exponent", "rk4-unstable", "bias-90deg", "noise-1e6", "scale-factor", "tau-below-dt"])
def test_bad_study_values_are_one_line_exit_2(tmp_path, capsys, text, match):
    code, err = _run(tmp_path, capsys, text)
    assert code == 2 and err.startswith("calibopt: error:") and len(err.strip().splitlines()) == 1
    assert __import__("re").search(match, err), err


def test_non_utf8_control_characters_and_alias_bomb(tmp_path, capsys):
    code, err = _run(tmp_path, capsys, b"name: \xff\xfe\n")
    assert code == 2 and "UTF-8" in err
    code, err = _run(tmp_path, capsys, _with(name="a\x00b"))
    assert code == 2 and "name: contains control characters" in err
    bomb = "a: &a [x, x, x, x, x, x, x, x, x]\n" + "".join(
        f"{c}: &{c} [*{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}]\n" for p, c in zip("abcdefgh", "bcdefghi"))
    code, err = _run(tmp_path, capsys, bomb + "maneuver:\n  stops_deg: *i\n")
    assert code == 2 and len(err) < 600


@pytest.mark.parametrize("draws", ["0", "1", "-3", "many"])
def test_draws_below_two_are_refused(tmp_path, capsys, draws):
    p = tmp_path / "s.yaml"
    p.write_text(_with())
    with pytest.raises(SystemExit) as exc:
        main(["design", str(p), "--draws", draws, "--out", str(tmp_path / "o")])
    assert exc.value.code == 2 and "--draws" in capsys.readouterr().err and not (tmp_path / "o").exists()


def test_a_study_name_cannot_write_outside_reports(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "s.yaml").write_text(_with(name="../../escaped name"))
    assert main(["run", "s.yaml"]) == 0
    made = [p for p in (tmp_path / "reports").iterdir()]
    assert len(made) == 1 and made[0].parent == tmp_path / "reports" and "/" not in made[0].name
    assert not (tmp_path.parent / "escaped").exists()


@pytest.fixture(scope="module")
def telemetry(paper_out):
    return pd.read_csv(paper_out / "telemetry_pass1.csv")


CONFIG = {"orbit": {"altitude_km": 500.0}, "gyrocompass": {"gains": {"k1": 0.03, "k2": 0.2, "k3": 0.03}}}


def _estimate(tmp_path, capsys, df: pd.DataFrame, *extra) -> tuple[int, str]:
    csv, cfg, out = tmp_path / "t.csv", tmp_path / "c.yaml", tmp_path / "est.json"
    df.to_csv(csv, index=False, float_format="%.17g")
    cfg.write_text(yaml.safe_dump(CONFIG))
    out.unlink(missing_ok=True)  # each call's own result (calibopt never overwrites a file the user names)
    code = main(["estimate", str(csv), "--config", str(cfg), "--json", str(out), *extra])
    err = capsys.readouterr().err
    if code:
        assert not out.exists() and "Traceback" not in err
    return code, err


def test_rows_off_the_sample_grid_are_refused_naming_the_worst(tmp_path, capsys, telemetry):
    df = telemetry.copy()
    df.loc[100:110, "t_s"] += 0.1  # half a sample
    code, err = _estimate(tmp_path, capsys, df)
    assert code == 2 and "11 row(s) are not on the loop's sample grid of 0.2 s" in err and "0.1 s off" in err


def test_times_in_milliseconds_are_refused(tmp_path, capsys, telemetry):
    df = telemetry.copy()
    df["t_s"] = (df.t_s * 1000).round()
    code, err = _estimate(tmp_path, capsys, df)
    assert code == 2 and "is t_s in seconds" in err


@pytest.mark.parametrize("value, match", [(np.inf, "is not finite"), (1e300, "not a correction signal")])
def test_non_finite_or_impossible_cells_are_refused(tmp_path, capsys, telemetry, value, match):
    df = telemetry.copy()
    df.loc[42, "eps_rad"] = value
    code, err = _estimate(tmp_path, capsys, df)
    assert code == 2 and "row 44" in err and match in err


def test_the_runs_own_timeseries_is_not_telemetry(tmp_path, capsys, paper_out):
    code, err = _estimate(tmp_path, capsys, pd.read_csv(paper_out / "timeseries.csv"))
    assert code == 2 and "timeseries.csv" in err


def test_residuals_that_contradict_the_noise_model_are_warned(tmp_path, capsys, telemetry):
    # noise free: the residuals are the model's floor, said once (not "correlated", not "glitches"; issue 22)
    code, err = _estimate(tmp_path, capsys, telemetry)
    assert code == 0 and "looks noise-free" in err and "lag-1 autocorrelation" not in err and "glitch" not in err
    df = telemetry.copy()
    df.loc[5000, "eps_rad"] += 0.5  # one glitch
    code, err = _estimate(tmp_path, capsys, df)
    assert code == 0 and "estimation.loss: huber" in err


def test_a_non_finite_result_is_never_written():
    with pytest.raises(ResultError, match=r"non-finite value at passes\[0\]\.corrections\.ehs_roll_rad") as exc:
        finite_json({"passes": [{"corrections": {"ehs_roll_rad": float("nan")}}]}, "results.json")
    assert exc.value.exit_code == 4


def test_a_closed_pipe_is_not_a_traceback():
    r = subprocess.run(f"{sys.executable} -m calibopt.cli cache info | head -1", shell=True, capture_output=True,
                       text=True)
    assert r.returncode == 0 and "Traceback" not in r.stderr and "BrokenPipe" not in r.stderr


@pytest.mark.slow  # 14 s: a whole design study (the default criterion's report is tests/test_design.py's)
def test_the_d_criterion_design_writes_its_report(tmp_path):
    d = {**BASE, "noise": {"ehs_sample_period_s": 1.0, "ehs_white_deg": 0.02},
         "priors": {"ehs_bias_deg": 0.1, "gyro_drift_deg_h": 0.05},
         "design": {"t_max_s": 1200.0, "n_stops_min": 3, "n_stops_max": 3, "starts_per_n": 1, "criterion": "D",
                    "pareto_t_max_s": [800, 1600]},
         "monte_carlo": {"draws": 2, "chunk": 2}}
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(d))
    assert main(["design", str(tmp_path / "s.yaml"), "--out", str(tmp_path / "o"), "--no-gm-variant"]) == 0
    assert (tmp_path / "o" / "report.pdf").stat().st_size > 0


def _noisy_telemetry(tmp_path) -> tuple:
    from calibopt import simulate_telemetry, study_from_dict
    from calibopt.telemetry_csv import write_telemetry

    noise = {"ehs_sample_period_s": 1.0, "ehs_white_deg": 0.02}
    st = study_from_dict({**BASE, "noise": noise, "errors": {"ehs": {"bias_roll_deg": 0.1}}})
    tel = simulate_telemetry(st)[0]
    csv = tmp_path / "tel.csv"
    write_telemetry(csv, tel.t_s, tel.psi_p_rad, tel.eps_rad, tel.mu_rad, tel.lam_rad)
    return csv, {**CONFIG, "orbit": {"w0_rad_s": 1.1068e-3}, "noise": noise}


@pytest.mark.parametrize("change, match", [
    ({"estimation": {"max_iterations": 1}}, "did not converge"),
    ({"noise": {"ehs_sample_period_s": 1.0, "ehs_white_deg": 0.002}}, "the data reject the model"),
], ids=["not-converged", "noise-10x-too-small"])
def test_a_failed_fit_exits_4_and_writes_nothing_unless_kept(tmp_path, capsys, change, match):
    csv, cfg = _noisy_telemetry(tmp_path)
    (tmp_path / "c.yaml").write_text(yaml.safe_dump({**cfg, **change}))
    out = tmp_path / "est.json"
    args = ["estimate", str(csv), "--config", str(tmp_path / "c.yaml"), "--json", str(out)]
    assert main(args) == 4
    err = capsys.readouterr().err
    assert match in err and "nothing written" in err and not out.exists() and "Traceback" not in err
    assert main([*args, "--keep-failed"]) == 4
    kept = json.loads(out.read_text())
    assert kept["status"] == "failed" and "sigma" not in kept and match in kept["message"]
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(cfg))  # the right config: a trustworthy answer, exit 0
    assert main(["estimate", str(csv), "--config", str(tmp_path / "c.yaml"), "--json", str(tmp_path / "ok.json")]) == 0


def test_a_rerun_replaces_the_previous_output_set_and_keeps_the_users_files(tmp_path, capsys):
    out = tmp_path / "out"
    two = _with(calibration={"passes": 2, "verify_s": 300})
    (tmp_path / "s.yaml").write_text(two)
    assert main(["run", str(tmp_path / "s.yaml"), "--out", str(out)]) == 0
    assert (out / "telemetry_pass2.csv").exists()
    (out / "my_notes.txt").write_text("the user's own file")
    (tmp_path / "s.yaml").write_text(_with(calibration={"passes": 1, "verify_s": 300}))
    assert main(["run", str(tmp_path / "s.yaml"), "--out", str(out)]) == 0
    assert not (out / "telemetry_pass2.csv").exists()  # the earlier run's file is gone
    assert (out / "telemetry_pass1.csv").exists() and (out / "my_notes.txt").exists()
    assert len(json.loads((out / "results.json").read_text())["passes"]) == 1
    assert not list(tmp_path.glob(".calibopt-tmp-*"))


def test_sigterm_unwinds_like_an_interrupt(tmp_path):
    import os
    import signal
    import time

    (tmp_path / "s.yaml").write_text(_with(maneuver={"stops_deg": [0, 90, 180, 270], "dwell_s": 3000},
                                           calibration={"passes": 3, "verify_s": 3000}))
    proc = subprocess.Popen([sys.executable, "-m", "calibopt", "run", str(tmp_path / "s.yaml"), "--out",
                             str(tmp_path / "out")], stderr=subprocess.PIPE, text=True)
    time.sleep(4.0)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode in (0, 128 + signal.SIGTERM), err  # 0 if it finished first
    assert "Traceback" not in err
    assert not [p for p in os.listdir(tmp_path) if p.startswith(".calibopt-tmp-")]


def test_every_error_survives_a_process_pool():
    """Errors raised in Monte Carlo workers reach the parent as themselves (not a BrokenProcessPool)."""
    import pickle

    from calibopt.errors import ConfigError, DesignError, IdentifiabilityError, TelemetryError

    for e in (ConfigError("a.b", "is wrong", "fix it"), IdentifiabilityError("cannot", ["ehs_roll_rad"]),
              TelemetryError("row 3"), ResultError("nan"), DesignError("infeasible")):
        back = pickle.loads(pickle.dumps(e))
        assert type(back) is type(e) and str(back) == str(e) and back.exit_code == e.exit_code
    assert pickle.loads(pickle.dumps(IdentifiabilityError("m", ["x"]))).names == ["x"]


def _imported_value(name: str) -> int:
    import importlib

    return importlib.import_module(name).VALUE


def test_the_design_workers_are_forked_before_the_stages_threads(tmp_path, monkeypatch):
    """A worker forked while another thread of the study was importing a module inherited that import's lock and
    waited for it forever (a calibopt design hung in CI): the shared pool forks every worker on entry, from the thread
    that enters it, before the stages' threads exist."""
    import threading
    import time
    from concurrent.futures import TimeoutError as FutureTimeout

    from calibopt.parallel import shared_workers, stop_workers

    (tmp_path / "co_slow_import.py").write_text("import time\ntime.sleep(2.0)\nVALUE = 7\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with shared_workers() as pool:
        if pool is None:
            pytest.skip("one core: no pool of workers")
        importer = threading.Thread(target=__import__, args=("co_slow_import",))
        importer.start()
        time.sleep(0.5)  # that thread holds the module's import lock now
        future = pool.submit(_imported_value, "co_slow_import")
        try:
            assert future.result(timeout=30) == 7
        except FutureTimeout:
            stop_workers(pool)
            raise AssertionError("a worker inherited another thread's import lock and hangs") from None
        finally:
            importer.join()


def test_design_workers_die_with_a_killed_parent(tmp_path):
    """SIGKILL to calibopt design (no chance to clean up): its pool workers go too, none is orphaned."""
    import os
    import signal
    import time

    study = {**BASE, "name": "orphans", "noise": {"ehs_sample_period_s": 1.0, "ehs_white_deg": 0.02},
             "priors": {"ehs_bias_deg": 0.1, "gyro_drift_deg_h": 0.05}, "maneuver": {"slew_rate_deg_s": 1.0},
             "design": {"t_max_s": 1500.0, "n_stops_min": 3, "n_stops_max": 3, "starts_per_n": 1},
             "monte_carlo": {"draws": 400, "chunk": 2}}
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(study))
    proc = subprocess.Popen([sys.executable, "-m", "calibopt", "design", str(p), "--out", str(tmp_path / "o"),
                             "--no-gm-variant"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    def children() -> list[int]:
        out = []
        for d in os.listdir("/proc"):
            if d.isdigit():
                try:
                    stat = open(f"/proc/{d}/stat").read().rsplit(")", 1)[1].split()
                except OSError:
                    continue
                if int(stat[1]) == proc.pid and b"calibopt" in open(f"/proc/{d}/cmdline", "rb").read() + b"calibopt" \
                        and open(f"/proc/{d}/comm").read().strip().startswith("python"):
                    out.append(int(d))
        return out

    deadline = time.time() + 120
    kids: list[int] = []
    while time.time() < deadline and len(kids) < 2 and proc.poll() is None:
        time.sleep(0.5)
        kids = children()
    assert len(kids) >= 2, "the Monte Carlo pool did not start"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    time.sleep(3)
    alive = [k for k in kids if os.path.exists(f"/proc/{k}") and open(f"/proc/{k}/stat").read().rsplit(")", 1)[1]
             .split()[0] != "Z"]
    assert not alive, f"orphaned workers: {[open(f'/proc/{k}/cmdline', 'rb').read()[:80] for k in alive]}"


DESIGN = {**BASE, "name": "infeasible", "noise": {"ehs_sample_period_s": 1.0, "ehs_white_deg": 0.02},
          "priors": {"ehs_bias_deg": 0.1}, "maneuver": {"slew_rate_deg_s": 1.0},
          "design": {"t_max_s": 100.0, "n_stops_min": 3, "n_stops_max": 3, "starts_per_n": 1},
          "monte_carlo": {"draws": 2}}


@pytest.mark.parametrize("design, match", [
    ({"t_max_s": 250.0}, "four-position maneuver, which does not fit in design.t_max_s = 250 s"),
    ({"slew_robust": False}, "t_max_s"),
    ({"t_max_s": 1500.0, "min_dwell_s": 2000.0}, "design.min_dwell_s: 3 stops of at least 2000 s"),
], ids=["slew-robust-reference", "pure-optimum", "min-dwell"])
def test_infeasible_designs_are_one_line_exit_2(tmp_path, capsys, design, match):
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump({**DESIGN, "design": {**DESIGN["design"], **design}}))
    code = main(["design", str(p), "--out", str(tmp_path / "o"), "--no-gm-variant"])
    err = capsys.readouterr().err
    assert code == 2 and not (tmp_path / "o").exists() and "Traceback" not in err, err
    last = err.strip().splitlines()[-1]  # off a terminal the stages print a line each before it
    assert last.startswith("calibopt: error:") and match in last, err
    assert all(ln.startswith("calibopt: ") for ln in err.strip().splitlines())


@pytest.mark.parametrize("noise", [{"ehs": {"sample_rate_hz": 5e-324}}, {"ehs_sample_rate_hz": 5e-324}])
def test_a_sample_rate_with_no_finite_period_is_a_config_error(noise):
    """(found by the property test: 1 / 5e-324 Hz overflowed into an OverflowError deep in the study's checks)"""
    from calibopt import ConfigError, study_from_dict

    with pytest.raises(ConfigError, match="sample_rate_hz.*no finite sample period"):
        study_from_dict({**BASE, "name": "p", "noise": noise})


def test_an_infeasible_pareto_budget_is_reported_infeasible():
    from calibopt import study_from_dict
    from calibopt.design.run import pareto, problem_from_study

    study = study_from_dict({**DESIGN, "design": {**DESIGN["design"], "t_max_s": 1500.0}}, need_maneuver=False)
    (point,) = pareto(problem_from_study(study), study, [100.0], progress=False)
    assert point == {**point, "t_max_s": 100.0, "feasible": False, "criterion": None, "design": None,
                     "criterion_four_position_lsq": None}


def test_resource_guard_refuses_before_allocating(tmp_path, capsys, repo):
    """The memory a run needs is estimated from the study and checked against --max-memory first."""
    import time

    from calibopt import load_study
    from calibopt.guards import run_estimate

    big = yaml.safe_load((repo / "studies" / "paper_fig3.yaml").read_text())
    big["maneuver"]["dwell_s"] = 100000
    p = tmp_path / "big.yaml"
    p.write_text(yaml.safe_dump(big))
    est = run_estimate(load_study(p))
    assert est.bytes > 1.5e9 and est.sim_steps > 4_000_000  # 4 x 100000 s per pass at dt 0.2 s, twice
    t0 = time.perf_counter()
    code = main(["run", str(p), "--out", str(tmp_path / "o"), "--max-memory", "1"])
    err = capsys.readouterr().err
    assert code == 2 and time.perf_counter() - t0 < 5 and not (tmp_path / "o").exists()
    assert "this run would need about" in err and "more than the limit of 1.00 GB (--max-memory 1 GB)" in err
    # a normal study passes the default limit, and the estimate is on the safe side of what it uses
    small = run_estimate(load_study(repo / "studies" / "paper_fig3.yaml"))
    assert 0.25e9 < small.bytes < 1.5e9


def test_a_json_target_that_cannot_be_written_is_refused_before_the_fit(tmp_path, capsys, telemetry):
    """`--json` onto a folder was an IsADirectoryError after the whole computation (exit 1); now a one-line exit 2
    before anything runs, naming the fix."""
    import time

    csv, cfg = tmp_path / "t.csv", tmp_path / "c.yaml"
    telemetry.to_csv(csv, index=False, float_format="%.17g")
    cfg.write_text(yaml.safe_dump(CONFIG))
    (tmp_path / "adir").mkdir()
    for target, match in ((tmp_path / "adir", "is a folder; give a file name"),
                          (tmp_path / "missing" / "e.json", "does not exist")):
        t0 = time.perf_counter()
        code = main(["estimate", str(csv), "--config", str(cfg), "--json", str(target)])
        err = capsys.readouterr().err
        assert code == 2 and match in err and err.strip().startswith("calibopt: error:") and "Traceback" not in err
        assert time.perf_counter() - t0 < 5  # refused before the fit
    assert sorted(p.name for p in (tmp_path / "adir").iterdir()) == []


def test_an_unreachable_dask_scheduler_is_one_line_before_the_design(tmp_path, capsys, repo):
    pytest.importorskip("dask.distributed")
    import time

    t0 = time.perf_counter()
    code = main(["design", str(repo / "studies" / "realistic_leo.yaml"), "--executor", "dask", "--scheduler",
                 "tcp://127.0.0.1:9", "--draws", "2", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and "no Dask scheduler answered" in err and "Traceback" not in err
    assert time.perf_counter() - t0 < 30 and not (tmp_path / "o").exists()


def test_a_stops_only_problem_beyond_the_compiled_filter_is_a_clear_error(monkeypatch):
    """1000 stops made a 135 GiB allocation (MemoryError) in the stops-only fit, even with four-position applied;
    beyond the compiled filter's size the fit is a ResourceError naming the fix, and a compared lsq notes it."""
    from calibopt import study_from_dict
    from calibopt.calibration import simulate_telemetry
    from calibopt.estimation import kalman
    from calibopt.estimation.lsq import estimate_lsq
    from calibopt.guards import ResourceError

    study = study_from_dict({**BASE, "estimation": {"slews": "reset"}})
    tel = simulate_telemetry(study)[0]
    monkeypatch.setattr(kalman, "_MAXTH", 12)  # 4 stops x 3 + 5 = 17 unknowns
    with pytest.raises(ResourceError, match=r"17 unknowns \(4 stops with 3 loop-state unknowns each.*slews: model"):
        estimate_lsq(tel, study, analysis=False)
    noisy = study_from_dict({**BASE, "noise": {"ehs_sample_period_s": 1.0, "ehs_white_deg": 0.01}})
    auto = estimate_lsq(simulate_telemetry(noisy)[0], noisy, analysis=False)  # noise-free, no test is tried
    assert auto["slews"]["used"] == "model" and "the stops alone give no estimate" in auto["slews"]["note"]


@pytest.mark.skipif(not Path("/proc/self").exists(), reason="needs /proc (Linux)")
def test_an_unwritable_output_location_is_refused_before_the_computation(tmp_path, capsys, telemetry):
    """Read-only locations were PermissionError tracebacks after the whole run; /proc refuses new files for root
    too (a permission bit is not enough: the check writes a probe file)."""
    import time

    csv, cfg = tmp_path / "t.csv", tmp_path / "c.yaml"
    telemetry.to_csv(csv, index=False, float_format="%.17g")
    cfg.write_text(yaml.safe_dump(CONFIG))
    st = tmp_path / "s.yaml"
    st.write_text(yaml.safe_dump(BASE))
    for argv in (["estimate", str(csv), "--config", str(cfg), "--json", "/proc/calibopt-test.json"],
                 ["run", str(st), "--out", "/proc/calibopt-test-out"]):
        t0 = time.perf_counter()
        code = main(argv)
        err = capsys.readouterr().err
        assert code == 2 and "cannot write in /proc" in err and "Traceback" not in err, err
        assert time.perf_counter() - t0 < 5


def test_one_file_column_is_one_signal_and_a_signal_is_mapped_once(tmp_path, capsys, telemetry):
    """Two signals from one column (or one signal twice on the command line) ended 12-42 sigma off with exit 0."""
    df = telemetry.rename(columns={"eps_rad": "roll_rad", "mu_rad": "pitch_rad"})
    code, err = _estimate(tmp_path, capsys, df, "--columns", "eps=roll_rad,mu=roll_rad")
    assert code == 2 and "column 'roll_rad' is mapped to both eps and mu" in err
    code, err = _estimate(tmp_path, capsys, df, "--columns", "eps=roll_rad,eps=pitch_rad")
    assert code == 2 and "eps is given twice" in err


def test_a_planted_symlink_at_a_temporary_name_is_never_written_through(tmp_path, capsys, telemetry):
    """Every single-file writer made its temporary file at a guessable name and followed a link planted there."""
    victim = tmp_path / "victim.txt"
    victim.write_text("mine\n")
    for name in (".est.json.tmp", ".est.json.tmp.json"):
        (tmp_path / name).symlink_to(victim)
    code, _ = _estimate(tmp_path, capsys, telemetry)
    out = tmp_path / "est.json"
    assert code == 0 and victim.read_text() == "mine\n"
    assert out.is_file() and not out.is_symlink() and json.loads(out.read_text())["method"] == "lsq"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".est.json.") and not p.is_symlink()]



@pytest.mark.parametrize("section,match", [
    ({"maneuver": {"stops_deg": [0, 90, 1.0e+300, 270], "dwell_s": 300}},
     r"maneuver\.stops_deg\[2\]: 1e\+300 is more than 10 turns"),
    ({"orbit": {"w0_rad_s": 1.1068e-3, "eccentricity": 0.01, "mean_anomaly_at_t0_deg": 1.0e+20}},
     r"orbit\.mean_anomaly_at_t0_deg: 1e\+20 is more than 10 turns"),
    ({"gyrocompass": {"gains": {"k1": 0.03, "k2": 0.2, "k3": 0.03}, "onboard_orbital_rate_rad_s": 0.1}},
     r"gyrocompass\.onboard_orbital_rate: 0\.1 rad/s against the orbit's .* outside the gyrocompass's domain"),
], ids=["stop-1e300", "anomaly-1e20", "onboard-rate-0.1"])
def test_an_angle_or_rate_that_can_only_be_a_mistake_is_refused_before_flying(tmp_path, capsys, section, match):
    """1e300 deg of yaw flew garbage with exit 0; 1e20 deg of mean anomaly froze the Kepler solver; an on-board rate
    of 0.1 rad/s flew to a 37 deg attitude error with exit 0."""
    code, err = _run(tmp_path, capsys, _with(**section))
    assert code == 2 and len(err.strip().splitlines()) == 1 and __import__("re").search(match, err), err
    assert not (tmp_path / "out").exists()


def _tle_checksum(line: str) -> str:
    body = line[:68]
    return body + str(sum(int(c) if c.isdigit() else (1 if c == "-" else 0) for c in body) % 10)


def test_range_guards_name_the_field(tmp_path, capsys):
    """maneuver --dt 0 was a ZeroDivisionError, a seed of 2^64 an OverflowError, a TLE with mean motion 0 a
    ZeroDivisionError in sgp4, a deeply nested design.json a RecursionError: each is one line, exit 2."""
    from calibopt import ConfigError, study_from_dict

    design = tmp_path / "design.json"
    design.write_text(json.dumps({"stops": [{"yaw_deg": 0, "dwell_s": 100}, {"yaw_deg": 90, "dwell_s": 100}],
                                  "slew_rate_deg_s": 1.0}))
    for bad in ("0", "nan", "-1"):
        with pytest.raises(SystemExit) as exc:
            main(["maneuver", str(design), "--csv", str(tmp_path / "m.csv"), "--dt", bad])
        assert exc.value.code == 2 and "finite number of seconds > 0" in capsys.readouterr().err
    with pytest.raises(ConfigError, match=r"^seed: must be a whole number from 0 to 2\^63 - 1"):
        study_from_dict({**BASE, "seed": 2**64})
    line1 = "1 25544U 98067A   19343.69339541  .00001764  00000-0  38792-4 0  9991"
    line2 = _tle_checksum("2 25544  51.6439 211.2001 0007417  17.6667  85.6398  0.00000000202482")
    with pytest.raises(ConfigError, match=r"^orbit.tle: .*(mean motion|sgp4 rejects)"):
        study_from_dict({**{k: v for k, v in BASE.items() if k != "orbit"}, "orbit": {"tle": [line1, line2]}})
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100000 + "]" * 100000)
    from calibopt.design.export import read_design

    with pytest.raises(ConfigError, match="nested too deeply"):
        read_design(deep)


def test_an_orbit_of_the_wrong_size_names_its_size(tmp_path):
    """altitude_km: 1e-3 was blamed on orbit.eccentricity ("the perigee is 0 km"), 1e9 on the instrument errors."""
    from calibopt import ConfigError, study_from_dict

    rest = {k: v for k, v in BASE.items() if k != "orbit"}
    for alt, says in ((1.0e-3, "perigee is 0 km"), (1.0e9, "apogee 1e\\+09 km")):
        with pytest.raises(ConfigError, match=rf"^orbit\.altitude_km: .*{says}"):
            study_from_dict({**rest, "orbit": {"altitude_km": alt}})
    with pytest.raises(ConfigError, match=r"^orbit\.w0_rad_s: .*apogee"):
        study_from_dict({**rest, "orbit": {"w0_rad_s": 1e-9}})


def test_numpy_integers_are_integers():
    """seed: np.int64(3) and simulate_telemetry(study, np.int64(1)) were "expected an integer" (np.float64 passed)."""
    import numpy as np

    import calibopt as co

    st = co.study_from_dict({**BASE, "seed": np.int64(3), "simulation": {"dt_s": np.float32(0.5)}})
    assert st.seed == 3 and type(st.seed) is int and st.simulation.dt_s == 0.5
    tel = co.simulate_telemetry(st, np.int64(1), seed=np.uint32(4))
    assert len(tel) == 1
    with pytest.raises(co.CalibOptError, match="n_draws must be an integer"):
        co.simulate_telemetry(st, np.float64(1.5))


def test_ctrl_c_is_one_line_and_exit_130(monkeypatch, capsys):
    from calibopt import cli
    from calibopt.cli import estimate as estimate_command

    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(estimate_command, "command", interrupted)
    assert cli.main(["estimate", "t.csv", "--config", "c.yaml"]) == 130
    err = capsys.readouterr().err
    assert err.strip() == "calibopt: interrupted"


def _design_file(tmp_path, **change):
    d = {"stops": [{"yaw_deg": 0.0, "dwell_s": 300.0}, {"yaw_deg": 90.0, "dwell_s": 300.0}],
         "gains": {"k1": 0.03, "k2": 0.2, "k3": 0.03}, "slew_rate_deg_s": 1.0, "total_time_s": 690.0}
    from calibopt.design.export import maneuver_sha256

    d["maneuver_sha256"] = maneuver_sha256(d)
    d.update(change)
    p = tmp_path / "design.json"
    p.write_text(json.dumps(d))
    return p


@pytest.mark.parametrize("change, field", [
    ({"slew_rate_deg_sec": 0.1}, "slew_rate_deg_sec"), ({"slew_rate_rad_s": 0.1}, "slew_rate_rad_s"),
    ({"stops": [{"yaw_deg": 0, "dwell_s": 300, "gains": {"k1": 1, "k2": 1, "k3": 1}}]}, r"stops\[0\]\.gains"),
    ({"stops": [{"yaw_deg": 0, "dwell_s": 300, "dwel_s": 3}]}, r"stops\[0\]: dwel_s"),
])
def test_design_files_are_read_as_strictly_as_studies(tmp_path, change, field):
    """Keys calibopt would ignore were dropped in silence (run --design then flew the study's 1 deg/s)."""
    from calibopt import ConfigError
    from calibopt.design.export import read_design

    with pytest.raises(ConfigError, match=rf"design\.json: {field}"):
        read_design(_design_file(tmp_path, **change))


def test_a_duplicated_design_key_and_a_hand_edit_are_noticed(tmp_path, capsys):
    from calibopt import ConfigError
    from calibopt.design.export import read_design

    p = tmp_path / "dup.json"
    p.write_text('{"stops": [{"yaw_deg": 0, "dwell_s": 300}], "slew_rate_deg_s": 1.0, "slew_rate_deg_s": 0.1}')
    with pytest.raises(ConfigError, match="slew_rate_deg_s: is given twice"):
        read_design(p)
    assert not read_design(_design_file(tmp_path)).edited
    edited = _design_file(tmp_path, slew_rate_deg_s=0.5)
    assert read_design(edited).edited
    (tmp_path / "s.yaml").write_text(yaml.safe_dump({**BASE, "maneuver": {"stops_deg": [0, 90], "dwell_s": 300}}))
    assert main(["maneuver", str(edited), "--csv", str(tmp_path / "m.csv")]) == 0
    assert "the maneuver was edited after calibopt design wrote it" in capsys.readouterr().err


def test_design_gains_get_the_study_s_checks(tmp_path, capsys):
    """k1 = k3 = 14.5 from a design.json skipped the RK4 stability check (a LinAlgError traceback in run)."""
    p = _design_file(tmp_path, gains={"k1": 14.5, "k2": 0.2, "k3": 14.5})
    (tmp_path / "s.yaml").write_text(yaml.safe_dump({**BASE, "maneuver": {"stops_deg": [0, 90], "dwell_s": 300}}))
    code = main(["run", str(tmp_path / "s.yaml"), "--design", str(p), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert code == 2 and "design.json: gains" in err and "RK4" in err and not (tmp_path / "out").exists()


@pytest.mark.parametrize("man, field", [
    ({"stops_deg": [0, 90, 90, 180], "dwell_s": 200}, r"maneuver\.stops_deg\[2\]"),
    ({"stops_deg": [0, 360], "dwell_s": 200}, r"maneuver\.stops_deg\[1\]"),
    ({"stops": [{"yaw_deg": 0, "dwell_s": 200}, {"yaw_deg": 0, "dwell_s": 100, "gains": {"k1": 0.05, "k2": 0.2,
                                                                                       "k3": 0.05}}]},
     r"maneuver\.stops\[1\]\.yaw"),
])
def test_two_stops_at_one_yaw_are_refused_before_flying(man, field):
    """They merged into one stop in the telemetry, and with per-stop gains the run failed after flying."""
    from calibopt import ConfigError, study_from_dict

    with pytest.raises(ConfigError, match=rf"^{field}: is the yaw of the stop before it"):
        study_from_dict({**BASE, "maneuver": man})


def test_a_design_shorter_than_the_window_says_the_window_is_set_aside(tmp_path, capsys):
    """run --design dropped calibration.window_s in silence (results.json window_s: null)."""
    stops = [{"yaw_deg": 0.0, "dwell_s": 300.0}, {"yaw_deg": 90.0, "dwell_s": 200.0},
             {"yaw_deg": 180.0, "dwell_s": 300.0}, {"yaw_deg": 270.0, "dwell_s": 300.0}]
    p = _design_file(tmp_path, stops=stops)
    study = {**BASE, "calibration": {**BASE["calibration"], "window_s": 250.0, "method": "four-position"},
             "maneuver": {"stops_deg": [0, 90, 180, 270], "dwell_s": 300}}
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(study))
    assert main(["run", str(tmp_path / "s.yaml"), "--design", str(p), "--out", str(tmp_path / "out")]) == 0
    err = capsys.readouterr().err
    assert "calibration.window_s 250 s is longer than the design's shortest dwell (200 s)" in err
    res = json.loads((tmp_path / "out" / "results.json").read_text())
    assert any("window_s 250 s" in w for w in res["warnings"])


def test_identify_has_the_memory_guard_of_run_and_estimate(tmp_path, capsys):
    """A design slewing at 1e-6 deg/s ended in a 111 GiB _ArrayMemoryError traceback."""
    p = _design_file(tmp_path, slew_rate_deg_s=1e-6)
    (tmp_path / "s.yaml").write_text(yaml.safe_dump({**BASE, "maneuver": {"stops_deg": [0, 90], "dwell_s": 300}}))
    code = main(["identify", str(tmp_path / "s.yaml"), "--design", str(p), "--json", str(tmp_path / "i.json")])
    err = capsys.readouterr().err.strip().splitlines()[-1]
    from calibopt.errors import ResourceError

    assert code == ResourceError.exit_code and "the analysis of this maneuver would need" in err
    assert not (tmp_path / "i.json").exists()


def test_a_run_deletes_only_what_it_can_prove_it_wrote(tmp_path, capsys):
    """A symlinked .calibopt-output marker made a run delete every name it listed from --out; an old output file
    the user edited is kept (its content is not what calibopt wrote)."""
    (tmp_path / "s.yaml").write_text(yaml.safe_dump({**BASE, "calibration": {"passes": 2, "verify_s": 300}}))
    out = tmp_path / "out"
    assert main(["run", str(tmp_path / "s.yaml"), "--out", str(out)]) == 0
    assert (out / "telemetry_pass2.csv").exists()
    manifest = (out / ".calibopt-output").read_text().splitlines()
    assert all(len(line.rsplit(" ", 1)[1]) == 64 for line in manifest[1:])  # name and sha256
    # one pass now: telemetry_pass2.csv (untouched) goes; an edited one would stay
    (tmp_path / "s1.yaml").write_text(yaml.safe_dump({**BASE, "calibration": {"passes": 1, "verify_s": 300}}))
    assert main(["run", str(tmp_path / "s.yaml"), "--out", str(out)]) == 0
    (out / "telemetry_pass2.csv").write_text("my notes\n")
    assert main(["run", str(tmp_path / "s1.yaml"), "--out", str(out)]) == 0
    assert (out / "telemetry_pass2.csv").read_text() == "my notes\n"
    # a planted marker that is a link to a list of the user's files deletes nothing
    victim = tmp_path / "victim"
    victim.mkdir()
    (victim / "keep.txt").write_text("mine")
    (victim / "list").write_text("written by calibopt\nkeep.txt " + "0" * 64 + "\n")
    (victim / ".calibopt-output").symlink_to(victim / "list")
    capsys.readouterr()
    assert main(["run", str(tmp_path / "s1.yaml"), "--out", str(victim)]) == 2
    assert (victim / "keep.txt").read_text() == "mine"
    assert "did not create" in capsys.readouterr().err


def test_the_api_checks_the_objects_it_is_given():
    """A Telemetry with a NaN, unequal lengths or decreasing times, and a Study from dataclasses.replace with a bad
    seed / dt_s / passes ended in LinAlgError, ValueError, ZeroDivisionError ...: each is the YAML path's message."""
    from dataclasses import replace

    import numpy as np

    import calibopt as co
    from calibopt.telemetry import Telemetry

    t = np.arange(10.0)
    z = np.zeros(10)
    for args, says in (((t, z, z.copy(), z, z), None), ((t, z, np.r_[z[:9], np.nan], z, z), "eps_rad: sample 9"),
                       ((t, z, z[:9], z, z), "eps_rad: 9 samples against 10"),
                       ((t[::-1], z, z, z, z), "t_s: sample 1")):
        if says is None:
            tel = Telemetry(*args, 0, True)
            with pytest.raises(ValueError):
                tel.eps_rad[0] = 1.0  # read-only: a result cannot be changed behind the estimator's back
            continue
        with pytest.raises(co.TelemetryError, match=says):
            Telemetry(*args, 0, True)
    st = co.study_from_dict(BASE)
    for change, field in (({"seed": -1}, "seed"),):
        with pytest.raises(co.ConfigError, match=f"^{field}:"):
            replace(st, **change)
    with pytest.raises(co.ConfigError, match=r"^simulation\.dt_s:"):
        replace(st, simulation=replace(st.simulation, dt_s=0.0))
    with pytest.raises(co.ConfigError, match=r"^calibration\.passes:"):
        replace(st, calibration=replace(st.calibration, passes=0))
    with pytest.raises(TypeError, match="read-only"):
        st.errors["gyro_drift_x_rad_s"] = 1.0  # frozen in fact, not in name only
    import pickle

    assert pickle.loads(pickle.dumps(st)).errors == st.errors


def test_two_runs_into_one_folder_at_once_the_second_is_refused(tmp_path, capsys):
    """The last to publish won; now the folder is locked while a command writes into it, and the lock is gone after."""
    import fcntl
    import os

    (tmp_path / "s.yaml").write_text(yaml.safe_dump(BASE))
    out = tmp_path / "out"
    # as if another calibopt were writing there: its lock, taken through an open file of its own (flock locks
    # conflict between open files, in one process too)
    lock = tmp_path / ".out.calibopt-lock"
    fd = os.open(lock, os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    os.write(fd, b"pid 12345")
    assert main(["run", str(tmp_path / "s.yaml"), "--out", str(out)]) == 2
    assert "pid 12345" in capsys.readouterr().err and not out.exists()
    os.close(fd)
    lock.unlink()
    assert main(["run", str(tmp_path / "s.yaml"), "--out", str(out)]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "s.yaml"]  # no lock file left
