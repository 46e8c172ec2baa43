"""The retrain job on the project's real detector: TFOD 1-shot examples in the store -> a checkpoint.

Slow (a real fine-tuning, tens of seconds on 2 cores): `pytest -m slow tests/test_store_trainer_detector.py`.
"""
from __future__ import annotations

import time
from pathlib import Path

import pytest

from app.config import load_config
from app.tfod_store import TfodStore
from app.trainer import Trainer, detector_fit

TFOD = Path(__file__).resolve().parent.parent.parent / "shared" / "data" / "tfod"

pytestmark = pytest.mark.slow


def test_trainer_fits_the_detector_on_store_examples(tmp_path):
    pytest.importorskip("models.detector")
    pytest.importorskip("models.checkpoint")
    if not (TFOD / "tfod_1shot.json").is_file():
        pytest.skip(f"{TFOD}/tfod_1shot.json not available")
    store = TfodStore(tmp_path / "store")
    counts = store.import_coco_file(TFOD / "tfod_1shot.json", TFOD, task="find")
    assert counts["added"] > 0 and counts["boxes"] >= 12
    cfg = load_config()
    fractions = []
    with Trainer(store, tmp_path / "ckpt", detector_fit(cfg, samples=16, iterations=40)) as trainer:
        t0 = time.monotonic()
        trainer.submit("1-shot set")
        while trainer.busy:
            fractions.append(trainer.progress()["fraction"])
            time.sleep(0.5)
        p = trainer.progress()
    assert p["state"] == "done", p
    assert p["checkpoint_version"] is not None and list((tmp_path / "ckpt").iterdir())
    assert max(fractions) > 0 and sorted(fractions) == fractions       # progress only goes forward
    print(f"fit on {p['examples']} images / {p['boxes']} boxes: {p['seconds']:.1f} s "
          f"(wall {time.monotonic() - t0:.1f} s), checkpoint v{p['checkpoint_version']}")
