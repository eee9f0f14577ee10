# fest18_real with 50 ms more steering dead time than the MPC's delay model assumes (200 ms
# against 150 ms). Only effects.steering_actuator.dead_time_s differs.
car: ../fest18/vehicle.yaml
dt_s: 0.001
effects:
  double_track: true
  ackermann_geometry: true
  lateral_load_transfer: true
  longitudinal_load_transfer: true
  roll_stiffness_front_fraction: 0.5
  combined_slip: true
  aero: true
  drivetrain: {enabled: true, time_constant_s: 0.04, max_brake_decel_mps2: 15.0, brake_front_fraction: 0.6}
  torque_vectoring: {enabled: true, gain_nm_per_rad: 800.0, speed_full_mps: 10.0}
  steering_actuator: {enabled: true, dead_time_s: 0.200, time_constant_s: 0.05, rate_limit_radps: 1.0}
  steering_calibration: {enabled: true, offset_deg: 0.4, gain: 0.95}
  friction_patches: []
sensors:
  slam: {enabled: true, rate_hz: 10.0, latency_s: 0.100, position_noise_m: 0.03, yaw_noise_deg: 0.3, velocity_noise_mps: 0.05}
  imu: {enabled: true, rate_hz: 100.0, yaw_rate_noise_radps: 0.005, yaw_rate_bias_radps: 0.003, accel_noise_mps2: 0.15, accel_bias_mps2: 0.05}
  wheel_speeds: {enabled: true, rate_hz: 100.0, noise_radps: 0.3}
  rack: {enabled: true, rate_hz: 100.0, noise_m: 2.0e-5}
