"""`clickbot bench pick-place`: the paper's pick-and-place ablations, one configuration over seeds.

    clickbot bench pick-place --config zero|prior|no-tfod --scene vosvs|clutter --seeds 0 1 4 5 --json F

Each seed is one scored tidy-up mission (the main job, oracle annotator) in one of three
configurations, as in the paper's table "Pick-and-Place Results":
- `zero`: ClickBot from zero annotation (a new TFOD store);
- `prior`: ClickBot with prior annotation, a copy of a finished VOSVS benchmark's store (--prior,
  default that of `clickbot bench vosvs`), the detector fitted on it before the mission starts;
- `no-tfod`: the same prior annotation only, no TFOD updates (`tfod.updates: false`) and a 0.1
  detector threshold, for new boxes and tracked targets alike (`detector.confidence` and
  `detector.track_confidence`).
The bin is learned like an object (behaviours/place.py): a VOSVS store never places, so it has no bin
class; with `prior`, Place learns the bin by TFOD and those clicks are counted apart
(`placement_clicks`, also in `clicks`). `no-tfod` cannot learn it, so it refuses a prior store without
a bin class; the paper's chain gives it one: the store of a finished `prior` seed (VOSVS annotation plus
what pick-and-place added, as the paper's clutter prior includes the non-cluttered trials' annotation).
Each mission's Find looks for the scene's objects only (`find.targets`, sim_driver/scenes.py
`task_labels`), the paper's "for each trial object": the robot is told the task, not shown the scene.
The paper ran the tool and food sets: `vosvs` and `clutter` seeds s with s % 4 in {0, 1} are those two
sets (sim_driver/scenes.py `trial_set`). A `clutter` seed is the paper's trial "in a cluttered
environment": its three trial objects lie face to face with objects of the other sets, with more of
them scattered; Find is told the three, the oracle boxes only them, and only they are scored. Rates
are fractions of the trial objects (never found = failed at every stage): VS (servoed), DE (the fingers closed
on the object without touching its support), Grasp (moved without dropping and released in the bin:
placed). Clicks and annotation are what each mission added to its store, not the prior annotation.
Finished seeds are kept in --out/trials.json; the same command resumes. --out/pick_place.md holds
the configuration's row of the paper's table and each seed's, in Markdown.
"""
from __future__ import annotations

import shutil
import sys
from pathlib import Path

from app.bench import NotSimulated, mission_overrides, refused, simulated, with_targets
from app.bench.store_cost import store_state
from app.bench.trials import TrialLog, mission_trial, run_and_print
from app.evaluation import SimEvaluation, with_scene
from app.missions import MissionSpec
from drivers.atomic_file import write_atomic

CONFIGS = ("zero", "prior", "no-tfod")
NO_TFOD_CONFIDENCE = 0.1                 # the paper's threshold for the detector without TFOD
STAGES = {"vs": "servoed", "de": "depth", "grasp": "placed"}
BIN = "bin"                              # the placement label of the `vosvs` and `clutter` scenes


def store_labels(store: Path) -> set[str]:
    """The labels a TFOD store has boxes of."""
    state = store_state(store)
    used = {a["category_id"] for a in state["annotations"]}
    return {c["name"] for c in state["categories"] if c["id"] in used}


def configured(cfg, config: str):
    """cfg for one of the ablation's configurations (no-tfod: updates off, every score cut 0.1).

    The paper's detector without TFOD has one threshold, 0.1. ClickBot's has two: `confidence` for a
    new box and `track_confidence` for a tracked target's box, and Servo..Place ask the detector for
    nothing below the latter. Both go down to 0.1 (at most), and the section is validated again, so
    the two cuts cannot come out in an order the config itself refuses."""
    if config != "no-tfod":
        return cfg
    detector = type(cfg.detector).model_validate(
        {**cfg.detector.model_dump(), "confidence": NO_TFOD_CONFIDENCE,
         "track_confidence": min(cfg.detector.track_confidence, NO_TFOD_CONFIDENCE)})
    return cfg.model_copy(update={"tfod": cfg.tfod.model_copy(update={"updates": False}), "detector": detector})


def copy_prior(prior: Path, store: Path) -> None:
    """A fresh copy of the prior store's images and annotation (not its checkpoints or lock)."""
    if store.exists():
        shutil.rmtree(store)                 # what an interrupted run left: start the seed over
    store.mkdir(parents=True)
    shutil.copytree(prior / "images", store / "images")
    shutil.copy2(prior / "store.json", store / "store.json")


def seed_config(cfg, scene: str, seed: int):
    """cfg for one seed's mission: the scene and seed, and Find told the scene's objects (`find.targets`),
    as the paper's trials name each trial object. Without the list, a prior detector's false boxes of
    classes the scene does not hold became targets too (no-tfod, 2026-12-24: 142 attempts in one seed)."""
    from sim_driver.scenes import task_labels  # pybullet: only when a benchmark runs

    return with_targets(with_scene(cfg, scene, seed), task_labels(scene, seed))


