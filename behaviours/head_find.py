"""HeadFind: Find with the head RGB-D camera, keeping the map of objects and placement targets.

The paper's dynamic experiments (`find.camera: head`): the arm goes to `find.head_arm_pose`, out of
the head camera's view, and the head turns through the n kinematic poses `find.head_poses` (pan,
tilt), until a wanted object is seen. The detector runs on each head image and every box becomes the
median 3-D point of the registered depth inside it, in odom (models/head_map.py); the map (one per
mission, in the services) merges repeated sightings and drops what a view should have shown but did
not. When the map already holds a wanted object, the first image looks straight at it (`aim_at`);
the sweep stops at the first image after which the map holds a wanted object seen in this sweep, and
takes the n poses nearest-first from where the head points. The target is the mapped object of a
wanted label nearest the robot, not lying inside a mapped placement target (those are tidied); a
placement HeadFind picks the variant's placement target nearest the robot.

Failure F as in the paper: no task label in all n head images and none in the map -> the n head
images are saved (camera `head`) for annotation. A sweep that finds nothing away from the mission's
first base position is made again from there first (objects behind the robot, or too near for the
head camera, are in view from there); that sweep's images are the ones saved. When every object of a
task label it has mapped lies in a bin, F has not fired (they were detected): the scene is clear and
the mission ends.
"""
from __future__ import annotations

import logging
import time

import numpy as np

from behaviours import keys
from behaviours.failure import TaskAborted, TaskFailure
from behaviours.find import Find, base_yaw, wrap_angle
from behaviours.placement_labels import is_placement_label
from behaviours.target import Target, failure_image
from drivers import kinematics
from models.head_map import ObjectMap, PinholeCamera, Sighting, View, box_point

log = logging.getLogger(__name__)


def head_map(services) -> ObjectMap:
    """The mission's map (made on first use)."""
    cfg = services.cfg
    if "head_map" not in services.extra:
        services.extra["head_map"] = ObjectMap(cfg.find.merge_radius_m,
                                               unique=lambda label: is_placement_label(label, cfg.place))
    return services.extra["head_map"]


def sightings(frame, detections, camera: PinholeCamera) -> list[Sighting]:
    """The detections of a head frame as odom points (those with no depth inside their box left out)."""
    out = []
    for d in detections:
        point = box_point(frame.depth, d.box, camera, frame.camera_pose)
        if point is not None:
            out.append(Sighting(d.label, point, float(d.score), tuple(float(v) for v in d.box)))
    return out


def tidied(entry, the_map: ObjectMap, place_cfg) -> bool:
    """An object whose mapped point lies within a mapped placement target's footprint is tidied."""
    return any(is_placement_label(t.label, place_cfg)
               and float(np.hypot(*(entry.point[:2] - t.point[:2]))) < place_cfg.bin_radius_m
               for t in the_map.entries.values())


def aim_at(point, head_pose, base_pose) -> tuple[float, float]:
    """Head (pan, tilt) that points the head camera at odom `point`, from the head camera's current
    position `head_pose` (4x4, odom) and the base pose; clipped to the joints' limits."""
    p = np.linalg.inv(np.asarray(base_pose, dtype=float)) @ np.append(np.asarray(point, dtype=float)[:3], 1.0)
    eye = np.linalg.inv(np.asarray(base_pose, dtype=float)) @ np.asarray(head_pose, dtype=float)[:, 3]
    pan = float(np.arctan2(p[1], p[0]))
    tilt = -float(np.arctan2(eye[2] - p[2], np.hypot(p[0] - eye[0], p[1] - eye[1])))
    (pan_lo, pan_hi), (tilt_lo, tilt_hi) = (kinematics.joint_limits(n) for n in kinematics.HEAD_JOINTS)
    return float(np.clip(pan, pan_lo, pan_hi)), float(np.clip(tilt, tilt_lo, tilt_hi))


def nearest_first(poses, pan: float) -> list[tuple[float, float]]:
    """The head poses in the order a greedy walk from `pan` visits them (nearest pan next)."""
    left, order = list(poses), []
    while left:
        nxt = min(left, key=lambda p: abs(p[0] - pan))
        left.remove(nxt)
        order.append(tuple(nxt))
        pan = nxt[0]
    return order


