"""`clickbot demo`: start the simulator, move the robot through the driver, save hand-camera frames.

The interim main job: it exercises the whole driver path (zenoh frames with FK camera poses,
named pose, whole-body camera twist through the QP, closed-loop base motion) and leaves PNGs
(written atomically) plus `frames.json` (file, stamp, phase, camera pose per frame) in --out.
The motion sequence always runs to its end; --seconds is the least wall time the demo records.
"""
from __future__ import annotations

import asyncio
import json
import logging
import os
import sys
import time

import cv2
import numpy as np

from app.config import Config
from drivers.atomic_file import write_bytes_atomic
from drivers.factory import make_driver
from drivers.interface import Frame, RobotDriver

log = logging.getLogger(__name__)


def save_frame_png(frame: Frame, path: str) -> None:
    ok, png = cv2.imencode(".png", cv2.cvtColor(frame.image, cv2.COLOR_RGB2BGR))
    if not ok:
        raise RuntimeError(f"PNG encoding failed for {path}")
    write_bytes_atomic(path, png.tobytes())


class _Recorder:
    """Saves the newest hand frame every `period` seconds, tagged with the current phase."""

    def __init__(self, robot: RobotDriver, out: str, period: float):
        self.robot, self.out, self.period = robot, out, period
        self.phase = "start"
        self.index: list[dict] = []

    async def run(self) -> None:
        last = None
        while True:
            frame = await self.robot.latest_frame("hand", newer_than=last)
            last = frame.stamp
            name = f"hand_{len(self.index):04d}.png"
            entry = {"file": name, "stamp": frame.stamp, "phase": self.phase,
                     "camera_position": np.round(frame.camera_pose[:3, 3], 4).tolist()}
            saving = asyncio.ensure_future(asyncio.to_thread(save_frame_png, frame, os.path.join(self.out, name)))
            try:
                await asyncio.shield(saving)
            except asyncio.CancelledError:
                # the thread writes the file all the same: index it before stopping (the index had
                # one frame fewer than the folder when the demo ended during a save)
                await saving
                self.index.append(entry)
                raise
            self.index.append(entry)
            await asyncio.sleep(self.period)


async def run_demo(cfg: Config, out: str, seconds: float, period: float = 0.2) -> dict:
    os.makedirs(out, exist_ok=True)
    t0 = time.monotonic()
    async with make_driver(cfg.robot, cfg.zenoh, cfg.sim, startup_timeout_s=cfg.sim.startup_timeout_s) as robot:
        rec = _Recorder(robot, out, period)
        task = asyncio.create_task(rec.run())
        steps = []
        try:
            rec.phase = "find_floor"
            await robot.go_to_pose("find_floor")
            steps.append(("go_to_pose find_floor", time.monotonic() - t0))
            rec.phase = "camera_twist"                         # camera +x (image right) for 1.5 s
            start = robot.camera_pose("hand") if hasattr(robot, "camera_pose") else None
            t_end = time.monotonic() + 1.5
            while time.monotonic() < t_end:
                await robot.move_camera(np.array([0.04, 0.0, 0.0, 0.0, 0.0, 0.0]))
                await asyncio.sleep(0.05)
            await robot.stop()
            steps.append(("move_camera +x 0.04 m/s 1.5 s", time.monotonic() - t0))
            rec.phase = "move_camera_by"
            made = await robot.move_camera_by(np.array([0.0, 0.05, 0.0, 0.0, 0.0, 0.0]))
            steps.append((f"move_camera_by +y 0.05 m made {np.round(made[:3], 4).tolist()}", time.monotonic() - t0))
            rec.phase = "base_move"
            await robot.move_base_relative(0.15, 0.0, 0.2)
            steps.append(("move_base_relative 0.15 m, 0.2 rad", time.monotonic() - t0))
            rec.phase = "hold"
            while time.monotonic() - t0 < seconds:
                await asyncio.sleep(0.1)
        finally:
            task.cancel()
            try:
                await task
            except (asyncio.CancelledError, Exception):
                pass
        moved = None
        if start is not None:
            moved = np.round(np.linalg.inv(start) @ robot.camera_pose("hand"), 4)[:3, 3].tolist()
        stats = robot.stats.as_dict() if hasattr(robot, "stats") else {}
    summary = {"frames_saved": len(rec.index), "out": out, "steps": [{"step": s, "t": round(t, 2)} for s, t in steps],
               "camera_moved_since_twist_m": moved, "driver_stats": stats, "frames": rec.index}
    write_bytes_atomic(os.path.join(out, "frames.json"), json.dumps(summary, indent=2).encode())
    return summary


def main(args, cfg: Config) -> int:
    if not args.seconds > 0:
        print("demo: --seconds must be > 0", file=sys.stderr)
        return 2
    try:
        summary = asyncio.run(run_demo(cfg, args.out, float(args.seconds)))
    except (TimeoutError, ConnectionError, RuntimeError) as exc:   # no robot/sim, sim failed to start
        print(f"demo: {exc}", file=sys.stderr)
        return 1
    print(json.dumps({k: v for k, v in summary.items() if k != "frames"}, indent=2))
    return 0
