"""Find: a sweep of n kinematic poses, one image each, until a task label is detected.

Pose 0 is the named find pose (arm looking down at the floor); every further pose turns the base by
`find.yaw_step_rad`, so n poses look all around the robot. A pick sweep visits them in order; a
placement sweep visits first the poses that found the placement target before, the latest first (the
bin stays where it is: it used to be found at pose 1 or 5 of every sweep, after the poses before it),
then the others in order, so a moved target is still found. The sweep is made from the mission's first
base position, or from the place beside it (`find.vantages_m`) the mission loop moved it to when the
scene was clear from there but for objects the detector has learned and the robot has not tidied (an
object behind another, from where the robot stands). Failure F: all n images without a
detection -> every image is saved (I_F = all n). In sentry mode F is discontinued: an empty sweep is
not a false negative, just nothing to do (TaskAborted, no example).

Pick Find looks for every learned class except placement labels and skipped (placed / given up)
labels, and ignores objects lying inside a detected placement target (already tidied). Placement
Find looks for the labels of the current placement variant.
"""
from __future__ import annotations

import logging

import numpy as np

from behaviours import keys
from behaviours.async_task import AsyncTask
from behaviours.failure import TaskAborted, TaskFailure
from behaviours.placement_labels import is_bin_label, is_placement_label, placement_labels_for
from behaviours.target import Target, failure_image, inside, size_on_floor_m
from drivers.interface import BaseBlocked
from models.servo import box_centre, nearest_detection

log = logging.getLogger(__name__)


