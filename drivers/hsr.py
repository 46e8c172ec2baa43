"""The real Toyota HSR behind zenoh-bridge-ros2dds: the zenoh driver with trajectory-controller points.

Topic names come from cfg.robot.topics (ROS 2 names without the leading '/', as the bridge maps
them) under cfg.robot.namespace; connect cfg.zenoh.endpoint to the bridge's zenoh router
(`clickbot --set robot.kind=hsr --set zenoh.endpoint=tcp/<robot>:7447 ...`).

Differences from the simulator, both on the command side:
- ROS trajectory controllers need positions in a streamed point, so each velocity point also
  carries q + qdot*dt (the position one control period ahead).
- The HSR's gripper force grasp is an action in ROS 2; here it is a Float64 force on
  cfg.robot.topics.gripper_grasp, which needs a small relay node on the robot (not part of this
  project). Untested on a real HSR: nobody here has one.
"""
from __future__ import annotations

from drivers.zenoh_driver import ZenohDriver


class HSRDriver(ZenohDriver):
    velocity_points_with_positions = True
