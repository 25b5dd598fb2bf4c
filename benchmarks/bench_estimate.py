"""Estimation benchmark: lsq against the four-position method on the same noisy telemetry, the
calibration of the reported sigmas, and the estimator's run time for one hour of 10 Hz telemetry.

    python benchmarks/bench_estimate.py [--quick] [--draws N] [--json OUT]

Monte Carlo: the paper's four stops at 0/90/180/270 deg filling 3300 s with 1 deg/s slews,
Earth-sensor white noise 0.02 deg per 1 s sample plus Gauss-Markov 0.01 deg (300 s),
gyro angle random walk 0.002 deg/sqrt(h) (the reference case of docs/design.md), and the
same without the Gauss-Markov term. Instrument errors are drawn per flight (EHS biases
0.1 deg, drifts 0.05 deg/h, misalignment 30 arcsec; 1 sigma); every flight is estimated by
lsq and by eq. (14) at several averaging windows (the best window is reported, to be fair).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from calibopt.calibration import simulate_telemetry, true_corrections
from calibopt.config import study_from_dict
from calibopt.estimation.four_position import estimate_four_position
from calibopt.estimation.lsq import estimate_lsq
from calibopt.model.gyrocompass import PARAM_INDEX
from calibopt.parallel import single_core
from calibopt.units import ARCSEC, DEG, DEG_PER_H

KEYS = ("ehs_roll_rad", "ehs_pitch_rad", "gyro_drift_x_rad_s", "gyro_drift_y_rad_s", "gyro_drift_z_rad_s")
NOISE = {"ehs_sample_period_s": 1.0, "ehs_white_deg": 0.02, "ehs_markov_deg": 0.01, "ehs_markov_time_s": 300.0,
         "gyro_arw_deg_sqrt_h": 0.002}
DWELL_S = (3300.0 - 3 * 90.0) / 4  # four stops and three 90 deg slews at 1 deg/s fill 3300 s
WINDOWS_S = (150.0, 300.0, 450.0, 600.0, DWELL_S)


#: The real-Earth variant of the fit times: circular 500 km at 51.6 deg with J2 (the orbital frame also turns about
#: the local vertical, up to 0.31 deg/h)
J2_ORBIT = {"altitude_km": 500.0, "inclination_deg": 51.6, "raan_deg": 30.0, "argument_of_latitude_at_t0_deg": 40.0}


def study(noise: dict, dwell_s: float = DWELL_S, stops=(0, 90, 180, 270), dt_s: float = 0.2, orbit=None):
    return study_from_dict({
        "name": "bench", "seed": 2026, "orbit": orbit or {"w0_rad_s": 1.1068e-3},
        "gyrocompass": {"gains": {"k1": 0.03, "k2": 0.2, "k3": 0.03}},
        "maneuver": {"stops_deg": list(stops), "dwell_s": dwell_s, "slew_rate_deg_s": 1.0},
        "noise": noise, "simulation": {"dt_s": dt_s},
    })


def draw_params(st, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    p = np.tile(np.array(st.params()), (n, 1))
    for name, sig in (("ehs_bias_roll_rad", 0.1 * DEG), ("ehs_bias_pitch_rad", 0.1 * DEG),
                      *((f"gyro_misalignment_{a}_rad", 30 * ARCSEC) for a in "xyz"),
                      *((f"gyro_drift_{a}_rad_s", 0.05 * DEG_PER_H) for a in "xyz")):
        p[:, PARAM_INDEX[name]] = sig * rng.standard_normal(n)
    return p


def monte_carlo(noise: dict, n: int, seed: int) -> dict:
    st = study(noise)
    params = draw_params(st, n, seed)
    t0 = time.perf_counter()
    tels = simulate_telemetry(st, n_draws=n, seed=seed, params=params)
    t_sim = time.perf_counter() - t0
    err_l, cov_l, err_f, used = [], [], {w: [] for w in WINDOWS_S}, []
    t_est = 0.0
    for i, tel in enumerate(tels):
        errors = {name: params[i, PARAM_INDEX[name]] for name in PARAM_INDEX if name in st.errors}
        truth = true_corrections(errors)
        t1 = time.perf_counter()
        e = estimate_lsq(tel, st, analysis=False)
        t_est += time.perf_counter() - t1
        err_l.append([e["corrections"][k] - truth[k] for k in KEYS])
        used.append(e["slews"]["used"])
        cov_l.append(e["covariance"]["matrix"])
        for w in WINDOWS_S:
            f = estimate_four_position(tel, replace(st.estimation_spec(), window_s=w))
            err_f[w].append([f["corrections"][k] - truth[k] for k in KEYS])
    err_l, cov_l = np.array(err_l), np.array(cov_l)
    rms_l = np.sqrt((err_l**2).mean(axis=0))
    rms_f = {w: np.sqrt((np.array(v) ** 2).mean(axis=0)) for w, v in err_f.items()}
    best_w = {k: min(WINDOWS_S, key=lambda w: rms_f[w][j]) for j, k in enumerate(KEYS)}
    rms_fb = np.array([rms_f[best_w[k]][j] for j, k in enumerate(KEYS)])
    sig_rep = np.sqrt(np.diag(cov_l.mean(axis=0)))
    sig_emp = err_l.std(axis=0, ddof=1)
    return {
        "n_draws": n, "seed": seed, "noise": noise, "dwell_s": DWELL_S,
        "rms_lsq": dict(zip(KEYS, rms_l.tolist())),
        "rms_four_position_best_window": dict(zip(KEYS, rms_fb.tolist())),
        "four_position_best_window_s": best_w,
        "ratio_four_position_over_lsq": dict(zip(KEYS, (rms_fb / rms_l).tolist())),
        "sigma_reported": dict(zip(KEYS, sig_rep.tolist())),
        "sigma_empirical_over_reported": dict(zip(KEYS, (sig_emp / sig_rep).tolist())),
        "bias_over_standard_error": dict(zip(KEYS, (err_l.mean(axis=0) / (sig_rep / np.sqrt(n))).tolist())),
        "simulation_s": t_sim, "lsq_s_per_flight": t_est / n,
        "n_slew_model_kept": int(sum(u == "model" for u in used)),
    }


def timing_10hz_hour() -> dict:
    """One hour of 10 Hz telemetry (36,000 rows; loop and EHS sample period 0.1 s)."""
    noise = {"ehs_sample_period_s": 0.1, "ehs_white_deg": 0.02, "ehs_markov_deg": 0.01,
             "ehs_markov_time_s": 300.0, "gyro_arw_deg_sqrt_h": 0.002}
    st = study(noise, dwell_s=(3600.0 - 270.0) / 4, dt_s=0.1)
    params = draw_params(st, 1, 5)
    tel = simulate_telemetry(st, params=params)[0]
    estimate_lsq(tel, st)  # warm: compiles once per cache
    out = {"n_rows": int(tel.t_s.size)}
    for ident in (False, True):
        t0 = time.perf_counter()
        e = estimate_lsq(tel, st, analysis=ident)
        out["with_identifiability_s" if ident else "lsq_s"] = time.perf_counter() - t0
    out["gauss_newton_iterations"] = len(e["iterations"])
    out["slews_used"] = e["slews"]["used"]
    # the modelled fit alone (estimation.slews: model), without the stop-only fits that test it
    model_only = replace(st, estimation=replace(st.estimation, slews="model"))
    t0 = time.perf_counter()
    estimate_lsq(tel, model_only, analysis=False)
    out["lsq_slews_model_s"] = time.perf_counter() - t0
    return out


def _best_ms(fn, repeat: int) -> float:
    """The fastest of ``repeat`` runs [ms] (after one warm-up run: compiled code loaded)."""
    fn()
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best * 1e3


def fit_times_ms(repeat: int = 3) -> dict:
    """Issue 12's fit times [ms]: one hour of 10 Hz telemetry, slews modelled and the default ``auto``; the
    realistic_leo maneuver (3300 s, 1 Hz), slews modelled. Targets (2 cores): 150, 400 and 30 ms."""
    noise10 = {**NOISE, "ehs_sample_period_s": 0.1}
    st10 = study(noise10, dwell_s=(3600.0 - 270.0) / 4, dt_s=0.1)
    tel10 = simulate_telemetry(st10, params=draw_params(st10, 1, 5))[0]
    model10 = replace(st10, estimation=replace(st10.estimation, slews="model"))
    st1 = study(NOISE)
    tel1 = simulate_telemetry(st1, params=draw_params(st1, 1, 6))[0]
    model1 = replace(st1, estimation=replace(st1.estimation, slews="model"))
    out = {
        "hour_10hz_model": _best_ms(lambda: estimate_lsq(tel10, model10, analysis=False), repeat),
        "hour_10hz_auto": _best_ms(lambda: estimate_lsq(tel10, st10, analysis=False), repeat),
        "leo_1hz_model": _best_ms(lambda: estimate_lsq(tel1, model1, analysis=False), repeat),
        "leo_1hz_n_samples": int(tel1.t_s.size),
    }
    if J2_FIT_TIMES:
        stj = study(NOISE, orbit=J2_ORBIT)
        telj = simulate_telemetry(stj, params=draw_params(stj, 1, 6))[0]
        modelj = replace(stj, estimation=replace(stj.estimation, slews="model"))
        out["leo_1hz_model_j2"] = _best_ms(lambda: estimate_lsq(telj, modelj, analysis=False), repeat)
        out["leo_1hz_model_j2_over_point_mass"] = out["leo_1hz_model_j2"] / out["leo_1hz_model"]
    return out


#: Time the J2 orbit too (off only to time a release without it against this one: the same call)
J2_FIT_TIMES = True

SECOND_ORDER_STUDY = Path(__file__).resolve().parents[1] / "studies" / "second_order_leo.yaml"


def fit_times_second_order(repeat: int = 3) -> dict:
    """One fit of the second_order_leo study's four-position telemetry (550 km, a second-order attitude loop 0.15
    rad/s / 0.8, 2 Hz EHS with Gauss-Markov, ARW and bias instability: 7200 samples of the finite loop's 10 states),
    slews modelled and stops only (``reset``) [ms, best of ``repeat``], with its Gauss-Newton iterations and the
    samples per second. Issue 27: within 2x of the ideal loop's time per sample."""
    import yaml

    st = study_from_dict(yaml.safe_load(SECOND_ORDER_STUDY.read_text()))
    tel = simulate_telemetry(st, params=draw_params(st, 1, 8))[0]
    out = {}
    for slews in ("model", "reset"):
        sp = replace(st, estimation=replace(st.estimation, slews=slews))
        out[f"second_order_2hz_{slews}"] = _best_ms(lambda sp=sp: estimate_lsq(tel, sp, analysis=False), repeat)
        out[f"second_order_2hz_{slews}_iterations"] = len(estimate_lsq(tel, sp, analysis=False)["iterations"])
    out["second_order_2hz_n_samples"] = int(tel.t_s.size)
    return out


