"""Place's last approach and the leaf error policy.

Arriving under the gripper, the bin passes behind the held object: Place then moves the last few cm
open loop from the last box. These tests pin the geometry of that decision (which vanishing counts as
"hidden by the held object") and the direction of the final move (the same as the servo law's, for the
learned negative-diagonal L+ in the optical frame). A defect in a leaf (AttributeError, TypeError ...)
must stop the mission instead of being retried as a task failure.
"""
import asyncio

import numpy as np
import py_trees
import pytest
from py_trees.common import Status

from app.config import load_config
from behaviours.async_task import AsyncTask
from behaviours.blackboard import init_blackboard
from behaviours import keys
from behaviours.place import PutDownHeld, final_approach, hidden_by_held_object
from behaviours.services import MissionServices
from models.servo import control

CAM = load_config().robot.hand_camera


def test_a_target_vanishing_next_to_the_gripper_is_hidden_far_away_is_not():
    s_drop = np.array([320.0, 220.0])
    near = (321, 191, 425, 295)                     # centre 53 px from the gripper, box 104 px
    far = (500, 300, 560, 360)                      # centre 250 px away, box 60 px
    assert hidden_by_held_object(near, s_drop)
    assert not hidden_by_held_object(far, s_drop)
    held = (240, 0, 400, 290)                        # a big held box in front of the camera
    at_its_edge = (405, 200, 470, 280)               # the bin's last box, next to it, far from the gripper
    assert hidden_by_held_object(at_its_edge, s_drop, held)
    assert not hidden_by_held_object(far, s_drop, held)


def test_final_approach_moves_the_camera_like_the_servo_law_by_the_pinhole_distance():
    s_drop = np.array([320.0, 220.0])
    box = (340.0, 200.0, 440.0, 300.0)              # centre (390, 250): 70 px right, 30 px down of the gripper
    move = final_approach(box, s_drop, 0.6, CAM)
    assert move[0] == pytest.approx(70 * 0.6 / CAM.fx) and move[1] == pytest.approx(30 * 0.6 / CAM.fy)
    assert not np.any(move[2:])
    lplus = np.zeros((6, 2))
    lplus[0, 0] = lplus[1, 1] = -0.6 / CAM.fx       # what LearnServo learns at 0.6 m (optical frame)
    v = control(lplus, np.array([70.0, 30.0]))
    assert np.allclose(v[:2], move[:2])              # same direction and size as one full servo step


class Broken(AsyncTask):
    task_name = "servo"

    async def run(self) -> None:
        None.box                                    # a defect in the leaf's code


class NullDriver:
    def __init__(self):
        self.opened = 0

    async def stop(self):
        pass

    async def open_gripper(self, width_m=None):
        self.opened += 1


async def test_a_defect_in_a_leaf_stops_the_mission_instead_of_failing_the_task():
    init_blackboard()
    leaf = Broken("Broken")
    tree = py_trees.trees.BehaviourTree(leaf)
    tree.setup(services=MissionServices(cfg=load_config(), driver=NullDriver(), perception=None, learner=None))
    tree.tick()
    await asyncio.sleep(0.05)
    with pytest.raises(RuntimeError, match="Broken: AttributeError"):
        tree.tick()
    assert leaf.status != Status.FAILURE


async def test_an_object_still_held_after_a_failed_place_is_put_down_before_the_next_find():
    init_blackboard()
    bb = py_trees.blackboard.Client(name="test", namespace=keys.NAMESPACE)
    bb.register_key(key=keys.HOLDING, access=py_trees.common.Access.WRITE)
    driver = NullDriver()
    leaf = PutDownHeld("PutDownHeld")
    tree = py_trees.trees.BehaviourTree(leaf)
    tree.setup(services=MissionServices(cfg=load_config(), driver=driver, perception=None, learner=None))
    for holding, opened in ((None, 0), ("cracker_box", 1)):
        bb.set(keys.HOLDING, holding)
        tree.tick()
        await asyncio.sleep(0.05)
        tree.tick()
        assert leaf.status == Status.SUCCESS
        assert driver.opened == opened and bb.get(keys.HOLDING) is None
