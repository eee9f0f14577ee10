# Every effect off: the plant reproduces the dynamic bicycle model (tested), sensors perfect.
car: ../fest18/vehicle.yaml
dt_s: 0.001
effects:
  double_track: false
  ackermann_geometry: false
  lateral_load_transfer: false
  longitudinal_load_transfer: false
  combined_slip: false
  aero: false
  drivetrain: {enabled: false}
  torque_vectoring: {enabled: false}
  steering_actuator: {enabled: false}
  steering_calibration: {enabled: false}
sensors:
  slam: {enabled: true, rate_hz: 20.0, latency_s: 0.0, position_noise_m: 0.0, yaw_noise_deg: 0.0, velocity_noise_mps: 0.0}
  imu: {enabled: true, rate_hz: 100.0, yaw_rate_noise_radps: 0.0, yaw_rate_bias_radps: 0.0, accel_noise_mps2: 0.0, accel_bias_mps2: 0.0}
  wheel_speeds: {enabled: true, rate_hz: 100.0, noise_radps: 0.0}
  rack: {enabled: true, rate_hz: 100.0, noise_m: 0.0}
