"""`clickbot bench dynamic`: the paper's dynamic pick-and-place with the head RGB-D map, in picks per hour.

    clickbot bench dynamic --scene cups --seed 1 --json runs/dynamic.json
    clickbot bench dynamic --scene person --seed 1 --handovers 10 --json runs/person.json

Two missions (`find.camera: head`, realtime simulator, oracle annotator): pass 1 learns from zero
annotation; pass 2 scatters the cups again (new positions, the same TFOD store: the detector is
fitted on pass 1's annotations first) and runs with what was learned. A harness beside the mission
(not the mission: it uses the simulator's services) moves things once a released cup has come to rest:
- `cups` (`place.variant: bin-by-colour`): the bins trade places, each with the cups lying in it, and
  shift by up to 10 cm (`--no-move-bins` keeps them); the robot has to re-find them with the head
  camera. A cup is placed correctly when it rests inside the bin of its colour (counted at the end).
- `person` (`place.variant: person`): the person takes the cup if it came to rest on their open hands
  (a hand-over), throws it back onto the floor and walks to a new place, facing the robot; the pass
  ends after `--handovers` releases. `placed_correct` counts the hand-overs.
`pph_sim` and `pph_wall` are correct placements per hour of robot (sim) time and of wall time.

JSON: `{"scene", "seed", "variant", "objects", "bins_moved", "person_moves", "passes": [{"picks",
"placed_correct", "sim_seconds", "wall_seconds", "clicks", "fits", "pph_sim", "pph_wall",
"exit_code"}, ...]}`.
"""
from __future__ import annotations

import asyncio
import json
import logging
import random
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from app.bench import NotSimulated, print_result, refused, simulated
from app.evaluation import SimEvaluation
from app.evaluation.scorer import in_bin_footprint, in_frame_of, placed_on
from app.missions import Mission, MissionSpec
from behaviours.placement_labels import colour_of

log = logging.getLogger(__name__)

SETTLE_S = 2.0                      # after a release, before the harness moves things: the cup comes to rest
CUP_ZONE = ((0.5, 1.1), (-0.65, 0.65))   # where the cups scene scatters its cups (sim_driver/scenes.py)
PERSON_ZONE = ((0.9, 1.5), (-0.9, 0.9))  # where the person sits down
PARKING = (40.0, 40.0)              # bodies wait here while the bins trade places (no two overlap on the way)
CUP_Z = 0.047                       # a standing cup's centre height (sim_driver/objects.py CUP_SIZE)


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
    """The mission's evaluation, and a harness beside it: the cups scattered anew at the start (pass 2),
    `after_placement` once every released cup has come to rest, the mission stopped after `max_picks`
    releases (None: it ends when the scene is clear). Scene harnesses below."""

    def __init__(self, cfg, rng: random.Random, scatter: bool, max_picks: int | None = None):
        super().__init__(cfg)
        self.rng, self.scatter, self.max_picks = rng, scatter, max_picks
        self.picks = 0
        self.placed_correct: int | None = None
        self.objects = 0
        self.stop: Callable[[str], None] | None = None     # set by the bench: ends the mission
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
            task = asyncio.get_running_loop().create_task(self._after_placement_later(label))
            self._moving.add(task)
            task.add_done_callback(self._moving.discard)

    def after_placement(self, label: str) -> None:
        """What the harness does once the released cup has come to rest (in a thread)."""

    def correct(self) -> int:
        """Correct placements so far (ground truth)."""
        return 0

    def summary(self) -> dict | None:
        """The scorer's summary; the correct placements are counted here, while the simulator runs."""
        self.placed_correct = self.correct() if self.sim is not None else None
        return super().summary()

    async def _after_placement_later(self, label: str) -> None:
        await asyncio.sleep(SETTLE_S)
        try:
            await asyncio.to_thread(self.after_placement, label)
        except Exception as exc:          # the mission is ending, its simulator gone
            log.warning("bench dynamic: the harness did not move things: %s", exc)
        if self.max_picks is not None and self.picks >= self.max_picks and self.stop is not None:
            self.stop(f"bench dynamic: {self.picks} releases")

    def free_spot(self, zone, away: list[tuple[float, float, float]]) -> tuple[float, float]:
        """A random point of `zone` at least r from every (x, y, r) in `away` (the last try otherwise)."""
        for _ in range(300):
            xy = (self.rng.uniform(*zone[0]), self.rng.uniform(*zone[1]))
            if all((xy[0] - a) ** 2 + (xy[1] - b) ** 2 > r ** 2 for a, b, r in away):
                break
        return xy

    def _scatter(self) -> None:
        """Every cup to a new random place in the cup zone, 12 cm from any other cup."""
        objects = self.sim.object_poses().objects
        taken: list[tuple[float, float, float]] = [(o.position[0], o.position[1], 0.3) for o in objects
                                                   if o.kind in ("bin", "hands", "person") and in_scene(o)]
        for o in objects:
            if o.kind != "cup" or not in_scene(o):
                continue
            xy = self.free_spot(CUP_ZONE, taken)
            taken.append((xy[0], xy[1], 0.12))
            self.sim.move_object(o.id, (xy[0], xy[1], o.position[2]))


