"""TFOD benchmark: fit the few-shot detector on k-shot sets, score it with pycocotools COCOeval.

`clickbot bench tfod --data DIR --k 1 2 4 --trials N [--eval tfod_dev.json] [--out DIR] [--plot PNG] [--json FILE]`.
DIR holds tfod_{k}shot.json, the evaluation COCO file and images/. Each trial fits with its own
seed; AP figures (percent) are averaged over trials (with the range and standard deviation of AP);
train_seconds is wall time per fit (and train_cpu_seconds its process CPU time, less sensitive to a
loaded machine), infer_ms the median wall time per 640x480 frame. Finished trials are kept in
--out/trials.json: the same command resumes an interrupted run. The per-class AP bar figure goes
to --plot (default --out/per_class_ap.png). Prints JSON; --json also writes it (atomically).
"""
from __future__ import annotations

import contextlib
import io
import json
import os
import statistics
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from app.bench import print_result
from app.bench.trials import TrialLog, TrialsMismatch

STAT_NAMES = ("ap", "ap50", "ap75", "aps", "apm", "apl")
# every scored detection counts toward AP: COCO AP integrates over all scores, so the mission's
# 0.9 confidence cut is not applied here
EVAL_THRESHOLD = 0.01


class BenchError(RuntimeError):
    """The benchmark's input files are missing or malformed."""


def evaluate(detector, eval_coco: dict, image_root: Path, max_images: int | None = None) -> dict:
    """COCO AP of `detector` on an evaluation COCO dict (class names matched by name), in percent,
    plus per-class AP and the median inference time per frame."""
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    from models.coco import read_rgb

    name_to_id = {c["name"]: c["id"] for c in eval_coco["categories"]}
    missing = [c for c in detector.classes if c not in name_to_id]
    if missing:
        raise BenchError(f"detector classes not in the evaluation set: {missing}")
    images = eval_coco["images"][:max_images] if max_images else eval_coco["images"]
    results, times = [], []
    for img in images:
        rgb = read_rgb(image_root / img["file_name"], img["width"], img["height"])
        t = time.perf_counter()
        dets = detector.predict(rgb, threshold=EVAL_THRESHOLD)
        times.append(time.perf_counter() - t)
        for d in dets:
            x1, y1, x2, y2 = d.box
            results.append({"image_id": img["id"], "category_id": name_to_id[d.label],
                            "bbox": [x1, y1, x2 - x1, y2 - y1], "score": d.score})
    gt = COCO()
    gt.dataset = {**eval_coco, "images": images,
                  "annotations": [a for a in eval_coco["annotations"]
                                  if a["image_id"] in {i["id"] for i in images}]}
    with contextlib.redirect_stdout(io.StringIO()):
        gt.createIndex()
        if not results:
            stats = np.zeros(12)
            per_class = {c["name"]: 0.0 for c in eval_coco["categories"]}
        else:
            dt = gt.loadRes(results)
            ev = COCOeval(gt, dt, "bbox")
            ev.evaluate()
            ev.accumulate()
            ev.summarize()
            stats = np.maximum(ev.stats, 0.0)   # -1 (no such objects) reads as 0
            prec = ev.eval["precision"][:, :, :, 0, 2]   # iou x recall x class, all areas, 100 dets
            per_class = {}
            for ci, cid in enumerate(ev.params.catIds):
                p = prec[:, :, ci]
                p = p[p > -1]
                per_class[gt.cats[cid]["name"]] = float(100 * p.mean()) if p.size else 0.0
    out = {n: float(100 * stats[i]) for i, n in enumerate(STAT_NAMES)}
    out["per_class"] = per_class
    out["infer_ms"] = 1000 * statistics.median(times) if times else 0.0
    return out


def _read_json(path: Path) -> dict:
    if not path.is_file():
        raise BenchError(f"{path}: file not found")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise BenchError(f"{path}: not valid JSON: {exc}") from None


def fit_and_score(data: Path, shots: Path, eval_coco: dict, fit_config, confidence: float, input_long: int,
                  max_eval_images: int | None = None, show_progress: bool = True) -> dict:
    """One trial: a detector fitted on one k-shot set, scored on the evaluation set."""
    from models.detector import FewShotDetector, HeadConfig

    det = FewShotDetector(confidence=confidence, arch=HeadConfig(input_long=input_long))
    cpu = time.process_time()
    report = det.fit(shots, image_root=data, config=fit_config, show_progress=show_progress)
    cpu = time.process_time() - cpu
    scores = evaluate(det, eval_coco, data, max_eval_images)
    scores["train_seconds"] = report.seconds
    scores["train_cpu_seconds"] = cpu
    scores["load_avg"] = round(os.getloadavg()[0], 2)
    return scores


def aggregate(per_trial: list[dict]) -> dict:
    """Mean over trials of every figure, with the range and standard deviation of AP."""
    agg = {n: statistics.fmean(s[n] for s in per_trial) for n in (*STAT_NAMES, "train_seconds", "train_cpu_seconds")}
    aps = [s["ap"] for s in per_trial]
    agg["ap_range"] = [min(aps), max(aps)]
    agg["ap_std"] = statistics.pstdev(aps)
    agg["per_class"] = {c: statistics.fmean(s["per_class"][c] for s in per_trial) for c in per_trial[0]["per_class"]}
    agg["per_class_range"] = {c: [min(s["per_class"][c] for s in per_trial), max(s["per_class"][c] for s in per_trial)]
                              for c in per_trial[0]["per_class"]}
    agg["infer_ms"] = statistics.median(s["infer_ms"] for s in per_trial)
    agg["trials"] = len(per_trial)
    return agg


