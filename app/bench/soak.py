"""`clickbot bench soak`: sentry for a long while on a scene that changes, and what the process does meanwhile.

    clickbot bench soak --minutes 60 --json runs/soak.json [--scene empty] [--change-minutes 3] [--stepped]

The main job in sentry mode (oracle boxes: this measures the process, not the detector) on `--scene`
(default `empty`: a bin). Every `--change-minutes` the harness changes the scene through the
simulator's services: what the robot put into the bin is taken away and an object it has not seen
yet is put on the floor in view, for the sentry to find and tidy. Every `--sample-seconds` it records
the application's and the simulator's resident memory, the application's open files and threads,
and the frames received, missed and superseded. JSON: `{"minutes", "samples": [{"t_s", "rss_mb",
"sim_rss_mb", "open_files", "threads", "frames", "frame_gaps", "superseded"}], "ticks",
"tick_period_ms": {"p50", "p99"}, "frame_latency_ms": {"p50", "p99"}, "changes", "picks",
"growth": {"rss_pct", "sim_rss_pct", "open_files", "threads"}}`; growth compares the last sample with
the first one taken after `--warmup-minutes` (caches and the detector's sessions fill first).
"""
from __future__ import annotations

import asyncio
import logging
import os
import random
import sys
import threading
import time
from pathlib import Path

import numpy as np

from app.bench import NotSimulated, percentiles, print_result, refused, simulated
from app.evaluation import SimEvaluation
from app.evaluation.scorer import in_bin_footprint
from app.evaluation.sim_services import SimServiceError
from app.missions import Mission, MissionSpec

log = logging.getLogger(__name__)

# objects the harness puts down, in this order (sim_driver/objects.py): each is new to the sentry
NEW_OBJECTS = ("soup_can", "apple", "toy_cube", "wood_block", "sponge", "orange", "gelatin_box", "tumbler",
               "lego_brick", "rock", "mug", "jenga_block", "sugar_box", "blob", "soccer_ball", "domino", "marker",
               "bottle", "teddy", "cracker_box")
FLOOR_IN_VIEW = ((0.55, 0.95), (-0.45, 0.45))     # x, y ranges (m) the find pose's hand camera sees well


