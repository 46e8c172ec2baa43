"""Copy-paste augmentation puts an annotated object at the sizes the hand camera sees it at."""
import numpy as np

from models import augment


def empty_scene() -> augment.Sample:
    return augment.Sample(np.full((480, 640, 3), 90, np.uint8), np.zeros((0, 4), np.float32),
                          np.zeros(0, np.int64))


def pasted_sizes(rng, **kw) -> np.ndarray:
    """sqrt(w h) of the boxes pasted from one 120x80 crop (an object seen from 0.2 m)."""
    crop = np.full((80, 120, 3), 200, np.uint8)
    sizes = []
    for _ in range(40):
        out = augment.copy_paste(empty_scene(), [(crop, 1)], rng, 1, **kw)
        b = out.boxes
        sizes.extend(np.sqrt((b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])).tolist())
    return np.array(sizes)


def test_a_near_view_crop_is_pasted_at_find_view_sizes_when_asked():
    rng = np.random.default_rng(0)
    relative = pasted_sizes(rng, scale_range=(0.6, 1.8))
    sized = pasted_sizes(rng, scale_range=(0.6, 1.8), size_px=(10.0, 20.0))
    crop_size = np.sqrt(120 * 80)
    assert relative.min() >= 0.6 * crop_size - 1        # never at find-view size: the gap this closes
    assert len(sized) == 40
    assert sized.min() >= 9.0 and sized.max() <= 21.0   # every paste at 10-20 px, up to rounding
    assert sized.max() - sized.min() > 4.0              # spread over the range, not one size


def test_a_shrunken_paste_keeps_the_objects_mean_colour():
    """Area interpolation: a striped object shrunk 8x stays its mean grey, not an aliased stripe."""
    crop = np.zeros((96, 96, 3), np.uint8)
    crop[::2] = 255                                     # 1 px stripes, mean 127.5
    out = augment.copy_paste(empty_scene(), [(crop, 1)], np.random.default_rng(1), 1, size_px=(12.0, 12.0))
    x1, y1, x2, y2 = out.boxes[0].astype(int)
    centre = out.image[y1 + 3:y2 - 3, x1 + 3:x2 - 3].astype(float)
    assert abs(centre.mean() - 127.5) < 12.0
