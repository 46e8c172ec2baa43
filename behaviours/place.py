"""Place: a second Find with placement labels, move there, release — one subtree per variant.

Variants (hot-swappable at run time, app/hot_swap.py):
- `bin`: any learned bin label; `moving-bin`: the same, re-found for every placement (the bin may
  have moved since; nothing about its last location is reused — which `bin` does not reuse either,
  so the two differ only in name and labels logged); `bin-by-colour`: the bin whose colour word
  matches the held object's label (cup_red -> bin_red); `person`: the person's open hands (place.person_label).
The placement Find's failure criterion is TFOD's Place example (bins are learned like objects).
After the target is found the robot servos it under the gripper (done at place.tolerance_px, or as
soon as the gripper is over the inner half of the target's box) and opens the gripper. Arriving under
the gripper, the target passes behind the held object (the hand camera looks past the fingers): when
it vanishes within one box size of the gripper pixel, or at the edge of the held object's own box,
the rest of the way is moved open loop (pinhole at the rim's depth) instead of counting as a detection
failure; so it is when the servo ends on a box under detector.confidence (tracked only: often a
piece of the target), on one narrower than the target's whole rim (place.whole_box_share), or more
than place.tolerance_px from the centre of its rim (over the inner half of its box). The centre
comes from the target's last sure box (at or above detector.confidence) that showed its
whole rim (else from the last sure box's far edges, which the held object does not hide), carried
into the current view by the camera's own motion. Before the release the gripper is lowered to
place.release_above_rim_m over the rim, whose depth is triangulated from the servo's own sideways
motion (models/depth.py triangulate_from_motion, sure boxes only): dropped from the find pose,
objects fell 0.5 m and bounced out of the bin. After the release (or finding the fingers empty) the
hand rises back by what it was lowered: left low over the bin, the next Find's arm motion caught on
the bin and stopped 0.065 rad short of its pose, five passes in a row, in a clutter mission.
"""
from __future__ import annotations

import logging

import numpy as np
import py_trees

from behaviours import keys
from behaviours.async_task import AsyncTask
from behaviours.close_at_depth import point_on_ray
from behaviours.failure import TaskAborted, TaskFailure
from behaviours.find import Find
from behaviours.grasp import fingertip_depth_in_camera, grasp_offset_in_camera, gripper_opening, gripper_pixel
from behaviours.head_find import HeadFind
from behaviours.mapped import GoToMapped
from behaviours.placement_labels import VARIANTS
from behaviours.servo import servo_to
from behaviours.target import inside
from behaviours.tfod import TfodOnFailure
from models.depth import CannotEstimate, floor_depth, triangulate_from_motion
from models.servo import box_centre, cut_by_border, label_boxes, nearest_detection

log = logging.getLogger(__name__)


