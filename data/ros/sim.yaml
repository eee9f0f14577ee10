# The simulated car on loopback: bridge + controller on python-can's virtual bus.
# festgp-sim-bridge --ros-args --params-file data/ros/sim.yaml
# festgp-controller-node --ros-args --params-file data/ros/sim.yaml
# Both nodes' CAN defaults (CanConfig in festgp/can/bus.py: interface virtual, channel festgp)
# put them on the same bus; give both the same can_interface / can_channel to use another.
festgp_sim:
  ros__parameters:
    track: festgp-trackdrive
    plant: fest18_real
festgp_controller:
  ros__parameters:
    autostart: true
