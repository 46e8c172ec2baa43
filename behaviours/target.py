"""The object a task works on: a detection with the frame it came from."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from behaviours.failure import FailureImage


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
