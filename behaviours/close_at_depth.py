"""CloseAtDepth: the VOSVS benchmark's depth test, the gripper closed at the estimated depth, no grasp.

After Servo and Depth, the open gripper is moved over the object's box (the grasp centre's offset
from the camera is the robot description's), lowered until its fingertips are `grasp.close_reach_m`
past the estimated top, closed, opened again and lifted back. No grasp planning, no lift with the
object: whether the fingers closed on the object without touching its support (the paper's DE
success) is for the scorer to judge. A lowering that stops short on contact closes where it stopped: a depth estimate
too far puts the fingers onto the support, which is what the test counts.
"""
from __future__ import annotations

import logging

import numpy as np

from behaviours import keys
from behaviours.async_task import AsyncTask
from behaviours.failure import TaskAborted
from behaviours.grasp import fingertip_depth_in_camera, grasp_offset_in_camera
from models.grasp import lowering_above_floor
from models.servo import box_centre

log = logging.getLogger(__name__)


def point_on_ray(pixel, depth_m: float, cam) -> np.ndarray:
    """The camera-frame point at depth_m along the pinhole ray through `pixel`."""
    u, v = pixel
    return np.array([(u - cam.cx) / cam.fx * depth_m, (v - cam.cy) / cam.fy * depth_m, depth_m])


class CloseAtDepth(AsyncTask):
    task_name = "close"
    reads = (keys.TARGET, keys.DEPTH)

    async def run(self) -> None:
        target = self.bb.get(keys.TARGET)
        depth = self.bb.get(keys.DEPTH)
        if target is None or depth is None or depth.box is None:
            raise TaskAborted("close", "no target, depth or box on the blackboard")
        cfg, driver, label = self.cfg, self.driver, target.label
        await driver.open_gripper()
        d = depth.depth_from(driver.camera_pose("hand"))
        top = point_on_ray(box_centre(depth.box), d, cfg.robot.hand_camera)
        sideways = top[:2] - grasp_offset_in_camera()[:2]
        await driver.move_camera_by(np.array([sideways[0], sideways[1], 0.0, 0.0, 0.0, 0.0]))
        tips = fingertip_depth_in_camera()
        reach = cfg.grasp.close_reach_m
        lower = lowering_above_floor(d + reach - tips, driver.camera_pose("hand"), tips, cfg.grasp.floor_clearance_m)
        made = await driver.move_camera_by(np.array([0.0, 0.0, lower, 0.0, 0.0, 0.0]))
        log.info("%s: %s: closing with the fingertips %.0f mm past the estimated top (%.3f m; lowered %.0f of "
                 "%.0f mm)", self.name, label, reach * 1000, d, float(made[2]) * 1000, lower * 1000)
        await driver.grasp(cfg.robot.gripper.grasp_force_n)
        await self.emit("closed", label)
        await driver.open_gripper()
        await driver.move_camera_by(np.array([-sideways[0], -sideways[1], -float(made[2]), 0.0, 0.0, 0.0]))
