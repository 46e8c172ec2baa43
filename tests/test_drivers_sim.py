"""The driver against the real simulator subprocess (pybullet, zenoh on a free loopback port).

Small renders (helpers.SMALL: 320x240 hand, 160x120 head) keep it fast; the camera model is scaled with them.
"""
import asyncio
import time

import numpy as np
import pytest
from helpers import SMALL, free_endpoint, sim_process

from app.evaluation.sim_services import SimServiceError, SimServices
from drivers import kinematics
from drivers.sim import SimDriver
from drivers.zenoh_session import key, open_session


@pytest.fixture(scope="module")
def sim():
    with sim_process(scene="vosvs", seed=0, mode="lockstep", overrides=SMALL) as proc:
        yield proc


@pytest.fixture(scope="module")
def services(sim):
    with SimServices(sim.cfg.robot, sim.cfg.zenoh, sim.endpoint) as s:
        yield s


async def test_frames_arrive_and_decode(sim):
    async with SimDriver(sim.cfg.robot, sim.cfg.zenoh, endpoint=sim.endpoint, start_sim=False) as driver:
        hand = await driver.latest_frame("hand")
        assert hand.image.shape == (240, 320, 3) and hand.image.dtype == np.uint8
        assert hand.image.std() > 5                                   # a rendered scene, not a blank
        head = await driver.latest_frame("head", timeout=30)
        assert head.image.shape == (120, 160, 3)
        assert head.depth is not None and head.depth.shape == (120, 160) and head.depth.dtype == np.float32
        assert np.nanmax(head.depth) > 0.3
        js = driver.joint_state()
        assert set(kinematics.REPORTED_JOINTS) <= set(js.position)
        # camera pose: the FK of the joint state at the frame's stamp (robot at rest here)
        np.testing.assert_allclose(hand.camera_pose, driver.camera_pose("hand"), atol=2e-3)


def _project(cfg, camera_pose, point_world):
    p = np.linalg.inv(camera_pose) @ np.append(point_world, 1.0)
    cam = cfg.robot.hand_camera
    return np.array([cam.fx * p[0] / p[2] + cam.cx, cam.fy * p[1] / p[2] + cam.cy]), p[2]


async def test_camera_twist_plus_x_moves_floor_object_to_minus_x_in_image(sim, services):
    cfg = sim.cfg
    async with SimDriver(cfg.robot, cfg.zenoh, endpoint=sim.endpoint, start_sim=False) as driver:
        await driver.go_to_pose("find_floor")
        before = await driver.latest_frame("hand", newer_than=driver.robot_time())
        boxes0 = {b.id: b for b in services.boxes(before.stamp).boxes if b.kind == "object"}
        poses = {o.id: o for o in services.object_poses().objects}
        contacts = services.contacts()
        floor = [i for i in boxes0 if "floor" in contacts.on.get(i, [])] or list(boxes0)
        assert floor, "no object in view of the find pose"
        obj = min(floor, key=lambda i: abs((boxes0[i].box[0] + boxes0[i].box[2]) / 2 - 160))
        t0 = driver.robot_time()
        while driver.robot_time() - t0 < 1.0:                        # +x (image right) at 5 cm/s for 1 s
            await driver.move_camera(np.array([0.05, 0.0, 0.0, 0.0, 0.0, 0.0]))
            await asyncio.sleep(0.05)
        await driver.stop()
        await driver.motion.settle()
        after = await driver.latest_frame("hand", newer_than=driver.robot_time())
        moved = np.linalg.inv(before.camera_pose) @ after.camera_pose
        assert moved[0, 3] > 0.02 and abs(moved[1, 3]) < 0.01 and abs(moved[2, 3]) < 0.01
        box1 = {b.id: b for b in services.boxes(after.stamp).boxes}[obj]
        u0 = (boxes0[obj].box[0] + boxes0[obj].box[2]) / 2
        u1 = (box1.box[0] + box1.box[2]) / 2
        centre = np.array(poses[obj].position)
        pred0, _ = _project(cfg, before.camera_pose, centre)
        pred1, _ = _project(cfg, after.camera_pose, centre)
        du, du_pred = u1 - u0, pred1[0] - pred0[0]
        assert du < -2, (u0, u1)                                       # the object moves toward -x
        assert du_pred < 0 and abs(du - du_pred) < 0.3 * abs(du_pred) + 2, (du, du_pred)


async def test_malformed_payload_is_counted_and_dropped(sim):
    """The test publishes garbage on driver-subscribed keys from its own robot-side session (zenoh
    peers do not forward between each other, so the driver connects to it as well as to the sim)."""
    cfg = sim.cfg
    side = free_endpoint()
    session = open_session(cfg.zenoh, "robot", side)
    try:
        async with SimDriver(cfg.robot, cfg.zenoh, endpoint=sim.endpoint, start_sim=False,
                             extra_endpoints=[side]) as driver:
            pubs = [session.declare_publisher(key(cfg.robot, t))
                    for t in (cfg.robot.topics.hand_image, cfg.robot.topics.odom)]
            deadline = time.monotonic() + 5
            while not all(p.matching_status.matching for p in pubs) and time.monotonic() < deadline:
                await asyncio.sleep(0.05)
            pubs[0].put(b"\x00\x01\x00\x00\x05\x00")
            pubs[1].put(b"garbage")
            deadline = time.monotonic() + 5
            while sum(driver.stats.malformed.values()) < 2 and time.monotonic() < deadline:
                await asyncio.sleep(0.05)
            assert driver.stats.malformed["hand_image"] == 1 and driver.stats.malformed["odom"] == 1
            last = (await driver.latest_frame()).stamp
            assert (await driver.latest_frame(newer_than=last, timeout=10)).stamp > last   # keeps running
    finally:
        session.close()


