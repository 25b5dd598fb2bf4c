"""The J2 orbit and the orbital frame's full rotation (issue 21, part of 1-2), against analytic results."""

from __future__ import annotations

import math

import numpy as np
import pytest

from calibopt.model import j2
from calibopt.units import DEG, DEG_PER_H, MU_EARTH_KM3_S2, R_EARTH_KM

A_500 = R_EARTH_KM + 500.0
N_500 = math.sqrt(MU_EARTH_KM3_S2 / A_500**3)


def _orbit(i_deg=51.6, j=j2.J2_EARTH, hours=2.0, step=10.0):
    r0, v0 = j2.state_from_elements(A_500, 0.0, i_deg * DEG, 0.3, 0.0, 0.0)
    t = np.arange(0.0, hours * 3600.0 + 1e-9, step)
    return j2.propagate(r0, v0, t, j2=j)


def test_point_mass_circular_orbit_turns_at_the_mean_motion_about_the_normal_only():
    tr = _orbit(j=0.0)
    w = tr.frame_rate_rad_s()
    np.testing.assert_allclose(w[:, 2], -N_500, rtol=1e-9)
    np.testing.assert_allclose(w[:, :2], 0.0, atol=1e-15)
    rn = np.linalg.norm(tr.r_km, axis=1)
    np.testing.assert_allclose(rn, A_500, rtol=1e-9)  # RK4 at 10 s holds the circle


def test_frame_rate_is_the_derivative_of_the_orbital_frame():
    """dC/dt = -[w x] C for C with rows X0, Y0, Z0 (inertial components), w in frame axes: central differences of
    the propagated frame give the formula's vector, vertical component included."""
    tr = _orbit(hours=1.0, step=1.0)
    C = j2.orbital_frame(tr.r_km, tr.v_km_s)
    dC = (C[2:] - C[:-2]) / 2.0
    W = -dC @ np.transpose(C[1:-1], (0, 2, 1))  # = [w x]
    w_fd = np.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], axis=1)
    w = tr.frame_rate_rad_s()[1:-1]
    assert np.max(np.abs(w[:, 1])) > 1e-6  # J2 turns the frame about the vertical
    np.testing.assert_allclose(w_fd, w, atol=2e-10)  # central differences at 1 s: O(w^3 h^2)


def test_vertical_rate_on_a_500_km_orbit_at_51_6_deg_is_0_31_deg_per_hour():
    """Amplitude 3 J2 n (R/r)^2 sin i cos i (the out-of-plane J2 acceleration at the argument of latitude u is
    -3 J2 mu R^2 / r^4 sin i cos i sin u): 0.311 deg/h; the issue measured +-0.31 deg/h in its simulator."""
    tr = _orbit(hours=1.7)
    peak = np.max(np.abs(tr.frame_rate_rad_s()[:, 1])) / DEG_PER_H
    expected = 3 * j2.J2_EARTH * N_500 * (R_EARTH_KM / A_500) ** 2 * math.sin(51.6 * DEG) * math.cos(51.6 * DEG)
    assert peak == pytest.approx(expected / DEG_PER_H, rel=0.01)
    assert peak == pytest.approx(0.31, abs=0.01)
    # an equatorial or polar orbit's plane does not turn about the vertical (sin i cos i = 0)
    for i in (0.0, 90.0):
        assert np.max(np.abs(_orbit(i_deg=i, hours=0.5).frame_rate_rad_s()[:, 1])) < 1e-12


def test_nodal_regression_matches_the_secular_rate():
    """Over a day the node of the propagated orbit regresses at -(3/2) n J2 (R/p)^2 cos i (-4.75 deg/day at 500 km,
    51.6 deg) to 2 %, the short-period terms averaging out over whole orbits."""
    tr = _orbit(hours=24.0, step=20.0)
    h = np.cross(tr.r_km, tr.v_km_s)
    raan = np.unwrap(np.arctan2(h[:, 0], -h[:, 1]))
    rate = np.polyfit(tr.t_s, raan, 1)[0]
    expected = j2.nodal_regression_rad_s(A_500, 0.0, 51.6 * DEG)
    assert expected / DEG * 86400 == pytest.approx(-4.75, abs=0.01)
    assert rate == pytest.approx(expected, rel=0.02)


def test_energy_of_the_j2_orbit_is_conserved():
    tr = _orbit(hours=6.0)
    r = np.linalg.norm(tr.r_km, axis=1)
    z2 = tr.r_km[:, 2] ** 2 / r**2
    pot = -MU_EARTH_KM3_S2 / r * (1 - j2.J2_EARTH * (R_EARTH_KM / r) ** 2 * (1.5 * z2 - 0.5))
    energy = 0.5 * np.sum(tr.v_km_s**2, axis=1) + pot
    assert np.ptp(energy) / abs(energy[0]) < 1e-9  # 1e-10 measured: a millimetre of semi-major axis


def test_propagate_refuses_times_out_of_order():
    r0, v0 = j2.state_from_elements(A_500, 0.0, 0.9, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="increasing"):
        j2.propagate(r0, v0, np.array([10.0, 5.0]))
