"""`clickbot bench missions`: one simulated tidy-up per seed from zero annotation, scored, summed up.

    clickbot bench missions --scene vosvs --seeds 0 1 2 3 --json runs/missions.json [--detector oracle] [--stepped]

Each run is the main job (`clickbot run tidy-up`) with the oracle annotator, a new TFOD store and
its own report under --out; the learned L+ is the config's mission.lplus_file, shared by the runs
as by a user's missions. The summary rates are fractions of all the scenes' task objects, an object
never found counting as failed at every stage (the scorer alone knows only the objects it saw).
A progress line per run goes to stderr. `--stepped` runs the simulator stepped by the mission's
driver (drivers/sim_clock.py): the same seed gives the same mission however busy the machine is,
and the robot sees every frame (no perception latency in robot time).
"""
from __future__ import annotations

import asyncio
import json
import sys
import time
from pathlib import Path

from app.bench import NotSimulated, mission_overrides, print_result, refused, simulated
from app.evaluation import SimEvaluation, with_scene
from app.missions import MissionSpec, run_mission

STAGES = ("found", "servoed", "depth", "grasped", "placed")


def summarise(reports: list[dict]) -> dict:
    """The runs' totals: stage rates over every task object of every scene, and per-object costs."""
    objects, fits = 0, 0
    stages = dict.fromkeys(STAGES, 0)
    totals = dict.fromkeys(("clicks", "robot_seconds", "wall_seconds", "training_seconds"), 0.0)
    by_task: dict[str, float] = {}
    for report in reports:
        for task, seconds in (report.get("robot_seconds_by_task") or {}).items():
            by_task[task] = by_task.get(task, 0.0) + float(seconds)
        scored = (report.get("scored") or {}).get("objects", {})
        for row in report["objects"]:
            objects += 1
            for stage in STAGES:
                stages[stage] += bool(scored.get(row["name"], {}).get(stage))
        for k in totals:
            totals[k] += float(report.get(k) or 0.0)
        fits += len(report.get("detector_fits") or [])
    n = max(objects, 1)
    return {"runs": len(reports), "objects": objects,
            **{stage: round(stages[stage] / n, 4) for stage in STAGES},
            "clicks_per_object": round(totals["clicks"] / n, 2),
            "robot_s_per_object": round(totals["robot_seconds"] / n, 1),
            "robot_s_per_object_by_task": {task: round(s / n, 1) for task, s in sorted(by_task.items())},
            "wall_s_per_object": round(totals["wall_seconds"] / n, 1),
            "training_s_per_object": round(totals["training_seconds"] / n, 1),
            "fits": fits}


async def run_missions(cfg, scene: str, seeds: list[int], out: Path, max_seconds: float | None = None) -> list[dict]:
    """One tidy-up per seed, one after the other; the reports as written."""
    reports = []
    stamp = time.strftime("%Y%m%d-%H%M%S")
    for seed in seeds:
        run_cfg = with_scene(cfg, scene, seed)
        folder = out / f"{scene}-{seed}-{stamp}"
        spec = MissionSpec(kind="tidy-up", annotator="oracle", report=folder / "report.json", store=folder / "store",
                           max_seconds=max_seconds)
        t0 = time.monotonic()
        code = await run_mission(spec, run_cfg, SimEvaluation(run_cfg))
        report = json.loads(spec.report.read_text())
        report["exit_code"] = code
        reports.append(report)
        placed = sum(bool(o.get("placed")) for o in report["objects"])
        print(f"bench missions: {scene} seed {seed}: {placed} / {len(report['objects'])} placed, "
              f"{report['clicks']} clicks, {time.monotonic() - t0:.0f} s", file=sys.stderr, flush=True)
    return reports


def main(args, cfg) -> int:
    """Handler of `clickbot bench missions`."""
    mission = mission_overrides(args)
    try:                                   # the scene is checked here; each run sets it with its seed
        cfg = simulated(cfg, "missions", None, **mission)
        simulated(cfg, "missions", args.scene)
    except NotSimulated as exc:
        return refused(exc)
    reports = asyncio.run(run_missions(cfg, args.scene, list(args.seeds), Path(args.out), args.max_seconds))
    print_result({"scene": args.scene, "detector": cfg.mission.detector, "sim_mode": cfg.mission.sim_mode,
                  "runs": reports, "summary": summarise(reports)}, args.json)
    return 0
