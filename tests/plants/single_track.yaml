# The example single-track plant (tests/plants/single_track.py) as a plant file: `model` names its
# factory, `car` the festgp car its sensors read through, `sensors` what the car measures (here
# exact and on time but for a 50 ms SLAM latency).
model: tests.plants.single_track:make
car: ../../data/fest18/vehicle.yaml
dt_s: 0.001
sensors:
  slam: {enabled: true, rate_hz: 10.0, latency_s: 0.05, position_noise_m: 0.0, yaw_noise_deg: 0.0, velocity_noise_mps: 0.0}
  imu: {enabled: true, rate_hz: 100.0, yaw_rate_noise_radps: 0.0, yaw_rate_bias_radps: 0.0, accel_noise_mps2: 0.0, accel_bias_mps2: 0.0}
  wheel_speeds: {enabled: true, rate_hz: 100.0, noise_radps: 0.0}
  rack: {enabled: true, rate_hz: 100.0, noise_m: 0.0}
