"""The simulated HSR: the zenoh driver on the simulator's wire, optionally starting the simulator.

Same keys and messages as the real robot (sim_driver/README.md), so everything above the driver
is the same code for both. `start_sim`: True starts the simulator process (drivers/sim_process.py)
on a free loopback port with this driver's robot and zenoh sections and the given `sim` section,
and stops it on close; None starts one only when no simulator answers on the endpoint; False
never starts one.

A `stepped` simulator (sim.mode) moves only when this driver steps it: the driver then runs its
clock (drivers/sim_clock.py) with `sim/status` and `sim/step`, the only simulator services it uses.
The ground-truth services are deliberately not reachable through this driver: their client is
app/evaluation/sim_services.py, which only the oracle annotator and the scorers use.
"""
from __future__ import annotations

import asyncio
import collections
import logging
import math
import time
from collections.abc import Mapping
from typing import Any

from pydantic import BaseModel

from drivers.config import RobotConfig, ZenohConfig
from drivers.robot_state import RobotNotResponding
from drivers.sim_clock import SimClock
from drivers.sim_process import SimProcess
from drivers.zenoh_driver import ZenohDriver
from drivers.zenoh_session import open_session, sim_key

log = logging.getLogger(__name__)


def sim_answers(robot: RobotConfig, zenoh: ZenohConfig, endpoint: str, timeout_s: float = 1.5) -> bool:
    """Whether a simulator answers its `sim/status` query on `endpoint`."""
    session = open_session(zenoh, "driver", endpoint)
    try:
        return any(reply.ok is not None for reply in session.get(sim_key(robot, "status"), timeout=timeout_s))
    finally:
        session.close()


class SimDriver(ZenohDriver):
    """RobotDriver for the pybullet HSR simulation.

    sim: the `sim` config section the simulator is started with (scene, seed, mode, ...); needed
    only when this driver starts one. startup_timeout_s: how long it may take to become ready.
    """

    def __init__(self, robot: RobotConfig, zenoh: ZenohConfig, sim: BaseModel | Mapping[str, Any] | None = None,
                 endpoint: str | None = None, start_sim: bool | None = None, startup_timeout_s: float = 60.0,
                 extra_endpoints: list[str] | None = None):
        super().__init__(robot, zenoh, endpoint, extra_endpoints)
        self.sim = sim
        self.start_sim = start_sim
        self.startup_timeout_s = startup_timeout_s
        self.started_sim = False
        self.process: SimProcess | None = None
        self.clock: SimClock | None = None        # a stepped simulator's clock, run from this driver
        self._announced: collections.Counter = collections.Counter()   # commands a step request announced

    def _start_sim(self) -> None:
        if self.sim is None:
            raise ValueError("SimDriver: starting a simulator needs its `sim` config section")
        self.process = SimProcess(self.robot, self.zenoh, self.sim, timeout_s=self.startup_timeout_s)
        self.process.start()
        self.endpoint = self.process.endpoint
        self.started_sim = True
        info = self.process.ready_info
        log.info("started the simulator (%s, seed %s, %s) on %s", info.get("scene"), info.get("seed"), info.get("mode"),
                 self.endpoint)

    async def connect(self) -> None:
        start = self.start_sim
        if start is None:
            start = not await asyncio.to_thread(sim_answers, self.robot, self.zenoh, self.endpoint)
        if start:
            await asyncio.to_thread(self._start_sim)
        try:
            await super().connect()
        except BaseException:
            await asyncio.to_thread(self._stop_sim)
            raise

    async def _opened(self) -> None:
        status = await asyncio.to_thread(self._status)
        if status.get("mode") != "stepped":
            return
        self.state.gated = self.transport.gated = True
        tick = max(1, math.ceil(float(status["physics_hz"]) / float(status["state_rate_hz"])))
        self.clock = SimClock(self._step, self.transport.arrived, self.transport.release, tick,
                              self.robot.frame_timeout_s)
        await self.clock.start(lambda: not self.transport.missing_streams(), self.robot.frame_timeout_s)
        log.info("stepping the simulator (at most %d physics steps a tick)", tick)

    async def _closing(self) -> None:
        clock, self.clock = self.clock, None
        if clock is not None:
            await clock.stop()

    def _step(self, n: int, republish: bool = False) -> dict:
        """One `sim/step` of at most n physics steps, ending at the first publication; the simulator
        first waits for the commands this driver sent since its last request (they travel apart)."""
        sent = collections.Counter(self.transport.sent)
        new, self._announced = sent - self._announced, sent
        return self._service("step", {"n": n, "republish": republish, "until_published": True,
                                      "after_commands": dict(new)})

    def _status(self) -> dict:
        """`sim/status`, asked again until the session has found the simulator (RobotNotResponding
        after robot.frame_timeout_s)."""
        deadline = time.monotonic() + self.robot.frame_timeout_s
        while True:
            try:
                return self._service("status", {})
            except RobotNotResponding:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)

    def _service(self, name: str, request: dict) -> dict:
        return self.transport.query(sim_key(self.robot, name), request, self.robot.frame_timeout_s)

    @property
    def clock_held(self) -> bool:
        return self.clock is not None and self.clock.held

    def seconds_since_heard(self) -> float | None:
        """None for a stepped simulator: it is silent whenever this driver does not step it."""
        return None if self.clock is not None else super().seconds_since_heard()

    def hold_time(self):
        return self.clock.hold() if self.clock is not None else super().hold_time()

    def _stop_sim(self) -> None:
        if self.process is not None:
            self.process.stop()
            self.process = None

    async def close(self) -> None:
        try:
            await super().close()
        finally:
            await asyncio.to_thread(self._stop_sim)
