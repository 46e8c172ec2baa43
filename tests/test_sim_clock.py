"""The stepped simulator and the clock its driver runs (drivers/sim_clock.py): robot time moves only
when the application is done reacting, so the same commands give the same run on a busy machine."""
import asyncio
import multiprocessing
import time

import numpy as np
import pytest
from helpers import SMALL, sim_process

from app.evaluation.sim_services import SimServiceError, SimServices
from drivers.sim import SimDriver
from drivers.sim_clock import CountingExecutor


@pytest.fixture(scope="module")
def stepped():
    with sim_process(scene="vosvs", seed=0, mode="stepped", overrides=SMALL) as proc:
        yield proc


def _spin(seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        pass


async def _scripted_run(sim, think_s: float) -> list:
    """A named pose, a closed-loop camera move, then a loop that 'thinks' for `think_s` wall seconds on
    every frame (in the default executor, as the detector does) and commands from what it saw: the
    robot times, poses and frame stamps on the way."""
    async with SimDriver(sim.cfg.robot, sim.cfg.zenoh, endpoint=sim.endpoint, start_sim=False) as driver:
        assert driver.clock is not None, "the driver did not notice the stepped simulator"
        seen = []
        await driver.go_to_pose("find_floor")
        seen.append(("pose", driver.robot_time(), driver.camera_pose("hand").round(9).tolist()))
        moved = await driver.move_camera_by(np.array([0.05, 0.02, 0.1, 0.0, 0.0, 0.3]))
        seen.append(("moved", driver.robot_time(), moved.round(9).tolist()))
        last = None
        for _ in range(12):
            frame = await driver.latest_frame("hand", newer_than=last)
            last = frame.stamp
            await asyncio.to_thread(_spin, think_s)
            x = float(driver.base_pose()[0, 3])
            seen.append(("frame", frame.stamp, x))
            await driver.move_camera(np.array([0.02, 0.0, 0.0, 0.0, 0.0, 0.2 if x < 0.2 else 0.0]))
        await driver.stop()
    return seen


def test_a_stepped_run_does_not_depend_on_how_long_the_application_thinks(stepped):
    with SimServices(stepped.cfg.robot, stepped.cfg.zenoh, stepped.endpoint) as services:
        services.reset()
        quick = asyncio.run(_scripted_run(stepped, 0.0))
        services.reset()
        hog = multiprocessing.Process(target=_spin, args=(60.0,), daemon=True)   # a busy machine as well
        hog.start()
        try:
            slow = asyncio.run(_scripted_run(stepped, 0.15))
        finally:
            hog.terminate()
    stamps = [t for kind, t, _ in quick if kind == "frame"]
    period = 1.0 / stepped.cfg.robot.hand_camera.rate_hz
    # every frame is seen: consecutive frames one camera period apart in robot time
    assert np.allclose(np.diff(stamps), period, atol=1.5 / stepped.cfg.sim.physics_hz), stamps
    assert abs(quick[-1][2] - quick[2][2]) > 0.003, "the base did not move"
    assert slow == quick                    # the same run, to the last digit


async def _held_seconds(sim, hold_wall_s: float) -> tuple[float, float]:
    async with SimDriver(sim.cfg.robot, sim.cfg.zenoh, endpoint=sim.endpoint, start_sim=False) as driver:
        await driver.latest_frame("hand")
        t0 = driver.robot_time()
        async with driver.hold_time():
            assert driver.clock_held
            await asyncio.sleep(hold_wall_s)
            held = driver.robot_time() - t0
        assert not driver.clock_held
        frame = await driver.latest_frame("hand", newer_than=driver.robot_time())
        return held, frame.stamp - t0


def test_robot_time_stands_still_while_held_and_moves_on_after(stepped):
    held, after = asyncio.run(_held_seconds(stepped, 0.5))
    assert held == 0.0
    assert 0 < after <= 2.0 / stepped.cfg.robot.hand_camera.rate_hz


def test_a_stepped_simulator_refuses_to_run_free(stepped):
    with SimServices(stepped.cfg.robot, stepped.cfg.zenoh, stepped.endpoint) as services:
        with pytest.raises(SimServiceError, match="stepped"):
            services.run()
        t = services.status().sim_time
        time.sleep(0.3)
        assert services.status().sim_time == t        # nobody steps it: time stands still


def test_counting_executor_counts_unfinished_jobs():
    with CountingExecutor(2) as ex:
        f = ex.submit(time.sleep, 0.2)
        assert ex.in_flight == 1 and ex.submitted == 1
        f.result()
        with pytest.raises(ZeroDivisionError):
            ex.submit(lambda: 1 / 0).result()
        ex.shutdown(wait=True)
        assert ex.in_flight == 0 and ex.submitted == 2
