# The small ablation of `make demo` (a few minutes on 2 cores): one training and one test track,
# one seed, two plant variants, two race cautions.
recording: {tracks: [trackdrive-11], controller: mpc, cautions: [0.7, 0.85], laps: 2, plant: fest18_real,
            seed: 100}
fit: {enabled: true, adam_steps: 60, lbfgs_steps: 0, horizon_s: 0.5}
gp: {n_inducing: 50, steps: 200, step_s: 0.1, min_speed_mps: 4.0}
race:
  test_tracks: [festgp-trackdrive]
  plants: [fest18_real, fest18_real_patch]
  seeds: [0]
  controllers: [mpc, gp-mean-mpc, gp-mpc]
  cautions: [0.8, 0.9]
  tune_plant: fest18_real
  rmse_caution: 0.85
  equal_caution: false  # keeps make demo short
  laps: 2
horizons_s: [0.5, 1.0, 2.0]