def test_sim_services_typed_and_clear_errors(sim, services):
    status = services.status()
    assert status.scene == "vosvs" and status.sim_time > 0
    with pytest.raises(SimServiceError, match="sim/boxes"):
        services.boxes(stamp=-123.0)
    assert any(o.kind == "bin" for o in services.object_poses().objects)


async def test_gripper_head_and_base_commands(sim, services):
    async with SimDriver(sim.cfg.robot, sim.cfg.zenoh, endpoint=sim.endpoint, start_sim=False) as driver:
        empty = await driver.grasp(10.0)                  # nothing between the fingers: they close
        assert not empty.held and empty.opening_m < 0.004
        assert services.contacts().held is None
        await driver.open_gripper()
        opening = kinematics.gripper_opening_m(driver.joint_state().position["hand_motor_joint"])
        assert opening == pytest.approx(sim.cfg.robot.gripper.max_opening_m, abs=0.005)
        await driver.set_head(0.3, -0.4)
        q = driver.joint_state().position
        assert q["head_pan_joint"] == pytest.approx(0.3, abs=0.011)
        assert q["head_tilt_joint"] == pytest.approx(-0.4, abs=0.011)
        before = driver.base_pose()
        await driver.move_base_relative(0.1, 0.0, 0.0)
        rel = np.linalg.inv(before) @ driver.base_pose()
        assert rel[0, 3] == pytest.approx(0.1, abs=0.006) and abs(rel[1, 3]) < 0.006
        truth = services.object_poses().base                 # odometry agrees with the simulator
        np.testing.assert_allclose(driver.base_pose()[:2, 3], truth[:2], atol=0.01)


async def test_frames_continue_across_a_sim_reset(sim, services):
    async with SimDriver(sim.cfg.robot, sim.cfg.zenoh, endpoint=sim.endpoint, start_sim=False) as driver:
        stream = driver.frames("hand")
        first = await stream.__anext__()
        await asyncio.sleep(0.5)
        old = (await driver.latest_frame()).stamp
        await asyncio.to_thread(services.reset, "vosvs", 0)          # the sim clock restarts at 0
        after = await driver.latest_frame("hand", newer_than=old, timeout=30)
        assert after.stamp < old                                        # a frame of the new clock
        nxt = await stream.__anext__()
        assert nxt.seq > first.seq
        # the pose comes from joint states of the new clock, not from stale history
        assert driver.robot_time() < old + 1.0
        np.testing.assert_allclose(after.camera_pose[:3, 3],
                                   kinematics.camera_pose(kinematics.pose_joints("find_floor"),
                                                          np.eye(4))[:3, 3], atol=0.02)


async def test_a_paused_hand_camera_is_not_rendered_and_streams_again_after(sim, services):
    """While the robot waits for a fit the driver unsubscribes the hand image: the simulator renders and
    publishes no hand frame meanwhile (its CPU goes to the fit); at the end frames come again, newer."""
    def published() -> int:
        return next(n for k, n in services.status().published.items() if k.endswith("hand_camera/image_raw"))

    async with SimDriver(sim.cfg.robot, sim.cfg.zenoh, endpoint=sim.endpoint, start_sim=False) as driver:
        before = await driver.latest_frame("hand")
        async with driver.camera_paused():
            assert driver.camera_is_paused
            await asyncio.sleep(0.5)                                  # the unsubscription reaches the simulator
            n0, t0 = published(), services.status().sim_time
            await asyncio.sleep(1.5)
            assert published() == n0 and services.status().sim_time > t0 + 0.5   # time goes on, no frame
        assert not driver.camera_is_paused
        after = await driver.latest_frame("hand", newer_than=before.stamp, timeout=1.0)   # there already
        assert after.stamp > before.stamp and published() > n0
        assert driver.stats.hand_paused_s >= 2.0              # the mission's hand rate leaves the pause out


async def test_the_head_streams_are_subscribed_on_demand(sim):
    """A driver takes the head RGB-D only once asked for a head frame (the simulator renders only
    what someone subscribes to)."""
    async with SimDriver(sim.cfg.robot, sim.cfg.zenoh, endpoint=sim.endpoint, start_sim=False) as driver:
        await driver.latest_frame("hand")
        await asyncio.sleep(1.0)
        assert driver.stats.received["head_rgb"] == 0
        head = await driver.latest_frame("head", timeout=30)
        assert head.depth is not None and driver.stats.received["head_rgb"] > 0


async def test_a_blocked_base_gives_up_within_seconds_naming_what_is_left():
    """Driving into the bin (a static body) ends in TimeoutError once the base stops making progress,
    long before move_base_relative's 30 s timeout."""
    with sim_process(scene="empty", mode="lockstep", overrides=SMALL) as proc:       # the bin 0.8 m ahead
        async with SimDriver(proc.cfg.robot, proc.cfg.zenoh, endpoint=proc.endpoint, start_sim=False) as driver:
            t0 = driver.robot_time()
            with pytest.raises(TimeoutError, match="blocked") as err:
                await driver.move_base_relative(1.5, 0.0, 0.0)
            assert driver.robot_time() - t0 < 10.0
            left = float(str(err.value).split("move_base_relative: ")[1].split(" m")[0])
            assert 0.5 < left < 1.2                    # stopped at the bin, 0.3-1.0 m short of the goal
