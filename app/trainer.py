"""The background retrain job of TFOD: fit the detector on all of E, write a new checkpoint.

One job at a time. `submit()` while a fit runs does not start a second one: it queues ONE refit
(later submits fold into it), which starts on the newest store content when the running fit ends.
Progress (state idle/running/done/failed, fraction done, checkpoint version, error) is readable
in-process (`Trainer.progress()`) and from any other process (`read_progress(store_dir)`: the
job writes `trainer.json` in the store folder atomically), so the page and the mission see it.

The fit itself is the detector's (models/): `fit_and_save` runs it, `detector_fit(cfg)` adapts it. A fit function has
the signature `fit(coco, image_root, checkpoint_dir, progress, cancel) -> checkpoint version`,
where progress(fraction) reports 0..1 and cancel is a threading.Event it should honour.
"""
from __future__ import annotations

import asyncio
import json
import logging
import threading
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

from app.tfod_store import TfodStore
from drivers.atomic_file import write_json_atomic

log = logging.getLogger(__name__)

PROGRESS_FILE = "trainer.json"
STATES = ("idle", "running", "done", "failed", "cancelled")

FitFn = Callable[[dict, Path, Path, Callable[[float], None], threading.Event], Any]


class Cancelled(Exception):
    """Raised by a fit function that stopped because its cancel event was set."""


