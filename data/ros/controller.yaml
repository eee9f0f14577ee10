# Parameters of the festgp controller node on the car (festgp/ros/controller_node.py, PARAMETERS).
# festgp-controller-node --ros-args --params-file data/ros/controller.yaml
# Only what the car sets differently from the defaults is here; every other parameter takes its
# default from where it is defined: the loop's guards (pose_timeout_s, safe_decel_mps2,
# path_half_width_m, use_odometry_velocity, lateral_kf.*, ...) from LoopConfig
# (festgp/onboard/loop.py), the CAN output's (can_watchdog_s, can_bitrate, ...) from CanConfig
# (festgp/can/bus.py); `ros2 param dump /festgp_controller` lists them all. Node parameters:
#   controller   mpc | gp-mpc | gp-mean-mpc | gp-mpc-online (GP from gp_file, adapted off the
#                timer) | pure-pursuit | stanley (debugging)
#   gp_file      festgp gp train output, for the gp-* controllers
#   mpc_config   data/mpc/<name>.yaml or a path (default: default)
#   delay_mode   predict | nth-command | none (the MPC's delay handling)
#   car_file     "" = data/fest18/vehicle.yaml
#   track        a known track (name or file); "" = /planning/centerline
festgp_controller:
  ros__parameters:
    autostart: true
    controller: mpc
    can_interface: socketcan      # socketcan on the car (bit rate from `ip link`); virtual in sim
    can_channel: can0
