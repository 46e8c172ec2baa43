"""Motion control on the robot's own measurements: the whole-body QP loop and the closed loops.

`move_camera(twist)` maps a camera-frame twist to base (vx, vy, wz) and arm joint velocities with
the whole-body QP (osqp) at control.rate_hz and publishes a base Twist and a velocity
JointTrajectory point; the twist lapses after control.twist_hold_s without a new call. The closed
loops (`move_camera_by`, `move_base_relative`, `go_to_pose`, `set_head`, the gripper) run on robot
time from the measured joint states and odometry (`RobotState`), and publish through a `publish`
function (the transport's `put`).
"""
from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable

import numpy as np

from drivers import kinematics, wire
from drivers.config import Control, Gripper
from drivers.interface import BaseBlocked, GraspResult
from drivers.robot_state import RobotNotResponding, RobotState
from drivers.se3 import exp6, relative
from drivers.whole_body_qp import WholeBodyQP

log = logging.getLogger(__name__)

Publish = Callable[[str, bytes], None]


def check_twist(twist) -> np.ndarray:
    v = np.asarray(twist, float).reshape(-1)
    if v.shape != (6,) or not np.all(np.isfinite(v)):
        raise ValueError(f"a camera twist is 6 finite numbers (vx, vy, vz, wx, wy, wz), got {twist!r}")
    return v


def whole_body_qp(ctl: Control) -> WholeBodyQP:
    """The QP over base and arm velocities with the robot's joint limits and control.* weights."""
    names = list(kinematics.JACOBIAN_DOFS)
    lo, hi, vmax, damp = [], [], [], []
    for n in names:
        if n in kinematics.BASE_DOFS:
            lo.append(-1e30), hi.append(1e30), damp.append(ctl.base_damping)
        else:
            a, b = kinematics.joint_limits(n)
            lo.append(a), hi.append(b), damp.append(ctl.damping)
        vmax.append(kinematics.velocity_limit(n))
    return WholeBodyQP(names, np.array(lo), np.array(hi), np.array(vmax), np.array(damp),
                       dt=1.0 / ctl.rate_hz, margin=ctl.joint_limit_margin)


