"""What runs on the car, free of ROS: the control loop with its input guards and the
lateral-velocity estimator. :mod:`festgp.ros` wraps it in rclpy nodes; bag replay drives it
straight from a rosbag2 file."""
