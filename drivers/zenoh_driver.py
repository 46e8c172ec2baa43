"""The async `RobotDriver` over zenoh: the one implementation behind the simulator and the HSR.

Three parts, each built from the config it needs:
- `ZenohTransport` (drivers/zenoh_transport.py): the session, decoding and counting what arrives,
  stamp matching into Frames, the command publishers;
- `RobotState` (drivers/robot_state.py): joint states, odometry and robot time;
- `MotionControl` (drivers/motion.py): the whole-body QP loop, the closed-loop motions, the gripper.

A robot that does not answer is a clear `RobotNotResponding` error after robot.frame_timeout_s,
never a hang.
"""
from __future__ import annotations

from collections.abc import AsyncIterator

import numpy as np

from drivers.config import RobotConfig, ZenohConfig
from drivers.interface import Camera, Frame, GraspResult, JointState, RobotDriver
from drivers.motion import MotionControl
from drivers.robot_state import RobotNotResponding, RobotState
from drivers.zenoh_transport import ZenohTransport, check_camera

__all__ = ["RobotNotResponding", "ZenohDriver"]


class ZenohDriver(RobotDriver):
    """RobotDriver over zenoh with ROS 2 CDR messages on zenoh-bridge-ros2dds keys."""

    #: velocity JointTrajectory points carry positions too (q + qdot*dt), as ROS trajectory
    #: controllers need; the simulator follows velocity-only points.
    velocity_points_with_positions = False

    def __init__(self, robot: RobotConfig, zenoh: ZenohConfig, endpoint: str | None = None,
                 extra_endpoints: list[str] | None = None):
        self.robot = robot
        self.zenoh = zenoh
        self.state = RobotState(robot.frame_timeout_s)
        self.transport = ZenohTransport(robot, zenoh, self.state, endpoint, extra_endpoints)
        self.motion = MotionControl(robot.control, robot.gripper, self.state, self.transport.put,
                                    self.transport.require_connected, self.velocity_points_with_positions)

    @property
    def endpoint(self) -> str:
        return self.transport.endpoint

    @endpoint.setter
    def endpoint(self, value: str) -> None:
        self.transport.endpoint = value

    @property
    def stats(self):
        """What arrived: counters per topic (drivers/zenoh_transport.py DriverStats)."""
        return self.transport.stats

    def add_tap(self, callback) -> bool:
        self.transport.add_tap(callback)
        return True

    def camera_paused(self):
        """The hand image unsubscribed (`ZenohTransport.hand_paused`), except while robot time is held:
        a held stepped simulator renders nothing anyway."""
        return self.transport.hand_paused() if not self.clock_held else super().camera_paused()

    @property
    def camera_is_paused(self) -> bool:
        return self.transport.hand_is_paused

    # -- lifecycle ---------------------------------------------------------------------------
    async def connect(self) -> None:
        await self.transport.open()
        try:
            await self._opened()
            await self.transport.wait_for_robot(self.robot.frame_timeout_s)
        except BaseException:
            await self._closing()
            await self.transport.close()
            raise
        self.motion.start()

    async def close(self) -> None:
        if not self.transport.connected:
            return
        try:
            await self.motion.shutdown()
        finally:
            try:
                await self._closing()
            finally:
                await self.transport.close()

    async def _opened(self) -> None:
        """Hook: the transport is open, nothing has been waited for yet."""

    async def _closing(self) -> None:
        """Hook: the transport is about to close."""

    # -- perception ------------------------------------------------------------------------
    async def latest_frame(self, camera: Camera = "hand", newer_than: float | None = None,
                           timeout: float | None = None) -> Frame:
        return await self.transport.latest_frame(camera, newer_than, timeout)

    def frames(self, camera: Camera = "hand") -> AsyncIterator[Frame]:
        return self.transport.frames(camera)

    def joint_state(self) -> JointState:
        return self.state.joint_state()

    def base_pose(self) -> np.ndarray:
        return self.state.base_pose()

    def camera_pose(self, camera: Camera = "hand") -> np.ndarray:
        check_camera(camera)
        return self.state.camera_pose(camera)

    def robot_time(self) -> float:
        """The stamp of the latest joint state (robot time, s)."""
        return self.state.robot_time()

    def seconds_since_heard(self) -> float | None:
        return self.state.seconds_since_heard()

    # -- motion ----------------------------------------------------------------------------
    async def move_camera(self, twist: np.ndarray) -> None:
        await self.motion.move_camera(twist)

    async def move_camera_by(self, delta: np.ndarray, speed: float | None = None, timeout: float = 20.0) -> np.ndarray:
        return await self.motion.move_camera_by(delta, speed, timeout)

    async def stop(self) -> None:
        await self.motion.stop()

    async def go_to_pose(self, name: str, timeout: float = 20.0) -> None:
        await self.motion.go_to_pose(name, timeout)

    async def move_base_relative(self, dx: float, dy: float, dyaw: float, timeout: float = 30.0) -> None:
        await self.motion.move_base_relative(dx, dy, dyaw, timeout)

    async def set_head(self, pan: float, tilt: float) -> None:
        await self.motion.set_head(pan, tilt)

    async def open_gripper(self, width_m: float | None = None) -> None:
        await self.motion.open_gripper(width_m)

    async def grasp(self, force_n: float | None = None) -> GraspResult:
        return await self.motion.grasp(force_n)