class MotionControl:
    """Commands the base, arm, head and gripper from `state`, publishing with `publish`.

    velocity_points_with_positions: velocity JointTrajectory points carry positions too
    (q + qdot*dt), as ROS trajectory controllers need; the simulator follows velocity-only points.
    """

    def __init__(self, ctl: Control, gripper: Gripper, state: RobotState, publish: Publish,
                 require_connected: Callable[[], None], velocity_points_with_positions: bool = False):
        self.ctl = ctl
        self.gripper = gripper
        self.state = state
        self.publish = publish
        self.require_connected = require_connected     # raises when the transport is not open
        self.velocity_points_with_positions = velocity_points_with_positions
        self._qp = whole_body_qp(ctl)
        self._twist = np.zeros(6)
        self._twist_from, self._twist_until = 0.0, -1.0
        self._task: asyncio.Task | None = None
        self._closing = False

    # -- lifecycle ---------------------------------------------------------------------------------
    def start(self) -> None:
        """Start the control loop (on the running event loop)."""
        self._closing = False
        self._task = asyncio.create_task(self._control_loop(), name="whole-body-control")

    async def shutdown(self) -> None:
        """End the control loop and publish a stop."""
        self._closing = True
        if self._task is not None:
            self._task.cancel()
            try:
                await self._task
            except (asyncio.CancelledError, Exception):
                pass
            self._task = None
        self.publish_stop()

    # -- publishing ------------------------------------------------------------------------------
    def _publish_base(self, vx: float, vy: float, wz: float) -> None:
        self.publish("base_cmd", wire.encode_twist(np.array([vx, vy, 0.0, 0.0, 0.0, wz])))

    def _publish_joint_velocities(self, pub: str, names, qdot, q, dt: float) -> None:
        positions = (np.asarray(q) + np.asarray(qdot) * dt) if self.velocity_points_with_positions else []
        point = wire.TrajectoryPoint(positions=positions, velocities=np.asarray(qdot, float), time_from_start=dt)
        self.publish(pub, wire.encode_joint_trajectory(list(names), [point]))

    def _publish_joint_positions(self, pub: str, targets: dict[str, float], duration: float) -> None:
        point = wire.TrajectoryPoint(positions=np.array(list(targets.values()), float), velocities=[],
                                     time_from_start=duration)
        self.publish(pub, wire.encode_joint_trajectory(list(targets), [point]))

    def publish_stop(self) -> None:
        try:
            self._publish_base(0.0, 0.0, 0.0)
            js = self.state.joint_state().position
            names = kinematics.ARM_JOINTS
            self._publish_joint_velocities("arm_cmd", names, np.zeros(len(names)),
                                           [js.get(n, 0.0) for n in names], 1.0 / self.ctl.rate_hz)
        except Exception as exc:   # stopping must never raise on a half-open transport
            log.debug("stop not published: %s", exc)

    # -- whole-body control ---------------------------------------------------------------------
    def _control_tick(self, twist: np.ndarray) -> np.ndarray:
        """Solve the QP for `twist` at the current joint state and publish; returns qdot."""
        q = self.state.joint_state().position
        n_base = len(kinematics.BASE_DOFS)
        qvec = np.array([0.0] * n_base + [q.get(n, 0.0) for n in kinematics.ARM_JOINTS])
        result = self._qp.solve(kinematics.jacobian(q, "hand"), twist, qvec)
        qdot = result.qdot
        self._publish_base(qdot[0], qdot[1], qdot[2])
        self._publish_joint_velocities("arm_cmd", kinematics.ARM_JOINTS, qdot[n_base:], qvec[n_base:],
                                       1.0 / self.ctl.rate_hz)
        return qdot

    async def _control_loop(self) -> None:
        """Re-solve the QP for the held camera twist every control period (robot time) until it lapses."""
        period = 1.0 / self.ctl.rate_hz
        active = False
        last = -np.inf
        while not self._closing:
            try:
                if not active and not self._twist_active():
                    await self.state.next_state()
                    last = self.state.robot_time()
                    continue
                last = await self.state.wait_robot_time(last, period)
            except RobotNotResponding:
                await asyncio.sleep(0.1)
                continue
            if self._twist_active():
                try:
                    self._control_tick(self._twist)
                    active = True
                except Exception as exc:
                    log.warning("whole-body control tick failed: %s", exc)
            elif active:
                active = False
                self.publish_stop()

    def _twist_active(self) -> bool:
        try:
            now = self.state.robot_time()
        except RobotNotResponding:
            return False
        return self._twist_from <= now < self._twist_until

    async def move_camera(self, twist: np.ndarray) -> None:
        v = check_twist(twist)
        self.require_connected()
        now = self.state.robot_time()
        self._twist = v
        self._twist_from, self._twist_until = now, now + self.ctl.twist_hold_s
        self._control_tick(v)

    def _release_twist(self) -> None:
        self._twist = np.zeros(6)
        self._twist_from, self._twist_until = 0.0, -1.0

    async def stop(self) -> None:
        self._release_twist()
        self.publish_stop()

    async def settle(self, seconds: float = 0.3, timeout: float = 3.0) -> None:
        """Wait (robot time) until measured joint velocities and base motion have died out."""
        start = self.state.robot_time()
        still_since = None
        last_pose = self.state.base_pose()
        while self.state.robot_time() - start < timeout:
            await self.state.next_state()
            js = self.state.joint_state()
            pose = self.state.base_pose()
            moving = (max((abs(v) for n, v in js.velocity.items() if n != "hand_motor_joint"), default=0.0) > 2e-3
                      or np.abs(pose[:3, 3] - last_pose[:3, 3]).max() > 1e-4)
            last_pose = pose
            if moving:
                still_since = None
            elif still_since is None:
                still_since = js.stamp
            elif js.stamp - still_since >= seconds:
                return

    # -- closed loops ------------------------------------------------------------------------------
    async def move_camera_by(self, delta: np.ndarray, speed: float | None = None, timeout: float = 20.0) -> np.ndarray:
        """Closed loop on FK (joint states + odometry) until the camera made `delta`.

        Returns the displacement actually made (t, rotvec) in the starting camera frame; when the
        target cannot be reached (joint limits, `timeout` s of robot time, no progress for
        control.stall_s) it stops and returns what was made, with a warning.
        """
        d = check_twist(delta)
        ctl = self.ctl
        speed = ctl.camera_speed_m_s if speed is None else float(speed)
        if not speed > 0:
            raise ValueError("speed must be > 0")
        self.require_connected()
        self._release_twist()
        start = self.state.camera_pose("hand")
        goal = start @ exp6(d)
        period = 1.0 / ctl.rate_hz
        t0 = last = self.state.robot_time()
        best, best_lin, best_at = np.inf, np.inf, t0
        reason = "reached"
        while True:
            err = relative(self.state.camera_pose("hand"), goal)
            lin, ang = np.linalg.norm(err[:3]), np.linalg.norm(err[3:])
            if lin < ctl.position_tolerance_m and ang < ctl.angle_tolerance_rad:
                break
            score = lin / ctl.position_tolerance_m + ang / ctl.angle_tolerance_rad
            now = self.state.robot_time()
            if now < t0:
                reason = "interrupted by a robot reset"
                break
            # progress within stall_s: 20 % less error, or (a long move at the speed cap) a quarter of
            # the distance the speed allows in that time
            if score < best * 0.8 or lin < best_lin - 0.25 * speed * ctl.stall_s:
                best, best_lin, best_at = score, lin, now
            elif now - best_at > ctl.stall_s:
                reason = "stalled"
                break
            if now - t0 > timeout:
                reason = "timed out"
                break
            v = ctl.gain * err
            if np.linalg.norm(v[:3]) > speed:
                v[:3] *= speed / np.linalg.norm(v[:3])
            if np.linalg.norm(v[3:]) > ctl.max_angular_rad_s:
                v[3:] *= ctl.max_angular_rad_s / np.linalg.norm(v[3:])
            self._control_tick(v)
            last = await self.state.wait_robot_time(last, period)
        self._publish_base(0.0, 0.0, 0.0)
        await self.settle()
        made = relative(start, self.state.camera_pose("hand"))
        if reason != "reached":
            log.warning("move_camera_by %s %s: made %s", np.round(d, 4).tolist(), reason, np.round(made, 4).tolist())
        return made

    async def move_base_relative(self, dx: float, dy: float, dyaw: float, timeout: float = 30.0) -> None:
        """Closed loop on odometry; TimeoutError (naming the remaining error) after `timeout` s robot time,
        or sooner when the base is blocked: no 20 % less error (or a quarter of what the speed cap allows)
        for twice control.stall_s. An arm trajectory in flight (go_to_pose) goes on while the base moves;
        a camera twist is stopped."""
        for name, value in (("dx", dx), ("dy", dy), ("dyaw", dyaw)):
            if not np.isfinite(value):
                raise ValueError(f"{name} must be finite, got {value!r}")
        self.require_connected()
        ctl = self.ctl
        if self._twist_active():
            await self.stop()
        self._publish_base(0.0, 0.0, 0.0)
        goal = self.state.base_pose() @ kinematics.base_pose_matrix(dx, dy, dyaw)
        period = 1.0 / ctl.rate_hz
        t0 = last = best_at = self.state.robot_time()
        vmax, wmax = ctl.base_speed_m_s, kinematics.BASE_LIMITS.angular_rad_s * 0.5
        best = np.inf
        while True:
            err = relative(self.state.base_pose(), goal)      # in the current base frame
            ex, ey, eyaw = err[0], err[1], err[5]
            if np.hypot(ex, ey) < ctl.position_tolerance_m * 2.5 and abs(eyaw) < ctl.angle_tolerance_rad * 2:
                break
            now = self.state.robot_time()
            score = np.hypot(ex, ey) + 0.3 * abs(eyaw)       # m, a radian counted as 0.3 m
            if score < max(best * 0.8, best - 0.25 * vmax * ctl.stall_s):
                best, best_at = score, now
            blocked = now - best_at > 2 * ctl.stall_s
            if blocked or not 0 <= now - t0 <= timeout:
                self._publish_base(0.0, 0.0, 0.0)
                why = f"blocked (no progress for {2 * ctl.stall_s:g} s)" if blocked else f"after {timeout:g} s"
                raise (BaseBlocked if blocked else TimeoutError)(
                    f"move_base_relative: {np.hypot(ex, ey):.3f} m / {eyaw:.3f} rad short of the goal, {why}")
            v = ctl.gain * np.array([ex, ey])
            if np.linalg.norm(v) > vmax:
                v *= vmax / np.linalg.norm(v)
            w = float(np.clip(ctl.gain * eyaw, -wmax, wmax))
            self._publish_base(v[0], v[1], w)
            last = await self.state.wait_robot_time(last, period)
        self._publish_base(0.0, 0.0, 0.0)
        await self.settle()

    async def _joints_to(self, pub: str, targets: dict[str, float], timeout: float, what: str) -> None:
        """Publish a position target and wait (robot time) until the joint states reach it."""
        for name, value in targets.items():
            lo, hi = kinematics.joint_limits(name)
            if not np.isfinite(value) or not lo - 1e-9 <= value <= hi + 1e-9:
                raise ValueError(f"{what}: {name} = {value:.3f} outside its limits [{lo:.3f}, {hi:.3f}]")

        def publish(q) -> float:
            duration = max(abs(v - q.get(n, v)) / kinematics.velocity_limit(n) for n, v in targets.items())
            duration = 1.2 * duration + 0.3
            self._publish_joint_positions(pub, targets, duration)
            return duration

        t0 = self.state.robot_time()
        resend_at = t0 + publish(self.state.joint_state().position) + 1.0
        while True:
            q = self.state.joint_state().position
            off = {n: q.get(n, np.inf) - v for n, v in targets.items()
                   if not abs(q.get(n, np.inf) - v) < self.ctl.joint_tolerance}
            if not off:
                return
            now = self.state.robot_time()
            if not 0 <= now - t0 <= timeout:
                raise TimeoutError(f"{what} not reached after {timeout:g} s; off by "
                                   + ", ".join(f"{n} {e:+.3f}" for n, e in off.items()))
            if now >= resend_at:       # a one-shot target can be lost (e.g. sent before the link was up): resend it
                resend_at = now + publish(q) + 1.0
            await self.state.next_state()

    async def go_to_pose(self, name: str, timeout: float = 20.0) -> None:
        targets = kinematics.pose_joints(name)
        self.require_connected()
        await self.stop()
        arm = {n: v for n, v in targets.items() if n in kinematics.ARM_JOINTS}
        head = {n: v for n, v in targets.items() if n in kinematics.HEAD_JOINTS}
        tasks = []
        if arm:
            tasks.append(self._joints_to("arm_cmd", arm, timeout, f"pose {name!r} (arm)"))
        if head:
            tasks.append(self._joints_to("head_cmd", head, timeout, f"pose {name!r} (head)"))
        await asyncio.gather(*tasks)
        await self.settle(0.2)

    async def set_head(self, pan: float, tilt: float) -> None:
        self.require_connected()
        await self._joints_to("head_cmd", {"head_pan_joint": float(pan), "head_tilt_joint": float(tilt)},
                              10.0, "head pose")

    # -- gripper -----------------------------------------------------------------------------------
    async def _wait_gripper_still(self, timeout: float = 5.0, still_s: float = 0.3, moved_from: float | None = None,
                                  start_s: float = 1.5) -> float:
        """Wait (robot time) until hand_motor_joint stops moving; returns its position. Given
        `moved_from` (its position when commanded), stillness counts only once it has left it, or
        after start_s (a motor that does not move: already there, or held).

        Why: in clutter missions the fingers sometimes stayed at full opening 0.5-2 s after the
        command, held by what they touched (in free space the simulated fingers move within one
        step); read as still before they started, the grasp looked done at full opening
        (docs/experiments/2026-12-17-paper-experiments.md, seeds 9 and 10). Fingers that stay blocked
        are Grasp's to handle (behaviours/grasp.py fingers_blocked)."""
        t0 = self.state.robot_time()
        last, still_since = None, None
        while 0 <= self.state.robot_time() - t0 < timeout:
            await self.state.next_state()
            js = self.state.joint_state()
            q = js.position.get("hand_motor_joint")
            if q is None:
                raise RuntimeError("joint states carry no hand_motor_joint: cannot read the gripper")
            started = (moved_from is None or abs(q - moved_from) >= 1e-3
                       or self.state.robot_time() - t0 >= start_s)
            if started and last is not None and abs(q - last) < 1e-3:
                still_since = js.stamp if still_since is None else still_since
                if js.stamp - still_since > still_s:
                    return q
            else:
                still_since = None
            last = q
        return self.state.joint_state().position.get("hand_motor_joint", 0.0)

    async def open_gripper(self, width_m: float | None = None) -> None:
        width = self.gripper.max_opening_m if width_m is None else float(width_m)
        if not 0.0 <= width <= self.gripper.max_opening_m:
            raise ValueError(f"gripper width {width} m outside [0, {self.gripper.max_opening_m}]")
        self.require_connected()
        target = kinematics.hand_motor_position(width)
        self._publish_joint_positions("gripper_cmd", {"hand_motor_joint": target}, 0.5)
        await self.state.wait_robot_seconds(0.2)
        await self._wait_gripper_still()

    async def grasp(self, force_n: float | None = None) -> GraspResult:
        force = self.gripper.grasp_force_n if force_n is None else float(force_n)
        if not force > 0 or not np.isfinite(force):
            raise ValueError(f"grasp force must be > 0 N, got {force_n!r}")
        self.require_connected()
        before = self.state.joint_state().position.get("hand_motor_joint")
        self.publish("gripper_grasp", wire.encode_float64(force))
        await self.state.wait_robot_seconds(0.2)
        q = await self._wait_gripper_still(moved_from=before)
        opening = kinematics.gripper_opening_m(q)
        return GraspResult(held=opening >= self.ctl.held_min_opening_m, opening_m=opening)
