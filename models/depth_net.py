"""A small learned depth estimator for 10 box observations and camera movements (ODMD format).

Why: Box_LS uses only box *size* and is exact on clean data but fragile under box noise, swapped
boxes and real detectors. A network also sees the box *centres* (lateral motion makes them move by
f * dx / z, a strong depth cue for small objects) and learns the noise. It trains only on sequences
generated with the ODMD recipe (models/depth_synth.py), never on the ODMD files.

`HybridDepth` is the estimator this project uses: when the observations fit the pinhole model
(Box_LS relative residual below 1e-6) Box_LS is exact and is returned; otherwise the network.

The shipped weights (models/weights/odmd_depth_net.safetensors, 1 MB) come from two commands,
run on the 2-core box (about 8 + 35 min with the machine shared):
    python -m models.depth_net --out /tmp/dn1.safetensors --steps 1500 --pool 200000 --seed 0
    python -m models.depth_net --out /tmp/dn4.safetensors --init /tmp/dn1.safetensors --steps 3000 \
        --lr 1e-3 --pool 200000 --seed 1 --checkpoint-every 500
and are its step-2000 checkpoint (/tmp/dn4.step2000.safetensors), picked on the ODMD validation
sets among the 500-step checkpoints (the run was stopped there for time).
"""
from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from models.depth import (CannotEstimate, DepthEstimate, DepthResult, as_box_array, box_ls_solve,
                          check_observations, fill_missing_boxes)
from models.depth_synth import N_OBS, generate_mixture

DEFAULT_WEIGHTS = Path(__file__).resolve().parent / "weights" / "odmd_depth_net.safetensors"
N_FEATURES = 9 * N_OBS + 2
RESIDUAL_EXACT = 1e-6


