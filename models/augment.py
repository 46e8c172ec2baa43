"""Augmentations for a hand camera looking down at a floor.

Seen from above, an object has no canonical "up": all eight flips/90-degree rotations of a view
are views the robot can take. Height above the floor changes scale; lighting changes colour;
motion blurs. Copy-paste puts each annotated object onto other images (and at other scales), so a
handful of boxes turns into many positives in varied context. All randomness comes from the
`numpy.random.Generator` passed in, so a seed fixes the whole training set.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass
class Sample:
    """An image with its boxes (N, 4 xyxy px float32) and integer labels (N,)."""

    image: np.ndarray
    boxes: np.ndarray
    labels: np.ndarray

    def copy(self) -> Sample:
        return Sample(self.image.copy(), self.boxes.copy(), self.labels.copy())


def dihedral(s: Sample, k: int, flip: bool) -> Sample:
    """Rotate by k*90 degrees counter-clockwise, then mirror left-right if `flip`."""
    img, b = s.image, s.boxes.copy()
    for _ in range(k % 4):
        h, w = img.shape[:2]
        img = np.rot90(img)                     # CCW: (x, y) -> (y, w - x)
        b = np.stack([b[:, 1], w - b[:, 2], b[:, 3], w - b[:, 0]], axis=1) if len(b) else b
    if flip:
        w = img.shape[1]
        img = img[:, ::-1]
        b = np.stack([w - b[:, 2], b[:, 1], w - b[:, 0], b[:, 3]], axis=1) if len(b) else b
    return Sample(np.ascontiguousarray(img), b.astype(np.float32), s.labels.copy())


def colour_jitter(img: np.ndarray, rng: np.random.Generator, strength: float = 1.0) -> np.ndarray:
    """Brightness, contrast, saturation and a small hue shift."""
    out = img.astype(np.float32)
    bright = 1.0 + rng.uniform(-0.3, 0.3) * strength
    contrast = 1.0 + rng.uniform(-0.3, 0.3) * strength
    mean = out.mean()
    out = (out - mean) * contrast + mean * bright
    out = np.clip(out, 0, 255).astype(np.uint8)
    hsv = cv2.cvtColor(out, cv2.COLOR_RGB2HSV).astype(np.int16)
    hsv[..., 0] = (hsv[..., 0] + int(rng.integers(-6, 7) * strength)) % 180
    hsv[..., 1] = np.clip(hsv[..., 1] * (1.0 + rng.uniform(-0.3, 0.3) * strength), 0, 255)
    return cv2.cvtColor(hsv.astype(np.uint8), cv2.COLOR_HSV2RGB)


def blur(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Gaussian (defocus) or linear (motion) blur of a few pixels."""
    if rng.random() < 0.5:
        sigma = rng.uniform(0.5, 1.8)
        return cv2.GaussianBlur(img, (0, 0), sigma)
    n = int(rng.integers(3, 8))
    kernel = np.zeros((n, n), np.float32)
    kernel[n // 2, :] = 1.0 / n
    m = cv2.getRotationMatrix2D(((n - 1) / 2, (n - 1) / 2), float(rng.uniform(0, 180)), 1.0)
    kernel = cv2.warpAffine(kernel, m, (n, n))
    return cv2.filter2D(img, -1, kernel / max(kernel.sum(), 1e-6))


def zoom(s: Sample, rng: np.random.Generator, max_zoom: float = 1.3, min_keep: float = 0.6) -> Sample:
    """Crop a random window 1/z of the image (z in [1, max_zoom]) and scale it back up: the camera
    nearer the floor. Boxes cut by the window keep their visible part if at least `min_keep` of
    their area stays."""
    h, w = s.image.shape[:2]
    z = rng.uniform(1.0, max_zoom)
    cw, ch = w / z, h / z
    x0, y0 = rng.uniform(0, w - cw), rng.uniform(0, h - ch)
    m = np.array([[z, 0, -x0 * z], [0, z, -y0 * z]], np.float32)
    img = cv2.warpAffine(s.image, m, (w, h), flags=cv2.INTER_LINEAR)
    b = (s.boxes - np.array([x0, y0, x0, y0], np.float32)) * z
    return _clip_boxes(Sample(img, b, s.labels.copy()), s.boxes, z, min_keep)


def _clip_boxes(s: Sample, old: np.ndarray, scale: float, min_keep: float) -> Sample:
    h, w = s.image.shape[:2]
    if not len(s.boxes):
        return s
    area0 = (old[:, 2] - old[:, 0]) * (old[:, 3] - old[:, 1]) * scale * scale
    b = s.boxes.copy()
    b[:, [0, 2]] = b[:, [0, 2]].clip(0, w)
    b[:, [1, 3]] = b[:, [1, 3]].clip(0, h)
    area = (b[:, 2] - b[:, 0]).clip(0) * (b[:, 3] - b[:, 1]).clip(0)
    keep = area >= min_keep * np.maximum(area0, 1e-6)
    return Sample(s.image, b[keep], s.labels[keep])


def _iou_one(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    if not len(boxes):
        return np.zeros(0)
    x1, y1 = np.maximum(box[0], boxes[:, 0]), np.maximum(box[1], boxes[:, 1])
    x2, y2 = np.minimum(box[2], boxes[:, 2]), np.minimum(box[3], boxes[:, 3])
    inter = (x2 - x1).clip(0) * (y2 - y1).clip(0)
    area = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    return inter / np.maximum(area, 1e-6)       # fraction of each existing box that `box` covers


def paste_scale(crop_shape: tuple[int, ...], rng: np.random.Generator, scale_range: tuple[float, float],
                size_px: tuple[float, float] | None = None) -> float:
    """Scale factor of one paste: uniform in `scale_range` of the crop's own size, or, with `size_px`,
    log-uniform so the pasted box's size sqrt(w h) lands in that range of pixels. The hand camera sees
    one object at 10-20 px from the find pose and at 150 px under the gripper; crops from one distance
    pasted at the others teach every distance from a failure at one."""
    if size_px is None:
        return float(rng.uniform(*scale_range))
    size = float(np.sqrt(crop_shape[0] * crop_shape[1]))
    target = float(np.exp(rng.uniform(np.log(size_px[0]), np.log(size_px[1]))))
    return target / max(size, 1.0)


def copy_paste(s: Sample, crops: list[tuple[np.ndarray, int]], rng: np.random.Generator, n: int,
               scale_range: tuple[float, float] = (0.7, 1.3), feather: float = 0.12,
               max_cover: float = 0.3, size_px: tuple[float, float] | None = None) -> Sample:
    """Paste up to `n` object crops (rectangular, edges feathered into the background) at random
    places, scales (`paste_scale`) and orientations; a paste may cover at most `max_cover` of any box
    already there."""
    out = s.copy()
    h, w = out.image.shape[:2]
    img = out.image.astype(np.float32)
    boxes, labels = list(out.boxes), list(out.labels)
    for _ in range(n):
        crop, label = crops[int(rng.integers(len(crops)))]
        crop = dihedral(Sample(crop, np.zeros((0, 4), np.float32), np.zeros(0, np.int64)),
                        int(rng.integers(4)), bool(rng.integers(2))).image
        sc = paste_scale(crop.shape, rng, scale_range, size_px)
        ch, cw = max(4, int(round(crop.shape[0] * sc))), max(4, int(round(crop.shape[1] * sc)))
        if ch >= h or cw >= w:
            continue
        shrink = ch < crop.shape[0]
        crop = cv2.resize(crop, (cw, ch), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
        crop = crop.astype(np.float32)
        for _try in range(10):
            x0, y0 = int(rng.integers(0, w - cw + 1)), int(rng.integers(0, h - ch + 1))
            box = np.array([x0, y0, x0 + cw, y0 + ch], np.float32)
            if not len(boxes) or _iou_one(box, np.array(boxes)).max() <= max_cover:
                break
        else:
            continue
        mask = _feather_mask(ch, cw, feather)
        region = img[y0:y0 + ch, x0:x0 + cw]
        img[y0:y0 + ch, x0:x0 + cw] = region * (1 - mask) + crop * mask
        boxes.append(box)
        labels.append(label)
    out.image = np.clip(img, 0, 255).astype(np.uint8)
    out.boxes = np.array(boxes, np.float32).reshape(-1, 4)
    out.labels = np.array(labels, np.int64)
    return out


def _feather_mask(h: int, w: int, feather: float) -> np.ndarray:
    """1 inside, ramping to ~0.3 at the rectangle's edge over `feather` of its size."""
    fy = np.minimum(np.arange(h) + 0.5, h - np.arange(h) - 0.5) / max(feather * h, 1.0)
    fx = np.minimum(np.arange(w) + 0.5, w - np.arange(w) - 0.5) / max(feather * w, 1.0)
    m = np.minimum(fy[:, None], fx[None, :]).clip(0, 1)
    return (0.3 + 0.7 * m)[..., None].astype(np.float32)


def resize(s: Sample, scale: float) -> Sample:
    """Scale image and boxes by `scale` (area interpolation when shrinking)."""
    if scale == 1.0:
        return s
    h, w = s.image.shape[:2]
    size = (int(round(w * scale)), int(round(h * scale)))
    img = cv2.resize(s.image, size, interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)
    return Sample(img, s.boxes * scale, s.labels.copy())
