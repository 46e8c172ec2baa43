"""The asyncio mission runner: ticks the behaviour tree once per hand-camera frame.

It prints the tree once at start (py_trees.display.unicode_tree), logs a node's status only when
it changes, applies hot-swaps of the Place subtree between ticks when no grasp or placement is
in progress, and on Ctrl-C / SIGTERM / a wall-time limit stops the tree (each running leaf cancels its
motion task, awaited) and stops the robot. The TFOD store writes atomically, so whatever
state the mission is stopped in, the store on disk is consistent.
"""
from __future__ import annotations

import asyncio
import logging
import signal
import time
from collections.abc import Callable

import py_trees
from py_trees.common import Status

from behaviours import keys

log = logging.getLogger(__name__)


class MissionRunner:
    """Owns one py_trees BehaviourTree and drives it from the driver's frame stream."""

    def __init__(self, root: py_trees.behaviour.Behaviour, services, *, swap_listener=None,
                 place_factory: Callable[[str], py_trees.behaviour.Behaviour] | None = None,
                 max_seconds: float | None = None, on_tick: Callable | None = None,
                 print_tree: bool = True):
        self.root = root
        self.services = services
        self.tree = py_trees.trees.BehaviourTree(root)
        self.swap_listener = swap_listener
        self.place_factory = place_factory
        self.max_seconds = max_seconds
        self.on_tick = on_tick
        self.print_tree = print_tree
        self.ticks = 0
        self.swaps: list[dict] = []
        self.stop_reason: str | None = None
        self.frame_gaps = 0
        self.last_frame = 0.0
        self.robot_gone_s = max(60.0, 12 * services.cfg.robot.frame_timeout_s)
        self._statuses: dict = {}
        self._stop = asyncio.Event()
        self.started = 0.0

    # -- control ---------------------------------------------------------------------------
    def request_stop(self, reason: str) -> None:
        if self.stop_reason is None:
            self.stop_reason = reason
            log.info("stopping mission: %s", reason)
        self._stop.set()

    def place_node(self) -> py_trees.behaviour.Behaviour | None:
        for node in self.root.iterate():
            if getattr(node, "is_place_subtree", False):
                return node
        return None

    def busy_manipulating(self) -> bool:
        """True while a grasp or a placement runs (or the robot holds an object): no swap then."""
        for node in self.root.iterate():
            if getattr(node, "swap_guard", False) and node.status == Status.RUNNING:
                return True
        bb = py_trees.blackboard.Blackboard
        holding = bb.storage.get(f"{keys.NAMESPACE}/{keys.HOLDING}")
        return holding is not None

    def apply_swap(self) -> None:
        if self.swap_listener is None or self.place_factory is None:
            return
        cmd = self.swap_listener.peek()
        if cmd is None or self.busy_manipulating():
            return
        cmd = self.swap_listener.poll()
        if cmd is None:
            return
        old = self.place_node()
        if old is None:
            log.warning("swap %s: the tree has no Place subtree", cmd.variant)
            return
        new = self.place_factory(cmd.variant)
        py_trees.trees.setup(root=new, services=self.services)
        self.tree.replace_subtree(old.id, new)
        self.services.placement_variant = cmd.variant
        self.swaps.append({"id": cmd.id, "variant": cmd.variant, "tick": self.ticks,
                           "seconds": round(time.monotonic() - self.started, 2)})
        log.info("swapped Place subtree: %s -> %s (tick %d)", old.name, new.name, self.ticks)
        print(py_trees.display.unicode_tree(self.root), flush=True)

    # -- the loop --------------------------------------------------------------------------
    def log_changes(self) -> None:
        for node in self.root.iterate():
            before = self._statuses.get(node.id)
            if node.status != before:
                self._statuses[node.id] = node.status
                if before is not None or node.status != Status.INVALID:
                    log.info("[tick %d] %s: %s -> %s", self.ticks, node.name,
                             before.name if before else "-", node.status.name)

    async def run(self) -> Status:
        """Tick until the root finishes, a stop is requested or max_seconds passes; returns root status."""
        loop = asyncio.get_running_loop()
        installed = []
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                loop.add_signal_handler(sig, self.request_stop, signal.Signals(sig).name)
                installed.append(sig)
            except (NotImplementedError, RuntimeError, ValueError):
                pass
        self.tree.setup(services=self.services)
        if self.print_tree:
            print(py_trees.display.unicode_tree(self.root), flush=True)
        self.started = self.last_frame = time.monotonic()
        driver = self.services.driver
        frames = driver.frames("hand").__aiter__()
        try:
            while not self._stop.is_set():
                if self.max_seconds is not None and time.monotonic() - self.started > self.max_seconds:
                    self.request_stop(f"max-seconds {self.max_seconds:g} reached")
                    break
                next_frame = asyncio.ensure_future(frames.__anext__())
                stopper = asyncio.ensure_future(self._stop.wait())
                done, _ = await asyncio.wait({next_frame, stopper}, timeout=self.services.cfg.robot.frame_timeout_s,
                                             return_when=asyncio.FIRST_COMPLETED)
                stopper.cancel()
                if next_frame not in done:
                    next_frame.cancel()
                    frames = driver.frames("hand").__aiter__()
                    if self._stop.is_set():
                        break
                    # no frame (robot busy or CPU starved by a refit): tick anyway, the leaves have their
                    # own frame timeouts; a robot gone for good ends the mission below
                    if driver.clock_held:      # robot time stands still while the robot waits (a stepped sim)
                        self.last_frame = time.monotonic()
                    else:
                        self.frame_gaps += 1
                        if time.monotonic() - self.last_frame > self.robot_gone_s:
                            raise TimeoutError(f"no hand-camera frame for {self.robot_gone_s:g} s: "
                                               "is the robot running?")
                        log.warning("no hand-camera frame for %.0f s; ticking without one",
                                    time.monotonic() - self.last_frame)
                    frame = None
                else:
                    frame = next_frame.result()
                    self.last_frame = time.monotonic()
                self.apply_swap()
                self.tree.tick()
                self.ticks += 1
                self.log_changes()
                if self.on_tick is not None:
                    self.on_tick(self, frame)
                if self.root.status in (Status.SUCCESS, Status.FAILURE):
                    break
        finally:
            for sig in installed:
                loop.remove_signal_handler(sig)
            status = self.root.status
            if status == Status.RUNNING:
                await self.stop_leaves()
            try:
                await driver.stop()
            except Exception as exc:
                log.warning("stop on exit failed: %s", exc)
        log.info("mission ended after %d ticks: %s", self.ticks, self.stop_reason or status.name)
        return status

    async def stop_leaves(self, timeout_s: float = 5.0) -> None:
        """Stop the running tree (each running leaf's terminate cancels its motion task) and wait
        for those tasks to unwind, so none sends a command after the robot was told to stop.

        Why: py_trees' BehaviourTree.interrupt() only ends tick_tock; it stopped no leaf, and a Find
        interrupted by SIGTERM went on driving the base until the driver closed under it."""
        tasks = [t for t in (getattr(n, "_task", None) for n in self.root.iterate()) if t is not None and not t.done()]
        self.root.stop(Status.INVALID)
        if tasks:
            _, pending = await asyncio.wait(tasks, timeout=timeout_s)
            if pending:
                log.warning("%d leaf tasks still running %g s after the stop", len(pending), timeout_s)
