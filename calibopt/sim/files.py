"""``calibopt simulate``: the files a user needs before a spacecraft flies (docs/operations.md, "Onboarding").

* the telemetry of the study's maneuver, in calibopt's columns (``t_s, psi_p_rad, eps_rad, mu_rad, lam_rad``) or
  as a ground segment writes it (``--ground-segment``: ``time_utc`` ISO 8601 UTC, ``yaw_deg``, ``roll_arcsec``,
  ``pitch_arcsec``, no ``lam``), read back by ``calibopt estimate FILE --columns
  t_s=time_utc,psi_p=yaw_deg,eps=roll_arcsec,mu=pitch_arcsec``;
* a static log for ``calibopt noise-fit`` (``--static-log``): the gyros at rest (``t_s, wx_deg_h, wy_deg_h,
  wz_deg_h``: the study's drifts plus its gyro noise) or the Earth sensor (``t_s, eps_arcsec, mu_arcsec``: its
  biases plus its noise), from the study's noise model (:mod:`calibopt.sim.noise`, the generator every
  simulation uses).
"""

from __future__ import annotations

from datetime import datetime, timedelta, timezone

import numpy as np
import pandas as pd

from calibopt.calibration import simulate_telemetry
from calibopt.errors import ConfigError
from calibopt.ops.commands import study_epoch
from calibopt.sections import Study
from calibopt.timescales import utc_text
from calibopt.units import ANGLE_UNITS, ARCSEC, RATE_UNITS

#: The epoch of simulated ground-segment time stamps when the study gives none (maneuver.start_utc, orbit epoch).
DEFAULT_EPOCH = datetime(2026, 1, 1, tzinfo=timezone.utc)
#: The ground segment's column names (the README's ``--columns`` example).
GROUND_COLUMNS = ("time_utc", "yaw_deg", "roll_arcsec", "pitch_arcsec")


def epoch_of(study: Study) -> tuple[datetime, str]:
    """The UTC of the record's ``t = 0`` (the first stop's start) and where it came from: the study's, as
    ``calibopt maneuver`` takes it (:func:`calibopt.ops.commands.study_epoch`), else :data:`DEFAULT_EPOCH`."""
    epoch = study_epoch(study)
    if epoch is not None:
        return epoch.first_stop_utc, epoch.source
    return DEFAULT_EPOCH, f"no epoch in the study: {utc_text(DEFAULT_EPOCH)} assumed"


def telemetry_frame(study: Study, seed: int | None = None, ground_segment: bool = False) -> pd.DataFrame:
    """One flight of the study's maneuver (its errors, noise and seed) as a telemetry table."""
    if not study.maneuver.defined:
        raise ConfigError("maneuver.stops_deg", "calibopt simulate flies the study's maneuver, which it does not give",
                          "give maneuver.stops_deg and dwell_s (or fly a design: calibopt run --design)")
    tel = simulate_telemetry(study, 1, seed=seed)[0]
    if not ground_segment:
        return pd.DataFrame({"t_s": tel.t_s, "psi_p_rad": tel.psi_p_rad, "eps_rad": tel.eps_rad,
                             "mu_rad": tel.mu_rad, "lam_rad": tel.lam_rad})
    epoch, _ = epoch_of(study)
    stamps = [utc_text(epoch + timedelta(seconds=float(t))) for t in tel.t_s]
    return pd.DataFrame({"time_utc": stamps, "yaw_deg": np.degrees(tel.psi_p_rad) % 360.0,
                         "roll_arcsec": tel.eps_rad / ARCSEC, "pitch_arcsec": tel.mu_rad / ARCSEC})


def static_log_frame(study: Study, sensor: str, duration_s: float, seed: int | None = None) -> pd.DataFrame:
    """A static log of ``sensor`` (``gyro`` or ``ehs``) over ``duration_s``: the constant the sensor reads at rest
    (the study's gyro drifts, or EHS biases) plus the study's noise of that sensor."""
    n = study.noise
    dt = study.simulation.dt_s
    if sensor == "gyro":
        if not (n.gyro_arw_rad_sqrt_s or n.gyro_white_rad_s):
            raise ConfigError("noise.gyro_arw_<unit>", "a gyro static log needs the gyro noise",
                              "give noise.gyro_arw_deg_sqrt_h (and the bias instability)")
        steps = int(round(duration_s / dt))
        noise = n.generate(study.seed if seed is None else seed, 0, steps, dt, study.loop.w0_rad_s)
        drift = np.array([study.errors.get(f"gyro_drift_{a}_rad_s", 0.0) for a in "xyz"])
        w = (noise[:, 2:5] + drift) / RATE_UNITS["deg_h"]
        t = np.arange(steps) * dt
        return pd.DataFrame({"t_s": t, "wx_deg_h": w[:, 0], "wy_deg_h": w[:, 1], "wz_deg_h": w[:, 2]})
    if sensor != "ehs":
        raise ConfigError("--sensor", f"is {sensor!r}", "give gyro or ehs")
    if not n.ehs_white_rad:
        raise ConfigError("noise.ehs_white_<unit>", "an Earth-sensor static log needs the EHS noise",
                          "give noise.ehs_white_deg")
    m = study.sample_grid.steps_per_sample
    samples = int(round(duration_s / (m * dt)))
    noise = n.generate(study.seed if seed is None else seed, 0, samples * m, dt, study.loop.w0_rad_s)[::m]
    bias = np.array([study.errors.get("ehs_bias_roll_rad", 0.0), study.errors.get("ehs_bias_pitch_rad", 0.0)])
    e = (noise[:, 0:2] + bias) / ANGLE_UNITS["arcsec"]
    return pd.DataFrame({"t_s": np.arange(samples) * m * dt, "eps_arcsec": e[:, 0], "mu_arcsec": e[:, 1]})
