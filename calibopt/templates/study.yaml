# calibopt study: a commented template of every section (written by calibopt init).
# Units are in the keys: angles _rad/_deg/_arcmin/_arcsec, rates _rad_s/_deg_s/_deg_h/_arcsec_s,
# times _s. Values shown are the defaults unless marked "example"; commented keys are optional.
# Every field: docs/study-format.md. Run: calibopt run THIS_FILE; design: calibopt design THIS_FILE.
name: my_study
description: A low Earth orbit calibration with realistic sensor noise (edit me).
seed: 1                      # example; every random draw comes from it (0 by default)

orbit:                       # give exactly one of w0_rad_s or altitude_km (or tle, omm, ephemeris)
  altitude_km: 500.0         # example; w0 = sqrt(mu / (R_E + h)^3)
  # w0_rad_s: 1.1068e-3
  # eccentricity: 0.001      # eccentric orbit (default 0, circular): w0_rad_s is then the mean motion and
                             # altitude_km the semi-major axis less R_E; the orbital frame turns at the
                             # true-anomaly rate (time t = 0 of the telemetry is the epoch of these elements)
  # argument_of_perigee_deg: 0.0
  # mean_anomaly_at_t0_deg: 0.0
  # tle: ["1 25544U 98067A   19343.69339541  .00001764  00000-0  38792-4 0  9991",
  #       "2 25544  51.6439 211.2001 0007417  17.6667  85.6398 15.50103472202482"]
  #                          # or a two-line element set (instead of all of the above), propagated by SGP4
  # inclination_deg: 51.6    # the real Earth: with an inclination the elements are osculating at t = 0 and
                             # flown with J2 (the orbital frame also turns about the local vertical)
  # raan_deg: 0.0            # right ascension of the ascending node (with inclination)
  # argument_of_latitude_at_t0_deg: 0.0  # where a circular orbit starts (with inclination)
  # gravity: j2              # point_mass | j2 (default: j2 with an inclination, else the paper's point mass)
  # omm: iss_omm.json        # or an OMM (JSON, XML, CSV or KVN; file relative to this study), by SGP4
  # ephemeris: orbit.csv     # or the spacecraft's own ephemeris: CSV t_s,x_m,y_m,z_m,vx_m_s,vy_m_s,vz_m_s
                             # (inertial, SI) or a CCSDS OEM; it must cover the record
  # t0_utc: "2019-12-09T16:38:29Z"  # t = 0 of a TLE/OMM (default its epoch) or an OEM (default its first state)

gyrocompass:
  gains: {k1: 0.03, k2: 0.2, k3: 0.03}   # required [1/s]; the paper's operational gains (eq. 9)
  # onboard_orbital_rate_rad_s: 1.1068e-3  # the on-board algorithm's w0; default: the (mean) orbital rate
  # onboard_orbital_rate_mode: constant    # constant | navigation (|r x v| / r^2 about the normal, from
                                           # on-board navigation) | navigation_vector (the orbital frame's whole
                                           # angular velocity, its turning about the vertical included)
  # onboard_kinematics: small_angle        # small_angle (eq. 9 as printed) | rotation (the flight software keeps
                                           # its frame as a DCM/quaternion; finite or second_order loops)
  stabilisation:
    mode: ideal              # ideal | finite | second_order (the body tracks the commanded frame)
    # time_constant_s: 2.0   # finite: rate-loop time constant (default 2 s) ...
    # attitude_gain_1_s: 0.2 # ... and attitude gain on the gyrocompass error (default 0.2 1/s)
    # natural_frequency_rad_s: 0.2   # second_order: natural frequency ...
    # damping: 0.7                   # ... and damping ratio (tau = 1/(2 zeta wn), K = wn/(2 zeta))

