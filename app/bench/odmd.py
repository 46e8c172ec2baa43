"""`clickbot bench odmd`: depth from motion and detection on ODMD .npz sets (mean percent error).

For every *.npz in --data: Box_LS exactly as ODMD defines and scores it (missing boxes take the
nearest valid observation; error |z_hat - z| / z * 100 averaged over all examples, no example
rejected), and this project's best estimator (models/depth_net.HybridDepth: Box_LS when the boxes
fit the pinhole model exactly, else the network trained on ODMD-recipe data only). Box_LS examples
that give a non-positive depth are counted (`box_ls_nonpositive`); the mission's checked Box_LS
would answer CannotEstimate for them.
"""
from __future__ import annotations

import logging
import sys
import time
from pathlib import Path

import numpy as np

from app.bench import print_result
from models.depth import box_ls_solve, fill_missing_boxes

log = logging.getLogger(__name__)


def percent_error(pred: np.ndarray, depth: np.ndarray) -> float:
    """Mean |z_hat - z| / z * 100 (ODMD's metric)."""
    return float(np.mean(np.abs(pred - depth) / depth) * 100.0)


def load_set(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(boxes (N,n,4) with missing filled, movement (N,n,3), depth (N,)); ValueError names the problem."""
    try:
        data = np.load(path, allow_pickle=False)
        boxes, movement, depth = data["boxes"], data["camera_movement"], data["depth"]
    except KeyError as exc:
        raise ValueError(f"{path}: missing array {exc} (need boxes, camera_movement, depth)") from None
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: not a readable .npz: {exc}") from None
    if (boxes.ndim != 3 or boxes.shape[2] != 4 or movement.shape != boxes.shape[:2] + (3,)
            or depth.shape != boxes.shape[:1]):
        raise ValueError(f"{path}: shapes boxes {boxes.shape}, camera_movement {movement.shape}, depth {depth.shape} "
                         "do not match (N,n,4), (N,n,3), (N,)")
    if not np.all(depth > 0):
        raise ValueError(f"{path}: depth must be positive")
    filled = np.stack([fill_missing_boxes(b) for b in boxes])
    return filled, movement.astype(float), depth.astype(float)


def evaluate_set(path: Path, best) -> dict:
    boxes, movement, depth = load_set(path)
    z_ls = np.array([box_ls_solve(b[:, 2], b[:, 3], m[:, 2])[0] for b, m in zip(boxes, movement)])
    t0 = time.perf_counter()
    z_best = best.predict(boxes, movement)
    ms = (time.perf_counter() - t0) / len(depth) * 1000
    return {"n": int(len(depth)), "box_ls": round(percent_error(z_ls, depth), 2),
            "best": round(percent_error(z_best, depth), 2), "best_method": best.name,
            "box_ls_nonpositive": int(np.sum(z_ls <= 0)), "best_ms_per_example": round(ms, 4)}


def main(args, cfg) -> int:
    from models.depth_net import DEFAULT_WEIGHTS, HybridDepth
    data = Path(args.data)
    files = sorted(data.glob("*.npz")) if data.is_dir() else []
    if not files:
        print(f"clickbot bench odmd: no *.npz files in {data}", file=sys.stderr)
        return 2
    weights = getattr(args, "weights", None) or DEFAULT_WEIGHTS
    try:
        best = HybridDepth(weights)
    except FileNotFoundError as exc:
        print(f"clickbot bench odmd: {exc}", file=sys.stderr)
        return 2
    out = {"benchmark": "odmd", "metric": "mean percent error |z_hat - z| / z * 100",
           "weights": str(weights), "sets": {}}
    for f in files:
        try:
            out["sets"][f.stem] = evaluate_set(f, best)
        except ValueError as exc:
            print(f"clickbot bench odmd: {exc}", file=sys.stderr)
            return 2
    print_result(out, args.json)
    return 0
