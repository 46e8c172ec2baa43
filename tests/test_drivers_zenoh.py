"""The zenoh driver against a separate publisher process (sim_driver.synthetic), real zenoh.

Covers: frames arrive with a camera pose, latest-frame semantics for a slow consumer,
malformed payloads are dropped and counted while the driver keeps running, a missing robot is a
clear error and not a hang, and the closed loops reach their targets on measured state.
"""
import asyncio
import threading
import time

import numpy as np
import pytest
from helpers import free_endpoint, synthetic_robot

from app.config import load_config
from drivers import kinematics, wire
from drivers.zenoh_driver import RobotNotResponding, ZenohDriver
from drivers.zenoh_session import key
from sim_driver.synthetic import SyntheticRobot


@pytest.fixture(scope="module")
def robot():
    with synthetic_robot(seconds=120, rate=25) as endpoint:
        yield endpoint


def _cfg(**over):
    return load_config(None, [f"{k}={v}" for k, v in over.items()])


def _sections(**over):
    """The robot and zenoh sections a driver is built from."""
    cfg = _cfg(**over)
    return cfg.robot, cfg.zenoh


async def test_frames_arrive_with_camera_pose(robot):
    cfg = _cfg()
    async with ZenohDriver(cfg.robot, cfg.zenoh, robot) as driver:
        frame = await driver.latest_frame("hand")
        assert frame.image.shape == (120, 160, 3) and frame.image.dtype == np.uint8
        js = driver.joint_state()
        expected = kinematics.camera_pose(js.position, driver.base_pose(), "hand")
        np.testing.assert_allclose(frame.camera_pose, expected, atol=1e-6)   # robot at rest
        newer = await driver.latest_frame("hand", newer_than=frame.stamp)
        assert newer.stamp > frame.stamp and newer.seq > frame.seq
        assert driver.stats.received["hand_image"] >= 2
        assert driver.stats.latency_ms["hand_image"]                           # publish times attached


async def test_slow_consumer_gets_the_newest_frame_never_a_backlog(robot):
    async with ZenohDriver(*_sections(), robot) as driver:
        seqs = []
        async for frame in driver.frames("hand"):
            # at the moment it is handed out, it is the newest frame the driver has
            assert frame.seq == driver.transport.seq["hand"]
            seqs.append(frame.seq)
            if len(seqs) == 4:
                break
            await asyncio.sleep(0.3)            # a slow consumer: ~7 frames arrive meanwhile
        gaps = np.diff(seqs)
        assert np.all(gaps >= 4), seqs          # skipped to the newest, no queue of old frames
        assert driver.stats.superseded["hand"] >= 10


async def test_malformed_payloads_are_dropped_and_counted():
    """The test is the robot here (its own listening session, in a thread): zenoh peers do not
    forward between two clients of the same robot, so the garbage must come from the robot side."""
    cfg = _cfg()
    endpoint = free_endpoint()
    robot = SyntheticRobot(cfg, endpoint, rate_hz=25, width=160, height=120)
    stop = threading.Event()
    thread = threading.Thread(target=robot.run, args=(30.0, stop), daemon=True)
    thread.start()
    try:
        async with ZenohDriver(cfg.robot, cfg.zenoh, endpoint) as driver:
            for _ in range(3):
                robot.session.put(key(cfg.robot, cfg.robot.topics.hand_image), b"\x00\x01\x00\x00garbage")
                robot.session.put(key(cfg.robot, cfg.robot.topics.joint_states), b"not cdr at all")
                bad_size = wire.encode_image(np.zeros((10, 10, 3), np.uint8), 1.0)
                bad_size = bad_size[:-20]                      # truncated pixel data
                robot.session.put(key(cfg.robot, cfg.robot.topics.hand_image), bad_size)
            deadline = time.monotonic() + 5
            while (driver.stats.malformed["hand_image"] < 6 or driver.stats.malformed["joint_states"] < 3) \
                    and time.monotonic() < deadline:
                await asyncio.sleep(0.05)
            assert driver.stats.malformed["hand_image"] == 6
            assert driver.stats.malformed["joint_states"] == 3
            assert driver.stats.malformed_reasons["hand_image:cdr"] == 6
            last = (await driver.latest_frame()).stamp
            assert (await driver.latest_frame(newer_than=last, timeout=2.0)).stamp > last   # still running
            assert driver.joint_state().position                                            # state intact
    finally:
        stop.set()
        thread.join(5)
        robot.close()


async def test_missing_robot_is_a_clear_error_not_a_hang():
    cfg = _cfg(**{"robot.frame_timeout_s": 1.0, "robot.link_lost_s": 0.5})
    endpoint = free_endpoint()
    t0 = time.monotonic()
    with pytest.raises(RobotNotResponding, match="is the robot or `clickbot sim` running"):
        await ZenohDriver(cfg.robot, cfg.zenoh, endpoint).connect()
    assert time.monotonic() - t0 < 5.0


