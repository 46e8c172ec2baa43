"""`clickbot bench faults`: the annotation page killed while it writes loses no acknowledged annotation,
and the harness's check would see one that was lost or changed."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from app.bench.faults import lost_annotations
from app.tfod_store import TfodStore

ROOT = Path(__file__).resolve().parent.parent


def test_the_loss_check_sees_an_annotation_changed_or_never_written(tmp_path):
    store = TfodStore(tmp_path / "store")
    a, b, c = store.add_failure([np.zeros((48, 64, 3), np.uint8)] * 3, "find", "test", stamp=1.0)
    store.annotate(a, [(1, 2, 20, 30, "mug")])
    store.annotate(b, [(1, 2, 20, 30, "mug")])
    acknowledged = {a: [(1, 2, 20, 30, "mug")], b: [(5, 5, 9, 9, "mug")], c: [(1, 1, 8, 8, "mug")]}
    assert lost_annotations(store, acknowledged) == [b, c]


def test_killing_the_annotation_page_while_it_writes_loses_no_acknowledged_annotation(tmp_path):
    out = tmp_path / "faults.json"
    run = subprocess.run([sys.executable, "-m", "app.cli", "--log-level", "WARNING", "bench", "faults", "--kills", "3",
                          "--restarts", "0", "--out", str(tmp_path / "runs"), "--json", str(out)],
                         cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    kills = json.loads(out.read_text())["kills"]
    assert kills["n"] == 3 and kills["acknowledged"] > 3          # it wrote between the kills
    assert kills["lost"] == 0 and kills["problems"] == []
