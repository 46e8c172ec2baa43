"""`make_driver(cfg)`: the RobotDriver that cfg.robot.kind names (sim or hsr)."""
from __future__ import annotations

from app.config import Config
from drivers.interface import RobotDriver


def make_driver(cfg: Config, start_sim: bool | None = None, **sim_options) -> RobotDriver:
    """A not yet connected driver; use `async with make_driver(cfg) as robot: ...`.

    For the simulator, `start_sim` None starts one only when none answers on cfg.zenoh.endpoint;
    True always starts one on a free loopback port; False never starts one. `sim_options`
    (scene, seed, mode, ...) are passed to the SimDriver.
    """
    if cfg.robot.kind == "hsr":
        from drivers.hsr import HSRDriver
        return HSRDriver(cfg)
    if cfg.robot.kind == "sim":
        from drivers.sim import SimDriver
        return SimDriver(cfg, start_sim=start_sim, **sim_options)
    raise ValueError(f"robot.kind: unknown robot {cfg.robot.kind!r}; use 'sim' or 'hsr'")
