"""Slews that start and end between samples: the program's boundaries at any time, simulated, found from the
samples or from a command table, and estimated (the RK4 steps that hold a boundary moment matched)."""

import math
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import calibopt as co
from calibopt.calibration import true_corrections
from calibopt.cli import main
from calibopt.errors import TelemetryError
from calibopt.estimation import grid as grid_mod
from calibopt.estimation.grid import program_knots, with_program
from calibopt.model.gyrocompass import PARAM_INDEX, PARAM_NAMES
from calibopt.model.names import COMBO_KEYS
from calibopt.sim.program import Stop, YawProgram, knot_yaw, rk4_yaw_input
from calibopt.sim.reference import solve_ivp_segments
from calibopt.sim.simulator import Simulator, initial_state
from calibopt.telemetry import Telemetry
from calibopt.units import ARCSEC, DEG

sys.path.insert(0, str(Path(__file__).parent))
import independent_sim as ind  # noqa: E402

W0 = 1.1068e-3
#: the realistic_leo optimised maneuver of the report that found the defect (its slews last 148.3, 91.7, 120 s)
STOPS_DEG = (-115.7, 32.6, 124.3, 244.3)
DWELLS_S = (698.0, 980.0, 1201.0, 60.0)


def _params(stab: str) -> np.ndarray:
    p = np.zeros(len(PARAM_NAMES))
    for k, v in {"k1_1_s": 0.03, "k2_1_s": 0.2, "k3_1_s": 0.03, "w0_rad_s": W0, "w0_onboard_rad_s": W0,
                 "ehs_bias_roll_rad": 100 * ARCSEC, "gyro_drift_y_rad_s": 0.05 * DEG / 3600,
                 "gyro_misalignment_x_rad": 30 * ARCSEC}.items():
        p[PARAM_INDEX[k]] = v
    if stab == "finite":  # wn 1 rad/s, damping 0.9
        p[PARAM_INDEX["stab_gain_1_s"]], p[PARAM_INDEX["stab_inv_tau_1_s"]] = 1.0 / 1.8, 1.8
    return p


def test_moment_matched_step_integrates_a_kinked_input_like_a_smooth_one():
    """x' = a x + u(t), u a rate that steps on and off between steps: RK4 with the moment-matched values is within
    RK4's own error of the exact solution; with the program's point values it is not (a first-order error)."""
    kt, ky = np.array([0.0, 1.3, 2.07, 5.0]), np.array([0.0, 0.0, 0.77, 0.77])
    h, a = 0.2, -1.0
    t = np.arange(25) * h
    exact = (np.exp(a * (5.0 - 1.3)) - np.exp(a * (5.0 - 2.07))) / a  # int over the rate pulse of e^{a(5-s)}

    def integrate(U):
        x = 0.0
        for u0, um, u1 in U[:, [1, 3, 5]]:
            k1 = a * x + u0
            k2 = a * (x + h / 2 * k1) + um
            k3 = a * (x + h / 2 * k2) + um
            k4 = a * (x + h * k3) + u1
            x += h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return x

    matched = integrate(rk4_yaw_input(kt, ky, t, h))
    point = np.zeros((t.size, 6))
    for c, f in enumerate((0.0, 0.5, 1.0)):  # the rate where the step's instants are
        point[:, 2 * c + 1] = ((t + f * h >= 1.3) & (t + f * h < 2.07)).astype(float)
    assert abs(matched - exact) < 1e-5
    assert abs(integrate(point) - exact) > 30 * abs(matched - exact) + 1e-4


@pytest.mark.parametrize("stab", ["ideal", "finite"])
def test_exact_program_flown_by_rk4_matches_an_adaptive_integration(stab):
    """The commands as flown (slews of |delta| / rate, boundaries between steps): calibopt's RK4 against scipy's
    DOP853 integrating each segment between its exact ends."""
    stops = [Stop(math.radians(y), d) for y, d in zip(STOPS_DEG, DWELLS_S)]
    prog = YawProgram.build(stops, DEG, 0.2, align_steps=5, exact=True)
    assert prog.knots is not None
    slews = [s for s in prog.segments if s.kind == "slew"]
    assert [round(s.t_end_s - s.t_start_s, 6) for s in slews] == [148.3, 91.7, 120.0]
    assert prog.segments[2].t_start_s == pytest.approx(846.3)
    sim = Simulator(stab, "compiled")
    p = _params(stab)
    x0 = initial_state(sim.model, prog.segments[0].yaw_start_rad)
    res = sim.run(prog, p, x0)
    ref = solve_ivp_segments(sim.model, prog, p, x0)[-1]
    # quaternion components: 1e-11 is 4e-6 arcsec (ideal); the finite loop's RK4 error at wn h = 0.2 is 1e-3"
    assert np.abs(res.x_final[:4] - ref[:4]).max() < (1e-11 if stab == "ideal" else 3e-8)
    # the program yaw the telemetry records is the commanded one at the sample instants
    assert prog.yaw_at_steps()[4232] == pytest.approx(math.radians(32.6))
    assert prog.yaw_at_steps()[4231] == pytest.approx(math.radians(32.6) - 0.1 * DEG)


