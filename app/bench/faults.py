"""`clickbot bench faults`: what a crash costs: the application killed while it writes, the simulator
killed under a running mission.

    clickbot bench faults --kills 100 --restarts 10 --json runs/faults.json

Kills: the annotation page (`clickbot annotate`, the process that writes a person's boxes into the TFOD
store) is started on a store of pending failure images and sent annotations as fast as it takes them;
after a random `--kill-after` seconds of writing it is killed with SIGKILL, and started again, `--kills`
times. After each kill the store must verify and hold every annotation the page acknowledged (HTTP 200)
with its boxes; one in flight at the kill may or may not have landed, but never in part.

Restarts: a tidy-up mission from zero annotation (learned detector, oracle annotator, realtime
simulator) on `--scene`; once it has annotated a failure its simulator is killed with SIGKILL every
`--restart-every-s` and started again on the same port after `--down-s`, `--restarts` times. A restarted
simulator starts its scene afresh (objects and robot where they began), which a real robot's world would
not. The mission must pause and resume each time, and the store must verify and hold every annotation
made before each kill, after it and at the end. The kills come only while no TFOD update is in
progress: the oracle annotator reads the simulator's ground truth, where a person would not need the
robot.

JSON: `{"kills": {"n", "acknowledged", "lost", "in_flight_landed", "problems", "seconds"},
"restarts": {"n", "pauses", "annotated_at_kills", "lost", "problems", "exit_code", "objects", "placed",
"clicks", "seconds"}}`.
"""
from __future__ import annotations

import asyncio
import json
import random
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np

from app.bench import NotSimulated, print_result, refused, simulated
from app.tfod_store import TfodStore
from drivers.sim_process import free_port

ROOT = Path(__file__).resolve().parents[2]
IMAGE_SIZE = (72, 96)            # the pending images' height, width (px): the store's writes, not its PNGs, are timed


def stored_boxes(store: TfodStore, image_id: int) -> list[tuple] | None:
    """The boxes of an annotated image as (x1, y1, x2, y2, label) tuples; None when it is not annotated."""
    if store.image(image_id)["state"] != "annotated":
        return None
    return sorted((b.x1, b.y1, b.x2, b.y2, b.label) for b in store.boxes(image_id))


def lost_annotations(store: TfodStore, acknowledged: dict[int, list[tuple]]) -> list[int]:
    """The acknowledged annotations the store does not hold as they were sent."""
    return [i for i, boxes in acknowledged.items() if stored_boxes(store, i) != sorted(boxes)]


