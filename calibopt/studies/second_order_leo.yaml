# A spacecraft as users fly it: a 550 km circular LEO, a second-order attitude loop (the body tracks the
# commanded frame with natural frequency 0.15 rad/s and damping 0.8: tau 4.17 s, K 0.094 1/s), a 2 Hz Earth
# sensor with white noise 0.03 deg and a Gauss-Markov error 0.01 deg / 300 s, gyros of angle random walk
# 0.003 deg/sqrt(h) and bias instability 0.01 deg/h, 0.5 deg/s slews, a 1 h budget including them; priors (1 sigma)
# of a good modern unit: EHS biases 0.1 deg, gyro-axis misalignment 30 arcsec, drifts 0.05 deg/h; the paper's gains.
# The benchmark of a second-order-loop design study (benchmarks/bench_design.py --study second_order_leo).
name: second_order_leo
description: 550 km LEO, second-order attitude loop (0.15 rad/s, damping 0.8), 2 Hz EHS, 1 h budget.
seed: 20261218
orbit:
  altitude_km: 550.0
gyrocompass:
  gains: {k1: 0.03, k2: 0.2, k3: 0.03}
  stabilisation:
    mode: second_order
    natural_frequency_rad_s: 0.15
    damping: 0.8
noise:
  ehs_sample_period_s: 0.5
  ehs_white_deg: 0.03
  ehs_markov_deg: 0.01
  ehs_markov_time_s: 300.0
  gyro_arw_deg_sqrt_h: 0.003
  gyro_bias_instability_deg_h: 0.01
priors:
  ehs_bias_deg: 0.1
  gyro_misalignment_arcsec: 30.0
  gyro_drift_deg_h: 0.05
maneuver:
  # the four-position maneuver calibopt run flies: 4 x 765 s + 3 slews of 180 s = 3600 s
  stops_deg: [0, 90, 180, 270]
  dwell_s: 765.0
  slew_rate_deg_s: 0.5
calibration:
  window_s: 300.0
design:
  t_max_s: 3600.0
  requirement_arcsec: 30.0
  min_dwell_s: 60.0
  n_stops_min: 2
  n_stops_max: 8
  criterion: expected_error
  starts_per_n: 3
  pareto_t_max_s: [1800, 3600, 7200]
monte_carlo:
  draws: 200
