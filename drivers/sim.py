"""The simulated HSR: the zenoh driver on the simulator's wire, optionally starting the simulator.

Same keys and messages as the real robot (sim_driver/README.md), so everything above the driver
is the same code for both. `start_sim`: True starts the simulator process (drivers/sim_process.py)
on a free loopback port with this driver's robot and zenoh sections and the given `sim` section,
and stops it on close; None starts one only when no simulator answers on the endpoint; False
never starts one.

The simulator's ground-truth services are deliberately not reachable through this driver: their
client is app/evaluation/sim_services.py, which only the oracle annotator and the scorers use.
"""
from __future__ import annotations

import asyncio
import logging
from collections.abc import Mapping
from typing import Any

from pydantic import BaseModel

from drivers.config import RobotConfig, ZenohConfig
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

    def _stop_sim(self) -> None:
        if self.process is not None:
            self.process.stop()
            self.process = None

    async def close(self) -> None:
        try:
            await super().close()
        finally:
            await asyncio.to_thread(self._stop_sim)
