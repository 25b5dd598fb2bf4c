"""The public facade, the docs that describe it, and the structure's own guarantees."""

import contextlib
import io
import os
import re
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

import calibopt
from calibopt.config import SCHEMA, Quantity
from calibopt.design import problem_from_study

DESIGN_STUDY = {
    "orbit": {"w0_rad_s": 1.1068e-3}, "gyrocompass": {"gains": {"k1": 0.03, "k2": 0.2, "k3": 0.03}},
    "noise": {"ehs_sample_period_s": 1.0, "ehs_white_deg": 0.02},
    "design": {"t_max_s": 1500.0, "n_stops_min": 4, "n_stops_max": 4, "starts_per_n": 1},
}


def test_facade_exports_what_it_documents():
    for name in calibopt.__all__:
        assert hasattr(calibopt, name), name
    for fn in ("load_study", "read_telemetry", "estimate", "identify", "run_calibration", "run_design",
               "simulate_telemetry", "study_from_dict"):
        assert fn in calibopt.__all__


def test_api_doc_example_runs(repo, monkeypatch, capsys):
    monkeypatch.chdir(repo)
    code = re.search(r"```python\n(.*?)```", (repo / "docs" / "api.md").read_text(), re.S).group(1)
    exec(compile(code, "docs/api.md", "exec"), {})
    out = capsys.readouterr().out
    assert "post-calibration error [arcmin]" in out and "refused:" in out


@pytest.mark.parametrize("call", [
    lambda: calibopt.estimate("telemetry.csv", calibopt.load_study), lambda: calibopt.identify({"orbit": {}}),
    lambda: calibopt.run_calibration(None), lambda: calibopt.run_design("study.yaml"),
])
def test_facade_refuses_wrong_types_with_a_calibopt_error(call):
    with pytest.raises(calibopt.CalibOptError, match="expected"):
        call()


@pytest.fixture(scope="module")
def small():
    study = calibopt.load_example("paper_fig3")
    return study, calibopt.simulate_telemetry(study)[0]


@pytest.mark.parametrize("name, call, match", [
    ("n_draws str", lambda s, t: calibopt.simulate_telemetry(s, n_draws="3"), "n_draws must be an integer"),
    ("n_draws 0", lambda s, t: calibopt.simulate_telemetry(s, n_draws=0), "n_draws must be an integer >= 1"),
    ("seed text", lambda s, t: calibopt.simulate_telemetry(s, seed="a"), "seed must be an integer"),
    ("seed < 0", lambda s, t: calibopt.simulate_telemetry(s, seed=-1), "seed must be an integer >= 0"),
    ("telemetry path", lambda s, t: calibopt.identify(s, telemetry="x.csv"), "telemetry: expected Telemetry"),
    ("study path int", lambda s, t: calibopt.load_study(5), "path: expected a file path"),
    ("name int", lambda s, t: calibopt.study_from_dict({}, name=5), "name: expected text"),
    ("method", lambda s, t: calibopt.estimate(t, s, "bogus"), "unknown method 'bogus'"),
    ("executor", lambda s, t: calibopt.run_design(s, executor="gpu"), "executor must be one of"),
    ("draws float", lambda s, t: calibopt.run_design(s, draws=2.5), "draws must be an integer"),
    ("design type", lambda s, t: calibopt.with_design(s, 5), "design: expected a DesignResult"),
    ("telemetry file int", lambda s, t: calibopt.read_telemetry(3), "path: expected a file path"),
    ("write_run of a dict", lambda s, t: calibopt.write_run({"passes": []}, s, "o"), "expected the result of"),
    ("write_design of a run", lambda s, t: calibopt.write_design({}, s, "o"), "expected the result of"),
    ("write_estimate of a str", lambda s, t: calibopt.write_estimate("x", s, "o"), "expected the result of"),
    ("corrections of a list", lambda s, t: calibopt.corrections([], s), "result: expected a run or estimate"),
], ids=lambda x: x if isinstance(x, str) else "")
def test_api_names_the_wrong_argument(small, name, call, match):
    with pytest.raises(calibopt.CalibOptError, match=match):
        call(*small)


