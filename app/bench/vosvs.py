"""`clickbot bench vosvs`: the paper's VOSVS benchmark protocol, eight trials, one TFOD store.

    clickbot bench vosvs --seed 0 --json runs/vosvs.json [--detector learned|oracle] [--stepped] [--out DIR]

Eight consecutive trials over the four object sets (tool, food, kitchen, shape; two trials per set,
six different objects of the set, sim_driver/objects.py `benchmark_objects`, those the HSR cannot
grasp included), three objects per trial on the supports 0.0 / 0.125 / 0.25 m (an object wider
than a support's top goes on the floor). The TFOD store carries over from trial to trial: each
trial's mission fits the detector on what the earlier ones annotated before it starts, and looks for
the trial's three objects only (`find.targets`: the paper's "for each trial object", not the earlier
trials' classes the detector knows). Per object the mission (`vosvs` kind, behaviours/tree.py
`vosvs_tree`) runs Find, Servo (to 10 px), Depth (to 0.2 m) and closes the gripper at the estimated
depth without grasping (behaviours/close_at_depth.py); this harness removes the object once the
gripper has closed, its first full attempt without an update. Scored by the simulator
(app/evaluation/scorer.py): VS success = Servo reached Depth with the object centred; DE success =
the fingers closed on the object without touching its support.

The harness (not the mission) stages each trial with the simulator's services: the `vosvs` scene's
own three objects are parked far away and the trial's three spawned onto the support slots.
Finished trials are kept in --out/trials.json; the same command resumes an interrupted run.
JSON: {"trials": [{"set", "objects": [{"name", "support_m", "vs", "de", "clicks", ...}], ...}],
"summary": {"objects", "vs_rate", "de_rate", "clicks_per_object", "annotation_s_per_object",
"robot_s_per_object", "training_s_per_object", "examples_per_object": {"find", "servo", "depth", "grasp"}}};
--out/vosvs.md holds the same as the paper's two tables in Markdown.
"""
from __future__ import annotations

import asyncio
import logging
import sys
from pathlib import Path

import numpy as np

from app.bench import NotSimulated, mission_overrides, refused, simulated, with_targets
from app.bench.trials import TrialLog, mission_trial, run_and_print
from app.evaluation import SimEvaluation, with_scene
from app.missions import MissionSpec
from drivers.atomic_file import write_atomic

log = logging.getLogger(__name__)

SETS = ("tool", "food", "kitchen", "shape")         # sim_driver/objects.py SETS, in the trials' order
TRIALS_PER_SET = 2
OBJECTS_PER_TRIAL = 3
HEIGHTS = (0.0, 0.125, 0.25)                       # sim_driver/scenes.py VOSVS_HEIGHTS
SUPPORT_TOP_M = 0.2                                # an object wider than this goes on the floor (tops: 0.24 m)
PARKING = (30.0, 30.0)                             # removed objects wait here, far from everything
REMOVE_AFTER_S = 1.0                               # after the closing: the gripper has opened again
TASKS = ("find", "servo", "depth", "grasp")           # grasp: CloseAtDepth's approach (its quarter turn)


def trial_plan(seed: int) -> list[dict]:
    """The eight trials of a benchmark seed: per set two trials of three different objects, each
    trial's support heights shuffled."""
    from sim_driver.objects import benchmark_objects  # pybullet: only when a benchmark runs

    rng = np.random.default_rng([seed, 22])
    plan = []
    for set_name in SETS:
        library = [s.label for s in benchmark_objects(set_name)]
        need = TRIALS_PER_SET * OBJECTS_PER_TRIAL
        if len(library) < need:
            raise ValueError(f"object set {set_name}: {len(library)} objects, the protocol needs {need}")
        picks = [library[i] for i in rng.permutation(len(library))[:need]]
        for t in range(TRIALS_PER_SET):
            plan.append({"set": set_name, "objects": picks[t * OBJECTS_PER_TRIAL:(t + 1) * OBJECTS_PER_TRIAL],
                         "support_m": [float(h) for h in rng.permutation(HEIGHTS)]})
    return plan


