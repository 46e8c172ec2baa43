"""Closed-form and iterative pinhole fits of a whole box sequence (centres and sizes), batched.

Why: Box_LS uses only box sizes and the optical-axis motion. The box centres and the lateral
motion carry as much depth information again (a lateral move dx shifts the centre by f dx / z), and
the ODMD perturbations have simple noise models that a fit can respect: motion noise lives in the
camera movement, detection noise in the boxes (plus an occasional swapped box). These fits are exact
on clean data, serve as strong inputs to the learned estimator (models/depth_net.py), and are
estimators on their own.

Model (ODMD conventions, normalised boxes of the HSR hand camera): the object sits at (X, Y, z)
in the final camera frame with size (W, H); observation i sees it at (X - mx_i, Y - my_i, z - mz_i)
where m_i is `camera_movement[i]`, so
    xc_i = cx + fx (X - mx_i) / z_i,  yc_i = cy + fy (Y - my_i) / z_i,  w_i = fx W / z_i,  h_i = fy H / z_i.
Unknowns theta = (z, X, Y, W, H). Multiplying by z_i makes every equation linear in theta.
"""
from __future__ import annotations

import numpy as np

FX = 205.5 / 640.0
FY = 205.5 / 480.0
CX = 320.5 / 640.0
CY = 240.5 / 480.0
_EYE5 = np.eye(5)
_CHUNK = 8192            # sequences per leave-one-out batch (bounds memory: 10 variants each)


