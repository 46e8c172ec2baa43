"""The lost-target benchmark replays the track cut on a store's failure images with the checkpoint that lost them."""
import numpy as np
import pytest
import torch
from helpers import FAST, floor_with_square, make_store

from app.bench.lost_targets import BenchError, parse_thresholds, run, summary
from app.bench.store_transfer import score_3dp
from app.config import load_config
from app.tfod_store import TfodStore
from models.checkpoint import save_checkpoint
from models.detector import FitConfig, detector_from


def test_a_lost_target_still_boxed_where_it_was_is_counted_kept_and_a_view_without_it_is_skipped(tmp_path):
    torch.set_num_threads(1)
    rng = np.random.default_rng(1)
    cfg = load_config(None, ["detector.input_long=320"])                     # CI-sized
    taught = make_store(tmp_path / "taught", rng, [(60, (300, 200)), (90, (100, 300))])
    detector = detector_from(cfg.detector)
    detector.fit(taught.examples().coco, taught.image_dir, config=FitConfig(**FAST), show_progress=False)

    mission = TfodStore(tmp_path / "mission")
    save_checkpoint(detector, mission.root / "checkpoints")                              # v1: the detector that lost it
    img, box = floor_with_square(rng, 70, (380, 150))
    (lost,) = mission.add_failure(img, "servo", "block not detected for 20 consecutive steps", 0.0,
                                  detector_version=1, extra={"labels": ["block"]})
    mission.annotate(lost, [(*box, "block")])
    (gone,) = mission.add_failure(floor_with_square(rng, 50, (100, 100))[0], "depth", "block not detected", 0.0,
                                  detector_version=1, extra={"labels": ["block"]})
    mission.annotate(gone, [(100, 100, 150, 150, "cup")])                    # the target was not in view
    (found,) = mission.add_failure(img, "find", "no detection", 0.0, detector_version=1)
    mission.annotate(found, [(*box, "block")])                              # not a tracked task

    out = run(cfg, [mission.root], thresholds=(0.05, 1.0))
    assert [r["image"] for r in out["lost_targets"]] == [lost]
    row = out["lost_targets"][0]
    assert row["best"] > 0.05 and row["size_px"] == 70.0                    # its box, where it was lost
    assert out["by_threshold"][0]["kept"] == 1 and out["by_threshold"][1]["kept"] == 0


def test_summary_counts_kept_targets_and_false_boxes_per_threshold():
    rows = [{"best": 0.45, "best_false_in_gate": 0.0, "false_scores": [0.6, 0.3]},
            {"best": 0.2, "best_false_in_gate": 0.38, "false_scores": []}]
    low, high = summary(rows, (0.35, 0.5))
    assert low == {"threshold": 0.35, "lost": 2, "kept": 1, "false_in_gate": 1, "false_boxes_per_image": 0.5}
    assert high == {"threshold": 0.5, "lost": 2, "kept": 0, "false_in_gate": 0, "false_boxes_per_image": 0.5}


def test_a_score_below_a_threshold_stays_below_it_when_rounded():
    assert score_3dp(0.9995) == 0.999 and score_3dp(0.35) == 0.35 and score_3dp(0.0) == 0.0
    (top,) = summary([{"best": score_3dp(0.9995), "best_false_in_gate": 0.0, "false_scores": []}], (1.0,))
    assert top["kept"] == 0


def test_a_missing_checkpoint_or_a_bad_threshold_is_named(tmp_path):
    store = TfodStore(tmp_path / "s")
    (i,) = store.add_failure(np.zeros((48, 64, 3), np.uint8), "grasp", "block not detected", 0.0,
                             detector_version=3, extra={"labels": ["block"]})
    store.annotate(i, [(1, 1, 20, 20, "block")])
    with pytest.raises(BenchError, match="detector-v000003.safetensors"):
        run(load_config(None, []), [store.root])
    with pytest.raises(BenchError, match="not a TFOD store"):
        run(load_config(None, []), [tmp_path / "nowhere"])
    with pytest.raises(BenchError, match="comma-separated"):
        parse_thresholds("0.3;0.5")
    with pytest.raises(BenchError, match=r"\[0, 1\]"):
        parse_thresholds("0.3,5")
