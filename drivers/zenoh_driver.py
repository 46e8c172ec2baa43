"""The async `RobotDriver` over zenoh: the one implementation behind the simulator and the HSR.

Data in: subscribers on the hand image, head RGB and depth, joint states and odometry (CDR,
`drivers.wire`). Zenoh calls them on its own threads; they decode (a malformed payload is dropped,
counted per topic in `stats` and logged once per topic and reason) and keep the newest sample,
then hand over to asyncio with `loop.call_soon_threadsafe`. Frames have latest-frame semantics:
`frames()` and `latest_frame()` give the newest frame, never a backlog, each with the camera pose
from the kinematics FK of the joint state nearest the image stamp and the odometry nearest it.

Motion out: `move_camera(twist)` maps a camera-frame twist to base (vx, vy, wz) and arm joint
velocities with the whole-body QP at cfg.robot.control.rate_hz and publishes a base Twist and a
velocity JointTrajectory point; the closed loops (`move_camera_by`, `move_base_relative`,
`go_to_pose`, `set_head`, gripper) run on the measured joint states and odometry.

A robot that does not answer is a clear `RobotNotResponding` error after cfg.robot.frame_timeout_s,
never a hang.
"""
from __future__ import annotations

import asyncio
import collections
import logging
import threading
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass, field

import numpy as np
import zenoh

from app.config import Config
from drivers import kinematics, wire
from drivers.interface import Camera, Frame, GraspResult, JointState, RobotDriver
from drivers.se3 import exp6, relative
from drivers.whole_body_qp import WholeBodyQP
from drivers.zenoh_session import key, open_session, publish_time_of

log = logging.getLogger(__name__)

_HISTORY = 400          # joint-state / odometry samples kept for stamp matching
_LATENCY_WINDOW = 20000


class RobotNotResponding(TimeoutError):
    """No data from the robot within the configured timeout."""


@dataclass
class DriverStats:
    """Counters of what the driver received; `malformed` is per topic kind, `malformed_reasons`
    per 'topic:reason'. `gaps` counts frames missing between consecutive image stamps (the
    publisher's own drops or the transport's); `superseded` frames were replaced by a newer one
    before anyone read them (latest-frame semantics, not a loss). `latency_ms[kind]` holds
    publish -> decoded-in-the-callback times for samples that carry a publish time, and
    `latency_ms["hand_frame"]` publish -> Frame ready on the asyncio side."""

    received: collections.Counter = field(default_factory=collections.Counter)
    malformed: collections.Counter = field(default_factory=collections.Counter)
    malformed_reasons: collections.Counter = field(default_factory=collections.Counter)
    gaps: collections.Counter = field(default_factory=collections.Counter)
    superseded: collections.Counter = field(default_factory=collections.Counter)
    latency_ms: dict[str, collections.deque] = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"received": dict(self.received), "malformed": dict(self.malformed),
                "malformed_reasons": dict(self.malformed_reasons), "gaps": dict(self.gaps),
                "superseded": dict(self.superseded)}


@dataclass
class _RawImage:
    msg: wire.ImageMsg
    received: float
    published: float | None      # publisher's wall clock, when it attached one


