# The simulated car on loopback: bridge + controller on python-can's virtual bus.
# festgp-sim-bridge --ros-args --params-file data/ros/sim.yaml
# festgp-controller-node --ros-args --params-file data/ros/sim.yaml
festgp_sim:
  ros__parameters:
    track: festgp-trackdrive
    plant: fest18_real
    can_interface: virtual
    can_channel: festgp
festgp_controller:
  ros__parameters:
    autostart: true
    can_interface: virtual
    can_channel: festgp
