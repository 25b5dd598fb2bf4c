"""Names defined once: the five calibration combinations, the attitude axes, the full error set.

Every layer (estimation, calibration, design, reports, JSON contracts) imports these;
none spells them again.
"""

from __future__ import annotations

#: The five combinations eq. (14) estimates and every estimator returns (keys of ``corrections``):
#: ``ehs_roll = phi_gamma - dx``, ``ehs_pitch = phi_theta - dz`` (eqs. 10, 11, 15) and the drifts.
COMBO_KEYS: tuple[str, ...] = (
    "ehs_roll_rad",
    "ehs_pitch_rad",
    "gyro_drift_x_rad_s",
    "gyro_drift_y_rad_s",
    "gyro_drift_z_rad_s",
)
#: Attitude-error axes, in the order of every per-axis result (roll, yaw, pitch).
AXES: tuple[str, ...] = ("roll", "yaw", "pitch")
#: The full parameter set of the identifiability analysis (rho enters only through phi, eq. 10).
FULL_KEYS: tuple[str, ...] = (
    "phi_gamma_rad",
    "phi_theta_rad",
    "gyro_misalignment_x_rad",
    "gyro_misalignment_y_rad",
    "gyro_misalignment_z_rad",
    "gyro_drift_x_rad_s",
    "gyro_drift_y_rad_s",
    "gyro_drift_z_rad_s",
)
#: Gyro scale-factor errors (eq. 11 with S; dimensionless), optional nuisance of the estimator.
SCALE_FACTOR_KEYS: tuple[str, ...] = ("gyro_scale_factor_x", "gyro_scale_factor_y", "gyro_scale_factor_z")
#: Gyro-axis misalignments (eq. 11; rad) as optional nuisance of the estimator: each moves its model parameter
#: ``gyro_misalignment_<axis>_rad`` together with the EHS bias it is indistinguishable from to first order
#: (:data:`calibopt.estimation.problem.MISALIGNMENT_NUISANCE`), so the five combinations keep their meaning.
MISALIGNMENT_KEYS: tuple[str, ...] = ("misalignment_nuisance_x_rad", "misalignment_nuisance_y_rad",
                                      "misalignment_nuisance_z_rad")
#: Readable labels of the combinations (reports).
COMBO_LABELS: dict[str, str] = {
    "ehs_roll_rad": "EHS roll  φγ − δx",
    "ehs_pitch_rad": "EHS pitch  φθ − δz",
    "gyro_drift_x_rad_s": "gyro drift Dx",
    "gyro_drift_y_rad_s": "gyro drift Dy",
    "gyro_drift_z_rad_s": "gyro drift Dz",
}


def is_rate(key: str) -> bool:
    """Whether a combination key is a rate (rad/s) rather than an angle (rad)."""
    return key.endswith("_rad_s")