def lockstep_fit_ms(repeat: int = 3, lanes: int = 8) -> dict:
    """Per-fit time [ms, best of ``repeat``] of ``lanes`` Monte Carlo draws of one program: each fitted alone
    (``estimate_lsq``), and in lockstep (``estimate_lsq_many``: their trajectories one per SIMD lane), on the
    realistic_leo-like 1 Hz maneuver (slews modelled) and on second_order_leo (modelled and stops only); with the
    largest relative difference of the estimates between the two (issue 27: 1e-9)."""
    import yaml

    from calibopt.estimation.lsq import estimate_lsq_many

    st1 = study(NOISE)
    cases = {"leo_1hz_model": (st1, replace(st1, estimation=replace(st1.estimation, slews="model")))}
    so = study_from_dict(yaml.safe_load(SECOND_ORDER_STUDY.read_text()))
    for slews in ("model", "reset"):
        cases[f"second_order_2hz_{slews}"] = (so, replace(so, estimation=replace(so.estimation, slews=slews)))
    out = {}
    for name, (st, sp) in cases.items():
        tels = simulate_telemetry(st, n_draws=lanes, params=draw_params(st, lanes, 9), seed=9)
        alone = [estimate_lsq(t, sp, analysis=False) for t in tels]
        together = estimate_lsq_many(tels, sp)
        rel = max(abs(b["corrections"][k] - a["corrections"][k]) / abs(a["corrections"][k])
                  for a, b in zip(alone, together) for k in a["corrections"])
        t_alone = _best_ms(lambda tels=tels, sp=sp: [estimate_lsq(t, sp, analysis=False) for t in tels], repeat) / lanes
        t_lock = _best_ms(lambda tels=tels, sp=sp: estimate_lsq_many(tels, sp), repeat) / lanes
        out[name] = {"alone_ms": t_alone, "lockstep_ms": t_lock, "speedup": t_alone / t_lock,
                     "max_rel_difference": rel, "fits": lanes}
    return out


