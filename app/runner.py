"""The asyncio mission runner: ticks the behaviour tree once per hand-camera frame.

It prints the tree once at start (py_trees.display.unicode_tree), logs a node's status only when
it changes, applies hot-swaps of the Place subtree between ticks when no grasp or placement is
in progress, and on Ctrl-C / SIGTERM / a wall-time limit stops the tree (each running leaf cancels its
motion task, awaited) and stops the robot. The TFOD store writes atomically, so whatever
state the mission is stopped in, the store on disk is consistent.

When the robot falls silent for robot.link_lost_s (a restarted simulator, a dropped link) the
mission pauses: the pass in progress is stopped (its leaves cancel their motions; the robot's own
safety stop halts it, as no command reaches it) and nothing is ticked until joint states and a new
hand frame arrive again; then the tree goes on from its root (the mission loop's next pass, from
Find: the robot may stand elsewhere, the world may have changed). A pass stopped by a pause is not
a failed attempt, and a TFOD update in progress (annotation, fit) is not stopped: it needs no robot.
A robot silent for `robot_gone_s` ends the mission.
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
        self.link_lost_s = services.cfg.robot.link_lost_s
        self.pauses: list[dict] = []        # {"tick", "seconds"}: the robot was silent, the mission waited
        self.paused_since: float | None = None     # time.monotonic() the pause in progress began
        self._statuses: dict = {}
        self.last_changes: list[dict] = []    # {node, from, to} of the last log_changes()
        self.spans: list[dict] = []           # {node, start_s, end_s, status}: each run of a leaf
        self._open: dict = {}                 # node id -> start_s of its span in progress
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
        """Log each node whose status changed since the last call; kept in `last_changes` as well."""
        self.last_changes = []
        for node in self.root.iterate():
            before = self._statuses.get(node.id)
            if node.status != before:
                self._statuses[node.id] = node.status
                if before is not None or node.status != Status.INVALID:
                    log.info("[tick %d] %s: %s -> %s", self.ticks, node.name,
                             before.name if before else "-", node.status.name)
                    self.last_changes.append({"node": node.name, "from": before.name if before else None,
                                              "to": node.status.name})
                    self._span(node, before)

    def _span(self, node, before) -> None:
        """Each run of a leaf as a span of mission seconds (the report's timeline)."""
        if node.children:
            return
        now = round(time.monotonic() - self.started, 2)
        if node.status == Status.RUNNING and node.id not in self._open:
            self._open[node.id] = now
        elif node.status != Status.RUNNING and node.id in self._open:
            self.spans.append({"node": node.name, "start_s": self._open.pop(node.id), "end_s": now,
                               "status": node.status.name})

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
        next_frame: asyncio.Future | None = None       # kept across waits: a frame is never asked for twice
        last_seq, last_tick = 0, self.started
        try:
            while not self._stop.is_set():
                if self.max_seconds is not None and time.monotonic() - self.started > self.max_seconds:
                    self.request_stop(f"max-seconds {self.max_seconds:g} reached")
                    break
                if next_frame is None:
                    next_frame = asyncio.ensure_future(frames.__anext__())
                stopper = asyncio.ensure_future(self._stop.wait())
                await asyncio.wait({next_frame, stopper}, timeout=self.link_lost_s / 2,
                                   return_when=asyncio.FIRST_COMPLETED)
                stopper.cancel()
                if self._stop.is_set():
                    break
                frame = None
                if next_frame.done():
                    future, next_frame = next_frame, None
                    if future.exception() is None:
                        frame = future.result()
                    else:                      # the stream's own frame timeout (RobotNotResponding)
                        frames = driver.frames("hand").__aiter__()
                if frame is None:
                    if self._robot_silent() and not self.learning():
                        await self.pause(last_seq)
                        continue
                    if time.monotonic() - max(self.last_frame, last_tick) < self.services.cfg.robot.frame_timeout_s:
                        continue
                    # no frame (robot busy or CPU starved by a refit): tick anyway, the leaves have their
                    # own frame timeouts; a robot gone for good ends the mission below
                    # robot time stands still while the robot waits (a stepped sim), or its camera is paused for a fit
                    if driver.clock_held or driver.camera_is_paused:
                        self.last_frame = time.monotonic()
                    else:
                        self.frame_gaps += 1
                        if time.monotonic() - self.last_frame > self.robot_gone_s:
                            raise TimeoutError(f"no hand-camera frame for {self.robot_gone_s:g} s: "
                                               "is the robot running?")
                        log.warning("no hand-camera frame for %.0f s; ticking without one",
                                    time.monotonic() - self.last_frame)
                else:
                    self.last_frame = time.monotonic()
                    last_seq = frame.seq
                self.apply_swap()
                self.tree.tick()
                self.ticks += 1
                last_tick = time.monotonic()
                self.log_changes()
                if self.on_tick is not None:
                    self.on_tick(self, frame)
                if self.root.status in (Status.SUCCESS, Status.FAILURE):
                    break
        finally:
            if next_frame is not None:
                next_frame.cancel()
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

    # -- pausing while the robot is silent ---------------------------------------------------
    def _robot_silent(self) -> bool:
        silent = self.services.driver.seconds_since_heard()
        return silent is not None and silent > self.link_lost_s

    def learning(self) -> bool:
        """A TFOD update (annotation, fit) is in progress: it goes on without the robot."""
        return any(getattr(node, "learning", False) for node in self.root.iterate())

    async def pause(self, last_seq: int) -> None:
        """Stop the pass in progress and wait until the robot sends its state and a hand frame newer
        than `last_seq` again (TimeoutError after robot_gone_s); the next tick starts a new pass."""
        driver = self.services.driver
        began = self.paused_since = time.monotonic()
        log.warning("[tick %d] no state from the robot for %.1f s: pausing the mission (the pass in progress "
                    "stops; the mission goes on from Find when the robot is back)", self.ticks,
                    driver.seconds_since_heard())
        await self.stop_leaves()
        self.log_changes()
        try:
            await driver.stop()
        except Exception as exc:
            log.info("stop while paused: %s", exc)
        while not self._stop.is_set():
            silent = driver.seconds_since_heard()
            if silent is not None and silent < self.link_lost_s:
                try:
                    frame = await driver.latest_frame("hand", timeout=self.link_lost_s)
                except TimeoutError:
                    frame = None
                if frame is not None and frame.seq > last_seq:
                    break
            if time.monotonic() - began > self.robot_gone_s:
                raise TimeoutError(f"the robot has sent no state or no hand frame for {self.robot_gone_s:g} s: "
                                   "is it running?")
            await asyncio.sleep(0.05)
        self.paused_since = None
        seconds = time.monotonic() - began
        self.pauses.append({"tick": self.ticks, "seconds": round(seconds, 2)})
        self.last_frame = time.monotonic()
        log.warning("[tick %d] the robot is back after %.1f s: resuming", self.ticks, seconds)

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
