"""A py_trees leaf whose work is an asyncio task: the lifecycle the mission's leaves share.

`setup` receives the mission services (driver, perception, config) once; `initialise` starts the
motion coroutine `run()` as an asyncio task; `update` only polls it (RUNNING until done, then
SUCCESS, or FAILURE keeping a `TaskFailure` for the TFOD decorator); `terminate` cancels a task
that is still running and stops the robot. Leaves never block the event loop, so the runner keeps
ticking once per hand-camera frame while the robot moves.
"""
from __future__ import annotations

import asyncio
import logging
import time

import py_trees
from py_trees.common import Access, Status

from behaviours import keys
from behaviours.failure import TaskAborted, TaskFailure

log = logging.getLogger(__name__)

# Raised by a leaf, these are defects in the code, not outcomes of the task: they stop the mission.
PROGRAMMING_ERRORS = (AttributeError, TypeError, NameError, ImportError, AssertionError)


class AsyncTask(py_trees.behaviour.Behaviour):
    """Base leaf: subclasses implement `async run()` (return normally = SUCCESS)."""

    task_name = "task"         # TFOD task this leaf belongs to
    reads: tuple[str, ...] = ()
    writes: tuple[str, ...] = ()

    def __init__(self, name: str):
        super().__init__(name=name)
        self.bb = self.attach_blackboard_client(name=name, namespace=keys.NAMESPACE)
        for key in self.reads:
            self.bb.register_key(key=key, access=Access.READ)
        for key in set(self.writes) | {keys.LOG}:
            self.bb.register_key(key=key, access=Access.WRITE)
        self.services = None
        self.failure: TaskFailure | None = None
        self.error: BaseException | None = None
        self._task: asyncio.Task | None = None
        self._started: tuple[float, float | None] | None = None

    # -- py_trees lifecycle ----------------------------------------------------------------
    def setup(self, **kwargs) -> None:
        services = kwargs.get("services")
        if services is None:
            raise ValueError(f"{self.name}: setup needs services=MissionServices(...)")
        self.services = services

    def initialise(self) -> None:
        if self.services is None:
            raise RuntimeError(f"{self.name}: initialise before setup (call tree.setup(services=...))")
        self.failure = None
        self.error = None
        self._started = self._now()
        self._task = asyncio.get_running_loop().create_task(self._guarded(), name=self.name)

    def update(self) -> Status:
        task = self._task
        if task is None:
            return Status.INVALID
        if not task.done():
            return Status.RUNNING
        self._book_time()
        if task.cancelled():
            return Status.FAILURE
        exc = task.exception()
        if exc is None:
            return Status.SUCCESS
        if isinstance(exc, TaskFailure):
            self.failure = exc
            log.info("%s: failure criterion: %s", self.name, exc.reason)
        elif isinstance(exc, TaskAborted):
            self.error = exc
            log.info("%s: %s", self.name, exc)
        elif isinstance(exc, PROGRAMMING_ERRORS):
            # a bug is not a task failure: retrying from Find would hide it behind "scene clear"
            raise RuntimeError(f"{self.name}: {type(exc).__name__}: {exc}") from exc
        else:
            self.error = exc
            log.error("%s: %s: %s", self.name, type(exc).__name__, exc, exc_info=exc)
        return Status.FAILURE

    def terminate(self, new_status: Status) -> None:
        task = self._task
        if task is not None and not task.done():
            task.cancel()
            self._book_time()
            driver = getattr(self.services, "driver", None)
            if driver is not None:
                asyncio.get_running_loop().create_task(driver.stop())
        self._task = None

    # -- helpers for subclasses ------------------------------------------------------------
    async def run(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    async def _guarded(self) -> None:
        try:
            await self.run()
        except asyncio.CancelledError:
            raise
        except (TaskFailure, TaskAborted):
            await self._safe_stop()
            raise
        except BaseException:
            await self._safe_stop()
            raise

    async def _safe_stop(self) -> None:
        try:
            await self.services.driver.stop()
        except Exception as exc:  # the robot may be gone; the original error matters more
            log.warning("%s: stop after failure failed: %s", self.name, exc)

    def _now(self) -> tuple[float, float | None]:
        """(wall time, robot time or None when the robot has not reported one)."""
        try:
            robot = self.services.driver.robot_time()
        except Exception:
            robot = None
        return time.monotonic(), robot

    def _book_time(self) -> None:
        """Book the leaf's robot seconds: robot time where the robot reported it at both ends (a
        stepped simulator's clock stands still while the application computes), else wall time."""
        if self._started is None:
            return
        (wall0, robot0), (wall1, robot1) = self._started, self._now()
        self._started = None
        seconds = robot1 - robot0 if robot0 is not None and robot1 is not None and robot1 >= robot0 else wall1 - wall0
        mission_log = self.bb.get(keys.LOG) if self.bb.exists(keys.LOG) else None
        if mission_log is not None:
            mission_log.add_robot_time(seconds, self.name)

    def signal(self, name: str, stamp: float, value: float) -> None:
        """A live signal of this leaf (servo error, depth estimate) for the monitor and the run log."""
        mission_log = self.bb.get(keys.LOG) if self.bb.exists(keys.LOG) else None
        if mission_log is not None:
            mission_log.signal(name, stamp, value)

    async def emit(self, stage: str, label: str) -> None:
        """Tell the mission's observers (scorer, monitor) that `stage` happened to `label`."""
        ev = self.services.emit(stage, label)
        if ev is not None and hasattr(ev, "__await__"):
            await ev

    @property
    def cfg(self):
        return self.services.cfg

    @property
    def driver(self):
        return self.services.driver

    @property
    def mission_log(self):
        return self.bb.get(keys.LOG)
