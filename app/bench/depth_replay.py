"""`clickbot bench depth-replay REPORT...`: every depth method on what simulated missions' Depths saw.

A mission report holds each finished Depth's boxes and camera movement (`depth_runs`, written by the
mission) and, from the simulator's scorer, the true top of the object at that moment
(`scored.objects[label].depth_tops`: the k-th Depth of a label is joined with its k-th top). The
truth is the top's distance along the optical axis of the run's last camera pose, the depth every
method estimates. Needs the simulator's exact odometry (sim.odom_drift 0, the default): odom is then
the world frame the scorer reads. Only this bench and the scorer read ground truth.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from app.bench import print_result
from models.depth import DepthEstimate
from models.depth_methods import METHODS, depth_method


def replay_runs(report: dict) -> tuple[list[dict], list[str]]:
    """([{label, boxes, movement, camera_pose, truth_m, ...}], problems) from one mission report."""
    scored = (report.get("scored") or {}).get("objects", {})
    by_label: dict[str, list[dict]] = {}
    for run in report.get("depth_runs", []):
        by_label.setdefault(run["label"], []).append(run)
    out, problems = [], []
    for label, runs in by_label.items():
        tops = scored.get(label, {}).get("depth_tops", [])
        if len(tops) != len(runs):
            problems.append(f"{label}: {len(runs)} Depth runs but {len(tops)} scored tops: not joined")
            continue
        for k, (run, top) in enumerate(zip(runs, tops)):
            if top is None:
                problems.append(f"{label} run {k}: the scorer found no object")
                continue
            pose = np.asarray(run["camera_pose"], dtype=float)
            truth = float((np.asarray(top) - pose[:3, 3]) @ pose[:3, 2])
            out.append({**run, "run": k, "truth_m": truth})
    return out, problems


def score(errors: list[float], truths: list[float]) -> dict:
    e, t = np.asarray(errors), np.asarray(truths)
    if not len(e):
        return {"n": 0}
    return {"n": int(len(e)), "mean_abs_m": round(float(np.mean(np.abs(e))), 4),
            "median_abs_m": round(float(np.median(np.abs(e))), 4), "bias_m": round(float(np.mean(e)), 4),
            "mean_percent": round(float(np.mean(np.abs(e) / t) * 100), 2),
            "within_1cm": round(float(np.mean(np.abs(e) <= 0.01)), 3),
            "within_2cm": round(float(np.mean(np.abs(e) <= 0.02)), 3)}


def main(args, cfg) -> int:
    runs, problems = [], []
    for path in args.reports:
        try:
            report = json.loads(Path(path).read_text())
        except (OSError, ValueError) as exc:
            print(f"clickbot bench depth-replay: {path}: not a readable report: {exc}", file=sys.stderr)
            return 2
        got, bad = replay_runs(report)
        runs += [{**r, "report": str(path)} for r in got]
        problems += [f"{path}: {p}" for p in bad]
    if not runs:
        print("clickbot bench depth-replay: no Depth run with a scored truth in "
              f"{', '.join(args.reports)} (reports from before depth_runs were recorded have none)", file=sys.stderr)
        return 2
    methods = {name: depth_method(name, cfg.robot.hand_camera) for name in METHODS}
    rows = []
    for r in runs:
        boxes, movement = np.asarray(r["boxes"], dtype=float), np.asarray(r["movement"], dtype=float)
        row = {"report": r["report"], "label": r["label"], "run": r["run"], "n": len(boxes),
               "box_px": round(float(np.sqrt(boxes[-1, 2] * boxes[-1, 3])), 1), "truth_m": round(r["truth_m"], 4),
               "mission": {"method": r["method"], "depth_m": r["depth_m"]}}
        for name, method in methods.items():
            result = method(boxes, movement)
            row[name] = round(result.depth_m, 4) if isinstance(result, DepthEstimate) else None
        rows.append(row)
    # methods scored on the runs every method could estimate, so their numbers compare
    common = [row for row in rows if all(row[m] is not None for m in METHODS)]
    out = {"benchmark": "depth-replay", "error": "estimate - truth along the last optical axis (m)",
           "runs": len(rows), "compared": len(common), "problems": problems,
           "methods": {m: score([row[m] - row["truth_m"] for row in common], [row["truth_m"] for row in common])
                       for m in METHODS},
           "rows": rows}
    print_result(out, args.json)
    return 0
