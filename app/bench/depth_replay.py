"""`clickbot bench depth-replay REPORT|LOG...`: every depth method on what simulated missions' Depths saw.

A report (JSON) or the mission's run log (.mcap: its /clickbot/depth and /clickbot/scored records,
app/run_log.py `load_log`) serves alike; `clickbot replay LOG` runs one method on one log.

A mission report holds each finished Depth's boxes and camera movement (`depth_runs`, written by the
mission) and, from the simulator's scorer, the true top of the object at that moment
(`scored.objects[label].depth_tops`: the k-th Depth of a label is joined with its k-th top). The
truth is the top's distance along the optical axis of the run's last camera pose, the depth every
method estimates. Needs the simulator's exact odometry (sim.odom_drift 0, the default): odom is then
the world frame the scorer reads. Only this bench and the scorer read ground truth.
`--plot PNG [--plot-run N]` draws the depth convergence figure of the N-th run (default the first):
every method's estimate against the camera's travel, the true depth dashed.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from app.bench import print_result
from app.run_log import load_log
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


def convergence(run: dict, method) -> list[tuple[float, float]]:
    """(travel m, estimate m) after each observation of one Depth: `method` on the boxes and motion so
    far, every estimate the depth at the run's last camera pose (the movement's reference)."""
    boxes, movement = np.asarray(run["boxes"], dtype=float), np.asarray(run["movement"], dtype=float)
    series = []
    for i in range(2, len(boxes) + 1):
        result = method(boxes[:i], movement[:i])
        if isinstance(result, DepthEstimate):
            series.append((float(movement[i - 1, 2] - movement[0, 2]), float(result.depth_m)))
    return series


def plot_convergence(run: dict, series: dict[str, list[tuple[float, float]]], path: str | Path) -> None:
    """The depth convergence figure: each method's estimate against the camera's travel, truth dashed."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from drivers.atomic_file import write_atomic

    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    for name, points in series.items():
        if points:
            travel, estimate = zip(*points)
            ax.plot(travel, estimate, marker=".", ms=3, lw=1.2, label=name)
    ax.axhline(run["truth_m"], color="k", ls="--", lw=1, label=f"true depth {run['truth_m']:.3f} m")
    ax.set_xlabel("camera travel along the approach (m)")
    ax.set_ylabel("depth estimate at the last pose (m)")
    ax.set_title(f"Depth of {run['label']} (run {run['run']}): estimate against travel", fontsize=9)
    ax.set_ylim(0, max(0.6, 2 * run["truth_m"]))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    write_atomic(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)


def depth_record(path: str | Path) -> dict:
    """{"depth_runs", "scored"} of a mission report (JSON) or of its run log (.mcap, app/run_log.py)."""
    if str(path).endswith(".mcap"):
        log = load_log(path)
        return {"depth_runs": log["depth_runs"], "scored": log["scored"]}
    return json.loads(Path(path).read_text())


def main(args, cfg) -> int:
    runs, problems = [], []
    for path in args.reports:
        try:
            report = depth_record(path)
        except (OSError, ValueError) as exc:
            print(f"clickbot bench depth-replay: {path}: not a readable report or run log: {exc}", file=sys.stderr)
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
    if getattr(args, "plot", None):
        if not 0 <= args.plot_run < len(runs):
            print(f"clickbot bench depth-replay: --plot-run {args.plot_run}: the reports hold runs 0-{len(runs) - 1}",
                  file=sys.stderr)
            return 2
        run = runs[args.plot_run]
        plot_convergence(run, {name: convergence(run, method) for name, method in methods.items()}, args.plot)
        out["plot"] = {"path": args.plot, "run": args.plot_run, "label": run["label"], "report": run["report"]}
    print_result(out, args.json)
    return 0
