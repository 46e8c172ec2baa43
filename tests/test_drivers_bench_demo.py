"""`clickbot bench transport` JSON shape and `clickbot demo` frames (real processes)."""
import json
import os
import subprocess
import sys

from helpers import SMALL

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


async def test_a_demo_stopped_during_a_save_indexes_the_frame_it_wrote(tmp_path, monkeypatch):
    """The demo's end cancels the recorder; a frame whose PNG was being written then is in the index."""
    import asyncio
    import threading
    import time as _time

    import numpy as np

    from app import demo
    from drivers.interface import Frame

    started = threading.Event()

    def slow_save(frame, path):
        started.set()
        _time.sleep(0.3)
        open(path, "wb").close()

    class OneCamera:
        async def latest_frame(self, camera, newer_than=None, timeout=None):
            return Frame(image=np.zeros((4, 4, 3), np.uint8), stamp=_time.monotonic(), camera_pose=np.eye(4))

    monkeypatch.setattr(demo, "save_frame_png", slow_save)
    rec = demo._Recorder(OneCamera(), str(tmp_path), period=0.0)
    task = asyncio.create_task(rec.run())
    while not started.is_set():
        await asyncio.sleep(0.01)
    task.cancel()
    try:
        await task
    except asyncio.CancelledError:
        pass
    assert len(rec.index) == len(list(tmp_path.glob("*.png"))) == 1