class GoToPlacement(AsyncTask):
    """Servo the placement target under the gripper (place.tolerance_px, or the gripper over its inner
    half), then lower the gripper to place.release_above_rim_m over its rim."""

    task_name = "place"
    swap_guard = True
    reads = (keys.LPLUS, keys.PLACEMENT, keys.HOLDING, keys.VIEW_BLOCKERS)
    writes = (keys.LOWERED,)

    async def run(self) -> None:
        self.bb.set(keys.LOWERED, 0.0)
        placement = self.bb.get(keys.PLACEMENT)
        if placement is None:
            raise TaskAborted("place", "no placement target on the blackboard")
        cfg = self.cfg
        depth_guess, s_drop = drop_pixel(placement.camera_pose, cfg.robot.hand_camera)
        def over_target(box) -> bool:        # the gripper above the inner half of the target's box
            x1, y1, x2, y2 = box
            mx, my = (x2 - x1) / 4.0, (y2 - y1) / 4.0
            return x1 + mx <= s_drop[0] <= x2 - mx and y1 + my <= s_drop[1] <= y2 - my

        seen: list = []             # (box, camera pose, image size) of every detection: the rim's parallax
        sure: list[int] = []        # which of them were at or above detector.confidence (not only tracked)
        held_boxes: list = []       # the held object's box nearest the gripper at each of them (None: not seen)
        holding = self.bb.get(keys.HOLDING)

        def remember(frame, box) -> None:
            if box is not None:
                seen.append((box, np.asarray(frame.camera_pose, dtype=float), frame.image.shape[:2]))
                monitored = self.services.perception.latest[1]       # the detections over detector.confidence
                if any(np.allclose(d.box, box) for d in label_boxes(monitored, placement.label)):
                    sure.append(len(seen) - 1)
                held = nearest_detection(label_boxes(monitored, holding), s_drop)
                held_boxes.append(held.box if held is not None else None)

        how = None                  # why the rest of the way is moved open loop, if it is
        try:
            await servo_to(self, placement.label, s_drop, cfg.place.tolerance_px, "place", start_box=placement.box,
                           done_when=over_target, on_detection=remember, max_missing=cfg.place.hidden_steps)
            if sure and sure[-1] != len(seen) - 1:
                how = "ended on a weaker box"
        except TaskFailure:
            if not seen or not (hidden_by_held_object(seen[-1][0], s_drop, held_boxes[-1])
                                or self.hides_view(holding, seen[-1])):
                raise
            how = "hidden under the held object"
        rim, depth, whole = rim_and_whole_views(seen, sure, s_drop, depth_guess, cfg, held_boxes)
        cam = cfg.robot.hand_camera
        centre = None
        if seen:
            centre = hidden_centre(seen, sure, whole, s_drop, np.asarray(self.driver.camera_pose("hand"), dtype=float),
                                   depth, cam)
            how = open_loop_reason(how, sure, whole, centre, s_drop, cfg.place.tolerance_px)
        if how is not None and centre is not None:
            made = await self.driver.move_camera_by(final_approach(centre, s_drop, depth, cam))
            log.info("%s: %s %s, %d weaker boxes after its last sure one: its centre %.0f px from the gripper "
                     "(the last box's %.0f px from it): moved the last %.2f m open loop", self.name, placement.label,
                     how, len(seen) - 1 - (sure[-1] if sure else len(seen) - 1),
                     float(np.linalg.norm(centre - s_drop)), float(np.linalg.norm(box_centre(seen[-1][0]) - centre)),
                     float(np.linalg.norm(made[:2])))
        if rim is None:
            log.info("%s: too little sideways motion to triangulate the %s rim: releasing from here",
                     self.name, placement.label)
            return
        drop = lowering_to_rim(rim, cfg.place.release_above_rim_m)
        made = await self.driver.move_camera_by(np.array([0.0, 0.0, drop, 0.0, 0.0, 0.0])) if drop > 0 else np.zeros(6)
        self.bb.set(keys.LOWERED, max(0.0, float(made[2])))
        log.info("%s: %s rim %.2f m below the camera: lowered %.2f of %.2f m", self.name, placement.label, rim,
                 float(made[2]), drop)

    def hides_view(self, holding: str | None, last_seen) -> bool:
        """The held object hid the target before (PlaceRetry's keys.VIEW_BLOCKERS) and the target's last
        box was whole (a target that left the view across the image border was not hidden)."""
        box, _, image_size = last_seen
        return holding in self.bb.get(keys.VIEW_BLOCKERS) and not cut_by_border(box, image_size)


def drop_pixel(find_camera_pose, cam) -> tuple[float, np.ndarray]:
    """The placement target's rim depth guessed from the camera pose that found it (a bin's rim 0.1 m
    below the camera's height, at least 0.3 m away) and the gripper pixel at that depth: where the
    servo brings the target."""
    depth_guess = max(0.3, float(np.asarray(find_camera_pose)[2, 3]) - 0.1)
    return depth_guess, gripper_pixel(grasp_offset_in_camera(), depth_guess, cam)


