"""The driver's side of the zenoh wire: subscriptions, decoding, counters, stamp matching, publishers.

Data in: subscribers on the hand image, head RGB and depth, joint states and odometry (CDR,
`drivers.wire`). Zenoh calls them on its own threads; they decode (a malformed payload is dropped,
counted per topic in `stats` and logged once per topic and reason) and keep the newest sample,
then hand over to asyncio with `loop.call_soon_threadsafe`. The head RGB-D streams are subscribed
only once someone asks for a head frame: a simulator renders only the cameras someone subscribes
to, and rendering is its main cost. For the same reason `hand_paused()` unsubscribes the hand image
while the robot waits for work that needs no frames (a detector fit). Frames have latest-frame semantics:
`latest_frame()` and `frames()` give the newest frame, never a backlog, each with the camera pose
from the kinematics of the joint state and odometry nearest the image stamp (`RobotState`).

Commands out: `put(name, payload)` on one express, high-priority publisher per command topic.

Taps: `add_tap(callback)` hands every valid state message received (joint states, odometry) and every
command sent to `callback(stream, payload)`, the CDR bytes as on the wire (a run log records them).
A tap runs on the thread that received or sent the message and must not block; one that raises is
removed, logged once.
"""
from __future__ import annotations

import asyncio
import collections
import contextlib
import json
import logging
import threading
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass, field

import numpy as np
import zenoh

from drivers import kinematics, wire
from drivers.config import RobotConfig, ZenohConfig
from drivers.interface import Camera, Frame
from drivers.robot_state import RobotNotResponding, RobotState
from drivers.zenoh_session import key, open_session, publish_time_of

log = logging.getLogger(__name__)

_LATENCY_WINDOW = 20000
COMMANDS = ("base_cmd", "arm_cmd", "head_cmd", "gripper_cmd", "gripper_grasp")
#: the ROS 2 message type of each stream a tap sees (drivers/motion.py encodes the commands)
STREAM_TYPES = {"joint_states": wire.JOINT_STATE, "odom": wire.ODOMETRY, "base_cmd": wire.TWIST,
                "arm_cmd": wire.JOINT_TRAJECTORY, "head_cmd": wire.JOINT_TRAJECTORY,
                "gripper_cmd": wire.JOINT_TRAJECTORY, "gripper_grasp": wire.FLOAT64}


@dataclass
class DriverStats:
    """Counters of what the driver received; `malformed` is per topic kind, `malformed_reasons`
    per 'topic:reason'. `gaps` counts frames missing between consecutive image stamps (the
    publisher's own drops or the transport's); `superseded` frames were replaced by a newer one
    before anyone read them (latest-frame semantics, not a loss). `latency_ms[kind]` holds
    publish -> decoded-in-the-callback times for samples that carry a publish time, and
    `latency_ms["hand_frame"]` publish -> Frame ready on the asyncio side; `hand_paused_s` the
    seconds the hand image was unsubscribed (`ZenohTransport.hand_paused`)."""

    received: collections.Counter = field(default_factory=collections.Counter)
    malformed: collections.Counter = field(default_factory=collections.Counter)
    malformed_reasons: collections.Counter = field(default_factory=collections.Counter)
    gaps: collections.Counter = field(default_factory=collections.Counter)
    superseded: collections.Counter = field(default_factory=collections.Counter)
    latency_ms: dict[str, collections.deque] = field(default_factory=dict)
    hand_paused_s: float = 0.0

    def as_dict(self) -> dict:
        return {"received": dict(self.received), "malformed": dict(self.malformed),
                "malformed_reasons": dict(self.malformed_reasons), "gaps": dict(self.gaps),
                "superseded": dict(self.superseded), "hand_paused_s": round(self.hand_paused_s, 1)}


@dataclass
class _RawImage:
    msg: wire.ImageMsg
    received: float
    published: float | None      # publisher's wall clock, when it attached one


def check_camera(camera: str) -> None:
    if camera not in ("hand", "head"):
        raise ValueError(f"unknown camera {camera!r}; use 'hand' or 'head'")


