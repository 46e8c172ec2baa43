"""`clickbot bench transport` JSON shape and `clickbot demo` frames (real processes)."""
import json
import os
import subprocess
import sys

from tests.test_drivers_sim import SMALL

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _clickbot(*args, timeout=240):
    return subprocess.run([sys.executable, "-m", "app.cli", "--log-level", "WARNING", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


def test_bench_transport_synthetic_json(tmp_path):
    out = tmp_path / "transport.json"
    run = _clickbot("bench", "transport", "--source", "synthetic", "--seconds", "2", "--json", str(out))
    assert run.returncode == 0, run.stderr
    printed = json.loads(run.stdout)
    written = json.loads(out.read_text())
    assert printed == written
    assert {"frames", "rate_hz", "latency_ms", "dropped", "malformed"} <= set(written)
    assert set(written["latency_ms"]) == {"p50", "p95", "p99"}
    assert written["frames"] >= 30 and 15 < written["rate_hz"] < 30       # 25 Hz source, noisy machine
    assert written["malformed"] == 0 and written["latency_ms"]["p50"] > 0


def test_bench_transport_rejects_bad_seconds():
    run = _clickbot("bench", "transport", "--seconds", "0")
    assert run.returncode == 2 and "--seconds" in run.stderr


def test_demo_saves_hand_frames(tmp_path):
    sets = [x for s in SMALL for x in ("--set", s)]
    run = _clickbot(*sets, "demo", "--out", str(tmp_path), "--seconds", "3", timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    index = json.loads((tmp_path / "frames.json").read_text())
    pngs = sorted(p for p in os.listdir(tmp_path) if p.endswith(".png"))
    assert index["frames_saved"] == len(pngs) >= 5
    assert {f["phase"] for f in index["frames"]} >= {"camera_twist", "move_camera_by", "base_move"}
    assert not [p for p in os.listdir(tmp_path) if p.startswith(".tmp-")]      # atomic writes only
