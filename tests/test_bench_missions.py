"""`clickbot bench missions`: one scored tidy-up per seed, summed up over every task object."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

from app.bench.missions import summarise

ROOT = Path(__file__).resolve().parent.parent


def _report(objects: dict, scored: dict, clicks=0, robot=0.0, wall=0.0, fits=0) -> dict:
    return {"objects": [{"name": n, "placed": p} for n, p in objects.items()], "scored": {"objects": scored},
            "clicks": clicks, "robot_seconds": robot, "wall_seconds": wall, "training_seconds": 10.0 * fits,
            "robot_seconds_by_task": {"Find": 0.25 * robot, "Servo": 0.75 * robot}, "detector_fits": [{}] * fits}


def test_an_object_never_found_counts_as_failed_at_every_stage():
    done = dict.fromkeys(("found", "servoed", "depth", "grasped", "placed"), True)
    reports = [_report({"domino": True, "marker": False}, {"domino": done}, clicks=6, robot=100.0, wall=300.0, fits=2),
               _report({"lego_brick": False}, {"lego_brick": {**done, "grasped": False, "placed": False}},
                       clicks=3, robot=50.0, wall=150.0, fits=1)]
    summary = summarise(reports)
    assert summary["runs"] == 2 and summary["objects"] == 3
    assert summary["found"] == pytest.approx(2 / 3, abs=1e-3) and summary["placed"] == pytest.approx(1 / 3, abs=1e-3)
    assert summary["clicks_per_object"] == 3.0 and summary["robot_s_per_object"] == 50.0
    assert summary["wall_s_per_object"] == 150.0 and summary["training_s_per_object"] == 10.0
    assert summary["fits"] == 3
    assert summary["robot_s_per_object_by_task"] == {"Find": 12.5, "Servo": 37.5}   # where the robot's 50 s went


@pytest.mark.slow
def test_two_seeds_with_oracle_boxes_are_run_and_scored(tmp_path):
    out = tmp_path / "runs"
    sets = ["mission.sim_keep_targets=1", "vs_learning.max_updates=8", "robot.frame_timeout_s=15",
            f"mission.lplus_file={tmp_path / 'lplus.npy'}", f"mission.swap_file={tmp_path / 'swap.json'}"]
    cmd = [sys.executable, "-m", "app.cli", *sum((["--set", s] for s in sets), []), "bench", "missions",
           "--scene", "vosvs", "--seeds", "0", "1", "--detector", "oracle", "--out", str(out),
           "--max-seconds", "500", "--json", str(tmp_path / "missions.json")]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=1500)
    assert proc.returncode == 0, proc.stderr[-4000:]
    result = json.loads((tmp_path / "missions.json").read_text())
    assert [r["seed"] for r in result["runs"]] == [0, 1] and result["summary"]["objects"] == 2
    assert result["summary"]["found"] == 1.0, result["summary"]
    assert proc.stderr.count("bench missions: vosvs seed") == 2            # a progress line per run
    assert len(list(out.iterdir())) == 2                                   # a store and report per run
