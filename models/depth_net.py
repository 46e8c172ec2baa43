"""A small learned depth estimator for 10 box observations and camera movements (ODMD format).

Why: Box_LS uses only box *size* and is exact on clean data but fragile under box noise, swapped
boxes and real detectors. The pinhole fits of models/depth_fit.py also use the box *centres*
(lateral motion moves them by f dx / z) and respect where the noise is (motion-space GLS for noisy
camera motion, robust box-space least squares for noisy or swapped boxes); a network on top of
them sees their estimates, residuals and the raw sequence, and learns which to trust and how the
depth/size prior of the recipe shifts them. It predicts a log correction to the median of three fits
(zero output = that median), with lengths divided by the total camera motion (as DBox does). It
trains only on sequences generated with the ODMD recipe (models/depth_synth.py), never on the ODMD
files.

`HybridDepth` is the estimator this project uses: when the observations fit the pinhole model
(Box_LS relative residual below 1e-6) Box_LS is exact and is returned; otherwise the network.

The shipped weights (models/weights/odmd_depth_net.safetensors, 2.7 MB) are an ensemble of three
networks trained with these commands (one torch thread, nice 19, on the shared 2-core CPU box:
18, 37 and 11 min) and then combined; picked on the ODMD validation sets: the three together beat
each member on all three perturbed sets (the pair b + e was 0.02 better on robot, 0.04 worse on
perturb_detection):
    OMP_NUM_THREADS=1 python -m models.depth_net --out /tmp/dn/b.safetensors --steps 12000 \
        --pool 300000 --seed 1 --checkpoint-every 2000 --refresh 2
    OMP_NUM_THREADS=1 python -m models.depth_net --out /tmp/dn/c.safetensors --steps 24000 --width 384 \
        --pool 300000 --seed 2 --checkpoint-every 4000 --refresh 3
    OMP_NUM_THREADS=1 python -m models.depth_net --out /tmp/dn/e.safetensors --steps 12000 \
        --pool 300000 --seed 4 --checkpoint-every 4000 --refresh 2
    python -m models.depth_net --ensemble /tmp/dn/b.safetensors /tmp/dn/c.safetensors \
        /tmp/dn/e.safetensors --out models/weights/odmd_depth_net.safetensors
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from drivers.atomic_file import write_atomic
from models.depth import (
    CannotEstimate,
    DepthEstimate,
    DepthResult,
    as_box_array,
    box_ls_system,
    check_observations,
    fill_missing_boxes,
    valid_box_mask,
)
from models.depth_fit import CX, CY, fit_boxes, fit_motion
from models.depth_synth import N_OBS, generate_mixture

DEFAULT_WEIGHTS = Path(__file__).resolve().parent / "weights" / "odmd_depth_net.safetensors"
RESIDUAL_EXACT = 1e-6


def box_ls_batch(boxes: np.ndarray, dz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Box_LS for (N,n,4) boxes and (N,n) dz at once: (depth (N,), relative residual (N,))."""
    a, b = box_ls_system(boxes[..., 2], boxes[..., 3], dz)
    q, r = np.linalg.qr(a)                                   # stacked QR: accurate, no normal equations
    with np.errstate(all="ignore"):
        x = np.linalg.solve(r + 1e-300 * np.eye(3), (q.transpose(0, 2, 1) @ b[..., None]))[..., 0]
    res = np.linalg.norm((a @ x[..., None])[..., 0] - b, axis=1) / (np.linalg.norm(b, axis=1) + 1e-12)
    return x[:, 0], res


N_PER_OBS = 11
N_GLOBAL = 20
N_FEATURES = N_PER_OBS * N_OBS + N_GLOBAL
# per-observation features that change sign in the horizontal mirror image: xc - cx and mx / s
MIRROR_COLUMNS = [i * N_PER_OBS + k for i in range(N_OBS) for k in (0, 4)]
BOX_NOISE = 0.001        # ODMD's detection noise (normalised box units): residual scale of the box fit
MOTION_NOISE = 0.01      # ODMD's motion noise (m): residual scale of the motion fit