def run(data: Path, ks: list[int], trials: int, eval_name: str, fit_config=None, seed: int = 0,
        max_eval_images: int | None = None, show_progress: bool = True, confidence: float = 0.9,
        input_long: int = 640, out: Path | None = None) -> dict:
    """Fit on each k-shot set `trials` times (seeds seed, seed+1, ...) and average the scores.

    With `out`, finished trials are kept in out/trials.json and a rerun resumes (app/bench/trials.py)."""
    import torch

    from models.detector import FitConfig

    if trials < 1:
        raise BenchError(f"--trials {trials}: must be at least 1")
    if not ks or any(k < 1 for k in ks):
        raise BenchError(f"--k {ks}: each k must be at least 1")
    eval_path = data / eval_name
    eval_coco = _read_json(eval_path)
    shot_paths = {k: data / f"tfod_{k}shot.json" for k in ks}
    for k, p in shot_paths.items():
        if not p.is_file():
            raise BenchError(f"{p}: few-shot training set for k={k} not found")
    base = fit_config or FitConfig()
    params = {"data": str(data), "eval": eval_name, "fit_config": asdict(base), "seed": seed,
              "confidence": confidence, "input_long": input_long, "max_eval_images": max_eval_images}
    trial_log = TrialLog(out, "tfod", params) if out is not None else None
    out_json = {"k": {}, "eval": str(eval_path), "threads": torch.get_num_threads(), "input_long": input_long,
                "load_avg_start": round(os.getloadavg()[0], 2)}
    keys = {k: [f"k={k} trial={t}" for t in range(trials)] for k in ks}
    done: dict[str, dict] = {}
    every = [key for k in ks for key in keys[k]]
    todo = trial_log.pending(every) if trial_log else iter(every)
    for key in todo:
        k, t = (int(part.split("=")[1]) for part in key.split())
        scores = fit_and_score(data, shot_paths[k], eval_coco, replace(base, seed=seed + t), confidence,
                               input_long, max_eval_images, show_progress)
        print(f"tfod k={k} trial {t}: AP {scores['ap']:.1f} AP50 {scores['ap50']:.1f} "
              f"train {scores['train_seconds']:.1f} s infer {scores['infer_ms']:.1f} ms", file=sys.stderr)
        if trial_log:
            trial_log.record(key, scores)
        done[key] = scores
    for k in ks:
        per_trial = trial_log.ordered(keys[k]) if trial_log else [done[key] for key in keys[k]]
        out_json["k"][str(k)] = aggregate(per_trial)
    out_json["load_avg_end"] = round(os.getloadavg()[0], 2)
    out_json["fit_config"] = asdict(base)
    return out_json


def plot_per_class(result: dict, path: str | Path) -> None:
    """The per-class AP bar figure: one group of bars per class, one bar per k (mean over trials, the
    trials' range as error bars)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from drivers.atomic_file import write_atomic

    ks = list(result["k"])
    classes = sorted(result["k"][ks[0]]["per_class"])
    x = np.arange(len(classes))
    width = 0.8 / len(ks)
    fig, ax = plt.subplots(figsize=(max(6.0, 0.55 * len(classes) + 2), 3.6))
    for i, k in enumerate(ks):
        agg = result["k"][k]
        mean = np.array([agg["per_class"][c] for c in classes])
        lo_hi = np.array([agg.get("per_class_range", {}).get(c, [agg["per_class"][c]] * 2) for c in classes])
        ax.bar(x + (i - (len(ks) - 1) / 2) * width, mean, width, label=f"k = {k} (AP {agg['ap']:.1f})",
               yerr=np.vstack([mean - lo_hi[:, 0], lo_hi[:, 1] - mean]), capsize=2, error_kw={"lw": 0.7})
    ax.set_xticks(x, classes, rotation=45, ha="right", fontsize=8)
    ax.set_ylabel("AP (%)")
    ax.set_ylim(0, 100)
    trials = result["k"][ks[0]]["trials"]
    ax.set_title(f"TFOD benchmark, per-class AP, mean of {trials} trial{'s' * (trials > 1)} (bars: range)",
                 fontsize=9)
    ax.legend(fontsize=8, ncol=len(ks))
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    write_atomic(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)


def main(args, cfg) -> int:
    import torch

    from models.detector import fit_config_from

    torch.set_num_threads(int(getattr(args, "threads", 1) or 1))
    try:
        result = run(Path(args.data), list(args.k), int(args.trials), args.eval,
                     # a dataset's image ids are no annotation order: no newest images to weight
                     fit_config=fit_config_from(cfg.detector, recent_views=0), seed=cfg.detector.seed,
                     confidence=cfg.detector.confidence, input_long=cfg.detector.input_long, out=Path(args.out))
    except (BenchError, TrialsMismatch) as exc:
        print(f"clickbot bench tfod: {exc}", file=sys.stderr)
        return 2
    plot = args.plot or str(Path(args.out) / "per_class_ap.png")
    plot_per_class(result, plot)
    result["plot"] = plot
    print_result(result, args.json)
    return 0