def test_aligned_programs_are_unchanged_by_the_exact_build():
    """A maneuver whose boundaries fall on the step grid flies the same inputs, exact or aligned."""
    stops = [Stop(math.radians(y), 600.0) for y in (0, 90, 180, 270)]
    a = YawProgram.build(stops, DEG, 0.2, align_steps=5)
    b = YawProgram.build(stops, DEG, 0.2, align_steps=5, exact=True)
    assert b.knots is None and a.n_steps == b.n_steps
    np.testing.assert_array_equal(a.step_inputs(), b.step_inputs())


def test_program_knots_place_every_boundary_between_samples():
    stops = [Stop(math.radians(y), d) for y, d in zip(STOPS_DEG, DWELLS_S)]
    prog = YawProgram.build(stops, DEG, 0.2, align_steps=5, exact=True)
    k = np.arange(0, prog.n_steps, 5)
    t, psi = prog.times_s()[k], prog.yaw_at_steps()[k]
    found = program_knots(t, psi)
    # the slews run 698-846.3, 1826.3-1918 and 3119-3239 s: two of their ends lie between samples
    assert found.n_placed == 2 and not found.unplaced
    np.testing.assert_allclose(found.t_s, [0, 698, 846.3, 1826.3, 1918, 3119, 3239, 3298], atol=1e-7)
    # interior yaw between samples as flown
    tt = np.linspace(690, 860, 3401)
    np.testing.assert_allclose(np.interp(tt, found.t_s, found.psi_rad), np.interp(tt, *prog.knots), atol=1e-10)
    # one sample inside a 1.5-s slew: the commanded rate places it
    t1 = np.arange(0.0, 20.0)
    kt, ky = np.array([0.0, 5.3, 6.8, 20.0]), np.array([0.0, 0.0, 1.5 * DEG, 1.5 * DEG])
    short = program_knots(t1, np.interp(t1, kt, ky), DEG)
    assert short.n_placed == 2 and np.min(np.abs(short.t_s - 5.3)) < 1e-9 and np.min(np.abs(short.t_s - 6.8)) < 1e-9
    assert program_knots(t1, np.interp(t1, kt, ky)).unplaced  # without the rate it is said
    # an acceleration-limited profile is not taken for a constant-rate slew
    tq = np.arange(0.0, 60.0)
    prof = np.where(tq < 10, 0.0, np.where(tq < 40, 0.5 * 0.02 * np.clip(tq - 10, 0, 15) ** 2
                                            + 0.3 * np.clip(tq - 25, 0, None), 0.0))
    prof = np.where(tq >= 40, prof.max(), prof) * DEG
    assert program_knots(tq, prof).unplaced
    # ... and the estimator's grid keeps the reason, which the fit reports as a warning
    z = np.zeros_like(tq)
    g = grid_mod.build_grid(Telemetry(tq, prof, z, z, z, 0, True), 1.0, 0.2)
    assert g.knots is None and "not a constant-rate slew" in g.program_notes[0]


def _fly_independent(loop, n=1, white_deg=0.0, arw=0.0, seed=11):
    errs = {"ehs_bias": np.array([[0.1, -0.05]] * n) * DEG, "misalignment": np.array([[30, -20, 10]] * n) * ARCSEC,
            "drift": np.array([[0.05, -0.03, 0.02]] * n) * DEG / 3600}
    sc = ind.Spacecraft(n=n, mean_motion_rad_s=W0, loop=loop, wn_rad_s=1.0, zeta=0.9, ehs_white_rad=white_deg * DEG,
                        arw_rad_sqrt_s=arw * DEG / 60.0, seed=seed, **errs)
    out = ind.fly(sc, [math.radians(s) for s in STOPS_DEG], list(DWELLS_S), DEG, exact_slews=True)
    truth = true_corrections({
        "ehs_mount_x_rad": 0.0, "ehs_mount_z_rad": 0.0, "ehs_bias_roll_rad": errs["ehs_bias"][0, 0],
        "ehs_bias_pitch_rad": errs["ehs_bias"][0, 1],
        **{f"gyro_misalignment_{a}_rad": errs["misalignment"][0, j] for j, a in enumerate("xyz")},
        **{f"gyro_drift_{a}_rad_s": errs["drift"][0, j] for j, a in enumerate("xyz")}})
    return out, truth


