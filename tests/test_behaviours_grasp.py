"""Grasp's descent check, in a pinhole world: a camera looking straight down at an object's top.

Depth hands Grasp an estimate; Grasp descends to 0.16 m above it and servos the object under the
gripper. When the estimate came out far too far (Depth's box did not cover the object), the
descent has already put the fingertips beside the object, and the sideways servo pushes it off its
support. The box's growth over the descent says so; these tests pin that Grasp then goes back up
without a sideways move and fails with Depth's image and its own, and that a right estimate passes the check.
"""
import asyncio
from types import SimpleNamespace

import numpy as np
import py_trees
import pytest
from helpers import RotatingWorld

from app.config import load_config
from behaviours import keys
from behaviours.blackboard import init_blackboard
from behaviours.depth import DepthResult
from behaviours.failure import TaskAborted, TaskFailure
from behaviours.grasp import Grasp, fingertip_depth_in_camera, grasp_offset_in_camera
from behaviours.services import MissionServices
from behaviours.target import Target
from drivers import kinematics
from drivers.interface import Frame
from models.detector import Detection

CFG = load_config()
CAM = CFG.robot.hand_camera
WIDTH_M = 0.06                       # the object's top face, square


class Rotated(Exception):
    """The grasp went on to its rotation: the check passed and the servo converged."""


class PinholeWorld:
    """The robot (driver) and its detector (perception) in one: the object's top is `z_m` ahead on the
    optical axis, under the gripper's approach axis; every detection is the whole top face."""

    def __init__(self, z_m: float):
        self.z = self.z0 = z_m
        self.stamp = 0.0
        self.moves = []              # move_camera_by deltas
        self.twists = []             # move_camera velocities (the servo)

    def box(self):
        off = grasp_offset_in_camera()
        u, v = CAM.cx + CAM.fx * off[0] / self.z, CAM.cy + CAM.fy * off[1] / self.z
        half = CAM.fx * WIDTH_M / self.z / 2
        return (u - half, v - half, u + half, v + half)

    def camera_pose(self, camera="hand"):
        """The camera looks along odom's +z at the object; it has come z0 - z nearer."""
        pose = np.eye(4)
        pose[2, 3] = self.z0 - self.z
        return pose

    def frame(self):
        self.stamp += 0.04
        return Frame(image=np.full((CAM.height, CAM.width, 3), int(self.z * 1000) % 255, np.uint8),
                     stamp=self.stamp, camera_pose=self.camera_pose())

    # -- driver --------------------------------------------------------------------------------
    async def open_gripper(self, width_m=None):
        pass

    async def stop(self):
        pass

    async def move_camera_by(self, delta, speed=None, timeout=20.0):
        delta = np.asarray(delta, dtype=float)
        if delta[5]:
            raise Rotated()
        self.moves.append(delta)
        self.z -= delta[2]
        return delta

    async def move_camera(self, v):
        if v[5]:
            raise Rotated()                  # the turn for the grasp views: where these tests stop
        self.twists.append(np.asarray(v, dtype=float))

    def joint_state(self):
        return SimpleNamespace(stamp=self.stamp, position={})

    async def latest_frame(self, camera, newer_than=None, timeout=None):
        return self.frame()

    # -- perception ----------------------------------------------------------------------------
    async def detect(self, frame, labels=None, min_score=None, near=None):
        return [Detection(box=self.box(), label="marker", score=0.95)]


