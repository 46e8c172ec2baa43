"""The mission's outer loop: pick-and-place one object per pass, retry from Find after failures.

`MissionLoop` re-runs its child (Find -> Servo -> Depth -> Grasp -> Place) until the TFOD Find
decorator reports the scene clear. A pass that ends in SUCCESS finished one object; a pass that ends
in FAILURE is retried from Find (after a TFOD update the detector is better; after a non-detection
failure the robot simply tries again), and an object whose task fails `max_attempts` passes without a
TFOD update (counted over all its passes: passes that learned come between without resetting it), or
that took `max_passes_per_object` passes in all, is skipped, so one unreachable object cannot
stall the mission. A pass that fails on a robot error (a move that timed out, a lost link) is
retried without counting against an object, but `max_errors_in_row` such passes in a row, with
nothing learned or done between them, end the mission: the robot is stuck, and retrying forever
would hide that. Find failures whose annotations box the same objects `max_attempts` times in a row
give those objects up: annotated again and again, they are never found (an object lying against the
bin is taken as already tidied), and each update would annotate the same view for ever. Likewise an
object whose passes end `max_updates_in_row` times in a row in a TFOD update of the same task
(Servo losing it again and again, annotated each time) is skipped: the annotations are not paying.
Its passes count in a row however other objects' passes come between them (in clutter the loop
turns from object to object: a rock's five Grasp updates came between other objects' passes).

With `revisit_skipped`, the scene's first "clear" is not the end while objects were skipped for not
progressing (updates that did not pay, or failed passes): they are tried once more, with fresh limits,
by the detector as every later update left it (each update annotates every object in its view, so a
skipped object keeps being learned from). Skipped again, they stay skipped; "never found" objects are
not revisited (Find's annotations of them did not pay before).

With `vantages` (the count of `find.vantages_m`), a scene clear from where Find sweeps while the
detector knows objects that are neither tidied nor given up (Find's failure still wanted them: one
lies behind another from here) is not the end either: Find sweeps from the next vantage, and the
mission goes on from there until the scene is clear from the last one too.

In sentry mode (`sentry_period_s` set) nothing ever ends the loop: when Find sees nothing the loop
waits the sentry period (RUNNING, without ticking the child) before looking again.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import py_trees
from py_trees.common import Access, Status

from behaviours import keys
from behaviours.failure import TaskAborted
from behaviours.tfod import failure_in

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LoopLimits:
    """When the loop gives an object up, or the mission: the app's `mission` config section sets them."""

    max_attempts: int = 3              # an object's failed passes without a TFOD update before it is skipped
    max_passes_per_object: int = 12
    max_errors_in_row: int = 5         # passes in a row that failed on a robot error end the mission
    max_updates_in_row: int = 3        # TFOD updates of one task in a row on one object before it is skipped
    revisit_skipped: bool = False      # the objects skipped for not progressing are tried once more at the end


