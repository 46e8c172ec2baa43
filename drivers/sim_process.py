"""Start the simulator (`python -m sim_driver`) as a subprocess on a free loopback port, wait
for its `ready` line, stop it.

    with SimProcess(robot, zenoh, sim) as proc:   # the robot, zenoh and sim config sections
        proc.endpoint                             # tcp/127.0.0.1:<port>; proc.zenoh points there
        ...                                       # connect drivers to proc.endpoint

The child is a separate process that reads only its own sections: they are written to a private
YAML file it is given. The `sim` section is handed over as it is (the simulator validates it;
the drivers never interpret it). `SimStartError` (with the node's last output) comes when it
exits or says nothing within the timeout: a missing simulator never hangs the caller. Stopping
sends SIGTERM, then SIGKILL.
"""
from __future__ import annotations

import json
import os
import queue
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel

from drivers.config import RobotConfig, ZenohConfig

ROOT = Path(__file__).resolve().parent.parent


class SimStartError(RuntimeError):
    """The simulator did not become ready."""


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _as_data(section: BaseModel | Mapping[str, Any]) -> dict:
    return section.model_dump(mode="json") if isinstance(section, BaseModel) else dict(section)


class SimProcess:
    """A running `python -m sim_driver` child; `endpoint`, `robot`, `zenoh`, `ready_info` once started.

    sim: the `sim` config section (scene, seed, mode, ...), a model or its data.
    """

    def __init__(self, robot: RobotConfig, zenoh: ZenohConfig, sim: BaseModel | Mapping[str, Any],
                 port: int | None = None, timeout_s: float = 60.0, log_level: str = "WARNING"):
        self.robot = robot
        self._zenoh = zenoh
        self._sim = _as_data(sim)
        self._auto_port = port is None
        self._log_level = log_level
        self.timeout_s = timeout_s
        self.config_path: str | None = None
        self._configure(port or free_port())
        self.proc: subprocess.Popen | None = None
        self.ready_info: dict = {}
        self.output: deque[str] = deque(maxlen=200)
        self._lines: queue.Queue[str | None] = queue.Queue()

    def _configure(self, port: int) -> None:
        """Point the child's zenoh section at `port`."""
        self.port = port
        self.endpoint = f"tcp/127.0.0.1:{port}"
        self.zenoh = self._zenoh.model_copy(update={"endpoint": self.endpoint})

    def _write_config(self) -> list[str]:
        """The child's private config file (its three sections); returns its command line."""
        self._remove_config()
        fd, self.config_path = tempfile.mkstemp(prefix="clickbot-sim-", suffix=".yaml")
        with os.fdopen(fd, "w") as fh:
            yaml.safe_dump({"robot": self.robot.model_dump(mode="json"), "zenoh": self.zenoh.model_dump(mode="json"),
                            "sim": self._sim}, fh)
        return [sys.executable, "-m", "sim_driver", "--log-level", self._log_level, "--config", self.config_path]

    def _remove_config(self) -> None:
        if self.config_path and os.path.exists(self.config_path):
            os.unlink(self.config_path)
        self.config_path = None

    def _pump(self, stream, lines: queue.Queue) -> None:
        for line in iter(stream.readline, ""):
            self.output.append(line.rstrip("\n"))
            lines.put(line)
        lines.put(None)

    def start(self) -> SimProcess:
        """Start and wait for ready; a free port taken meanwhile by someone else is retried. Started
        again after it stopped (or was killed), it keeps its port: the drivers connected to it reconnect."""
        for attempt in range(3 if self._auto_port and self.proc is None else 1):
            try:
                return self._start_once()
            except SimStartError as exc:
                if not (self._auto_port and "Address already in use" in str(exc)) or attempt == 2:
                    raise
                self._configure(free_port())
        raise AssertionError("unreachable")

    def _start_once(self) -> SimProcess:
        self.output.clear()
        self._lines = queue.Queue()
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        env.setdefault("OMP_NUM_THREADS", "1")
        self.proc = subprocess.Popen(self._write_config(), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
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
                self._remove_config()
                raise SimStartError(f"simulator exited with code {code} before ready; output:\n"
                                    + "\n".join(list(self.output)[-20:]))
            if line.startswith("ready "):
                self.ready_info = json.loads(line[len("ready "):])
                return self

    def kill(self) -> None:
        """SIGKILL, as a crash: no goodbye to anyone connected."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()

    def stop(self, timeout_s: float = 10.0) -> int | None:
        if self.proc is None:
            self._remove_config()
            return None
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._remove_config()
        return self.proc.returncode

    def __enter__(self) -> SimProcess:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

