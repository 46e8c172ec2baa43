"""Scores a simulated mission's stages against the simulator (the mission itself never sees this).

The mission emits stage events (found, servoed, depth, closed, grasped, placed) with the object's
label; this scorer, which reads simulator state through app/evaluation/sim_services.py,
checks each against ground truth at that moment:
- servoed: the object's ground-truth box centre is within 2x the servo tolerance of s*;
- depth (the VOSVS criterion, checked when the gripper closes): the fingers close on the object
  (they closed, and it is between them or touched by both) and touch no support;
- grasped: the simulator reports the object held after the lift;
- placed: the object rests inside a bin's footprint after release.
"""
from __future__ import annotations

import asyncio
import logging
import time

import numpy as np
from scipy.spatial.transform import Rotation

from drivers import kinematics

log = logging.getLogger(__name__)

TASK_OBJECT_KINDS = ("object", "cup")      # what a mission tidies (bins and supports are not)
PLACEMENT_KINDS = ("bin", "hands")          # what it puts them in or on
CLOSED_BY_M = 0.002                         # a closing moved the fingers at least this far in from the full opening


def closed_on_object(contacts, ids) -> bool:
    """The VOSVS closing's "closed on the object": the fingers closed (the opening is below the full one)
    and one of the object's bodies `ids` is between them or touched by both. Fingers held at the full
    opening touched an object they rest on (a plate or tray wider than the opening), not one they closed on."""
    closed = float(contacts.opening_m) < kinematics.MAX_OPENING_M - CLOSED_BY_M
    return closed and any(i in contacts.between_fingers or (i in contacts.left_finger and i in contacts.right_finger)
                          for i in ids)


