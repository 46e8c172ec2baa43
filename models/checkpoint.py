"""Detector checkpoints: versioned, atomic, pickle-free, and hot-reloadable.

A checkpoint is `detector-vNNNNNN.safetensors` in a checkpoint folder: the trained head tensors
plus metadata (class list, architecture, the digest and image ids of the examples E it was fitted
on, a digest of the tensors). safetensors holds no code, so loading cannot run anything. Versions
only grow: a new file is linked into place under a name no one else holds, so a reader sees either
the old set or the new complete file, never a half-written one. `DetectorHandle` lets a running
mission pick up a newer version without restarting.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import re
import threading
import time
from dataclasses import asdict
from pathlib import Path

import torch

from drivers.atomic_file import write_atomic
from models.detector import FewShotDetector
from models.heads import HeadConfig

log = logging.getLogger(__name__)

FORMAT = "clickbot-detector/1"
_NAME = re.compile(r"^detector-v(\d{6,})\.safetensors$")


class CheckpointError(RuntimeError):
    """A checkpoint is corrupt, not a detector checkpoint, or for other classes than expected."""


def checkpoint_name(version: int) -> str:
    return f"detector-v{version:06d}.safetensors"


def checkpoint_version(path: str | Path) -> int:
    """The version a checkpoint file's name carries (detector-v000004.safetensors -> 4)."""
    m = _NAME.match(Path(path).name)
    if not m:
        raise CheckpointError(f"{path}: not a checkpoint name (expected {checkpoint_name(1)} or alike)")
    return int(m.group(1))


def list_checkpoints(checkpoint_dir: str | Path) -> list[tuple[int, Path]]:
    """(version, path) of every checkpoint in the folder, oldest first."""
    folder = Path(checkpoint_dir)
    if not folder.is_dir():
        return []
    found = []
    with os.scandir(folder) as it:
        for entry in it:
            m = _NAME.match(entry.name)
            if m:
                found.append((int(m.group(1)), Path(entry.path)))
    return sorted(found)


def latest_checkpoint(checkpoint_dir: str | Path) -> tuple[int, Path] | None:
    found = list_checkpoints(checkpoint_dir)
    return found[-1] if found else None


def _tensors_digest(tensors: dict[str, torch.Tensor]) -> str:
    h = hashlib.sha256()
    for name in sorted(tensors):
        t = tensors[name].detach().contiguous().cpu()
        h.update(name.encode())
        h.update(str(t.dtype).encode())
        h.update(str(tuple(t.shape)).encode())
        h.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def _check_finite(tensors: dict[str, torch.Tensor], what: str) -> None:
    """CheckpointError naming the tensors that hold NaN or infinity (a diverged fit is not a detector)."""
    bad = [name for name, t in tensors.items() if t.is_floating_point() and not bool(torch.isfinite(t).all())]
    if bad:
        raise CheckpointError(f"{what}: NaN or infinite weights in {', '.join(sorted(bad)[:5])}")


def save_checkpoint(detector: FewShotDetector, checkpoint_dir: str | Path) -> Path:
    """Write `detector` as the next version in `checkpoint_dir`; returns the new file's path."""
    from safetensors.torch import save_file

    if not detector.ready:
        raise CheckpointError("save: the detector has no trained classes yet; nothing to save")
    folder = Path(checkpoint_dir)
    folder.mkdir(parents=True, exist_ok=True)
    tensors = {f"proposer.{k}": v.detach().contiguous() for k, v in detector.proposer.state_dict().items()}
    tensors |= {f"classifier.{k}": v.detach().contiguous() for k, v in detector.classifier.state_dict().items()}
    _check_finite(tensors, "save")
    meta = {
        "format": FORMAT,
        "classes": json.dumps(list(detector.classes)),
        "arch": json.dumps(asdict(detector.arch)),
        "examples_digest": detector.examples_digest,
        "image_ids": json.dumps(list(detector.image_ids)),
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "tensors_digest": _tensors_digest(tensors),
    }
    while True:  # the next free version, linked, never overwritten: safe against a concurrent saver
        last = latest_checkpoint(folder)
        final = folder / checkpoint_name((last[0] if last else 0) + 1)
        try:
            write_atomic(final, lambda tmp: save_file(tensors, str(tmp), metadata=meta), overwrite=False)
            break
        except FileExistsError:
            continue
    log.info("saved detector checkpoint %s (classes %s)", final, list(detector.classes))
    return final


