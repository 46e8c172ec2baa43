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

import ipaddress
import re
from pathlib import Path
from typing import Literal, TypeVar

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator


class ConfigError(ValueError):
    """A configuration value is missing, unknown or invalid."""


_NUMBERS = (int, float, int | None, float | None)
# a ROS 2 name without its leading '/': tokens of letters, digits and '_' not starting with a digit
# (no wildcards, no empty tokens); as a zenoh key it must match one topic and nothing else
_ROS2_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*")


def ros2_name(value: str, what: str = "topic") -> str:
    """`value` if it is a valid ROS 2 name without the leading '/', else ValueError saying why."""
    if not isinstance(value, str) or not _ROS2_NAME.fullmatch(value):
        raise ValueError(f"a ROS 2 {what} name without the leading '/' (letters, digits, '_' and '/'-separated "
                         f"tokens not starting with a digit; no wildcards), got {value!r}")
    return value


class Section(BaseModel):
    """A config section: frozen, unknown keys refused, numbers finite, a boolean never a number."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    @field_validator("*", mode="before")
    @classmethod
    def _no_bool_as_number(cls, v, info):
        if isinstance(v, bool) and cls.model_fields[info.field_name].annotation in _NUMBERS:
            raise ValueError(f"a number, not the boolean {str(v).lower()}")
        return v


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
    def _topic_name(cls, v: str) -> str:
        return ros2_name(v)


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
    link_lost_s: float = Field(1.5, gt=0)     # silent this long: a mission pauses (app/runner.py)
    control: Control = Control()

    @field_validator("namespace")
    @classmethod
    def _namespace(cls, v: str) -> str:
        return v and ros2_name(v, "namespace")

    @model_validator(mode="after")
    def _link_before_frames(self) -> RobotConfig:
        if self.link_lost_s >= self.frame_timeout_s:
            raise ValueError(f"link_lost_s ({self.link_lost_s:g}) must be below frame_timeout_s "
                             f"({self.frame_timeout_s:g}): a mission must pause before its leaves time out")
        return self


class ZenohConfig(Section):
    """Config section `zenoh`: how the robot side and the drivers meet."""

    mode: Literal["peer", "client"] = "peer"
    endpoint: str = "tcp/127.0.0.1:7447"
    multicast_scouting: bool = False
    shared_memory: bool = True

    @field_validator("endpoint")
    @classmethod
    def _endpoint(cls, v: str) -> str:
        return zenoh_locator(v)


def zenoh_locator(value: str) -> str:
    """`value` if it is a zenoh locator (`tcp/127.0.0.1:7447`, `tcp/[::1]:7447`, `tcp/robot.local:7447`,
    `unixsock-stream/PATH`), else ValueError saying what is wrong with it."""
    example = "a zenoh locator such as tcp/127.0.0.1:7447"
    proto, sep, rest = str(value).partition("/")
    if not sep or proto not in ("tcp", "udp", "unixsock-stream", "quic", "tls") or not rest:
        raise ValueError(f"{example}, got {value!r}")
    if proto == "unixsock-stream":
        return value
    address = rest.split("#", 1)[0]
    host, colon, port = address.rpartition(":")
    if not colon or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"{example}: {value!r} has no port (0-65535) after the host")
    if host.startswith("[") and host.endswith("]"):
        try:
            ipaddress.IPv6Address(host[1:-1])
        except ValueError:
            raise ValueError(f"{example}: {host!r} is not an IPv6 address") from None
    elif not _HOST.fullmatch(host):
        raise ValueError(f"{example}: {host!r} is neither an IP address nor a host name")
    return value


_LABEL = r"[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?"       # one dot-separated part of a host name
_HOST = re.compile(rf"(?=.{{1,253}}$){_LABEL}(\.{_LABEL})*")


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
    try:
        node[keys[-1]] = yaml.safe_load(raw)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{source}: {dotted}: the value is not valid YAML: {_yaml_problem(exc)}") from None


def _yaml_problem(exc: yaml.YAMLError) -> str:
    """A YAML error in one line: what is wrong and where."""
    problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
    mark = getattr(exc, "problem_mark", None)
    return f"{problem} (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else problem


def load_sections(schema: type[Schema], path: str | Path, overrides: list[str] | None = None,
                  ignore_other_sections: bool = False) -> Schema:
    """Read the YAML file `path`, apply 'dotted.field=value' `overrides` and validate it as `schema`.

    `ignore_other_sections`: top-level sections `schema` does not name are left out (a process that
    reads only its own part of config.yaml). Raises ConfigError naming the file, the field and the reason.
    """
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a directory, not a config file") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {_yaml_problem(exc)}") from None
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