async def grasp_with_depth_estimate(true_m: float, estimated_m: float,
                                    moved_on_m: float = 0.0) -> tuple[PinholeWorld, Exception, Frame]:
    """Run Grasp from the end of a Depth that said `estimated_m` where the object is `true_m` away
    in its last frame, after which the camera moved on `moved_on_m` toward it."""
    init_blackboard(lplus=np.vstack([np.diag([-0.7 / CAM.fx, -0.7 / CAM.fy]), np.zeros((4, 2))]))
    world = PinholeWorld(true_m)
    depth_frame = world.frame()
    world.z -= moved_on_m
    bb = py_trees.blackboard.Client(name="test", namespace=keys.NAMESPACE)
    for key in (keys.TARGET, keys.DEPTH):
        bb.register_key(key=key, access=py_trees.common.Access.WRITE)
    depth_frame_box = PinholeWorld(true_m).box()
    bb.set(keys.TARGET, Target("marker", depth_frame_box, 0.95, depth_frame.stamp, np.eye(4)))
    bb.set(keys.DEPTH, DepthResult(depth_m=estimated_m, camera_pose=depth_frame.camera_pose, n_estimates=20,
                                   box=depth_frame_box, frame=depth_frame))
    leaf = Grasp("Grasp")
    leaf.setup(services=MissionServices(cfg=CFG, driver=world, perception=world))
    with pytest.raises(Exception) as raised:
        await leaf.run()
    return world, raised.value, depth_frame


async def test_a_depth_estimate_far_too_far_fails_the_grasp_and_backs_up_without_a_sideways_move():
    # Depth said 0.20 m, the top is 0.11 m away: the 4 cm descent leaves the fingertips 3 cm past it
    world, failure, depth_frame = await grasp_with_depth_estimate(true_m=0.11, estimated_m=0.20)
    assert isinstance(failure, TaskFailure) and failure.task == "grasp"
    assert "nearer than the fingertips" in failure.reason
    assert failure.images[0].stamp == depth_frame.stamp          # Depth's image and the one after the descent
    assert len(failure.images) == 2 and failure.images[1].stamp > depth_frame.stamp
    assert not world.twists                                      # no sideways servo step at all
    assert world.z == pytest.approx(0.11)                        # back up where Depth left the camera
    assert world.z - fingertip_depth_in_camera() > 0            # fingertips above the top again


async def test_a_right_depth_estimate_passes_the_descent_check():
    world, outcome, _ = await grasp_with_depth_estimate(true_m=0.20, estimated_m=0.20)
    assert isinstance(outcome, Rotated)                          # went on to rotate for the grasp plan
    assert world.z == pytest.approx(CFG.grasp.above_m)


async def test_an_estimate_a_little_too_far_is_within_the_box_error():
    # 2 cm too far: the fingertips are still 4 cm above the top after the descent; the servo goes on
    # (this world does not move the object with the servo's twists, so it ends as a stall, not as F)
    world, outcome, _ = await grasp_with_depth_estimate(true_m=0.18, estimated_m=0.20)
    assert not isinstance(outcome, TaskFailure), outcome
    assert world.twists


async def test_grasp_measures_its_descent_from_where_the_camera_went_after_depths_last_frame():
    """The camera moves on after Depth's last frame (22-24 mm in a learned-detector mission, while that
    frame was detected and the arm stopped). Grasp went 0.16 m above the estimate from where the
    camera had stopped, and the fingertips ended that much nearer: 0.100 m from a box's top,
    where the descent check (fed the move alone) then called a right box growth a far-too-far Depth."""
    world, outcome, _ = await grasp_with_depth_estimate(true_m=0.20, estimated_m=0.20, moved_on_m=0.024)
    assert isinstance(outcome, Rotated), outcome                 # the descent check passed
    assert world.z == pytest.approx(CFG.grasp.above_m)           # 0.16 m above the top, not 0.136


