"""`clickbot bench soak`: a short soak on the real simulator changes the scene and samples the process."""
import json
import subprocess
import sys
from pathlib import Path

from helpers import SMALL

ROOT = Path(__file__).resolve().parent.parent


def test_a_short_soak_changes_the_scene_and_samples_the_process(tmp_path):
    sets = [x for s in SMALL for x in ("--set", s)]
    out = tmp_path / "soak.json"
    run = subprocess.run([sys.executable, "-m", "app.cli", "--log-level", "WARNING", *sets, "bench", "soak",
                          "--minutes", "0.4", "--change-minutes", "0.15", "--sample-seconds", "4",
                          "--warmup-minutes", "0.1", "--out", str(tmp_path / "runs"), "--json", str(out)],
                         cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    result = json.loads(out.read_text())
    assert result["exit_code"] == 0 and result["ticks"] > 20
    assert result["changes"] and result["changes"][0]["added"] == "soup_can"          # the scene changed
    samples = result["samples"]
    assert len(samples) >= 2 and all(s["rss_mb"] > 50 and s["sim_rss_mb"] > 20 and s["threads"] >= 2 for s in samples)
    assert samples[-1]["frames"] > samples[0]["frames"]                              # the robot kept streaming
    assert result["growth"]["rss_pct"] is not None and result["tick_period_ms"]["p50"] > 0
