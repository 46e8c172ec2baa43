"""Acting on the head RGB-D map (`find.camera: head`): go to a mapped object, the map in place of Depth.

- `GoToMapped`: the base turns to face the mapped point and drives so that the hand camera, in the
  find pose (the arm goes there meanwhile), is over it, then lowers the camera to
  `find.approach_height_m` above it (a placement target: the camera stops `place.standoff_m` beside
  it at the find pose's height, where the object held ahead of the camera does not hide it); there
  the hand camera looks for the label, and the box nearest where the point projects becomes the
  target Servo (or the placement servo) starts from. Not seen there: the servo task's failure
  criterion (the hand image is saved), and the map forgets it there (a moved bin or person is looked
  for afresh by the next HeadFind). Seen there inside a placement target's box: it is tidied already
  (a bin moved with it in), the map puts that target there and the pass ends (TaskAborted).
- `MapDepth`: the Depth task's result from the map: the mapped point's depth along the hand camera's
  optical axis, at the box Servo ended on (the paper: "the map replaces the Depth task").
- `ForgetMapped`: the grasped object leaves its place in the map.
"""
from __future__ import annotations

import asyncio
import logging

import numpy as np

from behaviours import keys
from behaviours.async_task import AsyncTask
from behaviours.depth import DepthResult
from behaviours.failure import TaskAborted, TaskFailure
from behaviours.find import base_yaw, wrap_angle
from behaviours.head_find import head_map
from behaviours.placement_labels import is_placement_label
from behaviours.target import Target, failure_image, inside
from drivers import kinematics
from models.head_map import PinholeCamera, Sighting, to_camera
from models.servo import box_centre

log = logging.getLogger(__name__)


def base_move_over(point, camera_pose, base_pose) -> tuple[float, float]:
    """The base translation (its own frame, m) that brings the camera's position over `point` in x, y."""
    delta = np.asarray(point, dtype=float)[:2] - np.asarray(camera_pose, dtype=float)[:2, 3]
    rot = np.asarray(base_pose, dtype=float)[:2, :2]
    dx, dy = rot.T @ delta
    return float(dx), float(dy)


def heading_to(point, base_pose) -> float:
    """The base turn (rad) that faces `point` (odom x, y)."""
    d = np.asarray(point, dtype=float)[:2] - np.asarray(base_pose, dtype=float)[:2, 3]
    return wrap_angle(float(np.arctan2(d[1], d[0])) - base_yaw(base_pose))


