"""`clickbot bench dynamic`: the paper's dynamic pick-and-place with the head RGB-D map, in picks per hour.

    clickbot bench dynamic --scene cups --seed 0 --json runs/dynamic.json

Two missions on the scene's cups (`find.camera: head`, `place.variant: bin-by-colour`, realtime
simulator, oracle annotator): pass 1 learns from zero annotation; pass 2 scatters the cups again (new
positions, the same TFOD store: the detector is fitted on pass 1's annotations first) and runs with what
was learned. After every placement the harness moves the bins through the simulator's services
(`--no-move-bins` keeps them): once the released cup has come to rest, the bins trade places, each
with the cups lying in it, and shift by up to 10 cm; the robot has to re-find them with the head camera.
Scored by the simulator: a cup is placed correctly when it rests inside the bin of its colour.
`pph_sim` and `pph_wall` are correctly placed cups per hour of robot (sim) time and of wall time.

JSON: `{"scene", "seed", "variant", "objects", "bins_moved", "passes": [{"picks", "placed_correct",
"sim_seconds", "wall_seconds", "clicks", "fits", "pph_sim", "pph_wall", "exit_code"}, ...]}`.
"""
from __future__ import annotations

import asyncio
import json
import logging
import random
import sys
import time
from pathlib import Path

from app.bench import NotSimulated, print_result, refused, simulated
from app.evaluation import SimEvaluation
from app.evaluation.scorer import in_bin_footprint
from app.missions import Mission, MissionSpec
from behaviours.placement_labels import colour_of

log = logging.getLogger(__name__)

SETTLE_S = 2.0                      # after a release, before the bins move: the cup falls and comes to rest
CUP_ZONE = ((0.5, 1.1), (-0.65, 0.65))   # where the cups scene scatters its cups (sim_driver/scenes.py)
PARKING = (40.0, 40.0)              # bodies wait here while the bins trade places (no two overlap on the way)


def in_scene(o) -> bool:
    """Not one of the bodies a pruned scene or the harness parked far away."""
    return abs(o.position[0]) < 10.0 and abs(o.position[1]) < 10.0


def correctly_placed(objects) -> int:
    """Cups resting inside the bin of their colour (ground truth)."""
    bins = [o for o in objects if o.kind == "bin"]
    return sum(1 for o in objects if o.kind == "cup" and any(
        in_bin_footprint(o.position, b) and colour_of(b.label) == colour_of(o.label)
        and o.position[2] < b.position[2] + b.size[2] for b in bins))


class DynamicEvaluation(SimEvaluation):
    """The mission's evaluation, and the harness beside it: cups scattered anew at the start (pass 2),
    the bins moved after every placement, the cups placed correctly counted at the end."""

    def __init__(self, cfg, rng: random.Random, scatter: bool, move_bins: bool):
        super().__init__(cfg)
        self.rng, self.scatter, self.move_bins = rng, scatter, move_bins
        self.picks = 0
        self.bins_moved = 0
        self.placed_correct: int | None = None
        self.objects = 0
        self._moving: set[asyncio.Task] = set()

    async def start(self, endpoint: str) -> list[str]:
        objects = await super().start(endpoint)
        if self.scatter:
            await asyncio.to_thread(self._scatter)
            self.scorer.remember_start()
        self.objects = sum(1 for o in self.sim.object_poses().objects if o.kind == "cup" and in_scene(o))
        return objects

    async def on_event(self, stage: str, label: str) -> None:
        await super().on_event(stage, label)
        if stage == "placed":
            self.picks += 1
            if self.move_bins:
                task = asyncio.get_running_loop().create_task(self._move_bins_later())
                self._moving.add(task)
                task.add_done_callback(self._moving.discard)

    def summary(self) -> dict | None:
        """The scorer's summary; the cups placed correctly are counted here, while the simulator runs."""
        self.placed_correct = correctly_placed(self.sim.object_poses().objects) if self.sim is not None else None
        return super().summary()

    async def _move_bins_later(self) -> None:
        await asyncio.sleep(SETTLE_S)
        try:
            await asyncio.to_thread(self._move_bins)
        except Exception as exc:          # the mission is ending, its simulator gone
            log.warning("bench dynamic: bins not moved: %s", exc)

    def _scatter(self) -> None:
        """Every cup to a new random place in the cup zone, 12 cm from any other cup."""
        objects = self.sim.object_poses().objects
        taken: list[tuple[float, float]] = []
        for o in objects:
            if o.kind != "cup" or not in_scene(o):
                continue
            for _ in range(200):
                xy = (self.rng.uniform(*CUP_ZONE[0]), self.rng.uniform(*CUP_ZONE[1]))
                if all((xy[0] - a) ** 2 + (xy[1] - b) ** 2 > 0.12 ** 2 for a, b in taken):
                    break
            taken.append(xy)
            self.sim.move_object(o.id, (xy[0], xy[1], o.position[2]))

    def _move_bins(self) -> None:
        """The bins trade places (each to the next one's), shifted by up to 10 cm, with what lies in them."""
        objects = self.sim.object_poses().objects
        bins = [o for o in objects if o.kind == "bin"]
        if len(bins) < 2:
            return
        loads = {b.id: [o for o in objects if o.kind == "cup" and in_bin_footprint(o.position, b)] for b in bins}
        for k, body in enumerate(bins + [c for b in bins for c in loads[b.id]]):
            self.sim.move_object(body.id, (PARKING[0] + 2.0 * k, PARKING[1], body.position[2] + 0.01))
        for k, b in enumerate(bins):
            spot = bins[(k + 1) % len(bins)].position
            new = (spot[0] + self.rng.uniform(-0.1, 0.1), spot[1] + self.rng.uniform(-0.1, 0.1), b.position[2])
            self.sim.move_object(b.id, new)
            dx, dy = new[0] - b.position[0], new[1] - b.position[1]
            for c in loads[b.id]:
                self.sim.move_object(c.id, (c.position[0] + dx, c.position[1] + dy, c.position[2] + 0.01))
        self.bins_moved += len(bins)


