"""`clickbot replay LOG [--checkpoint F] [--depth-method M] --json OUT`: a mission's run log, replayed offline.

Detection: every frame the mission's detector ran on (the log's /clickbot/detections records, each
joined with its logged JPEG frame by camera and stamp) is detected again with `--checkpoint` (default:
the newest checkpoint of the store the log names: the detector the mission ended with), full frame, at
`detector.confidence`. Per TFOD task, over the frames whose leaf had a target: `targets` (such frames),
`found` (the replay boxes the target), `lost` (the mission's detector boxed it, the replay does not),
`gained` (the reverse); over all its frames, `same` (the replay boxed the same labels, as many of
each) and `box_iou` (mean IoU of each logged box with the replay's best of its label). Frames are JPEG
in the log (`run_log.jpeg_quality`), so the mission's own checkpoint finds the same objects with boxes
a few pixels off; the mission's second look on a zoomed crop is not replayed. A mission's frames were
detected by every version it fitted: `same_version` holds the counts over the frames detected with the
replayed checkpoint's version (checkpoint files are named by version), where the replay should agree.

Depth: every finished Depth on the log (its boxes and camera motion) is estimated again with
`--depth-method` (default `depth.method`); when the log came from the simulator its scoring
(/clickbot/scored, the true tops) gives each estimate's error (app/bench/depth_replay.py joins them).
Grasp: every Grasp's rotation views are located again with the config's `grasp.locate_*` (`--set` them
to try others), each top's distance to the true top where the log was scored.

JSON: {"log", "frames", "checkpoint", "tasks": {task: {"frames", "targets", "found", "lost", "gained",
"same", "box_iou", "same_version"}}, "depths": [...], "grasps": [...], "truncated_at"}. A log cut short
replays up to its last complete chunk.
"""
from __future__ import annotations

import sys
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

from app.bench import print_result
from app.bench.depth_replay import replay_runs
from app.bench.store_transfer import iou
from app.run_log import LogError, ReplayError, compressed_image_stamp, decode_compressed_image, load_log
from models.checkpoint import CheckpointError, checkpoint_version, latest_checkpoint, load_checkpoint
from models.depth import DepthEstimate
from models.depth_methods import METHODS, depth_method
from models.grasp import NotLocated, locate_from_rotation

COUNTS = ("frames", "targets", "found", "lost", "gained", "same")


def frame_index(log: dict) -> dict:
    """{(camera, stamp): the frame's CompressedImage payload}: decoded to pixels only when replayed (a
    mission's frames decoded at once would take gigabytes)."""
    return {(camera, round(compressed_image_stamp(data), 6)): data for camera, data in log["frames"]}


def checkpoint_for(log: dict, checkpoint: str | None) -> Path:
    if checkpoint:
        return Path(checkpoint)
    store = log["metadata"].get("store")
    if not store:
        raise ReplayError(f"{log['path']}: the log names no TFOD store (cut short, or older); give --checkpoint")
    latest = latest_checkpoint(Path(store) / "checkpoints")
    if latest is None:
        raise ReplayError(f"{store}/checkpoints: no checkpoint (the mission never fitted); give --checkpoint")
    return latest[1]


def matched(logged: list[dict], replayed: list) -> tuple[bool, list[float]]:
    """(the replay boxed the same labels as often as the mission, the IoU of each logged box with the
    best replayed box of its label)."""
    labels = sorted(d["label"] for d in logged) == sorted(r.label for r in replayed)
    ious = [max((iou(r.box, d["box"]) for r in replayed if r.label == d["label"]), default=0.0) for d in logged]
    return labels, ious


def replay_detections(log: dict, detector, confidence: float, every: int = 1,
                      version: int | None = None) -> tuple[int, dict]:
    """(frames replayed, per-task counts) of the log's detected frames, detected again by `detector`;
    `same_version`: the same counts over the frames the mission detected with this checkpoint's version."""
    frames = frame_index(log)
    tasks: dict[str, dict] = defaultdict(lambda: dict.fromkeys(COUNTS, 0))
    ious: dict[str, list[float]] = defaultdict(list)
    replayed = 0
    for k, record in enumerate(log["detections"]):
        data = frames.get((record["camera"], round(float(record["stamp"]), 6)))
        if data is None or k % every:
            continue
        dets = [d for d in detector.predict(decode_compressed_image(data)[0]) if d.score >= confidence]
        replayed += 1
        task = record.get("task") or "none"
        rows = [tasks[task]]
        if version is not None and record.get("detector_version") == version:
            rows.append(tasks[task].setdefault("same_version", dict.fromkeys(COUNTS, 0)))
        same, box_ious = matched(record["detections"], dets)
        ious[task] += box_ious
        target = record.get("target")
        before = bool(target) and any(d["label"] == target for d in record["detections"])
        now = bool(target) and any(d.label == target for d in dets)
        for row in rows:
            row["frames"] += 1
            row["same"] += same
            if target:
                row["targets"] += 1
                row["found"] += now
                row["lost"] += before and not now
                row["gained"] += now and not before
    for task, row in tasks.items():
        row["box_iou"] = round(float(np.mean(ious[task])), 3) if ious[task] else None
    return replayed, dict(tasks)


