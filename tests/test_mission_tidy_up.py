"""`clickbot run tidy-up` end to end on the real simulator with the sim oracle annotator.

Default suite (CI-sized, about 1 min here): one vosvs object, the fast detector recipe, a
wall-time cap. From zero annotation the mission's first Find must fail, get annotated by the
oracle (one image, 7 s per box) and re-fit the detector; then the mission is stopped with Ctrl-C.
The report must carry the paper's table columns and the store must verify. (Whether the object gets placed
depends on the detector learning it from a few boxes — the slow test below and the README give the full runs.)

Slow: the full pick-and-place of one object with the oracle-boxes ablation (sim ground-truth boxes
as detections) must be scored by the simulator as found, servoed, depth, grasped and placed.
"""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from app.tfod_store import TfodStore

ROOT = Path(__file__).resolve().parent.parent
COLUMNS = ("objects", "examples", "clicks", "annotation_seconds", "robot_seconds", "training_seconds",
           "wall_seconds")


def run_tidy_up(tmp_path, *overrides, max_seconds=200, timeout=400, until=None):
    """The mission as a user runs it; `until`: a log line after which it is stopped with Ctrl-C."""
    report = tmp_path / "report.json"
    store = tmp_path / "store"
    sets = ["mission.sim_keep_targets=1", "mission.fit_recipe=fast", "vs_learning.max_updates=8",
            "robot.frame_timeout_s=15", f"mission.lplus_file={tmp_path / 'lplus.npy'}",
            f"mission.swap_file={tmp_path / 'swap.json'}", *overrides]
    cmd = [sys.executable, "-m", "app.cli", *sum((["--set", s] for s in sets), []), "run", "tidy-up",
           "--scene", "vosvs", "--seed", "0", "--store", str(store), "--report", str(report),
           "--max-seconds", str(max_seconds)]
    out, err = tmp_path / "stdout.txt", tmp_path / "stderr.txt"
    with out.open("w") as stdout, err.open("w") as stderr:
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=stdout, stderr=stderr, text=True, start_new_session=True)
        try:
            deadline = time.monotonic() + timeout
            while until and proc.poll() is None and until not in err.read_text():
                assert time.monotonic() < deadline, f"no {until!r} within {timeout} s"
                time.sleep(0.5)
            if proc.poll() is None and until:
                os.killpg(proc.pid, signal.SIGINT)
            proc.wait(timeout=max(deadline - time.monotonic(), 60))
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
    done = subprocess.CompletedProcess(cmd, proc.returncode, out.read_text(), err.read_text())
    assert done.returncode == 0, done.stderr[-4000:]
    return json.loads(report.read_text()), TfodStore(store), done


def test_tidy_up_learns_from_zero_annotation_with_the_oracle(tmp_path):
    data, store, proc = run_tidy_up(tmp_path, "find.n_poses=4", until="TFOD update: find")
    for column in COLUMNS:
        assert column in data, column
    assert len(data["objects"]) == 1 and set(data["objects"][0]) >= {"name", "found", "servoed", "depth",
                                                                        "grasped", "placed"}
    first = data["updates"][0]
    assert first["task"] == "find" and first["annotated"] == 1 and first["refitted"]   # learned from zero
    assert data["examples"]["find"] >= 1 and data["clicks"] >= 1
    assert data["annotation_seconds"] == pytest.approx(7.0 * data["clicks"])
    assert data["training_seconds"] > 0 and data["detector_fits"]
    assert store.verify() == []
    assert "TidyUp" in proc.stdout and "PlaceRetry[bin]" in proc.stdout      # the tree printed at start
    link = data["link"]                   # what the robot sent: hand frames, and no head RGB-D (never asked for)
    assert link["received"]["hand_image"] > 0 and link["hand_rate_hz"] > 0
    assert link["received"].get("head_rgb", 0) == 0


@pytest.mark.slow
def test_pick_and_place_one_object_with_oracle_boxes(tmp_path):
    data, store, _ = run_tidy_up(tmp_path, "mission.detector=oracle", max_seconds=500, timeout=700)
    scored = data["scored"]["objects"]
    assert len(scored) == 1
    (label, score), = scored.items()
    summary = {k: data[k] for k in ("objects", "updates", "stopped", "robot_seconds", "wall_seconds")}
    assert all(score[s] for s in ("found", "servoed", "depth", "grasped", "placed")), (score, summary)
    assert data["objects"][0]["placed"], summary
    assert data["scored"]["moved"][label]["moved_m"] > 0.2, data["scored"]["moved"]   # carried to the bin


@pytest.mark.slow
def test_a_lying_marker_is_grasped_without_pressing_on_its_support(tmp_path):
    """vosvs seed 0's marker (2 cm high, lying on a support): the reach for its 100 px boxes goes
    past its bottom, the lowering stops on the support, and the back-off must free the fingers
    before they close (a back-off that stalled on the pressed wrist closed on nothing 3 times)."""
    data, _, _ = run_tidy_up(tmp_path, "mission.detector=oracle", "mission.sim_keep_labels=[marker]",
                             max_seconds=400, timeout=600)
    score = data["scored"]["objects"]["marker"]
    assert score["closings"][0]["on_object"] and not score["closings"][0]["hit_support"], score
    assert score["grasped"] and score["depth"], score
