"""The store-transfer benchmark scores a detector fitted on one store against another store's boxes."""
import numpy as np
import pytest
import torch
from helpers import FAST, floor_with_square, make_store

from app.bench.store_transfer import BenchError, parse_fit_overrides, recall_table, run
from app.config import load_config


def test_a_fitted_object_is_found_in_another_stores_views_and_unknown_labels_are_skipped(tmp_path):
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    train = make_store(tmp_path / "a", rng, [(60, (300, 200)), (90, (100, 300))])
    (late,) = train.add_failure(floor_with_square(rng, 70, (400, 100))[0], "servo", "test", 0.0)
    train.annotate(late, [(400, 100, 470, 170, "late_block")])        # after --upto: not in E
    make_store(tmp_path / "b", rng, [(70, (450, 120)), (50, (200, 350))], extra_label="cup")
    cfg = load_config(None, ["detector.input_long=320"])               # CI-sized
    out = run(cfg, tmp_path / "a", [tmp_path / "b"], upto=2, fit_overrides=FAST)
    assert out["classes"] == ["block"] and out["train_images"] == 2
    assert out["recall"]["all"]["boxes"] == 2                  # the cups are not the detector's classes
    assert out["recall"]["all"]["kept"] >= 1                   # the object it was taught, in new views
    assert {r["label"] for r in out["boxes"]} == {"block"}


def test_recall_counts_found_and_kept_by_size_and_label():
    rows = [{"label": "domino", "size_px": 12.0, "score": 0.95}, {"label": "domino", "size_px": 30.0, "score": 0.6},
            {"label": "marker", "size_px": 170.0, "score": 0.1}]
    table = recall_table(rows, confidence=0.9, track_confidence=0.5)
    assert table["all"] == {"boxes": 3, "found": 1, "kept": 2}
    assert table["by_size_px"]["0-25"] == {"boxes": 1, "found": 1, "kept": 1}
    assert table["by_size_px"]["60-inf"] == {"boxes": 1, "found": 0, "kept": 0}
    assert table["by_label"]["domino"] == {"boxes": 2, "found": 1, "kept": 2}


def test_a_bad_fit_override_names_the_field(tmp_path):
    assert parse_fit_overrides(["paste_size_p=0", "paste_size_px=5,50"]) == {"paste_size_p": 0.0,
                                                                            "paste_size_px": (5.0, 50.0)}
    with pytest.raises(BenchError, match="no_such_field"):
        parse_fit_overrides(["no_such_field=1"])
    with pytest.raises(BenchError, match="not a int"):
        parse_fit_overrides(["samples=many"])
    with pytest.raises(BenchError, match="not a TFOD store"):
        run(load_config(None, []), tmp_path / "missing", [tmp_path])