class ZenohTransport:
    """One zenoh session to the robot side: sensor streams into `state` and Frames, commands out."""

    def __init__(self, robot: RobotConfig, zenoh_cfg: ZenohConfig, state: RobotState,
                 endpoint: str | None = None, extra_endpoints: list[str] | None = None):
        self.robot = robot
        self.zenoh_cfg = zenoh_cfg
        self.state = state
        self.endpoint = endpoint or zenoh_cfg.endpoint
        self.extra_endpoints = list(extra_endpoints or [])   # further robot-side publishers
        self.stats = DriverStats()
        self._lock = threading.Lock()
        self._session = None
        self._subs: list = []
        self._head_subscribed = False
        self._hand_sub = None
        self.hand_is_paused = False                # hand_paused(): the hand image unsubscribed for a while
        self._pubs: dict = {}
        self._command_keys: dict[str, str] = {}
        self.sent: collections.Counter = collections.Counter()   # commands published, per zenoh key
        self.gated = False          # images wait for release() (a stepped simulator's clock), state likewise
        self._loop: asyncio.AbstractEventLoop | None = None
        self._warned: set[tuple[str, str]] = set()
        # newest raw images (written on zenoh threads under _lock)
        self._raw: dict[str, _RawImage | None] = {"hand": None, "head": None, "depth": None}
        self._last_stamp: dict[str, float] = {}
        # asyncio side
        self._latest: dict[str, Frame | None] = {"hand": None, "head": None}
        self.seq = {"hand": 0, "head": 0}          # frames made per camera
        self._consumed_seq = {"hand": 0, "head": 0}
        self._new_frame: dict[str, asyncio.Event] = {}
        self._taps: list = []

    @property
    def connected(self) -> bool:
        return self._session is not None

    # -- lifecycle ---------------------------------------------------------------------------
    async def open(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._new_frame = {"hand": asyncio.Event(), "head": asyncio.Event()}
        self.state.source = self.endpoint
        self.state.bind(self._loop)
        self._session = await self._loop.run_in_executor(None, open_session, self.zenoh_cfg, "driver",
                                                         [self.endpoint, *self.extra_endpoints])
        r, t = self.robot, self.robot.topics
        self._subscribe({t.joint_states: self._on_joint_state, t.odom: self._on_odom})
        self._subscribe_hand()
        # commands: small, latency-critical: sent at once (express), ahead of bulk traffic
        self._command_keys = {name: key(r, getattr(t, name)) for name in COMMANDS}
        self._pubs = {name: self._session.declare_publisher(k, express=True, priority=zenoh.Priority.INTERACTIVE_HIGH)
                      for name, k in self._command_keys.items()}

    def _subscribe(self, callbacks: dict) -> list:
        """Subscribe each topic's callback; the new subscribers (also kept in `_subs`)."""
        subs = [self._session.declare_subscriber(key(self.robot, topic), cb) for topic, cb in callbacks.items()]
        self._subs += subs
        return subs

    def _subscribe_hand(self) -> None:
        self._hand_sub, = self._subscribe({self.robot.topics.hand_image:
                                           lambda s: self._on_image("hand", "hand_image", s)})

    @contextlib.asynccontextmanager
    async def hand_paused(self):
        """`async with transport.hand_paused():` the hand image unsubscribed for the block (a simulator
        renders none meanwhile, a robot's images stop crossing the link); subscribed again at its end,
        which waits up to robot.frame_timeout_s for a frame stamped after the pause began."""
        self.require_connected()
        if self.hand_is_paused:
            yield
            return
        latest = self._latest["hand"]
        sub, self._hand_sub = self._hand_sub, None
        self._subs.remove(sub)
        self.hand_is_paused = True
        paused_at = time.monotonic()
        await asyncio.get_running_loop().run_in_executor(None, sub.undeclare)
        try:
            yield
        finally:
            self.stats.hand_paused_s += time.monotonic() - paused_at
            if self._session is not None:
                self._subscribe_hand()
                try:
                    await self.latest_frame("hand", newer_than=None if latest is None else latest.stamp)
                except RobotNotResponding as exc:     # the leaves have their own frame timeouts
                    log.warning("hand camera resubscribed, no frame yet: %s", exc)
            self.hand_is_paused = False

    def _subscribe_head(self) -> None:
        """The head RGB-D streams, from the first call that wants a head frame on."""
        if self._head_subscribed:
            return
        t = self.robot.topics
        self._subscribe({t.head_rgb: lambda s: self._on_image("head", "head_rgb", s),
                         t.head_depth: lambda s: self._on_image("depth", "head_depth", s)})
        self._head_subscribed = True

    async def wait_for_robot(self, timeout: float) -> None:
        """Until joint states, odometry and a hand frame arrived; RobotNotResponding naming what did not."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if not self.missing_streams():
                return
            await asyncio.sleep(0.02)
        missing = self.missing_streams()
        if missing:
            raise RobotNotResponding(
                f"no data from the robot on {', '.join(missing)} within {timeout:g} s "
                f"(zenoh endpoint {self.endpoint}, namespace {self.robot.namespace!r}): "
                f"is the robot or `clickbot sim` running there?")

    def missing_streams(self) -> list[str]:
        missing = [key(self.robot, getattr(self.robot.topics, name)) for name in self.state.missing()]
        if self._latest["hand"] is None:
            missing.append(key(self.robot, self.robot.topics.hand_image))
        return missing

    async def close(self) -> None:
        session, self._session = self._session, None
        if session is None:
            return
        for sub in self._subs:
            try:
                sub.undeclare()
            except Exception:
                pass
        self._subs = []
        self._head_subscribed = False
        self._hand_sub = None
        await asyncio.get_running_loop().run_in_executor(None, session.close)

    def put(self, name: str, payload: bytes) -> None:
        """Publish a command (`name` one of COMMANDS)."""
        self.require_connected()
        self._pubs[name].put(payload)
        self.sent[self._command_keys[name]] += 1
        self._tap(name, payload)

    def add_tap(self, callback) -> None:
        """`callback(stream, payload)` for every state message received and command sent (see above)."""
        self._taps.append(callback)

    def _tap(self, stream: str, payload: bytes) -> None:
        for tap in list(self._taps):
            try:
                tap(stream, payload)
            except Exception as exc:
                self._taps.remove(tap)
                log.warning("wire tap %r removed: it raised %r", tap, exc)

    def query(self, key_expr: str, request: dict, timeout_s: float) -> dict:
        """One blocking JSON query (a robot-side service such as the simulator's `sim/step`); raises
        RobotNotResponding when nobody answers and RuntimeError when the service refuses."""
        self.require_connected()
        for reply in self._session.get(key_expr, payload=json.dumps(request).encode(), timeout=timeout_s):
            if reply.ok is None:
                raise RuntimeError(f"{key_expr} refused {request}: {reply.err.payload.to_bytes()[:200]!r}")
            data = json.loads(reply.ok.payload.to_bytes())
            if not isinstance(data, dict):
                raise RuntimeError(f"{key_expr}: reply is not a JSON object")
            return data
        raise RobotNotResponding(f"no answer to {key_expr} within {timeout_s:g} s from {self.endpoint}")

    def arrived(self, stream: str) -> float | None:
        """The stamp of the newest sample that arrived on 'state' (joint states and odometry), 'hand' or
        'head' (an image, with its depth for the head), delivered or held; None before the first, and
        for the head while it is not subscribed."""
        if stream == "state":
            return self.state.arrived_stamp()
        if stream == "head" and not self._head_subscribed:
            return None
        with self._lock:
            raws = [self._raw[stream]] + ([self._raw["depth"]] if stream == "head" else [])
        stamps = [r.msg.stamp for r in raws if r is not None]
        latest = self._latest.get(stream)
        if len(stamps) == len(raws):
            return min(stamps)
        return None if latest is None else latest.stamp

    def release(self) -> None:
        """Gated delivery (a stepped simulator): commit the held state, then turn the images that came
        with it into frames, in one go: whoever wakes sees the whole instant."""
        if self.state.commit():
            with self._lock:
                self._last_stamp.clear()
        for camera in ("hand", "head") if self._head_subscribed else ("hand",):
            self._frame_ready(camera)

    def require_connected(self) -> None:
        if self._session is None:
            raise RuntimeError("driver not connected: use `async with driver` or `await driver.connect()`")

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
            rate = self.robot.hand_camera.rate_hz if slot == "hand" else self.robot.head_camera.rate_hz
            if last is not None and msg.stamp - last > 1.5 / rate:
                self.stats.gaps[kind] += int(round((msg.stamp - last) * rate)) - 1
            self._last_stamp[kind] = msg.stamp
            self._raw[slot] = _RawImage(msg, received, published)
        loop = self._loop
        if loop is not None and not loop.is_closed() and not self.gated:
            loop.call_soon_threadsafe(self._frame_ready, "hand" if slot == "hand" else "head")

    def _on_state(self, kind: str, decode, add, sample) -> None:
        payload = sample.payload.to_bytes()
        try:
            msg = decode(payload)
        except wire.MalformedMessage as exc:
            self._malformed(kind, exc)
            return
        self._tap(kind, payload)
        published = publish_time_of(sample)
        with self._lock:
            self.stats.received[kind] += 1
            if published is not None:
                self._add_latency(kind, (time.time() - published) * 1e3)
        if add(msg):                      # the robot's clock went back (a simulator reset)
            with self._lock:
                self._last_stamp.clear()

    def _on_joint_state(self, sample) -> None:
        self._on_state("joint_states", wire.decode_joint_state, self.state.add_joint_state, sample)

    def _on_odom(self, sample) -> None:
        self._on_state("odom", wire.decode_odometry, self.state.add_odometry, sample)

    # -- frames (asyncio thread) -------------------------------------------------------------
    def _take_raw(self, camera: str) -> tuple[_RawImage | None, _RawImage | None]:
        """The newest unread image of `camera` (with its depth image for the head), or None while
        the head's depth image of that stamp has still to come."""
        with self._lock:
            if camera == "hand":
                raw, self._raw["hand"] = self._raw["hand"], None
                return raw, None
            raw, depth = self._raw["head"], self._raw["depth"]
            if raw is None:
                return None, None
            period = 1.0 / self.robot.head_camera.rate_hz
            matched = depth is not None and abs(depth.msg.stamp - raw.msg.stamp) < 0.25 * period
            no_depth_stream = (depth is None and self.stats.received["head_rgb"] > 3) or (
                depth is not None and depth.msg.stamp < raw.msg.stamp - 1.0)
            if not matched and no_depth_stream:
                depth = None        # no (live) depth stream: colour alone
            elif not matched:
                return None, None   # wait for the depth image of this stamp
            self._raw["head"] = None
            return raw, depth

    def _frame_ready(self, camera: str) -> None:
        raw, depth = self._take_raw(camera)
        if raw is None:
            return
        matched = self.state.at(raw.msg.stamp)
        if matched is None:
            return                     # no kinematics yet: a frame without a pose is no frame
        joints, odom = matched
        pose = kinematics.camera_pose(joints.position, odom.pose, camera)
        image = raw.msg.array
        if image.ndim == 2:
            image = np.repeat(image[:, :, None], 3, axis=2)
        depth_m = None
        if depth is not None:
            d = depth.msg.array
            depth_m = d.astype(np.float32) * (1e-3 if d.dtype == np.uint16 else 1.0)
        self.seq[camera] += 1
        if self._latest[camera] is not None and self._latest[camera].seq > self._consumed_seq[camera]:
            self.stats.superseded[camera] += 1
        self._latest[camera] = Frame(image=image, stamp=raw.msg.stamp, camera_pose=pose, seq=self.seq[camera],
                                     depth=depth_m, camera=camera)
        if raw.published is not None:      # publish -> Frame ready on the asyncio side
            with self._lock:
                self._add_latency(f"{camera}_frame", (time.time() - raw.published) * 1e3)
        event, self._new_frame[camera] = self._new_frame[camera], asyncio.Event()
        event.set()

    async def latest_frame(self, camera: Camera = "hand", newer_than: float | None = None,
                           timeout: float | None = None) -> Frame:
        """The newest frame, optionally one stamped after `newer_than` (robot time). After a robot
        clock reset (a simulator reset) a frame of the new clock also counts as newer when
        `newer_than` lies more than a second ahead of it."""
        return await self._wait_frame(camera, newer_than, None, timeout)

    async def frames(self, camera: Camera = "hand") -> AsyncIterator[Frame]:
        check_camera(camera)
        last = 0
        while True:
            frame = await self._wait_frame(camera, None, last, None)
            last = frame.seq
            yield frame

    async def _wait_frame(self, camera: str, newer_than: float | None, after_seq: int | None,
                          timeout: float | None) -> Frame:
        check_camera(camera)
        self.require_connected()
        if camera == "head":
            self._subscribe_head()
        timeout = self.robot.frame_timeout_s if timeout is None else timeout
        deadline = time.monotonic() + timeout
        while True:
            frame = self._latest[camera]
            if frame is not None and (after_seq is None or frame.seq > after_seq) and (
                    newer_than is None or frame.stamp > newer_than
                    or (self.state.resets and newer_than > frame.stamp + 1.0)):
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
