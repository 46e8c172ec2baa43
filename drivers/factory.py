"""`make_driver(robot, zenoh, sim)`: the RobotDriver that robot.kind names (sim or hsr)."""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from pydantic import BaseModel

from drivers.config import RobotConfig, ZenohConfig
from drivers.hsr import HSRDriver
from drivers.interface import RobotDriver
from drivers.sim import SimDriver


def make_driver(robot: RobotConfig, zenoh: ZenohConfig, sim: BaseModel | Mapping[str, Any] | None = None,
                start_sim: bool | None = None, startup_timeout_s: float = 60.0) -> RobotDriver:
    """A not yet connected driver; use `async with make_driver(...) as robot: ...`.

    For the simulator, `start_sim` None starts one (with the `sim` config section) only when none
    answers on zenoh.endpoint; True always starts one on a free loopback port; False never does.
    """
    if robot.kind == "hsr":
        return HSRDriver(robot, zenoh)
    if robot.kind == "sim":
        return SimDriver(robot, zenoh, sim, start_sim=start_sim, startup_timeout_s=startup_timeout_s)
    raise ValueError(f"robot.kind: unknown robot {robot.kind!r}; use 'sim' or 'hsr'")