errors:                      # the true instrument errors of the simulated spacecraft (all 0 by default)
  ehs:
    mount_roll_deg: 0.0
    mount_yaw_deg: 0.0
    mount_pitch_deg: 0.0
    bias_roll_deg: 0.1       # example
    bias_pitch_deg: -0.08    # example
  gyro:
    misalignment_x_arcsec: 20.0   # example
    misalignment_y_arcsec: -15.0  # example
    misalignment_z_arcsec: 25.0   # example
    drift_x_deg_h: 0.05      # example
    drift_y_deg_h: -0.04     # example
    drift_z_deg_h: 0.03      # example
    scale_factor_x_ppm: 0.0
    scale_factor_y_ppm: 0.0
    scale_factor_z_ppm: 0.0
  initial_attitude:
    roll_deg: 0.0
    yaw_deg: 0.0
    pitch_deg: 0.0

noise:                       # leave a term out for no such noise (calibopt noise-fit writes this section)
  ehs_sample_period_s: 1.0   # example; a multiple of simulation.dt_s (default: dt_s)
  ehs_white_deg: 0.02        # example; 1 sigma per sample
  ehs_markov_deg: 0.01       # example; first-order Gauss-Markov, 1 sigma ...
  ehs_markov_time_s: 300.0   # ... and its correlation time
  gyro_arw_deg_sqrt_h: 0.002 # example; angle random walk
  # gyro_white_rad_s: 1.0e-6           # white rate noise per RK4 step
  # gyro_bias_markov_deg_h: 0.005      # bias instability as a Gauss-Markov rate error ...
  # gyro_bias_markov_time_s: 600.0     # ... and its correlation time
  # gyro_bias_random_walk_deg_h_sqrt_h: 0.001
  # ehs_periodic: {roll_deg: 0.01, pitch_deg: 0.01, roll_phase_deg: 0, pitch_phase_deg: 0, harmonic: 1,
  #                arg_latitude_at_t0_deg: 0}   # A cos(n u + phase) in the argument of latitude u
  # Datasheet terms instead of the model terms (converted as docs/study-format.md says):
  # gyro: {arw_deg_sqrt_h: 0.002, bias_instability_deg_h: 0.003, bias_instability_averaging_time_s: 300}
  # ehs: {accuracy_deg: 0.06, accuracy_sigma_level: 3, sample_rate_hz: 1}
  # or the same as flat keys:
  # gyro_bias_instability_deg_h: 0.003
  # gyro_bias_instability_averaging_time_s: 300
  # ehs_accuracy_deg: 0.06
  # ehs_accuracy_sigma_level: 3
  # ehs_sample_rate_hz: 1

maneuver:                    # the calibration maneuver: yaw stops, their dwell, the slew rate
  stops_deg: [0, 90, 180, 270]
  dwell_s: 600.0             # example; per stop
  slew_rate_deg_s: 1.0
  # slew_acceleration_deg_s2: 0.05   # acceleration limit: trapezoid / triangle slews (default: the rate steps)
  start_yaw_deg: 0.0         # the operational attitude before the maneuver (the entry slew; in the design's budget)
  end_yaw_deg: 0.0           # and after it (the exit slew)
  # start_utc: '2026-12-18T10:00:00Z'   # UTC of the first command (the command table's UTC times, the AEM)
  # per-stop records instead of stops_deg + dwell_s (calibopt design writes these):
  # stops: [{yaw_deg: 0, dwell_s: 600}, {yaw_deg: 120, dwell_s: 600, gains: {k1: 0.03, k2: 0.2, k3: 0.03}}]
  #   (a record's direction: shortest | positive | negative, the way the slew into the stop turns)
  # exit_direction: shortest   # the way the exit slew turns: shortest | positive | negative

calibration:
  method: lsq                # lsq | four-position (the paper's eq. 14) | stop-average
  passes: 2
  verify_s: 3000.0           # verification flight at yaw 0 after each pass
  # window_s: 300.0          # averaging window at the end of each stop (default: the second half)

