"""The simulator's config section (`sim`) and the sections the simulator process reads.

The simulator process validates only `robot` and `zenoh` (the robot description and the wire it
shares with the drivers, drivers/config.py) and its own `sim` section of config.yaml, so it never
depends on the application's schema.
"""
from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field

from drivers.config import RobotConfig, Section, ZenohConfig, load_sections

DEFAULT_CONFIG = Path(__file__).resolve().parent.parent / "config.yaml"


class SimConfig(Section):
    """Config section `sim`: the scene, the clock and what the simulator renders and publishes."""

    scene: str = "vosvs"
    seed: int = Field(0, ge=0)
    # lockstep: as fast as rendering allows (capped by max_speed); realtime: follows the wall clock;
    # stepped: advances only when its driver steps it (sim/step), so a run does not depend on the load
    mode: Literal["lockstep", "realtime", "stepped"] = "lockstep"
    physics_hz: float = Field(240.0, gt=0)
    safety_stop_s: float = Field(0.2, gt=0)
    startup_timeout_s: float = Field(60.0, gt=0)
    state_rate_hz: float = Field(50.0, gt=0)          # joint_states + odom publish rate (sim time)
    head_camera: bool = True                          # render/publish the head RGB-D (off saves CPU)
    odom_drift: float = Field(0.0, ge=0, le=0.2)      # std of odometry's linear/angular scale error (0 = exact)
    max_speed: float = Field(1.0, ge=0)               # lockstep: at most this many sim s per wall s (0 = no limit)
    render_scale: float = Field(1.0, gt=0, le=1)      # rasterise at this fraction of the camera size, upsample


class SimNodeConfig(Section):
    """What `python -m sim_driver` validates of config.yaml: the robot, the wire and the simulator."""

    robot: RobotConfig = RobotConfig()
    zenoh: ZenohConfig = ZenohConfig()
    sim: SimConfig = SimConfig()


def load_node_config(path: str | Path | None = None, overrides: list[str] | None = None) -> SimNodeConfig:
    """The simulator's sections of a config file (default: the project's config.yaml); the other
    sections are the application's and are not read here. Raises drivers.config.ConfigError."""
    return load_sections(SimNodeConfig, path or DEFAULT_CONFIG, overrides, ignore_other_sections=True)
