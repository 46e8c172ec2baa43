"""`clickbot report`: a mission report becomes its timeline, depth convergence and clicks figures; a
report without leaf spans gets no timeline (and says so); a file that is not a report is refused."""
import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def report() -> dict:
    boxes = [[320.0, 240.0, 40.0 + 4 * k, 30.0 + 3 * k] for k in range(12)]
    movement = [[0.0, 0.0, 0.02 * k - 0.22] for k in range(12)]
    pose = np.eye(4).tolist()
    return {"mission": "tidy-up", "scene": "vosvs", "seed": 1, "clicks": 4, "annotation_seconds": 28.0,
            "wall_seconds": 95.0, "examples": {"find": 1, "servo": 0, "depth": 1, "grasp": 0, "place": 0},
            "objects": [{"name": "mug", "placed": True}],
            "spans": [{"node": "Find", "start_s": 1.0, "end_s": 9.0, "status": "FAILURE"},
                      {"node": "Find", "start_s": 40.0, "end_s": 44.0, "status": "SUCCESS"},
                      {"node": "Depth", "start_s": 50.0, "end_s": 60.0, "status": "SUCCESS"}],
            "updates": [{"task": "find", "boxes": 3, "refitted": True, "detector_version": 1, "started_s": 9.0,
                         "ended_s": 39.0}, {"task": "depth", "boxes": 1, "refitted": False, "started_s": 61.0,
                                             "ended_s": 68.0}],
            "detector_fits": [{"version": 1, "seconds": 20.0}],
            "depth_runs": [{"label": "mug", "boxes": boxes, "movement": movement, "camera_pose": pose,
                            "depth_m": 0.2, "method": "box_ls"}]}


def clickbot_report(path: Path, out: Path):
    return subprocess.run([sys.executable, "-m", "app.cli", "report", str(path), "--out", str(out)], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)


def test_a_report_becomes_three_figures(tmp_path):
    path = tmp_path / "r.json"
    path.write_text(json.dumps(report()))
    proc = clickbot_report(path, tmp_path / "figs")
    assert proc.returncode == 0, proc.stderr
    figures = json.loads(proc.stdout)["figures"]
    assert sorted(figures) == ["clicks", "depth", "timeline"]
    for name in figures.values():
        image = cv2.imread(name)
        assert image is not None and image.shape[0] > 200 and image.std() > 5     # a drawn figure, not blank


def test_a_report_without_spans_gets_no_timeline_and_a_foreign_file_is_refused(tmp_path):
    data = report()
    del data["spans"]
    path = tmp_path / "old.json"
    path.write_text(json.dumps(data))
    proc = clickbot_report(path, tmp_path / "figs")
    out = json.loads(proc.stdout)
    assert proc.returncode == 0 and "timeline" not in out["figures"] and "no leaf spans" in out["skipped"]["timeline"]
    (tmp_path / "x.json").write_text('{"hello": 1}')
    proc = clickbot_report(tmp_path / "x.json", tmp_path / "figs2")
    assert proc.returncode == 2 and "x.json: not a mission report" in proc.stderr
