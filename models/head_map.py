"""The head RGB-D map of the paper's dynamic pick-and-place: where the detected objects and placement
targets are, in the odometry frame, from the head camera's boxes and registered depth.

Each box becomes the median 3-D point of the depth image inside it (`box_point`); `ObjectMap` keeps
those points per label from sweep to sweep: a sighting near an entry of its label is that entry seen
again (merged), one farther away is another object (several cups share a colour), an entry the camera
looks at without seeing it any more has moved or been taken (dropped), and the robot removes what it
tidied. A label there is one of (a placement target: `bin_red`) has one entry, which a sighting
anywhere moves, and which a view that misses it does not drop (a bin close by is often only partly in
view and not detected). Pure numpy: the leaves in behaviours/head_find.py feed it.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class PinholeCamera:
    """A depth-registered pinhole camera: focal length f (px), principal point (cx, cy), image size."""

    f: float
    cx: float
    cy: float
    width: int
    height: int

    @classmethod
    def head(cls, cfg) -> PinholeCamera:
        """The head camera of the `robot.head_camera` config (principal point at the image centre)."""
        return cls(cfg.f, cfg.width / 2.0, cfg.height / 2.0, cfg.width, cfg.height)

    @classmethod
    def hand(cls, cfg) -> PinholeCamera:
        """The hand camera of the `robot.hand_camera` config (its fx; the simulated camera has fx = fy)."""
        return cls(cfg.fx, cfg.cx, cfg.cy, cfg.width, cfg.height)

    def project(self, point_cam: np.ndarray) -> tuple[float, float] | None:
        """Pixel of a camera-frame point (optical frame: z forward), None when it is behind the camera."""
        x, y, z = (float(v) for v in point_cam)
        if z <= 1e-6:
            return None
        return self.f * x / z + self.cx, self.f * y / z + self.cy


def to_camera(point, camera_pose) -> np.ndarray:
    """An odom point in the optical frame of a camera at `camera_pose` (4x4 camera -> odom)."""
    return (np.linalg.inv(np.asarray(camera_pose, dtype=float)) @ np.append(np.asarray(point, dtype=float), 1.0))[:3]


def box_point(depth: np.ndarray, box, camera: PinholeCamera, camera_pose: np.ndarray,
              min_depth_m: float = 0.1, max_depth_m: float = 10.0) -> np.ndarray | None:
    """Paper: a box maps to "the median 3-D point of the depth image inside it". Every pixel of the
    box with a valid depth is back-projected (optical frame), the per-axis median taken, and the point
    moved to odom by the camera pose (4x4 camera -> odom). None when no pixel of the box has a depth
    within [min_depth_m, max_depth_m]."""
    h, w = depth.shape[:2]
    x1, y1, x2, y2 = (float(v) for v in box)
    c1, r1 = max(0, int(np.floor(x1))), max(0, int(np.floor(y1)))
    c2, r2 = min(w, int(np.ceil(x2))), min(h, int(np.ceil(y2)))
    if c2 <= c1 or r2 <= r1:
        return None
    z = np.asarray(depth[r1:r2, c1:c2], dtype=np.float64)
    valid = np.isfinite(z) & (z >= min_depth_m) & (z <= max_depth_m)
    if not valid.any():
        return None
    rows, cols = np.nonzero(valid)
    z = z[valid]
    u, v = cols + c1 + 0.5, rows + r1 + 0.5          # pixel centres
    points = np.stack([(u - camera.cx) * z / camera.f, (v - camera.cy) * z / camera.f, z], axis=1)
    median = np.median(points, axis=0)
    return (np.asarray(camera_pose, dtype=float) @ np.append(median, 1.0))[:3]


@dataclass(frozen=True)
class Sighting:
    """One detection of a head image as a point: label, odom point (m), score, the box it came from."""

    label: str
    point: np.ndarray
    score: float
    box: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)


@dataclass
class MapEntry:
    """One mapped object or placement target, as last seen."""

    id: int
    label: str
    point: np.ndarray            # odom, m
    score: float
    stamp: float                 # robot time it was last seen
    box: tuple[float, float, float, float]    # its box in that head image
    sightings: int = 1


@dataclass
class View:
    """What one head image could see: a point is in view when it projects inside the image (a margin
    in px off the border) and the depth there is not nearer than the point by more than `occluded_m`."""

    camera: PinholeCamera
    camera_pose: np.ndarray      # 4x4 camera -> odom
    depth: np.ndarray
    margin_px: float = 20.0
    occluded_m: float = 0.15

    def sees(self, point: np.ndarray) -> bool:
        cam = to_camera(point, self.camera_pose)
        pixel = self.camera.project(cam)
        if pixel is None:
            return False
        u, v = pixel
        m = self.margin_px
        if not (m <= u < self.camera.width - m and m <= v < self.camera.height - m):
            return False
        z = float(self.depth[int(v), int(u)])
        return not (np.isfinite(z) and 0.0 < z < cam[2] - self.occluded_m)


@dataclass
class ObjectMap:
    """Mapped objects and placement targets per label. merge_radius_m: a sighting this near an entry
    of its label is that entry again (its point moves to the new sighting: objects move). unique: the
    labels there is one object of."""

    merge_radius_m: float = 0.15
    unique: Callable[[str], bool] = lambda label: False
    entries: dict[int, MapEntry] = field(default_factory=dict)
    _next_id: int = 1

    def observe(self, sightings: list[Sighting], stamp: float, view: View | None = None) -> list[int]:
        """Add one image's sightings; returns the ids they were mapped to. With `view`, entries that
        image should have seen but did not are dropped (moved or taken)."""
        ids = []
        for s in sightings:
            point = np.asarray(s.point, dtype=float)
            within = None if self.unique(s.label) else self.merge_radius_m
            entry = self.nearest([s.label], point[:2], within, exclude=ids)
            if entry is None:
                entry = MapEntry(self._next_id, s.label, point, float(s.score), stamp, tuple(s.box), 0)
                self.entries[entry.id] = entry
                self._next_id += 1
            entry.point, entry.score, entry.stamp, entry.box = point, float(s.score), stamp, tuple(s.box)
            entry.sightings += 1
            ids.append(entry.id)
        if view is not None:
            for entry in list(self.entries.values()):
                if entry.id not in ids and not self.unique(entry.label) and view.sees(entry.point):
                    del self.entries[entry.id]
        return ids

    def nearest(self, labels, xy, within_m: float | None = None, exclude=()) -> MapEntry | None:
        """The entry of one of `labels` nearest the odom position `xy` (x, y), optionally within a radius."""
        best, best_d = None, np.inf
        for entry in self.entries.values():
            if entry.label not in labels or entry.id in exclude:
                continue
            d = float(np.hypot(*(entry.point[:2] - np.asarray(xy[:2], dtype=float))))
            if d < best_d and (within_m is None or d <= within_m):
                best, best_d = entry, d
        return best

    def remove(self, entry_id: int) -> None:
        """Forget an entry (the robot tidied that object)."""
        self.entries.pop(entry_id, None)

    def of(self, labels) -> list[MapEntry]:
        return [e for e in self.entries.values() if e.label in labels]
