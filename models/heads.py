"""Detection heads over the frozen backbone, built so that fine-tuning is cheap on a CPU.

Two parts, trained separately on cached backbone maps:
- `ProposalNet`: a small stride-16 neck (stride-16 and upsampled stride-32 maps fused by a 1x1
  conv, one 3x3 conv) feeding torchvision's RPN (class-agnostic objectness + box deltas).
- `BoxClassifier`: an MLP over RoI-aligned *frozen* backbone features (strides 8, 16, 32 pooled
  and concatenated) giving class scores and one class-agnostic box refinement. Because its input
  does not depend on anything trained, the RoI features of the training boxes are pooled once and
  cached; training it is a few hundred MLP steps.
At inference the RPN's proposals are pooled and classified the same way, and torchvision's
RoIHeads post-processing (per-class NMS, score threshold) turns them into detections.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torchvision.models.detection import _utils as det_utils
from torchvision.models.detection.anchor_utils import AnchorGenerator
from torchvision.models.detection.image_list import ImageList
from torchvision.models.detection.roi_heads import RoIHeads
from torchvision.models.detection.rpn import RegionProposalNetwork, RPNHead
from torchvision.ops import box_iou, roi_align

from models.backbone import FrozenBackbone

# RoIAlign output size per backbone level (strides 8, 16, 32)
POOL_SIZES = (4, 5, 3)
BOX_CODER_WEIGHTS = (10.0, 10.0, 5.0, 5.0)


@dataclass(frozen=True)
class HeadConfig:
    """Architecture of the trainable part; stored in every checkpoint so it reloads identically."""

    input_long: int = 320                  # long image side fed to the network (640x480 -> 320x240)
    neck_channels: int = 64
    anchor_sizes: tuple[int, ...] = (16, 32, 64, 128, 256)   # at network input scale, on the stride-16 map
    aspect_ratios: tuple[float, ...] = (0.5, 1.0, 2.0)
    hidden: int = 256                      # box classifier MLP width
    proposals: int = 300                   # RPN proposals kept per image at inference (a few-shot RPN ranks a
                                           # small object low: 123rd for a 26 px brick in a mission view)
    dropout: float = 0.3
    refine_steps: int = 2                  # inference: re-pool, re-classify at the regressed boxes this many times ...
    refine_top: int = 50                   # ... for the proposals with the highest object score after the first pass
    roi_sampling: int = 2                  # RoIAlign samples per bin side (1 pools 2.4x faster, but an unboxed
                                           # view then taught less: docs/experiments/2026-12-17-speed.md)


def roi_feature_dim() -> int:
    return sum(c * p * p for c, p in zip(FrozenBackbone.channels, POOL_SIZES))


def pool_roi_features(feats: list[torch.Tensor], boxes: list[torch.Tensor], sampling: int) -> torch.Tensor:
    """RoIAlign every box (network-input pixels, one tensor per image) on the three frozen maps,
    `sampling` x `sampling` points per bin, and concatenate: (sum boxes, roi_feature_dim())."""
    out = []
    for f, stride, size in zip(feats, FrozenBackbone.strides, POOL_SIZES):
        pooled = roi_align(f, boxes, output_size=size, spatial_scale=1.0 / stride, sampling_ratio=sampling,
                           aligned=True)
        out.append(pooled.flatten(1))
    return torch.cat(out, dim=1)


class _Neck(nn.Module):
    def __init__(self, c: int) -> None:
        super().__init__()
        c16, c32 = FrozenBackbone.channels[1], FrozenBackbone.channels[2]
        self.lateral = nn.Conv2d(c16 + c32, c, 1)
        self.smooth = nn.Conv2d(c, c, 3, padding=1)

    def forward(self, feats: list[torch.Tensor]) -> torch.Tensor:
        f16, f32 = feats[1], feats[2]
        up = F.interpolate(f32, size=f16.shape[-2:], mode="nearest")
        return F.relu(self.smooth(F.relu(self.lateral(torch.cat([f16, up], 1)))))


class ProposalNet(nn.Module):
    """Class-agnostic region proposals from the frozen maps (torchvision RPN on a stride-16 neck)."""

    def __init__(self, arch: HeadConfig) -> None:
        super().__init__()
        self.neck = _Neck(arch.neck_channels)
        anchors = AnchorGenerator(sizes=(tuple(arch.anchor_sizes),), aspect_ratios=(tuple(arch.aspect_ratios),))
        n_anchors = len(arch.anchor_sizes) * len(arch.aspect_ratios)
        self.rpn = RegionProposalNetwork(
            anchors, RPNHead(arch.neck_channels, n_anchors, conv_depth=0), fg_iou_thresh=0.7, bg_iou_thresh=0.3,
            batch_size_per_image=256, positive_fraction=0.5,
            pre_nms_top_n=dict(training=600, testing=600),
            post_nms_top_n=dict(training=arch.proposals, testing=arch.proposals), nms_thresh=0.7)

    def forward(self, feats: list[torch.Tensor], image_size: tuple[int, int], targets=None):
        """Training: RPN loss dict. Eval: list of (P, 4) proposal boxes at network input scale."""
        x = {"0": self.neck(feats)}
        b = feats[1].shape[0]
        images = ImageList(torch.zeros(1).expand(b, 3, *image_size), [tuple(image_size)] * b)
        proposals, losses = self.rpn(images, x, targets)
        return losses if self.training else proposals


class BoxClassifier(nn.Module):
    """MLP: pooled RoI features -> (class logits incl. background at 0, class-agnostic box deltas)."""

    def __init__(self, num_classes: int, arch: HeadConfig) -> None:
        super().__init__()
        self.num_classes = num_classes
        self.roi_sampling = arch.roi_sampling      # how its input features are pooled (pool_roi_features)
        self.mlp = nn.Sequential(
            nn.Linear(roi_feature_dim(), arch.hidden), nn.ReLU(), nn.Dropout(arch.dropout),
            nn.Linear(arch.hidden, arch.hidden), nn.ReLU())
        self.cls_score = nn.Linear(arch.hidden, num_classes + 1)
        self.bbox_pred = nn.Linear(arch.hidden, 4)
        nn.init.normal_(self.bbox_pred.weight, std=0.001)
        nn.init.zeros_(self.bbox_pred.bias)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.mlp(x / 3.0)                  # ReLU6 activations: bring them to ~unit scale
        return self.cls_score(h), self.bbox_pred(h)


class Postprocess(RoIHeads):
    """torchvision's Fast R-CNN post-processing only (box decoding, per-class NMS, score cut)."""

    def __init__(self, score_thresh: float = 0.01, nms_thresh: float = 0.5, detections: int = 100) -> None:
        super().__init__(None, None, None, 0.5, 0.5, 512, 0.25, BOX_CODER_WEIGHTS, score_thresh, nms_thresh,
                         detections)

    def run(self, logits, deltas, proposals, image_size):
        tiled = deltas.repeat(1, logits.shape[1])   # the shared box delta applies to every class
        boxes, scores, labels = self.postprocess_detections(logits, tiled, proposals, [tuple(image_size)])
        return boxes[0], scores[0], labels[0]