async def run_seed(cfg, config: str, scene: str, seed: int, folder: Path, prior: Path | None,
                   max_seconds: float | None) -> dict:
    run_cfg = seed_config(cfg, scene, seed)
    store = folder / "store"
    if config == "zero":
        if store.exists():
            shutil.rmtree(store)
    else:
        copy_prior(prior, store)
    spec = MissionSpec(kind="tidy-up", annotator="oracle", report=folder / "report.json", store=store,
                       max_seconds=max_seconds)
    report, cost = await mission_trial(spec, run_cfg, SimEvaluation(run_cfg), labels=(BIN,))
    cost["placement_clicks"] = cost.pop("clicks_by_label")[BIN]
    return {"seed": seed, "objects": scene_objects(report), **cost}


def scene_objects(report: dict) -> list[dict]:
    """VS / DE / Grasp of each of the scene's task objects, as the simulator scored them. A label the
    mission detected that is not in the scene (a prior class's false box) is no object of the rate."""
    scored = (report.get("scored") or {}).get("objects", {})
    names = report.get("task_objects") or [row["name"] for row in report["objects"]]
    return [{"name": name, **{k: bool(scored.get(name, {}).get(stage)) for k, stage in STAGES.items()}}
            for name in names]


def summarise(runs: list[dict]) -> dict:
    objects = [o for r in runs for o in r["objects"]]
    n = max(len(objects), 1)
    total = {k: sum(float(r.get(k, 0)) for r in runs)
             for k in ("clicks", "placement_clicks", "robot_seconds", "training_seconds")}
    return {"runs": len(runs), "objects": len(objects),
            **{f"{k}_rate": round(sum(o[k] for o in objects) / n, 4) for k in STAGES},
            "clicks_per_object": round(total["clicks"] / n, 2),
            "placement_clicks_per_object": round(total["placement_clicks"] / n, 2),
            "robot_s_per_object": round(total["robot_seconds"] / n, 1),
            "training_s_per_object": round(total["training_seconds"] / n, 1)}


def markdown(result: dict) -> str:
    """The configuration's row of the paper's "Pick-and-Place Results" table, with each run, in Markdown."""
    s = result["summary"]
    lines = ["| configuration | scene | objects | VS | DE | Grasp | clicks / object (of them bin) | robot s / object "
             "| training s / object |", "|---|---|---|---|---|---|---|---|---|",
             f"| {result['config']} | {result['scene']} | {s['objects']} | {100 * s['vs_rate']:.1f} % "
             f"| {100 * s['de_rate']:.1f} % | {100 * s['grasp_rate']:.1f} % | {s['clicks_per_object']} "
             f"({s['placement_clicks_per_object']} bin) "
             f"| {s['robot_s_per_object']} | {s['training_s_per_object']} |", "",
             "| seed | objects | VS | DE | Grasp | clicks (bin) |", "|---|---|---|---|---|---|"]
    for r in result["runs"]:
        n = len(r["objects"])
        lines.append(f"| {r['seed']} | {n} | " + " | ".join(f"{sum(o[k] for o in r['objects'])} / {n}" for k in STAGES)
                     + f" | {r['clicks']} ({r.get('placement_clicks', 0)}) |")
    return "\n".join(lines) + "\n"


async def run(cfg, args) -> dict:
    out = Path(args.out or f"runs/bench-pick-place/{args.ablation}-{args.scene}")
    prior = Path(args.prior) if args.ablation != "zero" else None
    trial_log = TrialLog(out, "pick-place", {"config": args.ablation, "scene": args.scene, "prior": args.prior
                                             if prior else None, "detector": cfg.mission.detector,
                                             "sim_mode": cfg.mission.sim_mode})
    keys = [f"seed={s}" for s in args.seeds]
    for key in trial_log.pending(keys):
        seed = int(key.split("=")[1])
        result = await run_seed(cfg, args.ablation, args.scene, seed, out / f"{args.scene}-{seed}", prior,
                                args.max_minutes * 60.0 if args.max_minutes else None)
        trial_log.record(key, result)
        print(f"bench pick-place: {args.ablation} {args.scene} seed {seed}: "
              f"{sum(o['grasp'] for o in result['objects'])} / {len(result['objects'])} placed, "
              f"{result['clicks']} clicks", file=sys.stderr, flush=True)
    runs = trial_log.ordered(keys)
    result = {"config": args.ablation, "scene": args.scene, "detector": cfg.mission.detector,
              "sim_mode": cfg.mission.sim_mode, "runs": runs, "summary": summarise(runs)}
    write_atomic(out / "pick_place.md", markdown(result).encode())
    return result


def main(args, cfg) -> int:
    """Handler of `clickbot bench pick-place`."""
    if args.ablation != "zero" and not (Path(args.prior) / "store.json").is_file():
        print(f"bench pick-place: --config {args.ablation} needs a prior TFOD store: {args.prior}/store.json not found "
              "(run `clickbot bench vosvs` first, or name one with --prior)", file=sys.stderr)
        return 2
    if args.ablation == "no-tfod" and BIN not in store_labels(Path(args.prior)):
        print(f"bench pick-place: --config no-tfod: the prior store {args.prior} has no {BIN!r} boxes, and without "
              "TFOD nothing learns the bin; name a store that has one (that of a finished --config prior seed, "
              "e.g. runs/bench-pick-place/prior-vosvs/vosvs-0/store)", file=sys.stderr)
        return 2
    mission = mission_overrides(args)
    try:
        cfg = simulated(cfg, "pick-place", args.scene, **mission)
    except NotSimulated as exc:
        return refused(exc)
    return run_and_print("pick-place", run(configured(cfg, args.ablation), args), args.json)