def open_loop_reason(servo_reason: str | None, sure, whole, centre, s_drop, tolerance_px: float) -> str | None:
    """Why the rest of the way to the target's centre (`centre`, from `hidden_centre`) is moved open loop
    after the servo, or None: the servo's own reason (the target hidden, or ended on a weaker box), else
    a last sure box that shows only part of the target, else a servo that stopped more than
    `tolerance_px` from the centre (over the inner half of the target's box: up to a quarter of the
    bin's box, 10 cm, from its centre). Why the last: a servo ending on the inner half released an
    apple 12 cm off the bin's centre, replayed (clutter seed 33); the whole box's centre is nearer."""
    if servo_reason is not None:
        return servo_reason
    if sure and sure[-1] not in whole:
        return "ended on a box that shows part of it"
    off = float(np.linalg.norm(np.asarray(centre, dtype=float) - np.asarray(s_drop, dtype=float)))
    return f"ended {off:.0f} px from its rim's centre" if off > tolerance_px else None


def rim_and_whole_views(seen, sure, s_drop, depth_guess: float, cfg,
                        held_boxes=None) -> tuple[float | None, float, list[int]]:
    """What the servo's detections (`seen`: box, camera pose, image size; `sure`: the indices of those at
    or above detector.confidence; `held_boxes`: the held object's box in each, or None) tell of the
    target: its rim's depth (None: too little sideways motion; a weaker box's far edges are no rim's),
    the depth an open-loop rest works at (the rim's, else `depth_guess`) and the views that show its
    whole rim (`whole_rim_views`)."""
    rim = rim_depth([seen[k] for k in sure] if sure else seen, cfg)
    depth = rim or depth_guess
    return rim, depth, whole_rim_views(seen, sure, depth, s_drop, cfg, held_boxes)


def rim_depth(seen, cfg) -> float | None:
    """Depth of the placement target's rim along the optical axis, triangulated from the detections
    (box, camera pose, image size) the servo made while moving sideways; None when the motion across
    the line of sight was too short.

    Which pixel: seen from above, a container's outer walls widen its box toward the image centre
    (the base is deeper, so it projects nearer the principal point), while the box edge farther from
    the principal point is the rim's. The box centre mixes rim and base and triangulated 0.13 m too
    deep on the sim's bin; the far edges (one virtual rim point) do not. Boxes cut by the image border
    and views with the far edges on other sides than in most views are left out."""
    cam = cfg.robot.hand_camera
    pixels, poses, sides = [], [], []
    for (x1, y1, x2, y2), pose, image_size in seen:
        if cut_by_border((x1, y1, x2, y2), image_size):
            continue
        right, below = (x1 + x2) / 2 > cam.cx, (y1 + y2) / 2 > cam.cy
        pixels.append((x2 if right else x1, y2 if below else y1))
        poses.append(pose)
        sides.append((right, below))
    common = max(set(sides), key=sides.count) if sides else None
    same = [k for k, side in enumerate(sides) if side == common]
    if len(same) < 2:
        return None
    result = triangulate_from_motion([pixels[k] for k in same], [poses[k] for k in same],
                                     cam.fx, cam.fy, cam.cx, cam.cy)
    if isinstance(result, CannotEstimate) or result.baseline_m < cfg.place.min_baseline_m:
        return None
    log.debug("rim triangulated at %s m from %d views, baseline %.2f m, %.1f px rms",
              np.round(result.point, 3).tolist(), len(same), result.baseline_m, result.rms_px)
    floor = floor_depth(poses[same[-1]])           # the rim is not below the floor
    return float(result.point[2]) if floor is None else min(float(result.point[2]), floor)


def lowering_to_rim(rim_depth_m: float, above_rim_m: float) -> float:
    """How far to move the camera along its (downward) optical axis so that the fingertips end
    `above_rim_m` over a rim `rim_depth_m` in front of the camera (never upward)."""
    return max(0.0, rim_depth_m - fingertip_depth_in_camera() - above_rim_m)


def hidden_by_held_object(box, s_drop, held_box=None) -> bool:
    """The target vanished behind the object in the gripper: its last box had reached the gripper
    pixel (`near_gripper`) or touched the held object's own detected box (`touches`: a big held
    object covers much of the view, so the target disappears at its edge)."""
    return near_gripper(box, s_drop) or (held_box is not None and touches(box, held_box))


def near_gripper(box, s_drop) -> bool:
    """The box's centre is within one box size of the gripper pixel."""
    x1, y1, x2, y2 = box
    return float(np.linalg.norm(box_centre(box) - s_drop)) <= max(x2 - x1, y2 - y1)


