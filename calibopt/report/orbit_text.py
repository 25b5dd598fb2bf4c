"""How both reports state the orbit model and what the flight software knows of it (one place for the wording)."""

from __future__ import annotations

from typing import Any

_GRAVITY = {"point_mass": "point mass, the paper's Keplerian orbit (no J2: give orbit.inclination_deg for the real "
                          "Earth)",
            "j2": "point mass + J2", "sgp4": "SGP4 (TLE/OMM)", "ephemeris": "the spacecraft's ephemeris"}
_MODES = {"constant": "constant", "navigation": "navigation (|r x v| / r^2 about the normal)",
          "navigation_vector": "navigation_vector (the orbital frame's whole angular velocity)"}


def orbit_model(o: dict[str, Any]) -> str:
    """Gravity, and the largest rate of the orbital frame about the local vertical over the record."""
    text = f"gravity: {_GRAVITY.get(o.get('gravity', 'point_mass'), o.get('gravity'))}"
    rate = o.get("max_out_of_plane_rate_deg_h")
    if rate is not None:
        text += f"; largest out-of-plane rate of the orbital frame over the record {rate:.3g} deg/h"
    return text


def onboard(o: dict[str, Any], w0_rad_s: float) -> str:
    """The on-board orbital rate and kinematics."""
    mode = o.get("onboard_orbital_rate_mode", "constant")
    rate = _MODES.get(mode, mode)
    if mode == "constant":
        rate += f" {o.get('onboard_orbital_rate_rad_s') or w0_rad_s:.6e} rad/s"
    return f"{rate}; on-board kinematics: {o.get('onboard_kinematics', 'small_angle')}"
