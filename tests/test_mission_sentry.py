"""Sentry mode on the empty scene (real `clickbot run sentry`, real simulator): Find runs again and
again on its period without its failure criterion, and no example is created for empty views."""
import json
import subprocess
import sys
from pathlib import Path

from app.tfod_store import TfodStore

ROOT = Path(__file__).resolve().parent.parent


def test_sentry_on_an_empty_scene_creates_no_examples(tmp_path):
    report = tmp_path / "sentry.json"
    store = tmp_path / "store"
    cmd = [sys.executable, "-m", "app.cli", "--set", "find.n_poses=2", "--set", "find.sentry_period_s=1",
           "--set", f"mission.lplus_file={tmp_path / 'lplus.npy'}",
           "--set", f"mission.swap_file={tmp_path / 'swap.json'}",
           "run", "sentry", "--scene", "empty", "--store", str(store), "--report", str(report), "--max-seconds", "15"]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=150)
    assert proc.returncode == 0, proc.stderr[-3000:]
    data = json.loads(report.read_text())
    assert data["mission"] == "sentry" and data["stopped"].startswith("max-seconds")
    assert data["passes"] >= 2, data                        # looked again after the sentry period
    counters = TfodStore(store).counters()
    assert counters["images"] == {"pending": 0, "annotated": 0, "negative": 0}
    assert sum(data["examples"].values()) == 0 and data["clicks"] == 0
    assert "Sentry" in proc.stdout                          # the tree was printed at start
