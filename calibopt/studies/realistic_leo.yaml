# The reference case of docs/design.md: a realistic LEO calibration, optimised against
# the four-position method at equal total time.
#   circular orbit w0 = 1.1068e-3 rad/s; EHS white noise 0.02 deg (1 sigma per 1 s sample)
#   plus Gauss-Markov 0.01 deg with a 300 s correlation time, both axes; gyro angle random
#   walk 0.002 deg/sqrt(h); priors (1 sigma): EHS biases 0.1 deg, gyro-axis misalignment
#   30 arcsec, drifts 0.05 deg/h; slew rate 1 deg/s; T_max = 3300 s including slews;
#   operational gains k1 = k3 = 0.03 1/s, k2 = 0.2 1/s (the paper's).
name: realistic_leo
description: Realistic LEO calibration design against the four-position method at 3300 s.
seed: 20261212
orbit:
  w0_rad_s: 1.1068e-3
gyrocompass:
  gains: {k1: 0.03, k2: 0.2, k3: 0.03}
noise:
  ehs_sample_period_s: 1.0
  ehs_white_deg: 0.02
  ehs_markov_deg: 0.01
  ehs_markov_time_s: 300.0
  gyro_arw_deg_sqrt_h: 0.002
priors:
  ehs_bias_deg: 0.1
  gyro_misalignment_arcsec: 30.0
  gyro_drift_deg_h: 0.05
maneuver:
  # the four-position maneuver calibopt run flies: 4 x 757.5 s + 3 slews of 90 s = 3300 s (the design's four-position
  # reference keeps 4 x 735 s: its exit slew from 270 deg back to the operational yaw 0 is in the 3300 s budget)
  stops_deg: [0, 90, 180, 270]
  dwell_s: 757.5
  slew_rate_deg_s: 1.0
calibration:
  window_s: 300.0
design:
  t_max_s: 3300.0
  requirement_arcsec: 30.0   # RMS post-calibration error allowed beyond the misalignment floor (review page)
  min_dwell_s: 60.0
  n_stops_min: 2
  n_stops_max: 8
  criterion: expected_error
  starts_per_n: 3
  pareto_t_max_s: [1200, 2000, 3300, 5000, 8000, 13000, 20000]
monte_carlo:
  draws: 200
simulation:
  dt_s: 0.2
