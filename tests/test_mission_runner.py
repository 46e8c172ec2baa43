"""The mission runner on a real zenoh robot process: hot-swap of Place, and a kill mid-mission.

- `clickbot swap place person` (the real CLI, a subprocess) sent while a placement runs does not
  touch that placement; the next placement runs the swapped subtree.
- SIGKILL of a mission process that is moving the base and writing the TFOD store leaves a store
  that verifies and loads, and the base stops (odometry stops changing: the robot's safety stop).
"""
import asyncio
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import py_trees
import pytest
from helpers import Mover, ScriptedTask, synthetic_robot

from app.config import load_config
from app.hot_swap import SwapListener
from app.runner import MissionRunner
from app.tfod_store import TfodStore
from behaviours.async_task import AsyncTask
from behaviours.blackboard import init_blackboard
from behaviours.mission_loop import MissionLoop
from behaviours.services import MissionServices
from drivers.zenoh_driver import ZenohDriver
from drivers.zenoh_session import open_session

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def robot():
    with synthetic_robot() as endpoint:
        yield endpoint


class PlaceVariant(AsyncTask):
    """A placement that takes a while and records which variant placed."""

    task_name = "place"
    swap_guard = True

    def __init__(self, variant: str, placements: list, seconds: float = 1.5):
        super().__init__(f"Place[{variant}]")
        self.variant, self.placements, self.seconds = variant, placements, seconds
        self.is_place_subtree = True

    async def run(self) -> None:
        self.placements.append(("start", self.variant))
        await asyncio.sleep(self.seconds)
        self.placements.append(("done", self.variant))


async def test_swap_during_place_takes_effect_on_next_placement(robot, tmp_path):
    swap_file = tmp_path / "swap.json"
    overrides = [f"mission.swap_file={swap_file}", f"zenoh.endpoint={robot}"]
    cfg = load_config(None, overrides)
    init_blackboard()
    placements: list = []
    async with ZenohDriver(cfg.robot, cfg.zenoh, robot) as driver:
        session = open_session(cfg.zenoh, "driver", robot)
        listener = SwapListener(cfg, session=session)
        root = MissionLoop(py_trees.composites.Sequence("PickAndPlace", memory=True, children=[
            ScriptedTask("Pick", "grasp", fail_times=0), PlaceVariant("bin", placements)]))
        services = MissionServices(cfg=cfg, driver=driver, perception=None, learner=None)
        sent = {}

        def on_tick(runner, frame):
            if ("start", "bin") in placements and "proc" not in sent:
                sent["proc"] = subprocess.Popen(
                    [sys.executable, "-m", "app.cli", *sum((["--set", o] for o in overrides), []),
                     "swap", "place", "person"], cwd=ROOT, stdout=subprocess.PIPE, text=True)
            if listener.peek() is not None and "arrived" not in sent and placements[-1][0] == "start":
                sent["arrived"] = len(placements)          # arrived while this placement runs
            if ("done", "person") in placements:
                runner.request_stop("placed with the swapped subtree")

        runner = MissionRunner(root, services, swap_listener=listener,
                               place_factory=lambda v: PlaceVariant(v, placements), max_seconds=60,
                               on_tick=on_tick, print_tree=False)
        await runner.run()
        listener.close()
        session.close()
    assert sent["proc"].wait(20) == 0
    i = sent["arrived"]                                 # placements[i-1] was running when the swap came
    assert placements[i - 1] == ("start", "bin") and placements[i] == ("done", "bin")   # not touched
    assert placements[i + 1] == ("start", "person")     # the next placement is the swapped subtree
    assert len(runner.swaps) == 1 and runner.swaps[0]["variant"] == "person"
    assert listener.malformed == 0


async def test_malformed_swap_commands_are_dropped_and_counted(tmp_path):
    cfg = load_config(None, [f"mission.swap_file={tmp_path / 'swap.json'}"])
    listener = SwapListener(cfg)
    listener._offer(b"not json")
    listener._offer(b'{"subtree": "place", "variant": "trampoline"}')
    assert listener.poll() is None and listener.malformed == 2
    listener._offer(b'{"subtree": "place", "variant": "person", "id": "a"}')
    listener._offer(b'{"subtree": "place", "variant": "person", "id": "a"}')   # duplicate (zenoh + file)
    assert listener.poll().variant == "person" and listener.poll() is None


async def test_killing_the_mission_leaves_a_consistent_store_and_a_stopped_robot(robot, tmp_path):
    store_dir = tmp_path / "store"
    proc = subprocess.Popen([sys.executable, str(ROOT / "tests" / "helpers.py"), "kill-mission",
                             robot, str(store_dir)], cwd=ROOT, stdout=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    cfg = load_config()
    try:
        assert proc.stdout.readline().strip() == "running"
        async with ZenohDriver(cfg.robot, cfg.zenoh, robot) as driver:
            start = driver.base_pose()[:3, 3].copy()
            for _ in range(100):                      # the mission moves the base and writes the store
                await asyncio.sleep(0.1)
                if (store_dir / "store.json").exists() and TfodStore(store_dir).counters()["images"]["annotated"] >= 2:
                    break
            moved = np.linalg.norm(driver.base_pose()[:3, 3] - start)
            assert moved > 0.01, "the mission did not move the base"
            await asyncio.sleep(0.3)                  # kill it mid-motion
            proc.send_signal(signal.SIGKILL)
            proc.wait(10)
            await asyncio.sleep(0.6)                  # > safety stop (0.2 s)
            p1 = driver.base_pose()[:3, 3].copy()
            await asyncio.sleep(0.5)
            p2 = driver.base_pose()[:3, 3].copy()
            assert np.linalg.norm(p2 - p1) < 1e-4, "base still moving after the kill"
    finally:
        if proc.poll() is None:
            proc.kill()
    store = TfodStore(store_dir)
    assert store.verify() == []
    counters = store.counters()
    assert counters["images"]["annotated"] >= 1 and counters["examples"]["servo"] >= 1


async def test_a_stopped_mission_leaves_no_leaf_driving_the_robot(robot):
    """On SIGTERM the runner called py_trees' BehaviourTree.interrupt(), which stops no leaf: a Find
    went on driving the base after the mission had stopped the robot, until the driver closed."""
    cfg = load_config(None, [f"zenoh.endpoint={robot}"])
    init_blackboard()
    async with ZenohDriver(cfg.robot, cfg.zenoh, robot) as driver:
        mover = Mover(seconds=30.0)
        root = MissionLoop(py_trees.composites.Sequence("Pass", memory=True, children=[mover]))
        services = MissionServices(cfg=cfg, driver=driver, perception=None, learner=None)
        start = driver.base_pose()[:3, 3].copy()

        def on_tick(runner, frame):
            if np.linalg.norm(driver.base_pose()[:3, 3] - start) > 0.01:
                runner.request_stop("test: stop while the base moves")

        runner = MissionRunner(root, services, max_seconds=20, on_tick=on_tick, print_tree=False)
        await runner.run()
        assert runner.stop_reason == "test: stop while the base moves"
        await asyncio.sleep(0.6)                      # > the robot's safety stop (0.2 s)
        p1 = driver.base_pose()[:3, 3].copy()
        await asyncio.sleep(0.5)
        assert np.linalg.norm(driver.base_pose()[:3, 3] - p1) < 1e-4, "a leaf still drives the base"
        assert mover._task is None or mover._task.done()
