"""Faults a running mission survives, on real processes: the simulator killed and restarted, the zenoh
link cut for 5 s. In both the mission pauses (the pass in progress stops, nothing is ticked, the
robot stands still), resumes from the start of a pass once the robot's state and frames are back,
and its store and report lose nothing; the stopped pass is not counted as a failed attempt.
"""
import asyncio
import threading
import time

import numpy as np
import py_trees
from helpers import SMALL, Mover, ScriptedTask, TcpProxy, sim_process

from app.annotators import HumanAnnotator
from app.missions import store_saver
from app.runner import MissionRunner
from app.tfod_store import TfodStore
from behaviours.blackboard import init_blackboard
from behaviours.mission_loop import MissionLoop
from behaviours.services import MissionServices
from behaviours.tfod import TfodLearner, TfodOnFailure
from drivers import wire
from drivers.zenoh_driver import ZenohDriver
from drivers.zenoh_session import key, open_session


class Mission:
    """A small mission on `driver`: a pass is Look (fails F once: one image saved, annotated by a
    person thread, the detector 'refitted') then Drive (moves the base for a minute)."""

    def __init__(self, cfg, driver, store_dir):
        self.store = TfodStore(store_dir)
        self._person = threading.Event()
        threading.Thread(target=self._annotate, daemon=True).start()
        self.version = 0
        learner = TfodLearner(save=store_saver(self.store), annotate=HumanAnnotator(self.store, poll_s=0.05).annotate,
                              refit=self._refit, detector_version=lambda: self.version, robot_pose=driver.base_pose)
        init_blackboard()
        self.drive = Mover("Drive", seconds=60.0, fail=False)
        self.loop = MissionLoop(py_trees.composites.Sequence("Pass", memory=True, children=[
            TfodOnFailure("servo", ScriptedTask("Look", "servo", fail_times=1)), self.drive]))
        services = MissionServices(cfg=cfg, driver=driver, perception=None, learner=learner)
        self.runner = MissionRunner(self.loop, services, max_seconds=200, print_tree=False)
        self.task = asyncio.get_running_loop().create_task(self.runner.run())

    def _annotate(self):
        while not self._person.is_set():
            for image in self.store.pending():
                self.store.annotate(image["id"], [(5, 5, 50, 40, "mug")])
            time.sleep(0.05)

    async def _refit(self):
        self.version += 1
        await asyncio.sleep(0.05)
        return self.version, 0.05

    async def until(self, what, timeout_s: float, message: str):
        deadline = time.monotonic() + timeout_s
        while not what():
            if self.task.done():
                raise AssertionError(f"the mission ended: {self.task.exception() or self.task.result()}")
            assert time.monotonic() < deadline, message
            await asyncio.sleep(0.05)

    def driving(self) -> bool:
        return self.drive._task is not None and not self.drive._task.done()

    async def end(self):
        self.runner.request_stop("test over")
        await asyncio.wait_for(self.task, 30)
        self._person.set()


def moved_since(driver, start, metres=0.01) -> bool:
    return float(np.linalg.norm(driver.base_pose()[:2, 3] - start)) > metres


async def test_a_killed_and_restarted_simulator_pauses_the_mission_which_resumes_losing_nothing(tmp_path):
    sim = sim_process(scene="empty", mode="realtime", overrides=SMALL).start()
    try:
        cfg = sim.cfg
        async with ZenohDriver(cfg.robot, cfg.zenoh, sim.endpoint) as driver:
            m = Mission(cfg, driver, tmp_path / "store")
            start = driver.base_pose()[:2, 3].copy()
            await m.until(lambda: m.driving() and moved_since(driver, start), 60, "the mission never drove")
            before = m.store.counters()
            assert before["images"]["annotated"] == 1
            passes, runs = m.loop.passes, m.drive.runs

            sim.kill()                           # SIGKILL: no goodbye
            killed = time.monotonic()
            await m.until(lambda: m.runner.paused_since is not None, 5, "the mission did not pause")
            assert time.monotonic() - killed < cfg.robot.frame_timeout_s
            await asyncio.sleep(0.5)
            assert not m.driving(), "the pass in progress still drives while paused"
            ticks = m.runner.ticks
            await asyncio.sleep(1.0)
            assert m.runner.ticks == ticks, "the tree was ticked while the robot was gone"

            sim.start()                          # the same port; a new simulator, robot time from 0
            await m.until(lambda: m.runner.pauses, 30, "the mission did not resume")
            assert m.runner.pauses[0]["seconds"] >= 1.5
            restart_pose = driver.base_pose()[:2, 3].copy()
            await m.until(lambda: m.driving() and moved_since(driver, restart_pose), 30,
                          "the resumed mission did not drive the restarted robot")
            assert m.drive.runs == runs + 1 and m.loop.passes == passes, "the stopped pass counted as an attempt"
            assert m.loop.errors_in_row == 0
            await m.end()
    finally:
        sim.stop()
    after = TfodStore(tmp_path / "store")
    assert after.verify() == []
    assert after.counters()["images"] == before["images"] and after.counters()["examples"] == before["examples"]


async def test_a_link_cut_for_5_s_stops_the_robot_and_the_mission_resumes_after_it(tmp_path):
    sim = sim_process(scene="empty", mode="realtime", overrides=SMALL).start()
    proxy = TcpProxy(sim.port)
    odom: list[wire.OdometryMsg] = []
    watcher = open_session(sim.cfg.zenoh, "driver", sim.endpoint)      # straight to the simulator
    try:
        cfg = sim.cfg
        sub = watcher.declare_subscriber(key(cfg.robot, cfg.robot.topics.odom),
                                         lambda s: odom.append(wire.decode_odometry(s.payload.to_bytes())))
        async with ZenohDriver(cfg.robot, cfg.zenoh, proxy.endpoint) as driver:
            m = Mission(cfg, driver, tmp_path / "store")
            await m.until(lambda: m.driving() and odom and abs(odom[-1].twist[0]) + abs(odom[-1].twist[1]) > 0.01,
                          60, "the mission never drove")
            passes, runs = m.loop.passes, m.drive.runs
            proxy.cut()
            cut_at = odom[-1].stamp
            await m.until(lambda: m.runner.paused_since is not None, 5, "the mission did not pause")
            await asyncio.sleep(max(0.0, 5.0 - (time.monotonic() - m.runner.paused_since)))
            during = [o for o in odom if o.stamp > cut_at + cfg.sim.safety_stop_s + 0.1]
            assert during and all(np.abs(o.twist[:2]).max() < 1e-3 for o in during), "the robot moved without a link"
            proxy.restore()
            await m.until(lambda: m.runner.pauses, 20, "the mission did not resume")
            assert m.runner.pauses[0]["seconds"] >= 4.0
            await m.until(lambda: m.driving() and abs(odom[-1].twist[0]) + abs(odom[-1].twist[1]) > 0.01, 20,
                          "the resumed mission did not drive the robot")
            assert m.drive.runs == runs + 1 and m.loop.passes == passes and m.loop.errors_in_row == 0
            await m.end()
        sub.undeclare()
    finally:
        watcher.close()
        proxy.close()
        sim.stop()
    assert TfodStore(tmp_path / "store").verify() == []
