"""CloseAtDepth (the VOSVS benchmark's depth test), in a pinhole world: the gripper is brought over the
box Depth ended on, lowered so the fingertips pass the estimated top by grasp.close_reach_m, closed,
and the closing is reported before the gripper opens and goes back up."""
import numpy as np
import py_trees
import pytest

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


async def close_on(box, depth_m):
    init_blackboard()
    robot, events = Robot(), []
    bb = py_trees.blackboard.Client(name="test", namespace=keys.NAMESPACE)
    for key in (keys.TARGET, keys.DEPTH):
        bb.register_key(key=key, access=py_trees.common.Access.WRITE)
    bb.set(keys.TARGET, Target("mug", box, 0.95, 0.0, np.eye(4)))
    bb.set(keys.DEPTH, DepthResult(depth_m=depth_m, camera_pose=np.eye(4), n_estimates=10, box=box) if box else None)

    def on_event(stage, label):
        events.append((stage, label, [c[0] for c in robot.calls]))
    leaf = CloseAtDepth("CloseAtDepth")
    leaf.setup(services=MissionServices(cfg=CFG, driver=robot, perception=None, on_event=on_event))
    await leaf.run()
    return robot, events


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
