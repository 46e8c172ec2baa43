"""Fitting on a handful of boxes teaches the detector an object it did not know; fits are
deterministic, report progress and stop cleanly when cancelled."""
import threading
from pathlib import Path

import numpy as np
import pytest
import torch

from models.coco import read_rgb
from models.detector import FewShotDetector, FitCancelled, FitConfig
from models.heads import HeadConfig

TFOD = Path(__file__).resolve().parents[2] / "shared" / "data" / "tfod"
pytestmark = pytest.mark.skipif(not TFOD.is_dir(), reason="TFOD reference data not present")

HELD_OUT = TFOD / "images/fewshot/powerdrillmp/00001.png"
HELD_OUT_BOX = (239.6, 141.6, 239.6 + 142.8, 141.6 + 131.6)


def drill_examples() -> dict:
    """Two images with one power-drill box each, plus one true negative (no drill in view)."""
    return {"images": [{"id": 1, "file_name": "images/fewshot/powerdrillmp/00000.png", "width": 640, "height": 480},
                       {"id": 2, "file_name": "images/fewshot/chipscanpp/00000.png", "width": 640, "height": 480},
                       {"id": 3, "file_name": "images/fewshot/powerdrillmp_clutter/00000.png", "width": 640,
                        "height": 480}],
            "annotations": [{"id": 1, "image_id": 1, "category_id": 7, "bbox": [308.0, 23.2, 124.8, 98.0]},
                            {"id": 2, "image_id": 3, "category_id": 7, "bbox": [410.0, 59.6, 112.0, 114.4]}],
            "categories": [{"id": 7, "name": "power drill"}]}


def iou(a, b) -> float:
    x1, y1, x2, y2 = max(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), min(a[3], b[3])
    inter = max(0.0, x2 - x1) * max(0.0, y2 - y1)
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


@pytest.fixture(scope="module")
def fitted():
    torch.set_num_threads(1)
    det = FewShotDetector()
    fractions = []
    report = det.fit(drill_examples(), TFOD, config=FitConfig.fast(), progress=fractions.append, show_progress=False)
    return det, report, fractions


def test_detector_from_nothing_predicts_nothing():
    det = FewShotDetector()
    assert det.classes == () and not det.ready
    assert det.predict(np.zeros((480, 640, 3), np.uint8)) == []


def test_fit_finds_object_in_held_out_image_untrained_does_not(fitted):
    """The fast recipe's best detection on a view it never saw is the drill; fresh heads' is not.
    (Scores on such a new real view stay below the mission's 0.9 with the fast recipe: measured ~0.5.)"""
    det, report, _ = fitted
    image = read_rgb(HELD_OUT)
    assert FewShotDetector().predict(image, threshold=0.0) == []          # from nothing: nothing
    torch.manual_seed(0)
    untrained = FewShotDetector(["power drill"])                         # same classes, fresh heads
    guess = untrained.predict(image, threshold=0.0)
    assert not (guess and iou(guess[0].box, HELD_OUT_BOX) > 0.5)
    found = det.predict(image, threshold=0.3)
    assert det.classes == ("power drill",)
    assert found, "no detection above 0.3 after fitting"
    best = found[0]
    assert best.label == "power drill"
    assert iou(best.box, HELD_OUT_BOX) > 0.5, (best, HELD_OUT_BOX)
    print(f"fast fit: {report.seconds:.1f} s; best {best}")


def test_progress_fractions_reach_one(fitted):
    _, _, fractions = fitted
    assert fractions[-1] == pytest.approx(1.0)
    assert all(b > a for a, b in zip(fractions, fractions[1:]))


def test_same_seed_same_model():
    tiny = FitConfig(samples=4, rpn_iterations=3, iterations=5, seed=3)
    a, b = FewShotDetector(), FewShotDetector()
    a.fit(drill_examples(), TFOD, config=tiny, show_progress=False)
    b.fit(drill_examples(), TFOD, config=tiny, show_progress=False)
    for net_a, net_b in ((a.proposer, b.proposer), (a.classifier, b.classifier)):
        for (k, va), vb in zip(net_a.state_dict().items(), net_b.state_dict().values()):
            assert torch.equal(va, vb), k


def test_cancel_keeps_previous_model(fitted):
    det, _, _ = fitted
    image = read_rgb(HELD_OUT)
    before = det.predict(image, threshold=0.0)
    cancel = threading.Event()

    def progress(f):
        if f > 0.05:
            cancel.set()

    examples = drill_examples()
    examples["categories"].append({"id": 12, "name": "screwdriver"})
    with pytest.raises(FitCancelled):
        det.fit(examples, TFOD, config=FitConfig.fast(), progress=progress, cancel=cancel, show_progress=False)
    assert det.classes == ("power drill",)
    assert det.predict(image, threshold=0.0) == before


def test_negatives_only_fit_predicts_nothing():
    det = FewShotDetector()
    ex = drill_examples()
    ex["annotations"] = []
    report = det.fit(ex, TFOD, config=FitConfig.fast(), show_progress=False)
    assert report.boxes == 0 and not det.ready
    assert det.predict(read_rgb(HELD_OUT)) == []


def test_an_image_not_annotated_for_a_class_does_not_teach_it_as_background():
    """The held-out drill view added to E unboxed: as a plain COCO image it says 'no drill here',
    and the detector learns to miss that drill; marked as annotated for no class (neg_category_ids
    empty, as a Place view is for the pick objects it shows) it teaches nothing about the drill."""
    torch.set_num_threads(1)
    image = read_rgb(HELD_OUT)

    def drill_score(unboxed_view: dict) -> float:
        examples = drill_examples()
        examples["images"].append({"id": 4, "file_name": str(HELD_OUT.relative_to(TFOD)), "width": 640,
                                   "height": 480, **unboxed_view})
        det = FewShotDetector()
        det.fit(examples, TFOD, config=FitConfig.fast(), show_progress=False)
        return max((d.score for d in det.predict(image, threshold=0.0) if iou(d.box, HELD_OUT_BOX) > 0.5),
                   default=0.0)

    as_background, as_unknown = drill_score({}), drill_score({"neg_category_ids": []})
    assert as_unknown > as_background + 0.2, (as_unknown, as_background)


def test_predict_refuses_bad_image():
    det = FewShotDetector()
    with pytest.raises(ValueError, match="HxWx3 uint8"):
        det.predict(np.zeros((480, 640), np.uint8))


def test_a_fit_into_a_file_logs_one_line_at_start_and_one_at_end_instead_of_a_bar(caplog, capsys):
    """Redirected (pytest's stderr is no terminal), a progress bar would write hundreds of carriage returns."""
    torch.set_num_threads(1)
    det = FewShotDetector(arch=HeadConfig(input_long=320))
    with caplog.at_level("INFO", logger="models.detector"):
        det.fit(drill_examples(), TFOD, config=FitConfig(samples=4, rpn_iterations=3, iterations=3), show_progress=True)
    lines = [r.getMessage() for r in caplog.records if r.getMessage().startswith("fit detector")]
    assert len(lines) == 2 and "10 steps on 3 images (2 boxes, 1 classes)" in lines[0] and "done in" in lines[1]
    assert "\r" not in capsys.readouterr().err
