"""A synthetic HSR-like zenoh publisher: the transport's reference source, no physics, no rendering.

It puts the same CDR messages on the same keys as the simulator (hand image rgb8, joint states,
odometry), each sample carrying its wall-clock publish time as an attachment, and integrates
the base Twist and arm/head velocity commands it receives into its joint states and odometry
(kinematically, with a safety stop). It exists to measure the transport on its own (the
simulator's rendering would otherwise set the pace) and to test the driver's wire handling in a
separate process without pybullet. The image is a moving test pattern, not a camera view.

    python -m sim_driver.synthetic --endpoint tcp/127.0.0.1:7448 --rate 25 [--seconds S]

prints "ready" on stdout once it publishes; stops on SIGTERM/SIGINT or after --seconds.
"""
from __future__ import annotations

import argparse
import signal
import sys
import threading
import time

import numpy as np

from drivers import wire
from drivers.zenoh_session import key, open_session, publish_time_attachment
from sim_driver.config import SimNodeConfig, load_node_config

JOINTS = ["arm_lift_joint", "arm_flex_joint", "arm_roll_joint", "wrist_flex_joint", "wrist_roll_joint",
          "head_pan_joint", "head_tilt_joint", "hand_motor_joint"]


class SyntheticRobot:
    """Publishes hand images at `rate_hz`, joint states/odometry at twice that; follows velocity commands."""

    def __init__(self, cfg: SimNodeConfig, endpoint: str | None = None, rate_hz: float | None = None,
                 width: int | None = None, height: int | None = None):
        self.cfg = cfg
        self.rate_hz = rate_hz or cfg.robot.hand_camera.rate_hz
        self.width = width or cfg.robot.hand_camera.width
        self.height = height or cfg.robot.hand_camera.height
        self.session = open_session(cfg.zenoh, "robot", endpoint)
        r, t = cfg.robot, cfg.robot.topics
        self._pub_image = self.session.declare_publisher(key(r, t.hand_image))
        self._pub_joints = self.session.declare_publisher(key(r, t.joint_states))
        self._pub_odom = self.session.declare_publisher(key(r, t.odom))
        self._lock = threading.Lock()
        self.q = {j: 0.0 for j in JOINTS}
        self.qdot = {j: 0.0 for j in JOINTS}
        self.base = np.zeros(3)            # x, y, yaw
        self.base_cmd = np.zeros(3)        # vx, vy, wz in the base frame
        self._last_cmd = 0.0
        self.malformed = 0
        self._subs = [self.session.declare_subscriber(key(r, t.base_cmd), self._on_base),
                      self.session.declare_subscriber(key(r, t.arm_cmd), self._on_traj),
                      self.session.declare_subscriber(key(r, t.head_cmd), self._on_traj)]
        self._pattern = self._make_pattern()

    def _make_pattern(self) -> np.ndarray:
        yy, xx = np.mgrid[0:self.height, 0:self.width]
        img = np.zeros((self.height, self.width, 3), np.uint8)
        img[..., 0] = (xx * 255 // max(self.width - 1, 1)).astype(np.uint8)
        img[..., 1] = (yy * 255 // max(self.height - 1, 1)).astype(np.uint8)
        img[..., 2] = (((xx // 40) + (yy // 40)) % 2 * 255).astype(np.uint8)
        return img

    # -- commands (zenoh threads) -------------------------------------------------------------
    def _on_base(self, sample) -> None:
        try:
            v = wire.decode_twist(sample.payload.to_bytes())
        except wire.MalformedMessage:
            self.malformed += 1
            return
        with self._lock:
            self.base_cmd = np.array([v[0], v[1], v[5]])
            self._last_cmd = time.monotonic()

    def _on_traj(self, sample) -> None:
        try:
            traj = wire.decode_joint_trajectory(sample.payload.to_bytes())
        except wire.MalformedMessage:
            self.malformed += 1
            return
        if not traj.points:
            return
        pt = traj.points[0]
        with self._lock:
            for i, name in enumerate(traj.joint_names):
                if name not in self.q:
                    continue
                if len(pt.velocities):
                    self.qdot[name] = float(pt.velocities[i])
                elif len(pt.positions):
                    self.q[name] = float(pt.positions[i])
                    self.qdot[name] = 0.0
            self._last_cmd = time.monotonic()

    # -- main loop ---------------------------------------------------------------------------------
    def _integrate(self, dt: float) -> None:
        with self._lock:
            if time.monotonic() - self._last_cmd > self.cfg.sim.safety_stop_s:
                self.base_cmd[:] = 0.0
                self.qdot = {j: 0.0 for j in JOINTS}
            for j in JOINTS:
                self.q[j] += self.qdot[j] * dt
            c, s = np.cos(self.base[2]), np.sin(self.base[2])
            vx, vy, wz = self.base_cmd
            self.base += dt * np.array([c * vx - s * vy, s * vx + c * vy, wz])

    def _base_pose(self) -> np.ndarray:
        x, y, yaw = self.base
        pose = np.eye(4)
        pose[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
        pose[:2, 3] = (x, y)
        return pose

    def run(self, seconds: float | None, stop: threading.Event) -> int:
        period = 1.0 / (2 * self.rate_hz)          # joint states at twice the camera rate
        start = time.monotonic()
        next_tick, tick, frames = start, 0, 0
        print("ready", flush=True)
        while not stop.is_set() and (seconds is None or time.monotonic() - start < seconds):
            now = time.monotonic()
            if now < next_tick:
                time.sleep(next_tick - now)
            self._integrate(period)
            stamp = tick * period
            with self._lock:
                q, qdot = dict(self.q), dict(self.qdot)
            self._pub_joints.put(wire.encode_joint_state(stamp, q, qdot), attachment=publish_time_attachment())
            self._pub_odom.put(wire.encode_odometry(stamp, self._base_pose()), attachment=publish_time_attachment())
            if tick % 2 == 0:
                img = np.roll(self._pattern, frames % self.width, axis=1)
                payload = wire.encode_image(img, stamp)
                self._pub_image.put(payload, attachment=publish_time_attachment())
                frames += 1
            tick += 1
            next_tick += period
        return frames

    def close(self) -> None:
        self.session.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--endpoint", default=None)
    parser.add_argument("--rate", type=float, default=None, help="camera rate, Hz")
    parser.add_argument("--seconds", type=float, default=None)
    parser.add_argument("--width", type=int, default=None)
    parser.add_argument("--height", type=int, default=None)
    parser.add_argument("--config", default=None)
    parser.add_argument("--set", action="append", default=[])
    args = parser.parse_args(argv)
    cfg = load_node_config(args.config, args.set)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    robot = SyntheticRobot(cfg, args.endpoint, args.rate, args.width, args.height)
    try:
        robot.run(args.seconds, stop)
    finally:
        robot.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
