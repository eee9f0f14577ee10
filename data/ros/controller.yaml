# Parameters of the festgp controller node (festgp/ros/controller_node.py, PARAMETERS).
# festgp-controller-node --ros-args --params-file data/ros/controller.yaml
festgp_controller:
  ros__parameters:
    autostart: true
    rate_hz: 20.0
    controller: mpc               # mpc | gp-mpc | gp-mean-mpc | gp-mpc-online (GP from gp_file,
                                  # adapted off the timer) | pure-pursuit | stanley (debugging)
    gp_file: ""                   # festgp gp train output, for the gp-* controllers
    mpc_config: default           # data/mpc/<name>.yaml or a path
    delay_mode: predict           # predict | nth-command | none
    car_file: ""                  # "" = data/fest18/vehicle.yaml
    track: ""                     # a known track (name or file); "" = /planning/centerline
    pose_timeout_s: 0.35
    safe_decel_mps2: 4.0
    use_odometry_velocity: true   # false: v_y from the lateral-velocity Kalman filter
    path_half_width_m: 1.5
    can_interface: socketcan      # socketcan on the car; virtual in simulation
    can_channel: can0
    can_bitrate: 500000
    can_watchdog_s: 0.25
