"""Start `clickbot sim` as a subprocess on a free loopback port, wait for its `ready` line, stop it.

    with sim_process(scene="empty", seed=0) as sim:
        cfg = sim.cfg            # the config the node runs with (endpoint = the chosen port)
        ...                      # connect drivers / SimServices to sim.endpoint

`SimStartError` (with the node's last output) comes when it exits or says nothing within the
timeout: a missing simulator never hangs the caller. Stopping sends SIGTERM, then SIGKILL.
"""
from __future__ import annotations

import asyncio
import contextlib
import json
import os
import queue
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from pathlib import Path

from app.config import Config, load_config

ROOT = Path(__file__).resolve().parent.parent


class SimStartError(RuntimeError):
    """The simulator did not become ready."""


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class SimProcess:
    """A running `python -m app.cli sim` child; `endpoint`, `cfg`, `ready_info` once started."""

    def __init__(self, scene: str = "empty", seed: int = 0, mode: str = "lockstep", namespace: str | None = None,
                 overrides: list[str] | None = None, config: str | None = None, port: int | None = None,
                 timeout_s: float | None = None, log_level: str = "WARNING"):
        self._auto_port = port is None
        self._base_overrides = list(overrides or [])
        if namespace is not None:
            self._base_overrides.append(f"robot.namespace={namespace}")
        self.config_path = config
        self._run_args = ["sim", "--scene", scene, "--seed", str(seed), "--mode", mode]
        self._log_level = log_level
        self._configure(port or free_port())
        self.timeout_s = timeout_s if timeout_s is not None else self.cfg.sim.startup_timeout_s
        self.proc: subprocess.Popen | None = None
        self.ready_info: dict = {}
        self.output: deque[str] = deque(maxlen=200)
        self._lines: queue.Queue[str | None] = queue.Queue()

    def _configure(self, port: int) -> None:
        self.port = port
        self.endpoint = f"tcp/127.0.0.1:{port}"
        self.overrides = self._base_overrides + [f"zenoh.endpoint={self.endpoint}"]
        self.cfg: Config = load_config(self.config_path, self.overrides)
        self.argv = [sys.executable, "-m", "app.cli", "--log-level", self._log_level]
        if self.config_path:
            self.argv += ["--config", str(self.config_path)]
        for o in self.overrides:
            self.argv += ["--set", o]
        self.argv += self._run_args

    def _pump(self, stream, lines: queue.Queue) -> None:
        for line in iter(stream.readline, ""):
            self.output.append(line.rstrip("\n"))
            lines.put(line)
        lines.put(None)

    def start(self) -> "SimProcess":
        """Start and wait for ready; a free port taken meanwhile by someone else is retried."""
        for attempt in range(3 if self._auto_port else 1):
            try:
                return self._start_once()
            except SimStartError as exc:
                if not (self._auto_port and "Address already in use" in str(exc)) or attempt == 2:
                    raise
                self._configure(free_port())
        raise AssertionError("unreachable")

    def _start_once(self) -> "SimProcess":
        self.output.clear()
        self._lines = queue.Queue()
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        env.setdefault("OMP_NUM_THREADS", "1")
        self.proc = subprocess.Popen(self.argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True, env=env)
        threading.Thread(target=self._pump, args=(self.proc.stdout, self._lines), daemon=True).start()
        deadline = time.monotonic() + self.timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                self.stop()
                raise SimStartError(f"simulator not ready within {self.timeout_s:g} s; last output:\n"
                                    + "\n".join(list(self.output)[-20:]))
            try:
                line = self._lines.get(timeout=min(left, 0.5))
            except queue.Empty:
                continue
            if line is None:
                code = self.proc.wait()
                raise SimStartError(f"simulator exited with code {code} before ready; output:\n"
                                    + "\n".join(list(self.output)[-20:]))
            if line.startswith("ready "):
                self.ready_info = json.loads(line[len("ready "):])
                return self

    def stop(self, timeout_s: float = 10.0) -> int | None:
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode

    def __enter__(self) -> "SimProcess":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


@contextlib.contextmanager
def sim_process(**kwargs):
    """Context manager: a started SimProcess (see SimProcess for the arguments)."""
    sim = SimProcess(**kwargs)
    sim.start()
    try:
        yield sim
    finally:
        sim.stop()


@contextlib.asynccontextmanager
async def async_sim_process(**kwargs):
    """The same for asyncio code: starting and stopping run in a worker thread."""
    sim = SimProcess(**kwargs)
    await asyncio.to_thread(sim.start)
    try:
        yield sim
    finally:
        await asyncio.to_thread(sim.stop)
