"""The Depth task's estimator by name (config depth.method), as a DepthMethod on pixel boxes.

- `box_ls`: ODMD's Box_LS, box sizes and the motion along the optical axis only (the paper's).
- `fits`: the median of three whole-sequence pinhole fits (models/depth_net.py pinhole_fits_depth),
  which also use the box centres and the sideways motion and down-weight a box that does not fit.
- `hybrid`: HybridDepth, Box_LS when the boxes fit the pinhole model exactly, else the learned
  correction on top of the fits (trained on ODMD-recipe sequences only).

Why a choice: on ODMD's real-HSR validation set the fits and the hybrid are much closer than Box_LS
(`clickbot bench odmd`, docs/experiments/odmd-depth.md); the mission's learned boxes are noisy in the
same way.
The fits and the network work in ODMD-normalised boxes of the HSR hand camera: pixel boxes are
divided by the image size, and a camera with other intrinsics is refused (the normalised constants
of models/depth_fit.py would be wrong for it).
"""
from __future__ import annotations

from functools import cache

import numpy as np

from models.depth import ActiveDepthEstimator, DepthMethod, box_ls_on_movement
from models.depth_fit import CX, CY, FX, FY

METHODS = ("box_ls", "fits", "hybrid")


def check_camera(cam) -> None:
    """ValueError unless `cam` (width, height, fx, fy, cx, cy) is the geometry the fits assume."""
    got = (cam.fx / cam.width, cam.fy / cam.height, cam.cx / cam.width, cam.cy / cam.height)
    if not np.allclose(got, (FX, FY, CX, CY), rtol=1e-6, atol=1e-9):
        raise ValueError(f"fits and hybrid assume the HSR hand camera (fx/width {FX:.4f}, fy/height "
                         f"{FY:.4f}, cx/width {CX:.4f}, cy/height {CY:.4f}); this camera gives "
                         f"{', '.join(f'{v:.4f}' for v in got)}: use depth.method box_ls")


def normalised(method, width: int, height: int) -> DepthMethod:
    """`method` (normalised boxes) as a method on pixel boxes [xc, yc, w, h]."""
    scale = np.array([width, height, width, height], dtype=float)

    def on_pixels(boxes, movement):
        return method(np.asarray(boxes, dtype=float) / scale, movement)

    on_pixels.name = getattr(method, "name", "normalised")
    return on_pixels


def depth_method(name: str, cam) -> DepthMethod:
    """The DepthMethod called `name` for hand camera `cam` (config robot.hand_camera)."""
    if name == "box_ls":
        return box_ls_on_movement                     # scale-free: pixels as they are
    if name not in METHODS:
        raise ValueError(f"depth.method: expected one of {METHODS}, got {name!r}")
    check_camera(cam)
    return normalised(_estimator(name), cam.width, cam.height)


def active_estimator(depth_cfg, hand_camera) -> ActiveDepthEstimator:
    """The Depth task's estimator as config `depth` describes it, its method by depth.method."""
    return ActiveDepthEstimator(depth_cfg.stop_m, depth_cfg.aggregate_every_m,
                                depth_method(depth_cfg.method, hand_camera), depth_cfg.grasp_estimate)


@cache
def _estimator(name: str):
    """One estimator per name for the process (the network's weights are read once)."""
    from models.depth_net import HybridDepth, PinholeFitsDepth  # torch only when these are used
    return PinholeFitsDepth() if name == "fits" else HybridDepth()
