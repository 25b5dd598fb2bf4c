"""Values of the source paper used by the tests, with their provenance.

Source: "Spatial orbital gyrocompass", Cosmic Research (Kosmicheskie
Issledovaniya) 62(1), 2024, as restated in docs/paper.md
("The paper's worked example (Fig. 3)"). Copied here so the tests read nothing outside the repository.
"""

from calibopt.units import ARCMIN, ARCSEC, DEG

#: Fig. 3 example: EHS errors phi_gamma, phi_theta (read as degrees).
PHI_GAMMA_RAD = 1.0 * DEG
PHI_THETA_RAD = 1.5 * DEG
#: Gyro drifts Dx, Dy, Dz [arcsec/s].
DRIFT_RAD_S = (0.5 * ARCSEC, 1.0 * ARCSEC, 1.5 * ARCSEC)
#: Gyro-axis misalignment dx, dy, dz [arcmin].
MISALIGNMENT_RAD = (3.0 * ARCMIN, 5.0 * ARCMIN, 7.0 * ARCMIN)
#: Gains k1 = k3 = 0.03 1/s, k2 = 0.2 1/s (reading of the scan's "02").
K1, K2, K3 = 0.03, 0.2, 0.03
#: Post-calibration errors of Fig. 3: gamma, psi, theta = -3', -5', -7' (eq. 15).
POST_CALIBRATION_RAD = {"roll": -3.0 * ARCMIN, "yaw": -5.0 * ARCMIN, "pitch": -7.0 * ARCMIN}
#: The paper gives no orbit; the studies use 500 km circular: w0 = 1.1068e-3 rad/s.
W0_LEO_RAD_S = 1.1068e-3
