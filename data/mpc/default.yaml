# festgp NMPC, physics only (issue 4). Every key is optional; see festgp/mpc/config.py.
# These values are MPCConfig()'s defaults (tests/test_config_defaults.py holds them equal): an
# MPC file of your own (--mpc-config FILE) needs only the keys it changes.
# Horizon and inputs as the thesis's NMPC (5.2.3): N = 40 stages of 50 ms, inputs acceleration and
# steering rate. RK4 with 2 substeps (25 ms) is stable down to the kinematic blend (tested).
model: dynamic
rate_hz: 20.0
horizon: {steps: 40, dt_s: 0.05, substeps: 2}
cost:
  kind: tracking
  contour_weight: 15.0
  lag_weight: 20.0
  speed_weight: 1.0
  progress_weight: 0.0
  accel_weight: 0.02
  steer_rate_weight: 20.0         # 2.0 chattered (+-1 rad/s) with SLAM noise and the 150 ms delay
  steer_rate_speed_scaled: false   # the thesis decoupled speed and steering rate: it tracked better
  lateral_velocity_weight: 0.0
  slack_l1: 200.0
  slack_l2: 200.0
constraints:
  accel_min_mps2: -10.0
  accel_max_mps2: 8.0               # 10 hit a cone leaving the FSG hairpin at caution 0.85
  jerk_max_mps3: 80.0
  track_margin_m: 1.2              # half the car's width (0.7 m) plus 0.5 m to the cone line
                                   # (1.0 hit cones on FSG with the biased, delayed plant)
  footprint_front_m: 1.55          # off-tracking: the outer front corner in a corner of curvature
  footprint_half_width_m: 0.7      # k runs about k l^2 / 2 wide (0.2 m in a 5 m hairpin)
  lateral_limit: vy
  lateral_max: 1.5                 # thesis 5.2.8: |v_y| <= 1.5 m/s
  friction_usage: 0.9
  friction_long_ratio: 1.0
  power_limit: true
  stop_decel_mps2: 6.0
  speed_over_target_mps: 0.3       # the target speed is a (soft) limit too: brake on the straight
  speed_max_mps: 24.0              # 86 km/h: above it, in trackdrive-5's fast kink (25-28 m/s, 2 g
                                   # with the downforce), the car oversteered and spun (9 cones)
# Target speed (tracking cost, and with speed_over_target_mps a soft limit): the QSS profile
# within the accel bounds on a road of 0.74 x the tyres' grip (corners at sqrt(0.74) = 0.86 x
# their QSS speed), braking on a g-g ellipse (full brakes on a straight, less the harder the car
# corners: on the friction circle the target braked in the corner's entry, where the MPC's
# friction ellipse left the car nothing to brake with, and festgp-trackdrive's hairpin after the
# S was entered too fast: 9 cones). The path is the minimum-curvature racing line
# (festgp/track/raceline.py) at least racing_line_margin_m from a corner's inner cones and
# racing_line_outside_margin_m from its outer ones (a mapping lap, or a layout without a line,
# keeps the centre line). Measured with experiments/mpc_fsg.py: see the issue notes.
reference:
  speed_caution: 1.0
  grip_caution: 0.74
  gg_ellipse: brake
  path: racing-line
  racing_line_margin_m: 1.2
  racing_line_outside_margin_m: 1.7
solver:
  sqp_iterations: 1
  first_iterations: 8
  prepare: true                    # assemble the next QP after the command is out (RTI)
  # Advanced step (festgp/mpc/sensitivity.py): the preparation also solves the QP for the plan's
  # predicted state; the step carries that solution to the new estimate by a parametric
  # active-set homotopy (one back-substitution per change of the active set) and solves the QP
  # itself only when that needs more than advanced_step_max_changes. "qp": the QP in every step.
  feedback: advanced-step
  advanced_step_tolerance: 1.0e-4          # row units (m, m/s, 1): a free row violated by more binds
  advanced_step_release_tolerance: 1.0e-4  # a working row's multiplier of the wrong sign: released
  advanced_step_max_changes: 60   # 30 left 1.2 % of GP-MPC steps to the QP (their p99: make bench)
  # PIQP (interior point): 12-19 iterations on every QP of an FSG lap, active bounds or not;
  # OSQP needed up to its cap there (1000 ADMM iterations, 25 ms) in the launch and the corners.
  vehicle_argument: false           # true: one compilation per vehicle structure (sweeps)
  qp_solver: piqp
  piqp_max_iter: 40
  piqp_eps_abs: 1.0e-4
  piqp_eps_rel: 1.0e-3
  piqp_eps_gap: 1.0e-3
  piqp_preconditioner_iter: 2
  osqp_max_iter: 1000              # the time budget is the real cap; 150 left FSG corners unsolved
  # Measured on QPs dumped from closed-loop laps (ideal plant): the OSQP defaults (rho 0.1,
  # eps 1e-4) needed 100-600 ADMM iterations; rho 0.01, eps 1e-3 with scaled termination and a
  # proximal step term of 0.1 need 15-35.
  osqp_eps_abs: 1.0e-3
  osqp_eps_rel: 1.0e-3
  osqp_rho: 0.01
  osqp_adaptive_rho_interval: 25
  osqp_scaled_termination: true
  step_regularization: 0.1
  max_residual: 0.05
  time_budget_ms: 25.0
  first_time_budget_ms: 1000.0
  max_shift_fallbacks: 5
  brake_decel_mps2: 4.0
# The steering answers 150 ms late (thesis 5.2.9) and then follows as a first-order lag; its time
# constant is the plant's assumed 50 ms (data/plants/fest18_real.yaml: measure it on the car, a
# step of the rack command). Predicted as 50 ms more dead time: without it the car ran up to 1.2 m
# wide of a racing line at FSG's corner exits and hit cones (the plan expected to come back).
delay: {mode: predict, actuation_s: 0.15, actuator_time_constant_s: 0.05, command_index: 4,
        prediction_dt_s: 0.01, max_pose_age_s: 0.5}
mapping: {enabled: false, horizon_m: 15.0, target_speed_mps: 12.0}   # thesis 5.2.4: 15 m of centre line
# GP-MPC only (festgp sim --controller gp-mpc --gp FILE): limits tightened by the GP variance
# propagated along the plan (festgp/mpc/uncertainty.py); "enabled: false" = GP mean only.
uncertainty: {enabled: true, track_sigmas: 1.0, lateral_sigmas: 1.0, friction_sigmas: 2.0,
              max_margin_m: 0.6, max_lateral_fraction: 0.6, min_friction_factor: 0.6}
# The steering map's offset (thesis 4.1: never validated; the plant's is 0.4 deg), estimated
# while driving from the yaw rate on near-straight, steady steering (festgp/mpc/calibration.py)
# and taken off the angle sent. The gain is left at 1: the steady-state yaw gain it would come
# from also holds the plant's torque vectoring and load transfer (it read 1.05 for a true 0.95).
# The prior (gain, offset_deg unset) is the model's own steering map: 1 and 0 on the nominal car,
# a fitted car's gain and offset otherwise (a prior of 1 undid a fitted gain of 0.94).
# gp_mode: the GP controllers' mode (online: the offset a change of the rack since the training
# laps adds; "off": the GP alone; see festgp/mpc/config.py Calibration).
calibration: {mode: online, gp_mode: online, estimate_gain: false}
