"""The reproductions of issue 25's causes (and neighbours), run from outside in a fresh process per case.

    python tests/attack_repro.py [--python PYTHON] [--root REPO]

Each case runs a calibopt command (or a few lines of the API) in a fresh interpreter and checks the contract: a
clear one-line error (no traceback) and nothing written, or a right answer said as such. Prints one line per
case, ``held`` or ``broken``, and the count per area; ``--root`` runs another checkout (a release before).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

LIGHT = {"name": "light", "orbit": {"w0_rad_s": 1.1068e-3},
         "gyrocompass": {"gains": {"k1": 0.03, "k2": 0.2, "k3": 0.03}},
         "noise": {"ehs_sample_period_s": 1.0, "ehs_white_deg": 0.02, "gyro_arw_deg_sqrt_h": 0.002},
         "maneuver": {"stops_deg": [0, 90, 180, 270], "dwell_s": 300}, "calibration": {"passes": 1, "verify_s": 300}}
#: a design that flies and estimates (four stops), so that a case holds only by the check it is about
DESIGN = {"stops": [{"yaw_deg": float(a), "dwell_s": 300.0} for a in (0, 90, 180, 270)],
          "gains": {"k1": 0.03, "k2": 0.2, "k3": 0.03}, "slew_rate_deg_s": 1.0, "total_time_s": 1470.0}


def _yaml(d: dict) -> str:
    return json.dumps(d)  # JSON is YAML


class Case:
    def __init__(self, area, name, setup, argv=None, code=None, expect=None, signal_after=None):
        self.area, self.name, self.setup, self.argv, self.code = area, name, setup, argv, code
        self.expect, self.signal_after = expect, signal_after


def run_case(case: Case, python: str, root: Path) -> tuple[bool, str]:
    with tempfile.TemporaryDirectory() as d:
        w = Path(d)
        env = {**os.environ, "PYTHONPATH": str(root), "CALIBOPT_CACHE_DIR": str(w / ".cache0")}
        env["CALIBOPT_CACHE_DIR"] = os.environ.get("CALIBOPT_ATTACK_CACHE", env["CALIBOPT_CACHE_DIR"])
        case.setup(w)
        cmd = [python, "-m", "calibopt", *case.argv] if case.argv else [python, "-c", textwrap.dedent(case.code)]
        if case.signal_after:
            p = subprocess.Popen(cmd, cwd=w, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            time.sleep(case.signal_after)
            p.send_signal(signal.SIGINT)
            out, err = p.communicate(timeout=120)
            rc = p.returncode
        else:
            r = subprocess.run(cmd, cwd=w, env=env, capture_output=True, text=True, timeout=600)
            out, err, rc = r.stdout, r.stderr, r.returncode
        if "Traceback" in err:
            return False, "traceback: " + err.strip().splitlines()[-1][:120]
        ok, why = case.expect(rc, out, err, w)
        return ok, why


def _write(w: Path, name: str, text: str) -> None:
    (w / name).write_text(text)


def _light(w: Path, **change) -> None:
    _write(w, "light.yaml", _yaml({**LIGHT, **change}))


def _design(w: Path, name="design.json", **change) -> None:
    _light(w)
    _write(w, name, json.dumps({**DESIGN, **change}))


def _tel(w: Path) -> None:
    _light(w)
    code = ("import calibopt as co, pandas as pd; st = co.load_study('light.yaml'); t = co.simulate_telemetry(st)[0]; "
            "pd.DataFrame({'time_s': t.t_s, 'yaw_deg': t.psi_p_rad * 57.29577951308232, "
            "'roll_arcsec': t.eps_rad * 206264.80624709636, 'pitch_arcsec': t.mu_rad * 206264.80624709636})"
            ".to_csv('gs.csv', index=False)")
    subprocess.run([sys.executable, "-c", code], cwd=w, check=True, env={**os.environ, "PYTHONPATH": ROOT})


def _gyro_log(w: Path, stuck=False, factor=1.0) -> None:
    import numpy as np
    import pandas as pd

    rng = np.random.default_rng(1)
    n = 20000
    cols = {"t_s": np.arange(n) * 0.1}
    for a in ("wx", "wy", "wz"):
        v = rng.standard_normal(n) * 1e-4 + 1e-3
        cols[f"{a}_deg_s"] = (np.full(n, 1e-3) if stuck and a == "wy" else v) * factor
    pd.DataFrame(cols).to_csv(w / "gyro.csv", index=False, float_format="%.12g")


def error_exit(rc, out, err, w, code=None, says=None, absent=()):
    lines = err.strip().splitlines()
    if rc == 0 or (code is not None and rc != code):
        return False, f"exit {rc}"
    if not lines or not lines[-1].startswith("calibopt: error:"):
        return False, "no one-line error"
    if says and says not in lines[-1]:
        return False, f"error does not say {says!r}: {lines[-1][:100]}"
    for a in absent:
        if (w / a).exists():
            return False, f"{a} written"
    return True, lines[-1][:110]


def _e(code=None, says=None, absent=()):
    return lambda rc, out, err, w: error_exit(rc, out, err, w, code, says, absent)


def _unchanged(name, text):
    def check(rc, out, err, w):
        ok, why = error_exit(rc, out, err, w)
        same = (w / name).read_text() == text
        return ok and same, why if same else f"{name} changed"
    return check


def _api_ok(rc, out, err, w):
    return (rc == 0 and "OK" in out), (out.strip().splitlines() or [err.strip()[-100:]])[-1][:110]


CASES = [
    Case("telemetry mappings", "one signal twice in --columns", _tel,
         ["estimate", "gs.csv", "--config", "light.yaml", "--columns",
          "t_s=time_s,psi_p=yaw_deg,eps=roll_arcsec,mu=roll_arcsec", "--json", "e.json"], expect=_e(absent=["e.json"])),
    Case("noise-fit", "a stuck gyro axis", lambda w: _gyro_log(w, stuck=True),
         ["noise-fit", "gyro.csv", "--sensor", "gyro", "--yaml", "n.yaml"], expect=_e(absent=["n.yaml"])),
    Case("noise-fit", "values scaled by 1e-300", lambda w: _gyro_log(w, factor=1e-300),
         ["noise-fit", "gyro.csv", "--sensor", "gyro", "--yaml", "n.yaml"], expect=_e(absent=["n.yaml"])),
    Case("noise-fit", "values scaled by 1e300", lambda w: _gyro_log(w, factor=1e300),
         ["noise-fit", "gyro.csv", "--sensor", "gyro", "--yaml", "n.yaml"], expect=_e(absent=["n.yaml"])),
    Case("design files", "slew_rate_deg_sec", lambda w: _design(w, slew_rate_deg_sec=0.1),
         ["run", "light.yaml", "--design", "design.json", "--out", "o"], expect=_e(absent=["o"])),
    Case("design files", "slew_rate_rad_s", lambda w: _design(w, slew_rate_rad_s=0.001),
         ["run", "light.yaml", "--design", "design.json", "--out", "o"], expect=_e(absent=["o"])),
    Case("design files", "per-stop gains",
         lambda w: _design(w, stops=[{"yaw_deg": 0, "dwell_s": 300, "gains": {"k1": 0.1, "k2": 0.2, "k3": 0.1}},
                                     *DESIGN["stops"][1:]]),
         ["run", "light.yaml", "--design", "design.json", "--out", "o"], expect=_e(absent=["o"])),
    Case("design files", "a duplicated key",
         lambda w: (_light(w), _write(w, "design.json", json.dumps({"stops": DESIGN["stops"]})[:-1]
                                      + ', "slew_rate_deg_s": 1.0, "slew_rate_deg_s": 0.1}')),
         ["run", "light.yaml", "--design", "design.json", "--out", "o"], expect=_e(absent=["o"])),
    Case("design files", "gains k1 = k3 = 14.5", lambda w: _design(w, gains={"k1": 14.5, "k2": 0.2, "k3": 14.5}),
         ["run", "light.yaml", "--design", "design.json", "--out", "o"], expect=_e(absent=["o"])),
    Case("design files", "identify --design with gains 1e6", lambda w: _design(w, gains={"k1": 1e6, "k2": 1e6,
                                                                                        "k3": 1e6}),
         ["identify", "light.yaml", "--design", "design.json", "--json", "i.json"], expect=_e(absent=["i.json"])),
    Case("resources", "identify a design slewing at 1e-6 deg/s", lambda w: _design(w, slew_rate_deg_s=1e-6),
         ["identify", "light.yaml", "--design", "design.json", "--json", "i.json"], expect=_e(absent=["i.json"])),
    Case("output files", "maneuver --csv onto the study", lambda w: _design(w),
         ["maneuver", "design.json", "--csv", "light.yaml"], expect=_unchanged("light.yaml", _yaml(LIGHT))),
    Case("output files", "a planted symlink at the temporary name",
         lambda w: (_tel(w), _write(w, "victim.txt", "mine"), os.symlink(w / "victim.txt", w / ".e.json.tmp")),
         ["estimate", "gs.csv", "--config", "light.yaml", "--columns",
          "t_s=time_s,psi_p=yaw_deg,eps=roll_arcsec,mu=pitch_arcsec", "--json", "e.json"],
         expect=lambda rc, out, err, w: ((w / "victim.txt").read_text() == "mine" and rc == 0
                                         and not (w / "e.json").is_symlink(), f"exit {rc}")),
    Case("deletion", "cache clear and a user's .build-notes/",
         lambda w: ((w / "c").mkdir(), (w / "c" / ".build-notes").mkdir(), _write(w / "c" / ".build-notes", "n.txt",
                                                                                 "mine")),
         None, code="""
            import os, sys
            os.environ['CALIBOPT_CACHE_DIR'] = 'c'
            from calibopt.cli import main
            main(['cache', 'clear', '--yes'])
            print('OK' if os.path.exists('c/.build-notes/n.txt') else 'DELETED')""", expect=_api_ok),
    Case("deletion", "a symlinked output marker",
         lambda w: (_light(w), (w / "o").mkdir(), _write(w / "o", "keep.txt", "mine"),
                    _write(w, "list", "written by calibopt\nkeep.txt\n"), os.symlink(w / "list", w / "o" /
                                                                                      ".calibopt-output")),
         ["run", "light.yaml", "--out", "o"],
         expect=lambda rc, out, err, w: ((w / "o" / "keep.txt").exists(), f"exit {rc}, keep.txt "
                                         + ("kept" if (w / "o" / "keep.txt").exists() else "deleted"))),
    Case("angles", "stops_deg with 1e300", lambda w: _light(w, maneuver={"stops_deg": [0, 90, 1e300, 270],
                                                                         "dwell_s": 300}),
         ["run", "light.yaml", "--out", "o"], expect=_e(absent=["o"])),
    Case("orbits", "on-board rate 0.1 rad/s", lambda w: _light(w, gyrocompass={**LIGHT["gyrocompass"],
                                                                               "onboard_orbital_rate_rad_s": 0.1}),
         ["run", "light.yaml", "--out", "o"], expect=_e(absent=["o"])),
    Case("orbits", "altitude_km 1e-3 names the altitude", lambda w: _light(w, orbit={"altitude_km": 1e-3}),
         ["run", "light.yaml", "--out", "o"], expect=_e(says="orbit.altitude_km", absent=["o"])),
    Case("orbits", "altitude_km 1e9 names the altitude", lambda w: _light(w, orbit={"altitude_km": 1e9}),
         ["run", "light.yaml", "--out", "o"], expect=_e(says="orbit.altitude_km", absent=["o"])),
    Case("output files", "noise-fit --yaml /proc/n.yaml --plot p.png", lambda w: _gyro_log(w),
         ["noise-fit", "gyro.csv", "--sensor", "gyro", "--yaml", "/proc/n.yaml", "--plot", "p.png"],
         expect=_e(absent=["p.png"])),
    Case("range guards", "maneuver --dt 0", lambda w: _design(w),
         ["maneuver", "design.json", "--csv", "m.csv", "--dt", "0"],
         expect=lambda rc, out, err, w: (rc == 2 and not (w / "m.csv").exists(), f"exit {rc}")),
    Case("range guards", "seed 2^64", lambda w: _light(w, seed=2**64), ["run", "light.yaml", "--out", "o"],
         expect=_e(absent=["o"])),
    Case("API objects", "a Telemetry with a NaN", lambda w: None, None, code="""
            import numpy as np, calibopt as co
            from calibopt.telemetry import Telemetry
            try:
                Telemetry(np.arange(5.0), np.zeros(5), np.array([0, np.nan, 0, 0, 0]), np.zeros(5), np.zeros(5), 0, 1)
            except co.CalibOptError as e:
                print('OK', e)""", expect=_api_ok),
    Case("API objects", "replace(study, seed=-1 / dt_s=0 / passes=0)", _light, None, code="""
            from dataclasses import replace
            import calibopt as co
            st = co.load_study('light.yaml')
            n = 0
            for f in (lambda: replace(st, seed=-1), lambda: replace(st, simulation=replace(st.simulation, dt_s=0)),
                      lambda: replace(st, calibration=replace(st.calibration, passes=0))):
                try:
                    co.simulate_telemetry(f())
                except co.CalibOptError:
                    n += 1
            print('OK' if n == 3 else f'{n} of 3 refused')""", expect=_api_ok),
    Case("API objects", "Study.errors changed after the checks", _light, None, code="""
            import calibopt as co
            st = co.load_study('light.yaml')
            try:
                st.errors['gyro_drift_x_rad_s'] = 1.0
                print('CHANGED')
            except TypeError:
                print('OK')""", expect=_api_ok),
    Case("API objects", "numpy integers", _light, None, code="""
            import numpy as np, calibopt as co
            st = co.study_from_dict({**co.load_study('light.yaml').raw, 'seed': np.int64(3)})
            co.simulate_telemetry(st, np.int64(1))
            print('OK')""", expect=_api_ok),
    Case("late errors", "two consecutive stops at one yaw",
         lambda w: _light(w, maneuver={"stops_deg": [0, 90, 90, 180], "dwell_s": 300}),
         ["run", "light.yaml", "--out", "o"], expect=_e(absent=["o"])),
    Case("silent overrides", "run --design drops calibration.window_s",
         lambda w: (_light(w, calibration={**LIGHT["calibration"], "window_s": 250.0}),
                    _write(w, "design.json", json.dumps({**DESIGN, "total_time_s": 1370.0, "stops": [
                        {"yaw_deg": 0, "dwell_s": 300}, {"yaw_deg": 90, "dwell_s": 200},
                        {"yaw_deg": 180, "dwell_s": 300}, {"yaw_deg": 270, "dwell_s": 300}]}))),
         ["run", "light.yaml", "--design", "design.json", "--out", "o"],
         expect=lambda rc, out, err, w: (rc == 0 and "window_s 250 s" in err, f"exit {rc}")),
    Case("signals", "Ctrl-C during a run", _light, ["run", "light.yaml", "--out", "o"], signal_after=4.0,
         expect=lambda rc, out, err, w: (rc == 130 and len(err.strip().splitlines()) <= 1 and not (w / "o").exists(),
                                         f"exit {rc}: {err.strip()[-80:]}")),
]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--python", default=sys.executable)
    ap.add_argument("--root", default=str(Path(__file__).resolve().parents[1]))
    ap.add_argument("--area", default="", help="run only the cases of this area")
    a = ap.parse_args(argv)
    global ROOT
    ROOT = a.root
    areas: dict[str, list[int]] = {}
    cases = [c for c in CASES if not a.area or c.area == a.area]
    for c in cases:
        try:
            ok, why = run_case(c, a.python, Path(a.root))
        except Exception as exc:  # noqa: BLE001 - a harness failure is a broken case
            ok, why = False, f"harness: {type(exc).__name__}: {exc}"
        areas.setdefault(c.area, [0, 0])[0 if ok else 1] += 1
        print(f"{'held  ' if ok else 'BROKEN'} {c.area}: {c.name}: {why}", flush=True)
    held = sum(v[0] for v in areas.values())
    print(f"\n{held} of {len(cases)} held; " + "; ".join(f"{k} {v[0]}/{sum(v)}" for k, v in areas.items()))
    return 0


ROOT = str(Path(__file__).resolve().parents[1])

if __name__ == "__main__":
    raise SystemExit(main())
