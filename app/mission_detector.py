"""The detector D of one mission, as the behaviours see it (behaviours.services.DetectorSource)."""
from __future__ import annotations

import threading
from pathlib import Path

import torch

from app.trainer import fit_and_save
from models.detector import detector_from


class MissionDetector:
    """The detector D for one mission: starts with no classes, refitted on all of E by the Trainer.

    `fit` is the Trainer's fit function: it fits a fresh detector from the base model on E,
    saves the next versioned checkpoint (its version is the detector's), and swaps the
    mission over to it atomically (predictions never see a half-fitted model).
    """

    def __init__(self, cfg, fit_overrides: dict | None = None):
        torch.set_num_threads(1)       # 2 cores: the simulator renders on the other (2 threads oversubscribe, collapse)
        self.cfg = cfg
        self._det = detector_from(cfg.detector)
        self._version = 0
        self._lock = threading.Lock()
        self.fit_overrides = dict(fit_overrides or {})
        self.fits: list[dict] = []

    def predict(self, image, threshold: float | None = None):
        with self._lock:
            det = self._det
        return det.predict(image, threshold)

    @property
    def version(self) -> int:
        return self._version

    @property
    def classes(self) -> list[str]:
        return list(self._det.classes)

    def fit(self, coco: dict, image_root: Path, checkpoint_dir: Path, progress, cancel) -> int:
        # the checkpoint file's version, so a mission resumed on a store goes on from its checkpoints
        det, version, report = fit_and_save(self.cfg, coco, image_root, checkpoint_dir, progress, cancel,
                                            **self.fit_overrides)
        with self._lock:
            self._det, self._version = det, version
        self.fits.append({"version": version, "seconds": round(report.seconds, 2), "images": report.images
                          if hasattr(report, "images") else None, "classes": list(det.classes)})
        return version