class ZenohDriver(RobotDriver):
    """RobotDriver over zenoh with ROS 2 CDR messages on zenoh-bridge-ros2dds keys."""

    #: velocity JointTrajectory points carry positions too (q + qdot*dt), as ROS trajectory
    #: controllers need; the simulator follows velocity-only points.
    velocity_points_with_positions = False

    def __init__(self, cfg: Config, endpoint: str | None = None, extra_endpoints: list[str] | None = None):
        self.cfg = cfg
        self.endpoint = endpoint or cfg.zenoh.endpoint
        self.extra_endpoints = list(extra_endpoints or [])   # further robot-side publishers
        self.stats = DriverStats()
        self._ctl = cfg.robot.control
        self._lock = threading.Lock()
        self._session = None
        self._subs: list = []
        self._pubs: dict = {}
        self._loop: asyncio.AbstractEventLoop | None = None
        self._warned: set[tuple[str, str]] = set()
        # newest samples (written on zenoh threads under _lock)
        self._joint_hist: collections.deque[wire.JointStateMsg] = collections.deque(maxlen=_HISTORY)
        self._odom_hist: collections.deque[wire.OdometryMsg] = collections.deque(maxlen=_HISTORY)
        self._raw: dict[str, _RawImage | None] = {"hand": None, "head": None, "depth": None}
        self._last_stamp: dict[str, float] = {}
        # asyncio side
        self._latest: dict[str, Frame | None] = {"hand": None, "head": None}
        self._seq = {"hand": 0, "head": 0}
        self._new_frame: dict[str, asyncio.Event] = {}
        self._new_state: asyncio.Event | None = None
        self._consumed_seq = {"hand": 0, "head": 0}
        # motion
        self._qp: WholeBodyQP | None = None
        self._twist = np.zeros(6)
        self._twist_from, self._twist_until = 0.0, -1.0
        self._control_task: asyncio.Task | None = None
        self._resets = 0
        self._closing = False

    # -- lifecycle ---------------------------------------------------------------------------
    async def connect(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._new_frame = {"hand": asyncio.Event(), "head": asyncio.Event()}
        self._new_state = asyncio.Event()
        self._session = await self._loop.run_in_executor(None, open_session, self.cfg, "driver",
                                                         [self.endpoint, *self.extra_endpoints])
        r, t = self.cfg.robot, self.cfg.robot.topics
        subs = {t.hand_image: lambda s: self._on_image("hand", "hand_image", s),
                t.head_rgb: lambda s: self._on_image("head", "head_rgb", s),
                t.head_depth: lambda s: self._on_image("depth", "head_depth", s),
                t.joint_states: self._on_joint_state,
                t.odom: self._on_odom}
        self._subs = [self._session.declare_subscriber(key(r, topic), cb) for topic, cb in subs.items()]
        # commands: small, latency-critical: sent at once (express), ahead of bulk traffic
        self._pubs = {name: self._session.declare_publisher(key(r, getattr(t, name)), express=True,
                                                            priority=zenoh.Priority.INTERACTIVE_HIGH)
                      for name in ("base_cmd", "arm_cmd", "head_cmd", "gripper_cmd", "gripper_grasp")}
        self._qp = self._make_qp()
        try:
            await self._wait_for_robot(self.cfg.robot.frame_timeout_s)
        except BaseException:
            await self._close_session()
            raise
        self._control_task = asyncio.create_task(self._control_loop(), name="whole-body-control")

    async def _wait_for_robot(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            missing = self._missing_streams()
            if not missing:
                return
            await asyncio.sleep(0.02)
        missing = self._missing_streams()
        if missing:
            raise RobotNotResponding(
                f"no data from the robot on {', '.join(missing)} within {timeout:g} s "
                f"(zenoh endpoint {self.endpoint}, namespace {self.cfg.robot.namespace!r}): "
                f"is the robot or `clickbot sim` running there?")

    def _missing_streams(self) -> list[str]:
        t, r = self.cfg.robot.topics, self.cfg.robot
        missing = []
        if not self._joint_hist:
            missing.append(key(r, t.joint_states))
        if not self._odom_hist:
            missing.append(key(r, t.odom))
        if self._latest["hand"] is None:
            missing.append(key(r, t.hand_image))
        return missing

    async def close(self) -> None:
        if self._session is None:
            return
        self._closing = True
        try:
            if self._control_task is not None:
                self._control_task.cancel()
                try:
                    await self._control_task
                except (asyncio.CancelledError, Exception):
                    pass
            self._publish_stop()
        finally:
            await self._close_session()

    async def _close_session(self) -> None:
        session, self._session = self._session, None
        if session is None:
            return
        for sub in self._subs:
            try:
                sub.undeclare()
            except Exception:
                pass
        self._subs = []
        await asyncio.get_running_loop().run_in_executor(None, session.close)

    # -- zenoh callbacks (zenoh threads) -----------------------------------------------------
    def _malformed(self, kind: str, exc: wire.MalformedMessage) -> None:
        with self._lock:
            self.stats.malformed[kind] += 1
            self.stats.malformed_reasons[f"{kind}:{exc.kind}"] += 1
            first = (kind, exc.kind) not in self._warned
            self._warned.add((kind, exc.kind))
        if first:
            log.warning("dropped a malformed %s message (%s); further ones are only counted", kind, exc)

    def _add_latency(self, kind: str, ms: float) -> None:
        self.stats.latency_ms.setdefault(kind, collections.deque(maxlen=_LATENCY_WINDOW)).append(ms)

    def _on_image(self, slot: str, kind: str, sample) -> None:
        try:
            msg = wire.decode_image(sample.payload.to_bytes())
            if slot == "depth":
                if msg.encoding not in ("32FC1", "16UC1"):
                    raise wire.MalformedMessage("encoding", f"depth image as {msg.encoding}")
            elif msg.encoding not in ("rgb8", "bgr8", "mono8"):
                raise wire.MalformedMessage("encoding", f"colour image as {msg.encoding}")
        except wire.MalformedMessage as exc:
            self._malformed(kind, exc)
            return
        received = time.time()
        published = publish_time_of(sample)
        with self._lock:
            self.stats.received[kind] += 1
            if published is not None:
                self._add_latency(kind, (received - published) * 1e3)
            last = self._last_stamp.get(kind)
            rate = (self.cfg.robot.hand_camera.rate_hz if slot == "hand" else self.cfg.robot.head_camera.rate_hz)
            if last is not None and msg.stamp - last > 1.5 / rate:
                self.stats.gaps[kind] += int(round((msg.stamp - last) * rate)) - 1
            self._last_stamp[kind] = msg.stamp
            self._raw[slot] = _RawImage(msg, received, published)
        loop = self._loop
        if loop is not None and not loop.is_closed():
            loop.call_soon_threadsafe(self._frame_ready, "hand" if slot == "hand" else "head")

    def _on_joint_state(self, sample) -> None:
        try:
            msg = wire.decode_joint_state(sample.payload.to_bytes())
        except wire.MalformedMessage as exc:
            self._malformed("joint_states", exc)
            return
        with self._lock:
            self.stats.received["joint_states"] += 1
            published = publish_time_of(sample)
            if published is not None:
                self._add_latency("joint_states", (time.time() - published) * 1e3)
            if self._joint_hist and msg.stamp < self._joint_hist[-1].stamp - 1e-9:
                self._robot_time_went_back()
            if self._joint_hist:   # a partial message updates the last full one
                msg = wire.JointStateMsg(msg.stamp, {**self._joint_hist[-1].position, **msg.position},
                                         {**self._joint_hist[-1].velocity, **msg.velocity}, msg.effort)
            self._joint_hist.append(msg)
        self._notify_state()

    def _on_odom(self, sample) -> None:
        try:
            msg = wire.decode_odometry(sample.payload.to_bytes())
        except wire.MalformedMessage as exc:
            self._malformed("odom", exc)
            return
        with self._lock:
            self.stats.received["odom"] += 1
            if self._odom_hist and msg.stamp < self._odom_hist[-1].stamp - 1e-9:
                self._robot_time_went_back()
            self._odom_hist.append(msg)
        self._notify_state()

    def _robot_time_went_back(self) -> None:
        """A simulator reset restarts its clock: forget the history so stamps match again (under _lock)."""
        self._joint_hist.clear()
        self._odom_hist.clear()
        self._last_stamp.clear()
        self._resets += 1

    def _notify_state(self) -> None:
        loop = self._loop
        if loop is not None and not loop.is_closed() and self._new_state is not None:
            loop.call_soon_threadsafe(self._new_state.set)

    # -- frames (asyncio thread) -------------------------------------------------------------
    @staticmethod
    def _nearest(history, stamp: float):
        best = None
        for item in reversed(history):     # newest first; stamps increase
            if best is None or abs(item.stamp - stamp) < abs(best.stamp - stamp):
                best = item
            elif item.stamp < stamp:
                break
        return best

    def _frame_ready(self, camera: str) -> None:
        with self._lock:
            if camera == "hand":
                raw, depth = self._raw["hand"], None
                self._raw["hand"] = None
            else:
                raw, depth = self._raw["head"], self._raw["depth"]
                if raw is None:
                    return
                period = 1.0 / self.cfg.robot.head_camera.rate_hz
                matched = depth is not None and abs(depth.msg.stamp - raw.msg.stamp) < 0.25 * period
                no_depth_stream = (depth is None and self.stats.received["head_rgb"] > 3) or (
                    depth is not None and depth.msg.stamp < raw.msg.stamp - 1.0)
                if not matched and no_depth_stream:
                    depth = None        # no (live) depth stream: colour alone
                elif not matched:
                    return              # wait for the depth image of this stamp
                self._raw["head"] = None
            if raw is None:
                return
            joints = self._nearest(self._joint_hist, raw.msg.stamp)
            odom = self._nearest(self._odom_hist, raw.msg.stamp)
        if joints is None or odom is None:
            return                     # no kinematics yet: a frame without a pose is no frame
        pose = kinematics.camera_pose(joints.position, odom.pose, camera)
        image = raw.msg.array
        if image.ndim == 2:
            image = np.repeat(image[:, :, None], 3, axis=2)
        depth_m = None
        if depth is not None:
            d = depth.msg.array
            depth_m = d.astype(np.float32) * (1e-3 if d.dtype == np.uint16 else 1.0)
        self._seq[camera] += 1
        if self._latest[camera] is not None and self._latest[camera].seq > self._consumed_seq[camera]:
            self.stats.superseded[camera] += 1
        self._latest[camera] = Frame(image=image, stamp=raw.msg.stamp, camera_pose=pose, seq=self._seq[camera],
                                     depth=depth_m, camera=camera)
        if raw.published is not None:      # publish -> Frame ready on the asyncio side
            with self._lock:
                self._add_latency(f"{camera}_frame", (time.time() - raw.published) * 1e3)
        event, self._new_frame[camera] = self._new_frame[camera], asyncio.Event()
        event.set()

    def _check_camera(self, camera: str) -> None:
        if camera not in ("hand", "head"):
            raise ValueError(f"unknown camera {camera!r}; use 'hand' or 'head'")

    async def latest_frame(self, camera: Camera = "hand", newer_than: float | None = None,
                           timeout: float | None = None) -> Frame:
        """The newest frame, optionally one stamped after `newer_than` (robot time). After a robot
        clock reset (a simulator reset) a frame of the new clock also counts as newer when
        `newer_than` lies more than a second ahead of it."""
        return await self._wait_frame(camera, newer_than, None, timeout)

    async def _wait_frame(self, camera: str, newer_than: float | None, after_seq: int | None,
                          timeout: float | None) -> Frame:
        self._check_camera(camera)
        self._require_connected()
        timeout = self.cfg.robot.frame_timeout_s if timeout is None else timeout
        deadline = time.monotonic() + timeout
        while True:
            frame = self._latest[camera]
            if frame is not None and (after_seq is None or frame.seq > after_seq) and (
                    newer_than is None or frame.stamp > newer_than
                    or (self._resets and newer_than > frame.stamp + 1.0)):
                self._consumed_seq[camera] = max(self._consumed_seq[camera], frame.seq)
                return frame
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise RobotNotResponding(
                    f"no {camera} frame{'' if newer_than is None else f' newer than {newer_than:.3f}'} "
                    f"within {timeout:g} s from {self.endpoint}")
            try:
                async with asyncio.timeout(remaining):
                    await self._new_frame[camera].wait()
            except TimeoutError:
                pass

    async def frames(self, camera: Camera = "hand") -> AsyncIterator[Frame]:
        self._check_camera(camera)
        last = 0
        while True:
            frame = await self._wait_frame(camera, None, last, None)
            last = frame.seq
            yield frame

    def _require_connected(self) -> None:
        if self._session is None:
            raise RuntimeError("driver not connected: use `async with driver` or `await driver.connect()`")

    def joint_state(self) -> JointState:
        with self._lock:
            if not self._joint_hist:
                raise RobotNotResponding("no joint state received yet")
            js = self._joint_hist[-1]
        return JointState(stamp=js.stamp, position=dict(js.position), velocity=dict(js.velocity))

    def base_pose(self) -> np.ndarray:
        with self._lock:
            if not self._odom_hist:
                raise RobotNotResponding("no odometry received yet")
            return self._odom_hist[-1].pose.copy()

    def camera_pose(self, camera: Camera = "hand") -> np.ndarray:
        """The camera pose now, from the latest joint state and odometry."""
        self._check_camera(camera)
        return kinematics.camera_pose(self.joint_state().position, self.base_pose(), camera)

    # -- robot time ------------------------------------------------------------------------------
    # Closed loops, control periods and motion timeouts run on robot time (joint-state stamps):
    # a lockstep simulator may run several times slower (or faster) than the wall clock. A robot
    # that stops publishing is still caught on the wall clock (cfg.robot.frame_timeout_s).
    def robot_time(self) -> float:
        """The stamp of the latest joint state (robot time, s)."""
        with self._lock:
            if not self._joint_hist:
                raise RobotNotResponding("no joint state received yet")
            return self._joint_hist[-1].stamp

    async def _next_state(self, timeout: float | None = None) -> None:
        """Wait for the next joint state or odometry sample; RobotNotResponding after the timeout."""
        timeout = self.cfg.robot.frame_timeout_s if timeout is None else timeout
        self._new_state.clear()
        try:   # asyncio.timeout, not wait_for: 3.11's wait_for can swallow a cancellation
            async with asyncio.timeout(timeout):
                await self._new_state.wait()
        except TimeoutError:
            raise RobotNotResponding(f"no joint state or odometry from {self.endpoint} for {timeout:g} s") from None

    async def _wait_robot_time(self, after: float, period: float) -> float:
        """Wait until robot time reaches `after + period` (or jumps back: a reset); returns it."""
        while True:
            now = self.robot_time()
            if now >= after + period - 1e-9 or now < after - 1e-9:
                return now
            await self._next_state()

    # -- publishing ------------------------------------------------------------------------------
    def _put(self, name: str, payload: bytes) -> None:
        self._require_connected()
        self._pubs[name].put(payload)

    def _publish_base(self, vx: float, vy: float, wz: float) -> None:
        self._put("base_cmd", wire.encode_twist(np.array([vx, vy, 0.0, 0.0, 0.0, wz])))

    def _publish_joint_velocities(self, pub: str, names, qdot, q, dt: float) -> None:
        positions = (np.asarray(q) + np.asarray(qdot) * dt) if self.velocity_points_with_positions else []
        point = wire.TrajectoryPoint(positions=positions, velocities=np.asarray(qdot, float), time_from_start=dt)
        self._put(pub, wire.encode_joint_trajectory(list(names), [point]))

    def _publish_joint_positions(self, pub: str, targets: dict[str, float], duration: float) -> None:
        point = wire.TrajectoryPoint(positions=np.array(list(targets.values()), float), velocities=[],
                                     time_from_start=duration)
        self._put(pub, wire.encode_joint_trajectory(list(targets), [point]))

    def _publish_stop(self) -> None:
        try:
            self._publish_base(0.0, 0.0, 0.0)
            js = self.joint_state().position
            names = kinematics.ARM_JOINTS
            self._publish_joint_velocities("arm_cmd", names, np.zeros(len(names)),
                                           [js.get(n, 0.0) for n in names], 1.0 / self._ctl.rate_hz)
        except Exception as exc:   # stopping must never raise on a half-open transport
            log.debug("stop not published: %s", exc)

    # -- whole-body control ---------------------------------------------------------------------
    def _make_qp(self) -> WholeBodyQP:
        names = list(kinematics.JACOBIAN_DOFS)
        lo, hi, vmax, damp = [], [], [], []
        for n in names:
            if n in kinematics.BASE_DOFS:
                lo.append(-1e30), hi.append(1e30), damp.append(self._ctl.base_damping)
            else:
                a, b = kinematics.joint_limits(n)
                lo.append(a), hi.append(b), damp.append(self._ctl.damping)
            vmax.append(kinematics.velocity_limit(n))
        return WholeBodyQP(names, np.array(lo), np.array(hi), np.array(vmax), np.array(damp),
                           dt=1.0 / self._ctl.rate_hz, margin=self._ctl.joint_limit_margin)

    def _control_tick(self, twist: np.ndarray) -> np.ndarray:
        """Solve the QP for `twist` at the current joint state and publish; returns qdot."""
        q = self.joint_state().position
        n_base = len(kinematics.BASE_DOFS)
        qvec = np.array([0.0] * n_base + [q.get(n, 0.0) for n in kinematics.ARM_JOINTS])
        result = self._qp.solve(kinematics.jacobian(q, "hand"), twist, qvec)
        qdot = result.qdot
        self._publish_base(qdot[0], qdot[1], qdot[2])
        self._publish_joint_velocities("arm_cmd", kinematics.ARM_JOINTS, qdot[n_base:], qvec[n_base:],
                                       1.0 / self._ctl.rate_hz)
        return qdot

    async def _control_loop(self) -> None:
        """Re-solve the QP for the held camera twist every control period (robot time) until it lapses."""
        period = 1.0 / self._ctl.rate_hz
        active = False
        last = -np.inf
        while not self._closing:
            try:
                if not active and not self._twist_active():
                    await self._next_state(None if self._session else 1.0)
                    last = self.robot_time()
                    continue
                last = await self._wait_robot_time(last, period)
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
                self._publish_stop()

    def _twist_active(self) -> bool:
        try:
            now = self.robot_time()
        except RobotNotResponding:
            return False
        return self._twist_from <= now < self._twist_until

    def _check_twist(self, twist) -> np.ndarray:
        v = np.asarray(twist, float).reshape(-1)
        if v.shape != (6,) or not np.all(np.isfinite(v)):
            raise ValueError(f"a camera twist is 6 finite numbers (vx, vy, vz, wx, wy, wz), got {twist!r}")
        return v

    async def move_camera(self, twist: np.ndarray) -> None:
        v = self._check_twist(twist)
        self._require_connected()
        now = self.robot_time()
        self._twist = v
        self._twist_from, self._twist_until = now, now + self._ctl.twist_hold_s
        self._control_tick(v)

    def _release_twist(self) -> None:
        self._twist = np.zeros(6)
        self._twist_from, self._twist_until = 0.0, -1.0

    async def stop(self) -> None:
        self._release_twist()
        self._publish_stop()

    async def _settle(self, seconds: float = 0.3, timeout: float = 3.0) -> None:
        """Wait (robot time) until measured joint velocities and base motion have died out."""
        start = self.robot_time()
        still_since = None
        last_pose = self.base_pose()
        while self.robot_time() - start < timeout:
            await self._next_state()
            js = self.joint_state()
            pose = self.base_pose()
            moving = (max((abs(v) for n, v in js.velocity.items() if n != "hand_motor_joint"), default=0.0) > 2e-3
                      or np.abs(pose[:3, 3] - last_pose[:3, 3]).max() > 1e-4)
            last_pose = pose
            if moving:
                still_since = None
            elif still_since is None:
                still_since = js.stamp
            elif js.stamp - still_since >= seconds:
                return

    async def move_camera_by(self, delta: np.ndarray, speed: float = 0.05, timeout: float = 20.0) -> np.ndarray:
        """Closed loop on FK (joint states + odometry) until the camera made `delta`.

        Returns the displacement actually made (t, rotvec) in the starting camera frame; when the
        target cannot be reached (joint limits, `timeout` s of robot time, no progress for
        cfg.robot.control.stall_s) it stops and returns what was made, with a warning.
        """
        d = self._check_twist(delta)
        if speed <= 0:
            raise ValueError("speed must be > 0")
        self._require_connected()
        self._release_twist()
        start = self.camera_pose("hand")
        goal = start @ exp6(d)
        period = 1.0 / self._ctl.rate_hz
        t0 = last = self.robot_time()
        best, best_lin, best_at = np.inf, np.inf, t0
        reason = "reached"
        while True:
            err = relative(self.camera_pose("hand"), goal)
            lin, ang = np.linalg.norm(err[:3]), np.linalg.norm(err[3:])
            if lin < self._ctl.position_tolerance_m and ang < self._ctl.angle_tolerance_rad:
                break
            score = lin / self._ctl.position_tolerance_m + ang / self._ctl.angle_tolerance_rad
            now = self.robot_time()
            if now < t0:
                reason = "interrupted by a robot reset"
                break
            # progress within stall_s: 20 % less error, or (a long move at the speed cap) a quarter of
            # the distance the speed allows in that time
            if score < best * 0.8 or lin < best_lin - 0.25 * speed * self._ctl.stall_s:
                best, best_lin, best_at = score, lin, now
            elif now - best_at > self._ctl.stall_s:
                reason = "stalled"
                break
            if now - t0 > timeout:
                reason = "timed out"
                break
            v = self._ctl.gain * err
            if np.linalg.norm(v[:3]) > speed:
                v[:3] *= speed / np.linalg.norm(v[:3])
            if np.linalg.norm(v[3:]) > self._ctl.max_angular_rad_s:
                v[3:] *= self._ctl.max_angular_rad_s / np.linalg.norm(v[3:])
            self._control_tick(v)
            last = await self._wait_robot_time(last, period)
        await self.stop()
        await self._settle()
        made = relative(start, self.camera_pose("hand"))
        if reason != "reached":
            log.warning("move_camera_by %s %s: made %s", np.round(d, 4).tolist(), reason, np.round(made, 4).tolist())
        return made

    async def move_base_relative(self, dx: float, dy: float, dyaw: float, timeout: float = 30.0) -> None:
        """Closed loop on odometry; TimeoutError (naming the remaining error) after `timeout` s robot time."""
        for name, value in (("dx", dx), ("dy", dy), ("dyaw", dyaw)):
            if not np.isfinite(value):
                raise ValueError(f"{name} must be finite, got {value!r}")
        self._require_connected()
        await self.stop()
        goal = self.base_pose() @ kinematics.base_pose_matrix(dx, dy, dyaw)
        period = 1.0 / self._ctl.rate_hz
        t0 = last = self.robot_time()
        vmax, wmax = self._ctl.base_speed_m_s, kinematics.BASE_LIMITS.angular_rad_s * 0.5
        while True:
            err = relative(self.base_pose(), goal)      # in the current base frame
            ex, ey, eyaw = err[0], err[1], err[5]
            if np.hypot(ex, ey) < self._ctl.position_tolerance_m * 2.5 and abs(eyaw) < self._ctl.angle_tolerance_rad * 2:
                break
            if not 0 <= self.robot_time() - t0 <= timeout:
                self._publish_base(0.0, 0.0, 0.0)
                raise TimeoutError(f"move_base_relative: {np.hypot(ex, ey):.3f} m / {eyaw:.3f} rad short "
                                   f"of the goal after {timeout:g} s")
            v = self._ctl.gain * np.array([ex, ey])
            if np.linalg.norm(v) > vmax:
                v *= vmax / np.linalg.norm(v)
            w = float(np.clip(self._ctl.gain * eyaw, -wmax, wmax))
            self._publish_base(v[0], v[1], w)
            last = await self._wait_robot_time(last, period)
        await self.stop()
        await self._settle()

    async def _joints_to(self, pub: str, targets: dict[str, float], timeout: float, what: str) -> None:
        """Publish a position target and wait (robot time) until the joint states reach it."""
        q = self.joint_state().position
        for name, value in targets.items():
            lo, hi = kinematics.joint_limits(name)
            if not np.isfinite(value) or not lo - 1e-9 <= value <= hi + 1e-9:
                raise ValueError(f"{what}: {name} = {value:.3f} outside its limits [{lo:.3f}, {hi:.3f}]")
        def publish(q) -> float:
            duration = max(abs(v - q.get(n, v)) / kinematics.velocity_limit(n) for n, v in targets.items())
            duration = 1.2 * duration + 0.3
            self._publish_joint_positions(pub, targets, duration)
            return duration

        t0 = self.robot_time()
        resend_at = t0 + publish(q) + 1.0
        while True:
            q = self.joint_state().position
            off = {n: q.get(n, np.inf) - v for n, v in targets.items()
                   if not abs(q.get(n, np.inf) - v) < self._ctl.joint_tolerance}
            if not off:
                return
            now = self.robot_time()
            if not 0 <= now - t0 <= timeout:
                raise TimeoutError(f"{what} not reached after {timeout:g} s; off by "
                                   + ", ".join(f"{n} {e:+.3f}" for n, e in off.items()))
            if now >= resend_at:       # a one-shot target can be lost (e.g. sent before the link was up): resend it
                resend_at = now + publish(q) + 1.0
            await self._next_state()

    async def go_to_pose(self, name: str, timeout: float = 20.0) -> None:
        targets = kinematics.pose_joints(name)
        self._require_connected()
        await self.stop()
        arm = {n: v for n, v in targets.items() if n in kinematics.ARM_JOINTS}
        head = {n: v for n, v in targets.items() if n in kinematics.HEAD_JOINTS}
        tasks = []
        if arm:
            tasks.append(self._joints_to("arm_cmd", arm, timeout, f"pose {name!r} (arm)"))
        if head:
            tasks.append(self._joints_to("head_cmd", head, timeout, f"pose {name!r} (head)"))
        await asyncio.gather(*tasks)
        await self._settle(0.2)

    async def set_head(self, pan: float, tilt: float) -> None:
        self._require_connected()
        await self._joints_to("head_cmd", {"head_pan_joint": float(pan), "head_tilt_joint": float(tilt)},
                              10.0, "head pose")

    # -- gripper -----------------------------------------------------------------------------------
    async def _wait_gripper_still(self, timeout: float = 5.0, still_s: float = 0.3) -> float:
        """Wait (robot time) until hand_motor_joint stops moving; returns its position."""
        t0 = self.robot_time()
        last, still_since = None, None
        while 0 <= self.robot_time() - t0 < timeout:
            await self._next_state()
            js = self.joint_state()
            q = js.position.get("hand_motor_joint")
            if q is None:
                raise RuntimeError("joint states carry no hand_motor_joint: cannot read the gripper")
            if last is not None and abs(q - last) < 1e-3:
                still_since = js.stamp if still_since is None else still_since
                if js.stamp - still_since > still_s:
                    return q
            else:
                still_since = None
            last = q
        return self.joint_state().position.get("hand_motor_joint", 0.0)

    async def _wait_robot_seconds(self, seconds: float) -> None:
        t0 = self.robot_time()
        while 0 <= self.robot_time() - t0 < seconds:
            await self._next_state()

    async def open_gripper(self, width_m: float | None = None) -> None:
        width = self.cfg.robot.gripper.max_opening_m if width_m is None else float(width_m)
        if not 0.0 <= width <= self.cfg.robot.gripper.max_opening_m:
            raise ValueError(f"gripper width {width} m outside [0, {self.cfg.robot.gripper.max_opening_m}]")
        self._require_connected()
        target = kinematics.hand_motor_position(width)
        self._publish_joint_positions("gripper_cmd", {"hand_motor_joint": target}, 0.5)
        await self._wait_robot_seconds(0.2)
        await self._wait_gripper_still()

    async def grasp(self, force_n: float | None = None) -> GraspResult:
        force = self.cfg.robot.gripper.grasp_force_n if force_n is None else float(force_n)
        if not force > 0 or not np.isfinite(force):
            raise ValueError(f"grasp force must be > 0 N, got {force_n!r}")
        self._require_connected()
        self._put("gripper_grasp", wire.encode_float64(force))
        await self._wait_robot_seconds(0.2)
        q = await self._wait_gripper_still()
        opening = kinematics.gripper_opening_m(q)
        return GraspResult(held=opening >= self._ctl.held_min_opening_m, opening_m=opening)
