"""Depth: advance the camera toward the object, re-estimating its depth from every detection.

While the camera moves along its optical axis (and keeps the object centred with the learned
servo control), each detection with its kinematic camera pose is added to models/depth.py's
ActiveDepthEstimator (Box_LS; the latest estimate per 0.05 m of motion is kept). Done when the
estimate is within 0.2 m; the depth used for grasping is the median of the kept estimates (paper,
depth.grasp_estimate: median) or, by default, the last estimate: Box_LS on the whole approach.
Failure F: the detection disappears (depth.max_missing frames in a row) -> the last image is saved.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from behaviours import keys
from behaviours.async_task import AsyncTask
from behaviours.config import DepthConfig
from behaviours.failure import TaskAborted
from behaviours.servo import servo_to
from drivers.interface import Frame
from models.depth import ActiveDepthEstimator, CannotEstimate, DepthEstimate
from models.depth_methods import active_estimator
from models.servo import box_size_px

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DepthResult:
    depth_m: float                 # median estimate along the optical axis of `camera_pose`
    camera_pose: np.ndarray        # the camera pose the depth refers to
    n_estimates: int
    box: tuple[float, float, float, float] | None = None   # the last detection: Grasp's tracker starts on it
    frame: Frame | None = None     # the image `box` was seen in: Grasp's failure image when that box misled

    def depth_from(self, camera_pose) -> float:
        """The estimate seen from `camera_pose`: less the camera's motion along the optical axis
        since `camera_pose` the estimate refers to (Depth's last frame).

        Why: the camera moves on after Depth's last frame (while that frame is detected, then
        stopping): 22-24 mm at the learned detector's rate. Grasp moved to 0.16 m above the
        estimate from where the camera had stopped, and its fingertips ended that much nearer."""
        then = np.asarray(self.camera_pose, dtype=float)
        moved = np.asarray(camera_pose, dtype=float)[:3, 3] - then[:3, 3]
        return float(self.depth_m - moved @ then[:3, 2])

    @property
    def box_px(self) -> float:
        """sqrt(w h) of the last detection: how many pixels the estimate rests on (0: none)."""
        return 0.0 if self.box is None else box_size_px(self.box)


def box_xywh(box) -> list[float]:
    x1, y1, x2, y2 = box
    return [(x1 + x2) / 2.0, (y1 + y2) / 2.0, x2 - x1, y2 - y1]


def approach_done(estimator: ActiveDepthEstimator, travelled_m: float, cfg: DepthConfig) -> bool:
    """Depth's stop rule: the estimate is within cfg.stop_m, once enough motion backs it (one tiny
    motion can't: a 10-14 px domino box over 9 cm of travel gave 0.03 m for a 0.3 m depth), only
    once the boxes grew as much as the estimate says they should, and once the estimate has stopped
    moving, or is so near, by the widths and by the heights alike, that the fingertips come close
    (docs/experiments/config-rationale.md, depth.*)."""
    near = cfg.unsettled_stop_m
    return (estimator.done and len(estimator.aggregated_points()) >= cfg.min_estimates
            and travelled_m >= cfg.min_travel_m
            and estimator.growth_supports(cfg.min_growth_fraction)
            and (cfg.settle_m <= 0 or estimator.settled(cfg.settle_m, cfg.aggregate_every_m)
                 or (estimator.latest.depth_m <= near and estimator.near_by_each_size(near))))


class Depth(AsyncTask):
    task_name = "depth"
    reads = (keys.LPLUS, keys.TARGET)
    writes = (keys.DEPTH,)

    async def run(self) -> None:
        target = self.bb.get(keys.TARGET)
        if target is None:
            raise TaskAborted("depth", "no target on the blackboard")
        cfg = self.cfg
        estimator = active_estimator(cfg.depth, cfg.robot.hand_camera)
        start = {}
        last_pose = {}

        def on_detection(frame, box) -> bool:
            pose = np.asarray(frame.camera_pose, dtype=float)
            start.setdefault("pose", pose)
            last_pose["pose"] = pose
            if box is not None:
                estimator.add(box_xywh(box), pose)
                if isinstance(estimator.latest, DepthEstimate):
                    self.signal("depth_estimate_m", frame.stamp, estimator.latest.depth_m)
            travelled = float(np.linalg.norm(pose[:3, 3] - start["pose"][:3, 3]))
            if travelled > cfg.depth.max_travel_m:
                raise TaskAborted("depth", f"advanced {travelled:.2f} m without reaching {cfg.depth.stop_m} m")
            return approach_done(estimator, travelled, cfg.depth)

        end = await servo_to(self, target.label, cfg.servo.s_star, cfg.servo.tolerance_depth_px, "depth",
                             start_box=target.box, extra_twist=[0.0, 0.0, cfg.depth.speed_m_s, 0.0, 0.0, 0.0],
                             on_detection=on_detection, max_missing=cfg.depth.max_missing)
        boxes, dz = estimator.observations()
        log.debug("%s: boxes %s dz %s", self.name, np.round(boxes, 1).tolist(), np.round(dz, 4).tolist())
        pose = np.asarray(last_pose["pose"], dtype=float)
        result = estimator.grasp_depth(pose)
        if isinstance(result, CannotEstimate):
            raise TaskAborted("depth", f"cannot estimate depth: {result.reason}")
        self.bb.set(keys.DEPTH, DepthResult(depth_m=float(result.depth_m), camera_pose=pose,
                                            n_estimates=int(result.n_observations), box=end.box,
                                            frame=end.frame))
        log.info("%s: %s at %.3f m (%s, %d observations)", self.name, target.label, result.depth_m, result.method,
                 result.n_observations)
        at_last_box = estimator.grasp_depth()     # at the last detection's pose, the frame of the movement
        if isinstance(at_last_box, DepthEstimate):
            self.mission_log.record_depth(target.label, estimator.observations()[0], estimator.movement(),
                                          estimator.last_pose, at_last_box.depth_m, at_last_box.method)
        self.mission_log.mark(target.label, "depth")
        await self.emit("depth", target.label)