def replay_depths(log: dict, method_name: str, camera) -> tuple[list[dict], list[str]]:
    """Each logged Depth estimated again by `method_name`, with its error where the log holds the truth."""
    if log["scored"] is not None:
        runs, problems = replay_runs({"depth_runs": log["depth_runs"], "scored": log["scored"]})
    else:
        runs, problems = [{**r, "run": k} for k, r in enumerate(log["depth_runs"])], []
    method = depth_method(method_name, camera)
    out = []
    for r in runs:
        result = method(np.asarray(r["boxes"], dtype=float), np.asarray(r["movement"], dtype=float))
        depth = round(float(result.depth_m), 4) if isinstance(result, DepthEstimate) else None
        row = {"label": r["label"], "run": r["run"], "observations": len(r["boxes"]),
               "mission": {"method": r.get("method"), "depth_m": r.get("depth_m")},
               "replay": {"method": method_name, "depth_m": depth}}
        if "truth_m" in r:
            row["truth_m"] = round(r["truth_m"], 4)
            row["error_m"] = None if depth is None else round(depth - r["truth_m"], 4)
            mission_depth = r.get("depth_m")
            row["mission_error_m"] = None if mission_depth is None else round(mission_depth - r["truth_m"], 4)
        out.append(row)
    return out, problems


def replay_grasps(log: dict, cfg) -> list[dict]:
    """Each logged Grasp's rotation views located again with `grasp.locate_*` (models/grasp.py
    locate_from_rotation); the error is the distance to the object's true top where the log was scored:
    the top the simulator recorded at that Grasp's own Depth when the label has as many Grasps as Depths
    (the n-th with the n-th), else at the label's last Depth (an object picked again may have moved)."""
    g = cfg.grasp
    scored = (log["scored"] or {}).get("objects", {})
    grasps = Counter(views["label"] for views in log["grasp_views"])
    nth: Counter = Counter()
    out = []
    for k, views in enumerate(log["grasp_views"]):
        top = locate_from_rotation(views["boxes"], [np.asarray(c) for c in views["camera_poses"]],
                                   cfg.robot.hand_camera, g.locate_min_baseline_m, g.locate_max_rms_px,
                                   g.locate_max_rms_fraction, g.locate_max_rms_worst_out_px, g.locate_max_left_out)
        point = None if isinstance(top, NotLocated) else [round(float(v), 4) for v in top.point]
        row = {"label": views["label"], "grasp": k, "views": len(views["boxes"]), "mission_point": views["point"],
               "replay_point": point, "reason": top.reason if isinstance(top, NotLocated) else None}
        tops = scored.get(views["label"], {}).get("depth_tops") or []
        own = tops[nth[views["label"]]] if len(tops) == grasps[views["label"]] else (tops[-1] if tops else None)
        nth[views["label"]] += 1
        if own is not None:
            truth = np.asarray(own, dtype=float)
            for name in ("mission", "replay"):
                located = row[f"{name}_point"]
                row[f"{name}_error_m"] = None if located is None else round(float(np.linalg.norm(
                    np.asarray(located) - truth)), 4)
        out.append(row)
    return out


def logged_labels(log: dict) -> set[str]:
    labels = {d["label"] for r in log["detections"] for d in r["detections"]}
    return labels | {r["target"] for r in log["detections"] if r.get("target")}


def run(cfg, log_path, checkpoint: str | None = None, method: str | None = None, every: int = 1) -> dict:
    log = load_log(log_path)
    out = {"log": str(log_path), "frames": 0, "checkpoint": None, "tasks": {}, "depths": [],
           "truncated_at": log["truncated_at"]}
    if log["detections"]:
        path = checkpoint_for(log, checkpoint)
        try:
            detector = load_checkpoint(path, confidence=cfg.detector.confidence)
        except CheckpointError as exc:
            raise ReplayError(str(exc)) from None
        labels, classes = logged_labels(log), set(detector.classes)
        missing = sorted(labels - classes)
        if missing and not classes & labels:
            raise ReplayError(f"{path}: the checkpoint knows none of the log's labels (its classes "
                              f"{sorted(classes)}; the log's {sorted(labels)})")
        if missing:
            print(f"clickbot replay: {path} has no class for {missing}: those targets cannot be found",
                  file=sys.stderr)
        out["checkpoint"] = str(path)
        out["missing_labels"] = missing
        try:
            version = checkpoint_version(path)
        except CheckpointError:                 # a checkpoint file named otherwise: no version to compare
            version = None
        out["frames"], out["tasks"] = replay_detections(log, detector, cfg.detector.confidence, every, version)
    name = method or cfg.depth.method
    if name not in METHODS:
        raise ReplayError(f"--depth-method {name!r}: one of {', '.join(METHODS)}")
    out["depths"], out["depth_problems"] = replay_depths(log, name, cfg.robot.hand_camera)
    out["grasps"] = replay_grasps(log, cfg)
    return out


def main(args, cfg) -> int:
    """Handler of `clickbot replay`."""
    if args.every < 1:
        print("clickbot replay: --every must be at least 1", file=sys.stderr)
        return 2
    try:
        out = run(cfg, args.log, args.checkpoint, args.depth_method, args.every)
    except (ReplayError, LogError) as exc:
        print(f"clickbot replay: {exc}", file=sys.stderr)
        return 2
    print_result(out, args.json)
    return 0