async def test_closed_loops_reach_their_targets(robot):
    async with ZenohDriver(*_sections(), robot) as driver:
        await driver.go_to_pose("find_floor")
        q = driver.joint_state().position
        for name, value in kinematics.pose_joints("find_floor").items():
            assert abs(q[name] - value) < 0.011, name
        made = await driver.move_camera_by(np.array([0.03, -0.02, 0.0, 0.0, 0.0, 0.1]), speed=0.05)
        ctl = driver.robot.control          # done within the loop's tolerances (plus settling)
        np.testing.assert_allclose(made[:3], [0.03, -0.02, 0.0], atol=2.5 * ctl.position_tolerance_m)
        np.testing.assert_allclose(made[3:], [0.0, 0.0, 0.1], atol=1.5 * ctl.angle_tolerance_rad)
        before = driver.base_pose()
        await driver.move_base_relative(0.1, -0.05, 0.2)
        rel = np.linalg.inv(before) @ driver.base_pose()
        np.testing.assert_allclose(rel[:2, 3], [0.1, -0.05], atol=5e-3)
        assert np.arctan2(rel[1, 0], rel[0, 0]) == pytest.approx(0.2, abs=0.02)
        with pytest.raises(ValueError, match="unknown pose"):
            await driver.go_to_pose("no_such_pose")
        with pytest.raises(ValueError, match="6 finite numbers"):
            await driver.move_camera(np.zeros(5))


async def test_a_long_camera_move_at_the_speed_cap_is_not_taken_for_a_stall(robot):
    """0.25 m at 0.05 m/s takes 5 s; each second removes only 20 % of the first error or less, which
    the old stall check (20 % less error per stall_s) called a stall after 5 cm."""
    async with ZenohDriver(*_sections(), robot) as driver:
        await driver.go_to_pose("find_floor")
        made = await driver.move_camera_by(np.array([0.25, 0.0, 0.0, 0.0, 0.0, 0.0]), speed=0.05)
        np.testing.assert_allclose(made[:3], [0.25, 0.0, 0.0], atol=3 * driver.robot.control.position_tolerance_m)


def test_factory_picks_the_driver_by_kind():
    from drivers.factory import make_driver
    from drivers.hsr import HSRDriver
    from drivers.sim import SimDriver
    hsr = make_driver(*_sections(**{"robot.kind": "hsr"}))
    assert isinstance(hsr, HSRDriver) and hsr.velocity_points_with_positions
    assert isinstance(make_driver(*_sections()), SimDriver)


@pytest.mark.parametrize("driver_kind", ["sim", "hsr"])
async def test_commands_on_the_wire(driver_kind):
    """What the driver publishes decodes as the ROS messages the robot expects: a base Twist and a
    velocity JointTrajectory point (the HSR's trajectory controller also gets positions)."""
    from drivers.hsr import HSRDriver
    cfg = _cfg()
    endpoint = free_endpoint()
    robot = SyntheticRobot(cfg, endpoint, rate_hz=25, width=160, height=120)
    seen = {"base": [], "arm": []}
    robot.session.declare_subscriber(key(cfg.robot, cfg.robot.topics.base_cmd),
                                     lambda s: seen["base"].append(wire.decode_twist(s.payload.to_bytes())))
    robot.session.declare_subscriber(key(cfg.robot, cfg.robot.topics.arm_cmd),
                                     lambda s: seen["arm"].append(wire.decode_joint_trajectory(s.payload.to_bytes())))
    stop = threading.Event()
    thread = threading.Thread(target=robot.run, args=(30.0, stop), daemon=True)
    thread.start()
    try:
        cls = HSRDriver if driver_kind == "hsr" else ZenohDriver
        async with cls(cfg.robot, cfg.zenoh, endpoint) as driver:
            await driver.go_to_pose("find_floor")
            seen["base"].clear(), seen["arm"].clear()
            await driver.move_camera(np.array([0.02, 0.0, 0.0, 0.0, 0.0, 0.0]))
            await asyncio.sleep(0.3)
            await driver.stop()
            await asyncio.sleep(0.2)
        assert seen["base"] and seen["arm"]
        traj = seen["arm"][0]
        assert traj.joint_names == list(kinematics.ARM_JOINTS) and len(traj.points) == 1
        point = traj.points[0]
        assert len(point.velocities) == 5 and np.abs(point.velocities).max() > 0
        assert len(point.positions) == (5 if driver_kind == "hsr" else 0)
        assert np.allclose(seen["arm"][-1].points[0].velocities, 0.0)       # stop: zero velocities
        assert np.allclose(seen["base"][-1], 0.0)
    finally:
        stop.set()
        thread.join(5)
        robot.close()
