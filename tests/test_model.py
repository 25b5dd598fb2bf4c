"""The CasADi model against the paper's linear equations, finite differences and simulation."""

import casadi as ca
import numpy as np
import pytest

from calibopt.model import frames
from calibopt.model.gyrocompass import ERROR_NAMES, PARAM_INDEX, PARAM_NAMES, build_model
from calibopt.model.linear import eq12_matrices, linearise, nominal_params
from calibopt.sim.program import Stop, YawProgram
from calibopt.sim.simulator import Simulator
from calibopt.units import ARCSEC
from paper_values import K1, K2, K3, W0_LEO_RAD_S

YAWS_DEG = [0.0, 30.0, 90.0, 135.0, 180.0, 225.0, 270.0, 317.0]
GAIN_SETS = [(K1, K2, K3, W0_LEO_RAD_S), (0.05, 0.08, 0.01, 1.2e-3)]
#: Jacobian vs central differences (step 1e-5 of max(|value|, 1e-2)): relative agreement.
FD_REL_TOL = 1e-6


def test_quaternion_kinematics_give_dcm_rate():
    """d/dt C(q) = -[w x] C(q) for the quaternion rate of frames.quat_rate."""
    q = ca.SX.sym("q", 4)
    w = ca.SX.sym("w", 3)
    c = frames.dcm_from_quat(q)
    cdot = ca.reshape(ca.jtimes(ca.vec(c), q, frames.quat_rate(q, w)), 3, 3)
    f = ca.Function("f", [q, w], [cdot + frames.skew(w) @ c])
    rng = np.random.default_rng(1)
    for _ in range(5):
        qv = rng.normal(size=4)
        qv /= np.linalg.norm(qv)
        assert np.abs(np.array(f(qv, rng.normal(size=3)))).max() < 1e-14


@pytest.mark.parametrize("gains", GAIN_SETS)
@pytest.mark.parametrize("yaw_deg", YAWS_DEG)
def test_linearisation_equals_eq12(yaw_deg, gains):
    """CasADi's Jacobians at a stop equal eq. (12) of docs/paper.md (A, B, C, D).

    Known difference: eq. (12) has no gyro scale factors (the paper takes them as 1);
    the model gives them the columns -w0 sin(psi) (roll) and +w0 cos(psi) (pitch).
    """
    psi = np.deg2rad(yaw_deg)
    lin = linearise(psi, *gains)
    A, B, C, D = eq12_matrices(psi, *gains)
    w0 = gains[3]
    np.testing.assert_allclose(lin.A, A, rtol=0, atol=1e-15)
    np.testing.assert_allclose(lin.C, C, rtol=0, atol=1e-15)
    np.testing.assert_allclose(lin.D, D, rtol=0, atol=1e-15)
    sf = [ERROR_NAMES.index(f"gyro_scale_factor_{a}") for a in "xyz"]
    keep = [j for j in range(len(ERROR_NAMES)) if j not in sf]
    np.testing.assert_allclose(lin.B[:, keep], B[:, keep], rtol=0, atol=1e-15)
    np.testing.assert_allclose(lin.B[:, sf], [[-w0 * np.sin(psi), 0, 0], [0, 0, 0], [0, 0, w0 * np.cos(psi)]],
                               rtol=0, atol=1e-15)


@pytest.mark.parametrize("mode, kinematics", [("ideal", None), ("finite", "small_angle"), ("finite", "rotation")])
def test_ode_jacobian_matches_finite_differences(mode, kinematics):
    """Exact CasADi Jacobians of the nonlinear ODE against central differences (on a J2-like orbit: every
    orbital-frame rate offset non-zero)."""
    model = build_model(mode, kinematics)
    x, p, psi, psid, n, w = (ca.SX.sym(s, k) for s, k in (("x", model.nx), ("p", len(PARAM_NAMES)), ("psi", 1),
                                                          ("psid", 1), ("n", 5), ("w", 6)))
    xdot = model.ode(x, p, psi, psid, n, w)
    jac = ca.Function("j", [x, p, psi, psid, n, w], [ca.jacobian(xdot, x), ca.jacobian(xdot, p)])
    rng = np.random.default_rng(7)
    x0 = np.zeros(model.nx)
    x0[:4] = [np.cos(0.6), 0.01, np.sin(0.6), -0.02]
    x0[:4] /= np.linalg.norm(x0[:4])
    if mode == "finite":
        x0[4:] = rng.normal(size=6) * 1e-2  # large enough for the rotation's second-order terms
    p0 = nominal_params(K1, K2, K3, W0_LEO_RAD_S)
    p0[:14] = rng.normal(size=14) * 1e-3
    p0[PARAM_INDEX["stab_gain_1_s"]], p0[PARAM_INDEX["stab_inv_tau_1_s"]] = 0.2, 0.5
    args = (0.4, 0.01, np.zeros(5), np.array([1e-8, 1.5e-6, 2e-6, 0.0, 1.2e-6, -1e-6]))  # orbital-frame offsets
    jx, jp = (np.array(m) for m in jac(x0, p0, *args))
    f = lambda xx, pp: np.array(model.ode(xx, pp, *args)).ravel()  # noqa: E731
    for J, base, which in ((jx, x0, 0), (jp, p0, 1)):
        scale = np.maximum(np.abs(base), 1e-2)
        for j in range(base.size):
            h = 1e-5 * scale[j]
            e = np.zeros(base.size)
            e[j] = h
            fd = ((f(x0 + e, p0) - f(x0 - e, p0)) if which == 0 else (f(x0, p0 + e) - f(x0, p0 - e))) / (2 * h)
            err = np.abs(fd - J[:, j]).max()
            assert err <= FD_REL_TOL * max(np.abs(J[:, j]).max(), 1e-6), (which, j, err)


