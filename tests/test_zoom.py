"""Zoomed detection around a tracked target (models/zoom.py) and Perception's second look with it.

The stand-in detector finds a dark square only when it covers at least 20 px of its input, as the
fitted detector missed 10-15 px dominoes: a 12 px square is missed in the full frame and found on
the zoomed crop, in the frame's own pixels.
"""

import numpy as np
import pytest

from behaviours.services import Perception
from models.detector import Detection
from models.zoom import detect_zoomed, zoom_window

H, W = 480, 640


def frame_with_square(x1, y1, size):
    img = np.full((H, W, 3), 200, np.uint8)
    img[y1:y1 + size, x1:x1 + size] = 20
    return img


class SquareDetector:
    """Boxes the dark pixels of its input when they span min_px to max_px; records its input sizes."""

    version, classes = 1, ["domino"]

    def __init__(self, min_px=20, max_px=10_000):
        self.min_px, self.max_px = min_px, max_px
        self.inputs = []

    def predict(self, image, threshold=None):
        self.inputs.append(image.shape)
        ys, xs = np.nonzero(image[..., 0] < 100)
        if len(xs) == 0 or not self.min_px <= xs.max() - xs.min() + 1 <= self.max_px:
            return []
        return [Detection(box=(float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1)),
                          label="domino", score=0.99)]


def test_the_window_is_centred_on_the_target_and_kept_inside_the_image():
    assert zoom_window((320, 240), W, H, 2.0) == (160, 120, 320, 240)
    assert zoom_window((10, 470), W, H, 2.0) == (0, 240, 320, 240)     # pushed in from the corner
    with pytest.raises(ValueError, match="zoom must be >= 1"):
        zoom_window((320, 240), W, H, 0.5)


def test_a_small_target_missed_in_the_full_frame_is_found_zoomed_in_frame_pixels():
    img = frame_with_square(300, 200, 12)
    det = SquareDetector()
    assert det.predict(img) == []
    found = detect_zoomed(det.predict, img, (306, 206), 2.0)
    assert len(found) == 1 and found[0].label == "domino"
    assert np.allclose(found[0].box, (300, 200, 312, 212), atol=1.0)
    assert det.inputs[-1] == (H, W, 3)                                   # same input size as a full frame


def test_a_box_cut_by_the_crop_edge_is_dropped():
    img = frame_with_square(150, 200, 30)               # straddles the crop's left edge at x = 160
    assert detect_zoomed(SquareDetector().predict, img, (320, 240), 2.0) == []


class F:
    image = frame_with_square(300, 200, 12)


async def test_perception_zooms_on_a_small_tracked_target_the_full_frame_missed():
    det = SquareDetector()
    perception = Perception(det, 0.9, zoom=2.0, zoom_below_px=40)
    assert await perception.detect(F, ["domino"]) == []                              # untracked: full frame
    assert len(det.inputs) == 1
    assert await perception.detect(F, ["domino"], near=(290, 190, 350, 250)) == []  # a 60 px box: full frame
    assert len(det.inputs) == 2
    small = await perception.detect(F, ["domino"], near=(299, 199, 313, 213))
    assert len(det.inputs) == 4                                                       # full frame, then the crop
    assert len(small) == 1 and np.allclose(small[0].box, (300, 200, 312, 212), atol=1.0)
    assert perception.latest[1] == small                                              # the monitor sees it too
    off = Perception(det, 0.9, zoom=1.0, zoom_below_px=40)
    assert await off.detect(F, ["domino"], near=(299, 199, 313, 213)) == []


async def test_a_target_the_full_frame_finds_is_not_looked_for_again():
    # a detector that sees the small square but nothing at twice the size (one it was never shown)
    det = SquareDetector(min_px=10, max_px=19)
    perception = Perception(det, 0.9, zoom=2.0, zoom_below_px=40)
    found = await perception.detect(F, ["domino"], near=(299, 199, 313, 213))
    assert len(det.inputs) == 1 and len(found) == 1                                  # no second look
