"""The driver's force grasp waits for the gripper to close, even when it starts late."""
from __future__ import annotations

import types

from drivers import kinematics
from drivers.interface import JointState
from drivers.motion import MotionControl


class LateGripper:
    """Joint states at 50 Hz of a gripper that starts closing `delay_s` after the command and stops
    at `stop_rad` (in clutter missions the fingers stayed at full opening 0.5-2 s, held by what they
    touched, before they closed)."""

    def __init__(self, delay_s: float, stop_rad: float = 0.3):
        self.t, self.commanded, self.delay, self.stop = 0.0, None, delay_s, stop_rad

    def q(self) -> float:
        if self.commanded is None or self.t < self.commanded + self.delay:
            return kinematics.HAND_MOTOR_OPEN_RAD
        return max(self.stop, kinematics.HAND_MOTOR_OPEN_RAD - 2.0 * (self.t - self.commanded - self.delay))

    def joint_state(self) -> JointState:
        return JointState(stamp=self.t, position={"hand_motor_joint": self.q()})

    def robot_time(self) -> float:
        return self.t

    async def next_state(self, timeout=None) -> None:
        self.t += 0.02

    async def wait_robot_seconds(self, seconds: float) -> None:
        self.t += seconds


def driver_with(state: LateGripper):
    ns = types.SimpleNamespace(state=state, require_connected=lambda: None,
                               gripper=types.SimpleNamespace(grasp_force_n=10.0),
                               ctl=types.SimpleNamespace(held_min_opening_m=0.004))
    ns.publish = lambda key, payload: setattr(state, "commanded", state.t)
    ns._wait_gripper_still = lambda **kw: MotionControl._wait_gripper_still(ns, **kw)
    return ns


async def test_a_grasp_that_starts_late_returns_closed_not_at_full_opening():
    for delay in (0.0, 0.7):
        state = LateGripper(delay)
        result = await MotionControl.grasp(driver_with(state), 10.0)
        assert abs(result.opening_m - kinematics.gripper_opening_m(0.3)) < 1e-6, (delay, result)
        assert result.held
