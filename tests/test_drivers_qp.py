"""Whole-body QP: realises feasible camera twists and never commands past joint or velocity limits."""
import numpy as np
import pytest

from drivers import kinematics
from drivers.whole_body_qp import WholeBodyQP

DOFS = list(kinematics.JACOBIAN_DOFS)
N_BASE = len(kinematics.BASE_DOFS)


def _qp(dt=0.05):
    lo = np.array([-1e30] * N_BASE + [kinematics.joint_limits(n)[0] for n in kinematics.ARM_JOINTS])
    hi = np.array([1e30] * N_BASE + [kinematics.joint_limits(n)[1] for n in kinematics.ARM_JOINTS])
    vmax = np.array([kinematics.velocity_limit(n) for n in DOFS])
    return WholeBodyQP(DOFS, lo, hi, vmax, damping=1e-4, dt=dt), lo, hi, vmax


def _q(pose="find_floor"):
    joints = kinematics.pose_joints(pose)
    return joints, np.array([0.0] * N_BASE + [joints[n] for n in kinematics.ARM_JOINTS])


def test_feasible_twist_is_realised():
    qp, *_ = _qp()
    joints, qvec = _q()
    J = kinematics.jacobian(joints, "hand")
    for twist in (np.array([0.05, 0, 0, 0, 0, 0]), np.array([0, -0.03, 0.02, 0, 0, 0.1]),
                  np.array([0.01, 0.01, -0.02, 0.05, -0.05, 0.0])):
        res = qp.solve(J, twist, qvec)
        assert res.status == "solved"
        np.testing.assert_allclose(J @ res.qdot, twist, atol=2e-3)


def test_joint_position_limits_become_velocity_bounds():
    qp, lo, hi, vmax = _qp(dt=0.05)
    joints, qvec = _q()
    # arm_lift at its top: a camera motion "up" (against the optical axis, camera looks down) must
    # not raise arm_lift past 0.69 m within one period
    joints["arm_lift_joint"] = 0.69 - 0.001
    qvec[N_BASE] = joints["arm_lift_joint"]
    J = kinematics.jacobian(joints, "hand")
    res = qp.solve(J, np.array([0, 0, -0.1, 0, 0, 0]), qvec)
    assert qvec[N_BASE] + res.qdot[N_BASE] * qp.dt <= 0.69 + 1e-6
    for _ in range(50):   # random twists from random configurations: every command stays inside
        rng = np.random.default_rng(_)
        q = lo[N_BASE:] + rng.random(len(kinematics.ARM_JOINTS)) * (hi[N_BASE:] - lo[N_BASE:])
        joints = {**joints, **dict(zip(kinematics.ARM_JOINTS, q))}
        qv = np.concatenate([np.zeros(N_BASE), q])
        res = qp.solve(kinematics.jacobian(joints, "hand"), rng.normal(size=6) * 0.5, qv)
        nxt = qv + res.qdot * qp.dt
        assert np.all(nxt[N_BASE:] >= lo[N_BASE:] - 1e-6) and np.all(nxt[N_BASE:] <= hi[N_BASE:] + 1e-6)
        assert np.all(np.abs(res.qdot) <= vmax + 1e-6)


def test_velocity_limits_hold_for_a_fast_twist():
    qp, _, _, vmax = _qp()
    joints, qvec = _q()
    res = qp.solve(kinematics.jacobian(joints, "hand"), np.array([2.0, 0, 0, 0, 0, 0]), qvec)
    assert np.all(np.abs(res.qdot) <= vmax + 1e-6)
    assert np.linalg.norm(res.residual) > 0.5       # 2 m/s is not reachable: the residual says so


def test_outside_a_limit_only_motion_back_is_allowed():
    qp, lo, hi, _ = _qp()
    qvec = np.zeros(len(DOFS))
    qvec[N_BASE] = -0.05                            # arm_lift below 0
    lo_v, hi_v = qp.bounds(qvec)
    assert lo_v[N_BASE] >= 0.0 and hi_v[N_BASE] >= lo_v[N_BASE]


def test_bad_input_is_a_clear_error():
    qp, *_ = _qp()
    with pytest.raises(ValueError, match="6x8"):
        qp.solve(np.zeros((6, 7)), np.zeros(6), np.zeros(8))
    with pytest.raises(ValueError, match="finite"):
        qp.solve(np.zeros((6, 8)), np.array([np.nan, 0, 0, 0, 0, 0]), np.zeros(8))
    with pytest.raises(ValueError, match="limits"):
        WholeBodyQP(["a"], [1.0], [0.0], [1.0])


def test_solve_prints_nothing(capfd):
    qp, *_ = _qp()
    joints, qvec = _q()
    for _ in range(5):
        qp.solve(kinematics.jacobian(joints, "hand"), np.array([0.01, 0, 0, 0, 0, 0]), qvec)
    out, _ = capfd.readouterr()
    assert out == ""
