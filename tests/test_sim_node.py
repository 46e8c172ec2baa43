"""The simulator node on the wire: real `python -m sim_driver` subprocess, real zenoh, rosbags decoding."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import sim_process

from drivers import kinematics as kin
from drivers import wire
from drivers.sim_process import SimProcess, SimStartError
from drivers.zenoh_session import key, open_session, sim_key

ROOT = Path(__file__).resolve().parent.parent
TP = wire.TrajectoryPoint
# small renders keep the tests fast; intrinsics scaled with the image (same 99 deg field of view)
SMALL = ["robot.hand_camera.width=160", "robot.hand_camera.height=120", "robot.hand_camera.fx=51.375",
         "robot.hand_camera.fy=51.375", "robot.hand_camera.cx=80.0", "robot.hand_camera.cy=60.0",
         "robot.head_camera.width=80", "robot.head_camera.height=60", "robot.head_camera.f=68.75",
         "robot.head_camera.rate_hz=5.0"]


class Client:
    """Latest decoded message per topic, plus JSON calls to the sim services."""

    def __init__(self, sim: SimProcess):
        self.cfg = sim.cfg
        self.robot = sim.cfg.robot
        self.session = open_session(sim.cfg.zenoh, "driver")
        self.lock = threading.Lock()
        self.latest: dict[str, object] = {}
        self.count: dict[str, int] = {}
        t = self.robot.topics
        decoders = {t.hand_image: wire.decode_image, t.head_rgb: wire.decode_image, t.head_depth: wire.decode_image,
                    t.joint_states: wire.decode_joint_state, t.odom: wire.decode_odometry}
        self.subs = [self.session.declare_subscriber(key(self.robot, topic), self._on(topic, dec))
                     for topic, dec in decoders.items()]

    def _on(self, topic, decode):
        def callback(sample):
            msg = decode(sample.payload.to_bytes())
            with self.lock:
                self.latest[topic] = msg
                self.count[topic] = self.count.get(topic, 0) + 1
        return callback

    def get(self, topic: str):
        with self.lock:
            return self.latest.get(topic)

    def wait_for(self, topic: str, pred=lambda m: True, timeout: float = 20.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            msg = self.get(topic)
            if msg is not None and pred(msg):
                return msg
            time.sleep(0.01)
        raise TimeoutError(f"no {topic} message matching within {timeout} s (last: {self.get(topic)})")

    def call(self, service: str, req: dict | None = None, timeout: float = 30.0) -> dict:
        for reply in self.session.get(sim_key(self.robot, service), payload=json.dumps(req or {}).encode(),
                                      timeout=timeout):
            if reply.ok is None:
                raise RuntimeError(reply.err.payload.to_bytes().decode())
            return json.loads(reply.ok.payload.to_bytes())
        raise TimeoutError(f"no reply from sim/{service}")

    def put(self, topic: str, payload: bytes) -> None:
        self.session.put(key(self.robot, topic), payload)

    def close(self) -> None:
        self.session.close()


@pytest.fixture(scope="module")
def sim():
    with sim_process(scene="vosvs", seed=1, overrides=SMALL, namespace="bot1") as proc:
        yield proc


@pytest.fixture
def client(sim):
    c = Client(sim)
    c.call("reset", {"scene": "vosvs", "seed": 1})
    yield c
    c.close()


def sim_time(c: Client) -> float:
    return c.call("status")["sim_time"]


def test_frames_and_state_arrive_decoded(client):
    t = client.robot.topics
    hand = client.wait_for(t.hand_image)
    assert hand.encoding == "rgb8" and hand.array.shape == (120, 160, 3) and hand.array.dtype == np.uint8
    assert hand.array.std() > 5                                  # a rendered scene, not a blank
    depth = client.wait_for(t.head_depth)
    assert depth.encoding == "32FC1" and depth.array.shape == (60, 80)
    assert np.nanmin(depth.array) > 0.0
    rgb = client.wait_for(t.head_rgb)
    assert rgb.array.shape == (60, 80, 3)
    js = client.wait_for(t.joint_states)
    assert set(kin.REPORTED_JOINTS) <= set(js.position)
    assert js.position["arm_flex_joint"] == pytest.approx(-1.85, abs=0.01)     # starts in find_floor
    odom = client.wait_for(t.odom)
    np.testing.assert_allclose(odom.pose, np.eye(4), atol=1e-3)
    # ground-truth boxes of that very frame, keyed by its stamp; the namespace prefixes the keys
    status = client.call("status")
    assert any(k.startswith("bot1/hsrb/hand_camera") for k in status["published"])
    frame = client.wait_for(t.hand_image, lambda m: m.stamp > hand.stamp)
    boxes = client.call("boxes", {"stamp": frame.stamp})
    assert boxes["stamp"] == pytest.approx(frame.stamp) and boxes["width"] == 160
    labels = {b["label"] for b in boxes["boxes"]}
    assert "bin" in labels and len(labels & {"apple", "gelatin_box", "soup_can"}) >= 2
    for b in boxes["boxes"]:
        x1, y1, x2, y2 = b["box"]
        assert 0 <= x1 < x2 <= 160 and 0 <= y1 < y2 <= 120 and b["pixels"] > 0


def test_arm_velocity_stream_and_position_trajectory_move_joints(client):
    t = client.robot.topics
    start = client.wait_for(t.joint_states).position
    # velocity streaming: arm_lift down at 0.1 m/s, streamed faster than the safety stop
    for _ in range(15):
        down = TP(np.zeros(0), np.array([-0.1]), 0.05)
        client.put(t.arm_cmd, wire.encode_joint_trajectory(["arm_lift_joint"], [down]))
        time.sleep(0.05)
    js = client.wait_for(t.joint_states, lambda m: m.position["arm_lift_joint"] < start["arm_lift_joint"] - 0.02)
    assert js.position["arm_flex_joint"] == pytest.approx(start["arm_flex_joint"], abs=0.01)
    # position trajectory on the head
    client.put(t.head_cmd, wire.encode_joint_trajectory(["head_pan_joint"], [TP(np.array([0.5]), np.zeros(0), 1.0)]))
    js = client.wait_for(t.joint_states, lambda m: abs(m.position["head_pan_joint"] - 0.5) < 0.01)
    assert js.position["head_tilt_joint"] == pytest.approx(start["head_tilt_joint"], abs=0.01)


def test_safety_stop_halts_base_without_commands(client):
    """sim.safety_stop_s after the last base command the base stands still: not before, and at the latest
    one physics step and one control period later (the test steps the simulator, so it knows when)."""
    t, sim = client.robot.topics, client.cfg.sim
    dt, period, limit = 1.0 / sim.physics_hz, 1.0 / client.cfg.robot.control.rate_hz, sim.safety_stop_s
    base_key = key(client.robot, t.base_cmd)
    client.call("step", {"n": 0})                                   # paused: the test owns time
    try:
        received = client.call("status")["received"].get(base_key, 0)
        stops_before = client.call("status")["safety_stops"]
        client.put(t.base_cmd, wire.encode_twist(np.array([0.2, 0, 0, 0, 0, 0])))
        deadline = time.monotonic() + 10
        while client.call("status")["received"].get(base_key, 0) <= received:
            assert time.monotonic() < deadline, "the simulator never received the command"
            time.sleep(0.01)
        t_cmd = client.call("status")["sim_time"]                   # applied from the next step on

        def state_after(seconds):
            reply = client.call("step", {"n": round((t_cmd + seconds - client.call("status")["sim_time"]) / dt)})
            return client.wait_for(t.odom, lambda m: m.stamp >= reply["published"]["state"] - 1e-9)

        start = state_after(0.0)
        still_moving = state_after(limit - 0.03)
        assert still_moving.twist[0] > 0.1 and still_moving.stamp < t_cmd + limit
        stopped = state_after(limit + dt + period)
        assert stopped.stamp >= t_cmd + limit + dt and abs(stopped.twist[0]) < 1e-3
        assert client.call("status")["safety_stops"] > stops_before
        later = state_after(limit + dt + period + 0.3)
        assert later.pose[0, 3] == pytest.approx(stopped.pose[0, 3], abs=1e-4)
        assert stopped.pose[0, 3] - start.pose[0, 3] <= 0.2 * (limit + dt + period)
    finally:
        client.call("step", {"run": True})


APP_DRIVING = """
import asyncio, sys
from app.config import load_config
from drivers.sim import SimDriver
cfg = load_config(overrides=sys.argv[2:])
async def main():
    async with SimDriver(cfg.robot, cfg.zenoh, endpoint=sys.argv[1], start_sim=False) as robot:
        print("driving", flush=True)
        await robot.move_base_relative(5.0, 0.0, 0.0, timeout=120)