class HeadFind(Find):
    """Find on the head camera and the map; `wanted_labels` as the hand-camera Find's."""

    writes = (*Find.writes, keys.SCENE_CLEAR)

    def candidates(self, the_map: ObjectMap) -> list:
        """Mapped objects of a wanted label (an object to pick: not lying in a mapped placement target)."""
        return [e for e in the_map.of(self.wanted_labels())
                if self.placement or not tidied(e, the_map, self.cfg.place)]

    async def head_frame(self, after: float):
        """The first head frame after robot time `after` that came with its depth image (the depth stream
        can start a few frames after the colour one); TaskAborted when none does within frame_timeout_s."""
        timeout = self.cfg.robot.frame_timeout_s
        deadline = time.monotonic() + timeout
        while True:
            frame = await self.driver.latest_frame("head", newer_than=after, timeout=timeout)
            if frame.depth is not None:
                return frame
            if time.monotonic() > deadline:
                raise TaskAborted(self.task_name, f"no head depth image within {timeout:g} s")
            after = frame.stamp

    async def sweep(self, the_map: ObjectMap, camera: PinholeCamera) -> tuple[list, int]:
        """One head sweep from where the base stands, into the map; (its images, boxes of wanted labels)."""
        cfg, driver = self.cfg, self.driver
        sweep_from = driver.joint_state().stamp
        poses = nearest_first(cfg.find.head_poses, driver.joint_state().position.get("head_pan_joint", 0.0))
        here = np.asarray(driver.base_pose(), dtype=float)[:2, 3]
        known = self.candidates(the_map)
        if known:                          # look where the map has it first
            nearest = min(known, key=lambda e: float(np.hypot(*(e.point[:2] - here))))
            poses.insert(0, aim_at(nearest.point, driver.camera_pose("head"), driver.base_pose()))
        images, seen = [], 0
        for pan, tilt in poses:
            await driver.set_head(pan, tilt)
            frame = await self.head_frame(driver.joint_state().stamp)
            dets = await self.services.perception.detect(frame, None)
            labels = self.wanted_labels()
            seen += sum(d.label in labels for d in dets)
            the_map.observe(sightings(frame, dets, camera), frame.stamp, View(camera, frame.camera_pose, frame.depth))
            images.append(failure_image(frame, "head"))
            if any(e.stamp >= sweep_from for e in self.candidates(the_map)):
                break
        return images, seen

    async def go_home(self) -> bool:
        """Back to the mission's first base position and heading (from where the configured head poses
        look all around the scene); False when the base is there already."""
        back = self.home_in_base()
        turn = wrap_angle(base_yaw(back))
        if float(np.hypot(back[0, 3], back[1, 3])) <= self.cfg.find.home_tolerance_m and abs(turn) < 0.1:
            return False
        try:
            await self.drive_home(turn=True)
        except TimeoutError as exc:        # something in the way: look from where it got to
            log.warning("%s: %s; sweeping from here", self.name, exc)
        return True

    async def run(self) -> None:
        cfg, driver = self.cfg, self.driver
        the_map = head_map(self.services)
        camera = PinholeCamera.head(cfg.robot.head_camera)
        self.home()                        # remembered at the first Find
        await driver.go_to_pose(cfg.find.head_arm_pose)
        images, seen = await self.sweep(the_map, camera)
        if not self.candidates(the_map) and await self.go_home():    # nothing from here: look from the start
            images, more = await self.sweep(the_map, camera)
            seen += more
        here = np.asarray(driver.base_pose(), dtype=float)[:2, 3]
        labels = self.wanted_labels()
        candidates = self.candidates(the_map)
        done = [e for e in the_map.of(labels) if tidied(e, the_map, cfg.place)]
        if not candidates and done and not self.placement and not self.sentry:
            # every object of a task label it sees or has mapped lies in a bin: F did not fire (they were
            # detected) and there is nothing left to tidy
            self.bb.set(keys.SCENE_CLEAR, True)
            raise TaskAborted(self.task_name, f"all {len(done)} mapped objects are tidied: the scene is clear")
        if not candidates:
            log.info("%s: nothing of %s in %d head images (%d boxes of them, all tidied or without depth) or the map",
                     self.name, labels or "(no classes yet)", len(images), seen)
            if self.sentry and not self.placement:
                raise TaskAborted(self.task_name, f"nothing in {len(images)} head views (sentry mode)")
            raise TaskFailure(self.task_name, f"no detection in all {len(images)} head images", images,
                              labels=tuple(labels), missed=True)
        entry = min(candidates, key=lambda e: float(np.hypot(*(e.point[:2] - here))))
        target = Target(label=entry.label, box=entry.box, score=entry.score, stamp=entry.stamp,
                        camera_pose=np.asarray(images[-1].camera_pose), point=entry.point.copy(), map_id=entry.id)
        if self.placement:
            self.bb.set(keys.PLACEMENT, target)
        else:
            self.bb.set(keys.TARGET, target)
            self.mission_log.current = target.label
            self.mission_log.obj(target.label).attempts += 1
            self.mission_log.mark(target.label, "found")
            await self.emit("found", target.label)
        log.info("%s: %s mapped at %s (score %.2f, %d sightings, %d entries in the map)", self.name, entry.label,
                 np.round(entry.point, 2).tolist(), entry.score, entry.sightings, len(the_map.entries))
