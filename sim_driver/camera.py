"""Pinhole cameras rendered with pybullet's TinyRenderer, and ground-truth boxes from segmentation.

A camera is given by OpenCV intrinsics (fx, fy, cx, cy; pixel i's centre at coordinate i) and
its optical-frame pose (x right, y down, z forward -> world). The OpenGL view and projection
matrices are built from exactly those, so an image point obeys u = fx x/z + cx, v = fy y/z + cy.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as pb
from scipy import ndimage

NEAR_M = 0.02
FAR_M = 10.0


@dataclass(frozen=True)
class Intrinsics:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def projection_gl(self, near: float = NEAR_M, far: float = FAR_M) -> list[float]:
        """OpenGL projection (column-major) of these intrinsics."""
        w, h = self.width, self.height
        cx, cy = self.cx + 0.5, self.cy + 0.5       # pixel centres -> continuous image coordinates
        p = np.array([[2 * self.fx / w, 0.0, 1.0 - 2 * cx / w, 0.0],
                      [0.0, 2 * self.fy / h, 2 * cy / h - 1.0, 0.0],
                      [0.0, 0.0, -(far + near) / (far - near), -2 * far * near / (far - near)],
                      [0.0, 0.0, -1.0, 0.0]])
        return p.T.reshape(-1).tolist()

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Nx3 optical-frame points -> Nx2 pixel coordinates (points must have z > 0)."""
        z = points_cam[:, 2:3]
        return np.hstack([self.fx * points_cam[:, 0:1] / z + self.cx, self.fy * points_cam[:, 1:2] / z + self.cy])


_GL_FROM_CV = np.diag([1.0, -1.0, -1.0, 1.0])


def view_gl(camera_pose: np.ndarray) -> list[float]:
    """OpenGL view matrix (column-major) for an optical-frame camera pose (camera -> world)."""
    return np.linalg.inv(camera_pose @ _GL_FROM_CV).T.reshape(-1).tolist()


@dataclass
class Render:
    rgb: np.ndarray                 # HxWx3 uint8
    depth: np.ndarray | None        # HxW float32 metres along z (NaN: nothing within FAR_M)
    segmentation: np.ndarray        # HxW int32 body id, -1 background


def scaled(intr: Intrinsics, scale: float) -> Intrinsics:
    """The same camera at `scale` x the resolution (pixel-centre convention kept)."""
    w, h = max(1, round(intr.width * scale)), max(1, round(intr.height * scale))
    sx, sy = w / intr.width, h / intr.height
    return Intrinsics(w, h, intr.fx * sx, intr.fy * sy, (intr.cx + 0.5) * sx - 0.5, (intr.cy + 0.5) * sy - 0.5)


def render(cid: int, intr: Intrinsics, camera_pose: np.ndarray, lighting: dict, want_depth: bool,
           scale: float = 1.0) -> Render:
    """Render at `intr`; with scale < 1 rasterise at that fraction of the size and upsample
    (bilinear colour, nearest depth and segmentation): cheaper, softer images, same geometry."""
    if scale < 1.0:
        import cv2

        low = render(cid, scaled(intr, scale), camera_pose, lighting, want_depth)
        size = (intr.width, intr.height)
        return Render(rgb=cv2.resize(low.rgb, size, interpolation=cv2.INTER_LINEAR),
                      depth=None if low.depth is None else cv2.resize(low.depth, size, interpolation=cv2.INTER_NEAREST),
                      segmentation=cv2.resize(low.segmentation.astype(np.float32), size,
                                              interpolation=cv2.INTER_NEAREST).astype(np.int32))
    _, _, rgba, depth_buf, seg = pb.getCameraImage(
        intr.width, intr.height, viewMatrix=view_gl(camera_pose), projectionMatrix=intr.projection_gl(),
        renderer=pb.ER_TINY_RENDERER, physicsClientId=cid, **lighting)
    rgb = np.asarray(rgba, dtype=np.uint8).reshape(intr.height, intr.width, 4)[:, :, :3].copy()
    seg = np.asarray(seg, dtype=np.int32).reshape(intr.height, intr.width)
    depth = None
    if want_depth:
        d = np.asarray(depth_buf, dtype=np.float32).reshape(intr.height, intr.width)
        depth = (FAR_M * NEAR_M / (FAR_M - (FAR_M - NEAR_M) * d)).astype(np.float32)
        depth[d >= 1.0 - 1e-7] = np.nan
    return Render(rgb=rgb, depth=depth, segmentation=seg)