def _config(loop, slews="model"):
    cfg = {"orbit": {"w0_rad_s": W0}, "gyrocompass": {"gains": {"k1": 0.03, "k2": 0.2, "k3": 0.03}},
           "noise": {"ehs_sample_period_s": 1.0, "ehs_white_deg": 0.02, "gyro_arw_deg_sqrt_h": 0.002},
           "maneuver": {"stops": [{"yaw_deg": s, "dwell_s": d} for s, d in zip(STOPS_DEG, DWELLS_S)],
                        "slew_rate_deg_s": 1.0},
           "estimation": {"slews": slews}}
    if loop != "ideal":
        cfg["gyrocompass"]["stabilisation"] = {"mode": "second_order", "natural_frequency_rad_s": 1.0, "damping": 0.9}
    return cfg


@pytest.fixture(scope="module")
def noise_free_second_order():
    return _fly_independent("second_order")


def test_independent_noise_free_flight_with_off_grid_slews_is_reproduced(noise_free_second_order, monkeypatch):
    """Telemetry calibopt did not write (a stiff second-order loop, wn 1 rad/s, the realistic_leo optimised slews
    lasting 148.3 / 91.7 / 120 s): the slews' ends found from psi_p make the residuals 20x smaller than the program
    linear between samples gives, and the estimate within 0.05" of the truth."""
    (t, psi, eps, mu, lam), truth = noise_free_second_order
    tel = Telemetry(t, psi, eps[0], mu[0], lam[0], 0, True)
    st = co.study_from_dict(_config("second_order"), need_maneuver=False)
    r = co.estimate(tel, st, "lsq").to_dict()
    res = max(r["residuals"]["eps"]["max_abs"], r["residuals"]["mu"]["max_abs"])
    err = [abs(r["corrections"][k] - truth[k]) / (1.0 if k.endswith("_rad") else W0) for k in COMBO_KEYS]
    assert max(err) < 0.05 * ARCSEC
    assert res < 1e-3  # whitened by the declared 0.02 deg: 0.07"
    monkeypatch.setattr(grid_mod, "program_knots", lambda t_, p_, r_=None: grid_mod.Knots(t_, p_, 0, ()))
    linear = co.estimate(tel, st, "lsq").to_dict()
    assert max(linear["residuals"]["eps"]["max_abs"], linear["residuals"]["mu"]["max_abs"]) > 5 * res


def test_command_table_gives_the_program_and_is_checked(noise_free_second_order, tmp_path):
    (t, psi, eps, mu, lam), truth = noise_free_second_order
    tel = Telemetry(t, psi, eps[0], mu[0], lam[0], 0, True)
    st = co.study_from_dict(_config("second_order"), need_maneuver=False)
    from calibopt.ops import commands as oc
    from calibopt.sections import Maneuver

    man = Maneuver(tuple(math.radians(y) for y in STOPS_DEG), tuple(DWELLS_S), DEG)
    prog = YawProgram.build(man.stops(), DEG, 0.2, 5, exact=True)
    path = tmp_path / "maneuver.csv"
    plan = oc.plan(man, 0.2, 5, None, None)
    assert plan.program.segments == prog.segments  # the table flies what the simulator flew
    oc.table(plan).to_csv(path, index=False)
    knots = oc.read_table(path)
    a = co.estimate(with_program(tel, knots), st, "lsq").to_dict()
    b = co.estimate(tel, st, "lsq").to_dict()
    for k in COMBO_KEYS:
        assert a["corrections"][k] == pytest.approx(b["corrections"][k], rel=1e-6, abs=1e-12)
    # the table operations get: entry and exit slews (negative times before the first stop), yaws wrapped to
    # [-180, 180): the same program over the record
    ops = tmp_path / "ops.csv"
    full = oc.table(oc.plan(man, 0.2, 5, math.radians(-170.0), math.radians(170.0)))
    assert full["kind"].iloc[0] == full["kind"].iloc[-1] == "slew" and full["t_start_s"].iloc[0] < 0
    assert full["yaw_start_deg"].iloc[0] == pytest.approx(-170.0) and full["yaw_end_deg"].iloc[-1] == pytest.approx(170)
    assert full[["yaw_start_deg", "yaw_end_deg"]].to_numpy().max() < 180.0
    full.to_csv(ops, index=False)
    kt, ky = oc.read_table(ops)
    dev = np.interp(t, kt, ky) - np.interp(t, *knots)
    assert np.abs(dev - dev[0]).max() < 1e-9 and abs(math.remainder(dev[0], 2 * math.pi)) < 1e-9  # up to turns
    c = co.estimate(with_program(tel, (kt, ky)), st, "lsq").to_dict()
    for k in COMBO_KEYS:
        assert c["corrections"][k] == pytest.approx(b["corrections"][k], rel=1e-6, abs=1e-12)
    # a table of another maneuver (its boundaries 2 s later) is refused with the sample it contradicts
    late = knots[0].copy()
    late[1:-1] += 2.0
    with pytest.raises(TelemetryError, match="does not match the telemetry's psi_p"):
        with_program(tel, (late, knots[1]))
    with pytest.raises(TelemetryError, match="covers t = 2-"):
        with_program(tel, (knots[0] + 2.0, knots[1]))
    # through the CLI
    tel_csv = tmp_path / "tel.csv"
    pd.DataFrame({"t_s": t, "psi_p_rad": psi, "eps_rad": eps[0], "mu_rad": mu[0], "lam_rad": lam[0]}).to_csv(
        tel_csv, index=False, float_format="%.17g")
    cfg = tmp_path / "cfg.yaml"
    import yaml

    cfg.write_text(yaml.safe_dump(_config("second_order")))
    assert main(["estimate", str(tel_csv), "--config", str(cfg), "--maneuver", str(path), "--json",
                 str(tmp_path / "e.json")]) == 0
    bad = tmp_path / "bad.csv"
    pd.read_csv(path).drop(columns=["kind"]).to_csv(bad, index=False)
    assert main(["estimate", str(tel_csv), "--config", str(cfg), "--maneuver", str(bad)]) == 2


