"""Checkpoints round-trip exactly, grow in version, refuse corrupt or wrong-class files, and a
DetectorHandle swaps to a newer version while the mission runs."""
from pathlib import Path

import numpy as np
import pytest
import torch

from models.checkpoint import CheckpointError, DetectorHandle, list_checkpoints, load_checkpoint, save_checkpoint
from models.coco import read_rgb
from models.detector import FewShotDetector, FitConfig

TFOD = Path(__file__).resolve().parents[2] / "shared" / "data" / "tfod"
pytestmark = pytest.mark.skipif(not TFOD.is_dir(), reason="TFOD reference data not present")
IMAGE = TFOD / "images/fewshot/powerdrillmp/00001.png"
TINY = FitConfig(samples=6, rpn_iterations=10, iterations=20)


def examples(names=("power drill",)) -> dict:
    cats = [{"id": i + 1, "name": n} for i, n in enumerate(names)]
    return {"images": [{"id": 5, "file_name": "images/fewshot/powerdrillmp/00000.png", "width": 640, "height": 480}],
            "annotations": [{"id": 1, "image_id": 5, "category_id": 1, "bbox": [308.0, 23.2, 124.8, 98.0]}],
            "categories": cats}


@pytest.fixture(scope="module")
def trained():
    torch.set_num_threads(1)
    det = FewShotDetector()
    det.fit(examples(), TFOD, config=TINY, show_progress=False)
    return det


def _same(a, b, image):
    pa, pb = a.predict(image, threshold=0.0), b.predict(image, threshold=0.0)
    assert len(pa) == len(pb) and pa
    for x, y in zip(pa, pb):
        assert x.label == y.label
        np.testing.assert_allclose(x.box, y.box, atol=1e-4)
        assert abs(x.score - y.score) < 1e-5


def test_round_trip_same_predictions_and_provenance(trained, tmp_path):
    path = save_checkpoint(trained, tmp_path)
    assert path.name == "detector-v000001.safetensors"
    loaded = load_checkpoint(path, expected_classes=["power drill"])
    assert loaded.classes == ("power drill",)
    assert loaded.examples_digest == trained.examples_digest and loaded.image_ids == [5]
    _same(trained, loaded, read_rgb(IMAGE))
    assert not [p for p in tmp_path.iterdir() if p.suffix == ".tmp"]   # no temp file left behind


def test_a_checkpoint_from_before_roi_sampling_pools_as_it_was_trained(trained, tmp_path):
    """A checkpoint keeps how its classifier's features were pooled; one written before the field
    existed pooled with 2 samples per bin, whatever HeadConfig's default is now."""
    import json
    from dataclasses import replace

    from safetensors.torch import load_file, save_file

    from models.checkpoint import read_metadata

    one = FewShotDetector(trained.classes, arch=replace(trained.arch, roi_sampling=1))
    one.proposer, one.classifier = trained.proposer, trained.classifier
    path = save_checkpoint(one, tmp_path)
    assert load_checkpoint(path).classifier.roi_sampling == 1            # kept through the round trip
    meta = read_metadata(path)
    arch = json.loads(meta["arch"])
    del arch["roi_sampling"]                                              # as written before the field existed
    save_file(load_file(str(path)), str(path), metadata={**meta, "arch": json.dumps(arch)})
    assert load_checkpoint(path).classifier.roi_sampling == 2


def test_versions_grow(trained, tmp_path):
    paths = [save_checkpoint(trained, tmp_path) for _ in range(3)]
    assert [v for v, _ in list_checkpoints(tmp_path)] == [1, 2, 3]
    assert paths[-1].name == "detector-v000003.safetensors"


def test_wrong_classes_refused(trained, tmp_path):
    path = save_checkpoint(trained, tmp_path)
    with pytest.raises(CheckpointError, match=r"checkpoint is for classes \['power drill'\], expected \['mug'\]"):
        load_checkpoint(path, expected_classes=["mug"])


@pytest.mark.parametrize("damage", ["flip_data", "truncate", "garbage"])
def test_corrupt_refused(trained, tmp_path, damage):
    path = save_checkpoint(trained, tmp_path)
    raw = bytearray(path.read_bytes())
    if damage == "flip_data":
        raw[-100] ^= 0xFF
    elif damage == "truncate":
        raw = raw[: len(raw) // 2]
    else:
        raw = bytearray(b"not a checkpoint at all" * 10)
    path.write_bytes(bytes(raw))
    with pytest.raises(CheckpointError, match="corrupt"):
        load_checkpoint(path)


def test_handle_hot_reloads_newer_and_skips_corrupt(trained, tmp_path):
    handle = DetectorHandle(tmp_path / "ckpt")
    image = read_rgb(IMAGE)
    assert handle.detector.predict(image) == [] and handle.version == 0    # nothing trained yet
    save_checkpoint(trained, tmp_path / "ckpt")
    assert handle.detector.classes == ("power drill",) and handle.version == 1
    first = handle.detector
    assert handle.detector is first                                        # no change: no reload
    bad = save_checkpoint(trained, tmp_path / "ckpt")
    bad.write_bytes(b"\0" * 64)
    assert handle.detector is first and handle.version == 1                # corrupt v2 refused, v1 kept
    two = FewShotDetector()
    two.fit(examples(("power drill", "mug")), TFOD, config=TINY, show_progress=False)
    save_checkpoint(two, tmp_path / "ckpt")
    assert handle.detector.classes == ("power drill", "mug") and handle.version == 3


def test_a_diverged_detector_is_not_saved(trained, tmp_path):
    weight = next(trained.classifier.parameters())
    kept = weight.detach().clone()
    with torch.no_grad():
        weight.fill_(float("nan"))
    try:
        with pytest.raises(CheckpointError, match="NaN or infinite weights in classifier"):
            save_checkpoint(trained, tmp_path)
    finally:
        with torch.no_grad():
            weight.copy_(kept)
    assert list_checkpoints(tmp_path) == []


def test_untrained_detector_cannot_be_saved(tmp_path):
    with pytest.raises(CheckpointError, match="no trained classes"):
        save_checkpoint(FewShotDetector(), tmp_path)


def test_a_mission_resumed_on_a_store_numbers_its_detector_after_the_stores_checkpoints(tmp_path, monkeypatch,
                                                                                       trained):
    """A web-annotated mission restarted on its store called its first refit v1 again (page and
    image records) beside the earlier run's detector-v000001..3; the version is now the file's."""
    from types import SimpleNamespace

    import models.detector
    from app.config import load_config
    from app.mission_detector import MissionDetector
    from models.checkpoint import checkpoint_version
    monkeypatch.setattr(models.detector, "detector_from", lambda cfg: trained)     # fitted once, for this module
    monkeypatch.setattr(FewShotDetector, "fit", lambda self, *a, **k: SimpleNamespace(seconds=0.1, images=1))
    checkpoints = tmp_path / "checkpoints"
    first = MissionDetector(load_config(None, ["mission.fit_recipe=fast"]))
    assert [first.fit({}, tmp_path, checkpoints, lambda f: None, None) for _ in range(3)] == [1, 2, 3]
    resumed = MissionDetector(load_config(None, ["mission.fit_recipe=fast"]))
    assert resumed.fit({}, tmp_path, checkpoints, lambda f: None, None) == 4 == resumed.version
    assert [v for v, _ in list_checkpoints(checkpoints)] == [1, 2, 3, 4]
    with pytest.raises(Exception, match="not a checkpoint name"):
        checkpoint_version(tmp_path / "detector.pt")