def _schema_leaves(spec, prefix=""):
    for k, v in spec.items():
        p = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            yield from _schema_leaves(v, p)
        else:
            yield p, v


def test_study_format_documents_every_key_and_only_keys_that_exist(repo):
    text = (repo / "docs" / "study-format.md").read_text()
    rows = [ln for ln in text.splitlines() if ln.startswith("| `")]
    tokens = {t for ln in rows for t in re.findall(r"`([a-z_0-9.<>]+)`", ln.split(" | ")[0])}
    leaves = dict(_schema_leaves(SCHEMA))

    def matches(token: str, path: str, kind) -> bool:
        if token == path:
            return not isinstance(kind, Quantity) or kind.records is not None
        rest = token[len(path) + 1:] if token.startswith(path + "_") else None
        return isinstance(kind, Quantity) and rest is not None and (rest.startswith("<") or rest in kind.units)

    undocumented = [p for p, k in leaves.items() if not any(matches(t, p, k) for t in tokens)]
    unknown = [t for t in tokens if not any(matches(t, p, k) for p, k in leaves.items())]
    assert not undocumented, f"schema keys missing from docs/study-format.md: {undocumented}"
    assert not unknown, f"docs/study-format.md names keys the schema does not have: {unknown}"


def test_schema_defaults_come_from_the_sections():
    s = calibopt.study_from_dict({"orbit": {"w0_rad_s": 1e-3}, "gyrocompass": {"gains": {"k1": 1, "k2": 1, "k3": 1}}},
                                 need_maneuver=False)
    from calibopt import sections

    assert s.design == sections.DesignOptions() and s.monte_carlo == sections.MonteCarloOptions()
    assert s.simulation == sections.SimulationOptions() and s.estimation == sections.EstimationOptions()
    assert s.calibration == sections.CalibrationOptions()


def test_design_information_cache_is_keyed_on_all_its_inputs():
    # Before: DesignProblem._fns cached under (n, gains_free, scale) only and was shared by dataclasses.replace,
    # so a problem with 10x the noise and another budget got the first problem's information function.
    st = calibopt.study_from_dict(DESIGN_STUDY, need_maneuver=False)
    p1 = problem_from_study(st)
    p2 = replace(p1.with_options(t_max_s=6000.0), noise=replace(p1.noise, ehs_white_rad=10 * p1.noise.ehs_white_rad))
    assert p2.info_fn(4, False) is not p1.info_fn(4, False)
    assert replace(p1).info_fn(4, False) is p1.info_fn(4, False)  # same inputs: built once
    p3 = replace(p1, noise=p2.noise)  # the noise alone changed
    assert p3.info_fn(4, False) is not p1.info_fn(4, False)
    psi, dwell = np.radians([0, 90, 180, 270]), np.full(4, 300.0)
    i1 = np.array(p1.info_fn(4, False)(psi, dwell, p1.operational_gains, 0.0))
    i3 = np.array(p3.info_fn(4, False)(psi, dwell, p1.operational_gains, 0.0))
    np.testing.assert_allclose(i3, i1 / 100, rtol=1e-9)  # white noise only: the information scales as 1 / sigma^2


