"""The mission report: the columns of the paper's table "Task-Focused Few-Shot Annotation Results".

Objects with their stages, examples per task, clicks, annotation / robot / training / wall
seconds, in total and per object; with the simulator, the evaluation's `scored` block.
"""
from __future__ import annotations


def build_report(mission_log, store, scored: dict | None = None, scene_objects=None, wall_seconds=0.0,
                 runner=None, extra=None) -> dict:
    """The report of a mission that logged into `mission_log` and annotated into `store`."""
    counters = store.counters()
    annotated_by_task = {t: 0 for t in ("find", "servo", "depth", "grasp", "place")}
    for image in store.images("annotated"):
        annotated_by_task[image["task"]] = annotated_by_task.get(image["task"], 0) + 1
    names = list(scene_objects or []) + [n for n in mission_log.objects if n not in (scene_objects or [])]
    objects = []
    for name in names:
        rec = mission_log.objects.get(name)
        row = rec.as_report() if rec else {"name": name, "found": False, "servoed": False, "depth": False,
                                           "grasped": False, "placed": False, "attempts": 0,
                                           "robot_seconds": 0.0, "wall_seconds": None}
        objects.append(row)
    n_obj = max(1, len(names))
    report = {
        "objects": objects,
        "examples": annotated_by_task,
        "negatives": counters["images"].get("negative", 0),
        "pending": counters["images"].get("pending", 0),
        "clicks": counters["clicks"],
        "annotation_seconds": counters["annotation_seconds"],
        "robot_seconds": round(mission_log.robot_seconds, 2),
        "robot_seconds_by_task": {k: round(v, 2) for k, v in sorted(mission_log.task_seconds.items())},
        "training_seconds": round(mission_log.training_seconds, 2),
        "wall_seconds": round(wall_seconds, 2),
        "per_object": {"clicks": round(counters["clicks"] / n_obj, 2),
                       "annotation_seconds": round(counters["annotation_seconds"] / n_obj, 2),
                       "robot_seconds": round(mission_log.robot_seconds / n_obj, 2),
                       "training_seconds": round(mission_log.training_seconds / n_obj, 2),
                       "wall_seconds": round(wall_seconds / n_obj, 2)},
        "updates": [_update(u, runner) for u in mission_log.updates],
        "depth_runs": mission_log.depth_runs,
        "grasp_views": mission_log.grasp_views,
        "store": str(store.root),
        "task_objects": list(scene_objects or []),   # the scene's objects to tidy (the others: the mission's own
    }                                                 # detections of labels not in the scene)
    if runner is not None:
        report["passes"] = getattr(runner.root, "passes", None)
        report["ticks"] = runner.ticks
        report["swaps"] = runner.swaps
        report["pauses"] = runner.pauses       # the robot fell silent: {"tick", "seconds"} each
        report["stopped"] = runner.stop_reason
        report["spans"] = runner.spans         # each leaf run: {node, start_s, end_s, status}
    if scored is not None:
        report["scored"] = scored
    if extra:
        report.update(extra)
    return report


def _update(outcome, runner) -> dict:
    """One TFOD update as the report holds it: its start and end in seconds of the mission."""
    row = {k: v for k, v in vars(outcome).items() if k not in ("started", "ended")}
    started = getattr(runner, "started", None) if runner is not None else None
    for key in ("started", "ended"):
        value = getattr(outcome, key, None)
        row[f"{key}_s"] = round(value - started, 2) if value is not None and started else None
    return row