class VosvsEvaluation(SimEvaluation):
    """One trial's evaluation: stages the trial's objects, removes each once the gripper closed on it."""

    def __init__(self, cfg, trial: dict):
        super().__init__(cfg)
        self.trial = trial
        self.support_m: dict[str, float] = {}
        self.closed: list[str] = []
        self._removing: set[asyncio.Task] = set()

    async def start(self, endpoint: str) -> list[str]:
        await super().start(endpoint)
        await asyncio.to_thread(self._stage)
        self.scorer.remember_start()
        return list(self.trial["objects"])

    def _stage(self) -> None:
        """Park the scene's objects; spawn the trial's onto the support slots (wide ones on the floor)."""
        objects = self.sim.object_poses().objects
        supports = [o for o in objects if o.kind == "support"]
        slots = {}
        for o in (o for o in objects if o.kind == "object"):
            sup = min(supports, key=lambda s: np.hypot(s.position[0] - o.position[0], s.position[1] - o.position[1]),
                      default=None)
            on = sup is not None and np.hypot(sup.position[0] - o.position[0], sup.position[1] - o.position[1]) < 0.1
            slots[round(float(sup.aabb[1][2]), 3) if on else 0.0] = (o.position[0], o.position[1])
        scene = {o.label: o for o in objects if o.kind == "object"}
        for k, o in enumerate(scene.values()):            # a scene object of the trial stays (one body per label)
            self.sim.move_object(o.id, (PARKING[0] + 2.0 * k, PARKING[1], 0.3))
        spawned = [scene[label] if label in scene else self.sim.spawn(label, (PARKING[0] + 2.0 * k, PARKING[1] + 3.0))
                   for k, label in enumerate(self.trial["objects"])]
        heights = list(self.trial["support_m"])
        for i, o in enumerate(spawned):                 # a wide object takes the floor slot
            if max(o.size[0], o.size[1]) > SUPPORT_TOP_M and heights[i] > 0 and 0.0 in heights:
                j = heights.index(0.0)
                heights[i], heights[j] = heights[j], heights[i]
        rng = np.random.default_rng(int(self.cfg.sim.seed))               # the objects' yaws
        for o, h in zip(spawned, heights):
            slot = min(slots, key=lambda s: abs(s - h))
            x, y = slots[slot]
            lift = o.position[2] - (o.aabb[0][2] if o.aabb else 0.0)       # base above the body's bottom
            self.sim.move_object(o.id, (x, y, slot + lift + 0.002), float(rng.uniform(-np.pi, np.pi)))
            self.support_m[o.label] = min(HEIGHTS, key=lambda nominal: abs(nominal - slot))
        log.info("bench vosvs: staged %s", {o.label: self.support_m[o.label] for o in spawned})

    async def on_event(self, stage: str, label: str) -> None:
        await super().on_event(stage, label)
        if stage == "closed":
            self.closed.append(label)
            task = asyncio.get_running_loop().create_task(self._remove_later(label))
            self._removing.add(task)
            task.add_done_callback(self._removing.discard)

    async def _remove_later(self, label: str) -> None:
        await asyncio.sleep(REMOVE_AFTER_S)
        try:
            await asyncio.to_thread(self._remove, label)
            log.info("bench vosvs: %s removed after its attempt", label)
        except Exception as exc:              # the mission is ending, its simulator gone
            log.warning("bench vosvs: %s not removed: %s", label, exc)

    def _remove(self, label: str) -> None:
        obj = next(o for o in self.sim.object_poses().objects if o.label == label and o.kind == "object")
        self.sim.move_object(obj.id, (PARKING[0], PARKING[1] - 5.0 - 2.0 * len(self.closed), 0.3))


async def run_trial(cfg, trial: dict, index: int, out: Path, max_seconds: float | None) -> dict:
    """One trial's mission on the shared store; its scored objects and what it cost."""
    run_cfg = with_targets(with_scene(cfg, "vosvs", 100 * int(cfg.sim.seed) + index), trial["objects"])
    evaluation = VosvsEvaluation(run_cfg, trial)
    spec = MissionSpec(kind="vosvs", annotator="oracle", report=out / f"trial{index}.json", store=out / "store",
                       max_seconds=max_seconds)
    report, cost = await mission_trial(spec, run_cfg, evaluation, trial["objects"])
    scored = (report.get("scored") or {}).get("objects", {})
    objects = []
    for label in trial["objects"]:
        rec = scored.get(label, {})
        objects.append({"name": label, "support_m": evaluation.support_m.get(label), "vs": bool(rec.get("servoed")),
                        "de": bool(rec.get("depth")), "clicks": cost["clicks_by_label"][label],
                        "closed": label in evaluation.closed, "hit_support": rec.get("hit_support"),
                        "closed_offset_m": rec.get("closed_offset_m"), "depth_true_m": rec.get("depth_true_m")})
    del cost["clicks_by_label"]
    return {"set": trial["set"], "objects": objects, **cost}