def touches(box, held_box, margin_share: float = 0.25) -> bool:
    """The box overlaps or meets the held object's box, or comes within `margin_share` of its own size of it."""
    x1, y1, x2, y2 = box
    hx1, hy1, hx2, hy2 = held_box
    margin = margin_share * max(x2 - x1, y2 - y1)
    return x1 - margin <= hx2 and hx1 <= x2 + margin and y1 - margin <= hy2 and hy1 <= y2 + margin


def centre_from_far_edges(seen, s_drop, rim_m: float | None = None, cam=None) -> np.ndarray:
    """Centre of the target whose last box (`seen[-1]`) has its near side hidden by the held object.

    The held object covers the view round the gripper pixel: as the target arrives under it, its box
    edge nearer the gripper pixel stops at the held object's outline while the far edge moves on, so
    the box centre lags on the far side (a bin a third hidden under a lying bottle: the open-loop move
    from its box centre went 14 cm too far and the bottle fell over the bin's edge). The far edges are
    the target's own; on each axis the centre is the far edge less half the target's extent, the
    largest extent of its boxes not cut by the image border (seen: the servo's (box, camera pose,
    image size), all from one height). With the rim's depth `rim_m` (and `cam`), each box is first
    narrowed to its rim's (`rim_box`), so the extent is the rim's, not the rim's and a wall's."""
    box = rim_of(*seen[-1][:2], rim_m, cam)
    whole = [rim_of(b, pose, rim_m, cam) for b, pose, image_size in seen if not cut_by_border(b, image_size)]
    centre = box_centre(box)
    for axis in (0, 1):
        near, far = (box[axis], box[axis + 2]) if centre[axis] > s_drop[axis] else (box[axis + 2], box[axis])
        extent = max([b[axis + 2] - b[axis] for b in whole] + [box[axis + 2] - box[axis]])
        centre[axis] = far - np.sign(far - near) * extent / 2
    return centre


def rim_box(box, rim_m: float, floor_m: float, cam) -> tuple[float, float, float, float]:
    """The box of a container's rim within its detected box, the container standing on the floor
    `floor_m` ahead of a camera that looks down on its rim `rim_m` ahead.

    Seen from above and off to one side, a container shows the outer face of its wall nearer the
    principal point, down to the floor: the box edge on that side is the wall's foot, nearer the
    principal point than the rim above it (the deeper point projects nearer). On each axis where the
    box lies to one side of the principal point, that edge is moved out to where the rim projects:
    scaled about the principal point by floor_m / rim_m. The far edges are the rim's already (the
    sim's bin: its box centre lay 10-15 px nearer the principal point than its rim's centre)."""
    out = [float(v) for v in box]
    scale = max(1.0, floor_m / rim_m)
    for axis, c in ((0, cam.cx), (1, cam.cy)):
        lo, hi = out[axis], out[axis + 2]
        if lo > c:
            out[axis] = min(hi, c + (lo - c) * scale)
        elif hi < c:
            out[axis + 2] = max(lo, c + (hi - c) * scale)
    return out[0], out[1], out[2], out[3]


def rim_of(box, pose, rim_m: float | None, cam):
    """`rim_box` of a box seen from `pose` (the floor's depth from the pose); the box itself without a
    rim depth or a pose, or where the camera does not look down."""
    floor = None if rim_m is None or pose is None else floor_depth(pose)
    return box if floor is None else rim_box(box, rim_m, floor, cam)