# -- kills of the annotation page --------------------------------------------------------------------
class PageKills:
    def __init__(self, n: int, kill_after: tuple[float, float], out: Path, rng: random.Random):
        self.n, self.kill_after, self.rng = n, kill_after, rng
        self.store = TfodStore(out / "kills-store")
        self.acknowledged: dict[int, list[tuple]] = {}
        self.in_flight_landed = 0
        self.problems: list[str] = []

    def _fill(self, at_least: int = 80) -> list[int]:
        """Pending images to annotate (more are saved while the page is down: one writer at a time)."""
        pending = [i["id"] for i in self.store.pending()]
        if len(pending) < at_least:
            h, w = IMAGE_SIZE
            images = [np.random.default_rng(self.rng.randrange(2**32)).integers(0, 255, (h, w, 3), dtype=np.uint8)
                      for _ in range(at_least)]
            pending += self.store.add_failure(images, "find", "bench faults", stamp=time.time())
        return pending

    def _boxes(self) -> list[tuple]:
        h, w = IMAGE_SIZE
        out = []
        for _ in range(self.rng.randint(1, 3)):
            x1, y1 = self.rng.randint(0, w // 2), self.rng.randint(0, h // 2)
            out.append((x1, y1, x1 + self.rng.randint(4, w // 2 - 1), y1 + self.rng.randint(4, h // 2 - 1), "mug"))
        return out

    def _start_page(self) -> tuple[subprocess.Popen, str]:
        port = free_port()
        proc = subprocess.Popen([sys.executable, "-m", "app.cli", "--log-level", "WARNING", "annotate", "--store",
                                 str(self.store.root), "--port", str(port), "--no-train"], cwd=ROOT,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        deadline = time.monotonic() + 60
        for line in proc.stdout:
            if line.startswith("annotation page:"):
                threading.Thread(target=proc.stdout.read, daemon=True).start()     # drain the rest
                return proc, f"http://127.0.0.1:{port}"
            if time.monotonic() > deadline:
                break
        proc.kill()
        raise RuntimeError(f"bench faults: the annotation page did not start (exit {proc.wait()})")

    def _life(self) -> None:
        """One start of the page, annotations until the kill, then the store checked."""
        pending = self._fill()
        proc, url = self._start_page()
        threading.Timer(self.rng.uniform(*self.kill_after), proc.kill).start()
        in_flight = None
        for image_id in pending:
            boxes = self._boxes()
            in_flight = (image_id, boxes)
            body = json.dumps({"boxes": [dict(zip(("x1", "y1", "x2", "y2", "label"), b)) for b in boxes]}).encode()
            request = urllib.request.Request(f"{url}/api/annotate/{image_id}", data=body, method="POST",
                                             headers={"Content-Type": "application/json"})
            try:
                with urllib.request.urlopen(request, timeout=10) as reply:
                    if reply.status != 200:
                        self.problems.append(f"annotate {image_id}: HTTP {reply.status}")
                        continue
            except (urllib.error.URLError, ConnectionError, TimeoutError):
                break                                      # killed: this one was in flight
            self.acknowledged[image_id] = boxes
            in_flight = None
        proc.wait()
        store = TfodStore(self.store.root)                  # what a new process finds on disk
        self.problems += store.verify()
        if in_flight is not None:
            landed = stored_boxes(store, in_flight[0])
            if landed is not None and landed != sorted(in_flight[1]):
                self.problems.append(f"image {in_flight[0]} holds part of the annotation in flight: {landed}")
            self.in_flight_landed += landed is not None

    def run(self) -> dict:
        t0 = time.monotonic()
        for k in range(self.n):
            self._life()
            print(f"bench faults: kill {k + 1}/{self.n}: {len(self.acknowledged)} acknowledged annotations",
                  file=sys.stderr, flush=True)
        lost = lost_annotations(TfodStore(self.store.root), self.acknowledged)
        return {"n": self.n, "acknowledged": len(self.acknowledged), "lost": len(lost),
                "in_flight_landed": self.in_flight_landed, "problems": self.problems[:20],
                "seconds": round(time.monotonic() - t0, 1)}


# -- simulator restarts under a mission -----------------------------------------------------------
class SimRestarts:
    def __init__(self, cfg, n: int, every_s: float, down_s: float, max_seconds: float, out: Path):
        from app.evaluation import SimEvaluation
        from app.missions import Mission, MissionSpec

        self.n, self.every_s, self.down_s = n, every_s, down_s
        spec = MissionSpec(kind="tidy-up", annotator="oracle", report=out / "report.json", store=out / "store",
                           max_seconds=max_seconds)
        self.mission = Mission(spec, cfg, SimEvaluation(cfg))
        self.store_dir = out / "store"
        self.kills: list[dict] = []
        self.lost: set[int] = set()
        self.problems: list[str] = []

    def _annotations(self) -> dict[int, list[tuple]]:
        store = TfodStore(self.store_dir)
        return {i["id"]: stored_boxes(store, i["id"]) for i in store.images("annotated")}

    def _check(self, before: dict[int, list[tuple]]) -> None:
        store = TfodStore(self.store_dir)
        self.problems += store.verify()
        self.lost |= set(lost_annotations(store, before))

    def _ready(self) -> bool:
        runner, driver = self.mission.runner, self.mission.driver
        return (runner is not None and getattr(driver, "process", None) is not None
                and (self.store_dir / "store.json").exists() and not runner.learning()
                and runner.paused_since is None and bool(self._annotations()))

    async def run(self) -> dict:
        t0 = time.monotonic()
        mission = asyncio.ensure_future(self.mission.run())
        last = 0.0
        while not mission.done() and len(self.kills) < self.n:
            await asyncio.sleep(0.5)
            if time.monotonic() - last < self.every_s or not self._ready():
                continue
            before = self._annotations()
            sim = self.mission.driver.process
            await asyncio.to_thread(sim.kill)
            await asyncio.sleep(self.down_s)
            await asyncio.to_thread(sim.start)
            last = time.monotonic()
            self.kills.append({"t_s": round(last - t0, 1), "annotated": len(before)})
            self._check(before)
            print(f"bench faults: simulator restart {len(self.kills)}/{self.n} at {last - t0:.0f} s "
                  f"({len(before)} annotated images)", file=sys.stderr, flush=True)
        before = self._annotations() if self.store_dir.exists() else {}
        code = await mission
        self._check(before)
        report = json.loads((self.mission.spec.report).read_text())
        scored = report.get("scored") or {}
        return {"n": len(self.kills), "kills": self.kills, "pauses": report.get("pauses"),
                "annotated_at_kills": [k["annotated"] for k in self.kills], "lost": len(self.lost),
                "problems": self.problems[:20], "exit_code": code, "stopped": report.get("stopped"),
                "objects": len(report.get("objects", [])), "placed": (scored.get("rates") or {}).get("placed"),
                "clicks": report.get("clicks"), "seconds": round(time.monotonic() - t0, 1)}


def main(args, cfg) -> int:
    """Handler of `clickbot bench faults`."""
    if args.kills < 0 or args.restarts < 0 or not 0 < args.kill_after[0] <= args.kill_after[1]:
        print("bench faults: --kills and --restarts must be >= 0, --kill-after LO HI with 0 < LO <= HI",
              file=sys.stderr)
        return 2
    out = Path(args.out) / time.strftime("faults-%Y%m%d-%H%M%S")
    result: dict = {}
    if args.kills:
        result["kills"] = PageKills(args.kills, tuple(args.kill_after), out, random.Random(args.seed)).run()
    if args.restarts:
        try:
            cfg = simulated(cfg, "faults", args.scene, args.seed, sim_mode="realtime", detector="learned")
        except NotSimulated as exc:
            return refused(exc)
        result["restarts"] = asyncio.run(SimRestarts(cfg, args.restarts, args.restart_every_s, args.down_s,
                                                     args.max_minutes * 60.0, out / "mission").run())
    print_result(result, args.json)
    return 0
