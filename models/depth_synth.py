"""Synthetic depth-from-motion-and-detection sequences made with the ODMD recipe.

Why: the learned depth estimator (models/depth_net.py) trains only on data generated here, never on
the ODMD validation files, which stay for measuring. The recipe (ODMD, CVPR 2021): the camera starts
0.55-1 m from an object of size 0.01-0.175 m, moves by up to [0.25, 0.175, 0.325] m per axis (at
least 0.05 m along the optical axis, toward or away), with 10 observations whose per-axis positions
are sorted uniform samples along the way. Boxes come from the HSR hand camera's pinhole model
(fx = fy = 205.5 px, 640x480), normalised [xc, yc, w, h]. `camera_movement` follows the ODMD files:
observation i's camera position minus the last one's, +z toward the object, so the depth at row i
is depth - dz_i (measured on the files: this reproduces Box_LS exactly).

Perturbations: "motion" adds N(0, 0.01 m) to the camera movement (last row stays zero);
"detection" adds N(0, 0.001) to every box value and, in 10 % of sequences, swaps one box for
another sequence's; "robot" is this project's stand-in for a real detector on a real robot
(straight-line motion, larger size-dependent box noise, a per-sequence box scale bias and
kinematic noise), used only to widen the training distribution.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

N_OBS = 10
FX_NORM = 205.5 / 640.0     # fx / image width
FY_NORM = 205.5 / 480.0     # fy / image height
MAX_MOTION_M = np.array([0.25, 0.175, 0.325])
PERTURBATIONS = ("none", "motion", "detection", "robot")


@dataclass
class OdmdBatch:
    boxes: np.ndarray            # (N, 10, 4) normalised [xc, yc, w, h]
    camera_movement: np.ndarray  # (N, 10, 3) m, last row zero
    depth: np.ndarray            # (N,) m at the last observation


def _positions(n: int, rng: np.random.Generator, straight: np.ndarray) -> np.ndarray:
    """(n,10,3) camera positions relative to the start; row 9 is the total motion."""
    total = rng.uniform(-1, 1, (n, 3)) * MAX_MOTION_M
    total[:, 2] = rng.choice([-1.0, 1.0], n) * rng.uniform(0.05, MAX_MOTION_M[2], n)
    frac = np.sort(rng.uniform(0, 1, (n, N_OBS - 2, 3)), axis=1)
    lin = np.sort(rng.uniform(0, 1, (n, N_OBS - 2, 1)), axis=1).repeat(3, axis=2)
    frac = np.where(straight[:, None, None], lin, frac)
    frac = np.concatenate([np.zeros((n, 1, 3)), frac, np.ones((n, 1, 3))], axis=1)
    return frac * total[:, None, :]


def generate(n: int, rng: np.random.Generator, perturbation: str = "none") -> OdmdBatch:
    """n sequences of 10 observations with the given perturbation (see module doc)."""
    if perturbation not in PERTURBATIONS:
        raise ValueError(f"perturbation: one of {PERTURBATIONS}, got {perturbation!r}")
    robot = perturbation == "robot"
    out_b, out_m, out_z = [], [], []
    need = n
    while need > 0:
        m = int(need * 1.3) + 16
        straight = np.full(m, robot) if robot else np.zeros(m, bool)
        pos = _positions(m, rng, straight)                      # toward the object is +z
        start_depth = rng.uniform(0.55, 1.0, m)
        if robot:
            start_depth = rng.uniform(0.35, 1.4, m)
        depth_i = start_depth[:, None] - pos[..., 2]            # (m,10)
        size = rng.uniform(0.01, 0.175, (m, 2))
        c0 = rng.normal(0.5, 0.11, (m, 2))                      # box centre at the start
        obj = (c0 - 0.5) / np.array([FX_NORM, FY_NORM]) * start_depth[:, None]   # lateral position
        rel = obj[:, None, :] - pos[..., :2]
        xc = 0.5 + FX_NORM * rel[..., 0] / depth_i
        yc = 0.5 + FY_NORM * rel[..., 1] / depth_i
        w = FX_NORM * size[:, 0:1] / depth_i
        h = FY_NORM * size[:, 1:2] / depth_i
        boxes = np.stack([xc, yc, w, h], axis=-1)
        ok = (depth_i.min(1) > 0.1) & np.all((boxes[..., :2] > 0.05) & (boxes[..., :2] < 0.95), axis=(1, 2))
        movement = pos - pos[:, -1:, :]                          # ODMD sign: depth_i = depth - dz_i
        out_b.append(boxes[ok])
        out_m.append(movement[ok])
        out_z.append(depth_i[ok, -1])
        need -= int(ok.sum())
    boxes = np.concatenate(out_b)[:n]
    movement = np.concatenate(out_m)[:n]
    depth = np.concatenate(out_z)[:n]
    if perturbation == "motion":
        movement[:, :-1] += rng.normal(0, 0.01, movement[:, :-1].shape)
    elif perturbation == "detection":
        boxes = boxes + rng.normal(0, 0.001, boxes.shape)
        swap = np.flatnonzero(rng.uniform(size=n) < 0.1)
        rows = rng.integers(0, N_OBS, len(swap))
        boxes[swap, rows] = boxes[rng.integers(0, n, len(swap)), rows]
    elif robot:
        scale = np.exp(rng.normal(0, 0.05, (n, 1, 1)))
        rel_noise = np.exp(rng.normal(0, rng.uniform(0.01, 0.08, (n, 1, 1)), boxes[..., 2:].shape))
        boxes[..., 2:] *= scale * rel_noise
        boxes[..., :2] += rng.normal(0, 0.004, boxes[..., :2].shape)
        movement[:, :-1] += rng.normal(0, 0.004, movement[:, :-1].shape)
        drop = rng.uniform(size=(n, N_OBS)) < 0.01
        boxes[drop] = 0.0
    return OdmdBatch(boxes, movement, depth)


def generate_mixture(n: int, rng: np.random.Generator,
                     weights: dict[str, float] | None = None) -> OdmdBatch:
    """n sequences drawn from every perturbation in proportion to `weights` (default: equal)."""
    weights = weights or {p: 1.0 for p in PERTURBATIONS}
    names = list(weights)
    p = np.array([weights[k] for k in names], float)
    counts = rng.multinomial(n, p / p.sum())
    parts = [generate(int(c), rng, name) for name, c in zip(names, counts) if c > 0]
    order = rng.permutation(n)
    return OdmdBatch(np.concatenate([b.boxes for b in parts])[order],
                     np.concatenate([b.camera_movement for b in parts])[order],
                     np.concatenate([b.depth for b in parts])[order])