@pytest.mark.slow  # 26-28 s: with the long studies (CI runs them), the default run stays under 10 min
def test_noisy_off_grid_flight_keeps_its_slews_and_its_predicted_sigma():
    """The report's case (the optimised maneuver flown with exact slews, EHS 0.02 deg white at 1 Hz, ARW 0.002
    deg/sqrt(h), a stiff loop): `slews: auto` keeps the slew model and the sigmas are the prediction's within 5 %."""
    (t, psi, eps, mu, lam), truth = _fly_independent("second_order", n=2, white_deg=0.02, arw=0.002, seed=5)
    st = co.study_from_dict(_config("second_order", slews="auto"), need_maneuver=False)
    from calibopt.estimation import identifiability as ident

    spec = st.estimation_spec()
    nominal = Telemetry(t, psi, np.zeros_like(t), np.zeros_like(t), np.zeros_like(t), 0, True)
    info = ident.fisher_information(nominal, spec, COMBO_KEYS)
    predicted = np.sqrt(np.diag(np.linalg.inv(info))) * np.array([1, 1, W0, W0, W0])  # angle-equivalent to SI
    for i in range(2):
        r = co.estimate(Telemetry(t, psi, eps[i], mu[i], lam[i], 0, True), st, "lsq").to_dict()
        assert r["slews"]["used"] == "model"
        sig = np.array([r["sigma"][k] for k in COMBO_KEYS])
        np.testing.assert_allclose(sig, predicted, rtol=0.05)
        z = [(r["corrections"][k] - truth[k]) / r["sigma"][k] for k in COMBO_KEYS]
        assert max(abs(x) for x in z) < 4.0