@dataclass(frozen=True)
class BoxRecord:
    id: int
    label: str
    kind: str
    box: tuple[int, int, int, int]   # x1, y1, x2, y2 (x2, y2 exclusive)
    pixels: int
    visible_fraction: float

    def as_json(self) -> dict:
        return {"id": self.id, "label": self.label, "kind": self.kind, "box": list(self.box),
                "pixels": self.pixels, "visible_fraction": round(self.visible_fraction, 4)}


def in_image_fraction(intr: Intrinsics, camera_pose: np.ndarray, corners_world: np.ndarray) -> float:
    """Fraction of the projected bounding box (of 8 world corners) that lies inside the image."""
    cam = (np.linalg.inv(camera_pose) @ np.c_[corners_world, np.ones(len(corners_world))].T).T[:, :3]
    if np.any(cam[:, 2] <= NEAR_M):
        front = cam[cam[:, 2] > NEAR_M]
        if len(front) == 0:
            return 0.0
        cam = front
    uv = intr.project(cam)
    x1, y1 = uv.min(axis=0)
    x2, y2 = uv.max(axis=0)
    area = max(x2 - x1, 1e-6) * max(y2 - y1, 1e-6)
    ix = max(0.0, min(x2, intr.width) - max(x1, 0.0))
    iy = max(0.0, min(y2, intr.height) - max(y1, 0.0))
    return float(min(1.0, ix * iy / area))


def boxes_from_segmentation(seg: np.ndarray, bodies: dict[int, tuple[str, str]],
                            visible_fraction) -> list[BoxRecord]:
    """Tight boxes of each known body's visible pixels; `bodies`: id -> (label, kind);
    `visible_fraction(id)` is asked only for the bodies that are in the image."""
    labels = np.where(seg >= 0, seg + 1, 0)
    top = int(labels.max()) if labels.size else 0
    if top == 0:
        return []
    counts = np.bincount(labels.reshape(-1), minlength=top + 1)
    slices = ndimage.find_objects(labels)
    out = []
    for body, (label, kind) in bodies.items():
        idx = body + 1
        if idx > top or counts[idx] == 0 or slices[idx - 1] is None:
            continue
        sy, sx = slices[idx - 1]
        out.append(BoxRecord(id=body, label=label, kind=kind, box=(sx.start, sy.start, sx.stop, sy.stop),
                             pixels=int(counts[idx]), visible_fraction=float(visible_fraction(body))))
    return out


def visible_surface_fraction(cid: int, body: int, surface_w: np.ndarray, normals_w: np.ndarray,
                             intr: Intrinsics, camera_pose: np.ndarray) -> float:
    """Share of the body's camera-facing surface that is inside the image and not hidden by another
    body (a ray from the camera to each surface sample), each sample weighted by the solid angle
    it covers (cos(view angle) / distance^2), so it tracks the share of the object's pixels. 1.0 =
    all of it in view."""
    c = camera_pose[:3, 3]
    to_cam = c - surface_w
    dist = np.linalg.norm(to_cam, axis=1)
    weight = np.einsum("ij,ij->i", normals_w, to_cam) / np.maximum(dist, 1e-6) ** 3
    front = weight > 0
    total = float(weight[front].sum())
    if total <= 0:
        return 0.0
    pts, nrm, weight = surface_w[front], normals_w[front], weight[front]
    cam = (np.linalg.inv(camera_pose) @ np.c_[pts, np.ones(len(pts))].T).T[:, :3]
    ok = cam[:, 2] > NEAR_M
    uv = intr.project(np.where(ok[:, None], cam, 1.0))
    ok &= (uv[:, 0] >= -0.5) & (uv[:, 0] < intr.width - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] < intr.height - 0.5)
    if not ok.any():
        return 0.0
    ends = pts[ok] + 0.002 * nrm[ok]           # just outside the surface: an unblocked ray hits nothing
    hits = pb.rayTestBatch([c.tolist()] * len(ends), ends.tolist(), physicsClientId=cid)
    seen = np.array([h[0] in (-1, body) for h in hits])   # the body hiding itself is not "hidden"
    return float(min(1.0, weight[ok][seen].sum() / total))