def fit_times_all(repeat: int = 3) -> dict:
    """:func:`fit_times_ms` and :func:`fit_times_second_order` (what the previous release is timed on too)."""
    return {**fit_times_ms(repeat), **fit_times_second_order(repeat)}


def peak_rss_mb(n_rows: int) -> dict:
    """Peak resident memory [MB] of ``calibopt estimate`` (a fresh process, default options) on ``n_rows`` rows of
    10 Hz telemetry of the four-position maneuver, and its run time. Target for 1e6 rows: 600 MB."""
    import resource
    import subprocess
    import tempfile
    from pathlib import Path

    import pandas as pd
    import yaml

    dwell = (n_rows / 10.0 - 270.0) / 4
    noise10 = {**NOISE, "ehs_sample_period_s": 0.1}
    st = study(noise10, dwell_s=dwell, dt_s=0.1)
    tel = simulate_telemetry(st, params=draw_params(st, 1, 7))[0]
    with tempfile.TemporaryDirectory() as d:
        csv = Path(d) / "tel.csv"
        pd.DataFrame({"t_s": tel.t_s, "psi_p_rad": tel.psi_p_rad, "eps_rad": tel.eps_rad, "mu_rad": tel.mu_rad,
                      "lam_rad": tel.lam_rad}).to_csv(csv, index=False, float_format="%.17g")
        cfg = Path(d) / "cfg.yaml"
        cfg.write_text(yaml.safe_dump({"orbit": {"w0_rad_s": 1.1068e-3},
                                       "gyrocompass": {"gains": {"k1": 0.03, "k2": 0.2, "k3": 0.03}},
                                       "noise": noise10, "simulation": {"dt_s": 0.1}}))
        before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "calibopt", "estimate", str(csv), "--config", str(cfg),
                               "--json", str(Path(d) / "est.json")], capture_output=True, text=True)
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return {"n_rows": int(tel.t_s.size), "peak_rss_mb": max(after, before) / 1024.0, "estimate_s": wall,
            "exit_code": proc.returncode, "stderr_last": (proc.stderr.strip().splitlines() or [""])[-1][:200]}


