"""Grasp planning from detection boxes seen while the camera rotates about its optical axis.

A bounding box is axis-aligned in the image, so turning the camera changes its width and height;
the narrowest side over a rotation of pi/2 (height at theta = width at theta + pi/2; theta + pi
repeats theta) is the best parallel-jaw grasp. The narrowest side comes from the rectangle fitted
to all views' boxes (fit_footprint), not from the single narrowest box, which is one noisy box.
The plan is an antipodal grasp at the boxes' centre: the camera
rotation that puts the fingers' closing axis across the narrowest side, and the width in metres
(side in px * depth / f). Wider than the gripper opens (135 mm on the HSR) gives an
explicit NotGraspable instead of an attempt that cannot succeed.
"""
from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from models.depth import floor_depth
from models.servo import cut_by_border


@dataclass(frozen=True)
class GraspPlan:
    """An antipodal grasp: turn the camera to `gripper_angle` and close across `width_m`."""

    gripper_angle: float              # camera rotation (rad, same reference as the views' angles)
    view_angle: float                 # camera rotation at which `side` is the narrowest (fitted, or the narrowest view)
    side: Literal["width", "height"]  # which box side was the narrowest in that view
    width_px: float
    width_m: float
    centre_px: tuple[float, float]    # grasp point: the box centre in that view
    depth_m: float


@dataclass(frozen=True)
class NotGraspable:
    """No grasp is planned; `reason` says why (e.g. wider than the gripper opens)."""

    reason: str
    width_m: float | None = None


View = tuple[float, Sequence[float]]   # (camera rotation angle rad, box (x1, y1, x2, y2) px)


def narrowest_side(views: Sequence[View]) -> tuple[int, Literal["width", "height"], float]:
    """(view index, side, length px) of the overall narrowest box side over all views."""
    best = None
    for i, (_angle, box) in enumerate(views):
        x1, y1, x2, y2 = (float(v) for v in box)
        for side, length in (("width", x2 - x1), ("height", y2 - y1)):
            if best is None or length < best[2]:
                best = (i, side, length)
    return best


@dataclass(frozen=True)
class Footprint:
    """A rectangle fitted to boxes seen at several camera rotations: its sides (px) and the
    camera rotation at which its `short` side lies along image y."""

    angle: float
    long_px: float
    short_px: float
    loss: float                       # mean Huber loss (px^2) of the fitted box sides against the seen ones


def fit_footprint(views: Sequence[View], step_rad: float = math.radians(1.0), huber_px: float = 3.0) -> Footprint:
    """Fit the rectangle whose axis-aligned boxes best explain all views (robust least squares).

    A rectangle with sides L, S whose long side is at image angle a spans a box
    L|cos a| + S|sin a| wide and L|sin a| + S|cos a| high; a camera turned by theta sees it at
    a = phi - theta. For each phi on a grid over [0, pi/2) (turning by pi/2 swaps L and S) the
    sides are a linear fit with Huber's loss (a partial box is an outlier, not a vote); the phi with
    the smallest loss wins.

    Why: the narrowest single box side is one noisy box: learned clutter missions planned 56 mm
    across an 85 mm block and 15-22 mm across a 66 mm soup can, at the angle of that one box.
    A round object fits as a square (sides about 0.8 of its diameter); its grasp angle does not
    matter."""
    theta = np.array([a for a, _ in views], dtype=float)
    boxes = np.array([b for _, b in views], dtype=float).reshape(-1, 4)
    seen = np.concatenate([boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]])
    best = None
    for phi in np.arange(0.0, math.pi / 2, step_rad):
        c, s = np.abs(np.cos(phi - theta)), np.abs(np.sin(phi - theta))
        design = np.vstack([np.column_stack([c, s]), np.column_stack([s, c])])   # width rows, height rows
        sides, cost = huber_fit(design, seen, huber_px)
        if best is None or cost < best[0]:
            best = (cost, float(phi), float(sides[0]), float(sides[1]))
    loss, phi, along_x, along_y = best                      # the sides along image x and y at rotation phi
    if along_x >= along_y:
        return Footprint(phi, along_x, along_y, loss)
    return Footprint(phi + math.pi / 2, along_y, along_x, loss)   # turned by pi/2 the short side is along y


