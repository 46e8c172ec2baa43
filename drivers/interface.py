"""The one robot interface the mission sees, for the simulated and the real HSR alike.

Everything here is what a real HSR gives: camera frames with the camera pose from forward
kinematics of the joint states, odometry, joint states and the gripper's own state. Simulator
ground truth is *not* part of this interface; it lives in `app.evaluation.sim_services.SimServices`,
which only the oracle annotator and the benchmark scorers receive.

Conventions
- Images are HxWx3 uint8 RGB.
- Poses are 4x4 homogeneous transforms from the camera (or base) frame to the odometry frame
  `odom`: p_odom = T @ p_cam.
- The camera frame is the optical (OpenCV) frame: x right in the image, y down, z along the
  optical axis. A camera twist is (vx, vy, vz, wx, wy, wz) in that frame, m/s and rad/s.
- Times (`stamp`) are robot time in seconds (sim time for the simulator).
"""
from __future__ import annotations

import abc
import contextlib
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

Camera = Literal["hand", "head"]


class BaseBlocked(TimeoutError):
    """move_base_relative made no progress: something is in the base's way (a TimeoutError, like a
    move that ran out of time)."""


@dataclass(frozen=True)
class Frame:
    """One camera image with where the camera was when it was taken."""

    image: np.ndarray            # HxWx3 uint8 RGB
    stamp: float                 # robot time of the exposure, s
    camera_pose: np.ndarray      # 4x4, camera (optical frame) -> odom
    seq: int = 0                 # per-camera counter of frames the driver received
    depth: np.ndarray | None = None   # HxW float32 metres (head RGB-D only)
    camera: Camera = "hand"


@dataclass(frozen=True)
class GraspResult:
    """What the gripper reports after a force grasp: held means the fingers stayed apart."""

    held: bool
    opening_m: float             # finger separation after closing (0 when nothing is between them)


@dataclass(frozen=True)
class JointState:
    stamp: float
    position: dict[str, float] = field(default_factory=dict)
    velocity: dict[str, float] = field(default_factory=dict)


class RobotDriver(abc.ABC):
    """Async driver of a mobile manipulator with a hand camera (HSR or its simulation)."""

    # -- lifecycle -------------------------------------------------------------------------
    @abc.abstractmethod
    async def connect(self) -> None:
        """Open the transport and wait for the first joint state and frame (clear error on timeout)."""

    @abc.abstractmethod
    async def close(self) -> None:
        """Stop the robot and release the transport."""

    async def __aenter__(self) -> RobotDriver:
        await self.connect()
        return self

    async def __aexit__(self, *exc) -> None:
        await self.close()

    # -- perception ------------------------------------------------------------------------
    @abc.abstractmethod
    def frames(self, camera: Camera = "hand") -> AsyncIterator[Frame]:
        """Latest-frame stream: a slow consumer gets the newest frame, never a backlog."""

    @abc.abstractmethod
    async def latest_frame(self, camera: Camera = "hand", newer_than: float | None = None,
                           timeout: float | None = None) -> Frame:
        """The newest frame (optionally one stamped after `newer_than`); TimeoutError if none comes."""

    @abc.abstractmethod
    def joint_state(self) -> JointState:
        """The latest joint state."""

    @abc.abstractmethod
    def base_pose(self) -> np.ndarray:
        """The latest odometry: 4x4 base -> odom."""

    def camera_pose(self, camera: Camera = "hand") -> np.ndarray:
        """The camera pose now (4x4 camera -> odom), from the latest joint state and odometry."""
        from drivers import kinematics

        return kinematics.camera_pose(self.joint_state().position, self.base_pose(), camera)

    # -- time --------------------------------------------------------------------------------
    def robot_time(self) -> float:
        """Robot time now (s): the stamp of the latest joint state."""
        return self.joint_state().stamp

    def seconds_since_heard(self) -> float | None:
        """Wall seconds since the robot last sent its state (joint states, odometry): how long the
        link has been silent. None where the driver cannot tell, or where robot time is the
        application's own (a stepped simulator moves only when stepped)."""
        return None

    @property
    def clock_held(self) -> bool:
        """Whether robot time stands still because the application holds it (`hold_time`)."""
        return False

    def hold_time(self) -> contextlib.AbstractAsyncContextManager:
        """`async with driver.hold_time():` work that the robot waits for (a TFOD update) takes no
        robot time. Only a stepped simulator's clock can stand still; a real robot's goes on, so
        by default this does nothing."""
        return contextlib.nullcontext()

    def camera_paused(self) -> contextlib.AbstractAsyncContextManager:
        """`async with driver.camera_paused():` the robot waits for work that needs no frames (a
        detector fit): the driver may stop the hand-camera stream meanwhile (a simulator then renders
        nothing and leaves the CPU to the fit) and restarts it before the block ends. By default
        the stream goes on."""
        return contextlib.nullcontext()

    @property
    def camera_is_paused(self) -> bool:
        """Whether the hand-camera stream is stopped (`camera_paused`): no frame is due."""
        return False

    def add_tap(self, callback) -> bool:
        """Hand `callback(stream, payload)` every raw ROS 2 message the driver receives (joint states,
        odometry) or sends (commands), CDR bytes as on the wire, for a run log; False where the driver
        has no such wire."""
        return False

    # -- motion ----------------------------------------------------------------------------
    @abc.abstractmethod
    async def move_camera(self, twist: np.ndarray) -> None:
        """Command a 6-DoF hand-camera velocity (camera frame); held until the next command.

        Mapped to base and arm joint velocities by the whole-body QP. The robot's safety stop
        halts it if commands stop arriving, so a caller streams this at its control rate.
        """

    @abc.abstractmethod
    async def move_camera_by(self, delta: np.ndarray, speed: float | None = None, timeout: float = 20.0) -> np.ndarray:
        """Move the hand camera by a relative 6-DoF displacement in its current frame; returns
        the displacement actually made, measured from kinematics and odometry. speed: m/s cap
        (None: the driver's robot.control.camera_speed_m_s)."""

    @abc.abstractmethod
    async def stop(self) -> None:
        """Zero all velocities now."""

    @abc.abstractmethod
    async def go_to_pose(self, name: str, timeout: float = 20.0) -> None:
        """Move the arm (and head) to a named joint configuration, e.g. 'find_floor', 'grasp_view'."""

    @abc.abstractmethod
    async def move_base_relative(self, dx: float, dy: float, dyaw: float, timeout: float = 30.0) -> None:
        """Move the omnidirectional base by (dx, dy, dyaw) in its own frame; BaseBlocked when something
        stops it, TimeoutError when it takes longer than `timeout` s."""

    @abc.abstractmethod
    async def set_head(self, pan: float, tilt: float) -> None:
        """Point the head (RGB-D) camera."""

    # -- gripper ---------------------------------------------------------------------------
    @abc.abstractmethod
    async def open_gripper(self, width_m: float | None = None) -> None:
        """Open the gripper (fully by default)."""

    @abc.abstractmethod
    async def grasp(self, force_n: float | None = None) -> GraspResult:
        """Close with a force limit and report whether the fingers stayed apart."""
