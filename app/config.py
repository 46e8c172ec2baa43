"""Typed configuration: config.yaml validated by pydantic.

One model per section of config.yaml. Unknown keys are errors (a typo must not silently fall
back to a default). `load_config` turns any validation problem into a `ConfigError` that names
the file, the dotted field and the reason, so a bad value stops the program with a readable line.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

DEFAULT_CONFIG = Path(__file__).resolve().parent.parent / "config.yaml"


class ConfigError(ValueError):
    """A configuration value is missing, unknown or invalid."""


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Topics(_Section):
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


class HandCamera(_Section):
    width: int = Field(640, gt=0)
    height: int = Field(480, gt=0)
    fx: float = Field(205.5, gt=0)
    fy: float = Field(205.5, gt=0)
    cx: float = 320.5
    cy: float = 240.5
    rate_hz: float = Field(25.0, gt=0)


class HeadCamera(_Section):
    width: int = Field(640, gt=0)
    height: int = Field(480, gt=0)
    f: float = Field(550.0, gt=0)
    rate_hz: float = Field(10.0, gt=0)


class Gripper(_Section):
    max_opening_m: float = Field(0.135, gt=0, le=0.5)
    grasp_force_n: float = Field(10.0, gt=0)


class Control(_Section):
    """Driver-side motion control: whole-body QP and the closed loops around it."""

    rate_hz: float = Field(20.0, gt=0)              # QP solve + command publish rate
    damping: float = Field(1e-3, ge=0)              # QP damping on arm joint velocities
    base_damping: float = Field(1e-2, ge=0)         # base motion costs more than arm motion
    twist_hold_s: float = Field(0.3, gt=0)          # a move_camera twist lapses after this without a new call
    gain: float = Field(2.0, gt=0)                  # 1/s, proportional gain of move_camera_by / move_base_relative
    max_angular_rad_s: float = Field(0.3, gt=0)     # camera rotation speed cap for move_camera_by
    base_speed_m_s: float = Field(0.2, gt=0)        # move_base_relative speed cap
    position_tolerance_m: float = Field(0.001, gt=0)
    angle_tolerance_rad: float = Field(0.005, gt=0)
    joint_tolerance: float = Field(0.01, gt=0)      # rad or m, go_to_pose / set_head reached
    stall_s: float = Field(1.0, gt=0)               # a closed loop without 20 % progress this long gives up
    joint_limit_margin: float = Field(0.01, ge=0)   # rad or m: the QP keeps joints this far inside their limits
    held_min_opening_m: float = Field(0.004, ge=0)  # grasp: fingers stayed at least this far apart


class Robot(_Section):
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


class Zenoh(_Section):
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


class Sim(_Section):
    scene: str = "vosvs"
    seed: int = 0
    mode: Literal["lockstep", "realtime"] = "lockstep"
    physics_hz: float = Field(240.0, gt=0)
    safety_stop_s: float = Field(0.2, gt=0)
    startup_timeout_s: float = Field(60.0, gt=0)
    state_rate_hz: float = Field(50.0, gt=0)          # joint_states + odom publish rate (sim time)
    head_camera: bool = True                          # render/publish the head RGB-D (off saves CPU)
    odom_drift: float = Field(0.0, ge=0, le=0.2)      # std of odometry's linear/angular scale error (0 = exact)
    max_speed: float = Field(1.0, ge=0)               # lockstep: at most this many sim s per wall s (0 = no limit)
    render_scale: float = Field(1.0, gt=0, le=1)      # rasterise at this fraction of the camera size, upsample


class Detector(_Section):
    confidence: float = Field(0.9, ge=0, le=1)
    track_confidence: float = Field(0.35, ge=0, le=1)   # a tracked target is kept on weaker boxes near its last one
    checkpoint_dir: str = "runs/checkpoints"
    iterations: int = Field(600, gt=0)       # box-classifier steps on cached RoI features (paper: 1,000 full-model)
    seed: int = 0
    samples: int = Field(128, gt=0)          # augmented training images per update (one frozen-backbone pass each)
    rpn_iterations: int = Field(300, gt=0)   # proposal-net steps per update on the cached feature maps
    input_long: int = Field(640, ge=64)      # long image side fed to the network (640 = the hand camera's full size)
    zoom: float = Field(2.0, ge=1)           # a tracked target smaller than zoom_below_px that the full frame missed is
    zoom_below_px: float = Field(40.0, ge=0)  # ... looked for on a 1/zoom crop around its last box (models/zoom.py); 1 = off
    label_scope: bool = False                # fit each failure image on its task's objects only (annotators.with_label_scope)

    @model_validator(mode="after")
    def _track_below_confidence(self) -> "Detector":
        if self.track_confidence > self.confidence:
            raise ValueError(f"track_confidence: {self.track_confidence} is above confidence {self.confidence} "
                             "(it keeps a tracked target on weaker detections; equal to confidence turns that off)")
        return self


class Find(_Section):
    n_poses: int = Field(8, ge=1)
    sentry_period_s: float = Field(10.0, gt=0)
    pose: str = "find_floor"                           # named pose of the first sweep image
    yaw_step_rad: float = Field(math.pi / 4, gt=0)     # base turn between sweep images (8 x 45 deg = all around)
    home_tolerance_m: float = Field(0.05, gt=0)        # pose 0 drives back to the first base position beyond this


class Servo(_Section):
    discontinuity_px: float = Field(150.0, gt=0)
    max_missing: int = Field(20, ge=1)
    track_gate_px: float = Field(20.0, gt=0)   # weaker boxes count within max(this, half the last box) of s_{t-1}
    tolerance_depth_px: float = Field(10.0, gt=0)
    tolerance_grasp_px: float = Field(5.0, gt=0)
    s_star: tuple[float, float] = (320.5, 240.5)
    max_steps: int = Field(400, ge=1)
    stall_steps: int = Field(60, ge=1)                 # give up (no example) when ||e|| stops shrinking this long
    hold_when_missing: bool = True                     # no detection this step: s_{t-1} is kept, the camera waits


class VsLearning(_Section):
    alpha: float = Field(0.5, gt=0, le=1)
    convergence: float = Field(1e-6, gt=0)
    step_m: float = Field(0.05, gt=0)
    max_updates: int = Field(200, ge=1)
    speed_m_s: float = Field(0.05, gt=0)               # camera speed of each learning motion


class Depth(_Section):
    stop_m: float = Field(0.2, gt=0)
    aggregate_every_m: float = Field(0.05, gt=0)
    speed_m_s: float = Field(0.05, gt=0)
    max_missing: int = Field(3, ge=1)                  # failure F: the detection is gone this many frames in a row
    max_travel_m: float = Field(1.0, gt=0)             # give up (no example) after advancing this far
    min_estimates: int = Field(3, ge=1)                # done only with estimates from this many 0.05 m steps
    min_travel_m: float = Field(0.15, ge=0)            # ... and only after advancing this far
    min_growth_fraction: float = Field(0.5, ge=0, le=1)   # ... and once the boxes grew this share of what the
                                                       # estimate implies (0 = off; models/depth.py growth_supports)
    settle_m: float = Field(0.03, ge=0)                # ... and once the estimate moved less than this over the last
                                                       # aggregate_every_m of approach (0 = off; ActiveDepthEstimator.settled)
    unsettled_stop_m: float = Field(0.13, ge=0)        # ... or, settled or not, once it is within this
    grasp_estimate: Literal["median", "final"] = "final"   # median of the 5 cm estimates (paper) | Box_LS on all
    method: Literal["box_ls", "fits", "hybrid"] = "box_ls"   # the estimator (models/depth_methods.py)


class Grasp(_Section):
    above_m: float = Field(0.16, gt=0)
    rotate_rad: float = Field(math.pi / 2, gt=0, le=math.pi)
    lift_m: float = Field(0.2, gt=0)
    rotate_steps: int = Field(6, ge=1)                 # views while rotating through rotate_rad
    max_missing: int = Field(3, ge=1)                  # failure F: the detection is gone this many frames in a row
    held_min_opening_m: float = Field(0.005, ge=0)     # after the lift, fingers further apart than this = held
    tip_below_top_m: float = Field(0.015, ge=0)       # lowered so the fingertips pass the estimated depth by this
    depth_error_px: float = Field(4.0, ge=0)          # ... plus the depth error this much box size makes (fingertip_pass_m)
    floor_clearance_m: float = Field(0.005, ge=0)     # ... but the fingertips stay this far above the floor (odom z = 0)
    contact_tolerance_m: float = Field(0.002, gt=0)    # lowering that ends this much short stopped on contact
    contact_backoff_m: float = Field(0.005, ge=0)      # ... then the gripper backs off this far before closing,
    contact_clear_m: float = Field(0.02, gt=0)         # ... lifting this far clear of the contact first
    descent_error_px: float = Field(6.0, ge=0)         # box size error the descent check allows (farthest_distance_from_growth)
    locate_top: bool = True                            # triangulate the box centre from the rotation views and move the
                                                       # gripper over it, lowered to its depth (models/grasp.py)
    locate_min_baseline_m: float = Field(0.03, gt=0)   # ... only from views this far apart across the line of sight,
    locate_max_rms_px: float = Field(4.0, gt=0)        # ... whose box centres reproject to one point within this,
    locate_max_rms_fraction: float = Field(0.04, ge=0)  # ... or within this share of the median box size if more,
    locate_max_shift_m: float = Field(0.3, gt=0)       # ... and only when the fix moves the gripper less than this
    relocate_beyond_m: float = Field(0.05, gt=0)       # a top located this much below above_m: go over it and look again
    disagreeing_views_fail: bool = True                # rotation boxes that triangulate to no point: failure F (TFOD)


class Place(_Section):
    variant: Literal["bin", "bin-by-colour", "moving-bin", "person"] = "bin"
    bin_prefix: str = "bin"                            # detector labels starting with this are bins
    person_label: str = "person"
    tolerance_px: float = Field(10.0, gt=0)            # servo the bin under the gripper to this before release
    max_attempts: int = Field(3, ge=1)
    hidden_steps: int = Field(3, ge=1)                 # target gone this long next to the gripper: hidden by the held object
    release_above_rim_m: float = Field(0.08, ge=0)     # lower the fingertips to this above the target's rim, then release
    min_baseline_m: float = Field(0.03, gt=0)          # camera motion across the line of sight that triangulates the rim


class Mission(_Section):
    max_attempts: int = Field(3, ge=1)                 # passes in a row without a TFOD update before skipping an object
    max_passes_per_object: int = Field(12, ge=1)
    max_errors_in_row: int = Field(5, ge=1)           # passes in a row failed on a robot error (timeout) end the mission
    lplus_file: str = "runs/lplus.npy"                 # learned L+ (6x2); learned once, reused by later missions
    swap_file: str = "runs/swap_place.json"            # `clickbot swap` writes here too; the runner watches it
    oracle_min_visible: float = Field(0.3, ge=0, le=1) # the sim oracle boxes objects at least this visible
    sim_mode: Literal["lockstep", "realtime"] = "realtime"   # the simulator a mission starts runs like the robot
    fit_recipe: Literal["full", "fast"] = "full"       # detector recipe per TFOD update; fast = CI-sized missions
    sim_keep_targets: int = Field(0, ge=0)             # sim only: keep this many task objects (0 = all), for CI
    sim_keep_labels: list[str] = []                    # sim only: keep just these task objects (focused runs)
    detector: Literal["learned", "oracle"] = "learned"  # oracle: sim ground-truth boxes (benchmark ablation only)


class Tfod(_Section):
    store_dir: str = "runs/tfod"
    seconds_per_box: float = Field(7.0, ge=0)
    images_per_update: int = Field(1, ge=1)
    add_negatives: bool = True


class Annotation(_Section):
    host: str = "127.0.0.1"
    port: int = Field(8765, ge=1, le=65535)
    token: str = ""
    allow_new_classes: bool = True     # the page may add a class by typing its name (TFOD meets new objects)

    @model_validator(mode="after")
    def _token_when_exposed(self) -> "Annotation":
        if self.host not in ("127.0.0.1", "localhost", "::1") and not self.token:
            raise ValueError("token: required when host is not loopback")
        return self


class Config(_Section):
    robot: Robot = Robot()
    zenoh: Zenoh = Zenoh()
    sim: Sim = Sim()
    detector: Detector = Detector()
    find: Find = Find()
    servo: Servo = Servo()
    vs_learning: VsLearning = VsLearning()
    depth: Depth = Depth()
    grasp: Grasp = Grasp()
    tfod: Tfod = Tfod()
    annotation: Annotation = Annotation()
    place: Place = Place()
    mission: Mission = Mission()

    @model_validator(mode="after")
    def _depth_method_fits_camera(self) -> "Config":
        if self.depth.method != "box_ls":
            from models.depth_methods import check_camera
            try:
                check_camera(self.robot.hand_camera)
            except ValueError as exc:
                raise ValueError(f"depth.method: {exc}") from None
        return self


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


def load_config(path: str | Path | None = None, overrides: list[str] | None = None) -> Config:
    """Read and validate a config file; `overrides` are 'dotted.field=value' strings.

    Raises ConfigError naming the file, the field and the reason.
    """
    path = Path(path) if path else DEFAULT_CONFIG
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
    try:
        return Config.model_validate(data)
    except ValidationError as exc:
        lines = []
        for err in exc.errors():
            field = ".".join(str(p) for p in err["loc"]) or "(top level)"
            lines.append(f"{path}: {field}: {err['msg']}")
        raise ConfigError("\n".join(lines)) from None
