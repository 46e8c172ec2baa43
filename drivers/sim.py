"""The simulated HSR: the zenoh driver on the simulator's wire, optionally starting the simulator.

Same keys and messages as the real robot (sim_driver/README.md), so everything above the driver
is the same code for both. `start_sim`: True starts `clickbot sim` on a free loopback port with
this driver's configuration (sim_driver.process.SimProcess) and stops it on close; None starts one
only when no simulator answers on the endpoint; False never starts one.

The simulator's ground-truth services are deliberately not reachable through this driver: they
are in `drivers.sim_services.SimServices`, built from `driver.endpoint` by the oracle annotator
and the benchmark scorers only.
"""
from __future__ import annotations

import asyncio
import logging
import os
import tempfile

import yaml

from app.config import Config
from drivers.zenoh_driver import ZenohDriver

log = logging.getLogger(__name__)


def sim_answers(cfg: Config, endpoint: str, timeout_s: float = 1.5) -> bool:
    """Whether a simulator answers sim/status on `endpoint`."""
    from drivers.sim_services import SimServiceError, SimServices

    services = SimServices(cfg, endpoint, timeout_s=timeout_s)
    try:
        services.status()
        return True
    except SimServiceError:
        return False
    finally:
        services.close()


class SimDriver(ZenohDriver):
    """RobotDriver for the pybullet HSR simulation."""

    def __init__(self, cfg: Config, endpoint: str | None = None, start_sim: bool | None = None,
                 scene: str | None = None, seed: int | None = None, mode: str | None = None,
                 overrides: list[str] | None = None, extra_endpoints: list[str] | None = None):
        super().__init__(cfg, endpoint, extra_endpoints)
        self.start_sim = start_sim
        self.scene = scene or cfg.sim.scene
        self.seed = cfg.sim.seed if seed is None else seed
        self.mode = mode or cfg.sim.mode
        self.overrides = list(overrides or [])
        self.started_sim = False
        self._sim = None
        self._config_file: str | None = None

    def _start_sim(self) -> None:
        from sim_driver.process import SimProcess

        # the child runs with exactly this driver's configuration (including --set overrides)
        fd, self._config_file = tempfile.mkstemp(prefix="clickbot-sim-", suffix=".yaml")
        with os.fdopen(fd, "w") as fh:
            yaml.safe_dump(self.cfg.model_dump(mode="json"), fh)
        self._sim = SimProcess(scene=self.scene, seed=self.seed, mode=self.mode, config=self._config_file,
                               overrides=self.overrides)
        self._sim.start()
        self.endpoint = self._sim.endpoint
        # the child's configuration (this one + overrides + its port) is the driver's from now on
        self.cfg = self._sim.cfg
        self._ctl = self.cfg.robot.control
        self.started_sim = True
        log.info("started the simulator (%s, seed %d, %s) on %s", self.scene, self.seed, self.mode, self.endpoint)

    async def connect(self) -> None:
        start = self.start_sim
        if start is None:
            start = not await asyncio.to_thread(sim_answers, self.cfg, self.endpoint)
        if start:
            await asyncio.to_thread(self._start_sim)
        try:
            await super().connect()
        except BaseException:
            await asyncio.to_thread(self._stop_sim)
            raise

    def _stop_sim(self) -> None:
        if self._sim is not None:
            self._sim.stop()
            self._sim = None
        if self._config_file and os.path.exists(self._config_file):
            os.unlink(self._config_file)
            self._config_file = None

    async def close(self) -> None:
        try:
            await super().close()
        finally:
            await asyncio.to_thread(self._stop_sim)