def huber_fit(design: np.ndarray, seen: np.ndarray, delta: float, iterations: int = 10) -> tuple[np.ndarray, float]:
    """x >= 0 minimising Huber's loss of design @ x - seen (iteratively reweighted least squares),
    and that loss's mean."""
    weights = np.ones(len(seen))
    for _ in range(iterations):
        w = np.sqrt(weights)
        x, *_ = np.linalg.lstsq(design * w[:, None], seen * w, rcond=None)
        x = np.clip(x, 0.0, None)
        r = np.abs(design @ x - seen)
        weights = np.where(r <= delta, 1.0, delta / np.maximum(r, 1e-9))
    loss = np.where(r <= delta, 0.5 * r ** 2, delta * (r - 0.5 * delta))
    return x, float(loss.mean())


def side_to_metres(length_px: float, depth_m: float, f_px: float) -> float:
    """Pinhole back-projection of an image length at depth: L = l * z / f."""
    return length_px * depth_m / f_px


def gripper_angle_for(view_angle: float, side: str, closing_axis: str, near: float) -> float:
    """Camera rotation that lays the closing axis across `side` of the box seen at `view_angle`.

    The closing axis along the narrow side's image axis needs no turn; across the other one it
    needs +-pi/2 (equivalent by the box's pi symmetry): the candidate nearest `near` is chosen.
    """
    if (side == "width") == (closing_axis == "x"):
        candidates = [view_angle - math.pi, view_angle, view_angle + math.pi]
    else:
        candidates = [view_angle - math.pi / 2, view_angle + math.pi / 2]
    return min(candidates, key=lambda a: abs(a - near))


