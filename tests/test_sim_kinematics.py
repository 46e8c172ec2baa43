"""Forward kinematics, Jacobian and URDF of drivers/kinematics agree with each other and with pybullet."""
import math

import numpy as np
import pybullet as p
import pytest

from drivers import kinematics as k


def _random_joints(seed: int) -> dict[str, float]:
    rng = np.random.default_rng(seed)
    return {n: float(rng.uniform(*k.joint_limits(n))) for n in k.ARM_JOINTS + k.HEAD_JOINTS}


def test_look_down_pose_points_hand_camera_at_floor():
    q = k.pose_joints("find_floor")
    for lift in (0.1, 0.4, 0.69):
        q["arm_lift_joint"] = lift
        cam = k.camera_pose(q, np.eye(4))
        assert cam[:3, 2] @ np.array([0, 0, -1.0]) > math.cos(math.radians(0.5))   # optical axis down
        assert cam[:3, 1] @ np.array([-1.0, 0, 0]) > 0.999                          # image up = forward
    low = k.camera_pose({**q, "arm_lift_joint": 0.1}, np.eye(4))[2, 3]
    high = k.camera_pose({**q, "arm_lift_joint": 0.6}, np.eye(4))[2, 3]
    assert high - low == pytest.approx(0.5)


def test_fk_matches_pybullet_loaded_from_urdf(tmp_path):
    path = k.write_urdf(tmp_path / "robot.urdf")
    cid = p.connect(p.DIRECT)
    try:
        rid = p.loadURDF(str(path), useFixedBase=True, physicsClientId=cid)
        info = [p.getJointInfo(rid, i, physicsClientId=cid) for i in range(p.getNumJoints(rid, physicsClientId=cid))]
        joints = {i[1].decode(): i[0] for i in info}
        links = {i[12].decode(): i[0] for i in info}
        for seed in range(3):
            q = _random_joints(seed)
            base = (0.3 * seed, -0.2, 0.7 * seed - 1.0)
            for name, v in q.items():
                p.resetJointState(rid, joints[name], v, physicsClientId=cid)
            p.resetJointState(rid, joints["torso_lift_joint"], 0.5 * q["arm_lift_joint"], physicsClientId=cid)
            for name, v in zip(k.VIRTUAL_BASE_JOINTS, base):
                p.resetJointState(rid, joints[name], v, physicsClientId=cid)
            for camera, link in k.CAMERA_LINKS.items():
                state = p.getLinkState(rid, links[link], computeForwardKinematics=True, physicsClientId=cid)
                rot = np.array(p.getMatrixFromQuaternion(state[5])).reshape(3, 3)
                fk = k.camera_pose(q, k.base_pose_matrix(*base), camera)
                np.testing.assert_allclose(fk[:3, 3], state[4], atol=1e-6)
                np.testing.assert_allclose(fk[:3, :3], rot, atol=1e-5)
    finally:
        p.disconnect(cid)


def test_jacobian_matches_finite_differences():
    q = _random_joints(7)
    jac = k.jacobian(q)
    assert jac.shape == (6, len(k.JACOBIAN_DOFS))
    eps = 1e-6

    def pose(d):
        qq = {**q, **{n: d[n] for n in k.ARM_JOINTS}}
        return k.camera_pose(qq, k.base_pose_matrix(d["base_x"], d["base_y"], d["base_yaw"]))

    d0 = {n: q.get(n, 0.0) for n in k.JACOBIAN_DOFS}
    t0 = pose(d0)
    for i, name in enumerate(k.JACOBIAN_DOFS):
        delta = np.linalg.inv(t0) @ pose({**d0, name: d0[name] + eps})
        w = (delta[:3, :3] - delta[:3, :3].T) / 2 / eps
        numeric = np.r_[delta[:3, 3] / eps, w[2, 1], w[0, 2], w[1, 0]]
        np.testing.assert_allclose(jac[:, i], numeric, atol=1e-5, err_msg=name)


def test_bad_input_is_named():
    with pytest.raises(KeyError, match="arm_flex_joint"):
        k.camera_pose({"arm_lift_joint": 0.1}, np.eye(4))
    with pytest.raises(ValueError, match="unknown camera"):
        k.camera_pose(k.pose_joints("go"), np.eye(4), camera="tail")
    with pytest.raises(ValueError, match="unknown pose"):
        k.pose_joints("dance")
    assert k.gripper_opening_m(k.hand_motor_position(0.05)) == pytest.approx(0.05)