class GoToMapped(AsyncTask):
    """Drive to the mapped target (TARGET, or PLACEMENT with placement=True) and find it with the hand camera."""

    task_name = "servo"
    reads = (keys.TARGET, keys.PLACEMENT)
    writes = (keys.TARGET, keys.PLACEMENT)

    def __init__(self, name: str = "GoToMapped", placement: bool = False):
        super().__init__(name)
        self.placement = placement
        if placement:
            self.task_name = "place"

    async def run(self) -> None:
        key = keys.PLACEMENT if self.placement else keys.TARGET
        target = self.bb.get(key)
        if target is None or target.point is None:
            raise TaskAborted(self.task_name, "no mapped target on the blackboard")
        cfg, driver = self.cfg, self.driver
        arm = asyncio.ensure_future(driver.go_to_pose(cfg.find.pose))   # the arm moves while the base does
        try:
            await asyncio.sleep(0)             # the arm's trajectory is sent before the base moves
            await self.drive_to(target)
        finally:
            await arm
        if not self.placement:
            await self.check_not_tidied(target)
        above = float(to_camera(target.point, driver.camera_pose("hand"))[2]) - cfg.find.approach_height_m
        if not self.placement and abs(above) > 0.01:
            await driver.move_camera_by(np.array([0.0, 0.0, above, 0.0, 0.0, 0.0]))
        await driver.stop()
        after = driver.joint_state().stamp
        frame = await driver.latest_frame("hand", newer_than=after, timeout=cfg.robot.frame_timeout_s)
        dets = await self.services.perception.detect(frame, [target.label])
        if not dets:                       # not where the map has it: the next HeadFind looks for it afresh
            if target.map_id is not None:
                head_map(self.services).remove(target.map_id)
            raise TaskFailure(self.task_name, f"{target.label} not detected over its mapped place",
                              [failure_image(frame)], labels=(target.label,), missed=True)
        camera = PinholeCamera.hand(cfg.robot.hand_camera)
        pixel = camera.project(to_camera(target.point, frame.camera_pose))
        near = pixel if pixel is not None else (camera.cx, camera.cy)
        best = min(dets, key=lambda d: float(np.linalg.norm(box_centre(d.box) - np.asarray(near))))
        self.bb.set(key, Target(target.label, tuple(map(float, best.box)), float(best.score), frame.stamp,
                                np.asarray(frame.camera_pose, dtype=float), target.point, target.map_id))
        log.info("%s: over %s, %.0f px from where the map puts it", self.name, target.label,
                 float(np.linalg.norm(box_centre(best.box) - np.asarray(near))))


    async def check_not_tidied(self, target) -> None:
        """From the find pose's height (where a bin is whole in view): the target seen inside a placement
        target's box is tidied already (a bin moved with it in, to where the map has no bin): the map
        puts that target there and the pass ends."""
        driver = self.driver
        await driver.stop()
        frame = await driver.latest_frame("hand", newer_than=driver.joint_state().stamp,
                                          timeout=self.cfg.robot.frame_timeout_s)
        seen = await self.services.perception.detect(frame, None)
        camera = PinholeCamera.hand(self.cfg.robot.hand_camera)
        pixel = camera.project(to_camera(target.point, frame.camera_pose))
        mine = [d for d in seen if d.label == target.label]
        if pixel is None or not mine:
            return
        best = min(mine, key=lambda d: float(np.linalg.norm(box_centre(d.box) - np.asarray(pixel))))
        holder = next((d for d in seen if is_placement_label(d.label, self.cfg.place)
                       and inside(box_centre(best.box), d.box)), None)
        if holder is not None:
            head_map(self.services).observe([Sighting(holder.label, np.asarray(target.point, dtype=float),
                                                      float(holder.score), tuple(holder.box))], frame.stamp)
            raise TaskAborted(self.task_name, f"{target.label} lies in {holder.label}: tidied already")

    async def drive_to(self, target) -> None:
        """Face the mapped point, then drive so that the hand camera in the find pose (where the arm is
        going) is over it, or `place.standoff_m` beside a placement target."""
        cfg, driver = self.cfg, self.driver
        turn = heading_to(target.point, driver.base_pose())
        if abs(turn) > 0.05:               # face it first: the base then drives straight at it, not past a bin
            await driver.move_base_relative(0.0, 0.0, turn)
        base = np.asarray(driver.base_pose(), dtype=float)
        camera = kinematics.camera_pose(kinematics.pose_joints(cfg.find.pose), base, "hand")
        goal = np.asarray(target.point, dtype=float).copy()
        if self.placement:                 # beside it: the held object hangs ahead of the camera and hides that
            goal[:2] = min((goal[:2] + side * cfg.place.standoff_m * base[:2, 1] for side in (1.0, -1.0)),
                           key=lambda g: float(np.linalg.norm(g - camera[:2, 3])))
        dx, dy = base_move_over(goal, camera, base)
        try:
            await driver.move_base_relative(dx, dy, 0.0)
        except TimeoutError as exc:        # a cup or a bin in the base's way: the hand camera looks from here
            log.warning("%s: %s; looking for %s from here", self.name, exc, target.label)


class MapDepth(AsyncTask):
    """DEPTH from the mapped point seen from where Servo left the hand camera."""

    task_name = "depth"
    reads = (keys.TARGET,)
    writes = (keys.DEPTH,)

    async def run(self) -> None:
        target = self.bb.get(keys.TARGET)
        if target is None or target.point is None:
            raise TaskAborted("depth", "no mapped target on the blackboard")
        pose = np.asarray(self.driver.camera_pose("hand"), dtype=float)
        depth = float(to_camera(target.point, pose)[2])
        if depth <= 0:
            raise TaskAborted("depth", f"{target.label}'s mapped point is not in front of the hand camera")
        self.bb.set(keys.DEPTH, DepthResult(depth_m=depth, camera_pose=pose, n_estimates=1, box=target.box))
        log.info("%s: %s at %.3f m (the map)", self.name, target.label, depth)
        self.mission_log.mark(target.label, "depth")
        await self.emit("depth", target.label)


class ForgetMapped(AsyncTask):
    """The grasped object is no longer where the map has it."""

    task_name = "grasp"
    reads = (keys.TARGET,)

    async def run(self) -> None:
        target = self.bb.get(keys.TARGET)
        if target is not None and target.map_id is not None:
            head_map(self.services).remove(target.map_id)
