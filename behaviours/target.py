"""The object a task works on: a detection with the frame it came from."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from behaviours.failure import FailureImage
from models.servo import box_centre


@dataclass(frozen=True)
class Target:
    label: str
    box: tuple[float, float, float, float]     # x1, y1, x2, y2 px
    score: float
    stamp: float
    camera_pose: np.ndarray
    point: np.ndarray | None = None            # odom, m: where the head RGB-D map has it (HeadFind)
    map_id: int | None = None                  # its entry in the map


def failure_image(frame, camera: str = "hand") -> FailureImage:
    return FailureImage(image=frame.image, stamp=frame.stamp, camera_pose=np.asarray(frame.camera_pose),
                        camera=getattr(frame, "camera", camera))


def inside(point, box) -> bool:
    x1, y1, x2, y2 = box
    return x1 <= point[0] <= x2 and y1 <= point[1] <= y2


def size_on_floor_m(box, camera_pose, cam) -> float | None:
    """The longer side of `box` in metres on the plane square to the optical axis through the point where the
    ray of the box's centre meets the floor (z = 0 in the pose's world frame): pinhole, size = px * depth / f.
    None where that ray does not go down to the floor."""
    pose = np.asarray(camera_pose, dtype=float)
    (x1, y1, x2, y2), (u, v) = box, box_centre(box)
    ray = pose[:3, :3] @ np.array([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, 1.0])
    if ray[2] >= 0 or pose[2, 3] <= 0:
        return None
    depth = -pose[2, 3] / ray[2]             # along the optical axis: the ray's z-component in the camera is 1
    return float(max((x2 - x1) / cam.fx, (y2 - y1) / cam.fy) * depth)
