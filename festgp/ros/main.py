"""Entry points of the ROS nodes: ``festgp-controller-node`` and ``festgp-sim-bridge``.

Both take the usual ROS arguments, e.g.::

    festgp-controller-node --ros-args --params-file data/ros/controller.yaml
    festgp-sim-bridge --ros-args -p track:=festgp-trackdrive -p can_channel:=festgp

The controller node configures and activates itself when its ``autostart`` parameter is true
(the shipped params file sets it); otherwise drive it with ``ros2 lifecycle set``.
"""

from __future__ import annotations

import os
import sys

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")


def _run(make_node, after=None) -> int:
    import rclpy  # lazy: optional (extra "ros"), imported after the discovery range is set
    from rclpy.executors import ExternalShutdownException  # lazy: as rclpy

    rclpy.init(args=sys.argv)
    node = make_node()
    try:
        if after is not None and not after(node):
            return 1
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        if rclpy.ok():
            raise  # a real error; after SIGINT/SIGTERM the context is gone mid-callback: quiet
    finally:
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0


def controller_main() -> int:
    from rclpy.lifecycle import TransitionCallbackReturn  # lazy: as rclpy

    from festgp.ros.controller_node import ControllerNode  # lazy: each entry point its own node

    def autostart(node) -> bool:
        if not node.get_parameter("autostart").value:
            node.get_logger().info("waiting for lifecycle transitions (autostart is false)")
            return True
        if node.trigger_configure() != TransitionCallbackReturn.SUCCESS:
            return False
        return node.trigger_activate() == TransitionCallbackReturn.SUCCESS

    return _run(ControllerNode, autostart)


def sim_bridge_main() -> int:
    from festgp.ros.sim_bridge import SimBridgeNode  # lazy: each entry point its own node

    return _run(SimBridgeNode)
