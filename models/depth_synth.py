"""Synthetic depth-from-motion-and-detection sequences made with the ODMD recipe.

Why: the learned depth estimator (models/depth_net.py) trains only on data generated here, never on
the ODMD validation files, which stay for measuring. The recipe (ODMD, CVPR 2021, its public data
generator): the object starts 0.55-1 m in front of the camera, at a lateral position drawn so that
it stays in the HSR hand camera's view (fx = fy = 205.5 px, c = (320.5, 240.5), 640x480) for any
motion; each axis moves by a uniform amount up to [0.25, 0.175, 0.325] m (at least 0.05 m along the
optical axis) with a random sign; start and end are swapped in half the sequences; the 8 middle
positions are sorted uniform samples per axis. Object width and height are uniform in 0.01-0.175 m.
Boxes are normalised [xc, yc, w, h]. `camera_movement` follows the ODMD files: the object's position
relative to the last camera minus its position relative to camera i, so the depth at row i is
depth - dz_i (this reproduces Box_LS on the files exactly).

Perturbations (ODMD's): "motion" adds N(0, 0.01 m) to every non-final camera-movement value;
"detection" adds N(0, 0.001) to every box value and, in 10 % of sequences, replaces one
observation's box with the same observation's box of another sequence; "all" does both (the
configuration ODMD trains DBox on). "robot" is this project's stand-in for a real detector on a
real HSR: straight, evenly spaced motion, depths 0.2-1.4 m, objects that are rotated cuboids (boxes
bound their projected corners), multiplicative size noise and centre noise that are correlated over
time, heavy-tailed, larger for boxes near the image size, a slow vertical drift of the box centre,
and a small error in the executed motion. Its magnitudes were set from the statistics of box residuals on
ODMD's public robot validation set (no example of it is used for training); it only widens the
training distribution toward real detectors.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

N_OBS = 10
FX_NORM = 205.5 / 640.0     # fx / image width
FY_NORM = 205.5 / 480.0     # fy / image height
CX_NORM = 320.5 / 640.0
CY_NORM = 240.5 / 480.0
MAX_MOTION_M = np.array([0.25, 0.175, 0.325])
MIN_MOTION_M = np.array([0.0, 0.0, 0.05])
Z_START_M = (0.55, 1.0)
SIZE_M = (0.01, 0.175)
PERTURBATIONS = ("none", "motion", "detection", "all", "robot")
# The robot stand-in's magnitudes (see module doc): executed-motion scale error (log sd) and bend (m),
# cuboid objects, median log-size noise, its AR(1) correlation bound, extra noise of large boxes,
# median centre noise (x, y), vertical drift sd, per-sequence additive box-size margin (mean, sd).
ROBOT = {"motion_scale": 0.03, "motion_bend": 0.004, "cuboid": True, "size_noise": 0.015, "size_rho": 0.7,
         "big": 3.0, "centre_noise": (0.0015, 0.005), "drift": 0.008,
         "size_offset": (0.003, 0.003)}


@dataclass
class OdmdBatch:
    boxes: np.ndarray            # (N, 10, 4) normalised [xc, yc, w, h]
    camera_movement: np.ndarray  # (N, 10, 3) m, last row zero
    depth: np.ndarray            # (N,) m at the last observation


def _lateral_start(z: np.ndarray, rng: np.random.Generator, c: float, f: float, extent: float) -> np.ndarray:
    """Lateral start position (m) uniform in the band that keeps the object in view for any motion."""
    axis = 0 if extent == 640.0 else 1
    lo_a, hi_a = -c / f, (extent - c) / f
    margin = MAX_MOTION_M[axis] + SIZE_M[1] / 2
    lo_b = margin + MAX_MOTION_M[2] * c / f
    hi_b = -margin - MAX_MOTION_M[2] * (extent - c) / f
    return z * lo_a + lo_b + rng.uniform(size=len(z)) * (z * (hi_a - lo_a) + hi_b - lo_b)


def _odmd_positions(n: int, rng: np.random.Generator) -> np.ndarray:
    """(n,10,3) object positions relative to the camera at each observation (ODMD recipe)."""
    p0 = np.empty((n, 3))
    p0[:, 2] = rng.uniform(*Z_START_M, n)
    p0[:, 0] = _lateral_start(p0[:, 2], rng, 320.5, 205.5, 640.0)
    p0[:, 1] = _lateral_start(p0[:, 2], rng, 240.5, 205.5, 480.0)
    sign = rng.integers(0, 2, (n, 3)) * 2 - 1
    p1 = p0 + sign * (MIN_MOTION_M + (MAX_MOTION_M - MIN_MOTION_M) * rng.uniform(size=(n, 3)))
    swap = rng.integers(0, 2, n).astype(bool)
    p0[swap], p1[swap] = p1[swap].copy(), p0[swap].copy()
    frac = np.sort(rng.uniform(size=(n, N_OBS - 2, 3)), axis=1)
    mid = p0[:, None, :] + (p1 - p0)[:, None, :] * frac        # monotonic from p0 to p1 per axis
    return np.concatenate([p0[:, None], mid, p1[:, None]], axis=1)


def _project(pos: np.ndarray, size: np.ndarray) -> np.ndarray:
    """(n,10,4) normalised boxes of objects of size (n,2) at camera-relative positions (n,10,3)."""
    z = pos[..., 2]
    return np.stack([CX_NORM + FX_NORM * pos[..., 0] / z, CY_NORM + FY_NORM * pos[..., 1] / z,
                     FX_NORM * size[:, 0:1] / z, FY_NORM * size[:, 1:2] / z], axis=-1)


def _project_cuboid(pos: np.ndarray, size: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(n,10,4) boxes bounding the 8 projected corners of a randomly rotated cuboid (real objects
    have depth extent, so their boxes drift off the planar pinhole model as the view changes).
    `size` (n,2) is the cuboid's width and height; its depth extent is 0-0.7 times the smaller; the
    depth is that of the cuboid's nearest point (the planar model fits its front)."""
    n = len(pos)
    ext = np.concatenate([size, size.min(1, keepdims=True) * rng.uniform(0.0, 0.7, (n, 1))], axis=1)
    corners = np.array([[sx, sy, sz] for sx in (-.5, .5) for sy in (-.5, .5) for sz in (-.5, .5)])
    yaw, pitch = rng.uniform(-0.4, 0.4, n), rng.uniform(-0.4, 0.4, n)
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    rot = np.zeros((n, 3, 3))
    rot[:, 0, 0], rot[:, 0, 2], rot[:, 1, 1], rot[:, 2, 0], rot[:, 2, 2] = cy, sy, 1.0, -sy, cy
    tilt = np.zeros((n, 3, 3))
    tilt[:, 0, 0], tilt[:, 1, 1], tilt[:, 1, 2], tilt[:, 2, 1], tilt[:, 2, 2] = 1.0, cp, -sp, sp, cp
    local = np.einsum("nij,njk,nck->nci", tilt, rot, corners[None] * ext[:, None, :])   # (n,8,3)
    local[..., 2] -= local[..., 2].min(1, keepdims=True)        # the depth is that of the nearest point
    pts = pos[:, :, None, :] + local[:, None, :, :]                                      # (n,10,8,3)
    z = np.maximum(pts[..., 2], 1e-3)
    u = CX_NORM + FX_NORM * pts[..., 0] / z
    v = CY_NORM + FY_NORM * pts[..., 1] / z
    x0, x1 = np.clip(u.min(-1), 0, 1), np.clip(u.max(-1), 0, 1)       # a detector's box ends at the image edge
    y0, y1 = np.clip(v.min(-1), 0, 1), np.clip(v.max(-1), 0, 1)
    return np.stack([(x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0], axis=-1)


def _ar1(shape: tuple, rho: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Unit-variance AR(1) noise along axis 1 with per-sequence correlation rho (n,)."""
    e = rng.normal(size=shape)
    out = np.empty(shape)
    out[:, 0] = e[:, 0]
    r = rho.reshape((-1,) + (1,) * (len(shape) - 2))
    for i in range(1, shape[1]):
        out[:, i] = r * out[:, i - 1] + np.sqrt(1 - r ** 2) * e[:, i]
    return out


def _robot(n: int, rng: np.random.Generator) -> OdmdBatch:
    """The real-robot stand-in (see module doc)."""
    out_b, out_m, out_z = [], [], []
    need = n
    while need > 0:
        m = int(need * 1.6) + 16
        total = rng.uniform(-1, 1, (m, 3)) * np.array([0.34, 0.36, 0.43])
        frac = np.linspace(0.0, 1.0, N_OBS)
        z_end = rng.uniform(0.18, 1.35, m)
        size = rng.uniform(0.015, 0.16, (m, 2))
        c_end = rng.normal([0.5, 0.56], [0.11, 0.15], (m, 2))
        lat = (c_end - [CX_NORM, CY_NORM]) / [FX_NORM, FY_NORM] * z_end[:, None]
        p_end = np.concatenate([lat, z_end[:, None]], axis=1)
        # executed motion = commanded straight line with a scale error and a smooth deviation
        executed = total[:, None, :] * frac[None, :, None] * np.exp(rng.normal(0, ROBOT["motion_scale"], (m, 1, 1)))
        executed += ROBOT["motion_bend"] * np.sin(np.pi * frac)[None, :, None] * rng.normal(size=(m, 1, 3))
        pos = p_end[:, None, :] + executed - executed[:, -1:, :]   # object relative to camera i
        commanded = total[:, None, :] * frac[None, :, None]
        movement = commanded[:, -1:, :] - commanded                  # p_end - p_i on the commanded path
        boxes = _project_cuboid(pos, size, rng) if ROBOT["cuboid"] else _project(pos, size)
        ok = (np.linalg.norm(total, axis=1) > 0.12) & (np.abs(total[:, 2]) > 0.005)
        ok &= (pos[..., 2].min(1) > 0.12) & (z_end < 1.45)
        ok &= np.all((boxes[..., :2] > 0.03) & (boxes[..., :2] < 0.97) & (boxes[..., 2:] < 0.6), axis=(1, 2))
        out_b.append(boxes[ok])
        out_m.append(movement[ok])
        out_z.append(z_end[ok])
        need -= int(ok.sum())
    boxes, movement, depth = (np.concatenate(x)[:n].copy() for x in (out_b, out_m, out_z))
    sd = np.exp(rng.normal(np.log(ROBOT["size_noise"]), 0.55, (n, 1)))
    rho = rng.uniform(0.0, ROBOT["size_rho"], n)
    heavy = np.where(rng.uniform(size=(n, N_OBS)) < 0.05, 4.0, 1.0)
    big = 1.0 + ROBOT["big"] * np.clip(boxes[..., 2:] / 0.15 - 0.6, 0, None)   # near the image size: truncation
    noise = _ar1((n, N_OBS, 2), rho, rng) * sd[..., None] * heavy[..., None] * big
    boxes[..., 2:] *= np.exp(noise)
    boxes[..., 2:] += rng.normal(ROBOT["size_offset"][0], ROBOT["size_offset"][1], (n, 1, 1))   # detector margin
    boxes[..., 2:] = np.maximum(boxes[..., 2:], 0.001)
    c_sd = np.stack([np.exp(rng.normal(np.log(ROBOT["centre_noise"][0]), 0.6, n)),
                     np.exp(rng.normal(np.log(ROBOT["centre_noise"][1]), 0.5, n))], 1)
    boxes[..., :2] += _ar1((n, N_OBS, 2), rng.uniform(0.3, 0.8, n), rng) * c_sd[:, None, :]
    boxes[..., 1] += rng.normal(0, ROBOT["drift"], (n, 1)) * np.linspace(-1, 1, N_OBS)   # slow vertical drift
    drop = rng.uniform(size=(n, N_OBS)) < 0.004
    boxes[drop] = 0.0
    return OdmdBatch(boxes, movement, depth)


def generate(n: int, rng: np.random.Generator, perturbation: str = "none") -> OdmdBatch:
    """n sequences of 10 observations with the given perturbation (see module doc)."""
    if perturbation not in PERTURBATIONS:
        raise ValueError(f"perturbation: one of {PERTURBATIONS}, got {perturbation!r}")
    if perturbation == "robot":
        return _robot(n, rng)
    pos = _odmd_positions(n, rng)
    size = SIZE_M[0] + (SIZE_M[1] - SIZE_M[0]) * rng.uniform(size=(n, 2))
    boxes = _project(pos, size)
    movement = pos[:, -1:, :] - pos
    depth = pos[:, -1, 2].copy()
    if perturbation in ("motion", "all"):
        movement[:, :-1] += rng.normal(0, 0.01, movement[:, :-1].shape)
    if perturbation in ("detection", "all"):
        boxes = boxes + rng.normal(0, 0.001, boxes.shape)
        k = int(n * 0.1)
        change = rng.choice(n, k, replace=False)
        rows = rng.integers(0, N_OBS, k)
        boxes[change, rows] = boxes[rng.integers(0, n, k), rows]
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