def summarise(trials: list[dict]) -> dict:
    objects = [o for t in trials for o in t["objects"]]
    n = max(len(objects), 1)
    total = {k: sum(float(t[k]) for t in trials) for k in ("clicks", "annotation_seconds", "robot_seconds",
                                                           "training_seconds")}
    return {"trials": len(trials), "objects": len(objects),
            "vs_rate": round(sum(o["vs"] for o in objects) / n, 4),
            "de_rate": round(sum(o["de"] for o in objects) / n, 4),
            "clicks_per_object": round(total["clicks"] / n, 2),
            "annotation_s_per_object": round(total["annotation_seconds"] / n, 1),
            "robot_s_per_object": round(total["robot_seconds"] / n, 1),
            "training_s_per_object": round(total["training_seconds"] / n, 1),
            "examples_per_object": {t: round(sum(tr["examples"].get(t, 0) for tr in trials) / n, 2)
                                    for t in TASKS}}


def markdown(result: dict) -> str:
    """The paper's VOSVS benchmark table and the TFOD annotation row, in Markdown."""
    lines = ["| trial | set | object | support (m) | VS | DE | clicks |", "|---|---|---|---|---|---|---|"]
    for k, t in enumerate(result["trials"]):
        for o in t["objects"]:
            lines.append(f"| {k + 1} | {t['set']} | {o['name']} | {o['support_m']} | {'yes' if o['vs'] else 'no'} "
                         f"| {'yes' if o['de'] else 'no'} | {o['clicks']} |")
    s = result["summary"]
    ex = s["examples_per_object"]
    lines += ["", "| objects | VS | DE | clicks / object | annotation s / object |", "|---|---|---|---|---|",
              f"| {s['objects']} | {100 * s['vs_rate']:.1f} % | {100 * s['de_rate']:.1f} % | {s['clicks_per_object']} "
              f"| {s['annotation_s_per_object']} |",
              "", "| examples per object: find / servo / depth / grasp | clicks | robot s / object "
              "| training s / object |", "|---|---|---|---|",
              f"| {ex['find']} / {ex['servo']} / {ex['depth']} / {ex['grasp']} | {s['clicks_per_object']} "
              f"| {s['robot_s_per_object']} | {s['training_s_per_object']} |"]
    return "\n".join(lines) + "\n"


async def run(cfg, args) -> dict:
    out = Path(args.out)
    plan = trial_plan(args.seed)
    keys = [f"trial={k} set={t['set']}" for k, t in enumerate(plan)][: args.trials]
    trial_log = TrialLog(out, "vosvs", {"seed": args.seed, "detector": cfg.mission.detector,
                                        "sim_mode": cfg.mission.sim_mode, "plan": plan})
    for key in trial_log.pending(keys):
        k = int(key.split()[0].split("=")[1])
        result = await run_trial(cfg, plan[k], k, out, args.max_minutes * 60.0 if args.max_minutes else None)
        trial_log.record(key, result)
        placed = ", ".join(f"{o['name']} VS {'y' if o['vs'] else 'n'} DE {'y' if o['de'] else 'n'}"
                           for o in result["objects"])
        print(f"bench vosvs: {key}: {placed}; {result['clicks']} clicks", file=sys.stderr, flush=True)
    trials = trial_log.ordered(keys)
    result = {"seed": args.seed, "detector": cfg.mission.detector, "sim_mode": cfg.mission.sim_mode,
              "trials": trials, "summary": summarise(trials)}
    write_atomic(out / "vosvs.md", markdown(result).encode())
    return result


def main(args, cfg) -> int:
    """Handler of `clickbot bench vosvs`."""
    if not 1 <= args.trials <= len(SETS) * TRIALS_PER_SET:
        print(f"bench vosvs: --trials {args.trials}: between 1 and {len(SETS) * TRIALS_PER_SET}", file=sys.stderr)
        return 2
    mission = mission_overrides(args)
    try:
        cfg = simulated(cfg, "vosvs", "vosvs", args.seed, **mission)
    except NotSimulated as exc:
        return refused(exc)
    return run_and_print("vosvs", run(cfg, args), args.json)
