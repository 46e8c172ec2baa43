"""Zoomed detection around a tracked target: a crop of the frame, scaled up to the full input size.

A standing domino seen from the find height is a 10-15 px box; the detector, fitted on a handful
of full frames, scored it 0.01-0.02 in the Servo and Depth failure images of a learned-detector
mission, and 0.999-1.0 on a 2x crop around the same place (the few-shot training set has it at
that size through zoom and copy-paste augmentation). A tracker knows where its target is, so it
can ask for the crop: one inference of the same input size, at twice the resolution.

Only as a second look: the detector fitted on the first Find image alone scored a 30 px lego
brick 0.997 in the full frame and found nothing on the 2x crop (a size it had not been shown), so
the crop is searched only where the full frame has no box of the target's label.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import replace

import cv2
import numpy as np

_EDGE_PX = 1.0      # a box this close to a crop edge that is not an image edge was cut by the crop


def zoom_window(centre: Sequence[float], width: int, height: int, zoom: float) -> tuple[int, int, int, int]:
    """(x0, y0, w, h): the 1/zoom crop of a width x height image centred on `centre`, shifted
    to stay inside the image."""
    if zoom < 1:
        raise ValueError(f"zoom must be >= 1, got {zoom}")
    w, h = int(round(width / zoom)), int(round(height / zoom))
    x0 = int(round(min(max(centre[0] - w / 2, 0), width - w)))
    y0 = int(round(min(max(centre[1] - h / 2, 0), height - h)))
    return x0, y0, w, h


def detect_zoomed(predict: Callable[[np.ndarray, float | None], list], image: np.ndarray,
                  centre: Sequence[float], zoom: float, threshold: float | None = None) -> list:
    """Detections of `predict(image, threshold)` run on the zoomed crop around `centre`, in the
    full image's pixels. Boxes the crop cut (touching a crop edge inside the image) are dropped:
    their centre is not the object's."""
    height, width = image.shape[:2]
    x0, y0, w, h = zoom_window(centre, width, height, zoom)
    crop = cv2.resize(image[y0:y0 + h, x0:x0 + w], (width, height), interpolation=cv2.INTER_LINEAR)
    sx, sy = w / width, h / height
    out = []
    for det in predict(crop, threshold):
        x1, y1, x2, y2 = (float(v) for v in det.box)
        box = (x0 + x1 * sx, y0 + y1 * sy, x0 + x2 * sx, y0 + y2 * sy)
        cut = ((box[0] - x0 < _EDGE_PX and x0 > 0) or (x0 + w - box[2] < _EDGE_PX and x0 + w < width)
               or (box[1] - y0 < _EDGE_PX and y0 > 0) or (y0 + h - box[3] < _EDGE_PX and y0 + h < height))
        if not cut:
            out.append(replace(det, box=box))
    return out
