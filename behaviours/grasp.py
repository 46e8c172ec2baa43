"""Grasp: active grasp planning from detection, a force grasp, a lift and a success check.

The camera moves 0.16 m above the estimated depth, servos the object under the gripper (5 px),
rotates about the gripper's approach axis through pi/2 collecting boxes, and models/grasp.py picks
the angle with the narrowest box side (an antipodal grasp at the box centre). The open gripper is
turned to it and (ours) moved over the object's top as the rotation views triangulate it: the
camera turns about the gripper axis 6 cm beside it, so the views' parallax says where the top is,
which Depth's estimate on noisy boxes did not (grasp.locate_top). It is lowered to that depth, or
Depth's when the views do not agree (fingertips grasp.tip_below_top_m past it), closed
with force (backing off a few mm first when the lowering stopped short on contact; ours: fingers that
do not close at all close again a quarter turn round), lifted; the grasp succeeded if the fingers
stay apart. Failure F: the detection disappears -> the last image is
saved; or (ours, not the paper's) the box grew so much over the descent that the object must be
nearer than the fingertips -> the camera goes back up and Depth's last image and this one are
saved. A grasp that closes on nothing is no detection failure (TaskAborted: retry from Find, no
example).

Where the gripper is relative to the camera comes from the robot description (drivers/kinematics).
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from behaviours import keys
from behaviours.async_task import AsyncTask
from behaviours.failure import TaskAborted, TaskFailure
from behaviours.servo import servo_to
from behaviours.target import failure_image
from drivers import kinematics
from drivers.interface import GraspResult
from drivers.se3 import exp6, relative
from models.grasp import (
    GraspPlan,
    NotGraspable,
    NotLocated,
    farthest_distance_from_growth,
    fingertip_pass_m,
    gripper_correction,
    locate_from_rotation,
    lowering_above_floor,
    plan_grasp,
    reach_past_equator_m,
)
from models.servo import box_centre, box_size_px, label_boxes, nearest_detection, track_candidates, track_gate_px

log = logging.getLogger(__name__)

PALM_CLEARANCE_M = 0.01     # the deepest reach leaves the palm this far above the object's top


def grasp_offset_in_camera() -> np.ndarray:
    """The grasp centre (between the fingertips) in the hand-camera frame, from the robot description."""
    q = kinematics.pose_joints("find_floor")
    cam = kinematics.link_pose("hand_camera_frame", q, np.eye(4))
    grip = kinematics.link_pose("hand_grasp_frame", q, np.eye(4))
    return (np.linalg.inv(cam) @ grip)[:3, 3]


def fingertip_depth_in_camera() -> float:
    """How far the fingertips reach beyond the camera along the approach (optical) axis."""
    q = kinematics.pose_joints("find_floor")
    cam = kinematics.link_pose("hand_camera_frame", q, np.eye(4))
    palm = kinematics.link_pose("hand_palm_link", q, np.eye(4))
    return float((np.linalg.inv(cam) @ palm)[2, 3] + kinematics.FINGER_LENGTH)


def gripper_opening(driver) -> float:
    """The fingers' opening in metres, from the hand motor's joint state."""
    return kinematics.gripper_opening_m(driver.joint_state().position.get("hand_motor_joint", 0.0))


def gripper_pixel(offset: np.ndarray, depth_m: float, cam) -> np.ndarray:
    """Pixel where the gripper's approach axis meets the plane at `depth_m` (pinhole projection)."""
    return np.array([cam.cx + cam.fx * offset[0] / depth_m, cam.cy + cam.fy * offset[1] / depth_m])


def rotation_about_axis(angle: float, axis_point: np.ndarray) -> np.ndarray:
    """Camera displacement (t, rotvec) that turns the camera by `angle` about the optical-axis-parallel
    line through `axis_point` (the gripper axis), so an object under the gripper stays under it."""
    r = Rotation.from_rotvec([0.0, 0.0, angle])
    p = np.array([axis_point[0], axis_point[1], 0.0])
    t = p - r.apply(p)
    return np.concatenate([t, [0.0, 0.0, angle]])