def whole_rim_views(seen, sure, rim_m: float | None, s_drop, cfg, held_boxes=None) -> list[int]:
    """Which sure boxes (indices into `seen`) show the target's whole rim: not cut by the image border,
    not meeting the held object's box where it was detected (`held_boxes[k]`: a box cut by it ends on
    its outline), and their rim box (`rim_of`) at least place.whole_box_share of the target's whole
    extent on both axes (a box the held object cuts is narrower on the side it covers). The whole
    extent, per axis, is the median of those rim boxes that lay away from the gripper pixel
    (`near_gripper` false; all of them if none did): the rim box's extent does not change with the
    view, as the box's own does with the wall it shows, but the detector's does, by 10-20 % between
    views.

    Why the median: against the widest box, one merged box 157 x 106 px among bins seen at 100-139 x
    121-158 px (and a turned bin's box, wider where it is shorter) left no view whole in each of a
    clutter mission's three placements (seed 33): the far edges then put the bin 4-11 cm off its
    centre and a cracker box fell out of it (`clickbot bench place-replay`)."""
    cam = cfg.robot.hand_camera
    def held(k):
        return held_boxes[k] if held_boxes is not None and k < len(held_boxes) else None
    rims = {k: rim_of(seen[k][0], seen[k][1], rim_m, cam) for k in sure
            if not cut_by_border(seen[k][0], seen[k][2]) and (held(k) is None or not touches(seen[k][0], held(k), 0.0))}
    if not rims:
        return []
    away = [k for k in rims if not near_gripper(seen[k][0], s_drop)] or list(rims)
    whole = [float(np.median([rims[k][axis + 2] - rims[k][axis] for k in away])) for axis in (0, 1)]
    share = cfg.place.whole_box_share
    return [k for k, r in rims.items() if all(r[axis + 2] - r[axis] >= share * whole[axis] for axis in (0, 1))]


def hidden_centre(seen, sure, whole, s_drop, pose_now: np.ndarray, depth_m: float, cam) -> np.ndarray:
    """The target's centre pixel in the current view (camera at `pose_now`), hidden or not: the rim-box centre
    of its last box at or above the detector's confidence (`sure`: indices into `seen`) that shows the
    whole rim (`whole`: `whole_rim_views`), carried into the current view by the camera's own motion since
    (carried_into_view, on the rim's plane `depth_m` ahead). Without one, the far-edge centre
    (centre_from_far_edges) of the last sure box, carried; without a sure box, the last box's.

    Why: weaker boxes keep the tracker on a target the held object begins to cover, but their edges
    are not the target's: the last ones before a bin vanished were 62 x 39 and 83 x 74 px pieces of a
    bin seen at 130-160 px, their far-edge centres 50-60 px short of the bin's, and two releases
    landed 0.2-0.3 m off it (clutter seed 21). Nor is the side the held object covers always the one
    nearer the gripper pixel, which the far edges take it for: a held tumbler hid the lower half of a
    bin whose box straddled the gripper pixel, and the far-edge centre put the bin 60 px above its
    centre; the tumbler landed 25 cm off (seed 24)."""
    if whole:
        k = whole[-1]
        centre = box_centre(rim_of(seen[k][0], seen[k][1], depth_m, cam))
    else:
        k = sure[-1] if sure else len(seen) - 1
        centre = centre_from_far_edges(seen[:k + 1], s_drop, depth_m, cam)
    return carried_into_view(centre, seen[k][1], pose_now, depth_m, cam)


def carried_into_view(pixel, pose_then: np.ndarray, pose_now: np.ndarray, depth_m: float, cam) -> np.ndarray:
    """Where a point seen at `pixel` from the camera at `pose_then` appears from `pose_now`, the point
    lying on the plane `depth_m` ahead of the camera at `pose_now`, square to its optical axis (a bin's
    rim seen from above). Pinhole; the poses are camera-to-world."""
    ray = pose_then[:3, :3] @ point_on_ray(pixel, 1.0, cam)
    normal, origin = pose_now[:3, 2], pose_then[:3, 3]
    on_plane = pose_now[:3, 3] + depth_m * normal
    point = origin + ray * float(np.dot(normal, on_plane - origin) / np.dot(normal, ray))
    p = pose_now[:3, :3].T @ (point - pose_now[:3, 3])
    return np.array([cam.cx + cam.fx * p[0] / p[2], cam.cy + cam.fy * p[1] / p[2]])


def final_approach(centre, s_drop, depth_m: float, cam) -> np.ndarray:
    """Camera displacement that brings the target's centre pixel under the gripper (pinhole at
    `depth_m`: a camera move of +dx shifts the image by -f dx / Z)."""
    e = np.asarray(centre, dtype=float) - np.asarray(s_drop, dtype=float)
    return np.array([e[0] * depth_m / cam.fx, e[1] * depth_m / cam.fy, 0.0, 0.0, 0.0, 0.0])


