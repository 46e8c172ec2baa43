"""The mission trees: tidy-up (learn from zero annotation, pick and place every object) and sentry.

    MissionLoop                          re-run per object until Find reports the scene clear
      PickAndPlace (Sequence, memory)
        PutDownHeld                      an object still held after a failed Place is put down first
        TFOD(find)   Find                sweep of n poses
        TFOD(servo)  LearnServo, Servo   L+ once, then 10 px
        TFOD(depth)  Depth               advance, Box_LS, 0.2 m (grasp depth: Box_LS on the whole approach)
        TFOD(grasp)  Grasp               0.16 m above, 5 px under the gripper, rotate pi/2, force grasp
        PlaceRetry   TFOD(place) Place[variant]   (the hot-swappable subtree)

Sentry mode is the same tree with Find's failure criterion discontinued, looking again every
find.sentry_period_s.
"""
from __future__ import annotations

import py_trees

from behaviours.blackboard import init_blackboard  # noqa: F401  (re-exported)
from behaviours.depth import Depth
from behaviours.find import Find
from behaviours.grasp import Grasp
from behaviours.learn_servo import LearnServo
from behaviours.mission_loop import LoopLimits, MissionLoop
from behaviours.place import PutDownHeld, build_place
from behaviours.servo import Servo
from behaviours.tfod import TfodOnFailure


def pick_and_place(cfg, variant: str, sentry: bool = False) -> py_trees.behaviour.Behaviour:
    servo = py_trees.composites.Sequence(name="ServoTask", memory=True, children=[
        LearnServo(name="LearnServo"), Servo(name="Servo", tolerance_px=cfg.servo.tolerance_depth_px)])
    return py_trees.composites.Sequence(name="PickAndPlace", memory=True, children=[
        PutDownHeld(name="PutDownHeld"),
        TfodOnFailure("find", Find(name="Find", sentry=sentry)),
        TfodOnFailure("servo", servo),
        TfodOnFailure("depth", Depth(name="Depth")),
        TfodOnFailure("grasp", Grasp(name="Grasp")),
        build_place(variant, cfg),
    ])


def tidy_up_tree(cfg, limits: LoopLimits, variant: str | None = None) -> MissionLoop:
    return MissionLoop(pick_and_place(cfg, variant or cfg.place.variant),
                       max_attempts=limits.max_attempts, max_passes_per_object=limits.max_passes_per_object,
                       max_errors_in_row=limits.max_errors_in_row, name="TidyUp")


def sentry_tree(cfg, limits: LoopLimits, variant: str | None = None) -> MissionLoop:
    return MissionLoop(pick_and_place(cfg, variant or cfg.place.variant, sentry=True),
                       max_attempts=limits.max_attempts, max_passes_per_object=limits.max_passes_per_object,
                       max_errors_in_row=limits.max_errors_in_row,
                       sentry_period_s=cfg.find.sentry_period_s, name="Sentry")
