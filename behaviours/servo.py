"""Servo: visual servo control from detection, v = -L+ e, until ||e|| is below a tolerance.

The features s are the box centre of the target label (nearest box to s_{t-1}, s_{t-1} reused
when the label is missing, while the camera holds still: moving on a stale error runs away; started
from s*), e = s - s*; the control is the learned L+ (6x2) from the blackboard. Failure F: a
discontinuity ||s - s_{t-1}||_1 > 150 px, or no detection for 20 consecutive steps -> the last
image is saved. 10 px before Depth, 5 px before Grasp. Servo's own loop (not Grasp's or Place's)
approaches a small target it has lost along the optical axis instead of holding still
(`approach_lost`): seen from above, a domino on its end shrank to 12 x 10 px against the box behind
it and was lost eleven times in a row at the same view.

`servo_to(...)` is the loop itself, shared with Grasp (servo under the gripper) and Place
(servo over the bin). The feature and control equations are models/servo.py's.
"""
from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass

import numpy as np

from behaviours import keys
from behaviours.async_task import AsyncTask
from behaviours.failure import TaskAborted, TaskFailure
from behaviours.target import failure_image
from drivers.interface import Frame
from models.depth import floor_depth
from models.servo import (
    FeatureTracker,
    box_size_px,
    control,
    feature_error,
    label_boxes,
    learned_depth,
    lplus_at_depth,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ServoEnd:
    """Where a servo loop left its target: s, the last box used and the frame it was seen in."""

    s: np.ndarray
    box: tuple[float, float, float, float] | None
    frame: Frame


async def servo_to(leaf: AsyncTask, label: str, s_star, tolerance_px: float, task: str,
                   start_box=None, extra_twist=None,
                   on_detection=None, max_missing: int | None = None, done_when=None,
                   depth_m: float | None = None, approach_when_lost: bool = False) -> ServoEnd:
    """Servo `label` to pixel `s_star` until ||e|| < tolerance.

    start_box: the target's box where the previous task left it; the tracker starts locked on it
    (weaker boxes near it count from the first frame). None: it starts from s* (Find's handover).
    depth_m: the target's depth when known (Grasp, Place): L+ is rescaled to it (lplus_at_depth).
    extra_twist: a constant twist added to -L+ e (Depth advances along the optical axis with it);
    with it the loop ends only when `on_detection(frame, box)` returns True.
    on_detection(frame, box or None) is called every step (Depth feeds its estimator with it).
    done_when(box) -> bool ends the loop early (Place: the gripper is well inside the bin's box).
    approach_when_lost: a small target's missing steps move the camera toward it (`approach_lost`).
    Raises TaskFailure (F) with the last image, or TaskAborted when max_steps pass.
    """
    cfg = leaf.cfg
    lplus = leaf.bb.get(keys.LPLUS)
    if lplus is None:
        raise TaskAborted(task, "no learned L+ on the blackboard")
    if depth_m is not None:
        lplus = lplus_at_depth(lplus, depth_m, cfg.robot.hand_camera.fx)
    s_star = np.asarray(s_star, dtype=float)
    track = FeatureTracker(label=label, s_init=s_star, discontinuity_px=cfg.servo.discontinuity_px,
                           max_missing=max_missing or cfg.servo.max_missing,
                           confidence=cfg.detector.confidence, min_gate_px=cfg.servo.track_gate_px,
                           seed_box=start_box)
    driver = leaf.driver
    stamp = None
    best, best_step = np.inf, 0
    start_pose, came = None, 0.0     # the first frame's camera pose; how far it has come along its optical axis
    for _step in range(cfg.servo.max_steps):
        frame = await driver.latest_frame("hand", newer_than=stamp, timeout=cfg.robot.frame_timeout_s)
        stamp = frame.stamp
        pose = np.asarray(frame.camera_pose, dtype=float)
        start_pose = pose if start_pose is None else start_pose
        came = float(np.dot(pose[:3, 3] - start_pose[:3, 3], start_pose[:3, 2]))
        dets = await leaf.services.perception.detect(frame, [label], min_score=cfg.detector.track_confidence,
                                                     near=track.last_box)
        obs = track.update(dets)
        if obs.failure is not None:
            await driver.stop()
            raise TaskFailure(task, obs.failure, [failure_image(frame)], labels=(label,),
                              missed=not label_boxes(dets, label))
        if on_detection is not None:
            finished = on_detection(frame, obs.box)
            if extra_twist is not None and finished:
                await driver.stop()
                return ServoEnd(obs.s, track.last_box, frame)
        e = feature_error(obs.s, s_star)
        if done_when is not None and obs.box is not None and done_when(obs.box):
            await driver.stop()
            return ServoEnd(obs.s, track.last_box, frame)
        if extra_twist is None and float(np.linalg.norm(e)) < tolerance_px and obs.box is not None:
            await driver.stop()
            return ServoEnd(obs.s, track.last_box, frame)
        norm = float(np.linalg.norm(e))
        if obs.box is not None:
            leaf.signal(f"{task}_error_px", frame.stamp, norm)
        if norm < 0.9 * best:
            best, best_step = norm, _step
        elif extra_twist is None and _step - best_step > cfg.servo.stall_steps:
            await driver.stop()
            raise TaskAborted(task, f"{label}: no progress for {cfg.servo.stall_steps} steps at "
                                    f"||e|| = {norm:.0f} px (the camera cannot get there)")
        if obs.box is None and cfg.servo.hold_when_missing:
            if approach_when_lost and approach_lost(track.last_box, came, pose, cfg.servo):
                if obs.missing_steps == 1:
                    log.info("%s: %s lost at %.0f px: approaching it along the optical axis (%.2f m come)",
                             leaf.name, label, box_size_px(track.last_box), came)
                await driver.move_camera(np.array([0.0, 0.0, cfg.servo.max_speed_m_s, 0.0, 0.0, 0.0]))
            else:
                await driver.stop()      # s_{t-1} is reused, but moving on a stale error runs away
            continue
        gain = lplus                     # L+ at the depth the lost-target approach has brought the camera to
        if approach_when_lost and came > 0.0:
            fx = cfg.robot.hand_camera.fx
            gain = lplus_at_depth(lplus, learned_depth(lplus, fx) - came, fx)
        v = control(gain, e)
        log.debug("%s: %s step %d: e = %s px, box %s, missing %d", leaf.name, label, _step, np.round(e, 1).tolist(),
                  obs.box and [round(b) for b in obs.box], obs.missing_steps)
        if _step % 50 == 49:
            log.info("%s: %s step %d: e = %s px, box %s, v = %s", leaf.name, label, _step + 1,
                     np.round(e, 1).tolist(), obs.box and [round(b) for b in obs.box], np.round(v[:3], 3).tolist())
        speed = float(np.linalg.norm(v[:3]))
        if speed > cfg.servo.max_speed_m_s:
            v = v * (cfg.servo.max_speed_m_s / speed)
        if extra_twist is not None:
            v = v + np.asarray(extra_twist, dtype=float)
        await driver.move_camera(v)
    await driver.stop()
    raise TaskAborted(task, f"no convergence in {cfg.servo.max_steps} steps")


def approach_lost(last_box, came_m: float, pose: np.ndarray, servo_cfg) -> bool:
    """Whether a step without the target moves the camera toward it along the optical axis instead
    of holding still: its last box was smaller than servo.lost_small_px, the camera has come less
    than servo.lost_approach_m along its axis, and the floor lies farther than servo.lost_floor_m
    ahead (a camera that does not look down holds still).

    Why: a small target lost stays lost while the camera holds still: the next frames show the same
    view. A domino on its end, centred from above, shrank to 12 x 10 px against the box in the bin
    behind it; the detector saw it at about 20 px and more (clutter seeds 6, 7, 8, 11). Nearer, it and
    its gap to its neighbours grow as 1/Z; the approach is along the optical axis, so no stale error
    drives it sideways."""
    if last_box is None or box_size_px(last_box) >= servo_cfg.lost_small_px:
        return False
    floor = floor_depth(pose)
    return came_m < servo_cfg.lost_approach_m and floor is not None and floor > servo_cfg.lost_floor_m


class Servo(AsyncTask):
    """Centre the found target at s* to `tolerance_px` (10 px before Depth)."""

    task_name = "servo"
    reads = (keys.LPLUS,)
    writes = (keys.TARGET,)

    def __init__(self, name: str = "Servo", tolerance_px: float | None = None):
        super().__init__(name)
        self.tolerance_px = tolerance_px

    async def run(self) -> None:
        target = self.bb.get(keys.TARGET)
        if target is None:
            raise TaskAborted("servo", "no target on the blackboard")
        tol = self.tolerance_px or self.cfg.servo.tolerance_depth_px
        end = await servo_to(self, target.label, self.cfg.servo.s_star, tol, "servo", approach_when_lost=True)
        # the target where Servo left it: Depth's tracker starts locked on this box
        self.bb.set(keys.TARGET, dataclasses.replace(target, box=end.box, stamp=end.frame.stamp,
                                                     camera_pose=np.asarray(end.frame.camera_pose, dtype=float)))
        self.mission_log.mark(target.label, "servoed")
        await self.emit("servoed", target.label)
