# The full ablation (issue 5): festgp ablation --out out/ablation [--config default]
# Training and test tracks never overlap; every plant variant of the races keeps the 150 ms
# steering dead time and the 100 ms SLAM latency of fest18_real.
# Team logs instead of laps: recording: {tracks: [...], logs: [BAG], log_map: MAP}, docs/logs.md
recording: {tracks: [trackdrive-11, trackdrive-12], controller: mpc, cautions: [0.7, 0.85], laps: 3,
            plant: fest18_real, seed: 100}
fit: {enabled: true, adam_steps: 150, lbfgs_steps: 10, horizon_s: 0.5}
gp: {n_inducing: 50, steps: 300, step_s: 0.1, min_speed_mps: 4.0}
race:
  test_tracks: [festgp-trackdrive, trackdrive-21]
  plants: [fest18_real, fest18_real_patch, fest18_real_bias]
  seeds: [0, 1]
  controllers: [mpc, gp-mean-mpc, gp-mpc]
  # x the QSS profile within the MPC's acceleration bounds (festgp.mpc.controller); before the
  # delay predictor took the fresh wheel-speed v_x, 0.85 and 0.9 hit 5-44 cones for every controller
  cautions: [0.75, 0.8, 0.825, 0.85, 0.875, 0.9]
  tune_plant: fest18_real
  rmse_caution: 0.85              # model RMSE on a physics-MPC log near the default caution
  laps: 2
horizons_s: [0.5, 1.0, 2.0]