def _geometry(boxes: np.ndarray, movement: np.ndarray) -> dict[str, np.ndarray]:
    """The pinhole fits (models/depth_fit.py) every feature is built from, batched."""
    z_ls, res_ls = box_ls_batch(boxes, movement[..., 2])
    t_mot, r_mot = fit_motion(boxes, movement)
    t_rob, r_rob = fit_boxes(boxes, movement, iters=6, robust=2 * BOX_NOISE)
    t_box, _ = fit_boxes(boxes, movement, iters=3)
    bx = boxes.copy()
    bx[..., 1] = CY                      # sizes and horizontal centres only (vertical centre ignored)
    t_bx, _ = fit_boxes(bx, movement, iters=6, robust=2 * BOX_NOISE)
    zs = np.stack([z_ls, t_mot[:, 0], t_rob[:, 0], t_box[:, 0], t_bx[:, 0]], axis=1)
    z_ref = np.clip(np.median(zs[:, [1, 2, 4]], axis=1), 0.08, 2.5)
    return {"zs": zs, "z_ref": z_ref, "res_ls": res_ls, "t_mot": t_mot, "r_mot": r_mot,
            "t_rob": t_rob, "r_rob": r_rob}


def features(boxes: np.ndarray, movement: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(features (N, N_FEATURES) float32, reference depth z_ref (N,)) from (N,10,4) filled boxes
    and (N,10,3) movements. The network predicts log(z / z_ref); z_ref is the median of three
    pinhole fits, so an untrained (zero) output is already a good estimator. Lengths are divided
    by the total camera motion s (as DBox does): the geometry is the same at every scale."""
    g = _geometry(boxes, movement)
    w = np.clip(boxes[..., 2], 1e-4, None)
    h = np.clip(boxes[..., 3], 1e-4, None)
    s = np.clip(np.linalg.norm(movement[:, 0], axis=1), 0.02, None)
    per_obs = [boxes[..., 0] - CX, boxes[..., 1] - CY, np.log(w / w[:, -1:]), np.log(h / h[:, -1:]),
               movement[..., 0] / s[:, None], movement[..., 1] / s[:, None], movement[..., 2] / s[:, None],
               np.log1p(g["r_rob"] / BOX_NOISE), np.log1p(g["r_mot"] / MOTION_NOISE),
               np.log(w), np.log(h)]
    z_ref = g["z_ref"]
    rel = np.clip(np.log(np.clip(g["zs"], 1e-3, None) / z_ref[:, None]), -2.0, 2.0)
    ratio = w / h
    spread = ratio.std(1) / ratio.mean(1)
    glob = [np.log(s), np.log(z_ref), np.log(z_ref / s), *rel.T, *(g["zs"] <= 0).T.astype(float),
            np.log10(g["res_ls"] + 1e-12), np.log10(spread + 1e-12),
            np.log(g["r_rob"].mean(1) / BOX_NOISE + 1e-6), np.log(g["r_mot"].mean(1) / MOTION_NOISE + 1e-6),
            np.log(np.clip(g["t_mot"][:, 3:5], 1e-3, None)).T[0], np.log(np.clip(g["t_rob"][:, 3:5], 1e-3, None)).T[0],
            np.log(np.clip(g["t_rob"][:, 4], 1e-3, None))]
    f = np.concatenate([np.stack(per_obs, -1).reshape(len(w), -1), np.stack(glob, -1)], axis=1)
    return np.nan_to_num(f, nan=0.0, posinf=10.0, neginf=-10.0).astype(np.float32), z_ref


class DepthNet(nn.Module):
    """MLP: features -> log(z / z_ref); the last layer starts at zero (output = z_ref)."""

    def __init__(self, width: int = 256) -> None:
        super().__init__()
        self.body = nn.Sequential(nn.Linear(N_FEATURES, width), nn.GELU(), nn.Linear(width, width), nn.GELU(),
                                  nn.Linear(width, width), nn.GELU(), nn.Linear(width, 1))
        nn.init.zeros_(self.body[-1].weight)
        nn.init.zeros_(self.body[-1].bias)
        self.register_buffer("mean", torch.zeros(N_FEATURES))
        self.register_buffer("std", torch.ones(N_FEATURES))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body((x - self.mean) / self.std)[:, 0].clamp(-3.0, 3.0)


def checked_movement_input(boxes, movement, who: str):
    """(boxes (n,4), movement (n,3)) as arrays, or the CannotEstimate that says why `who` cannot use them."""
    boxes, movement = as_box_array(boxes), np.asarray(movement, dtype=float)
    if movement.ndim != 2 or movement.shape[1] != 3:
        return CannotEstimate(f"{who} needs 3-D camera movement (n, 3), got {movement.shape}")
    return check_observations(boxes, movement[:, 2]) or (boxes, movement)


def resample_to_n(boxes: np.ndarray, movement: np.ndarray, n: int = N_OBS) -> tuple[np.ndarray, np.ndarray]:
    """Pick n observations evenly over the sequence (always the last) so any length fits the net."""
    idx = np.round(np.linspace(0, len(boxes) - 1, n)).astype(int)
    return boxes[idx], movement[idx]


class LearnedDepth:
    """The trained DepthNet(s) as a depth method: (boxes (n,4), movement (n,3)) -> DepthResult.

    Boxes are ODMD-normalised [xc, yc, w, h] (pixels / (640, 480)) of the HSR hand camera
    (fx = fy = 205.5 px), the geometry it was trained on; movement as in models/depth.py (+z
    toward the object, last row zero). A weights file holds one network, or several (keys
    "net0.", "net1.", ...: an ensemble written by `ensemble()`) whose log corrections are averaged."""

    name = "depth_net"

    def __init__(self, weights: str | Path = DEFAULT_WEIGHTS) -> None:
        from safetensors.torch import load_file
        path = Path(weights)
        if not path.exists():
            raise FileNotFoundError(f"depth network weights not found: {path} (train: python -m models.depth_net)")
        state = load_file(str(path))
        members = sorted({k.split(".", 1)[0] for k in state if k.startswith("net")}) or [""]
        self.nets = []
        for m in members:
            prefix = f"{m}." if m else ""
            sub = {k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)}
            net = DepthNet(sub["body.0.weight"].shape[0])
            net.load_state_dict(sub)
            self.nets.append(net.eval())

    def correction(self, x: np.ndarray) -> np.ndarray:
        """Mean log(z / z_ref) over the ensemble members for features x (N, N_FEATURES)."""
        with torch.no_grad():
            t = torch.from_numpy(x)
            return np.mean([net(t).numpy().astype(float) for net in self.nets], axis=0)

    def predict(self, boxes: np.ndarray, movement: np.ndarray) -> np.ndarray:
        """Depths (N,) for (N,10,4) boxes (missing filled) and (N,10,3) movements: the geometric
        mean over the sequence and its horizontal mirror image (x flipped about the principal point
        in the image and in the motion), which the pinhole geometry leaves unchanged; averaging
        reduces the network's variance. The fits are mirror-equivariant, so the mirror's features
        are the same features with the signed horizontal columns negated (no second fit)."""
        x, z_ref = features(boxes.astype(float), movement.astype(float))
        mirror = x.copy()
        mirror[:, MIRROR_COLUMNS] *= -1.0
        out = self.correction(np.concatenate([x, mirror]))
        return z_ref * np.exp(0.5 * (out[:len(x)] + out[len(x):]))

    def __call__(self, boxes, movement) -> DepthResult:
        checked = checked_movement_input(boxes, movement, "the network")
        if isinstance(checked, CannotEstimate):
            return checked
        boxes, movement = checked
        b, m = resample_to_n(fill_missing_boxes(boxes), movement)
        return DepthEstimate(float(self.predict(b[None], m[None])[0]), self.name, len(boxes))


def pinhole_fits_depth(boxes: np.ndarray, movement: np.ndarray) -> np.ndarray:
    """Depths (N,) for (N,n,4) filled boxes and (N,n,3) movements: the median of three whole-sequence
    pinhole fits (motion-space GLS, robust box-space, robust box-space on sizes and horizontal centres;
    models/depth_fit.py), the network's reference depth z_ref. No learned part."""
    return _geometry(boxes.astype(float), movement.astype(float))["z_ref"]


class PinholeFitsDepth:
    """The median of three pinhole fits (`pinhole_fits_depth`) as a depth method: classical, so
    nothing of it depends on a training distribution. A longer sequence is thinned evenly to
    `max_observations` (always keeping the last): the robust fit's leave-one-out start costs n^2
    rows, 34 ms at 80 observations, and the Depth task re-estimates on every frame."""

    name = "pinhole_fits"

    def __init__(self, max_observations: int = 30) -> None:
        self.max_observations = max_observations

    def predict(self, boxes: np.ndarray, movement: np.ndarray) -> np.ndarray:
        return pinhole_fits_depth(boxes, movement)

    def __call__(self, boxes, movement) -> DepthResult:
        checked = checked_movement_input(boxes, movement, "the fits")
        if isinstance(checked, CannotEstimate):
            return checked
        boxes, movement = checked
        b, m = fill_missing_boxes(boxes), movement
        if len(b) > self.max_observations:
            b, m = resample_to_n(b, m, self.max_observations)
        z = float(self.predict(b[None], m[None])[0])
        return DepthEstimate(z, self.name, int(valid_box_mask(boxes).sum()))


class HybridDepth:
    """Box_LS when the boxes fit the pinhole model exactly, else the learned network."""

    name = "hybrid_box_ls_net"

    def __init__(self, weights: str | Path = DEFAULT_WEIGHTS) -> None:
        self.net = LearnedDepth(weights)

    def predict(self, boxes: np.ndarray, movement: np.ndarray) -> np.ndarray:
        z_ls, res = box_ls_batch(boxes, movement[..., 2])
        return np.where(res < RESIDUAL_EXACT, z_ls, self.net.predict(boxes, movement))

    def __call__(self, boxes, movement) -> DepthResult:
        checked = checked_movement_input(boxes, movement, "the hybrid")
        if isinstance(checked, CannotEstimate):
            return checked
        boxes, movement = checked
        z, res = box_ls_batch(fill_missing_boxes(boxes)[None], movement[None, :, 2])
        if res[0] < RESIDUAL_EXACT and z[0] > 0:
            return DepthEstimate(float(z[0]), "box_ls", len(boxes))
        return self.net(boxes, movement)


def _save_atomic(state: dict, path: Path, meta: dict) -> None:
    from safetensors.torch import save_file
    tensors = {k: v.contiguous() for k, v in state.items()}
    write_atomic(path, lambda tmp: save_file(tensors, str(tmp), metadata={k: str(v) for k, v in meta.items()}))


def _pool(n: int, rng: np.random.Generator,
          weights: dict[str, float]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(features, z_ref, depth) tensors for n fresh generated sequences."""
    data = generate_mixture(int(n * 1.01) + 8, rng, weights)
    valid = (data.boxes[..., 2] > 0) & (data.boxes[..., 3] > 0)
    keep = np.flatnonzero(valid.sum(1) >= 2)[:n]             # noise can wipe out a tiny object's boxes
    boxes = np.stack([fill_missing_boxes(b) if not v.all() else b for b, v in zip(data.boxes[keep], valid[keep])])
    x, z_ref = features(boxes, data.camera_movement[keep])
    depth = data.depth[keep].astype(np.float32)
    return torch.from_numpy(x), torch.from_numpy(z_ref.astype(np.float32)), torch.from_numpy(depth)


MIXTURE = {"none": 0.05, "motion": 1.0, "detection": 1.3, "all": 0.5, "robot": 1.0}


def train(out: Path, steps: int, seed: int, batch: int = 1024, width: int = 256, lr: float = 2e-3,
          pool: int = 300_000, checkpoint_every: int = 0, init: Path | None = None, refresh: int = 2) -> dict:
    """Train on freshly generated ODMD-recipe data (MIXTURE of perturbations); save safetensors.

    One torch thread (the machine is shared with simulator runs). `refresh` times during the run a
    quarter of the pool is replaced by new sequences, so late steps see data the net has not fit."""
    torch.manual_seed(seed)
    torch.set_num_threads(1)
    rng = np.random.default_rng(seed)
    net = DepthNet(width)
    t0 = time.time()
    x, zr, z = _pool(pool, rng, MIXTURE)
    print(f"pool {pool} in {time.time() - t0:.0f} s", flush=True)
    net.mean.copy_(x.mean(0))
    net.std.copy_(x.std(0) + 1e-3)
    if init is not None:                       # continue from earlier weights (same width)
        from safetensors.torch import load_file
        net.load_state_dict(load_file(str(init)))
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=1e-5)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=steps, pct_start=0.05)
    every = max(1, steps // (refresh + 1)) if refresh else 0
    for step in range(steps):
        if every and step and step % every == 0:
            k = torch.randint(0, pool, (pool // 4,))
            x[k], zr[k], z[k] = _pool(pool // 4, rng, MIXTURE)
        i = torch.randint(0, pool, (batch,))
        pred = zr[i] * torch.exp(net(x[i]))
        loss = (torch.abs(pred - z[i]) / z[i]).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        if step % 250 == 0:
            print(f"step {step} loss {loss.item() * 100:.2f} % ({time.time() - t0:.0f} s)", flush=True)
        if checkpoint_every and step and step % checkpoint_every == 0:
            _save_atomic(net.state_dict(), out.with_name(out.stem + f".step{step}.safetensors"),
                         {"step": step, "seed": seed, "width": width})
    meta = {"steps": steps, "seed": seed, "batch": batch, "width": width, "lr": lr, "pool": pool,
            "init": str(init) if init else "", "mixture": json.dumps(MIXTURE), "refresh": refresh,
            "train_seconds": round(time.time() - t0, 1)}
    _save_atomic(net.state_dict(), out, meta)
    return meta


def ensemble(members: list[Path], out: Path) -> dict:
    """Write one weights file holding the member networks (keys "net<i>.") for LearnedDepth."""
    from safetensors import safe_open
    from safetensors.torch import load_file
    state, meta, i = {}, {"members": json.dumps([str(m) for m in members])}, 0
    for m in members:
        sub = load_file(str(m))
        with safe_open(str(m), "pt") as f:
            info = json.dumps(f.metadata() or {})
        groups = sorted({k.split(".", 1)[0] for k in sub if k.startswith("net")}) or [""]
        for g in groups:                      # a member that is itself an ensemble is flattened
            prefix = f"{g}." if g else ""
            state.update({f"net{i}.{k[len(prefix):]}": v for k, v in sub.items() if k.startswith(prefix)})
            meta[f"net{i}"] = info
            i += 1
    _save_atomic(state, out, meta)
    return meta


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="train the ODMD-recipe depth network")
    p.add_argument("--out", type=Path, default=DEFAULT_WEIGHTS)
    p.add_argument("--steps", type=int, default=6000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--width", type=int, default=256)
    p.add_argument("--pool", type=int, default=300_000)
    p.add_argument("--batch", type=int, default=1024)
    p.add_argument("--lr", type=float, default=2e-3)
    p.add_argument("--checkpoint-every", type=int, default=0, help="also save every N steps (step-suffixed files)")
    p.add_argument("--init", type=Path, default=None, help="start from these weights (same --width)")
    p.add_argument("--refresh", type=int, default=2, help="times a quarter of the pool is regenerated")
    p.add_argument("--ensemble", type=Path, nargs="+", default=None,
                   help="instead of training: combine these trained weights files into --out")
    a = p.parse_args(argv)
    if a.ensemble:
        print(json.dumps(ensemble(a.ensemble, a.out)))
        return 0
    print(json.dumps(train(a.out, a.steps, a.seed, batch=a.batch, width=a.width, lr=a.lr, pool=a.pool,
                           checkpoint_every=a.checkpoint_every, init=a.init,
                           refresh=a.refresh)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