BOX_CODER = det_utils.BoxCoder(BOX_CODER_WEIGHTS)


def refine_boxes(classifier: BoxClassifier, feats: list[torch.Tensor], boxes: torch.Tensor,
                 image_size: tuple[int, int], steps: int, top: int | None = None):
    """Iterative box regression: classify `boxes`, keep the `top` most object-like, move them by the
    predicted deltas, classify again, `steps` times. Returns (logits, deltas, the boxes they belong to).

    Why: on 20-40 px objects the stride-16 proposals overlap the object by IoU 0.5-0.6 only, where
    the classifier (which scores its own ground-truth box at 0.95-1.00) stays below the 0.9 cut."""
    h, w = image_size
    logits, deltas = classifier(pool_roi_features(feats, [boxes], classifier.roi_sampling))
    if steps and top is not None and len(boxes) > top:
        keep = logits.softmax(1)[:, 1:].max(1).values.topk(top).indices
        logits, deltas, boxes = logits[keep], deltas[keep], boxes[keep]
    for _ in range(steps):
        boxes = BOX_CODER.decode_single(deltas, boxes)
        boxes = torch.stack([boxes[:, 0].clamp(0, w), boxes[:, 1].clamp(0, h),
                             boxes[:, 2].clamp(0, w), boxes[:, 3].clamp(0, h)], dim=1)
        logits, deltas = classifier(pool_roi_features(feats, [boxes], classifier.roi_sampling))
    return logits, deltas, boxes


def sample_training_rois(gt: np.ndarray, image_size: tuple[int, int], rng: np.random.Generator,
                         per_gt: int = 10, background: int = 40) -> np.ndarray:
    """Boxes the box classifier learns from, in the mix RPN proposals come in: jittered copies of
    each ground-truth box (most with IoU >= 0.5, some near misses) and random background boxes."""
    h, w = image_size
    rois = []
    for x1, y1, x2, y2 in gt:
        bw, bh = x2 - x1, y2 - y1
        n = per_gt
        sig = np.where(np.arange(n) < int(0.7 * n), 0.12, 0.35)[:, None]
        d = rng.normal(0, 1, (n, 4)) * sig
        cx = (x1 + x2) / 2 + d[:, 0] * bw
        cy = (y1 + y2) / 2 + d[:, 1] * bh
        nw, nh = bw * np.exp(d[:, 2]), bh * np.exp(d[:, 3])
        rois.append(np.stack([cx - nw / 2, cy - nh / 2, cx + nw / 2, cy + nh / 2], 1))
        rois.append(np.array([[x1, y1, x2, y2]]))
    side = np.exp(rng.uniform(np.log(12), np.log(0.8 * max(h, w)), background))
    aspect = np.exp(rng.uniform(np.log(1 / 3), np.log(3), background))
    bw, bh = side * np.sqrt(aspect), side / np.sqrt(aspect)
    cx, cy = rng.uniform(0, w, background), rng.uniform(0, h, background)
    rois.append(np.stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2], 1))
    r = np.concatenate(rois).astype(np.float32)
    r[:, [0, 2]] = r[:, [0, 2]].clip(0, w)
    r[:, [1, 3]] = r[:, [1, 3]].clip(0, h)
    ok = ((r[:, 2] - r[:, 0]) >= 2) & ((r[:, 3] - r[:, 1]) >= 2)
    return r[ok]


def label_rois(rois: torch.Tensor, gt_boxes: torch.Tensor, gt_labels: torch.Tensor, fg_iou: float = 0.5):
    """Class of the best-overlapping ground truth (0 = background below fg_iou) and the box
    regression target toward it."""
    if len(gt_boxes) == 0:
        return torch.zeros(len(rois), dtype=torch.int64), torch.zeros(len(rois), 4)
    iou = box_iou(rois, gt_boxes)
    best, idx = iou.max(1)
    labels = gt_labels[idx].clone()
    labels[best < fg_iou] = 0
    targets = BOX_CODER.encode_single(gt_boxes[idx], rois)
    return labels, targets
