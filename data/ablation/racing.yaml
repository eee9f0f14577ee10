# The full ablation (issue 5) under the MPC's default target-speed rules: every controller races
# the racing line, brakes on the g-g ellipse, keeps the speed limit row and the 24 m/s top speed;
# the caution is the grip caution (default 0.74). The physics-only MPC estimates the steering
# offset online; the GP controllers do not (the GP learns it). Otherwise as default.yaml.
# Each controller's best safe setting is tuned over the grip caution and the path margin: a
# margin m puts the racing line m inside the inner cones and m + 0.5 from the outer ones and
# keeps the car's centre m from the cone lines (the MPC's own: 1.2, 1.7, 1.2). 1.2 -> 1.0 m is
# worth as much lap time as caution 0.74 -> 0.80 (festgp.ablation.bounds, test tracks: target
# 1.122 -> 1.076 and 1.122 -> 1.085 x QSS on festgp-trackdrive; the plant's ceiling on the 1.2 m
# line is 1.031 / 1.056, on the 1.0 m line 0.990 / 1.019); 0.62 and
# 0.86 are left out of the cautions (always slowest / never safe in the run without margins).
# Measured (2026-12-20, 3ef92fb): mpc safe only at 1.2 m, the GP controllers at 1.0 m (0.74);
# at 0.8 m no controller was clean at any caution.
#   festgp ablation --config racing --out out/ablation-racing --workers 2
rules: default
recording: {tracks: [trackdrive-11, trackdrive-12], controller: mpc, cautions: [0.55, 0.74], laps: 3,
            plant: fest18_real, seed: 100}
fit: {enabled: true, adam_steps: 150, lbfgs_steps: 10, horizon_s: 0.5}
# GP pairs every 20 ms on the offline-smoothed velocities, steering rate an input (festgp.gp.data;
# experiments/gp_targets.py): on these logs the 1 s RMSE of physics + GP is half the physics';
# on the small centre-line ablation the same settings made it worse (see festgp.gp.data).
gp: {n_inducing: 50, steps: 300, reference: smoothed, rate_hz: 50.0, step_s: 0.02, min_speed_mps: 4.0,
     features: [vx, vy, r, delta, a, ddelta]}
race:
  test_tracks: [festgp-trackdrive, trackdrive-21]
  plants: [fest18_real, fest18_real_patch, fest18_real_bias]
  seeds: [0, 1]
  controllers: [mpc, gp-mean-mpc, gp-mpc]
  cautions: [0.68, 0.74, 0.8]
  margins_m: [1.2, 1.0, 0.8]
  tune_plant: fest18_real
  rmse_caution: 0.74
  laps: 2
horizons_s: [0.5, 1.0, 2.0]
