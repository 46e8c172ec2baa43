"""The few-shot detector D: frozen ImageNet EfficientNet-Lite0 + two-stage (Faster R-CNN style) heads.

Why this shape: on a 2-core CPU a full fine-tune costs seconds per step. With the backbone frozen,
each augmented training image goes through it once; its maps and the pooled features of its
training RoIs are cached, and fine-tuning trains only a small RPN and an MLP box classifier on
them (models/heads.py). Each fit starts again from the base model (ImageNet backbone, fresh
heads), as the paper fine-tunes from the base model per update.
"""
from __future__ import annotations

import logging
import math
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from models import augment
from models.backbone import FrozenBackbone
from models.coco import ExampleSet, load_examples, read_rgb
from models.heads import (
    BoxClassifier,
    HeadConfig,
    Postprocess,
    ProposalNet,
    label_rois,
    pool_roi_features,
    refine_boxes,
    sample_training_rois,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Detection:
    """One detected object: box (x1, y1, x2, y2) in pixels of the input image."""

    box: tuple[float, float, float, float]
    label: str
    score: float

    @property
    def center(self) -> tuple[float, float]:
        return (0.5 * (self.box[0] + self.box[2]), 0.5 * (self.box[1] + self.box[3]))


@dataclass(frozen=True)
class FitConfig:
    """Recipe of one fine-tuning update (chosen on tfod_dev.json: docs/experiments/tfod-detector.md)."""

    samples: int = 128                     # augmented training images (one backbone pass each)
    recent_images: int = 4                 # the newest images of E (highest ids) are each drawn at least ...
    recent_views: int = 0                  # ... this many times, so a big store does not dilute a new example (0 = off)
    rpn_iterations: int = 300              # proposal-net steps over the cached maps
    iterations: int = 600                  # box-classifier steps over the cached RoI features
    rpn_batch: int = 4
    roi_batch: int = 512
    fg_fraction: float = 0.25
    lr: float = 0.01
    cls_lr: float = 0.02
    warmup: int = 30
    weight_decay: float = 1e-4
    copy_paste_p: float = 0.7
    paste_max: int = 4
    paste_scale: tuple[float, float] = (0.6, 1.8)
    paste_size_p: float = 0.5              # this share of pastes sized by paste_size_px instead (augment.paste_scale),
                                           # the hand camera's object sizes (bench store-transfer; tfod-detector.md)
    paste_size_px: tuple[float, float] = (10.0, 160.0)
    zoom_p: float = 0.5
    max_zoom: float = 2.0
    colour_p: float = 0.8
    blur_p: float = 0.2
    rois_per_gt: int = 10
    background_rois: int = 40
    proposal_rois: int = 48                # + this many of the trained RPN's proposals per image
    seed: int = 0
    threads: int = 1                       # torch (and backbone) threads while fitting; inference keeps its own

    @classmethod
    def fast(cls, **kw) -> FitConfig:
        """Cheap recipe for tests and CI-sized missions: learns one object from 1-3 images in ~30 s."""
        return cls(**{"samples": 32, "rpn_iterations": 120, "iterations": 300, "roi_batch": 256, "cls_lr": 0.05,
                      **kw})


class FitCancelled(RuntimeError):
    """fit() stopped on its cancel event; the detector kept its previous model."""


@dataclass
class FitReport:
    classes: tuple[str, ...]
    images: int
    boxes: int
    samples: int
    iterations: int
    seconds: float
    rpn_losses: list[float] = field(default_factory=list)
    losses: list[float] = field(default_factory=list)


class FewShotDetector:
    """Detector over a growing class list. With no classes (nothing annotated yet) it predicts nothing.

    >>> det = FewShotDetector()                     # from nothing
    >>> det.fit("E.json", image_root="store/")       # or a COCO dict
    >>> det.predict(rgb)                              # [Detection(box, label, score), ...]
    """

    def __init__(self, classes: tuple[str, ...] | list[str] = (), *, confidence: float = 0.9,
                 arch: HeadConfig | None = None, backbone: FrozenBackbone | None = None) -> None:
        self.arch = arch or HeadConfig()
        self.confidence = float(confidence)
        self.classes: tuple[str, ...] = tuple(classes)
        self.backbone = backbone or _shared_backbone()
        self.proposer: ProposalNet | None = None
        self.classifier: BoxClassifier | None = None
        self.examples_digest: str = ""
        self.image_ids: list[int] = []
        self.post = Postprocess(detections=100)
        if self.classes:
            self._new_heads(len(self.classes))

    def _new_heads(self, n: int) -> None:
        self.proposer = ProposalNet(self.arch).eval()
        self.classifier = BoxClassifier(n, self.arch).eval()

    @property
    def ready(self) -> bool:
        return bool(self.classes) and self.proposer is not None and self.classifier is not None

    # -- inference -------------------------------------------------------------------------
    def scale_for(self, height: int, width: int) -> float:
        return self.arch.input_long / max(height, width)

    def predict(self, image: np.ndarray, threshold: float | None = None) -> list[Detection]:
        """Detections with score >= threshold (default: the configured confidence), best first."""
        _check_image(image)
        if not self.ready:
            return []
        thr = self.confidence if threshold is None else float(threshold)
        s = self.scale_for(*image.shape[:2])
        small = augment.resize(augment.Sample(image, np.zeros((0, 4), np.float32), np.zeros(0, np.int64)), s).image
        size = small.shape[:2]
        self.proposer.eval()
        self.classifier.eval()
        with torch.inference_mode():
            feats = self.backbone(FrozenBackbone.to_tensor(small))
            proposals = self.proposer(feats, size)[0]
            logits, deltas, proposals = refine_boxes(self.classifier, feats, proposals, size,
                                                      self.arch.refine_steps, self.arch.refine_top)
            boxes, scores, labels = self.post.run(logits, deltas, [proposals], size)
        out = []
        for box, label, score in zip((boxes / s).tolist(), labels.tolist(), scores.tolist()):
            if score >= thr:
                out.append(Detection(tuple(float(v) for v in box), self.classes[label - 1], float(score)))
        return out

    # -- fine-tuning -----------------------------------------------------------------------
    def fit(self, examples: dict | str | Path | ExampleSet, image_root: str | Path | None = None, *,
            config: FitConfig | None = None, progress: Callable[[float], None] | None = None,
            cancel: threading.Event | None = None, show_progress: bool = True) -> FitReport:
        """Fine-tune from the base model on E (COCO dict or file; images under `image_root`).
        Classes become E's categories. On cancel (event or KeyboardInterrupt) the previous model
        is kept and FitCancelled / KeyboardInterrupt propagates."""
        cfg = config or FitConfig()
        es = examples if isinstance(examples, ExampleSet) else load_examples(examples, image_root)
        t0 = time.perf_counter()
        if not es.classes or es.n_boxes == 0:
            log.warning("fit: %s has no annotated boxes; the detector predicts nothing", es.source)
            self.classes, self.proposer, self.classifier = es.classes, None, None
            self.examples_digest, self.image_ids = es.digest, es.image_ids
            return FitReport(es.classes, len(es.examples), 0, 0, 0, time.perf_counter() - t0)

        from tqdm import tqdm

        total = cfg.samples + cfg.rpn_iterations + cfg.iterations
        # a bar on a terminal; redirected to a file, one line when the fit starts and one when it ends
        on_terminal = show_progress and sys.stderr.isatty()
        bar = tqdm(total=total, desc="fit detector", unit="step", disable=not on_terminal, leave=False)
        if show_progress and not on_terminal:
            log.info("fit detector: %d steps on %d images (%d boxes, %d classes)", total, len(es.examples),
                     es.n_boxes, len(es.classes))
        done = [0]

        def tick() -> None:
            if cancel is not None and cancel.is_set():
                raise FitCancelled("fit cancelled; the detector keeps its previous model")
            done[0] += 1
            bar.update(1)
            if progress is not None:
                progress(done[0] / total)

        previous_threads = torch.get_num_threads()
        torch.set_num_threads(cfg.threads)
        try:
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(cfg.seed)
                maps, rois = self._cache(es, cfg, tick)
                proposer, rpn_losses = self._train_proposer(maps, cfg, tick)
                if cfg.proposal_rois:
                    rois = self._add_proposal_rois(proposer, maps, rois, cfg)
                classifier, losses = self._train_classifier(len(es.classes), rois, cfg, tick)
        finally:
            torch.set_num_threads(previous_threads)
            bar.close()
        if show_progress and not on_terminal:
            log.info("fit detector: done in %.1f s", time.perf_counter() - t0)
        self.classes, self.proposer, self.classifier = es.classes, proposer.eval(), classifier.eval()
        self.examples_digest, self.image_ids = es.digest, es.image_ids
        return FitReport(es.classes, len(es.examples), es.n_boxes, cfg.samples, cfg.iterations,
                         time.perf_counter() - t0, rpn_losses, losses)

    def _augmented(self, es: ExampleSet, cfg: FitConfig, rng: np.random.Generator):
        """Yield `cfg.samples` augmented images at network input scale (see models/augment.py), each
        with its source image's known-class mask (known_classes)."""
        index = {c: i + 1 for i, c in enumerate(es.classes)}
        base, known, crops = [], [], {}
        for ex in es.examples:
            img = read_rgb(ex.path, ex.width, ex.height)
            labels = np.array([index[n] for n in ex.labels], np.int64)
            base.append(augment.Sample(img, ex.boxes.copy(), labels))
            known.append(known_classes(ex, es.classes))
            for box, lab in zip(ex.boxes, labels):
                x1, y1, x2, y2 = (int(round(v)) for v in box)
                if x2 - x1 >= 4 and y2 - y1 >= 4:
                    crops.setdefault(int(lab), []).append((img[y1:y2, x1:x2].copy(), int(lab)))
        by_class = [crops[c] for c in sorted(crops)]
        for j in sample_order(es.image_ids, cfg.samples, rng, cfg.recent_images, cfg.recent_views):
            s = base[j]
            if by_class and rng.random() < cfg.copy_paste_p:
                pool = []
                for _ in range(int(rng.integers(1, cfg.paste_max + 1))):
                    group = by_class[int(rng.integers(len(by_class)))]   # class-balanced
                    pool.append(group[int(rng.integers(len(group)))])
                size_px = cfg.paste_size_px if cfg.paste_size_p and rng.random() < cfg.paste_size_p else None
                s = augment.copy_paste(s, pool, rng, len(pool), scale_range=cfg.paste_scale, size_px=size_px)
            if rng.random() < cfg.zoom_p:
                s = augment.zoom(s, rng, cfg.max_zoom)
            s = augment.dihedral(s, int(rng.integers(4)), bool(rng.integers(2)))
            if rng.random() < cfg.colour_p:
                s.image = augment.colour_jitter(s.image, rng)
            if rng.random() < cfg.blur_p:
                s.image = augment.blur(s.image, rng)
            s = augment.resize(s, self.scale_for(*s.image.shape[:2]))
            keep = ((s.boxes[:, 2] - s.boxes[:, 0]) >= 2) & ((s.boxes[:, 3] - s.boxes[:, 1]) >= 2)
            yield augment.Sample(s.image, s.boxes[keep], s.labels[keep]), known[j]

    def _cache(self, es: ExampleSet, cfg: FitConfig, tick):
        """One backbone pass per augmented image: keep its stride-16/32 maps (for the proposal net)
        and the pooled features of its training RoIs (for the box classifier)."""
        rng = np.random.default_rng(cfg.seed)
        maps: dict[tuple[int, int], list] = {}
        xs, ys, ts, ms = [], [], [], []
        for s, known in self._augmented(es, cfg, rng):
            feats = self.backbone(FrozenBackbone.to_tensor(s.image))
            gt_boxes, gt_labels = torch.from_numpy(s.boxes).reshape(-1, 4), torch.from_numpy(s.labels)
            maps.setdefault(tuple(s.image.shape[:2]), []).append(
                ([f[0].half() for f in feats], {"boxes": gt_boxes, "labels": torch.ones_like(gt_labels)}, gt_labels,
                 known))
            rois = torch.from_numpy(sample_training_rois(s.boxes, s.image.shape[:2], rng, cfg.rois_per_gt,
                                                         cfg.background_rois))
            labels, targets = label_rois(rois, gt_boxes, gt_labels)
            xs.append(pool_roi_features(feats, [rois], self.arch.roi_sampling).half())
            ys.append(labels)
            ts.append(targets)
            ms.append(unknown_logits(labels, known))
            tick()
        return maps, (torch.cat(xs), torch.cat(ys), torch.cat(ts), torch.cat(ms))

    def _train_proposer(self, maps: dict, cfg: FitConfig, tick):
        rng = np.random.default_rng(cfg.seed + 1)
        net = ProposalNet(self.arch).train()
        opt = torch.optim.SGD(net.parameters(), lr=cfg.lr, momentum=0.9, weight_decay=cfg.weight_decay)
        sizes = sorted(maps)
        weights = np.array([len(maps[k]) for k in sizes], float)
        losses = []
        for it in range(cfg.rpn_iterations):
            opt.param_groups[0]["lr"] = _cosine_lr(it, cfg.rpn_iterations, cfg.lr, cfg.warmup)
            size = sizes[int(rng.choice(len(sizes), p=weights / weights.sum()))]
            bucket = maps[size]
            pick = rng.choice(len(bucket), size=min(cfg.rpn_batch, len(bucket)), replace=False)
            feats = [None] + [torch.stack([bucket[j][0][lvl] for j in pick]).float() for lvl in (1, 2)]
            loss = sum(net(feats, size, [bucket[j][1] for j in pick]).values())
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            losses.append(float(loss.detach()))
            tick()
        return net, losses

    def _add_proposal_rois(self, proposer: ProposalNet, maps: dict, rois, cfg: FitConfig):
        """Add the trained proposal net's own top proposals on every cached image to the box
        classifier's training RoIs, so it learns on the boxes it will be shown at inference."""
        xs, ys, ts, ms = ([r] for r in rois)
        proposer.eval()
        with torch.inference_mode():
            for size, bucket in maps.items():
                for feats, target, gt_labels, known in bucket:
                    f = [m[None].float() for m in feats]
                    props = proposer(f, size)[0][: cfg.proposal_rois]
                    labels, targets = label_rois(props, target["boxes"], gt_labels)
                    xs.append(pool_roi_features(f, [props], self.arch.roi_sampling).half())
                    ys.append(labels)
                    ts.append(targets)
                    ms.append(unknown_logits(labels, known))
        return torch.cat(xs), torch.cat(ys), torch.cat(ts), torch.cat(ms)

    def _train_classifier(self, num_classes: int, rois, cfg: FitConfig, tick):
        x, y, t, unknown = rois
        rng = np.random.default_rng(cfg.seed + 2)
        net = BoxClassifier(num_classes, self.arch).train()
        opt = torch.optim.SGD(net.parameters(), lr=cfg.cls_lr, momentum=0.9, weight_decay=cfg.weight_decay)
        fg = np.flatnonzero(y.numpy() > 0)
        bg = np.flatnonzero(y.numpy() == 0)
        n_fg = min(len(fg), int(cfg.roi_batch * cfg.fg_fraction))
        losses = []
        for it in range(cfg.iterations):
            opt.param_groups[0]["lr"] = _cosine_lr(it, cfg.iterations, cfg.cls_lr, cfg.warmup)
            idx = np.concatenate([rng.choice(fg, n_fg, replace=False) if n_fg else fg[:0],
                                  rng.choice(bg, min(len(bg), cfg.roi_batch - n_fg), replace=False)])
            idx = torch.from_numpy(idx)
            logits, deltas = net(x[idx].float())
            yy, tt = y[idx], t[idx]
            loss = F.cross_entropy(logits.masked_fill(unknown[idx], float("-inf")), yy)
            pos = yy > 0
            if pos.any():
                loss = loss + F.smooth_l1_loss(deltas[pos], tt[pos], beta=1 / 9, reduction="sum") / len(idx)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            losses.append(float(loss.detach()))
            tick()
        return net, losses


def sample_order(image_ids: list[int], samples: int, rng: np.random.Generator, recent_images: int = 0,
                 recent_views: int = 0) -> list[int]:
    """Which example each of `samples` augmented images comes from: each image once before any twice.
    When that would draw each image fewer than `recent_views` times, the newest `recent_images` images
    (highest ids: the last failures' views) are drawn `recent_views` times each and the others share
    the remaining samples, so a new example is not lost in a big store
    (docs/experiments/2026-12-24-prior-dilution.md)."""
    n = len(image_ids)

    def cycle(pool: np.ndarray, count: int) -> list[int]:
        order = rng.permutation(pool)
        return [int(order[i % len(order)]) for i in range(count)]

    if recent_views <= 0 or n <= recent_images or samples >= n * recent_views:
        return cycle(np.arange(n), samples)
    by_age = np.argsort(np.asarray(image_ids), kind="stable")
    k = min(samples, recent_images * recent_views)
    return cycle(by_age[-recent_images:], k) + cycle(by_age[:-recent_images], samples - k)


def known_classes(example, classes: tuple[str, ...]) -> np.ndarray:
    """(C + 1,) bool over [background, *classes]: the classes whose every instance is boxed in the
    example (all of them for plain COCO); background is always known."""
    if example.known is None:
        return np.ones(len(classes) + 1, bool)
    return np.array([True] + [c in example.known for c in classes])


def unknown_logits(roi_labels: torch.Tensor, known: np.ndarray) -> torch.Tensor:
    """(R, C + 1) bool: the logits a RoI's loss leaves out. A background RoI of an image not
    annotated for class c may lie on an unboxed c (the bin in a Servo image), so its softmax runs
    over background and the image's known classes only, and it teaches nothing about c. A RoI on a
    box keeps every class: it is that box's class and no other."""
    unknown = torch.from_numpy(~known)[None].expand(len(roi_labels), -1)
    return unknown & (roi_labels == 0)[:, None]


def _cosine_lr(it: int, total: int, lr: float, warmup: int) -> float:
    """Linear warm-up, then cosine decay to zero."""
    if it < warmup:
        return lr * (0.1 + 0.9 * it / warmup)
    t = (it - warmup) / max(1, total - warmup)
    return lr * 0.5 * (1 + math.cos(math.pi * t))


def _check_image(image) -> None:
    if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        desc = f"{image.dtype} {image.shape}" if isinstance(image, np.ndarray) else type(image).__name__
        raise ValueError(f"predict: expected an HxWx3 uint8 RGB image, got {desc}")


_BACKBONE: FrozenBackbone | None = None
_BACKBONE_LOCK = threading.Lock()


def _shared_backbone() -> FrozenBackbone:
    """One frozen backbone per process: every detector (and every reloaded checkpoint) shares it."""
    global _BACKBONE
    with _BACKBONE_LOCK:
        if _BACKBONE is None:
            _BACKBONE = FrozenBackbone()
        return _BACKBONE


def detector_from(cfg_detector) -> FewShotDetector:
    """A detector with no classes yet, shaped by the `detector` section of config.yaml."""
    return FewShotDetector(confidence=cfg_detector.confidence,
                           arch=HeadConfig(input_long=getattr(cfg_detector, "input_long", HeadConfig.input_long)))


def fit_config_from(cfg_detector, **overrides) -> FitConfig:
    """FitConfig from the `detector` section of config.yaml (fields that exist there)."""
    kw = {}
    for name in ("samples", "rpn_iterations", "iterations", "seed", "recent_images", "recent_views"):
        if hasattr(cfg_detector, name):
            kw[name] = getattr(cfg_detector, name)
    if hasattr(cfg_detector, "fit_threads"):
        kw["threads"] = cfg_detector.fit_threads
    return replace(FitConfig(**kw), **overrides)


__all__ = ["Detection", "FewShotDetector", "FitCancelled", "FitConfig", "FitReport", "HeadConfig", "detector_from",
           "fit_config_from", "sample_order"]