def plan_grasp(views: Sequence[View], depth_m: float, fx: float, fy: float | None = None,
               max_opening_m: float = 0.135, closing_axis: Literal["x", "y"] = "x",
               current_angle: float | None = None) -> GraspPlan | NotGraspable:
    """Plan the antipodal grasp from (angle, box) views at the estimated depth.

    closing_axis: the image axis along which the fingers close at camera rotation 0.
    current_angle: where the camera is now (default: the last view), to pick the shorter turn.
    """
    fy = fx if fy is None else fy
    if not (math.isfinite(depth_m) and depth_m > 0):
        raise ValueError(f"depth_m must be a positive finite number of metres, got {depth_m!r}")
    if fx <= 0 or fy <= 0:
        raise ValueError(f"focal lengths must be positive, got fx={fx}, fy={fy}")
    if closing_axis not in ("x", "y"):
        raise ValueError(f"closing_axis: 'x' or 'y', got {closing_axis!r}")
    clean = []
    for angle, box in views:
        b = np.asarray(box, dtype=float).reshape(-1)
        if b.size != 4 or not np.all(np.isfinite(b)) or b[2] <= b[0] or b[3] <= b[1] or not math.isfinite(angle):
            continue
        clean.append((float(angle), tuple(b)))
    if not clean:
        return NotGraspable("no valid detection box in any view")
    if len(clean) >= 3:
        footprint = fit_footprint(clean)
        angle, side, length_px = footprint.angle, "height", footprint.short_px
    else:                                   # too few views to fit two sides and an angle
        i, side, length_px = narrowest_side(clean)
        angle = clean[i][0]
    width_m = side_to_metres(length_px, depth_m, fx if side == "width" else fy)
    if width_m > max_opening_m:
        return NotGraspable(f"narrowest side is {width_m * 1000:.0f} mm at {depth_m:.2f} m, wider than the "
                            f"gripper's {max_opening_m * 1000:.0f} mm opening", width_m)
    near = clean[-1][0] if current_angle is None else float(current_angle)
    centres = np.array([((b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0) for _, b in clean])
    return GraspPlan(gripper_angle=gripper_angle_for(angle, side, closing_axis, near), view_angle=angle,
                     side=side, width_px=length_px, width_m=width_m,
                     centre_px=tuple(float(v) for v in np.median(centres, axis=0)), depth_m=depth_m)


def fingertip_pass_m(base_m: float, depth_m: float, box_px: float, error_px: float) -> float:
    """How far past the estimated top the fingertips go: base_m plus the depth error that
    error_px of box size means at the end of Depth (pinhole: d = f W / s, so dd = d ds / s).

    Why: a few pixels of box size error put a small object's top centimetres off, while on large
    boxes the same error is under a centimetre and a flat deep reach only goes further into a
    cluttered pile (the runs: docs/experiments/config-rationale.md, grasp.depth_error_px)."""
    if box_px <= 0:
        return base_m + depth_m * error_px            # no box size known: as if the box were 1 px
    return base_m + depth_m * error_px / box_px


def reach_past_equator_m(base_m: float, width_m: float, fraction: float, max_m: float) -> float:
    """The least reach past the estimated top for a closing across width_m: fraction of it plus base_m,
    at most max_m (where the palm would meet the top).

    Why: a parallel gripper holds a round object at its widest line, half its width below the top;
    closing above it squeezes the object out. In clutter seed 7 a bottle lying on its side (64 mm
    across) slipped out of closings 12 and 14 mm below its top, and every held closing of the clutter
    runs of seeds 1-7 had its fingertips 14.8 mm or more below the top (the runs:
    docs/experiments/config-rationale.md, grasp.reach_width_fraction)."""
    return min(base_m + fraction * max(width_m, 0.0), max_m)


def lowering_above_floor(lower_m: float, camera_pose: np.ndarray, fingertip_depth_m: float,
                         clearance_m: float) -> float:
    """The camera's lowering along its optical axis, cut so that the fingertips stay clearance_m
    above the floor (odom z = 0, known from the robot's own kinematics).

    Why: a deeper reach (fingertip_pass_m) put the fingertips into the floor beside a 2 cm marker;
    the lowering stalled on the floor, backed off, and the fingers closed on nothing three times.
    A camera not looking down (models/depth.py floor_depth is None) is left as is."""
    floor = floor_depth(camera_pose, clearance_m)
    return lower_m if floor is None else min(lower_m, floor - fingertip_depth_m)


def farthest_distance_from_growth(size_before_px: float, size_after_px: float, approach_m: float,
                                  error_px: float) -> float:
    """The farthest the object can be after the camera approached it by approach_m along its
    optical axis, given its box size before and after (pinhole: s = f W / Z, so
    Z_after = approach * s_before / (s_after - s_before)), with each size up to error_px off in the
    direction that makes it farther. inf: the growth is within the error (no evidence it is near).

    Why: Grasp's descent to 0.16 m above a Depth estimate that came out too far (half-boxes of a
    lying marker: 0.198 m for 0.117) put the fingertips below the marker's top, and the servo under
    the gripper then swept it off its support; its box had grown 1.8x over a 3.8 cm descent."""
    if min(size_before_px, size_after_px) <= 0 or approach_m <= 0:
        raise ValueError(f"box sizes ({size_before_px}, {size_after_px}) px and approach {approach_m} m "
                         "must be > 0")
    grown = (size_after_px - error_px) - (size_before_px + error_px)
    if grown <= 0:
        return math.inf
    return approach_m * (size_before_px + error_px) / grown


@dataclass(frozen=True)
class LocatedTop:
    """Where the rotation views put the object's box centre: `point` (odom, metres), from `views`
    views `baseline_m` apart across the line of sight, reprojected to `rms_px`."""

    point: np.ndarray
    baseline_m: float
    rms_px: float
    views: int


@dataclass(frozen=True)
class NotLocated:
    """The rotation views do not locate the top: `reason`; `boxes_disagree` when their box centres
    do not reproject to one point (the detector's boxes are off), not merely too few or too close."""

    reason: str
    boxes_disagree: bool = False


def locate_from_rotation(boxes: Sequence[Sequence[float]], camera_poses: Sequence[np.ndarray], cam,
                         min_baseline_m: float, max_rms_px: float, max_rms_fraction: float = 0.0,
                         max_rms_worst_out_px: float = 0.0, max_left_out: int = 1) -> LocatedTop | NotLocated:
    """Triangulate the box centre from the rotation views (models/depth.py triangulate_from_motion).

    Why: the camera rotates about the gripper's axis, 6 cm beside it, so the rotation's views are up
    to 8.5 cm apart: a baseline half the 0.16 m depth. An object the servo put under the gripper
    at a wrong depth is not on the gripper axis (the gripper pixel depends on the depth), and its box
    moves as the camera turns; that parallax says where it is, where Depth on a learned detector's
    boxes can be far off (`clickbot bench depth-replay`). Views whose boxes are off (a partial box, a
    box over a neighbour too) are left out when the rest agree: up to `max_left_out` of them, keeping
    at least four views (the most views that agree win; among as many, the smallest rms), each
    subset from views at least `min_baseline_m` apart (the replay: docs/experiments/config-rationale.md,
    grasp.locate_max_left_out). A tall object's box takes in the side face nearest the image centre, so the centre
    sits a few pixels toward it in every view and the point comes out somewhat deeper than
    the top (the safe side: the lowering stops on contact). The centres agree when they reproject
    within max_rms_px, or within max_rms_fraction of the median box size (sqrt(w h)) where that is
    more: a partial box's error, and the side faces' share of a tall object's box, grow with it.
    max_rms_worst_out_px (0: off) accepts, beyond that, the best fit without views up to that rms:
    a few-shot detector's close-up boxes jitter by 5-14 px, and in some clutter runs such fits still
    lay within 2 cm of the top, in others (partial boxes) 3-8 cm above it (the runs:
    docs/experiments/config-rationale.md, grasp.locate_*). A box cut by the image border is not the
    object's outline (a 0.3 m tray under the gripper at 0.16 m fills the view): its centre moves with
    the border, not the object, and put the tray's top 96-142 mm below its true one, so those views are
    left out, and with fewer than 3 whole ones the top is not located (Grasp goes by Depth's estimate)."""
    from models.depth import CannotEstimate, triangulate_from_motion

    whole = [k for k, b in enumerate(boxes) if not cut_by_border(b, (cam.height, cam.width))]
    if len(whole) < 3:
        return NotLocated(f"{len(boxes) - len(whole)} of {len(boxes)} rotation boxes cut by the image border: "
                          "the top is located from 3 or more whole ones")
    boxes, camera_poses = [boxes[k] for k in whole], [camera_poses[k] for k in whole]
    centres = [((b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0) for b in boxes]
    sizes = [math.sqrt(max(b[2] - b[0], 0.0) * max(b[3] - b[1], 0.0)) for b in boxes]
    max_rms_px = max(max_rms_px, max_rms_fraction * float(np.median(sizes))) if sizes else max_rms_px
    if len(centres) < 3:
        return NotLocated(f"{len(centres)} rotation views: the top is located from 3 or more")

    def fit(keep):
        return triangulate_from_motion([centres[k] for k in keep], [camera_poses[k] for k in keep],
                                       cam.fx, cam.fy, cam.cx, cam.cy), list(keep)

    whole, keep = fit(range(len(centres)))
    if isinstance(whole, CannotEstimate):
        return NotLocated(whole.reason)
    result, limit = whole, max_rms_px
    most_out = min(max_left_out, len(centres) - 4)
    if whole.rms_px > max_rms_px and most_out >= 1:
        looser = max(max_rms_px, max_rms_worst_out_px)
        for left_out in range(1, most_out + 1):    # the most views that agree
            fits = [(r, k) for r, k in (fit(kept) for kept in itertools.combinations(range(len(centres)),
                                                                                     len(centres) - left_out))
                    if not isinstance(r, CannotEstimate) and r.baseline_m >= min_baseline_m]
            if not fits:
                continue
            best, kept = min(fits, key=lambda f: f[0].rms_px)
            if left_out == 1 or best.rms_px <= looser:
                result, keep, limit = best, kept, looser   # the best without one view names the refusal
            if best.rms_px <= looser:
                break
    if result.rms_px > limit:
        without = " even without their worst view" if most_out >= 1 else ""
        return NotLocated(f"box centres {result.rms_px:.1f} px rms off one point{without} (over {limit:.1f} px)",
                          boxes_disagree=True)
    if result.baseline_m < min_baseline_m:
        return NotLocated(f"views {result.baseline_m * 100:.1f} cm apart, under {min_baseline_m * 100:.1f} cm")
    last = np.asarray(camera_poses[keep[-1]], dtype=float)
    return LocatedTop(point=last[:3, :3] @ result.point + last[:3, 3], baseline_m=result.baseline_m,
                      rms_px=result.rms_px, views=len(keep))


def gripper_correction(top_odom: np.ndarray, camera_pose: np.ndarray,
                       grasp_offset: np.ndarray) -> tuple[np.ndarray, float]:
    """(sideways camera move (x, y) in the camera frame that puts `top_odom` on the gripper's approach
    axis, the top's depth along the optical axis) seen from `camera_pose`; the gripper axis runs
    parallel to the optical axis through `grasp_offset` (camera frame)."""
    p = np.linalg.inv(np.asarray(camera_pose, dtype=float)) @ np.append(np.asarray(top_odom, dtype=float), 1.0)
    return p[:2] - np.asarray(grasp_offset, dtype=float)[:2], float(p[2])
