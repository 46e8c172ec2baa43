"""The robot's and the transport's config sections (`robot`, `zenoh`), and the config file format.

Each part of ClickBot owns the sections it reads, as pydantic models: these two here, `sim` in
sim_driver/config.py, `detector` in models/config.py, the tasks' in behaviours/config.py, and
app/config.py composes them into the one config.yaml schema. Unknown keys are errors (a typo must
not silently fall back to a default).

`load_sections(schema, path, overrides)` reads a YAML file, applies `dotted.field=value`
overrides and validates it against `schema`; any problem is a `ConfigError` naming the file, the
dotted field and the reason. The simulator process reads its own sections of the same file with
it (`ignore_other_sections=True`), the application the whole file.
"""
from __future__ import annotations

from pathlib import Path
from typing import Literal, TypeVar

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator


class ConfigError(ValueError):
    """A configuration value is missing, unknown or invalid."""


class Section(BaseModel):
    """A config section: frozen, unknown keys refused."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class Topics(Section):
    """ROS 2 topic names without the leading '/' (zenoh-bridge-ros2dds keys)."""

    hand_image: str = "hsrb/hand_camera/image_raw"
    head_rgb: str = "hsrb/head_rgbd_sensor/rgb/image_rect_color"
    head_depth: str = "hsrb/head_rgbd_sensor/depth_registered/image_raw"
    joint_states: str = "hsrb/joint_states"
    odom: str = "hsrb/odom"
    base_cmd: str = "hsrb/command_velocity"
    arm_cmd: str = "hsrb/arm_trajectory_controller/command"
    head_cmd: str = "hsrb/head_trajectory_controller/command"
    gripper_cmd: str = "hsrb/gripper_controller/command"
    gripper_grasp: str = "hsrb/gripper_controller/grasp"

    @field_validator("*")
    @classmethod
    def _no_leading_slash(cls, v: str) -> str:
        if not v or v.startswith("/") or " " in v:
            raise ValueError("a zenoh key: non-empty, no leading '/', no spaces")
        return v


class HandCamera(Section):
    width: int = Field(640, gt=0)
    height: int = Field(480, gt=0)
    fx: float = Field(205.5, gt=0)
    fy: float = Field(205.5, gt=0)
    cx: float = 320.5
    cy: float = 240.5
    rate_hz: float = Field(25.0, gt=0)


class HeadCamera(Section):
    width: int = Field(640, gt=0)
    height: int = Field(480, gt=0)
    f: float = Field(550.0, gt=0)
    rate_hz: float = Field(10.0, gt=0)


class Gripper(Section):
    max_opening_m: float = Field(0.135, gt=0, le=0.5)
    grasp_force_n: float = Field(10.0, gt=0)


class Control(Section):
    """Driver-side motion control: whole-body QP and the closed loops around it."""

    rate_hz: float = Field(20.0, gt=0)              # QP solve + command publish rate
    damping: float = Field(1e-3, ge=0)              # QP damping on arm joint velocities
    base_damping: float = Field(1e-2, ge=0)         # base motion costs more than arm motion
    twist_hold_s: float = Field(0.3, gt=0)          # a move_camera twist lapses after this without a new call
    gain: float = Field(4.0, gt=0)                  # 1/s, proportional gain of move_camera_by / move_base_relative
    camera_speed_m_s: float = Field(0.1, gt=0)      # move_camera_by speed cap where the caller gives none
    max_angular_rad_s: float = Field(0.6, gt=0)     # camera rotation speed cap for move_camera_by
    base_speed_m_s: float = Field(0.25, gt=0)       # move_base_relative speed cap
    position_tolerance_m: float = Field(0.001, gt=0)
    angle_tolerance_rad: float = Field(0.005, gt=0)
    joint_tolerance: float = Field(0.01, gt=0)      # rad or m, go_to_pose / set_head reached
    stall_s: float = Field(1.0, gt=0)               # a closed loop without 20 % progress this long gives up
    joint_limit_margin: float = Field(0.01, ge=0)   # rad or m: the QP keeps joints this far inside their limits
    held_min_opening_m: float = Field(0.004, ge=0)  # grasp: fingers stayed at least this far apart


class RobotConfig(Section):
    """Config section `robot`: which robot, its topics, cameras, gripper and motion control."""

    kind: Literal["sim", "hsr"] = "sim"
    namespace: str = ""
    topics: Topics = Topics()
    hand_camera: HandCamera = HandCamera()
    head_camera: HeadCamera = HeadCamera()
    gripper: Gripper = Gripper()
    frame_timeout_s: float = Field(5.0, gt=0)
    control: Control = Control()

    @field_validator("namespace")
    @classmethod
    def _namespace(cls, v: str) -> str:
        if v.startswith("/") or v.endswith("/") or " " in v:
            raise ValueError("a key prefix such as 'bot1': no leading/trailing '/', no spaces")
        return v


class ZenohConfig(Section):
    """Config section `zenoh`: how the robot side and the drivers meet."""

    mode: Literal["peer", "client"] = "peer"
    endpoint: str = "tcp/127.0.0.1:7447"
    multicast_scouting: bool = False
    shared_memory: bool = True

    @field_validator("endpoint")
    @classmethod
    def _endpoint(cls, v: str) -> str:
        proto, sep, rest = v.partition("/")
        if not sep or proto not in ("tcp", "udp", "unixsock-stream", "quic", "tls") or not rest:
            raise ValueError("a zenoh locator such as tcp/127.0.0.1:7447")
        return v


# -- the config file -----------------------------------------------------------------------------
Schema = TypeVar("Schema", bound=BaseModel)


def _apply_override(data: dict, dotted: str, raw: str, source: str) -> None:
    """Set data[a][b][c] = yaml(raw) for an override 'a.b.c=raw'."""
    keys = dotted.split(".")
    node = data
    for key in keys[:-1]:
        child = node.setdefault(key, {})
        if not isinstance(child, dict):
            raise ConfigError(f"{source}: {dotted}: '{key}' is not a section")
        node = child
    node[keys[-1]] = yaml.safe_load(raw)


def load_sections(schema: type[Schema], path: str | Path, overrides: list[str] | None = None,
                  ignore_other_sections: bool = False) -> Schema:
    """Read the YAML file `path`, apply 'dotted.field=value' `overrides` and validate it as `schema`.

    `ignore_other_sections`: top-level sections `schema` does not name are left out (a process that
    reads only its own part of config.yaml). Raises ConfigError naming the file, the field and the reason.
    """
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: top level must be a mapping of sections")
    for item in overrides or []:
        if "=" not in item:
            raise ConfigError(f"--set {item}: expected dotted.field=value")
        dotted, raw = item.split("=", 1)
        _apply_override(data, dotted.strip(), raw, f"--set {item}")
    if ignore_other_sections:
        data = {k: v for k, v in data.items() if k in schema.model_fields}
    try:
        return schema.model_validate(data)
    except ValidationError as exc:
        lines = []
        for err in exc.errors():
            field = ".".join(str(p) for p in err["loc"]) or "(top level)"
            lines.append(f"{path}: {field}: {err['msg']}")
        raise ConfigError("\n".join(lines)) from None
