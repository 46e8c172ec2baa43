"""What the robot reports about itself: joint states, odometry and robot time.

`RobotState` keeps the recent joint-state and odometry samples (written from the transport's
threads, read from asyncio) so that a camera image is matched with the kinematics nearest its
stamp, and so closed loops can run on robot time. Robot time is the stamp of the latest joint
state: a lockstep simulator may run several times slower (or faster) than the wall clock. A
robot that stops publishing is still caught on the wall clock (`timeout_s`). With `gated` set (a
stepped simulator, drivers/sim_clock.py) samples are held until `commit()` makes a whole instant
the state at once.
"""
from __future__ import annotations

import asyncio
import collections
import threading
import time

import numpy as np

from drivers import kinematics, wire
from drivers.interface import Camera, JointState

HISTORY = 400          # joint-state / odometry samples kept for stamp matching


class RobotNotResponding(TimeoutError):
    """No data from the robot within the configured timeout."""


def nearest(history, stamp: float):
    """The sample of `history` (stamps increasing) whose stamp is nearest `stamp`, or None."""
    best = None
    for item in reversed(history):     # newest first
        if best is None or abs(item.stamp - stamp) < abs(best.stamp - stamp):
            best = item
        elif item.stamp < stamp:
            break
    return best


class RobotState:
    """Thread-safe joint-state and odometry history; `resets` counts robot clocks that went back."""

    def __init__(self, timeout_s: float, source: str = "the robot"):
        self.timeout_s = timeout_s          # wall seconds without any state sample: RobotNotResponding
        self.source = source                # named in errors (the zenoh endpoint)
        self.resets = 0
        self._lock = threading.Lock()
        self._joints: collections.deque[wire.JointStateMsg] = collections.deque(maxlen=HISTORY)
        self._odom: collections.deque[wire.OdometryMsg] = collections.deque(maxlen=HISTORY)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._new_state: asyncio.Event | None = None
        # a stepped simulator's samples wait here until its clock commits the whole instant at once
        # (drivers/sim_clock.py): whoever wakes then sees joints and odometry of the same instant
        self.gated = False
        self._held: list[tuple[str, object]] = []
        self._heard: float | None = None    # time.monotonic() of the latest sample that arrived

    def bind(self, loop: asyncio.AbstractEventLoop) -> None:
        """Wake waiters on `loop` when a sample arrives."""
        self._loop = loop
        self._new_state = asyncio.Event()

    # -- written from the transport's threads ----------------------------------------------------
    def add_joint_state(self, msg: wire.JointStateMsg) -> bool:
        """Keep a joint state (a partial one updates the last full one); True when the clock went back."""
        return self._take("joints", msg)

    def add_odometry(self, msg: wire.OdometryMsg) -> bool:
        """Keep an odometry sample; True when the clock went back."""
        return self._take("odom", msg)

    def _take(self, kind: str, msg) -> bool:
        self._heard = time.monotonic()
        if self.gated:
            with self._lock:
                self._held.append((kind, msg))
            return False
        with self._lock:
            reset = self._keep(kind, msg)
        self._notify()
        return reset

    def _keep(self, kind: str, msg) -> bool:
        """Append a sample to its history (under _lock); True when the clock went back."""
        history = self._joints if kind == "joints" else self._odom
        reset = bool(history) and msg.stamp < history[-1].stamp - 1e-9
        if reset:
            self._reset()
        if kind == "joints" and self._joints:
            last = self._joints[-1]
            msg = wire.JointStateMsg(msg.stamp, {**last.position, **msg.position},
                                     {**last.velocity, **msg.velocity}, msg.effort)
        history.append(msg)
        return reset

    def arrived_stamp(self) -> float | None:
        """The older of the newest joint-state and odometry stamps that arrived, those held for commit()
        included: the instant up to which the robot's whole state is here (None before both)."""
        with self._lock:
            newest = {"joints": self._joints[-1].stamp if self._joints else None,
                      "odom": self._odom[-1].stamp if self._odom else None}
            for kind, msg in self._held:
                newest[kind] = msg.stamp
        return None if None in newest.values() else min(newest.values())

    def commit(self) -> bool:
        """Make the held samples the robot's state, all at once, and wake the waiters; True when the
        robot's clock went back among them."""
        with self._lock:
            held, self._held = self._held, []
            reset = False
            for kind, msg in held:
                reset = self._keep(kind, msg) or reset
        if held:
            self._notify()
        return reset

    def _reset(self) -> None:
        """A simulator reset restarts its clock: forget the history so stamps match again (under _lock)."""
        self._joints.clear()
        self._odom.clear()
        self.resets += 1

    def _notify(self) -> None:
        loop, event = self._loop, self._new_state
        if loop is not None and not loop.is_closed() and event is not None:
            loop.call_soon_threadsafe(event.set)

    # -- read ---------------------------------------------------------------------------------------
    def seconds_since_heard(self) -> float | None:
        """Wall seconds since the latest joint-state or odometry sample arrived (None before the first)."""
        heard = self._heard
        return None if heard is None else time.monotonic() - heard

    def missing(self) -> list[str]:
        """The state streams nothing has arrived on yet: 'joint_states', 'odom'."""
        with self._lock:
            return [name for name, hist in (("joint_states", self._joints), ("odom", self._odom)) if not hist]

    def at(self, stamp: float) -> tuple[wire.JointStateMsg, wire.OdometryMsg] | None:
        """The joint state and odometry nearest `stamp`, or None before both have arrived."""
        with self._lock:
            joints, odom = nearest(self._joints, stamp), nearest(self._odom, stamp)
        return None if joints is None or odom is None else (joints, odom)

    def joint_state(self) -> JointState:
        with self._lock:
            if not self._joints:
                raise RobotNotResponding("no joint state received yet")
            js = self._joints[-1]
        return JointState(stamp=js.stamp, position=dict(js.position), velocity=dict(js.velocity))

    def base_pose(self) -> np.ndarray:
        with self._lock:
            if not self._odom:
                raise RobotNotResponding("no odometry received yet")
            return self._odom[-1].pose.copy()

    def camera_pose(self, camera: Camera = "hand") -> np.ndarray:
        """The camera pose now, from the latest joint state and odometry."""
        return kinematics.camera_pose(self.joint_state().position, self.base_pose(), camera)

    def robot_time(self) -> float:
        """The stamp of the latest joint state (robot time, s)."""
        with self._lock:
            if not self._joints:
                raise RobotNotResponding("no joint state received yet")
            return self._joints[-1].stamp

    # -- waiting (asyncio) ---------------------------------------------------------------------------
    async def next_state(self, timeout: float | None = None) -> None:
        """Wait for the next joint state or odometry sample; RobotNotResponding after the timeout."""
        timeout = self.timeout_s if timeout is None else timeout
        self._new_state.clear()
        try:   # asyncio.timeout, not wait_for: 3.11's wait_for can swallow a cancellation
            async with asyncio.timeout(timeout):
                await self._new_state.wait()
        except TimeoutError:
            raise RobotNotResponding(f"no joint state or odometry from {self.source} for {timeout:g} s") from None

    async def wait_robot_time(self, after: float, period: float) -> float:
        """Wait until robot time reaches `after + period` (or jumps back: a reset); returns it."""
        while True:
            now = self.robot_time()
            if now >= after + period - 1e-9 or now < after - 1e-9:
                return now
            await self.next_state()

    async def wait_robot_seconds(self, seconds: float) -> None:
        t0 = self.robot_time()
        while 0 <= self.robot_time() - t0 < seconds:
            await self.next_state()
