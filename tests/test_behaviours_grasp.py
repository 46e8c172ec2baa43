"""Grasp's descent check, in a pinhole world: a camera looking straight down at an object's top.

Depth hands Grasp an estimate; Grasp descends to 0.16 m above it and servos the object under the
gripper. When the estimate came out far too far (Depth's box did not cover the object), the
descent has already put the fingertips beside the object, and the sideways servo pushes it off its
support. The box's growth over the descent says so; these tests pin that Grasp then goes back up
without a sideways move and fails with Depth's image and its own, and that a right estimate passes the check.
"""
from types import SimpleNamespace

import numpy as np
import py_trees
import pytest

from app.config import load_config
from behaviours import keys
from behaviours.blackboard import init_blackboard
from behaviours.depth import DepthResult
from behaviours.failure import TaskFailure
from behaviours.grasp import Grasp, fingertip_depth_in_camera, grasp_offset_in_camera
from behaviours.services import MissionServices
from behaviours.target import Target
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

    async def move_camera_by(self, delta, speed=0.05, timeout=20.0):
        delta = np.asarray(delta, dtype=float)
        if delta[5]:
            raise Rotated()
        self.moves.append(delta)
        self.z -= delta[2]
        return delta

    async def move_camera(self, v):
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


class StillCamera:
    """A driver whose camera stays at `pose` and records the moves asked of it."""

    def __init__(self, pose):
        self.pose, self.moves = pose, []

    def camera_pose(self, camera="hand"):
        return self.pose

    async def move_camera_by(self, delta, speed=0.05, timeout=20.0):
        self.moves.append(np.asarray(delta, dtype=float))
        return np.asarray(delta, dtype=float)


def located_grasp(views_and_poses, pose):
    init_blackboard()
    leaf = Grasp("Grasp")
    driver = StillCamera(pose)
    leaf.setup(services=MissionServices(cfg=CFG, driver=driver, perception=None))
    views = [(0.0, box) for box in views_and_poses[0]]
    return leaf, driver, views


async def test_grasp_moves_the_gripper_over_the_top_the_rotation_located_and_lowers_to_its_depth():
    """Depth said 0.16 m for a top 0.20 m below: the servo left the object 15 mm off the gripper axis;
    the rotation views (2 px jitter) locate it and Grasp moves sideways over it before lowering."""
    from test_grasp_plan import rotation_views
    from behaviours.grasp import gripper_pixel
    offset = grasp_offset_in_camera()
    start = np.diag([1.0, -1.0, -1.0, 1.0])
    start[2, 3] = 0.5
    s_grip = gripper_pixel(offset, 0.16, CAM)
    top = (start @ np.append(np.array([(s_grip[0] - CAM.cx) / CAM.fx, (s_grip[1] - CAM.cy) / CAM.fy, 1.0]) * 0.2,
                             1.0))[:3]
    boxes, poses = rotation_views(top, start, CAM, jitter_px=2.0, rng=np.random.default_rng(0))
    leaf, driver, views = located_grasp((boxes, poses), poses[-1])
    d = await leaf.over_located_top("marker", views, poses, offset, 0.16)
    assert d == pytest.approx(0.20, abs=0.01)
    (move,) = driver.moves
    after = poses[-1].copy()
    after[:3, 3] += after[:3, :3] @ move[:3]
    assert np.linalg.norm((np.linalg.inv(after) @ np.append(top, 1.0))[:2] - offset[:2]) < 0.005
    assert np.linalg.norm(move[:2]) == pytest.approx(0.015, abs=0.004) and not move[2:].any()


async def test_grasp_keeps_depths_estimate_when_the_rotation_views_disagree():
    from test_grasp_plan import rotation_views
    start = np.diag([1.0, -1.0, -1.0, 1.0])
    start[2, 3] = 0.5
    boxes, poses = rotation_views(np.array([0.0, 0.06, 0.3]), start, CAM)
    boxes[3] = tuple(v + 40.0 for v in boxes[3])                 # one box on something else
    leaf, driver, views = located_grasp((boxes, poses), poses[-1])
    assert await leaf.over_located_top("marker", views, poses, grasp_offset_in_camera(), 0.17) == 0.17
    assert not driver.moves
