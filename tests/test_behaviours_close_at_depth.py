"""CloseAtDepth (the VOSVS benchmark's depth test), in pinhole worlds. By default it makes Grasp's
approach first, so a Depth estimate 6 cm short still closes on the block (fingertips between its top
and its support) and the camera comes back up; with grasp.close_locate_top off the gripper is brought
over the box Depth ended on, lowered so the fingertips pass the estimated top by grasp.close_reach_m,
closed, and the closing is reported before the gripper opens and goes back up."""
import numpy as np
import py_trees
import pytest
from helpers import RotatingWorld

from app.config import load_config
from behaviours import keys
from behaviours.blackboard import init_blackboard
from behaviours.close_at_depth import CloseAtDepth, point_on_ray
from behaviours.depth import DepthResult
from behaviours.failure import TaskAborted
from behaviours.grasp import fingertip_depth_in_camera, grasp_offset_in_camera
from behaviours.services import MissionServices
from behaviours.target import Target
from drivers.interface import GraspResult

CFG = load_config()
DEPTH_ONLY = load_config(overrides=["grasp.close_locate_top=false"])
CAM = CFG.robot.hand_camera


class Robot:
    """Camera looking along odom +z (so no floor cut); records every call in order."""

    def __init__(self):
        self.position = np.zeros(3)
        self.calls = []

    def camera_pose(self, camera="hand"):
        pose = np.eye(4)
        pose[:3, 3] = self.position
        return pose

    async def open_gripper(self, width_m=None):
        self.calls.append(("open",))

    async def stop(self):
        pass

    async def move_camera_by(self, delta, speed=None, timeout=20.0):
        delta = np.asarray(delta, float)
        self.position += delta[:3]
        self.calls.append(("move", delta.copy()))
        return delta

    async def grasp(self, force_n):
        self.calls.append(("grasp", self.position.copy()))
        return GraspResult(held=False, opening_m=0.0)


def with_target(label, box, depth: DepthResult | None, camera_pose=None):
    bb = py_trees.blackboard.Client(name="test", namespace=keys.NAMESPACE)
    for key in (keys.TARGET, keys.DEPTH):
        bb.register_key(key=key, access=py_trees.common.Access.WRITE)
    bb.set(keys.TARGET, Target(label, box, 0.95, 0.0, np.eye(4) if camera_pose is None else camera_pose))
    bb.set(keys.DEPTH, depth)


async def close_on(box, depth_m):
    init_blackboard()
    robot, events = Robot(), []
    with_target("mug", box, DepthResult(depth_m=depth_m, camera_pose=np.eye(4), n_estimates=10, box=box)
                if box else None)

    def on_event(stage, label):
        events.append((stage, label, [c[0] for c in robot.calls]))
    leaf = CloseAtDepth("CloseAtDepth")
    leaf.setup(services=MissionServices(cfg=DEPTH_ONLY, driver=robot, perception=None, on_event=on_event))
    await leaf.run()
    return robot, events


@pytest.mark.parametrize("width_m", [0.05, 0.18])      # 0.18: wider than the gripper opens, closed on all the same
async def test_a_depth_6_cm_short_closes_on_the_block_where_the_turn_located_its_top_and_comes_back_up(width_m):
    # Depth said 0.20 m for a top 0.26 m below the camera; the closing at Depth's estimate alone ends 6 cm above it
    assert width_m < CFG.robot.gripper.max_opening_m or width_m > CFG.robot.gripper.max_opening_m + 0.02
    init_blackboard(lplus=np.vstack([np.diag([-0.7 / CAM.fx, -0.7 / CAM.fy]), np.zeros((4, 2))]))
    world, events = RotatingWorld(CAM, camera_height_m=0.30, width_m=width_m), []
    frame = await world.latest_frame("hand")
    box = world.box(frame.camera_pose)
    with_target("block", box, DepthResult(depth_m=0.20, camera_pose=frame.camera_pose, n_estimates=20, box=box,
                                          frame=frame), frame.camera_pose)

    async def on_event(stage, label):
        events.append((stage, label))
    leaf = CloseAtDepth("CloseAtDepth")
    leaf.setup(services=MissionServices(cfg=CFG, driver=world, perception=world, on_event=on_event))
    await leaf.run()
    assert events == [("closed", "block")]
    assert np.linalg.norm(world.closed_at[:2]) < 0.01, world.closed_at            # over the block's top
    assert -world.height < world.closed_at[2] < 0, world.closed_at                # below its top, above the floor
    assert world.closed_at[2] == pytest.approx(-CFG.grasp.close_reach_m, abs=0.005)
    assert world.pose[2, 3] == pytest.approx(0.30, abs=1e-6)                      # back at the height it started


async def test_the_fingertips_close_past_the_estimated_top_under_the_box_and_come_back():
    box = (CAM.cx + 20, CAM.cy - 40, CAM.cx + 60, CAM.cy)          # centre 40 px right, 20 px up
    robot, events = await close_on(box, 0.20)
    top = point_on_ray(((box[0] + box[2]) / 2, (box[1] + box[3]) / 2), 0.20, CAM)
    (_, at), = [c for c in robot.calls if c[0] == "grasp"]
    grip = at + grasp_offset_in_camera()            # the grasp centre when the gripper closed
    assert grip[:2] == pytest.approx(top[:2], abs=1e-9)
    tips = at[2] + fingertip_depth_in_camera()
    assert tips - top[2] == pytest.approx(CFG.grasp.close_reach_m, abs=1e-9)
    assert events == [("closed", "mug", ["open", "move", "move", "grasp"])]     # reported once closed
    assert robot.calls[-2][0] == "open" and robot.position == pytest.approx(np.zeros(3))   # opened, back


async def test_without_a_depth_there_is_nothing_to_close_on():
    with pytest.raises(TaskAborted, match="no target, depth or box"):
        await close_on(None, 0.2)