class MissionLoop(py_trees.decorators.Decorator):
    def __init__(self, child: py_trees.behaviour.Behaviour, max_attempts: int = 3,
                 max_passes_per_object: int = 12, sentry_period_s: float | None = None,
                 max_errors_in_row: int = 5, skip_done: bool = True, max_updates_in_row: int = 3,
                 revisit_skipped: bool = False, vantages: int = 0, name: str = "MissionLoop"):
        super().__init__(name=name, child=child)
        self.revisit_skipped = revisit_skipped
        self.vantages = vantages           # places beside the first one Find can sweep from (keys.VANTAGE)
        self._passes_before: dict[str, int] = {}  # label -> its passes before that round
        self.max_updates_in_row = max_updates_in_row
        self._updates_in_row: dict[str, tuple[str, int]] = {}   # label -> (task, updates in a row)
        self.skip_done = skip_done       # a placed object's label is not looked for again (False: labels repeat,
                                         # several cups of one colour; Find knows tidied ones by where they lie)
        self.max_attempts = max_attempts
        self.max_errors_in_row = max_errors_in_row
        self.errors_in_row = 0
        self.stop_reason: str | None = None       # why the loop ended in FAILURE
        self.max_passes_per_object = max_passes_per_object
        self.sentry_period_s = sentry_period_s
        self.bb = self.attach_blackboard_client(name=name, namespace=keys.NAMESPACE)
        for key in (keys.SCENE_CLEAR, keys.SKIP_LABELS, keys.LOG, keys.TARGET, keys.HOLDING, keys.VANTAGE):
            self.bb.register_key(key=key, access=Access.WRITE)
        self.passes = 0
        self.picked = 0
        self._failures_in_row: dict[str, int] = {}
        self._find_repeats: tuple[frozenset, int] = (frozenset(), 0)   # labels boxed by the last Find failures
        self._wait_until = 0.0

    def tick(self):
        if self._wait_until and time.monotonic() < self._wait_until:
            self.status = Status.RUNNING
            yield self
            return
        self._wait_until = 0.0
        yield from super().tick()

    def update(self) -> Status:
        status = self.decorated.status
        if status == Status.RUNNING:
            return Status.RUNNING
        if status == Status.INVALID:
            return Status.RUNNING
        self.passes += 1
        mission_log = self.bb.get(keys.LOG)
        label = mission_log.current
        if status == Status.SUCCESS:
            self.errors_in_row = 0
            self._updates_in_row.pop(label, None)
            self.picked += 1
            if label is not None:
                rec = mission_log.obj(label)
                rec.done_wall = time.monotonic()
                if self.skip_done:
                    self._skip(label, "done")
                self._failures_in_row.pop(label, None)
            mission_log.current = None
            self.bb.set(keys.TARGET, None)
            self._find_repeats = (frozenset(), 0)
            return Status.RUNNING
        # FAILURE
        outcome = self._learned_last_pass()       # consumed here, or the next pass would count it as its own
        if self.bb.get(keys.SCENE_CLEAR):
            if self.sentry_period_s is not None:       # sentry: look again after the period
                self.bb.set(keys.SCENE_CLEAR, False)
            elif self._revisit() or self._look_elsewhere():
                self.bb.set(keys.SCENE_CLEAR, False)
                self.bb.set(keys.TARGET, None)
                return Status.RUNNING
            else:
                log.info("%s: scene clear after %d passes, %d objects", self.name, self.passes, self.picked)
                return Status.SUCCESS
        learned = outcome is not None
        self._count_find_repeats(outcome)
        if self._count_updates_in_row(label, outcome):
            mission_log.current = None
        error = None if learned else self._robot_error_last_pass()
        self.errors_in_row = self.errors_in_row + 1 if error is not None else 0
        if self.errors_in_row >= self.max_errors_in_row:
            self.stop_reason = f"{self.errors_in_row} passes in a row failed on a robot error, the last: {error}"
            log.error("%s: %s; stopping the mission", self.name, self.stop_reason)
            return Status.FAILURE
        if label is not None:
            rec = mission_log.obj(label)
            counts = not learned and self._task_failed_last_pass()
            n = self._failures_in_row.get(label, 0) + (1 if counts else 0)
            self._failures_in_row[label] = n
            passes = rec.attempts - self._passes_before.get(label, 0)
            if n >= self.max_attempts or passes >= self.max_passes_per_object:
                log.warning("%s: %s failed %d passes without learning (%d attempts); skipping it",
                            self.name, label, n, rec.attempts)
                self._skip(label, "given up")
                mission_log.current = None
        if self.sentry_period_s is not None and self.bb.get(keys.TARGET) is None:
            self._wait_until = time.monotonic() + self.sentry_period_s
        self.bb.set(keys.TARGET, None)
        return Status.RUNNING

    @property
    def revisited(self) -> set[str]:
        """The labels given their second round (their ObjectRecord says so)."""
        return {label for label, rec in self.bb.get(keys.LOG).objects.items() if rec.revisited}

    def _revisit(self) -> bool:
        """At the scene's first clear: un-skip the objects skipped for not progressing (not the done or
        never-found ones) for a second round with fresh limits; whether there were any."""
        if not self.revisit_skipped:
            return False
        skip = dict(self.bb.get(keys.SKIP_LABELS) or {})
        mission_log = self.bb.get(keys.LOG)
        again = sorted(label for label, why in skip.items()
                       if why not in ("done", "never found") and not mission_log.obj(label).revisited)
        if not again:
            return False
        for label in again:
            del skip[label]
            rec = mission_log.obj(label)
            rec.revisited = True
            self._failures_in_row.pop(label, None)
            self._updates_in_row.pop(label, None)
            self._passes_before[label] = rec.attempts
        self.bb.set(keys.SKIP_LABELS, skip)
        mission_log.current = None
        self._find_repeats = (frozenset(), 0)
        log.info("%s: scene clear but for %s, skipped for not progressing: trying %s once more with the detector "
                 "as it is now", self.name, ", ".join(again), "it" if len(again) == 1 else "them")
        return True

    def _look_elsewhere(self) -> bool:
        """At a scene clear from where Find sweeps: move Find to the next vantage while its failure still
        wanted learned labels (neither tidied nor given up); whether it did."""
        k = int(self.bb.get(keys.VANTAGE) or 0)
        if k >= self.vantages:
            return False
        failure = failure_in(self.decorated)       # Find's: its labels leave out the tidied and given-up ones
        wanted = sorted(failure.labels) if failure is not None and failure.task == "find" else []
        if not wanted:
            return False
        self.bb.set(keys.VANTAGE, k + 1)
        self.bb.get(keys.LOG).current = None
        self._find_repeats = (frozenset(), 0)
        log.info("%s: scene clear from vantage %d but %s not found: sweeping from vantage %d of %d",
                 self.name, k, ", ".join(wanted), k + 1, self.vantages)
        return True

    def _task_failed_last_pass(self) -> bool:
        """The pass failed because a task could not be done (TaskAborted), not because the robot or
        its transport hiccuped (a timeout is retried without counting against the object)."""
        for node in self.decorated.iterate():
            if isinstance(getattr(node, "error", None), TaskAborted) and node.status == Status.FAILURE:
                return True
        return False

    def _robot_error_last_pass(self) -> str | None:
        """'Leaf: ErrorType: message' when the pass failed on an error that is neither a task's
        failure criterion nor a TaskAborted (a timeout, a lost link), else None."""
        for node in self.decorated.iterate():
            exc = getattr(node, "error", None)
            if exc is not None and not isinstance(exc, TaskAborted) and node.status == Status.FAILURE:
                return f"{node.name}: {type(exc).__name__}: {exc}"
        return None

    def _learned_last_pass(self):
        """The LearningOutcome of the TFOD update the pass ended in (progress, not a failed attempt), or None."""
        for node in self.decorated.iterate():
            outcome = getattr(node, "last_outcome", None)
            if outcome is not None and getattr(node, "_consumed", None) is not outcome:
                node._consumed = outcome
                return outcome
        return None

    def _count_find_repeats(self, outcome) -> None:
        """After a failed pass: give up the objects its Find update boxed when the last `max_attempts`
        failed passes all ended in Find updates boxing the very same ones."""
        if outcome is None or outcome.task != "find":
            self._find_repeats = (frozenset(), 0)
            return
        todo = frozenset(outcome.labels) - set(self.bb.get(keys.SKIP_LABELS) or {})
        last, n = self._find_repeats
        n = n + 1 if todo and todo == last else (1 if todo else 0)
        self._find_repeats = (todo, n)
        if n >= self.max_attempts:
            log.warning("%s: %d Find failures in a row boxed %s and Find never found them; giving them up",
                        self.name, n, sorted(todo))
            for label in sorted(todo):
                self._skip(label, "never found")
            self._find_repeats = (frozenset(), 0)

    def _count_updates_in_row(self, label: str | None, outcome) -> bool:
        """After a failed pass: give `label` up (True) when its last `max_updates_in_row` updates all
        were of the same task, annotated each time and never got past it (passes on other objects
        between them, or its own passes that learned nothing, do not break the row)."""
        if outcome is None or label is None or outcome.task == "find":
            return False
        last, n = self._updates_in_row.get(label, (None, 0))
        n = n + 1 if outcome.task == last else 1
        self._updates_in_row[label] = (outcome.task, n)
        if n < self.max_updates_in_row:
            return False
        log.warning("%s: %s: %d %s updates in a row did not get it past %s; skipping it (the annotations do not pay)",
                    self.name, label, n, outcome.task, outcome.task)
        self._skip(label, f"{n} {outcome.task} updates without progress")
        del self._updates_in_row[label]
        return True

    def _skip(self, label: str, why: str) -> None:
        skip = dict(self.bb.get(keys.SKIP_LABELS) or {})
        skip[label] = why
        self.bb.set(keys.SKIP_LABELS, skip)
