"""calibopt's estimator on telemetry from an independent simulator (tests/independent_sim.py), case by case.

Every case flies ``--draws`` spacecraft whose errors are drawn from the priors of
``studies/realistic_leo.yaml`` (EHS biases 0.1 deg, misalignment 30", drifts 0.05 deg/h, 1 sigma) with its
noise (EHS white 0.02 deg + Gauss-Markov 0.01 deg / 300 s, gyro ARW 0.002 deg/sqrt(h)) through the
four-position maneuver of 3300 s, and estimates each telemetry with the matching config (lsq, default
``slews: auto``) and with the four-position method. Printed per case and combination: RMS error, bias
(mean error) and RMS of error / sigma (lsq), and the share of draws whose fit failed. The "wrong config"
cases estimate with a config that does not match the spacecraft: they should fail (exit 4), not answer.

    python benchmarks/validate_independent.py [--draws 40] [--cases a,b] [--json OUT]
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import independent_sim as ind  # noqa: E402

import calibopt as co  # noqa: E402
from calibopt.calibration import true_corrections  # noqa: E402
from calibopt.model.names import COMBO_KEYS  # noqa: E402
from calibopt.telemetry import Telemetry  # noqa: E402

DEG, ARCSEC, DEG_H = math.pi / 180, math.pi / 180 / 3600, math.pi / 180 / 3600
W0 = 1.1068e-3
NOISE = {"ehs_sample_period_s": 1.0, "ehs_white_deg": 0.02, "ehs_markov_deg": 0.01, "ehs_markov_time_s": 300.0,
         "gyro_arw_deg_sqrt_h": 0.002}
ECC_ELEMENTS = {"argument_of_perigee_deg": 30.0, "mean_anomaly_at_t0_deg": 45.0}
SO = {"mode": "second_order", "natural_frequency_rad_s": 0.2, "damping": 0.7}
SO_ROUGH = {"mode": "second_order", "natural_frequency_rad_s": 0.3, "damping": 0.5}
SF_PPM = (200.0, -200.0, 200.0)
#: The J2 cases' orbit: circular 500 km, 51.6 deg, RAAN 0.3 rad, argument of latitude 0.7 rad at t = 0
J2_ORBIT = {"altitude_km": 500.0, "inclination_deg": 51.6, "raan_rad": 0.3, "argument_of_latitude_at_t0_rad": 0.7}
N_500 = math.sqrt(398600.4418 / (6378.137 + 500.0) ** 3)

#: key: (label, spacecraft options, config changes, expected outcome)
CASES = {
    "ideal": ("ideal", {}, {}, "ok"),
    "so-known": ("second-order loop, known", {"loop": "second_order"}, {"stabilisation": SO}, "ok"),
    "so-fitted": ("second-order loop, spec 50 % off (wn 0.3, zeta 0.5), fitted",
                  {"loop": "second_order"}, {"stabilisation": SO_ROUGH, "fit_stabilisation": True}, "ok"),
    "sf-prior": ("scale factors +-200 ppm (fixed), prior given", {"scale_ppm": SF_PPM}, {"scale_prior_ppm": 200.0},
                 "ok"),
    "sf-random": ("scale factors drawn from the prior (200 ppm), prior given", {"scale_random_ppm": 200.0},
                  {"scale_prior_ppm": 200.0}, "ok"),
    "sf-none": ("scale factors 200 ppm, no prior", {"scale_ppm": SF_PPM}, {}, "ok"),
    "e001-const": ("e = 0.001, constant on-board rate", {"e": 0.001}, {"e": 0.001}, "ok"),
    "e001-nav": ("e = 0.001, navigation rate", {"e": 0.001, "nav": True}, {"e": 0.001, "nav": True}, "ok"),
    "e01-const": ("e = 0.01, constant on-board rate", {"e": 0.01}, {"e": 0.01}, "ok"),
    "e01-nav": ("e = 0.01, navigation rate", {"e": 0.01, "nav": True}, {"e": 0.01, "nav": True}, "ok"),
    "wrong-ecc": ("wrong config: e = 0.01 flown, circular config", {"e": 0.01}, {}, "failed"),
    # the real Earth: 500 km, 51.6 deg, J2 in inertial axes; what the flight software knows and how it keeps its frame
    "j2-const": ("J2, on-board rate constant (mean motion)", {"j2": True}, {"j2": True}, "ok"),
    "j2-nav": ("J2, on-board navigation rate |r x v|/r^2", {"j2": True, "rate": "navigation"},
               {"j2": True, "rate": "navigation"}, "ok"),
    "j2-navvec": ("J2, on-board navigation_vector", {"j2": True, "rate": "navigation_vector"},
                  {"j2": True, "rate": "navigation_vector"}, "ok"),
    "j2-so-small": ("J2, second-order loop, small-angle kinematics, constant rate",
                    {"j2": True, "loop": "second_order"}, {"j2": True, "stabilisation": SO}, "ok"),
    "j2-so-rot": ("J2, second-order loop, rotation kinematics, constant rate",
                  {"j2": True, "loop": "second_order", "kin": "rotation"},
                  {"j2": True, "stabilisation": SO, "kin": "rotation"}, "ok"),
    "j2-so-rot-navvec": ("J2, second-order loop, rotation kinematics, navigation_vector",
                         {"j2": True, "loop": "second_order", "kin": "rotation", "rate": "navigation_vector"},
                         {"j2": True, "stabilisation": SO, "kin": "rotation", "rate": "navigation_vector"}, "ok"),
    "wrong-j2": ("wrong config: J2 flown, point-mass config", {"j2": True}, {"pm500": True}, "either"),
    "wrong-so": ("wrong config: second-order loop flown, ideal config", {"loop": "second_order"}, {}, "either"),
}


def _config(c: dict) -> dict:
    orbit = {"w0_rad_s": W0}
    if c.get("e"):
        orbit.update(eccentricity=c["e"], **ECC_ELEMENTS)
    if c.get("j2"):
        orbit = dict(J2_ORBIT)
    if c.get("pm500"):
        orbit = {"altitude_km": 500.0}
    gc = {"gains": {"k1": 0.03, "k2": 0.2, "k3": 0.03},
          "onboard_orbital_rate_mode": c.get("rate", "navigation" if c.get("nav") else "constant"),
          "onboard_kinematics": c.get("kin", "small_angle")}
    if "stabilisation" in c:
        gc["stabilisation"] = c["stabilisation"]
    d = {"orbit": orbit, "gyrocompass": gc, "noise": dict(NOISE),
         "maneuver": {"stops_deg": [0, 90, 180, 270], "dwell_s": 757.5, "slew_rate_deg_s": 1.0},
         "calibration": {"window_s": 300.0}}
    d["estimation"] = {}
    if "scale_prior_ppm" in c:
        d["estimation"]["gyro_scale_factor_ppm"] = c["scale_prior_ppm"]
    if c.get("fit_stabilisation"):
        d["estimation"]["fit_stabilisation"] = True
    return d


def _draws(n: int, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {"ehs_bias": rng.normal(0, 0.1 * DEG, (n, 2)), "misalignment": rng.normal(0, 30 * ARCSEC, (n, 3)),
            "drift": rng.normal(0, 0.05 * DEG_H, (n, 3))}


def run_case(name: str, n: int, seed: int) -> dict:
    label, sc_opts, cfg, expect = CASES[name]
    t0 = time.perf_counter()
    errs = _draws(n, seed)
    if "scale_random_ppm" in sc_opts:
        scale = np.random.default_rng(seed + 7).normal(0, sc_opts["scale_random_ppm"] * 1e-6, (n, 3))
    else:
        scale = np.tile(np.array(sc_opts.get("scale_ppm", (0, 0, 0))) * 1e-6, (n, 1))
    j2_orbit = sc_opts.get("j2", False)
    sc = ind.Spacecraft(
        n=n, mean_motion_rad_s=N_500 if j2_orbit else W0, eccentricity=sc_opts.get("e", 0.0),
        argument_of_perigee_rad=0.0 if j2_orbit else math.radians(30.0),
        mean_anomaly_rad=0.7 if j2_orbit else math.radians(45.0),
        j2=j2_orbit, inclination_rad=math.radians(51.6) if j2_orbit else 0.0, raan_rad=0.3 if j2_orbit else 0.0,
        onboard_rate=sc_opts.get("rate", ""), kinematics=sc_opts.get("kin", "small_angle"),
        onboard_navigation=sc_opts.get("nav", False), loop=sc_opts.get("loop", "ideal"),
        scale=scale,
        ehs_white_rad=0.02 * DEG, ehs_gm_rad=0.01 * DEG, ehs_gm_time_s=300.0,
        arw_rad_sqrt_s=0.002 * DEG / 60.0, seed=seed + 1, **errs)
    t, psi, eps, mu, lam = ind.fly(sc, [0, math.pi / 2, math.pi, 1.5 * math.pi], [757.5] * 4, DEG)
    t_sim = time.perf_counter() - t0
    st = co.study_from_dict(_config(cfg), need_maneuver=False)
    rows = {"lsq": [], "four-position": []}
    z, failed, messages = [], 0, {}
    for i in range(n):
        truth = true_corrections({"ehs_mount_x_rad": 0.0, "ehs_mount_z_rad": 0.0,
            "ehs_bias_roll_rad": errs["ehs_bias"][i, 0], "ehs_bias_pitch_rad": errs["ehs_bias"][i, 1],
            **{f"gyro_misalignment_{a}_rad": errs["misalignment"][i, j] for j, a in enumerate("xyz")},
            **{f"gyro_drift_{a}_rad_s": errs["drift"][i, j] for j, a in enumerate("xyz")}})
        tel = Telemetry(t, psi, eps[i], mu[i], lam[i], 0, True)
        r = co.estimate(tel, st, "lsq")
        if r["status"] != "ok":
            failed += 1
            messages[r["message"][:90]] = messages.get(r["message"][:90], 0) + 1
        else:
            e = [r["corrections"][k] - truth[k] for k in COMBO_KEYS]
            rows["lsq"].append(e)
            z.append([x / r["sigma"][k] for x, k in zip(e, COMBO_KEYS)])
        f = co.estimate(tel, st, "four-position")
        rows["four-position"].append([f["corrections"][k] - truth[k] for k in COMBO_KEYS])
    unit = np.array([ARCSEC, ARCSEC, DEG_H, DEG_H, DEG_H])
    out = {"case": name, "label": label, "draws": n, "expected": expect, "failed_fits": failed,
           "failure_messages": messages,
           "simulate_s": t_sim, "total_s": time.perf_counter() - t0}
    for m, v in rows.items():
        if v:
            a = np.array(v) / unit
            out[m] = {"rms": dict(zip(COMBO_KEYS, np.sqrt((a**2).mean(0)).tolist())),
                      "bias": dict(zip(COMBO_KEYS, a.mean(0).tolist())),
                      "bias_standard_error": dict(zip(COMBO_KEYS, (a.std(0, ddof=1) / math.sqrt(len(a))).tolist()))
                      if len(a) > 1 else None}
    if z:
        zz = np.array(z)
        out["lsq"]["rms_z"] = dict(zip(COMBO_KEYS, np.sqrt((zz**2).mean(0)).tolist()))
    return out


def _print(r: dict) -> None:
    short = ["roll\"", "pitch\"", "Dx°/h", "Dy°/h", "Dz°/h"]
    print(f"\n## {r['label']} ({r['draws']} draws, {r['failed_fits']} lsq fits failed; expected {r['expected']}; "
          f"{r['total_s']:.0f} s)")
    for msg, k in r["failure_messages"].items():
        print(f"   failed x{k}: {msg}...")
    print("| method | quantity | " + " | ".join(short) + " |")
    print("|---|---|" + "---|" * 5)
    for m in ("lsq", "four-position"):
        if m not in r:
            continue
        for q in ("rms", "bias", "rms_z"):
            if q in r[m] and r[m][q] is not None:
                v = r[m][q]
                fmt = "{:.2f}" if q == "rms_z" else "{:.4g}"
                print(f"| {m} | {q} | " + " | ".join(fmt.format(v[k]) for k in COMBO_KEYS) + " |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--draws", type=int, default=40)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--cases", default="", help="comma-separated case names (default: all)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    names = [c.strip() for c in a.cases.split(",") if c.strip()] or list(CASES)
    unknown = [c for c in names if c not in CASES]
    if unknown:
        ap.error(f"unknown case(s) {unknown}; cases: {list(CASES)}")
    with ProcessPoolExecutor(a.workers) as ex:
        # a case's seeds by its place in CASES: the same draws whichever cases run with it
        seeds = [a.seed + 17 * list(CASES).index(name) for name in names]
        results = list(ex.map(run_case, names, [a.draws] * len(names), seeds))
    for r in results:
        _print(r)
    if a.json:
        Path(a.json).write_text(json.dumps(copy.deepcopy(results), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