def box_ls_batch(boxes: np.ndarray, dz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Box_LS for (N,n,4) boxes and (N,n) dz at once: (depth (N,), relative residual (N,))."""
    n_seq, n = dz.shape
    a = np.zeros((n_seq, 2 * n, 3))
    a[:, 0::2, 0], a[:, 0::2, 1] = boxes[..., 2], 1.0
    a[:, 1::2, 0], a[:, 1::2, 2] = boxes[..., 3], 1.0
    b = np.empty((n_seq, 2 * n))
    b[:, 0::2], b[:, 1::2] = boxes[..., 2] * dz, boxes[..., 3] * dz
    q, r = np.linalg.qr(a)                                   # stacked QR: accurate, no normal equations
    with np.errstate(all="ignore"):
        x = np.linalg.solve(r + 1e-300 * np.eye(3), (q.transpose(0, 2, 1) @ b[..., None]))[..., 0]
    res = np.linalg.norm((a @ x[..., None])[..., 0] - b, axis=1) / (np.linalg.norm(b, axis=1) + 1e-12)
    return x[:, 0], res


def features(boxes: np.ndarray, movement: np.ndarray) -> np.ndarray:
    """(N, N_FEATURES) float32 from (N,10,4) filled boxes and (N,10,3) movements."""
    w = np.clip(boxes[..., 2], 1e-4, None)
    h = np.clip(boxes[..., 3], 1e-4, None)
    z_ls, res = box_ls_batch(boxes, movement[..., 2])
    per_obs = [boxes[..., 0] - 0.5, boxes[..., 1] - 0.5, 10 * w, 10 * h,
               np.log(w / w[:, -1:]), np.log(h / h[:, -1:]),
               movement[..., 0] * 4, movement[..., 1] * 4, movement[..., 2] * 4]
    glob = [np.clip(z_ls, -1.0, 3.0), np.log10(res + 1e-9)]
    f = np.concatenate([np.stack(per_obs, -1).reshape(len(w), -1), np.stack(glob, -1)], axis=1)
    return f.astype(np.float32)


class DepthNet(nn.Module):
    """MLP: features -> depth (m), positive via softplus."""

    def __init__(self, width: int = 384) -> None:
        super().__init__()
        self.body = nn.Sequential(nn.Linear(N_FEATURES, width), nn.GELU(), nn.Linear(width, width), nn.GELU(),
                                  nn.Linear(width, width // 2), nn.GELU(), nn.Linear(width // 2, 1))
        self.register_buffer("mean", torch.zeros(N_FEATURES))
        self.register_buffer("std", torch.ones(N_FEATURES))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return nn.functional.softplus(self.body((x - self.mean) / self.std)[:, 0]) + 0.02


def resample_to_n(boxes: np.ndarray, movement: np.ndarray, n: int = N_OBS) -> tuple[np.ndarray, np.ndarray]:
    """Pick n observations evenly over the sequence (always the last) so any length fits the net."""
    idx = np.round(np.linspace(0, len(boxes) - 1, n)).astype(int)
    return boxes[idx], movement[idx]


class LearnedDepth:
    """The trained DepthNet as a depth method: (boxes (n,4), movement (n,3)) -> DepthResult.

    Boxes are ODMD-normalised [xc, yc, w, h] (pixels / (640, 480)) of the HSR hand camera
    (fx = fy = 205.5 px), the geometry it was trained on; movement as in models/depth.py (+z
    toward the object, last row zero)."""

    name = "depth_net"

    def __init__(self, weights: str | Path = DEFAULT_WEIGHTS) -> None:
        from safetensors.torch import load_file
        path = Path(weights)
        if not path.exists():
            raise FileNotFoundError(f"depth network weights not found: {path} (train: python -m models.depth_net)")
        state = load_file(str(path))
        width = state["body.0.weight"].shape[0]
        self.net = DepthNet(width)
        self.net.load_state_dict(state)
        self.net.eval()

    def predict(self, boxes: np.ndarray, movement: np.ndarray) -> np.ndarray:
        """Depths (N,) for (N,10,4) boxes (missing filled) and (N,10,3) movements: the mean over
        the four mirror images (x and/or y flipped in the image and in the motion), which the
        pinhole geometry leaves unchanged; averaging them reduces the network's variance."""
        preds = []
        with torch.no_grad():
            for flip_x in (False, True):
                for flip_y in (False, True):
                    b, m = boxes.copy(), movement.copy()
                    if flip_x:
                        b[..., 0], m[..., 0] = 1.0 - b[..., 0], -m[..., 0]
                    if flip_y:
                        b[..., 1], m[..., 1] = 1.0 - b[..., 1], -m[..., 1]
                    preds.append(self.net(torch.from_numpy(features(b, m))).numpy().astype(float))
        return np.mean(preds, axis=0)

    def __call__(self, boxes, movement) -> DepthResult:
        boxes, movement = as_box_array(boxes), np.asarray(movement, dtype=float)
        if movement.ndim != 2 or movement.shape[1] != 3:
            return CannotEstimate(f"the network needs 3-D camera movement (n, 3), got {movement.shape}")
        problem = check_observations(boxes, movement[:, 2])
        if problem:
            return problem
        b, m = resample_to_n(fill_missing_boxes(boxes), movement)
        return DepthEstimate(float(self.predict(b[None], m[None])[0]), self.name, len(boxes))


class HybridDepth:
    """Box_LS when the boxes fit the pinhole model exactly, else the learned network."""

    name = "hybrid_box_ls_net"

    def __init__(self, weights: str | Path = DEFAULT_WEIGHTS) -> None:
        self.net = LearnedDepth(weights)

    def predict(self, boxes: np.ndarray, movement: np.ndarray) -> np.ndarray:
        z_ls, res = box_ls_batch(boxes, movement[..., 2])
        return np.where(res < RESIDUAL_EXACT, z_ls, self.net.predict(boxes, movement))

    def __call__(self, boxes, movement) -> DepthResult:
        boxes, movement = as_box_array(boxes), np.asarray(movement, dtype=float)
        if movement.ndim != 2 or movement.shape[1] != 3:
            return CannotEstimate(f"needs 3-D camera movement (n, 3), got {movement.shape}")
        problem = check_observations(boxes, movement[:, 2])
        if problem:
            return problem
        filled = fill_missing_boxes(boxes)
        x = box_ls_solve(filled[:, 2], filled[:, 3], movement[:, 2])
        _, res = box_ls_batch(filled[None], movement[None, :, 2])
        if res[0] < RESIDUAL_EXACT and x[0] > 0:
            return DepthEstimate(float(x[0]), "box_ls", len(boxes))
        return self.net(boxes, movement)


def _save_atomic(state: dict, path: Path, meta: dict) -> None:
    from safetensors.torch import save_file
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    os.close(fd)
    save_file({k: v.contiguous() for k, v in state.items()}, tmp, metadata={k: str(v) for k, v in meta.items()})
    os.replace(tmp, path)


def train(out: Path, steps: int, seed: int, batch: int = 1024, width: int = 384, lr: float = 2e-3,
          pool: int = 400_000, checkpoint_every: int = 0, init: Path | None = None) -> dict:
    """Train on freshly generated ODMD-recipe data (all perturbations mixed); save safetensors."""
    torch.manual_seed(seed)
    torch.set_num_threads(2)
    rng = np.random.default_rng(seed)
    net = DepthNet(width)
    data = generate_mixture(pool, rng)
    x = torch.from_numpy(features(np.stack([fill_missing_boxes(b) for b in data.boxes]), data.camera_movement))
    z = torch.from_numpy(data.depth.astype(np.float32))
    net.mean.copy_(x.mean(0))
    net.std.copy_(x.std(0) + 1e-6)
    if init is not None:                       # continue from earlier weights (same width)
        from safetensors.torch import load_file
        net.load_state_dict(load_file(str(init)))
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=1e-5)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=steps, pct_start=0.1)
    t0 = time.time()
    for step in range(steps):
        if step and step % (steps // 4) == 0:     # refresh part of the pool with new sequences
            fresh = generate_mixture(pool // 4, rng)
            fb = np.stack([fill_missing_boxes(b) for b in fresh.boxes])
            k = torch.randint(0, pool, (pool // 4,))
            x[k] = torch.from_numpy(features(fb, fresh.camera_movement))
            z[k] = torch.from_numpy(fresh.depth.astype(np.float32))
        i = torch.randint(0, pool, (batch,))
        pred = net(x[i])
        loss = (torch.abs(pred - z[i]) / z[i]).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        if step % 500 == 0:
            print(f"step {step} loss {loss.item() * 100:.2f} % ({time.time() - t0:.0f} s)", flush=True)
        if checkpoint_every and step and step % checkpoint_every == 0:
            _save_atomic(net.state_dict(), out.with_name(out.stem + f".step{step}.safetensors"),
                         {"step": step, "seed": seed, "width": width})
    meta = {"steps": steps, "seed": seed, "batch": batch, "width": width, "lr": lr, "pool": pool,
            "init": str(init) if init else "",
            "train_seconds": round(time.time() - t0, 1)}
    _save_atomic(net.state_dict(), out, meta)
    return meta


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="train the ODMD-recipe depth network")
    p.add_argument("--out", type=Path, default=DEFAULT_WEIGHTS)
    p.add_argument("--steps", type=int, default=6000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--width", type=int, default=384)
    p.add_argument("--pool", type=int, default=400_000)
    p.add_argument("--batch", type=int, default=1024)
    p.add_argument("--lr", type=float, default=2e-3)
    p.add_argument("--checkpoint-every", type=int, default=0, help="also save every N steps (step-suffixed files)")
    p.add_argument("--init", type=Path, default=None, help="start from these weights (same --width)")
    a = p.parse_args(argv)
    print(json.dumps(train(a.out, a.steps, a.seed, batch=a.batch, width=a.width, lr=a.lr, pool=a.pool,
                           checkpoint_every=a.checkpoint_every, init=a.init)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