class Release(AsyncTask):
    """Open the gripper over the placement target and rise back by what GoToPlacement lowered the hand;
    the object is placed. With `check_landing` (a bin, and place.check_landing),
    the risen hand camera then looks (`landing`): an object seen only outside the target's box missed
    it and is not placed (the task aborts; the next pass picks it again).

    Fingers that had already closed on nothing lost the object on the way: it is placed only if the
    risen camera sees it inside the target's box (it fell in at the end of the lowering), else the
    task aborts and the next pass picks it again. Why: a soup can dropped at the end of the 0.45 m
    lowering over the bin, into it; counted lost, the next four pick Finds tried to pick it out of
    the bin (clutter seed 69)."""

    task_name = "place"
    swap_guard = True
    reads = (keys.PLACEMENT,)
    writes = (keys.HOLDING, keys.LOWERED)

    def __init__(self, name: str = "Release", check_landing: bool = True):
        super().__init__(name)
        self.check_landing = check_landing

    async def run(self) -> None:
        holding = self.bb.get(keys.HOLDING)
        if holding is None:
            raise TaskAborted("place", "nothing in the gripper to place")
        placement = self.bb.get(keys.PLACEMENT)
        looks = self.check_landing and self.cfg.place.check_landing and placement is not None
        opening = gripper_opening(self.driver)
        self.bb.set(keys.HOLDING, None)
        if opening < self.cfg.grasp.held_min_opening_m:
            # the fingers closed on nothing: the object slipped out on the way (a 4 cm brick fell during the
            # placement Find's base turns, a soup can at the end of the lowering over the bin)
            await self.rise_back()
            lost = f"{holding} was lost on the way (gripper opening {opening * 1000:.0f} mm)"
            if not looks:
                raise TaskAborted("place", lost)
            landed, why = await self.landing(holding, placement.label)
            if landed != "inside":
                raise TaskAborted("place", f"{lost}; {why}")
            log.info("%s: %s, and the risen camera sees it in the %s (%s): it fell in, placed", self.name, lost,
                     placement.label, why)
            await self.emit("placed", holding)
        else:
            await self.driver.open_gripper()
            await self.emit("placed", holding)     # the release (the sim's scorer judges where it comes to rest)
            await self.rise_back()
            if looks:
                landed, why = await self.landing(holding, placement.label)
                if landed == "outside":
                    raise TaskAborted("place", f"{holding} landed outside the {placement.label}: {why}")
        self.mission_log.mark(holding, "placed")

    async def landing(self, label: str, target: str) -> tuple[str, str]:
        """Where `label` lies against `target` in a fresh hand frame, and why: "inside" (a box of `label`
        centred inside a box of `target`), "outside" (boxes of both, none so), or "unseen" (either
        not detected). Why: a bottle released 18.6 cm off the bin's centre rolled 0.8 m away and the
        mission counted it placed (clutter seed 12)."""
        frame = await self.driver.latest_frame("hand", newer_than=self.driver.joint_state().stamp,
                                               timeout=self.cfg.robot.frame_timeout_s)
        dets = await self.services.perception.detect(frame, [label, target])
        objects, targets = label_boxes(dets, label), label_boxes(dets, target)
        if not objects or not targets:
            return "unseen", f"{label if not objects else target} not detected"
        for o in objects:
            for t in targets:
                if inside(box_centre(o.box), t.box):
                    return "inside", f"its box {[round(v) for v in o.box]} centred in {[round(v) for v in t.box]}"
        seen = min(objects, key=lambda o: min(float(np.linalg.norm(box_centre(o.box) - box_centre(t.box)))
                                             for t in targets))
        return "outside", f"its box {[round(v) for v in seen.box]} outside every {target} box"

    async def rise_back(self) -> None:
        """Move the hand back up by what GoToPlacement lowered it over the target."""
        lowered = float(self.bb.get(keys.LOWERED) or 0.0)
        if lowered > 0:
            made = await self.driver.move_camera_by(np.array([0.0, 0.0, -lowered, 0.0, 0.0, 0.0]))
            log.info("%s: rose %.2f of %.2f m", self.name, -float(made[2]), lowered)
        self.bb.set(keys.LOWERED, 0.0)


