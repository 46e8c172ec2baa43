"""The shipped EfficientNet-Lite0 weights give real ImageNet behaviour on TFOD robot images."""
from pathlib import Path

import numpy as np
import pytest
import torch

from models.backbone import FrozenBackbone, imagenet_classifier
from models.coco import read_rgb

TFOD = Path(__file__).resolve().parents[2] / "shared" / "data" / "tfod"
POWER_DRILL, SCREWDRIVER = 740, 784   # ImageNet class indices

pytestmark = pytest.mark.skipif(not TFOD.is_dir(), reason="TFOD reference data not present")


def _crop_224(path: Path, bbox, margin: float = 0.15) -> np.ndarray:
    import cv2

    img = read_rgb(path)
    x, y, w, h = bbox
    x1, y1 = int(max(0, x - margin * w)), int(max(0, y - margin * h))
    x2, y2 = int(min(img.shape[1], x + w * (1 + margin))), int(min(img.shape[0], y + h * (1 + margin)))
    return cv2.resize(img[y1:y2, x1:x2], (224, 224), interpolation=cv2.INTER_CUBIC)


def test_tfod_crops_classify_as_their_imagenet_class():
    crops = [(_crop_224(TFOD / "images/fewshot/powerdrillmp/00000.png", [308.0, 23.2, 124.8, 98.0]), POWER_DRILL),
             (_crop_224(TFOD / "images/fewshot/woodss/00000.png", [291.6, 317.6, 64.8, 54.4]), SCREWDRIVER)]
    model = imagenet_classifier()
    with torch.no_grad():
        logits = model(FrozenBackbone.to_tensor([c for c, _ in crops]))
    assert logits.argmax(1).tolist() == [cls for _, cls in crops]


def test_frozen_backbone_maps_and_no_gradients():
    bb = FrozenBackbone()
    bb.train()                                  # stays in eval: frozen BN statistics
    assert not bb.body.training
    assert all(not p.requires_grad for p in bb.parameters())
    feats = bb(FrozenBackbone.to_tensor(np.zeros((288, 384, 3), np.uint8)))
    assert [tuple(f.shape[1:]) for f in feats] == [(40, 36, 48), (112, 18, 24), (320, 9, 12)]


@pytest.mark.parametrize("shape", [(480, 640), (240, 320), (250, 333)])   # odd sizes: "same" padding per shape
def test_onnx_runtime_gives_the_torch_backbones_maps(shape):
    image = read_rgb(TFOD / "images/fewshot/powerdrillmp/00000.png")
    import cv2

    x = FrozenBackbone.to_tensor(cv2.resize(image, shape[::-1]))
    fast = FrozenBackbone()
    reference = FrozenBackbone(runtime="torch")
    for a, b in zip(fast(x), reference(x)):
        assert a.shape == b.shape
        assert float((a - b).abs().max()) < 1e-3 * float(b.abs().max())


def test_images_of_many_sizes_keep_a_bounded_number_of_sessions():
    from models.backbone import MAX_SESSIONS

    bb = FrozenBackbone()
    for h in range(64, 64 + 8 * (MAX_SESSIONS + 2), 8):
        feats = bb(FrozenBackbone.to_tensor(np.zeros((h, 96, 3), np.uint8)))
        assert feats[0].shape[2] == -(-h // 8)                  # each size still gets its own padding
    assert len(bb._sessions) == MAX_SESSIONS
