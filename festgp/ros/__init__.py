"""ROS 2 (rclpy) layer: the controller node and the simulator bridge. The only package of
festgp that imports rclpy; everything it runs lives in the ROS-free core (:mod:`festgp.onboard`,
:mod:`festgp.mpc`, :mod:`festgp.can`, :mod:`festgp.sim`)."""