class PutDownHeld(AsyncTask):
    """First of every pick pass: an object still held after a failed Place is put down where it is.

    Why: otherwise the next Find detects the held object in front of the camera and servos toward
    it, which can never work; put down, it is picked again (or its placement learned) next pass."""

    task_name = "place"
    writes = (keys.HOLDING,)

    async def run(self) -> None:
        holding = self.bb.get(keys.HOLDING)
        if holding is None:
            return
        log.warning("%s: still holding %s after a failed placement: putting it down", self.name, holding)
        await self.driver.open_gripper()
        self.bb.set(keys.HOLDING, None)


class PlaceRetry(py_trees.decorators.Retry):
    """Retries a failed Place attempt, but only while the gripper still holds the object: an object
    that slipped out on the way made each retry sweep for the bin and abort again ("nothing in the
    gripper to place", twice, in a clutter mission), so that failure goes up at once and the
    mission picks the object again.

    A Place update whose images the person saw no target in either (`target_unseen`: the target was
    lost while the robot held an object) marks the held object as one that hides the view
    (keys.VIEW_BLOCKERS): from then on GoToPlacement takes a loss of the target while holding it for
    the held object covering it, and moves the rest of the way open loop; the failure that showed it
    does not count against place.max_attempts (once per held object). Why: a sugar box held across
    91 mm covered the bin as the servo brought it in, 200 px from the gripper pixel, and Place failed
    on it 12 times (clutter seed 19), each time with a failure image without a bin; in seed 22 the
    cracker box was marked at its last attempt and put down at once."""

    is_place_subtree = True

    def __init__(self, name: str, child: py_trees.behaviour.Behaviour, num_failures: int):
        super().__init__(name=name, child=child, num_failures=num_failures)
        self.bb = self.attach_blackboard_client(name=name, namespace=keys.NAMESPACE)
        self.bb.register_key(key=keys.HOLDING, access=py_trees.common.Access.READ)
        self.bb.register_key(key=keys.VIEW_BLOCKERS, access=py_trees.common.Access.WRITE)
        self._seen_outcome = None

    def update(self) -> py_trees.common.Status:
        failed = self.decorated.status == py_trees.common.Status.FAILURE
        holding = self.bb.get(keys.HOLDING) if self.bb.exists(keys.HOLDING) else None
        outcome = getattr(self.decorated, "last_outcome", None)
        if failed and outcome is not None and outcome is not self._seen_outcome:
            self._seen_outcome = outcome
            if outcome.target_unseen and holding is not None:
                blockers = self.bb.get(keys.VIEW_BLOCKERS)
                if holding not in blockers:
                    log.info("%s: %s, and the person saw no placement target in the failure image(s) either: "
                             "%s hides it from the hand camera; one more attempt", self.name, outcome.reason, holding)
                    self.failures -= 1        # not counted: the next attempt moves differently
                self.bb.set(keys.VIEW_BLOCKERS, blockers | {holding})
        if failed and holding is None:
            self.feedback_message = "nothing in the gripper: no retry"
            return py_trees.common.Status.FAILURE
        return super().update()


def build_place(variant: str, cfg) -> py_trees.behaviour.Behaviour:
    """The Place subtree for `variant` (retried after a placement TFOD update, up to place.max_attempts)."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown placement variant {variant!r}; expected one of {VARIANTS}")
    if cfg.find.camera == "head":            # the head RGB-D map (behaviours/head_find.py)
        find = [HeadFind(name=f"HeadFindPlacement[{variant}]", placement=True, variant=variant),
                GoToMapped(name="GoToMappedPlacement", placement=True)]
    else:
        find = [Find(name=f"FindPlacement[{variant}]", placement=True, variant=variant)]
    seq = py_trees.composites.Sequence(name=f"Place[{variant}]", memory=True, children=[
        *find,
        GoToPlacement(name="GoToPlacement"),
        Release(name="Release", check_landing=variant != "person"),
    ])
    node = PlaceRetry(name=f"PlaceRetry[{variant}]", child=TfodOnFailure("place", seq),
                      num_failures=cfg.place.max_attempts)
    node.variant = variant
    return node