def turning_twist(rate: float, axis_point: np.ndarray) -> np.ndarray:
    """Camera twist (v, w) that turns it at `rate` rad/s about the optical-axis-parallel line through
    `axis_point`: the velocity form of rotation_about_axis."""
    return np.array([rate * axis_point[1], -rate * axis_point[0], 0.0, 0.0, 0.0, rate])


def move_along_lowering(before: np.ndarray, now: np.ndarray, along_m: float) -> np.ndarray:
    """The camera move (t, rotvec from `now`) to `along_m` down the optical axis of `before`, the
    pose a lowering started from, in that pose's orientation.

    Why: pressing on a support tilts the wrist (1.4 deg seen on the HSR model); a back-off relative
    to the pressed pose keeps that tilt as its goal and fights the wrist relaxing."""
    return relative(now, before @ exp6(np.array([0.0, 0.0, along_m, 0.0, 0.0, 0.0])))


def fingers_blocked(opening_m: float, opened_m: float, within_m: float) -> bool:
    """A force closing that left the fingers within `within_m` of where they were opened did not close:
    what lies between them is as wide as the opening across this side (a teddy closed on along its arms),
    or a neighbour presses them from outside. Lifted so, they close under the object or pinch its top."""
    return opening_m >= opened_m - within_m


def quarter_turn(wrist_roll: float | None) -> float:
    """A quarter turn of the gripper about its axis (+-pi/2), the way that leaves wrist_roll_joint
    farther inside its limits (+pi/2 where the joint is not reported)."""
    if wrist_roll is None:
        return math.pi / 2
    lower, upper = kinematics.joint_limits("wrist_roll_joint")
    return max((math.pi / 2, -math.pi / 2), key=lambda a: min(wrist_roll + a - lower, upper - wrist_roll - a))


def expected_box(box, centre, scale: float) -> tuple[float, float, float, float]:
    """`box` scaled by `scale` about `centre`: where an object seen in `box` should appear after the
    camera moved it to `centre` and came nearer by the depth ratio `scale` (the tracker's first gate)."""
    x1, y1, x2, y2 = box
    hw, hh = (x2 - x1) * scale / 2.0, (y2 - y1) * scale / 2.0
    return (centre[0] - hw, centre[1] - hh, centre[0] + hw, centre[1] + hh)


@dataclass(frozen=True)
class Approach:
    """Where Grasp's approach left the open gripper: turned to `plan`'s side over the object's top."""

    depth_m: float              # the top's depth along the camera's axis from here
    plan: GraspPlan | NotGraspable      # NotGraspable only where the task closes on it anyway
    rests_on_depth_m: float     # the depth and box size (px) that estimate rests on (fingertip_pass_m)
    rests_on_box_px: float
    located: bool               # from the rotation views (else Depth's estimate)
    descended_m: float          # how far the camera went down on the way