def test_generalised_table1_at_the_four_positions():
    """Steady signals of the linear model at 0/90/180/270 deg, as derived for eq. (14)."""
    k1, k2, k3, w0 = GAIN_SETS[1]
    i = {n: j for j, n in enumerate(ERROR_NAMES)}
    e = np.random.default_rng(3).normal(size=len(ERROR_NAMES)) * 1e-4
    e[[i["gyro_scale_factor_x"], i["gyro_scale_factor_y"], i["gyro_scale_factor_z"]]] = 0
    pg = e[i["ehs_mount_x_rad"]] + e[i["ehs_bias_roll_rad"]]
    pt = e[i["ehs_mount_z_rad"]] + e[i["ehs_bias_pitch_rad"]]
    dx, dz = e[i["gyro_misalignment_x_rad"]], e[i["gyro_misalignment_z_rad"]]
    Dx, Dy, Dz = (e[i[f"gyro_drift_{a}_rad_s"]] for a in "xyz")
    sig = {a: linearise(np.deg2rad(a), k1, k2, k3, w0).steady_state(e)[1] for a in (0, 90, 180, 270)}
    assert sig[0][0] == pytest.approx((w0 * (pg - dx) + Dy) / (w0 + k2), rel=1e-10)
    assert sig[180][0] == pytest.approx((w0 * (pg - dx) - Dy) / (w0 + k2), rel=1e-10)
    assert sig[90][1] == pytest.approx((w0 * (pt - dz) + Dy) / (w0 + k2), rel=1e-10)
    assert sig[270][1] == pytest.approx((w0 * (pt - dz) - Dy) / (w0 + k2), rel=1e-10)
    assert sig[90][0] == pytest.approx(-Dx / k1, rel=1e-10)
    assert sig[270][0] == pytest.approx(-Dx / k1, rel=1e-10)
    assert sig[0][1] == pytest.approx(-Dz / k3, rel=1e-10)
    assert sig[180][1] == pytest.approx(-Dz / k3, rel=1e-10)


@pytest.mark.parametrize("yaw_deg", [0.0, 37.0, 200.0])
def test_closed_form_steady_state_matches_simulation(yaw_deg):
    """Linear steady state vs the nonlinear simulator after a long stop (small errors)."""
    psi = np.deg2rad(yaw_deg)
    p = nominal_params(K1, K2, K3, W0_LEO_RAD_S)
    e = np.zeros(len(ERROR_NAMES))
    rng = np.random.default_rng(11)
    e[:11] = rng.normal(size=11) * 10 * ARCSEC
    e[8:11] = rng.normal(size=3) * 1e-3 * ARCSEC  # drifts [rad/s]
    p[:14] = e
    res = Simulator().run(YawProgram.build([Stop(psi, 8000.0)], 1.0, 0.2), p)
    a_ss, s_ss = linearise(psi, K1, K2, K3, W0_LEO_RAD_S).steady_state(e)
    y_end = res.y[-1]
    scale = np.abs(np.concatenate([a_ss, s_ss])).max()
    # second-order terms of 10-arcsec errors are ~5e-5 relative; the transient has decayed
    np.testing.assert_allclose(y_end[:3], a_ss, rtol=0, atol=1e-4 * scale)
    np.testing.assert_allclose(y_end[3:], s_ss, rtol=0, atol=1e-4 * scale)
