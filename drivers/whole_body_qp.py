"""Whole-body velocity control: a camera twist -> base and arm joint velocities by a QP (osqp).

The hand camera of the HSR moves with the omnidirectional base (x, y, yaw) and the arm joints, so
a 6-DoF camera velocity has many joint solutions; the QP picks the one that best realises the
twist within the joints' position and velocity limits:

    min_qdot  ||J qdot - v||^2 + qdot^T D qdot
    s.t.      max(-vmax, (q_min - q)/dt) <= qdot <= min(vmax, (q_max - q)/dt)   (0 always allowed)

J is the hand-camera Jacobian in the camera frame, D a small diagonal damping, dt the control
period (position limits become velocity bounds over one period). The problem is set up once
with a fixed sparsity (dense upper-triangular P, identity A) and only its numbers are updated
per tick (`update(Px=..., q=..., l=..., u=...)`), which keeps a solve near 0.1 ms.
"""
from __future__ import annotations

import os
import sys
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp

INF = 1e30   # osqp's infinity


@contextmanager
def _quiet_stdout():
    """osqp's C code prints 'Polishing not needed' etc. even when verbose=False: silence fd 1."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


@dataclass(frozen=True)
class QpResult:
    qdot: np.ndarray          # joint velocities, in the order of `WholeBodyQP.names`
    residual: np.ndarray      # J qdot - v: what of the twist could not be realised
    status: str


class WholeBodyQP:
    """Set up once for n joints; `solve(J, v, q)` per control tick."""

    def __init__(self, names: list[str], q_min: np.ndarray, q_max: np.ndarray, v_max: np.ndarray,
                 damping: np.ndarray | float = 1e-3, dt: float = 0.05, margin: float = 0.0):
        self.names = list(names)
        n = len(self.names)
        q_min = np.asarray(q_min, float).reshape(n)
        q_max = np.asarray(q_max, float).reshape(n)
        # keep `margin` (rad or m) inside each limit: the QP never drives a joint onto its stop
        m = np.minimum(margin, (q_max - q_min) / 4)
        self.q_min, self.q_max = q_min + m, q_max - m
        self.v_max = np.asarray(v_max, float).reshape(n)
        if np.any(self.q_min > self.q_max) or np.any(self.v_max <= 0):
            raise ValueError("joint limits need q_min <= q_max and v_max > 0")
        self.damping = np.broadcast_to(np.asarray(damping, float), (n,)).copy()
        if dt <= 0:
            raise ValueError("dt must be > 0")
        self.dt = float(dt)
        self.n = n
        # fixed sparsity: dense upper triangle of P (column-major, as CSC stores it), A = I
        rows, cols = np.triu_indices(n)
        order = np.lexsort((rows, cols))
        self._rows, self._cols = rows[order], cols[order]
        pattern = sp.csc_matrix((np.ones(len(self._rows)), (self._rows, self._cols)), shape=(n, n))
        self._P = pattern
        self._solver = osqp.OSQP()
        with _quiet_stdout():
            self._solver.setup(P=pattern, q=np.zeros(n), A=sp.identity(n, format="csc"),
                               l=-self.v_max, u=self.v_max, verbose=False, polishing=False,
                               eps_abs=1e-6, eps_rel=1e-6, max_iter=4000, warm_starting=True)

    def bounds(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Velocity bounds from the velocity limits and the position limits over one period."""
        q = np.asarray(q, float)
        lo = np.maximum(-self.v_max, (self.q_min - q) / self.dt)
        hi = np.minimum(self.v_max, (self.q_max - q) / self.dt)
        # at or past a limit (measured positions sag a little below a servo's target): standing
        # still is always allowed, motion only back inside; never an infeasible box, never a yank
        lo = np.minimum(lo, 0.0)
        hi = np.maximum(hi, 0.0)
        return np.clip(lo, -INF, INF), np.clip(hi, -INF, INF)

    def solve(self, jacobian: np.ndarray, twist: np.ndarray, q: np.ndarray) -> QpResult:
        J = np.asarray(jacobian, float)
        v = np.asarray(twist, float).reshape(6)
        if J.shape != (6, self.n):
            raise ValueError(f"jacobian must be 6x{self.n}, got {J.shape}")
        if not (np.all(np.isfinite(J)) and np.all(np.isfinite(v))):
            raise ValueError("jacobian and twist must be finite")
        H = 2.0 * (J.T @ J + np.diag(self.damping))
        lo, hi = self.bounds(q)
        # polishing is off, so solve() prints nothing and needs no stdout redirect (thread-safe)
        self._solver.update(Px=H[self._rows, self._cols], q=-2.0 * J.T @ v, l=lo, u=hi)
        res = self._solver.solve(raise_error=False)   # status is checked by the caller
        status = res.info.status
        x = res.x
        if x is None or not np.all(np.isfinite(x)):
            x = np.zeros(self.n)
        x = np.clip(x, lo, hi)          # osqp's tolerance can leave 1e-6 outside the box
        return QpResult(qdot=x, residual=J @ x - v, status=status)