def rss_mb(pid: int | str = "self") -> float | None:
    """Resident memory of a process from /proc (None when it is gone or /proc is not there)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def open_files() -> int:
    try:
        return len(os.listdir("/proc/self/fd"))
    except OSError:
        return -1


class Soak:
    """Runs the sentry mission and, beside it, the sampler and the scene changes."""

    def __init__(self, cfg, minutes: float, change_s: float, sample_s: float, warmup_s: float, out: Path, seed: int):
        self.cfg, self.minutes, self.change_s, self.sample_s, self.warmup_s = cfg, minutes, change_s, sample_s, warmup_s
        self.rng = random.Random(seed)
        spec = MissionSpec(kind="sentry", annotator="oracle", report=out / "report.json", store=out / "store",
                           max_seconds=minutes * 60.0)
        self.evaluation = SimEvaluation(cfg)
        self.mission = Mission(spec, cfg, self.evaluation)
        self.tick_times: list[float] = []
        self.samples: list[dict] = []
        self.changes: list[dict] = []
        self._unused = list(NEW_OBJECTS)
        on_tick = self.mission._on_tick

        def counted(runner, frame) -> None:
            self.tick_times.append(time.monotonic())
            on_tick(runner, frame)
        self.mission._on_tick = counted

    async def run(self) -> dict:
        t0 = time.monotonic()
        mission = asyncio.ensure_future(self.mission.run())
        next_sample, next_change = t0, t0 + self.change_s
        while not mission.done():
            await asyncio.sleep(0.5)
            now = time.monotonic()
            if self.evaluation.sim is None or self.mission.driver is None or self.mission.runner is None:
                continue                                   # not connected yet
            if now >= next_sample:
                sample = self._sample(now - t0)
                if sample["sim_rss_mb"] is not None:       # None: the mission is ending, its simulator gone
                    self.samples.append(sample)
                next_sample += self.sample_s
            if now >= next_change:
                try:
                    self.changes.append(await asyncio.to_thread(self._change, now - t0))
                except SimServiceError:
                    if not self.evaluation.sim.closed:
                        raise
                    log.info("soak: the mission is ending (its simulator connection closed): no more changes")
                next_change += self.change_s
        code = await mission
        return self._result(code, t0)

    def _sample(self, t: float) -> dict:
        driver = self.mission.driver
        stats = getattr(driver, "stats", None)
        sim = getattr(driver, "process", None)
        sim_pid = getattr(getattr(sim, "proc", None), "pid", None)
        return {"t_s": round(t, 1), "rss_mb": rss_mb(), "sim_rss_mb": rss_mb(sim_pid) if sim_pid else None,
                "open_files": open_files(), "threads": threading.active_count(),
                "frames": int(stats.received["hand_image"]) if stats else None,
                "frame_gaps": int(stats.gaps["hand_image"]) if stats else None,
                "superseded": int(stats.superseded["hand"]) if stats else None}

    def _change(self, t: float) -> dict:
        """Take away what lies in the bin, put a new object on the floor in view."""
        sim = self.evaluation.sim
        poses = sim.object_poses().objects
        bins = [o for o in poses if o.kind == "bin"]
        removed = []
        for o in poses:
            if o.kind == "object" and any(in_bin_footprint(o.position, b) for b in bins):
                sim.move_object(o.id, (30.0 + 2 * len(removed), 30.0, 0.2))
                removed.append(o.label)
        added = None
        if self._unused:
            added = self._unused.pop(0)
            (x0, x1), (y0, y1) = FLOOR_IN_VIEW
            sim.spawn(added, (self.rng.uniform(x0, x1), self.rng.uniform(y0, y1)), yaw=self.rng.uniform(0, np.pi))
        return {"t_s": round(t, 1), "removed": removed, "added": added}

    def _result(self, code: int, t0: float) -> dict:
        ticks = np.diff(self.tick_times) * 1000.0
        stats = getattr(self.mission.driver, "stats", None)
        latency = list(stats.latency_ms.get("hand_frame", [])) if stats else []
        after = [s for s in self.samples if s["t_s"] >= self.warmup_s] or self.samples
        first, last = (after[0], after[-1]) if after else ({}, {})

        def growth(key):
            a, b = first.get(key), last.get(key)
            return None if not a or b is None else round(100.0 * (b - a) / a, 1)

        picks = sum(1 for o in self.mission.mission_log.objects.values() if o.placed)
        return {"minutes": round((time.monotonic() - t0) / 60.0, 1), "exit_code": code,
                "scene": self.cfg.sim.scene, "sim_mode": self.cfg.mission.sim_mode,
                "samples": self.samples, "ticks": len(self.tick_times),
                "tick_period_ms": percentiles(ticks, (50, 99), 1),
                "frame_latency_ms": percentiles(latency, (50, 99), 1),
                "changes": self.changes, "picks": picks,
                "growth": {"rss_pct": growth("rss_mb"), "sim_rss_pct": growth("sim_rss_mb"),
                           "open_files": (last.get("open_files", 0) - first.get("open_files", 0)) if after else None,
                           "threads": (last.get("threads", 0) - first.get("threads", 0)) if after else None,
                           "from_t_s": first.get("t_s"), "to_t_s": last.get("t_s")}}


def main(args, cfg) -> int:
    """Handler of `clickbot bench soak`."""
    if not args.minutes > 0 or not args.change_minutes > 0:
        print("bench soak: --minutes and --change-minutes must be > 0", file=sys.stderr)
        return 2
    mission = {"detector": "oracle"} | ({"sim_mode": "stepped"} if args.stepped else {})
    try:
        cfg = simulated(cfg, "soak", args.scene, args.seed, **mission)
    except NotSimulated as exc:
        return refused(exc)
    out = Path(args.out) / time.strftime("soak-%Y%m%d-%H%M%S")
    soak = Soak(cfg, args.minutes, args.change_minutes * 60.0, args.sample_seconds, args.warmup_minutes * 60.0,
                out, args.seed or 0)
    print_result(asyncio.run(soak.run()), args.json)
    return 0