class CupsEvaluation(DynamicEvaluation):
    """`cups`: the bins trade places after every placement; correct = a cup at rest in its colour's bin."""

    def __init__(self, cfg, rng: random.Random, scatter: bool, move_bins: bool = True):
        super().__init__(cfg, rng, scatter)
        self.move_bins = move_bins
        self.bins_moved = 0

    def correct(self) -> int:
        return correctly_placed(self.sim.object_poses().objects)

    def after_placement(self, label: str) -> None:
        """The bins trade places (each to the next one's), shifted by up to 10 cm, with what lies in them."""
        if not self.move_bins:
            return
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


class PersonEvaluation(DynamicEvaluation):
    """`person`: a cup at rest on the person's open hands is a hand-over; the person then throws it back
    onto the floor and walks to a new place facing the robot. The pass ends after `max_picks` releases."""

    def __init__(self, cfg, rng: random.Random, scatter: bool, handovers: int = 10):
        super().__init__(cfg, rng, scatter, max_picks=handovers)
        self.handed_over = 0
        self.person_moves = 0

    def correct(self) -> int:
        return self.handed_over

    def after_placement(self, label: str) -> None:
        poses = self.sim.object_poses()
        objects = [o for o in poses.objects if in_scene(o)]
        hands = next(o for o in objects if o.kind == "hands")
        person = next(o for o in objects if o.kind == "person")
        cup = next((o for o in objects if o.label == label and o.kind == "cup"), None)
        handed = cup is not None and placed_on(cup, hands)
        self.handed_over += handed
        log.info("bench dynamic: %s %s (%d hand-overs in %d releases)", label,
                 "handed over" if handed else "not on the hands", self.handed_over, self.picks)
        robot = (poses.base[0], poses.base[1], 0.6)
        cups = [o for o in objects if o.kind == "cup" and o is not cup]
        fixed = [(o.position[0], o.position[1], 0.35) for o in objects if o.kind == "bin"]
        spot = self.free_spot(PERSON_ZONE, [robot, *fixed, *((c.position[0], c.position[1], 0.45) for c in cups)])
        yaw = float(np.arctan2(poses.base[1] - spot[1], poses.base[0] - spot[0])) + self.rng.uniform(-0.3, 0.3)
        fx, fy = in_frame_of(hands.position, person)    # the hands stay where they are held, in the person's frame
        hx, hy = spot[0] + np.cos(yaw) * fx - np.sin(yaw) * fy, spot[1] + np.sin(yaw) * fx + np.cos(yaw) * fy
        self.sim.move_object(person.id, (spot[0], spot[1], person.position[2]), yaw)
        self.sim.move_object(hands.id, (float(hx), float(hy), hands.position[2]), yaw)
        self.person_moves += 1
        if cup is not None:               # thrown back: onto the floor, upright, clear of the others and the person
            away = [robot, *fixed, (hx, hy, 0.5), *((c.position[0], c.position[1], 0.12) for c in cups)]
            xy = self.free_spot(CUP_ZONE, away)
            self.sim.move_object(cup.id, (xy[0], xy[1], CUP_Z), 0.0)


