"""Retrain job machinery: one fit at a time, a submit during a fit queues ONE refit, failures reported.

The fit function here is a gate the test opens and closes, so the job's states can be observed at
known moments; it writes a real checkpoint file. The detector's own fit is exercised in the slow test.
"""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from helpers import GatedFit

from app.tfod_store import TfodStore
from app.trainer import Trainer, read_progress


def _store(tmp_path, n=1):
    store = TfodStore(tmp_path / "store")
    for k in range(n):
        (i,) = store.add_failure(np.full((40, 60, 3), k, np.uint8), "find", "none", float(k))
        store.annotate(i, [(5, 5, 30, 30, "cup")])
    return store


def _wait_for(cond, timeout=5.0):
    ev = threading.Event()
    for _ in range(int(timeout / 0.01)):
        if cond():
            return
        ev.wait(0.01)
    raise AssertionError("condition not reached")


def test_fit_runs_in_background_and_reports_progress(tmp_path):
    store = _store(tmp_path)
    fit = GatedFit()
    with Trainer(store, tmp_path / "ckpt", fit) as trainer:
        assert trainer.progress()["state"] == "idle"
        trainer.submit("first box")
        assert fit.entered.wait(5)
        p = trainer.progress()
        assert p["state"] == "running" and p["fraction"] == 0.5 and p["examples"] == 1 and p["boxes"] == 1
        assert read_progress(store.root)["state"] == "running"     # what another process sees
        fit.release.set()
        done = trainer.wait(5)
    assert done["state"] == "done" and done["fraction"] == 1.0 and done["checkpoint_version"] == 1
    assert (tmp_path / "ckpt" / "v0001.json").is_file()
    assert read_progress(store.root)["checkpoint_version"] == 1 and done["training_seconds"] > 0


def test_submit_during_fit_queues_one_refit_on_the_newer_examples(tmp_path):
    store = _store(tmp_path)
    fit = GatedFit()
    with Trainer(store, tmp_path / "ckpt", fit) as trainer:
        trainer.submit()
        assert fit.entered.wait(5)
        fit.entered.clear()
        (i,) = store.add_failure(np.zeros((40, 60, 3), np.uint8), "servo", "jump", 1.0)
        store.annotate(i, [(1, 1, 9, 9, "cup")])
        for _ in range(3):                       # three submits while busy fold into one refit
            assert trainer.submit()["queued"] is True
        assert trainer.progress()["state"] == "running"
        fit.release.set()
        assert fit.entered.wait(5)               # the refit started by itself
        assert trainer.progress()["job"] == 2
        fit.release.set()
        final = trainer.wait(5)
    assert fit.calls == [1, 2] and final["checkpoint_version"] == 2 and final["queued"] is False


def test_failed_fit_is_reported_and_the_job_keeps_serving(tmp_path):
    store = _store(tmp_path)
    fit = GatedFit(fail=True)
    with Trainer(store, tmp_path / "ckpt", fit) as trainer:
        trainer.submit()
        assert fit.entered.wait(5)
        fit.release.set()
        p = trainer.wait(5)
        assert p["state"] == "failed" and "loss is NaN" in p["error"]
        fit.fail = False
        trainer.submit()
        assert fit.entered.wait(5)
        fit.release.set()
        assert trainer.wait(5)["state"] == "done"


def test_nothing_to_learn_and_cancel(tmp_path):
    empty = TfodStore(tmp_path / "empty")
    with Trainer(empty, tmp_path / "c0", GatedFit()) as trainer:
        trainer.submit()
        p = trainer.wait(5)
    assert p["state"] == "failed" and "nothing to learn" in p["error"]

    store = _store(tmp_path)
    fit = GatedFit()
    trainer = Trainer(store, tmp_path / "c1", fit)
    trainer.submit()
    assert fit.entered.wait(5)
    trainer.close(cancel=True, timeout=5)
    assert read_progress(store.root)["state"] == "cancelled"
    assert not list((tmp_path / "c1").glob("v*.json"))            # no checkpoint from a cancelled fit
    with pytest.raises(RuntimeError, match="closed"):
        trainer.submit()


def test_a_fit_that_stops_on_its_cancel_event_with_its_own_exception_is_cancelled(tmp_path):
    """The detector's fit raises its own FitCancelled when the event is set; that is a cancel, not a failure."""
    from models.detector import FitCancelled

    def fit(coco, image_root, checkpoint_dir, progress, cancel):
        while not cancel.wait(0.01):
            pass
        raise FitCancelled("fit cancelled; the detector keeps its previous model")

    store = _store(tmp_path)
    trainer = Trainer(store, tmp_path / "ckpt", fit)
    trainer.submit()
    deadline = time.monotonic() + 5
    while trainer.progress()["state"] != "running":
        assert time.monotonic() < deadline
        time.sleep(0.01)
    trainer.close(cancel=True, timeout=5)
    assert read_progress(store.root)["state"] == "cancelled"


class FailingFit(GatedFit):
    """A GatedFit whose first `failures` calls fail (a fit that diverged or whose process died)."""

    def __init__(self, failures: int):
        super().__init__(gate=False)
        self.release.set()
        self.failures = failures

    def __call__(self, coco, image_root, checkpoint_dir, progress, cancel):
        self.fail = len(self.calls) < self.failures
        return super().__call__(coco, image_root, checkpoint_dir, progress, cancel)


def _mission_with_fit(tmp_path, fit):
    import types

    from app.config import load_config
    from app.missions import Mission, MissionSpec

    mission = Mission(MissionSpec(annotator="web", store=tmp_path / "store"), load_config())
    _store(tmp_path)                                        # the store of the mission's folder, with E
    mission.trainer.close()
    mission.trainer = Trainer(mission.store, tmp_path / "ckpt", fit)
    mission.perception = types.SimpleNamespace(detector=mission.detector)
    return mission


async def test_a_failed_tfod_fit_is_tried_once_more(tmp_path):
    fit = FailingFit(failures=1)
    mission = _mission_with_fit(tmp_path, fit)
    try:
        await mission._refit()
    finally:
        mission.trainer.close()
    assert len(fit.calls) == 2 and read_progress(mission.store.root)["state"] == "done"


async def test_a_tfod_fit_failing_twice_stops_the_mission_saying_why(tmp_path):
    fit = FailingFit(failures=2)
    mission = _mission_with_fit(tmp_path, fit)
    try:
        with pytest.raises(RuntimeError, match="refit failed 2 times: failed: RuntimeError: loss is NaN"):
            await mission._refit()
    finally:
        mission.trainer.close()
    assert len(fit.calls) == 2 and not list((tmp_path / "ckpt").glob("v*.json"))