class MissionScorer:
    def __init__(self, sim_services, cfg):
        self.sim = sim_services
        self.cfg = cfg
        self.scores: dict[str, dict] = {}
        self.errors = 0
        self.start: dict[str, list[float]] = {}

    def remember_start(self) -> None:
        """Where every task object is when the mission starts: the summary says where each ended and
        how far it moved (an object pushed out of every Find view is otherwise just never seen)."""
        self.start = {o.label: list(o.position) for o in self.sim.object_poses().objects
                      if o.kind in TASK_OBJECT_KINDS}

    def _rec(self, label: str) -> dict:
        return self.scores.setdefault(label, {"found": False, "servoed": False, "depth": False,
                                              "grasped": False, "placed": False})

    def _ids(self, label: str, poses=None) -> tuple[list[int], list[int], list]:
        poses = self.sim.object_poses() if poses is None else poses
        ids = [o.id for o in poses.objects if o.label == label]
        supports = [o.id for o in poses.objects if o.kind == "support"]
        return ids, supports, poses.objects

    async def on_event(self, stage: str, label: str) -> None:
        try:
            await asyncio.to_thread(self._score, stage, label)
        except Exception as exc:   # scoring must never stop the mission
            self.errors += 1
            log.warning("scorer: %s %s: %s", stage, label, exc)

    def _score(self, stage: str, label: str) -> None:
        rec = self._rec(label)
        if stage == "found":
            ids, _, _ = self._ids(label)
            rec["found"] = rec["found"] or bool(ids)
        elif stage == "servoed":
            fb = self.sim.boxes(None, "hand")
            s_star = np.asarray(self.cfg.servo.s_star)
            for b in fb.boxes:
                if b.label == label:
                    c = np.array([(b.box[0] + b.box[2]) / 2, (b.box[1] + b.box[3]) / 2])
                    if np.linalg.norm(c - s_star) <= 2 * self.cfg.servo.tolerance_depth_px:
                        rec["servoed"] = True
        elif stage == "depth":
            poses = self.sim.object_poses()
            top = _top(poses, label)
            rec["depth_true_m"] = _camera_to_top(poses, top)
            rec.setdefault("depth_tops", []).append(top)   # `clickbot bench depth-replay` truth
        elif stage == "closed":
            poses = self.sim.object_poses()            # one snapshot for every measure of this closing
            ids, supports, _ = self._ids(label, poses)
            c = self.sim.contacts()
            on_object = closed_on_object(c, ids)
            hit_support = any(s in c.left_finger or s in c.right_finger for s in supports)
            rec["depth"] = rec["depth"] or (on_object and not hit_support)
            rec["closed_on_object"] = on_object
            rec["hit_support"] = hit_support
            rec["closed_offset_m"] = self._grasp_offset(poses, label)
            rec.setdefault("closings", []).append({"on_object": on_object, "hit_support": hit_support,
                                                   "offset_m": rec["closed_offset_m"],
                                                   "opening_m": round(float(c.opening_m), 4),
                                                   "touched_by": [side for side, f in (("left", c.left_finger),
                                                                                       ("right", c.right_finger))
                                                                  if any(i in f for i in ids)],
                                                   "off_narrow_deg": self._closing_off_narrow(poses, label),
                                                   "in_palm_m": self._in_palm(poses, label)})
        elif stage == "grasped":
            ids, _, _ = self._ids(label)
            rec["grasped"] = rec["grasped"] or self.sim.contacts().held in ids
        elif stage == "placed":
            rec["release_from_bin_m"] = self._tips_from_bin()
            time.sleep(1.0)        # let it fall
            ids, _, objects = self._ids(label)
            bins = [o for o in objects if o.kind in PLACEMENT_KINDS]
            for o in objects:
                if o.id in ids:
                    if any(placed_on(o, b) for b in bins):
                        rec["placed"] = True
                    if bins:                     # diagnosis: where it came to rest, from the nearest bin's centre
                        b = _nearest(bins, o.position)
                        rec["rest_from_bin_m"] = [round(o.position[i] - b.position[i], 3) for i in range(3)]

    def _tips_from_bin(self) -> list[float] | None:
        """Where the fingertips were when the gripper opened, from the nearest bin's centre (x, y, z)."""
        poses = self.sim.object_poses()
        bins = [o for o in poses.objects if o.kind in PLACEMENT_KINDS]
        if not bins:
            return None
        tips = _fingertips(poses)
        b = _nearest(bins, tips)
        return [round(float(tips[i] - b.position[i]), 3) for i in range(3)]

    @staticmethod
    def _grasp_offset(poses, label: str) -> list[float] | None:
        """Where the closing fingers were relative to the object (diagnosis of a miss): the object's
        centre minus the grasp centre in the world frame, and the object's top minus the fingertips' z."""
        obj = _task_object(poses, label)
        if obj is None:
            return None
        tips = _fingertips(poses)
        lo, hi = np.asarray(obj.aabb[0]), np.asarray(obj.aabb[1])
        centre = (lo + hi) / 2
        return [round(float(centre[0] - tips[0]), 4), round(float(centre[1] - tips[1]), 4),
                round(float(hi[2] - tips[2]), 4)]

    @staticmethod
    def _in_palm(poses, label: str) -> list[float] | None:
        """The object's bounding-box centre in the palm frame (x across the fingers, y the closing
        direction, z along the fingers from the palm; the fingertips at z = FINGER_LENGTH) and the
        box's half height (diagnosis of a miss: where the object stood in the closing hand)."""
        obj = _task_object(poses, label)
        if obj is None:
            return None
        lo, hi = np.asarray(obj.aabb[0]), np.asarray(obj.aabb[1])
        centre = np.linalg.inv(_palm(poses)) @ np.r_[(lo + hi) / 2, 1.0]
        return [round(float(v), 4) for v in centre[:3]] + [round(float(hi[2] - lo[2]) / 2, 4)]

    @staticmethod
    def _closing_off_narrow(poses, label: str) -> float | None:
        """How far (deg, 0-90) the fingers' closing direction is turned from the object's narrower
        horizontal side (diagnosis of a miss: a flat box closed on across its diagonal slips out)."""
        obj = _task_object(poses, label)
        if obj is None:
            return None
        return round(closing_off_narrow_deg(_palm(poses)[:3, 1], obj.quaternion, obj.size), 1)

    def summary(self) -> dict:
        n = len(self.scores)
        rate = {s: (sum(1 for r in self.scores.values() if r.get(s)) / n if n else None)
                for s in ("found", "servoed", "depth", "grasped", "placed")}
        return {"objects": self.scores, "rates": rate, "errors": self.errors, "moved": self._moved()}

    def _moved(self) -> dict:
        """label -> {"end_m": xyz, "moved_m": distance from its start}, for every task object."""
        try:
            end = {o.label: o.position for o in self.sim.object_poses().objects if o.label in self.start}
        except Exception as exc:   # the simulator may be gone at the very end
            log.warning("scorer: final object poses: %s", exc)
            return {}
        return {label: {"end_m": [round(float(v), 3) for v in end[label]],
                        "moved_m": round(float(np.linalg.norm(np.subtract(end[label], p0))), 3)}
                for label, p0 in self.start.items() if label in end}


