"""Every object the scenes use can be force-grasped and lifted by the simulated gripper (slow sweep), and
the scorer measures how far a closing is turned from an object's narrow side."""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pybullet as pb
import pytest

from app.config import load_config
from app.evaluation.scorer import closed_on_object
from drivers import kinematics as kin
from sim_driver import objects as ob
from sim_driver.world import SimWorld

TINY = ["robot.hand_camera.width=64", "robot.hand_camera.height=48", "robot.hand_camera.fx=20.55",
        "robot.hand_camera.fy=20.55", "robot.hand_camera.cx=32.0", "robot.hand_camera.cy=24.0"]


def tips_below_top(o, below_m: float) -> tuple[dict, np.ndarray]:
    """The find_floor arm pose lowered until the fingertips are `below_m` below the top of `o` (standing
    on the floor), and its grasp point in the world."""
    q = kin.pose_joints("find_floor")
    q["arm_lift_joint"] = 0.0
    tip0 = kin.link_pose("hand_palm_link", q)[2, 3] - kin.FINGER_LENGTH
    q["arm_lift_joint"] = 2 * o.half_extents[2] - below_m - tip0
    return q, kin.link_pose("hand_grasp_frame", q)[:3, 3]


def lower_and_grasp(w: SimWorld, q: dict) -> None:
    """Move the arm to `q` in 3 s, let it settle, then close with 10 N."""
    w.robot.set_joint_trajectory(w.sim_time, list(kin.ARM_JOINTS), [(3.0, [q[n] for n in kin.ARM_JOINTS])])
    for _ in range(240 * 4):
        w.step()
    w.robot.grasp(10.0)
    for _ in range(240):
        w.step()


def grasp_and_lift(w: SimWorld, s: ob.ObjectSpec, yaw: float) -> tuple[bool, float]:
    """Object under the grasp frame, fingertips up to 6 cm below its top, 10 N grasp, lift 0.3 m."""
    w.reset("empty", 0)
    o = ob.spawn(s, w.cid, (0.0, 0.0))
    w._objects[o.body] = o
    q, g = tips_below_top(o, min(0.06, 2 * o.half_extents[2] - 0.008))
    rz = kin.axis_angle_matrix((0, 0, 1), yaw)
    xy = g[:2] - (rz @ o.center_offset)[:2]
    pb.resetBasePositionAndOrientation(o.body, [xy[0], xy[1], o.half_extents[2] - o.center_offset[2] + 0.001],
                                       pb.getQuaternionFromEuler([0, 0, yaw]), physicsClientId=w.cid)
    lower_and_grasp(w, q)
    w.robot.set_joint_trajectory(w.sim_time, ["arm_lift_joint"], [(2.0, [q["arm_lift_joint"] + 0.3])])
    for _ in range(240 * 3):
        w.step()
    c = w.contacts()
    return c["held"] == o.body, c["opening_m"]


@pytest.mark.slow
def test_every_scene_object_can_be_grasped_in_some_orientation():
    w = SimWorld(load_config(None, TINY), "empty", 0)
    try:
        results = {}
        for s in ob.scene_objects() + [ob.cup_spec("red")]:
            results[s.label] = [grasp_and_lift(w, s, yaw)[0] for yaw in (0.0, math.pi / 2)]
        print({k: v for k, v in results.items()})
        print("held", sum(sum(v) for v in results.values()), "of", 2 * len(results))
        assert all(any(v) for v in results.values()), {k: v for k, v in results.items() if not any(v)}
    finally:
        w.close()


def test_the_scorer_measures_the_closing_from_the_narrow_side_whatever_the_object_heading():
    from scipy.spatial.transform import Rotation

    from app.evaluation.scorer import closing_off_narrow_deg

    sponge = (0.11, 0.07, 0.03)                                   # narrow side along its local y
    turned = Rotation.from_euler("z", 30, degrees=True).as_quat()
    assert closing_off_narrow_deg((0.0, 1.0, 0.0), (0, 0, 0, 1), sponge) < 1e-6
    assert abs(closing_off_narrow_deg((0.0, 1.0, 0.0), turned, sponge) - 30.0) < 1e-6
    assert abs(closing_off_narrow_deg((1.0, 0.0, 0.0), turned, sponge) - 60.0) < 1e-6
    # lying on its side (rolled about x): local z is now horizontal and narrower than x
    rolled = Rotation.from_euler("x", 90, degrees=True).as_quat()
    assert closing_off_narrow_deg((0.0, 1.0, 0.0), rolled, sponge) < 1e-6   # local z points along world y


def _box_corners(centre, size):
    half = np.asarray(size) / 2
    return np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half + centre


def test_a_tall_object_is_between_the_fingers_once_they_reach_below_its_top_not_before():
    from sim_driver.world import between_fingers

    pot = (0.12, 0.12, 0.10)                       # palm frame: z from the palm down along the fingers
    tips = kin.FINGER_LENGTH
    below_top = lambda d: (0.0, 0.0, tips - d + pot[2] / 2)   # noqa: E731 -- fingertips d below its top
    assert between_fingers(_box_corners(below_top(0.012), pot), opening_m=0.121)
    assert not between_fingers(_box_corners(below_top(-0.005), pot), opening_m=0.121)     # closed above it
    beside = np.add(below_top(0.012), (0.0, 0.07, 0.0))
    assert not between_fingers(_box_corners(beside, pot), opening_m=0.121)                 # off the opening


def test_the_simulator_reports_a_pot_between_fingers_closed_12_mm_below_its_top():
    """4 mm off the gripper's centre, the 3 kg pot stops the geared fingers when the first one touches
    it (as on the benchmark's pot and mug): contact on one side only, and the pot is between the
    fingers by its height (the scorer's DE test); fingers closed above its top are not around it."""
    w = SimWorld(load_config(None, TINY), "empty", 0)
    try:
        w.reset("empty", 0)
        s = ob.spec("cast_iron_pot")
        o = ob.spawn(s, w.cid, (0.0, 0.0))
        w._objects[o.body] = o
        results = {}
        for below in (0.012, -0.01):
            q, g = tips_below_top(o, below)
            pb.resetBasePositionAndOrientation(o.body, [g[0], g[1] + 0.004, o.half_extents[2] + 0.001], [0, 0, 0, 1],
                                               physicsClientId=w.cid)
            w.robot.set_gripper_opening(kin.MAX_OPENING_M)
            lower_and_grasp(w, q)
            results[below] = w.contacts()
        closed = results[0.012]
        assert o.body in closed["between_fingers"], closed
        assert (o.body in closed["left_finger"]) != (o.body in closed["right_finger"]), closed   # one side
        assert o.body not in results[-0.01]["between_fingers"], results[-0.01]
    finally:
        w.close()


def test_fingers_resting_at_the_full_opening_have_not_closed_on_the_object():
    """bench vosvs seed 2: the 220 mm plate and the 300 mm tray were touched by both fingers at the full
    135 mm opening (the fingers on them, not around them) and scored as closed on; the 3 kg pot, closed
    from one side to 125 mm, is."""
    resting = SimpleNamespace(opening_m=kin.MAX_OPENING_M, between_fingers=[7], left_finger=[7], right_finger=[7])
    assert not closed_on_object(resting, [7])
    pot = SimpleNamespace(opening_m=0.1254, between_fingers=[7], left_finger=[], right_finger=[7])
    assert closed_on_object(pot, [7])
    assert not closed_on_object(pot, [8])                                   # another body's closing