class Find(AsyncTask):
    reads = (keys.SKIP_LABELS, keys.HOLDING, keys.VANTAGE)
    writes = (keys.TARGET, keys.PLACEMENT)

    def __init__(self, name: str = "Find", placement: bool = False, sentry: bool = False,
                 variant: str | None = None):
        super().__init__(name)
        self.placement = placement
        self.sentry = sentry
        self.variant = variant
        self.task_name = "place" if placement else "find"
        self.found_at: list[int] = []      # placement: the poses that found the target, the latest first

    def sweep_order(self) -> list[int]:
        """The poses to visit, in order: a placement sweep's earlier finds first (`found_at`), then the rest."""
        return self.found_at + [i for i in range(self.cfg.find.n_poses) if i not in self.found_at]

    def wanted_labels(self) -> list[str]:
        classes = self.services.perception.classes
        cfg = self.cfg
        if self.placement:
            holding = self.bb.get(keys.HOLDING)
            return placement_labels_for(self.variant or cfg.place.variant, classes, holding, cfg.place)
        skip = self.bb.get(keys.SKIP_LABELS) or {}
        targets = set(cfg.find.targets)
        return [c for c in classes if not is_placement_label(c, cfg.place) and c not in skip
                and (not targets or c in targets)]

    def big_enough(self, det, camera_pose) -> bool:
        """A placement candidate that can be one: a bin box spanning at least place.min_bin_size_m on the
        floor (size_on_floor_m). Why: a bin learned from one or two clicks was boxed at 0.93-1.00 on a
        26-38 px object beside the real bin (clutter seeds 64, 77), nearer s* than the real bin's box;
        GoToPlacement servoed onto it and one soup can was released on the floor; in seed 92 one on a wood
        block, 0.21 m on the floor, nearer s* than the real bin in the same frame, and the held can was
        released on it. Real bins seen in fifteen missions spanned 0.38-0.68 m."""
        place = self.cfg.place
        if not place.min_bin_size_m or not is_bin_label(det.label, place):
            return True
        size = size_on_floor_m(det.box, camera_pose, self.cfg.robot.hand_camera)
        if size is None or size >= place.min_bin_size_m:
            return True
        log.info("%s: %s box %s spans %.2f m on the floor (under place.min_bin_size_m %.2f): not taken",
                 self.name, det.label, [round(v) for v in det.box], size, place.min_bin_size_m)
        return False

    def home(self) -> np.ndarray:
        """The mission's first base pose (odom), remembered on first use."""
        return self.services.extra.setdefault("home_pose", np.asarray(self.driver.base_pose(), dtype=float))

    def sweep_place(self, k: int) -> np.ndarray:
        """The base pose Find sweeps from at vantage k (odom): the mission's first, or for k > 0 the first
        moved by find.vantages_m[k - 1] (x forward, y left in the first pose's frame), heading kept."""
        if not k:
            return self.home()
        dx, dy = self.cfg.find.vantages_m[k - 1]
        offset = np.eye(4)
        offset[:2, 3] = dx, dy
        return self.home() @ offset

    def home_in_base(self, place: np.ndarray | None = None) -> np.ndarray:
        """The mission's first base pose (or `place`) in the current base frame."""
        return np.linalg.inv(np.asarray(self.driver.base_pose(), dtype=float)) @ (
            self.home() if place is None else place)

    async def drive_home(self, turn: bool = False, place: np.ndarray | None = None) -> None:
        """The base back to the mission's first position (or `place`; and heading, with `turn`). When the
        straight way is blocked - the base left beside the bin it placed into, the bin's corner in the way -
        it steps back `find.home_back_off_m` along its own -x, away from what it faced, and goes on from there."""
        for attempt in range(2):
            back = self.home_in_base(place)
            try:
                await self.driver.move_base_relative(float(back[0, 3]), float(back[1, 3]),
                                                     wrap_angle(base_yaw(back)) if turn else 0.0)
                return
            except BaseBlocked as exc:
                if attempt or not self.cfg.find.home_back_off_m:
                    raise
                log.info("%s: %s; stepping back %.2f m first", self.name, exc, self.cfg.find.home_back_off_m)
                await self.driver.move_base_relative(-self.cfg.find.home_back_off_m, 0.0, 0.0)

    async def move_to_sweep_pose(self, i: int, first: bool) -> None:
        """Pose i: the find arm pose at the sweep's base position (`sweep_place`), the base turned i
        steps from the mission's first heading (odometry), so every sweep from there looks from the
        same n kinematic poses. The sweep's `first` pose goes back to that position first, which also
        frees a base that the last task left pressed against something (e.g. the bin it just placed
        into); an arm that does not reach the find pose beside something is given a second try from
        the mission's first position. A vantage the base cannot reach is swept from where the base
        stopped."""
        cfg = self.cfg.find
        home = self.home()
        vantage = int(self.bb.get(keys.VANTAGE) or 0)
        place = self.sweep_place(vantage)
        if first:
            try:
                await self.driver.go_to_pose(cfg.pose)
            except TimeoutError as exc:
                # the arm held on its way up by what the base stands beside (the bench vosvs supports:
                # after a Depth failure low over one, arm_roll stayed 0.07 rad off for five Finds)
                log.info("%s: %s; driving home first", self.name, exc)
                await self.drive_home()
                await self.driver.go_to_pose(cfg.pose)
            back = self.home_in_base(place)
            if float(np.hypot(back[0, 3], back[1, 3])) > cfg.home_tolerance_m:
                try:
                    await self.drive_home(place=place)
                except BaseBlocked as exc:
                    if not vantage:
                        raise
                    log.info("%s: vantage %d not reached (%s); sweeping from where the base stopped",
                             self.name, vantage, exc)
        yaw = base_yaw(self.driver.base_pose())
        turn = wrap_angle(base_yaw(home) + i * cfg.yaw_step_rad - yaw)
        if abs(turn) > 0.01:
            await self.driver.move_base_relative(0.0, 0.0, turn)

    async def run(self) -> None:
        cfg = self.cfg
        images = []
        s_star = np.asarray(cfg.servo.s_star, dtype=float)
        for k, i in enumerate(self.sweep_order()):
            await self.move_to_sweep_pose(i, first=not k)
            await self.driver.stop()
            after = self.driver.joint_state().stamp
            frame = await self.driver.latest_frame("hand", newer_than=after, timeout=cfg.robot.frame_timeout_s)
            labels = self.wanted_labels()
            dets = await self.services.perception.detect(frame, None)
            candidates = [d for d in dets if d.label in labels]
            if not self.placement:
                bins = [d.box for d in dets if is_placement_label(d.label, cfg.place)]
                candidates = [d for d in candidates if not any(inside(box_centre(d.box), b) for b in bins)]
            else:
                candidates = [d for d in candidates if self.big_enough(d, frame.camera_pose)]
            if candidates:
                best = nearest_detection(candidates, s_star)
                target = Target(label=best.label, box=tuple(map(float, best.box)), score=float(best.score),
                                stamp=frame.stamp, camera_pose=np.asarray(frame.camera_pose))
                if self.placement:
                    self.bb.set(keys.PLACEMENT, target)
                    self.found_at = [i] + [j for j in self.found_at if j != i]
                else:
                    self.bb.set(keys.TARGET, target)
                    self.mission_log.current = target.label
                    rec = self.mission_log.obj(target.label)
                    rec.attempts += 1
                    self.mission_log.mark(target.label, "found")
                    await self.emit("found", target.label)
                log.info("%s: %s at pose %d (score %.2f)", self.name, best.label, i, best.score)
                return
            log.info("%s: pose %d (%d/%d): nothing of %s (%d detections)", self.name, i, k + 1, cfg.find.n_poses,
                     labels or ("(no classes yet)" if not self.services.perception.classes
                                else "(no class left to look for: placed, skipped, placement labels or not a target)"),
                     len(dets))
            images.append(failure_image(frame))
        if self.sentry:
            raise TaskAborted(self.task_name, f"nothing in {len(images)} views (sentry mode)")
        raise TaskFailure(self.task_name, f"no detection in all {len(images)} find images", images,
                          labels=tuple(self.wanted_labels()), missed=True)


def base_yaw(pose) -> float:
    pose = np.asarray(pose, dtype=float)
    return float(np.arctan2(pose[1, 0], pose[0, 0]))


def wrap_angle(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)