def read_progress(store_dir: str | Path) -> dict:
    """The latest progress written by a trainer working on this store ({'state': 'idle'} if none)."""
    try:
        return json.loads((Path(store_dir) / PROGRESS_FILE).read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return {"state": "idle", "fraction": 0.0, "job": 0, "queued": False, "checkpoint_version": None}


def fit_and_save(cfg, coco: dict, image_root: Path, checkpoint_dir: Path, progress, cancel, **fit_overrides):
    """A fresh FewShotDetector fine-tuned from the base model on all of E (models.detector), saved as
    the next versioned checkpoint in checkpoint_dir: (detector, its checkpoint version, fit report).

    The recipe is config.detector's, or the CI-sized one with mission.fit_recipe: fast; E is fitted
    as app/annotators.training_examples prepares it (detector.label_scope). fit_overrides go to
    models.detector.FitConfig (e.g. samples=48, iterations=120)."""
    from app.annotators import training_examples
    from models.checkpoint import checkpoint_version, save_checkpoint
    from models.detector import FitConfig, detector_from, fit_config_from  # lazily: torch

    detector = detector_from(cfg.detector)
    if cfg.mission.fit_recipe == "fast":
        recipe = FitConfig.fast(seed=cfg.detector.seed, threads=cfg.detector.fit_threads, **fit_overrides)
    else:
        recipe = fit_config_from(cfg.detector, **fit_overrides)
    report = detector.fit(training_examples(coco, cfg), image_root, config=recipe,
                          progress=progress, cancel=cancel, show_progress=False)
    path = save_checkpoint(detector, checkpoint_dir)
    log.info("detector checkpoint %s", path)
    return detector, checkpoint_version(path), report


def detector_fit(cfg, **fit_overrides) -> FitFn:
    """`fit_and_save` as a Trainer's fit function (the annotation page's; the mission's is
    app/mission_detector.py MissionDetector.fit, which also swaps the running detector)."""
    def fit(coco: dict, image_root: Path, checkpoint_dir: Path, progress, cancel) -> Any:
        return fit_and_save(cfg, coco, image_root, checkpoint_dir, progress, cancel, **fit_overrides)[1]

    return fit


class Trainer:
    """Runs fits of `fit` on `store.examples()` in one background thread; see the module doc."""

    def __init__(self, store: TfodStore, checkpoint_dir: str | Path, fit: FitFn, *, min_examples: int = 1,
                 name: str = "trainer"):
        self.store = store
        self.checkpoint_dir = Path(checkpoint_dir)
        self.checkpoint_dir.mkdir(parents=True, exist_ok=True)
        self._fit = fit
        self.min_examples = int(min_examples)
        self._cond = threading.Condition()
        self._cancel = threading.Event()
        self._closed = False
        self._requested = False
        prev = read_progress(store.root)
        self._progress: dict = {
            "state": "idle", "fraction": 0.0, "job": 0, "queued": False, "reason": "",
            "checkpoint_version": prev.get("checkpoint_version"), "checkpoint_dir": str(self.checkpoint_dir),
            "examples": 0, "boxes": 0, "store_version": None, "error": None, "started": None,
            "finished": None, "seconds": None, "training_seconds": float(prev.get("training_seconds") or 0.0),
            "fits": int(prev.get("fits") or 0), "updated": time.time(),
        }
        self._write()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    # -- public ----------------------------------------------------------------------------

    def submit(self, reason: str = "") -> dict:
        """Ask for a fit on the current E. Starts now if idle, else queues one refit. Returns progress."""
        with self._cond:
            if self._closed:
                raise RuntimeError("trainer is closed")
            self._requested = True
            self._progress["queued"] = True          # requested, not started yet (runs next / after the current fit)
            self._progress["reason"] = str(reason)
            self._write()
            self._cond.notify_all()
            return dict(self._progress)

    def progress(self) -> dict:
        """state, fraction (0..1), job, queued (a fit is requested and not started yet),
        checkpoint_version, examples, boxes, error, seconds, training_seconds, fits, ..."""
        with self._cond:
            return dict(self._progress)

    @property
    def busy(self) -> bool:
        with self._cond:
            return self._requested or self._progress["state"] == "running"

    def wait(self, timeout: float | None = None) -> dict:
        """Block until no fit runs or is queued; returns the progress (raises TimeoutError)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            while self._requested or self._progress["state"] == "running":
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    raise TimeoutError(f"trainer still busy after {timeout} s: {self._progress}")
                self._cond.wait(left)
            return dict(self._progress)

    async def wait_async(self, timeout: float | None = None, poll_s: float = 0.2) -> dict:
        """Like wait() without blocking the event loop."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.busy:
            if deadline is not None and time.monotonic() >= deadline:
                raise TimeoutError(f"trainer still busy after {timeout} s")
            await asyncio.sleep(poll_s)
        return self.progress()

    def close(self, cancel: bool = True, timeout: float = 30.0) -> None:
        """Stop the worker (cancelling a running fit when cancel=True) and join it."""
        with self._cond:
            self._closed = True
            self._requested = False
            self._progress["queued"] = False
            if cancel:
                self._cancel.set()
            self._cond.notify_all()
        self._thread.join(timeout)

    def __enter__(self) -> Trainer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- worker ----------------------------------------------------------------------------

    def _write(self) -> None:
        self._progress["updated"] = time.time()
        try:
            write_json_atomic(self.store.root / PROGRESS_FILE, self._progress, indent=1)
        except OSError as exc:  # progress is advisory; a full disk must not kill the job
            log.warning("cannot write trainer progress: %s", exc)

    def _set(self, **fields) -> None:
        with self._cond:
            self._progress.update(fields)
            self._write()
            self._cond.notify_all()

    def _report(self, fraction: float) -> None:
        """The fit's progress callback; raises Cancelled once close(cancel=True) was called."""
        if self._cancel.is_set():
            raise Cancelled("fit cancelled")
        fraction = min(max(float(fraction), 0.0), 1.0)
        with self._cond:
            # write the file at most every 1 % or 0.5 s: it is for humans and pollers
            last = self._progress["fraction"]
            if fraction - last < 0.01 and time.time() - self._progress["updated"] < 0.5 and fraction < 1.0:
                self._progress["fraction"] = fraction
                return
        self._set(fraction=fraction)

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._requested and not self._closed:
                    self._cond.wait()
                if self._closed:
                    return
                self._requested = False
                self._progress["queued"] = False     # taken; a submit from now on queues the next fit
                self._progress["state"] = "running"  # in the same critical section: wait() never sees a gap
                self._progress["fraction"] = 0.0
                job = self._progress["job"] + 1
            self._fit_once(job)

    def _fit_once(self, job: int) -> None:
        coco, image_root = self.store.examples()
        n_boxes = len(coco["annotations"])
        started = time.time()
        self._set(state="running", fraction=0.0, job=job, error=None, started=started,
                  finished=None, seconds=None, examples=len(coco["images"]), boxes=n_boxes,
                  store_version=self.store.version)
        log.info("fit %d on %d images (%d boxes)", job, len(coco["images"]), n_boxes)
        try:
            if len(coco["images"]) < self.min_examples or n_boxes == 0:
                raise ValueError(f"nothing to learn: E has {len(coco['images'])} images and {n_boxes} boxes")
            version = self._fit(coco, Path(image_root), self.checkpoint_dir, self._report, self._cancel)
        except (Cancelled, KeyboardInterrupt):
            self._finish(job, started, state="cancelled", error="cancelled")
        except Exception as exc:  # a failed fit is reported on the page, the job keeps serving
            if self._cancel.is_set():          # whatever a fit raises once cancelled (e.g. FitCancelled) is a cancel
                self._finish(job, started, state="cancelled", error="cancelled")
                return
            log.error("fit %d failed: %s\n%s", job, exc, traceback.format_exc())
            self._finish(job, started, state="failed", error=f"{type(exc).__name__}: {exc}")
        else:
            self._finish(job, started, state="done", fraction=1.0, checkpoint_version=version)

    def _finish(self, job: int, started: float, **fields) -> None:
        seconds = time.time() - started
        with self._cond:
            queued = self._requested
            total = self._progress["training_seconds"] + seconds
            fits = self._progress["fits"] + 1
        self._set(finished=time.time(), seconds=round(seconds, 3), training_seconds=round(total, 3),
                  fits=fits, queued=queued, **fields)
        log.info("fit %d %s in %.1f s", job, fields.get("state"), seconds)