def yaw_of(quaternion) -> float:
    """The heading (rad) of an (x, y, z, w) quaternion."""
    x, y, z, w = quaternion
    return float(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def closing_off_narrow_deg(closing_world, quaternion, size) -> float:
    """Angle (deg, 0-90) between a horizontal closing direction and an object's narrower horizontal
    side: of the object's three axes the most vertical is its up; the narrower of the other two
    (by `size`, its local extents) is the side a parallel gripper should close across."""
    rot = Rotation.from_quat(quaternion).as_matrix()           # x, y, z, w, as pybullet's
    up = int(np.argmax(np.abs(rot[2])))
    flat = [k for k in range(3) if k != up]
    narrow = min(flat, key=lambda k: size[k])
    d = np.asarray(closing_world, dtype=float)[:2]
    a = rot[:2, narrow]
    cos = abs(float(d @ a)) / max(float(np.linalg.norm(d) * np.linalg.norm(a)), 1e-9)
    return float(np.degrees(np.arccos(min(cos, 1.0))))


def in_frame_of(position, body) -> tuple[float, float]:
    """x, y of a world point in a body's own frame (its position and heading)."""
    yaw = yaw_of(body.quaternion)
    ex, ey = position[0] - body.position[0], position[1] - body.position[1]
    c, s = np.cos(yaw), np.sin(yaw)
    return float(c * ex + s * ey), float(-s * ex + c * ey)


def in_bin_footprint(position, bin_pose) -> bool:
    """Whether a point lies over a placement target's footprint (x and y within half its size of its
    centre, in the target's own frame: the person's hands are turned with the person)."""
    x, y = in_frame_of(position, bin_pose)
    return abs(x) <= bin_pose.size[0] / 2 and abs(y) <= bin_pose.size[1] / 2


def placed_on(obj, target) -> bool:
    """An object resting in a bin, or on the person's open hands (over them, its bottom not below their top)."""
    if not in_bin_footprint(obj.position, target):
        return False
    return target.kind != "hands" or obj.aabb is None or obj.aabb[0][2] >= target.aabb[1][2] - 0.01


def _task_object(poses, label: str):
    return next((o for o in poses.objects if o.label == label and o.kind != "support"), None)


def _top(poses, label: str) -> list[float] | None:
    """The centre of the object's top (its bounding box's top face) in the world frame."""
    obj = _task_object(poses, label)
    if obj is None:
        return None
    lo, hi = np.asarray(obj.aabb[0]), np.asarray(obj.aabb[1])
    return [round(float(v), 4) for v in ((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, hi[2])]


def _camera_to_top(poses, top) -> float | None:
    """Distance from the hand camera to `top` along the optical axis (what Depth estimates)."""
    if top is None:
        return None
    cam = kinematics.link_pose("hand_camera_frame", poses.joints, kinematics.base_pose_matrix(*poses.base))
    return round(float((np.asarray(top) - cam[:3, 3]) @ cam[:3, 2]), 4)


def _palm(poses) -> np.ndarray:
    """The palm's world pose (4x4) from the simulator's joints and base."""
    return kinematics.link_pose("hand_palm_link", poses.joints, kinematics.base_pose_matrix(*poses.base))


def _fingertips(poses) -> np.ndarray:
    """World position of the fingertips from the simulator's joints and base (`kinematics.fingertips`)."""
    return kinematics.fingertips(poses.joints, kinematics.base_pose_matrix(*poses.base))


def _nearest(bins, xy):
    return min(bins, key=lambda b: np.hypot(xy[0] - b.position[0], xy[1] - b.position[1]))


def prune_scene(sim_services, keep: int, labels=()) -> list[str]:
    """CI-sized or focused scenes: move all task objects but the first `keep` (or, when `labels`
    are given, all but those labels) far out of the robot's reach.

    Returns the labels of the objects left in the scene. Scene setup only; the mission never calls it.
    """
    objects = [o for o in sim_services.object_poses().objects if o.kind in TASK_OBJECT_KINDS]
    if labels:
        unknown = set(labels) - {o.label for o in objects}
        if unknown:
            raise ValueError(f"mission.sim_keep_labels: {sorted(unknown)} not in the scene "
                             f"(it has {sorted(o.label for o in objects)})")
        kept = [o for o in objects if o.label in set(labels)]
    else:
        kept = objects[:keep]
    for i, o in enumerate(o for o in objects if o not in kept):
        sim_services.move_object(o.id, [20.0 + 2.0 * i, 20.0, 0.2])
    return [o.label for o in kept]