asyncio.run(main())
"""


def test_sigkill_of_the_app_stops_the_robot_within_the_safety_stop_time(sim, client):
    """An application killed mid-move sends nothing more: the simulator's safety stop halts the base
    within sim.safety_stop_s (plus one physics step and one control period) of the kill."""
    t, cfg = client.robot.topics, client.cfg
    odom: list = []
    sub = client.session.declare_subscriber(key(client.robot, t.odom),
                                            lambda sample: odom.append(wire.decode_odometry(sample.payload.to_bytes())))
    overrides = SMALL + ["robot.namespace=bot1"]
    app = subprocess.Popen([sys.executable, "-c", APP_DRIVING, sim.endpoint, *overrides], stdout=subprocess.PIPE,
                           text=True, cwd=ROOT)
    try:
        assert app.stdout.readline().strip() == "driving"
        client.wait_for(t.odom, lambda m: m.twist[0] > 0.1, timeout=30)     # the app drives the base
        app.kill()                                                   # SIGKILL: no goodbye, no stop command
        app.wait(10)
        killed_at = client.call("status")["sim_time"]
        client.wait_for(t.odom, lambda m: m.stamp > killed_at + 1.0, timeout=30)
    finally:
        if app.poll() is None:
            app.kill()
        sub.undeclare()
    bound = cfg.sim.safety_stop_s + 1.0 / cfg.sim.physics_hz + 1.0 / cfg.robot.control.rate_hz
    still = [m for m in odom if m.stamp > killed_at + bound]
    assert still and all(abs(m.twist[0]) < 1e-3 for m in still), [(m.stamp, m.twist[0]) for m in odom[-40:]]


def test_malformed_commands_are_counted_and_dropped(client):
    t = client.robot.topics
    before = client.call("status")["malformed_total"]
    client.put(t.base_cmd, b"\x00\x01garbage")
    client.put(t.arm_cmd, wire.encode_joint_trajectory(["elbow_joint"], [TP(np.array([0.1]), np.zeros(0), 1.0)]))
    client.put(t.gripper_grasp, wire.encode_float64(-5.0))
    client.put(t.arm_cmd, wire.encode_twist(np.zeros(6)))                     # wrong type on the key
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        status = client.call("status")
        if status["malformed_total"] >= before + 4:
            break
        time.sleep(0.05)
    assert status["malformed_total"] == before + 4
    arm_key = key(client.robot, t.arm_cmd)
    assert sum(status["malformed"][arm_key].values()) >= 2
    assert status["malformed"][arm_key].get("joint", 0) >= 1
    # still alive and publishing
    js = client.wait_for(t.joint_states)
    client.wait_for(t.joint_states, lambda m: m.stamp > js.stamp)


def test_force_grasp_holds_object_when_lifted(client):
    t = client.robot.topics
    objs = client.call("object_poses")["objects"]
    can = next(o for o in objs if o["label"] == "soup_can")
    q = kin.pose_joints("find_floor")
    q["arm_lift_joint"] = 0.05
    grasp = kin.link_pose("hand_grasp_frame", q)
    client.call("step", {"n": 0})                                   # pause: stepped from here on
    client.call("move_object", {"id": can["id"], "position": [grasp[0, 3], grasp[1, 3], 0.051]})
    client.put(t.arm_cmd, wire.encode_joint_trajectory(
        list(kin.ARM_JOINTS), [TP(np.array([q[n] for n in kin.ARM_JOINTS]), np.zeros(0), 4.0)]))
    time.sleep(0.3)
    client.call("step", {"n": 240 * 5})
    contacts = client.call("contacts")
    assert can["id"] in contacts["between_fingers"] and contacts["held"] is None
    client.put(t.gripper_grasp, wire.encode_float64(10.0))
    time.sleep(0.3)
    client.call("step", {"n": 240})
    client.put(t.arm_cmd, wire.encode_joint_trajectory(["arm_lift_joint"], [TP(np.array([0.35]), np.zeros(0), 2.5)]))
    time.sleep(0.3)
    client.call("step", {"n": 240 * 3})
    contacts = client.call("contacts")
    assert contacts["held"] == can["id"] and contacts["grasping"]
    assert contacts["opening_m"] == pytest.approx(0.066, abs=0.01)             # the can's diameter
    lifted = next(o for o in client.call("object_poses")["objects"] if o["id"] == can["id"])
    assert lifted["position"][2] > 0.3
    client.call("step", {"run": True})
    js = client.wait_for(t.joint_states, lambda m: m.stamp > contacts["sim_time"])
    assert kin.gripper_opening_m(js.position["hand_motor_joint"]) == pytest.approx(contacts["opening_m"], abs=0.005)
    assert js.effort["hand_motor_joint"] == pytest.approx(10.0)


def test_bad_service_requests_get_clear_errors(client):
    with pytest.raises(RuntimeError, match="unknown scene"):
        client.call("reset", {"scene": "moon"})
    with pytest.raises(RuntimeError, match="no hand frame with stamp"):
        client.call("boxes", {"stamp": 12345.0})
    with pytest.raises(RuntimeError, match="n must be"):
        client.call("step", {"n": -1})
    with pytest.raises(RuntimeError, match="unknown object"):
        client.call("spawn", {"label": "unicorn", "position": [1.0, 0.0]})


def test_spawned_person_is_a_body_with_ground_truth(client):
    rec = client.call("spawn", {"label": "person", "position": [1.0, 0.4], "yaw": 3.1, "role": "placement"})["object"]
    assert rec["kind"] == "person" and rec["role"] == "placement"
    poses = {o["id"]: o for o in client.call("object_poses")["objects"]}
    assert poses[rec["id"]]["label"] == "person"
    assert poses[rec["id"]]["position"][:2] == pytest.approx([1.0, 0.4], abs=0.05)
    # the world goes on with the new body: frames keep coming (and see it)
    t_spawn = client.call("status")["sim_time"]
    frame = client.wait_for(client.robot.topics.hand_image, lambda m: m.stamp > t_spawn + 0.1)
    boxes = client.call("boxes", {"stamp": frame.stamp})
    assert rec["id"] in {b["id"] for b in boxes["boxes"]}


def test_start_failure_is_reported_not_hung():
    proc = sim_process(scene="nowhere", timeout_s=30)
    with pytest.raises(SimStartError, match="exited with code 2"):
        proc.start()
    assert proc.config_path is None                  # its private config file is gone


@pytest.mark.slow
def test_realtime_mode_follows_the_wall_clock():
    with sim_process(scene="empty", mode="realtime", overrides=SMALL + ["sim.head_camera=false"]) as proc:
        c = Client(proc)
        try:
            t0, w0 = c.call("status")["sim_time"], time.monotonic()
            time.sleep(3.0)
            t1, w1 = c.call("status")["sim_time"], time.monotonic()
            assert (t1 - t0) / (w1 - w0) == pytest.approx(1.0, rel=0.2)
        finally:
            c.close()


def test_a_realtime_simulator_that_fell_behind_slips_instead_of_catching_up():
    """Stopped for 2 s (as a CPU too busy for its physics would leave it), a realtime simulator lets the
    lost time go and goes on at the wall clock's pace, publishing frames: it once stayed behind for good,
    rendering nothing while physics tried to catch up."""
    with sim_process(scene="empty", mode="realtime", overrides=SMALL + ["sim.head_camera=false"]) as proc:
        c = Client(proc)
        try:
            c.wait_for(c.robot.topics.hand_image, timeout=30)
            os.kill(proc.proc.pid, signal.SIGSTOP)
            time.sleep(2.0)
            os.kill(proc.proc.pid, signal.SIGCONT)
            t0, w0 = c.call("status")["sim_time"], time.monotonic()
            time.sleep(1.0)
            status = c.call("status")
            assert status["slips"] >= 1 and status["slipped_s"] > 1.5
            assert (status["sim_time"] - t0) / (time.monotonic() - w0) < 1.5     # no burst of 2 s of physics
            frame = c.wait_for(c.robot.topics.hand_image, lambda m: m.stamp > t0, timeout=5)
            assert frame.stamp > t0
        finally:
            c.close()


def test_a_taken_port_is_reported_clearly():
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        with pytest.raises(SimStartError, match="Address already in use"):
            sim_process(scene="empty", port=s.getsockname()[1], timeout_s=30).start()


def test_a_camera_nobody_subscribes_to_is_not_rendered():
    """Rendering is the simulator's main cost: the head RGB-D is rendered only while someone listens."""
    with sim_process(scene="empty", overrides=SMALL) as proc:
        cfg = proc.cfg
        session = open_session(cfg.zenoh, "driver")
        topics, robot = cfg.robot.topics, cfg.robot
        try:
            got: dict[str, int] = {"hand": 0, "head": 0}

            def count(name):
                def cb(_sample):
                    got[name] += 1
                return cb

            session.declare_subscriber(key(robot, topics.hand_image), count("hand"))

            def published() -> dict:
                for reply in session.get(sim_key(robot, "status"), timeout=10):
                    return json.loads(reply.ok.payload.to_bytes())["published"]
                raise AssertionError("no status reply")

            time.sleep(3.0)
            assert got["hand"] > 10 and published().get(key(robot, topics.head_rgb), 0) == 0
            session.declare_subscriber(key(robot, topics.head_rgb), count("head"))
            deadline = time.monotonic() + 20
            while got["head"] < 3 and time.monotonic() < deadline:
                time.sleep(0.05)
            assert got["head"] >= 3                         # someone listens now: it is rendered
        finally:
            session.close()


def test_a_negative_seed_or_a_bad_sim_field_is_refused_by_name_before_the_node_starts(capsys):
    from sim_driver.__main__ import main

    assert main(["--seed", "-3"]) == 2
    assert "--seed -3" in capsys.readouterr().err
    assert main(["--set", "sim.seed=-1"]) == 2
    assert "sim.seed" in capsys.readouterr().err