estimation:
  loss: l2                   # l2 | huber
  huber_threshold_sigma: 3.0
  max_iterations: 10
  slews: auto                # auto | model | reset
  # gyro_scale_factor_ppm: 200    # gyro scale factors as nuisance with this 1 sigma prior (or [x, y, z])
  # fit_stabilisation: false      # true: fit the attitude loop's frequency and damping (the spec as prior) ...
  # stabilisation_prior_percent: 20   # ... known to this relative 1 sigma
  # scale_factor_prior_ppm: 200   # the older spelling of the same (one value)
  # bounds: {ehs_roll_deg: 1.0, ehs_pitch_deg: 1.0, gyro_drift_x_deg_h: 1.0, gyro_drift_y_deg_h: 1.0,
  #          gyro_drift_z_deg_h: 1.0}    # instrument-spec bounds |c| <= value

priors:                      # 1 sigma of the errors drawn per Monte Carlo draw (calibopt design); 0 by default
  ehs_bias_deg: 0.1          # example
  ehs_mount_deg: 0.0
  gyro_misalignment_arcsec: 30.0  # example
  gyro_drift_deg_h: 0.05     # example
  # gyro_scale_factor_ppm: 200 # scale factors: drawn, and the design plans for an estimator that fits them
  initial_attitude_deg: 0.0

design:                      # calibopt design: the optimal maneuver against the four-position method
  t_max_s: 3300.0            # example; required for calibopt design (slews included, entry and exit too)
  # requirement_arcsec: 30   # RMS post-calibration error allowed beyond the misalignment floor (the review page)
  min_dwell_s: 60.0
  n_stops_min: 2
  n_stops_max: 8
  criterion: expected_error  # expected_error | A | D | E | modified_E
  axis_weights: {roll: 1.0, yaw: 1.0, pitch: 1.0}
  starts_per_n: 3
  optimise_gains: auto       # auto | yes | no
  zeta_min: 0.5
  robust_mode: average       # average | worst (with robust_noise_scales)
  slew_robust: true          # stops-only error no worse than four-position's (if the slew model is rejected)
  # pareto_t_max_s: [1200, 3300, 8000]   # time budgets of a Pareto sweep
  # robust_noise_scales: [0.5, 1, 2]     # design robust to these noise multipliers
  # robust: expected                     # expected | worst: plan over what is not known yet (design.uncertain)
  # uncertain:                           # the prior: uniform ranges (give the ones not known)
  #   noise_scale: [0.7, 2.0]            # every noise sigma times a factor in [low, high]
  #   gyro_scale_factor_ppm: 300         # gyro scale factors' 1 sigma up to this (from priors.gyro_scale_factor_ppm)
  #   loop_natural_frequency_percent: 30 # a finite loop's natural frequency off by up to 30 %
  #   loop_damping_percent: 20           # ... and its damping by up to 20 %
  # data_gaps_s: [[600, 900], [2000, 2300]]  # Earth sensor blind (sun, moon) [s from the window's start]
  # data_gaps_utc: [['2026-12-18T10:10:00Z', '2026-12-18T10:15:00Z']]  # the same in UTC (with maneuver.start_utc)
  # keep_out_yaw_deg: [[60, 120]]      # no stop in these yaw ranges (slews may pass through)
  # keep_out_slews: false             # true: the slews keep out of them too (turning the long way round)

monte_carlo:
  draws: 200
  chunk: 25
  # seed: 1                  # default: the study's seed

telemetry:                   # how calibopt estimate reads telemetry files (the command line overrides)
  # columns: {t_s: time_s, psi_p: yaw_deg, eps: roll_arcsec, mu: pitch_arcsec}
  # units: deg               # angle unit of columns without a unit suffix
  # time_tolerance_s: 0.02   # snap jittered time stamps onto the sample grid
  # time_scale: utc          # utc | tai | gps: the scale of absolute time stamps (default: the column's name)

simulation:
  # dt_s: 0.2                # RK4 step; default: the largest step <= 0.2 s that divides the EHS sample period
  telemetry_every: 1
  backend: auto              # auto | compiled | vm
  record_every: 5