class Grasp(AsyncTask):
    task_name = "grasp"
    swap_guard = True
    reads = (keys.LPLUS, keys.TARGET, keys.DEPTH)
    writes = (keys.HOLDING,)
    closes_on_ungraspable = False       # approach(): an object too wide to grasp is no reason to stop

    def descent_check(self, label: str, depth, tips_m: float):
        """The servo's on_detection: the first box after the descent must not have grown so much that
        the object is nearer than the fingertips (models/grasp.py farthest_distance_from_growth).
        If it has, the two boxes cannot both be the object's: Depth's covered half a marker and
        its estimate came out too far, or the close one took in the object's support. Servoing
        sideways on them would push the object off its support. That is a detection failure (F):
        Depth's last image and this one are saved."""
        checked = []

        def check(frame, box) -> bool:
            if checked or box is None or depth.box is None:
                return False
            checked.append(True)
            descended_m = depth.depth_m - depth.depth_from(frame.camera_pose)   # since Depth's box, not the move's
            if descended_m <= 0:
                return False
            before, after = box_size_px(depth.box), box_size_px(box)
            farthest = farthest_distance_from_growth(before, after, descended_m, self.cfg.grasp.descent_error_px)
            if farthest < tips_m:
                frames = [depth.frame, frame] if depth.frame is not None else [frame]
                raise TaskFailure("grasp", f"{label}'s box grew {after / before:.2f}x over the "
                                  f"{descended_m * 1000:.0f} mm descent ({before:.0f} -> {after:.0f} px): taken at "
                                  f"its word it is at most {farthest:.3f} m away, nearer than the fingertips "
                                  f"({tips_m:.2f} m)", [failure_image(f) for f in frames], labels=(label,))
            return False

        return check

    async def rotation_views(self, label: str, s_grip, start_box, offset: np.ndarray, angle: float, sense: int):
        """Turn the camera through grasp.rotate_rad (sense +1 or -1) about the gripper axis in one
        continuous motion at grasp.rotate_speed_rad_s, detecting the object in every frame on the way:
        (views [(angle, box)], their frames, the final angle). The views kept are the frames nearest
        the grasp.rotate_steps + 1 evenly spaced angles. Failure F: the object is not detected over
        grasp.rotate_max_gap_rad of the turn (the paper's "detection disappears", measured in turn: views
        are missing, not frames).

        Why a turn and not frames: at 0.4 rad/s and a mission's ~5 detections a second, three missing
        frames (grasp.max_missing, the rule before) were about 0.24 rad, less than one view step (pi/12),
        and each such loss cost a Grasp update; the angles on either side of a short gap still give
        fit_footprint both sides of the box.

        Why continuous: stopping for each view (a closed-loop move, settling, a fresh frame) took
        1.5-3 s per view, 10-20 s per grasp (docs/experiments/2026-12-17-speed.md)."""
        cfg, driver = self.cfg, self.driver
        total = cfg.grasp.rotate_rad
        start = np.asarray(driver.camera_pose("hand"), dtype=float)
        budget = total / cfg.grasp.rotate_speed_rad_s * 3.0 + 2.0          # s of robot time before giving up
        t0 = driver.joint_state().stamp
        seen, near, stamp = [], start_box, t0
        last_seen, missing, bridged = 0.0, 0, []    # the turn at the last detection; frames missed since;
                                                    # gaps of grasp.max_missing frames or more seen across (rad)
        while True:
            frame = await driver.latest_frame("hand", newer_than=stamp, timeout=cfg.robot.frame_timeout_s)
            stamp = frame.stamp
            turned = sense * float(relative(start, np.asarray(frame.camera_pose, dtype=float))[5])
            raw = await self.services.perception.detect(frame, [label], min_score=cfg.detector.track_confidence,
                                                        near=near)
            dets = track_candidates(raw, label, s_grip, cfg.detector.confidence,
                                    track_gate_px(near, cfg.servo.track_gate_px) if near is not None
                                    else cfg.servo.track_gate_px)   # just servoed there: tracked
            if dets:
                if missing >= cfg.grasp.max_missing:
                    bridged.append(turned - last_seen)
                last_seen, missing = turned, 0
                near = tuple(float(v) for v in nearest_detection(dets, s_grip).box)
                seen.append((turned, near, frame))
            else:
                missing += 1
                if turned - last_seen > cfg.grasp.rotate_max_gap_rad:
                    await driver.stop()
                    raise TaskFailure("grasp", f"{label} not detected while rotating ({turned - last_seen:.2f} rad "
                                               f"without it)", [failure_image(frame)], labels=(label,),
                                      missed=not label_boxes(raw, label))
            remaining = total - turned
            if remaining <= cfg.robot.control.angle_tolerance_rad or stamp - t0 > budget:
                break
            rate = sense * min(cfg.grasp.rotate_speed_rad_s, max(cfg.robot.control.gain * remaining, 0.05))
            await driver.move_camera(turning_twist(rate, offset))
        await driver.stop()
        if bridged:
            log.info("%s: %s: seen again after %d gap(s) of %s rad while rotating", self.name, label, len(bridged),
                     ", ".join(f"{g:.2f}" for g in bridged))
        if stamp - t0 > budget:
            log.warning("%s: %s: the camera turned %.2f of %.2f rad in %.0f s", self.name, label, turned, total, budget)
        step = total / cfg.grasp.rotate_steps
        picked = {}
        for turned_i, box, frame in seen:       # the frame nearest each nominal angle, within half a step
            k = int(round(turned_i / step))
            if 0 <= k <= cfg.grasp.rotate_steps and abs(turned_i - k * step) <= step / 2:
                if k not in picked or abs(turned_i - k * step) < abs(picked[k][0] - k * step):
                    picked[k] = (turned_i, box, frame)
        chosen = [picked[k] for k in sorted(picked)]
        views = [(angle + sense * t, box) for t, box, _ in chosen]
        frames = [f for _, _, f in chosen]
        final = angle + float(relative(start, np.asarray(driver.camera_pose("hand"), dtype=float))[5])
        log.debug("%s: %s: views (angle, box) %s", self.name, label,
                  [(round(a, 2), [round(v) for v in b]) for a, b in views])
        return views, frames, final

    def located_top(self, label: str, views, frames, offset: np.ndarray, d: float):
        """The object's top as the rotation views triangulate it (models/grasp.py locate_from_rotation)
        with the gripper's correction to it from here, (top, sideways, its depth); or None when they
        do not locate it, it lies more than grasp.locate_max_shift_m from where
        Depth's estimate `d` put it, or grasp.locate_top is off (Grasp then goes by Depth's estimate).

        Failure F (ours, grasp.disagreeing_views_fail): the views' box centres do not reproject to one
        point even without their worst view. The detector's close-up boxes are then off (partial
        boxes of a cracker box 61-263 px wide at one depth), and every such grasp in two clutter
        runs closed on nothing, which teaches nothing; the view farthest from the others is saved."""
        cfg = self.cfg.grasp
        if not cfg.locate_top:
            return None
        top = locate_from_rotation([box for _, box in views], [f.camera_pose for f in frames],
                                   self.cfg.robot.hand_camera, cfg.locate_min_baseline_m, cfg.locate_max_rms_px,
                                   cfg.locate_max_rms_fraction, cfg.locate_max_rms_worst_out_px,
                                   cfg.locate_max_left_out)
        if self.mission_log is not None:
            self.mission_log.record_grasp_views(label, [box for _, box in views], [f.camera_pose for f in frames],
                                                None if isinstance(top, NotLocated) else top.point)
        if isinstance(top, NotLocated):
            if top.boxes_disagree and cfg.disagreeing_views_fail:
                centres = np.array([box_centre(box) for _, box in views])
                worst = int(np.argmax(np.linalg.norm(centres - np.median(centres, axis=0), axis=1)))
                raise TaskFailure("grasp", f"{label}'s boxes disagree while rotating: {top.reason}",
                                  [failure_image(frames[worst])], labels=(label,))
            log.info("%s: %s: top not located from the rotation (%s): Depth's %.3f m", self.name, label, top.reason, d)
            return None
        sideways, located = gripper_correction(top.point, self.driver.camera_pose("hand"), offset)
        shift = float(np.hypot(np.linalg.norm(sideways), located - d))
        if shift > cfg.locate_max_shift_m:
            log.info("%s: %s: the rotation put the top %.0f mm from Depth's estimate (over %.0f): Depth's %.3f m",
                     self.name, label, shift * 1000, cfg.locate_max_shift_m * 1000, d)
            return None
        log.info("%s: %s: top located at %.3f m (Depth: %.3f m), %.0f mm beside the gripper axis, from %d of %d views "
                 "%.0f mm apart (%.1f px rms)", self.name, label, located, d, float(np.linalg.norm(sideways)) * 1000,
                 top.views, len(views), top.baseline_m * 1000, top.rms_px)
        return top, sideways, located

    async def approach(self, label: str, depth) -> Approach:
        """Steps 1-4 of the grasp: the open gripper turned to the narrowest side over the object's top,
        not yet lowered (what Grasp and the VOSVS benchmark's CloseAtDepth share). An object wider
        than the gripper opens ends the grasp (TaskAborted), unless `closes_on_ungraspable`: then the
        gripper stays as the turn left it."""
        cfg, driver = self.cfg, self.driver
        cam = cfg.robot.hand_camera
        offset = grasp_offset_in_camera()
        await driver.open_gripper()
        tips = fingertip_depth_in_camera()
        # 1. camera above_m above the estimated depth (from where the camera is now)
        d = depth.depth_from(driver.camera_pose("hand"))
        made = await driver.move_camera_by(np.array([0, 0, d - cfg.grasp.above_m, 0, 0, 0]))
        descended = float(made[2])
        d -= descended
        # 2. servo the object under the gripper; its first box checks the descent
        s_grip = gripper_pixel(offset, d, cam)
        try:
            end = await servo_to(self, label, s_grip, cfg.servo.tolerance_grasp_px, "grasp", start_box=depth.box,
                                 max_missing=cfg.grasp.max_missing, depth_m=d,
                                 on_detection=self.descent_check(label, depth, tips))
        except TaskFailure:
            # the fingertips may be down beside the object: undo the descent before the retry's Find
            await driver.move_camera_by(np.array([0, 0, -descended, 0, 0, 0]))
            raise
        # 3. rotate through pi/2 about the gripper axis, keeping every view's box; where the views
        # triangulate the top well below above_m (Depth came out short), go over it at above_m and
        # look again while turning back
        views, frames, angle = await self.rotation_views(label, s_grip, end.box, offset, 0.0, +1)
        fix = self.located_top(label, views, frames, offset, d)
        if fix is not None:
            _, sideways, located = fix
            if located - cfg.grasp.above_m > cfg.grasp.relocate_beyond_m:
                made = await driver.move_camera_by(np.array([sideways[0], sideways[1], located - cfg.grasp.above_m,
                                                             0.0, 0.0, 0.0]))
                log.info("%s: %s: top located %.0f mm below where Depth put it: moved over it, %.0f mm down, to "
                         "look again", self.name, label, (located - d) * 1000, float(made[2]) * 1000)
                descended += float(made[2])
                d = located - float(made[2])
                s_grip = gripper_pixel(offset, d, cam)
                views, frames, angle = await self.rotation_views(
                    label, s_grip, expected_box(views[-1][1], s_grip, located / d), offset, angle, -1)
                fix = self.located_top(label, views, frames, offset, d)
        plan = plan_grasp(views, depth_m=d, fx=cam.fx, fy=cam.fy, max_opening_m=cfg.robot.gripper.max_opening_m)
        if isinstance(plan, NotGraspable):
            if not self.closes_on_ungraspable:
                raise TaskAborted("grasp", f"not graspable: {plan.reason}")
            log.info("%s: %s: not graspable (%s): closing as turned", self.name, label, plan.reason)
        else:
            # 4. align the open gripper with the narrowest side, over the located top (Depth's
            # estimate where the views did not locate it)
            await driver.move_camera_by(rotation_about_axis(plan.gripper_angle - angle, offset))
        if fix is None:
            return Approach(d, plan, depth.depth_m, depth.box_px, located=False, descended_m=descended)
        sideways, d = gripper_correction(fix[0].point, driver.camera_pose("hand"), offset)   # turned since
        made = await driver.move_camera_by(np.array([sideways[0], sideways[1], 0.0, 0.0, 0.0, 0.0]))
        log.info("%s: %s: top at %.3f m: moved %.0f mm sideways over it", self.name, label, d,
                 float(np.linalg.norm(made[:2])) * 1000)
        return Approach(d, plan, d, box_size_px(views[-1][1]), located=True, descended_m=descended)

    async def run(self) -> None:
        target = self.bb.get(keys.TARGET)
        depth = self.bb.get(keys.DEPTH)
        if target is None or depth is None:
            raise TaskAborted("grasp", "no target or depth on the blackboard")
        cfg, driver, label = self.cfg, self.driver, target.label
        ready = await self.approach(label, depth)
        d, plan, tips = ready.depth_m, ready.plan, fingertip_depth_in_camera()
        # lowered to the top: the fingertips go grasp.tip_below_top_m past it, more where the depth
        # rests on a small box (models/grasp.py fingertip_pass_m)
        reach = fingertip_pass_m(cfg.grasp.tip_below_top_m, ready.rests_on_depth_m, ready.rests_on_box_px,
                                 cfg.grasp.depth_error_px)
        # a round object is held at its widest line: the fingertips pass it (models/grasp.py reach_past_equator_m)
        reach = max(reach, reach_past_equator_m(cfg.grasp.tip_below_top_m, plan.width_m, cfg.grasp.reach_width_fraction,
                                                kinematics.FINGER_LENGTH - PALM_CLEARANCE_M))
        lower = lowering_above_floor(d + reach - tips, driver.camera_pose("hand"), tips,
                                     cfg.grasp.floor_clearance_m)
        log.info("%s: %s: closing across %.0f mm (%s side at %.2f rad), fingertips %.0f mm past the "
                 "estimated top (lowering %.0f mm)", self.name, label, plan.width_m * 1000, plan.side,
                 plan.view_angle, (lower + tips - d) * 1000, lower * 1000)
        before = driver.camera_pose("hand")
        made = await driver.move_camera_by(np.array([0, 0, lower, 0, 0, 0]))
        if float(made[2]) < lower - cfg.grasp.contact_tolerance_m:
            # the fingers stopped on something (the support, or the object's top): back off before
            # closing, so they close around the object instead of pressing on what it stands on
            log.info("%s: lowering stopped %.0f mm short (contact): backing off %.0f mm", self.name,
                     (lower - float(made[2])) * 1000, cfg.grasp.contact_backoff_m * 1000)
            # lift clear first, then down to the back-off height: a 5 mm move straight from the
            # pressed pose stalled while the pressed wrist relaxed
            for along in (float(made[2]) - cfg.grasp.contact_clear_m, float(made[2]) - cfg.grasp.contact_backoff_m):
                await driver.move_camera_by(move_along_lowering(before, driver.camera_pose("hand"), along))
        result = await self.close(label)
        await driver.move_camera_by(np.array([0, 0, -cfg.grasp.lift_m, 0, 0, 0]))
        opening = gripper_opening(driver)
        if not result.held or opening < cfg.grasp.held_min_opening_m:
            await driver.open_gripper()
            raise TaskAborted("grasp", f"fingers closed on nothing (opening {opening * 1000:.0f} mm)")
        self.bb.set(keys.HOLDING, label)
        self.mission_log.mark(label, "grasped")
        await self.emit("grasped", label)
        log.info("%s: holding %s (opening %.0f mm)", self.name, label, opening * 1000)

    async def close(self, label: str) -> GraspResult:
        """Close with force where the fingers are. Fingers that do not close (fingers_blocked) open,
        rise grasp.contact_clear_m, turn a quarter about the gripper axis, go back down and close
        across the other side; blocked that way too, the grasp aborts with the gripper open and up by
        grasp.lift_m (the next pass's arm motions start clear of the objects)."""
        cfg, driver = self.cfg, self.driver
        clear = np.array([0, 0, -cfg.grasp.contact_clear_m, 0, 0, 0])
        turned = False
        while True:
            opened = gripper_opening(driver)
            result = await driver.grasp(cfg.robot.gripper.grasp_force_n)
            await self.emit("closed", label)
            if not fingers_blocked(result.opening_m, opened, cfg.grasp.blocked_within_m):
                return result
            await driver.open_gripper()
            if turned:
                await driver.move_camera_by(np.array([0, 0, -cfg.grasp.lift_m, 0, 0, 0]))
                raise TaskAborted("grasp", f"the fingers did not close on {label} across either side (blocked at "
                                           f"{result.opening_m * 1000:.0f} mm)")
            await driver.move_camera_by(clear)
            angle = quarter_turn(driver.joint_state().position.get("wrist_roll_joint"))
            log.info("%s: %s: the fingers did not close (%.0f of %.0f mm opened): what is between them is as "
                     "wide across this side, or a neighbour presses them; closing again turned %+.0f deg",
                     self.name, label, result.opening_m * 1000, opened * 1000, math.degrees(angle))
            await driver.move_camera_by(rotation_about_axis(angle, grasp_offset_in_camera()))
            await driver.move_camera_by(-clear)
            turned = True