def test_acceleration_limited_slews_are_trapezoids_and_triangles_flown_to_rk4_order():
    """``maneuver.slew_acceleration``: each slew accelerates at the limit to the rate limit, coasts, decelerates (a
    trapezoid, ``|delta| / rate + rate / accel``), or, too short to reach the rate, accelerates half way and
    decelerates (a triangle, ``2 sqrt(|delta| / accel)``). The program's yaw and rate are continuous, within both
    limits, and RK4 at 0.2 s flies it as it flies the same program at 0.01 s (the steps holding a phase boundary
    moment matched over the quadratic pieces)."""
    from calibopt.sim.program import slew_profile

    acc = math.radians(0.05)  # deg/s^2: 20 s to reach 1 deg/s
    stops = [Stop(0.0, 100.37), Stop(math.radians(90.0), 80.11), Stop(math.radians(95.0), 60.0),
             Stop(math.radians(-20.0), 50.0)]
    prog = YawProgram.build(stops, DEG, 0.2, align_steps=5, exact=True, slew_acceleration_rad_s2=acc)
    slews = [s for s in prog.segments if s.kind == "slew"]
    assert [s.t_end_s - s.t_start_s for s in slews] == pytest.approx([90.0 + 20.0, 2 * math.sqrt(5.0 / 0.05),
                                                                      115.0 + 20.0])
    p5 = slew_profile(math.radians(5.0), DEG, acc)
    assert p5.coast_s == 0.0 and math.degrees(p5.peak_rate_rad_s) == pytest.approx(0.5)
    t = np.linspace(0.0, prog.duration_s, 200001)
    y = knot_yaw(t, prog.knots)
    v = np.gradient(y, t)
    assert np.abs(v).max() <= DEG * (1 + 1e-3) and np.abs(np.diff(v) / np.diff(t)).max() <= acc * 1.05
    assert prog.yaw_at_steps()[0] == 0.0 and prog.yaw_at_steps()[-1] == pytest.approx(math.radians(-20.0))
    sim = Simulator("ideal", "compiled")
    p = _params("ideal")
    x0 = initial_state(sim.model, 0.0)
    coarse = sim.run(prog, p, x0).x_final
    fine = sim.run(YawProgram.build(stops, DEG, 0.01, align_steps=100, exact=True, slew_acceleration_rad_s2=acc),
                   p, x0).x_final
    assert np.abs(coarse[:4] - fine[:4]).max() < 1e-10
    # the same maneuver without the limit is another flight (the profile matters)
    plain = sim.run(YawProgram.build(stops, DEG, 0.2, align_steps=5, exact=True), p, x0).x_final
    assert np.abs(plain[:4] - coarse[:4]).max() > 1e-8


ACC_STUDY = {"name": "acc", "orbit": {"w0_rad_s": W0}, "gyrocompass": {"gains": {"k1": 0.03, "k2": 0.2, "k3": 0.03}},
             "noise": {"ehs_sample_period_s": 1.0, "ehs_white_deg": 0.01},
             "errors": {"ehs": {"bias_roll_deg": 0.1, "bias_pitch_deg": -0.05},
                        "gyro": {"drift_y_deg_h": 0.5, "misalignment_x_arcsec": 30}},
             "maneuver": {"stops_deg": [0, 90, 180, 270], "dwell_s": 400.3, "slew_rate_deg_s": 1.0,
                          "slew_acceleration_deg_s2": 0.05}}


def test_acceleration_limited_slews_are_estimated_from_their_samples_and_from_their_command_table(tmp_path):
    """Telemetry flown with acceleration-limited slews: the estimator places each slew's profile from the samples
    inside it (``maneuver.slew_acceleration``) and recovers the injected errors within their sigmas; the command
    table (one row per slew with ``accel_deg_s2`` and ``coast_s``) reads back as the program flown, and the estimate
    with it is the one from the samples."""
    from calibopt.calibration import maneuver_program, true_corrections
    from calibopt.ops.commands import plan, read_table, table

    st = co.study_from_dict(ACC_STUDY)
    truth = true_corrections(st.errors)
    tel = co.simulate_telemetry(st, 1, seed=3)[0]
    r = co.estimate(tel, st, "lsq")
    assert r.success and not [w for w in r["warnings"] if "between samples" in w], r["warnings"]
    z = np.array([(r.corrections[k] - truth[k]) / r.sigma[k] for k in COMBO_KEYS])
    assert np.all(np.abs(z) < 3.5), z
    man = st.maneuver
    cp = plan(man, st.simulation.dt_s, st.sample_grid.steps_per_sample, man.start_yaw_rad, man.end_yaw_rad)
    tab = table(cp)
    slews = tab[tab.kind == "slew"]
    assert len(slews) == 3 and np.allclose(slews.accel_deg_s2, 0.05) and np.allclose(slews.coast_s, 70.0)
    assert np.allclose(slews.t_end_s - slews.t_start_s, 110.0)
    path = tmp_path / "maneuver.csv"
    tab.to_csv(path, index=False, float_format="%.15g")
    knots = read_table(path)
    assert len(knots) == 3
    prog = maneuver_program(st)
    tt = np.linspace(0.0, prog.duration_s - 1.0, 50001)
    np.testing.assert_allclose(knot_yaw(tt, knots), knot_yaw(tt, prog.knots), atol=1e-9)
    given = co.estimate(with_program(tel, knots), st, "lsq")
    sig = np.array([r.sigma[k] for k in COMBO_KEYS])
    diff = np.array([given.corrections[k] - r.corrections[k] for k in COMBO_KEYS])
    assert np.all(np.abs(diff) < 1e-3 * sig), diff / sig
