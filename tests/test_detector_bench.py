"""The TFOD benchmark scores with pycocotools and names a missing evaluation file."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

from app.bench.tfod import BenchError, evaluate, run
from models.detector import Detection

ROOT = Path(__file__).resolve().parents[1]


class _Oracle:
    """Predicts the evaluation set's own boxes (score 1) and one false positive per image."""

    def __init__(self, coco):
        self.classes = tuple(c["name"] for c in coco["categories"])
        names = {c["id"]: c["name"] for c in coco["categories"]}
        self.by_file = {}
        for img in coco["images"]:
            anns = [a for a in coco["annotations"] if a["image_id"] == img["id"]]
            self.by_file[img["id"]] = [Detection((a["bbox"][0], a["bbox"][1], a["bbox"][0] + a["bbox"][2],
                                                  a["bbox"][1] + a["bbox"][3]), names[a["category_id"]], 1.0)
                                       for a in anns]
        self.calls = 0

    def predict(self, image, threshold=None):
        self.calls += 1
        return self.by_file[self.calls] + [Detection((0, 0, 5, 5), self.classes[0], 0.5)]


def test_perfect_boxes_score_100(tmp_path):
    import cv2
    import numpy as np

    for i in (1, 2):
        cv2.imwrite(str(tmp_path / f"{i}.png"), np.zeros((48, 64, 3), np.uint8))
    coco = {"images": [{"id": i, "file_name": f"{i}.png", "width": 64, "height": 48} for i in (1, 2)],
            "annotations": [{"id": 1, "image_id": 1, "category_id": 1, "bbox": [10, 10, 20, 20], "area": 400,
                             "iscrowd": 0},
                            {"id": 2, "image_id": 2, "category_id": 2, "bbox": [30, 5, 25, 30], "area": 750,
                             "iscrowd": 0}],
            "categories": [{"id": 1, "name": "duck"}, {"id": 2, "name": "mug"}]}
    scores = evaluate(_Oracle(coco), coco, tmp_path)
    assert scores["ap50"] == pytest.approx(100.0) and scores["ap"] == pytest.approx(100.0)
    assert set(scores["per_class"]) == {"duck", "mug"}


def test_missing_eval_file_named(tmp_path):
    with pytest.raises(BenchError, match="tfod_benchmark.json: file not found"):
        run(tmp_path, [1], 1, "tfod_benchmark.json")
    proc = subprocess.run([sys.executable, "-m", "app.cli", "bench", "tfod", "--data", str(tmp_path), "--k", "1"],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert str(tmp_path / "tfod_benchmark.json") in proc.stderr and "not found" in proc.stderr


def test_missing_shot_file_named(tmp_path):
    (tmp_path / "tfod_dev.json").write_text(json.dumps({"images": [], "annotations": [], "categories": []}))
    with pytest.raises(BenchError, match="tfod_2shot.json"):
        run(tmp_path, [2], 1, "tfod_dev.json")