VARIANTS = {"cups": "bin-by-colour", "person": "person"}     # the placement variant of each scene


def harness(cfg, args, rng: random.Random, scatter: bool) -> DynamicEvaluation:
    if cfg.sim.scene == "person":
        return PersonEvaluation(cfg, rng, scatter, handovers=args.handovers)
    return CupsEvaluation(cfg, rng, scatter, move_bins=not args.no_move_bins)


async def run_passes(cfg, args, out: Path) -> dict:
    rng = random.Random(args.seed)
    passes, bins_moved, person_moves, objects = [], 0, 0, 0
    for k, scatter in ((1, False), (2, True)):
        evaluation = harness(cfg, args, rng, scatter)
        spec = MissionSpec(kind="tidy-up", annotator="oracle", report=out / f"pass{k}.json", store=out / "store",
                           max_seconds=args.max_minutes * 60.0)
        print(f"bench dynamic: pass {k} ({'cups scattered again, ' if scatter else ''}store {spec.store})",
              file=sys.stderr, flush=True)
        mission = Mission(spec, cfg, evaluation)
        evaluation.stop = lambda why, m=mission: m.runner.request_stop(why) if m.runner is not None else None
        code = await mission.run()
        report = json.loads(spec.report.read_text())
        correct = evaluation.placed_correct or 0
        sim_s, wall_s = float(report["robot_seconds"]), float(report["wall_seconds"])
        passes.append({"picks": evaluation.picks, "placed_correct": correct, "objects": evaluation.objects,
                       "sim_seconds": round(sim_s, 1), "wall_seconds": round(wall_s, 1), "clicks": report["clicks"],
                       "fits": len(report.get("detector_fits") or []),
                       "pph_sim": round(3600.0 * correct / sim_s, 1) if sim_s > 0 else None,
                       "pph_wall": round(3600.0 * correct / wall_s, 1) if wall_s > 0 else None,
                       "exit_code": code, "stopped": report.get("stopped"), "report": str(spec.report)})
        bins_moved += getattr(evaluation, "bins_moved", 0)
        person_moves += getattr(evaluation, "person_moves", 0)
        objects = evaluation.objects
        print(f"bench dynamic: pass {k}: {correct} correct of {evaluation.picks} releases ({evaluation.objects} "
              f"cups), {passes[-1]['pph_sim']} per sim hour", file=sys.stderr, flush=True)
    return {"scene": cfg.sim.scene, "seed": args.seed, "variant": cfg.place.variant, "objects": objects,
            "bins_moved": bins_moved, "person_moves": person_moves, "passes": passes}


def main(args, cfg) -> int:
    """Handler of `clickbot bench dynamic`."""
    if args.scene not in VARIANTS:
        print(f"bench dynamic: --scene {args.scene}: expected one of {', '.join(VARIANTS)}", file=sys.stderr)
        return 2
    if args.handovers < 1:
        print(f"bench dynamic: --handovers {args.handovers}: must be at least 1", file=sys.stderr)
        return 2
    try:
        cfg = simulated(cfg, "dynamic", args.scene, args.seed, sim_mode="realtime")
    except NotSimulated as exc:
        return refused(exc)
    cfg = cfg.model_copy(update={"find": cfg.find.model_copy(update={"camera": "head"}),
                                 "place": cfg.place.model_copy(update={"variant": VARIANTS[args.scene]})})
    out = Path(args.out) / time.strftime("dynamic-%Y%m%d-%H%M%S")
    result = asyncio.run(run_passes(cfg, args, out))
    print_result(result, args.json)
    return 0
