"""Yaw program: rate limit, step-aligned segments, short-way slews; study-file unit handling."""

import numpy as np
import pytest

from calibopt import study_from_dict
from calibopt.errors import ConfigError
from calibopt.sim.program import Stop, YawProgram
from calibopt.units import ARCMIN, DEG, DEG_PER_H


def test_slews_respect_the_rate_limit_and_go_the_short_way():
    prog = YawProgram.build([Stop(270 * DEG, 10.0), Stop(0.0, 10.0), Stop(135 * DEG, 10.0)], 0.7 * DEG, 0.2)
    u = prog.step_inputs()
    assert np.abs(u[:, 1::2]).max() <= 0.7 * DEG * (1 + 1e-12)
    slews = [s for s in prog.segments if s.kind == "slew"]
    assert [round((s.yaw_end_rad - s.yaw_start_rad) / DEG, 9) for s in slews] == [90.0, 135.0]
    # the program is continuous: each step ends where the next begins
    np.testing.assert_allclose(u[1:, 0], u[:-1, 4], atol=1e-12)
    assert prog.n_steps == sum(s.last_step - s.first_step for s in prog.segments)


def test_units_are_converted_at_the_boundary():
    s = study_from_dict({"orbit": {"w0_rad_s": 1e-3}, "gyrocompass": {"gains": {"k1": 1, "k2": 1, "k3": 1}},
                         "errors": {"gyro": {"misalignment_x_arcmin": 3, "drift_y_deg_h": 0.05}},
                         "maneuver": {"stops_deg": [0, 90], "dwell_s": 10}})
    assert s.errors["gyro_misalignment_x_rad"] == pytest.approx(3 * ARCMIN)
    assert s.errors["gyro_drift_y_rad_s"] == pytest.approx(0.05 * DEG_PER_H)
    assert s.maneuver.stops_rad == pytest.approx((0.0, 90 * DEG))


@pytest.mark.parametrize("orbit", [{}, {"w0_rad_s": 1e-3, "altitude_km": 500}])
def test_orbit_needs_exactly_one_of_rate_or_altitude(orbit):
    with pytest.raises(ConfigError, match="exactly one of w0_rad_s or altitude_km"):
        study_from_dict({"orbit": orbit, "gyrocompass": {"gains": {"k1": 1, "k2": 1, "k3": 1}},
                         "maneuver": {"stops_deg": [0], "dwell_s": 10}})


def test_a_quantity_in_two_units_is_rejected():
    with pytest.raises(ConfigError, match="given twice"):
        study_from_dict({"orbit": {"w0_rad_s": 1e-3}, "gyrocompass": {"gains": {"k1": 1, "k2": 1, "k3": 1}},
                         "errors": {"ehs": {"bias_roll_deg": 1, "bias_roll_arcmin": 60}},
                         "maneuver": {"stops_deg": [0], "dwell_s": 10}})


def test_embedded_default_study_equals_the_repository_copy(repo):
    assert (repo / "studies" / "paper_fig3.yaml").read_text() == (repo / "calibopt" / "studies" /
                                                                  "paper_fig3.yaml").read_text()