def test_estimator_without_a_compiler_warns_once_and_gives_the_same_answer(tmp_path):
    code = ("import calibopt, json\n"
            "st = calibopt.study_from_dict({'orbit': {'w0_rad_s': 1.1e-3}, 'gyrocompass': {'gains': "
            "{'k1': 0.03, 'k2': 0.2, 'k3': 0.03}}, 'errors': {'ehs': {'bias_roll_deg': 0.05}, 'gyro': "
            "{'drift_y_deg_h': 0.1}}, 'maneuver': {'stops_deg': [0, 90, 180, 270], 'dwell_s': 120}, "
            "'noise': {'ehs_sample_period_s': 1.0, 'ehs_white_deg': 0.01}, 'simulation': {'backend': 'vm'}, "
            "'estimation': {'slews': 'model'}})\n"  # one fit (auto adds the slew tests' fits: 3x the time on the VM)
            "tel = calibopt.simulate_telemetry(st)[0]\n"
            "e = calibopt.estimate(tel, st)\n"
            "print(json.dumps([e.success, e.corrections]))\n")
    env = {**os.environ, "CALIBOPT_CACHE_DIR": str(tmp_path / "vm"), "CC": "/nonexistent/cc"}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    outs = {"vm": (r.stdout, r.stderr)}
    compiled_out, compiled_err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(compiled_out), contextlib.redirect_stderr(compiled_err):
        exec(compile(code, "compiled", "exec"), {})  # this process has a compiler
    assert "warning" not in compiled_err.getvalue()
    import json

    ok_c, corr_c = json.loads(compiled_out.getvalue())
    ok_v, corr_v = json.loads(outs["vm"][0])
    assert ok_c and ok_v
    for k in corr_c:
        assert corr_v[k] == pytest.approx(corr_c[k], rel=1e-9, abs=1e-15)
    warnings = [ln for ln in outs["vm"][1].splitlines() if "warning" in ln]
    assert len(warnings) == len(set(warnings)) >= 2  # each fallback (model, filter) says so, once
    assert all("virtual machine" in w or "numpy" in w for w in warnings)



def test_code_and_docs_point_only_inside_the_repository(repo):
    outside = ("EQUATIONS.md", "NUMERICS.md", "../shared", "tests/reference", "issue #")
    for path in [*repo.glob("calibopt/**/*.py"), *repo.glob("docs/*.md"), *repo.glob("tests/*.py"),
                 *repo.glob("studies/*.yaml"), repo / "README.md"]:
        if path.name == "test_api.py":
            continue
        text = path.read_text()
        for word in outside:
            assert word not in text, f"{path.relative_to(repo)} points at {word}"


def test_the_api_writes_the_folders_the_commands_write(small, tmp_path, monkeypatch):
    """``calibopt run`` and ``calibopt estimate --report`` are the API's ``run_calibration`` + ``write_run`` and
    ``estimate`` + ``write_estimate``: the same files with the same numbers."""
    import json

    from calibopt.cli import main

    study, tel = small
    run = calibopt.run_calibration(study)
    rec = calibopt.write_run(run, study, tmp_path / "api_run")
    monkeypatch.chdir(tmp_path)
    assert main(["run", "--out", "cli_run"]) == 0  # the embedded default study: paper_fig3
    names = sorted(p.name for p in (tmp_path / "api_run").iterdir())
    assert names == sorted(p.name for p in (tmp_path / "cli_run").iterdir())
    assert {"results.json", "corrections.csv", "report.pdf", "telemetry_pass1.csv"} <= set(names)
    a, b = (json.loads((tmp_path / d / "corrections.json").read_text()) for d in ("api_run", "cli_run"))
    assert a == b == json.loads(json.dumps(rec))
    est = calibopt.estimate(tel, study, "lsq")
    calibopt.write_estimate(est, study, tmp_path / "api_est", "pass1.csv")
    assert {"estimate.json", "corrections.json", "corrections.csv", "report.html", "report.pdf"} <= {
        p.name for p in (tmp_path / "api_est").iterdir()}
    assert json.loads((tmp_path / "api_est" / "corrections.json").read_text()) == json.loads(json.dumps(
        calibopt.corrections(est, study, "pass1.csv")))
    with pytest.raises(calibopt.OutputError, match="calibopt did not create"):
        (tmp_path / "mine").mkdir()
        (tmp_path / "mine" / "notes.txt").write_text("the user's")
        calibopt.write_run(run, study, tmp_path / "mine")
    assert (tmp_path / "mine" / "notes.txt").read_text() == "the user's"