def _linear_system(boxes: np.ndarray, move: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(A (N,n,4,5), b (N,n,4)): row k of observation i is box value k times z_i, linear in theta."""
    xc, yc, w, h = (boxes[..., k] for k in range(4))
    mx, my, mz = move[..., 0], move[..., 1], move[..., 2]
    a = np.zeros(boxes.shape[:2] + (4, 5))
    a[..., 0, 0], a[..., 0, 1] = xc - CX, -FX
    a[..., 1, 0], a[..., 1, 2] = yc - CY, -FY
    a[..., 2, 0], a[..., 2, 3] = w, -FX
    a[..., 3, 0], a[..., 3, 4] = h, -FY
    b = np.stack([(xc - CX) * mz - FX * mx, (yc - CY) * mz - FY * my, w * mz, h * mz], axis=-1)
    return a, b


def _weighted_solve(a: np.ndarray, b: np.ndarray, wt: np.ndarray) -> np.ndarray:
    """theta (N,5) minimising sum wt * (A theta - b)^2 over the (N, rows) systems.

    Stacked QR of the weighted rows (no normal equations: they square the conditioning, which
    costs digits on nearly degenerate sequences); a tiny ridge keeps rank-deficient ones finite."""
    sw = np.sqrt(wt)
    q, r = np.linalg.qr(a * sw[..., None])
    rhs = np.einsum("nrk,nr->nk", q, b * sw)
    diag = np.abs(np.einsum("nkk->nk", r)).max(1)[:, None, None] + 1e-300
    with np.errstate(all="ignore"):
        theta = np.linalg.solve(r + 1e-13 * diag * _EYE5, rhs[..., None])[..., 0]
    return np.where(np.isfinite(theta), theta, 0.0)


def predict_boxes(theta: np.ndarray, move: np.ndarray) -> np.ndarray:
    """(N,n,4) boxes the pinhole model gives for theta (N,5) and movements (N,n,3)."""
    z_i = np.maximum(theta[:, None, 0] - move[..., 2], 1e-3)
    return np.stack([CX + FX * (theta[:, None, 1] - move[..., 0]) / z_i,
                     CY + FY * (theta[:, None, 2] - move[..., 1]) / z_i,
                     FX * theta[:, None, 3] / z_i, FY * theta[:, None, 4] / z_i], axis=-1)


def _reweighted(a: np.ndarray, b: np.ndarray, boxes: np.ndarray, move: np.ndarray, theta: np.ndarray,
                base: np.ndarray, iters: int, robust: float) -> np.ndarray:
    """`iters` passes of: weights from the current fit (1 / z_i^2, times Cauchy if robust), solve."""
    for _ in range(iters):
        z_i = np.maximum(theta[:, None, 0] - move[..., 2], 1e-2)
        wt = base / z_i ** 2
        if robust > 0:
            res = np.linalg.norm(boxes - predict_boxes(theta, move), axis=-1)
            wt = wt / (1.0 + (res / robust) ** 2)
        theta = _weighted_solve(a, b, np.repeat(wt, 4, axis=1))
    return theta


def _leave_one_out_start(boxes: np.ndarray, move: np.ndarray) -> np.ndarray:
    """theta (N,5) of the best of the n fits that each leave one observation out (least residual
    over the observations kept): a start that one swapped box cannot drag away (RANSAC-like)."""
    n_seq, n = boxes.shape[:2]
    out = np.empty((n_seq, 5))
    keep = 1.0 - np.eye(n)
    for lo in range(0, n_seq, _CHUNK):
        bx, mv = boxes[lo:lo + _CHUNK], move[lo:lo + _CHUNK]
        k = len(bx)
        rb, rm = np.repeat(bx, n, axis=0), np.repeat(mv, n, axis=0)      # variant j of sequence i at i*n + j
        base = np.tile(keep, (k, 1))
        a, b = _linear_system(rb, rm)
        a, b = a.reshape(k * n, 4 * n, 5), b.reshape(k * n, 4 * n)
        theta = _weighted_solve(a, b, np.repeat(base, 4, axis=1))
        theta = _reweighted(a, b, rb, rm, theta, base, 2, 0.0)
        res = np.linalg.norm(rb - predict_boxes(theta, rm), axis=-1)
        rss = (base * res ** 2).sum(1).reshape(k, n)
        out[lo:lo + k] = theta.reshape(k, n, 5)[np.arange(k), np.argmin(rss, axis=1)]
    return out


def fit_boxes(boxes: np.ndarray, move: np.ndarray, iters: int = 4,
              robust: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Least squares in box space (noise in the detections, motion exact), batched.

    Each pass divides observation i's linear rows by the current z_i, which turns them into box
    residuals. `robust` > 0 starts from the best leave-one-out fit and adds Cauchy weights per
    observation with that scale (normalised box units), which mutes a swapped box.
    Returns (theta (N,5), per-observation residual norm (N,n)).
    """
    a, b = _linear_system(boxes, move)
    n_seq, n = boxes.shape[:2]
    a, b = a.reshape(n_seq, 4 * n, 5), b.reshape(n_seq, 4 * n)
    base = np.ones((n_seq, n))
    if robust > 0:
        theta = _leave_one_out_start(boxes, move)
    else:
        theta = _weighted_solve(a, b, np.repeat(base, 4, axis=1))
    theta = _reweighted(a, b, boxes, move, theta, base, iters, robust)
    res = np.linalg.norm(boxes - predict_boxes(theta, move), axis=-1)
    return theta, res


def fit_motion(boxes: np.ndarray, move: np.ndarray, exact_last: float = 30.0) -> tuple[np.ndarray, np.ndarray]:
    """Generalised least squares in motion space (boxes exact, noise in the camera movement), batched.

    Divided by its box value's scale, each row becomes an equation in metres: size rows
    z - f W / w_i = mz_i and centre rows a_i z - X = a_i mz_i - mx_i with a_i = (xc_i - cx) / f.
    With i.i.d. noise e on (mx, my, mz) the size rows carry e_z (the same e_z twice: each gets half
    the weight) and the centre rows e_x - a_i e_z; subtracting a_i times the size row whitens them.
    The last observation's movement is zero by definition, hence noise-free: weight `exact_last`.
    Returns (theta (N,5), per-observation motion residual norm (N,n), metres).
    """
    a, b = _linear_system(boxes, move)
    scale = np.stack([np.full(boxes.shape[:2], FX), np.full(boxes.shape[:2], FY),
                      np.clip(boxes[..., 2], 1e-4, None), np.clip(boxes[..., 3], 1e-4, None)], axis=-1)
    a, b = a / scale[..., None], b / scale
    ax = (boxes[..., 0] - CX) / FX
    ay = (boxes[..., 1] - CY) / FY
    size_a, size_b = 0.5 * (a[..., 2, :] + a[..., 3, :]), 0.5 * (b[..., 2] + b[..., 3])
    a = np.stack([a[..., 0, :] - ax[..., None] * size_a, a[..., 1, :] - ay[..., None] * size_a,
                  a[..., 2, :], a[..., 3, :]], axis=2)
    b = np.stack([b[..., 0] - ax * size_b, b[..., 1] - ay * size_b, b[..., 2], b[..., 3]], axis=2)
    n_seq, n = boxes.shape[:2]
    wt = np.broadcast_to(np.array([1.0, 1.0, 0.5, 0.5]), (n_seq, n, 4)).copy()
    wt[:, -1] *= exact_last
    theta = _weighted_solve(a.reshape(n_seq, 4 * n, 5), b.reshape(n_seq, 4 * n), wt.reshape(n_seq, 4 * n))
    res = np.linalg.norm(np.einsum("nirk,nk->nir", a, theta) - b, axis=-1)
    return theta, res