def read_metadata(path: str | Path) -> dict:
    """The checkpoint's metadata, checked for format; raises CheckpointError."""
    from safetensors import safe_open

    try:
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
    except FileNotFoundError:
        raise CheckpointError(f"{path}: checkpoint not found") from None
    except Exception as exc:  # safetensors raises its own error type for a damaged header
        raise CheckpointError(f"{path}: corrupt or not a safetensors checkpoint: {exc}") from None
    if meta.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a detector checkpoint (format {meta.get('format')!r}, "
                              f"expected {FORMAT!r})")
    return meta


def load_checkpoint(path: str | Path, expected_classes=None, confidence: float = 0.9) -> FewShotDetector:
    """A FewShotDetector from a checkpoint file. Refuses (CheckpointError) a corrupt file, one whose
    tensors do not match their digest, or one trained for classes other than `expected_classes`."""
    from safetensors.torch import load_file

    meta = read_metadata(path)
    try:
        classes = tuple(json.loads(meta["classes"]))
        arch_d = json.loads(meta["arch"])
        arch_d.setdefault("roi_sampling", 2)       # checkpoints written before the field pooled with 2
        arch = HeadConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in arch_d.items()})
        image_ids = json.loads(meta["image_ids"])
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{path}: checkpoint metadata is damaged: {exc}") from None
    if expected_classes is not None and tuple(expected_classes) != classes:
        raise CheckpointError(f"{path}: checkpoint is for classes {list(classes)}, expected "
                              f"{list(expected_classes)}")
    try:
        tensors = load_file(str(path))
    except Exception as exc:
        raise CheckpointError(f"{path}: corrupt checkpoint data: {exc}") from None
    if _tensors_digest(tensors) != meta.get("tensors_digest"):
        raise CheckpointError(f"{path}: corrupt checkpoint: tensor data does not match its digest")
    _check_finite(tensors, str(path))
    det = FewShotDetector(classes, confidence=confidence, arch=arch)
    try:
        det.proposer.load_state_dict({k[9:]: v for k, v in tensors.items() if k.startswith("proposer.")})
        det.classifier.load_state_dict({k[11:]: v for k, v in tensors.items() if k.startswith("classifier.")})
    except RuntimeError as exc:
        raise CheckpointError(f"{path}: tensors do not fit a detector for {len(classes)} classes: {exc}") from None
    det.examples_digest = meta.get("examples_digest", "")
    det.image_ids = image_ids
    det.proposer.eval()
    det.classifier.eval()
    return det


class DetectorHandle:
    """The mission's detector, swapped for a newer checkpoint version when one appears.

    `handle.detector` costs one stat() of the folder per call when nothing changed. A newer file
    that fails to load is logged once and skipped; the current detector stays in use. Before any
    checkpoint exists the detector has no classes and predicts nothing.
    """

    def __init__(self, checkpoint_dir: str | Path, expected_classes=None, confidence: float = 0.9) -> None:
        self.checkpoint_dir = Path(checkpoint_dir)
        self.expected_classes = tuple(expected_classes) if expected_classes is not None else None
        self.confidence = confidence
        self.version = 0
        self._detector = FewShotDetector(confidence=confidence)
        self._dir_mtime: int | None = None
        self._rejected: set[int] = set()
        self._lock = threading.Lock()

    @property
    def detector(self):
        with self._lock:
            try:
                mtime = os.stat(self.checkpoint_dir).st_mtime_ns
            except FileNotFoundError:
                return self._detector
            if mtime != self._dir_mtime:
                self._dir_mtime = mtime
                self._reload()
            return self._detector

    def _reload(self) -> None:
        for version, path in reversed(list_checkpoints(self.checkpoint_dir)):
            if version <= self.version:
                return
            if version in self._rejected:
                continue
            try:
                self._detector = load_checkpoint(path, self.expected_classes, self.confidence)
            except CheckpointError as exc:
                log.error("detector checkpoint refused, keeping version %d: %s", self.version, exc)
                self._rejected.add(version)
                continue
            log.info("detector reloaded: version %d, classes %s", version, list(self._detector.classes))
            self.version = version
            return