def _fmt(key: str, v: float) -> str:
    return f"{v / DEG_PER_H:9.5f} deg/h" if key.endswith("_rad_s") else f"{v / ARCSEC:9.3f} arcsec"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="40 draws, for CI")
    ap.add_argument("--draws", type=int, default=None)
    ap.add_argument("--json", help="write the numbers here")
    ap.add_argument("--no-previous", action="store_true", help="do not time the previous release in this run")
    ap.add_argument("--rss-rows", type=int, default=None,
                    help="rows of the peak-memory run of calibopt estimate (default 1e6; 1e5 with --quick)")
    a = ap.parse_args(argv)
    n = a.draws or (40 if a.quick else 200)
    result = {"machine": {"python": sys.version.split()[0], "platform": platform.platform(),
                          "cpus": os.cpu_count()}}
    for label, noise in (("realistic", NOISE),
                         ("no_gauss_markov", {k: v for k, v in NOISE.items() if not k.startswith("ehs_markov")})):
        r = monte_carlo(noise, n, 2026)
        result[label] = r
        print(f"\n== {label}: {n} flights, 4 stops x {DWELL_S:.1f} s (3300 s) ==")
        print(f"{'combination':22s} {'lsq RMS':>18s} {'4-pos RMS (best w)':>20s} {'ratio':>7s} "
              f"{'emp/rep sigma':>13s}")
        for k in KEYS:
            print(f"{k:22s} {_fmt(k, r['rms_lsq'][k]):>18s} {_fmt(k, r['rms_four_position_best_window'][k]):>20s} "
                  f"{r['ratio_four_position_over_lsq'][k]:7.1f} {r['sigma_empirical_over_reported'][k]:13.3f}")
        print(f"simulation {r['simulation_s']:.2f} s for {n} flights; lsq {r['lsq_s_per_flight'] * 1e3:.0f} ms "
              f"per flight; auto kept the slew model in {r['n_slew_model_kept']}/{n} (else the stops only)")
    t = timing_10hz_hour()
    result["timing_10hz_1h"] = t
    # in a fresh interpreter, as the previous release is timed below (this process has run the Monte Carlo)
    from previous_release import run_fresh

    fm = run_fresh("bench_estimate", "fit_times_all") or fit_times_all()
    result["fit_ms"] = fm
    targets = {"hour_10hz_model": 150.0, "hour_10hz_auto": 400.0, "leo_1hz_model": 30.0}
    print("\nfit times (best of 3): " + ", ".join(f"{k} {v:.0f} ms (target {targets[k]:.0f}, x{v / targets[k]:.1f})"
                                                for k, v in fm.items() if k in targets))
    per_sample = {k: fm[f"second_order_2hz_{k}"] / fm["second_order_2hz_n_samples"] for k in ("model", "reset")}
    ideal = fm["leo_1hz_model"] / fm["leo_1hz_n_samples"]
    print(f"second-order loop, 2 Hz ({fm['second_order_2hz_n_samples']} samples): slews modelled "
          f"{fm['second_order_2hz_model']:.0f} ms ({fm['second_order_2hz_model_iterations']} iterations), stops only "
          f"{fm['second_order_2hz_reset']:.0f} ms ({fm['second_order_2hz_reset_iterations']} iterations); per sample "
          f"x{per_sample['model'] / ideal:.2f} the ideal loop's (target <= 2)")
    result["fit_ms_second_order_per_sample_over_ideal"] = per_sample["model"] / ideal
    with single_core():
        ls = lockstep_fit_ms()
    result["fit_ms_lockstep"] = ls
    print("8 draws of one program, one core, per fit alone / in lockstep (trajectories one per SIMD lane): "
          + ", ".join(
        f"{k} {v['alone_ms']:.0f} / {v['lockstep_ms']:.0f} ms (x{v['speedup']:.2f}, estimates equal to "
        f"{v['max_rel_difference']:.1g})" for k, v in ls.items()))
    if not a.no_previous:
        from previous_release import PREVIOUS_RELEASE, run_in_previous

        prev = run_in_previous("bench_estimate", "fit_times_all")
        if prev is not None:
            result["fit_ms_previous_release"] = {"revision": PREVIOUS_RELEASE, **prev}
            print(f"previous release ({PREVIOUS_RELEASE}), same run: " + ", ".join(
                f"{k} {prev[k]:.0f} ms (now x{fm[k] / prev[k]:.2f})" for k in fm
                if k in prev and not k.endswith(("_iterations", "_n_samples", "_over_point_mass"))))
    if "leo_1hz_model_j2" in fm:
        print(f"J2 orbit (500 km, 51.6 deg): leo_1hz_model {fm['leo_1hz_model_j2']:.0f} ms, "
              f"x{fm['leo_1hz_model_j2_over_point_mass']:.2f} the point-mass orbit's")
    rows = a.rss_rows or (100_000 if a.quick else 1_000_000)
    rss = peak_rss_mb(rows)
    key = "peak_rss_mb_1e6_rows" if rows == 1_000_000 else f"peak_rss_mb_{rows}_rows"
    result[key] = rss["peak_rss_mb"]
    result["peak_rss_run"] = rss
    print(f"calibopt estimate on {rss['n_rows']} rows: peak RSS {rss['peak_rss_mb']:.0f} MB (target 600 MB for 1e6 "
          f"rows), {rss['estimate_s']:.1f} s, exit {rss['exit_code']} {rss['stderr_last']}")
    print(f"\none hour of 10 Hz telemetry ({t['n_rows']} rows): lsq {t['lsq_s']:.2f} s "
          f"({t['gauss_newton_iterations']} Gauss-Newton iterations), with identifiability "
          f"{t['with_identifiability_s']:.2f} s; slews {t['slews_used']} (auto: the modelled fit, one "
          "scale-factor probe step, two stops-only fits); the modelled fit "
          f"alone {t['lsq_slews_model_s']:.2f} s")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(result, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
