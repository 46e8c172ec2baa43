"""CloseAtDepth: the VOSVS benchmark's depth test, the gripper closed at the estimated depth, no grasp.

After Servo and Depth, the open gripper is brought over the object's top and lowered until its
fingertips are `grasp.close_reach_m` past the estimated top, closed, opened again and lifted back.
No lift with the object: whether the fingers closed on the object without touching its support (the
paper's DE success) is for the scorer to judge. A lowering that stops short on contact closes where
it stopped: a depth estimate too far puts the fingers onto the support, which is what the test counts.

The estimate is ClickBot's, as Grasp makes it (`grasp.close_locate_top`, on by default): Grasp's
approach (behaviours/grasp.py: down to grasp.above_m over Depth's estimate, the object servoed under
the gripper, the paper's quarter turn to the narrowest side, the top triangulated from the turn's
views where they agree) puts the gripper over the top, so the test closes where a pick would. Off,
the gripper closes straight at Depth's estimate over Depth's last box (the benchmark's first runs:
Depth alone closed 0-25 mm above six of 24 objects, docs/experiments/2026-12-17-paper-experiments.md).
A failure of the approach (the object lost while turning, views that disagree) is a Grasp failure
for TFOD, as in a pick.
"""
from __future__ import annotations

import logging

import numpy as np

from behaviours import keys
from behaviours.failure import TaskAborted
from behaviours.grasp import Grasp, fingertip_depth_in_camera, grasp_offset_in_camera
from models.grasp import lowering_above_floor
from models.servo import box_centre

log = logging.getLogger(__name__)


def point_on_ray(pixel, depth_m: float, cam) -> np.ndarray:
    """The camera-frame point at depth_m along the pinhole ray through `pixel`."""
    u, v = pixel
    return np.array([(u - cam.cx) / cam.fx * depth_m, (v - cam.cy) / cam.fy * depth_m, depth_m])


class CloseAtDepth(Grasp):
    task_name = "close"
    swap_guard = False
    writes = ()                                   # reads Grasp's: L+ (its servo), the target, the depth
    closes_on_ungraspable = True                  # the test is the depth: a tray too wide to hold is closed on

    async def run(self) -> None:
        target = self.bb.get(keys.TARGET)
        depth = self.bb.get(keys.DEPTH)
        if target is None or depth is None or depth.box is None:
            raise TaskAborted("close", "no target, depth or box on the blackboard")
        cfg, driver, label = self.cfg, self.driver, target.label
        if cfg.grasp.close_locate_top:
            ready = await self.approach(label, depth)
            d, descended, how = ready.depth_m, ready.descended_m, "located" if ready.located else "Depth's"
            sideways = np.zeros(2)
        else:
            await driver.open_gripper()
            d, descended, how = depth.depth_from(driver.camera_pose("hand")), 0.0, "Depth's"
            top = point_on_ray(box_centre(depth.box), d, cfg.robot.hand_camera)
            sideways = top[:2] - grasp_offset_in_camera()[:2]
            await driver.move_camera_by(np.array([sideways[0], sideways[1], 0.0, 0.0, 0.0, 0.0]))
        tips = fingertip_depth_in_camera()
        reach = cfg.grasp.close_reach_m
        lower = lowering_above_floor(d + reach - tips, driver.camera_pose("hand"), tips, cfg.grasp.floor_clearance_m)
        made = await driver.move_camera_by(np.array([0.0, 0.0, lower, 0.0, 0.0, 0.0]))
        log.info("%s: %s: closing with the fingertips %.0f mm past the %s top (%.3f m; lowered %.0f of %.0f mm)",
                 self.name, label, reach * 1000, how, d, float(made[2]) * 1000, lower * 1000)
        await driver.grasp(cfg.robot.gripper.grasp_force_n)
        await self.emit("closed", label)
        await driver.open_gripper()
        await driver.move_camera_by(np.array([-sideways[0], -sideways[1], -float(made[2]) - descended,
                                              0.0, 0.0, 0.0]))