async def grasp_after_a_short_depth(locate_top: bool, partial_boxes=False, fail_on_disagreement=True, blocked=0,
                                    unseen=None):
    """Depth said 0.20 m for a top 0.26 m below the camera (learned clutter boxes gave Depths up to 26 cm
    short): run the whole Grasp in the rotating world; (world, the TaskFailure or None)."""
    cfg = load_config(overrides=[f"grasp.locate_top={str(locate_top).lower()}",
                                 f"grasp.disagreeing_views_fail={str(fail_on_disagreement).lower()}"])
    world = RotatingWorld(CAM, camera_height_m=0.30)
    world.partial_boxes, world.blocked, world.unseen = partial_boxes, blocked, unseen
    init_blackboard(lplus=np.vstack([np.diag([-0.7 / CAM.fx, -0.7 / CAM.fy]), np.zeros((4, 2))]))
    bb = py_trees.blackboard.Client(name="test", namespace=keys.NAMESPACE)
    for key in (keys.TARGET, keys.DEPTH):
        bb.register_key(key=key, access=py_trees.common.Access.WRITE)
    frame = await world.latest_frame("hand")
    box = world.box(frame.camera_pose)
    bb.set(keys.TARGET, Target("block", box, 0.95, frame.stamp, frame.camera_pose))
    bb.set(keys.DEPTH, DepthResult(depth_m=0.20, camera_pose=frame.camera_pose, n_estimates=20, box=box, frame=frame))
    leaf = Grasp("Grasp")
    leaf.setup(services=MissionServices(cfg=cfg, driver=world, perception=world))
    leaf.emit = lambda stage, label: asyncio.sleep(0)
    try:
        await leaf.run()
    except TaskAborted as aborted:
        world.aborted = aborted
    except TaskFailure as failure:
        return world, failure
    return world, None


async def test_the_rotation_views_put_the_fingers_around_an_object_depth_put_6_cm_too_near():
    world, _ = await grasp_after_a_short_depth(locate_top=True)
    assert world.held, world.closed_at
    assert np.linalg.norm(world.closed_at[:2]) < 0.01 and -0.04 < world.closed_at[2] < -0.005


async def test_without_them_the_fingers_close_above_it():
    world, _ = await grasp_after_a_short_depth(locate_top=False)
    assert world.closed_at is not None and not world.held and world.closed_at[2] > 0.02, world.closed_at


async def test_rotation_boxes_that_disagree_are_a_grasp_failure_with_a_view_to_annotate():
    world, failure = await grasp_after_a_short_depth(locate_top=True, partial_boxes=True)
    assert isinstance(failure, TaskFailure) and failure.task == "grasp" and "disagree" in failure.reason
    assert len(failure.images) == 1 and failure.labels == ("block",) and world.closed_at is None   # never closed
    world, failure = await grasp_after_a_short_depth(locate_top=True, partial_boxes=True, fail_on_disagreement=False)
    assert failure is None and world.closed_at is not None                        # closed by Depth's estimate


async def test_a_block_unseen_over_a_quarter_of_the_turn_is_still_held():
    # 0.2-0.45 rad without a detection: about 15 frames here (the rule before failed after 3)
    world, failure = await grasp_after_a_short_depth(locate_top=True, unseen=(0.2, 0.45))
    assert failure is None and world.held and world.aborted is None, (failure, world.closed_at)


async def test_a_block_unseen_for_more_than_rotate_max_gap_rad_is_a_grasp_failure():
    world, failure = await grasp_after_a_short_depth(locate_top=True, unseen=(0.3, 2.0))
    assert isinstance(failure, TaskFailure) and "not detected while rotating" in failure.reason
    assert len(failure.images) == 1 and failure.labels == ("block",) and world.closed_at is None   # never closed


async def test_fingers_that_do_not_close_close_again_a_quarter_turn_round_at_the_same_height():
    # seed 10's teddy: closed on along its arms, the fingers stayed at 135 mm, and lifted so they pinched it
    world, _ = await grasp_after_a_short_depth(locate_top=True, blocked=1)
    assert world.held and world.aborted is None and len(world.closings) == 2, world.closings
    (yaw0, tips0), (yaw1, tips1) = world.closings
    assert abs(abs(yaw1 - yaw0) - np.pi / 2) < 0.02, (yaw0, yaw1)
    assert np.linalg.norm(tips1 - tips0) < 0.002, (tips0, tips1)           # the same point, not lifted


async def test_fingers_blocked_across_both_sides_abort_open_and_lifted():
    world, _ = await grasp_after_a_short_depth(locate_top=True, blocked=2)
    assert not world.held and len(world.closings) == 2
    assert isinstance(world.aborted, TaskAborted) and "did not close" in world.aborted.reason
    assert kinematics.gripper_opening_m(world.q) == pytest.approx(0.1)      # opened again
    assert world.fingertips()[2] - world.closings[-1][1][2] == pytest.approx(CFG.grasp.lift_m, abs=1e-6)