async def run_passes(cfg, seed: int, out: Path, move_bins: bool, max_seconds: float) -> dict:
    rng = random.Random(seed)
    passes, bins_moved, objects = [], 0, 0
    for k, scatter in ((1, False), (2, True)):
        evaluation = DynamicEvaluation(cfg, rng, scatter=scatter, move_bins=move_bins)
        spec = MissionSpec(kind="tidy-up", annotator="oracle", report=out / f"pass{k}.json", store=out / "store",
                           max_seconds=max_seconds)
        print(f"bench dynamic: pass {k} ({'cups scattered again, ' if scatter else ''}store {spec.store})",
              file=sys.stderr, flush=True)
        code = await Mission(spec, cfg, evaluation).run()
        report = json.loads(spec.report.read_text())
        correct = evaluation.placed_correct or 0
        sim_s, wall_s = float(report["robot_seconds"]), float(report["wall_seconds"])
        passes.append({"picks": evaluation.picks, "placed_correct": correct, "objects": evaluation.objects,
                       "sim_seconds": round(sim_s, 1), "wall_seconds": round(wall_s, 1), "clicks": report["clicks"],
                       "fits": len(report.get("detector_fits") or []),
                       "pph_sim": round(3600.0 * correct / sim_s, 1) if sim_s > 0 else None,
                       "pph_wall": round(3600.0 * correct / wall_s, 1) if wall_s > 0 else None,
                       "exit_code": code, "stopped": report.get("stopped"), "report": str(spec.report)})
        bins_moved += evaluation.bins_moved
        objects = evaluation.objects
        print(f"bench dynamic: pass {k}: {correct} / {evaluation.objects} placed correctly, "
              f"{passes[-1]['pph_sim']} picks per sim hour", file=sys.stderr, flush=True)
    return {"scene": cfg.sim.scene, "seed": seed, "variant": cfg.place.variant, "objects": objects,
            "bins_moved": bins_moved, "passes": passes}


def main(args, cfg) -> int:
    """Handler of `clickbot bench dynamic`."""
    if args.scene != "cups":
        print(f"bench dynamic: --scene {args.scene}: only `cups` is built (the person scene's person does not "
              "move yet and hand-overs are not scored)", file=sys.stderr)
        return 2
    try:
        cfg = simulated(cfg, "dynamic", args.scene, args.seed, sim_mode="realtime")
    except NotSimulated as exc:
        return refused(exc)
    cfg = cfg.model_copy(update={"find": cfg.find.model_copy(update={"camera": "head"}),
                                 "place": cfg.place.model_copy(update={"variant": "bin-by-colour"})})
    out = Path(args.out) / time.strftime("dynamic-%Y%m%d-%H%M%S")
    result = asyncio.run(run_passes(cfg, args.seed, out, not args.no_move_bins, args.max_minutes * 60.0))
    print_result(result, args.json)
    return 0
