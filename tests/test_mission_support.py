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
def synthetic_robot(seconds: float = 300, rate: float = 25):
    """drivers.synthetic_robot as a real subprocess on a free loopback port (real zenoh, no physics)."""
    endpoint = free_endpoint()
    proc = subprocess.Popen([sys.executable, "-m", "drivers.synthetic_robot", "--endpoint", endpoint,
                             "--rate", str(rate), "--width", "160", "--height", "120", "--seconds", str(seconds)],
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

    async def run(self) -> None:
        import asyncio
        self.runs += 1
        frame = await self.driver.latest_frame("hand", timeout=5.0)
        if self.seconds:
            await asyncio.sleep(self.seconds)
        if self.runs <= self.fail_times:
            raise TaskFailure(self.task_name, f"forced failure {self.runs}", [failure_image(frame)])
        self.successes += 1
