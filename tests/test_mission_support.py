"""Shared pieces of the mission tests (no tests here): a synthetic robot process, a driver, small test leaves."""
from __future__ import annotations

import socket
import subprocess
import sys
from contextlib import contextmanager

from behaviours.async_task import AsyncTask
from behaviours.failure import TaskFailure
from behaviours.target import failure_image


def free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


@contextmanager
def synthetic_robot(seconds: float = 300, rate: float = 25, width: int = 160, height: int = 120):
    """drivers.synthetic_robot as a real subprocess on a free loopback port (real zenoh, no physics)."""
    endpoint = free_endpoint()
    proc = subprocess.Popen([sys.executable, "-m", "drivers.synthetic_robot", "--endpoint", endpoint,
                             "--rate", str(rate), "--width", str(width), "--height", str(height),
                             "--seconds", str(seconds)],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        yield endpoint
    finally:
        proc.terminate()
        proc.wait(10)


class ScriptedTask(AsyncTask):
    """A leaf whose run fails its task's criterion F the first `fail_times` runs (saving the current
    hand frame), then succeeds. It exercises the real leaf lifecycle, decorators and store."""

    def __init__(self, name: str, task: str, fail_times: int = 1, seconds: float = 0.0):
        super().__init__(name)
        self.task_name = task
        self.fail_times = fail_times
        self.seconds = seconds
        self.runs = 0
        self.successes = 0
        self.last_frame = None

    async def run(self) -> None:
        import asyncio
        self.runs += 1
        frame = self.last_frame = await self.driver.latest_frame("hand", timeout=5.0)
        if self.seconds:
            await asyncio.sleep(self.seconds)
        if self.runs <= self.fail_times:
            raise TaskFailure(self.task_name, f"forced failure {self.runs}", [failure_image(frame)])
        self.successes += 1


class Mover(AsyncTask):
    """Streams a camera twist (so the base moves) for `seconds`, then fails its criterion F."""

    task_name = "servo"

    def __init__(self, name: str = "Mover", seconds: float = 0.6):
        super().__init__(name)
        self.seconds = seconds

    async def run(self) -> None:
        import asyncio
        import numpy as np
        loop = asyncio.get_running_loop()
        end = loop.time() + self.seconds
        while loop.time() < end:
            await self.driver.move_camera(np.array([0.05, 0.0, 0.0, 0.0, 0.0, 0.0]))
            await asyncio.sleep(0.04)
        frame = await self.driver.latest_frame("hand", timeout=5.0)
        raise TaskFailure("servo", "forced after moving", [failure_image(frame)])


def kill_mission_main(endpoint: str, store_dir: str) -> None:
    """A mission process for the kill test: moves the base, fails, is annotated (a person thread),
    re-fitted, retried — forever, writing the store all the time — until it is killed."""
    import asyncio
    import threading
    import time

    import py_trees

    from app.config import load_config
    from app.annotators import HumanAnnotator
    from app.missions import store_saver
    from app.runner import MissionRunner
    from app.tfod_store import TfodStore
    from behaviours.blackboard import init_blackboard
    from behaviours.mission_loop import MissionLoop
    from behaviours.services import MissionServices
    from behaviours.tfod import TfodLearner, TfodOnFailure
    from drivers.zenoh_driver import ZenohDriver

    cfg = load_config()
    store = TfodStore(store_dir)

    def person():
        while True:
            for image in store.pending():
                store.annotate(image["id"], [(5, 5, 50, 40, "mug")])
            time.sleep(0.05)

    threading.Thread(target=person, daemon=True).start()
    version = [0]

    async def refit():
        version[0] += 1
        await asyncio.sleep(0.05)
        return version[0], 0.05

    async def main():
        init_blackboard()
        async with ZenohDriver(cfg, endpoint) as driver:
            learner = TfodLearner(save=store_saver(store), annotate=HumanAnnotator(store, poll_s=0.05).annotate,
                                  refit=refit, detector_version=lambda: version[0], robot_pose=driver.base_pose)
            services = MissionServices(cfg=cfg, driver=driver, perception=None, learner=learner)
            root = MissionLoop(py_trees.composites.Sequence("Pass", memory=True, children=[
                TfodOnFailure("servo", Mover())]), max_attempts=10**6, max_passes_per_object=10**6)
            print("running", flush=True)
            await MissionRunner(root, services, print_tree=False).run()

    asyncio.run(main())


if __name__ == "__main__":
    import sys as _sys
    if _sys.argv[1] == "kill-mission":
        kill_mission_main(_sys.argv[2], _sys.argv[3])
