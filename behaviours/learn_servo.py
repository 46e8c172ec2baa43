"""LearnServo: the learned servo controller L+ — loaded if already learned, else learned once now.

Learning is models/vs_learning.py's: the 8-motion cycle of {-5, 0, 5} cm in x and y with the
paper's update (eq. hb), each motion's displacement measured by the driver, each error from the
detection of the target found by Find. The learned L+ is saved (atomically) for later missions.
A detection lost while learning is the Servo task's failure (the last image is saved).
"""
from __future__ import annotations

import io
import logging
from pathlib import Path

import numpy as np

from behaviours import keys
from behaviours.async_task import AsyncTask
from behaviours.failure import TaskAborted, TaskFailure
from behaviours.target import failure_image
from drivers.atomic_file import write_bytes_atomic

log = logging.getLogger(__name__)


def load_lplus(path: Path) -> np.ndarray | None:
    """A saved 6x2 L+ (None when there is none); a malformed file is an error naming it."""
    if not path.exists():
        return None
    lplus = np.load(path, allow_pickle=False)
    if lplus.shape != (6, 2) or not np.all(np.isfinite(lplus)) or not np.any(lplus):
        raise ValueError(f"{path}: expected a finite non-zero 6x2 L+, got shape {lplus.shape}")
    return lplus


def save_lplus(path: Path, lplus: np.ndarray) -> None:
    buf = io.BytesIO()
    np.save(buf, np.asarray(lplus, dtype=float))
    write_bytes_atomic(path, buf.getvalue())


class LearnServo(AsyncTask):
    task_name = "servo"
    reads = (keys.TARGET,)
    writes = (keys.LPLUS,)

    async def run(self) -> None:
        if self.bb.exists(keys.LPLUS) and self.bb.get(keys.LPLUS) is not None:
            return
        path = self.services.lplus_path
        lplus = load_lplus(path) if path is not None else None
        if lplus is not None:
            log.info("%s: loaded L+ from %s", self.name, path)
            self.bb.set(keys.LPLUS, lplus)
            return
        target = self.bb.get(keys.TARGET)
        if target is None:
            raise TaskAborted("servo", "no target to learn servo control on")
        from models.vs_learning import LearningLost, ServoLearner
        learner = ServoLearner.from_config(self.cfg)
        label = target.label
        last = {}

        async def observe():
            frame = await self.driver.latest_frame("hand", newer_than=self.driver.joint_state().stamp,
                                                   timeout=self.cfg.robot.frame_timeout_s)
            last["frame"] = frame
            return await self.services.perception.detect(frame, [label])

        try:
            lplus = await learner.learn(self.driver, observe, label=label, s_star=self.cfg.servo.s_star)
        except LearningLost as exc:
            raise TaskFailure("servo", f"lost {label} while learning servo control: {exc}",
                              [failure_image(last["frame"])], labels=(label,)) from None
        self.bb.set(keys.LPLUS, np.asarray(lplus, dtype=float))
        if path is not None:
            save_lplus(path, lplus)
        log.info("%s: learned L+ in %d updates (%s): %s", self.name, learner.updates,
                 "converged" if learner.record.converged else "stopped at vs_learning.max_updates",
                 np.round(lplus, 6).tolist())
