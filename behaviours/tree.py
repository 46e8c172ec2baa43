"""The mission trees: tidy-up (learn from zero annotation, pick and place every object) and sentry.

    MissionLoop                          re-run per object until Find reports the scene clear
      PickAndPlace (Sequence, memory)
        PutDownHeld                      an object still held after a failed Place is put down first
        TFOD(find)   Find                sweep of n poses
        TFOD(servo)  LearnServo, Servo   L+ once, then 10 px
        TFOD(depth)  Depth               advance, Box_LS, 0.2 m (grasp depth: Box_LS on the whole approach)
        TFOD(grasp)  Grasp               0.16 m above, 5 px under the gripper, rotate pi/2, force grasp
        PlaceRetry   TFOD(place) Place[variant]   (the hot-swappable subtree)

With the head RGB-D map (`find.camera: head`, the paper's dynamic experiments) the map replaces Depth:
        PutDownHeld
        TFOD(find)   HeadFind            head sweep of n poses into the map; the nearest mapped object
        TFOD(servo)  GoToMapped, LearnServo, Servo    the base to it, the hand camera over it, 10 px
        MapDepth                         its depth from the map
        TFOD(grasp)  Grasp
        ForgetMapped                     it left its place in the map
        PlaceRetry   TFOD(place) Place[variant]   HeadFind of the target, GoToMapped, GoToPlacement, Release

The VOSVS benchmark's tree (`clickbot bench vosvs`, the paper's protocol) stops after Depth:
    MissionLoop
      VosvsAttempt (Sequence, memory)
        TFOD(find)   Find
        TFOD(servo)  LearnServo, Servo
        TFOD(depth)  Depth
        TFOD(grasp)  CloseAtDepth        Grasp's approach (turn, located top), closed there, opened, lifted back

Sentry mode is the same tree with Find's failure criterion discontinued, looking again every
find.sentry_period_s.
"""
from __future__ import annotations

import py_trees

from behaviours.blackboard import init_blackboard  # noqa: F401  (re-exported)
from behaviours.close_at_depth import CloseAtDepth
from behaviours.depth import Depth
from behaviours.find import Find
from behaviours.grasp import Grasp
from behaviours.head_find import HeadFind
from behaviours.learn_servo import LearnServo
from behaviours.mapped import ForgetMapped, GoToMapped, MapDepth
from behaviours.mission_loop import LoopLimits, MissionLoop
from behaviours.place import PutDownHeld, build_place
from behaviours.servo import Servo
from behaviours.tfod import TfodOnFailure


def servo_task(cfg, mapped: bool = False) -> py_trees.behaviour.Behaviour:
    return py_trees.composites.Sequence(name="ServoTask", memory=True, children=[
        *([GoToMapped(name="GoToMapped")] if mapped else []),
        LearnServo(name="LearnServo"), Servo(name="Servo", tolerance_px=cfg.servo.tolerance_depth_px)])


def pick_and_place(cfg, variant: str, sentry: bool = False) -> py_trees.behaviour.Behaviour:
    mapped = cfg.find.camera == "head"
    servo = servo_task(cfg, mapped)
    find = HeadFind(name="HeadFind", sentry=sentry) if mapped else Find(name="Find", sentry=sentry)
    depth = MapDepth(name="MapDepth") if mapped else TfodOnFailure("depth", Depth(name="Depth"))
    return py_trees.composites.Sequence(name="PickAndPlace", memory=True, children=[
        PutDownHeld(name="PutDownHeld"),
        TfodOnFailure("find", find),
        TfodOnFailure("servo", servo),
        depth,
        TfodOnFailure("grasp", Grasp(name="Grasp")),
        *([ForgetMapped(name="ForgetMapped")] if mapped else []),
        build_place(variant, cfg),
    ])


def mission_loop(child, limits: LoopLimits, name: str, **kwargs) -> MissionLoop:
    """The mission's loop around one pass (`child`), with the app's limits on retries."""
    return MissionLoop(child, max_attempts=limits.max_attempts, max_passes_per_object=limits.max_passes_per_object,
                       max_errors_in_row=limits.max_errors_in_row, max_updates_in_row=limits.max_updates_in_row,
                       name=name, **kwargs)


def tidy_up_tree(cfg, limits: LoopLimits, variant: str | None = None) -> MissionLoop:
    """The tidy-up: skipped objects get a second round, and objects learned but not found from where
    Find sweeps are looked for from `find.vantages_m` (the VOSVS protocol's loop does neither: it removes
    an object after its first full attempt; the head map sees from where the head looks)."""
    hand = cfg.find.camera != "head"
    return mission_loop(pick_and_place(cfg, variant or cfg.place.variant), limits, "TidyUp",
                        skip_done=hand, revisit_skipped=limits.revisit_skipped,
                        vantages=len(cfg.find.vantages_m) if hand else 0)


def sentry_tree(cfg, limits: LoopLimits, variant: str | None = None) -> MissionLoop:
    return mission_loop(pick_and_place(cfg, variant or cfg.place.variant, sentry=True), limits, "Sentry",
                        skip_done=cfg.find.camera != "head", sentry_period_s=cfg.find.sentry_period_s)


def vosvs_tree(cfg, limits: LoopLimits, variant: str | None = None) -> MissionLoop:
    """Find, Servo, Depth and a closing at the estimated depth per object (no grasp, no place)."""
    attempt = py_trees.composites.Sequence(name="VosvsAttempt", memory=True, children=[
        TfodOnFailure("find", Find(name="Find")),
        TfodOnFailure("servo", servo_task(cfg)),
        TfodOnFailure("depth", Depth(name="Depth")),
        TfodOnFailure("grasp", CloseAtDepth(name="CloseAtDepth")),
    ])
    return mission_loop(attempt, limits, "Vosvs")
