# The worked example of the source paper (Fig. 3): deliberately exaggerated
# instrument errors, four-position calibration at 0/90/180/270 deg, repeated.
#
# Values from the paper (docs/paper.md, "The paper's worked example (Fig. 3)"):
#   phi_gamma = 1.0 deg, phi_theta = 1.5 deg (the scan's units read as degrees;
#   put here as EHS biases, mounting error zero: only the sum enters, eq. 10),
#   Dx, Dy, Dz = 0.5, 1.0, 1.5 arcsec/s, dx, dy, dz = 3, 5, 7 arcmin,
#   k1 = k3 = 0.03 1/s, k2 = 0.2 1/s.
# Chosen here (the paper gives no orbit or dwell):
#   circular orbit at 500 km (w0 = 1.1068e-3 rad/s); dwell 1800 s per stop so the
#   transients, which eq. (14) amplifies by (w0 + k2)/w0 ~ 182, have died out;
#   the recursive mean over the last 600 s of each stop; two passes.
name: paper_fig3
description: Source paper's Fig. 3 example, four-position calibration repeated twice.
seed: 20240101
orbit:
  altitude_km: 500.0
gyrocompass:
  gains: {k1: 0.03, k2: 0.2, k3: 0.03}
  stabilisation: {mode: ideal}
errors:
  ehs:
    bias_roll_deg: 1.0
    bias_pitch_deg: 1.5
  gyro:
    misalignment_x_arcmin: 3.0
    misalignment_y_arcmin: 5.0
    misalignment_z_arcmin: 7.0
    drift_x_arcsec_s: 0.5
    drift_y_arcsec_s: 1.0
    drift_z_arcsec_s: 1.5
maneuver:
  stops_deg: [0, 90, 180, 270]
  dwell_s: 1800
  slew_rate_deg_s: 1.0
calibration:
  method: four-position   # the paper's eq. (14); calibopt's default is lsq
  passes: 2
  window_s: 600
  verify_s: 3000
simulation:
  dt_s: 0.2
  record_every: 5
