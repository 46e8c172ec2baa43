"""The one validated config.yaml schema, composed of the sections each part owns.

| section | owner | model |
|---|---|---|
| robot, zenoh | drivers/config.py | RobotConfig, ZenohConfig |
| sim | sim_driver/config.py | SimConfig |
| detector, servo, vs_learning | models/config.py | DetectorConfig, ServoConfig, VsLearningConfig |
| find, depth, grasp, place | behaviours/config.py | FindConfig, DepthConfig, GraspConfig, PlaceConfig |
| tfod, annotation, mission, run_log | here | TfodConfig, AnnotationConfig, MissionConfig, RunLogConfig |

`load_config` turns any validation problem into a `ConfigError` that names the file, the dotted
field and the reason, so a bad value stops the program with a readable line.
"""
from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator, model_validator

from behaviours.config import DepthConfig, FindConfig, GraspConfig, PlaceConfig
from drivers.config import ConfigError, RobotConfig, Section, ZenohConfig, load_sections
from models.config import DetectorConfig, ServoConfig, VsLearningConfig
from models.depth_methods import check_camera
from sim_driver.config import SimConfig

__all__ = ["DEFAULT_CONFIG", "Config", "ConfigError", "load_config"]

DEFAULT_CONFIG = Path(__file__).resolve().parent.parent / "config.yaml"


class MissionConfig(Section):
    max_attempts: int = Field(3, ge=1)                 # failed passes without an update (in all): skip the object
    max_passes_per_object: int = Field(12, ge=1)
    max_errors_in_row: int = Field(5, ge=1)           # passes in a row failed on a robot error end the mission
    max_updates_in_row: int = Field(3, ge=1)          # TFOD updates of one task in a row on one object: skip it
    revisit_skipped: bool = True                       # tidy-up: objects skipped for not progressing get one more round
    lplus_file: str = "runs/lplus.npy"                 # learned L+ (6x2); learned once, reused by later missions
    swap_file: str = "runs/swap_place.json"            # `clickbot swap` writes here too; the runner watches it
    oracle_min_visible: float = Field(0.3, ge=0, le=1) # the sim oracle boxes objects at least this visible
    oracle_boxes_placed: bool = False                  # the sim oracle boxes objects already placed too
    # the simulator a mission starts: realtime, like the robot; stepped: the same run however busy the machine
    sim_mode: Literal["lockstep", "realtime", "stepped"] = "realtime"
    fit_recipe: Literal["full", "fast"] = "full"       # detector recipe per TFOD update; fast = CI-sized missions
    pause_camera_to_fit: bool = True                   # the hand camera stream stops while the detector fits
    sim_keep_targets: int = Field(0, ge=0)             # sim only: keep this many task objects (0 = all), for CI
    sim_keep_labels: list[str] = []                    # sim only: keep just these task objects (focused runs)
    detector: Literal["learned", "oracle"] = "learned"  # oracle: sim ground-truth boxes (benchmark ablation only)


class TfodConfig(Section):
    store_dir: str = "runs/tfod"
    seconds_per_box: float = Field(7.0, ge=0)
    images_per_update: int = Field(1, ge=1)
    add_negatives: bool = True
    updates: bool = True            # false: a failure teaches nothing (ClickBot without TFOD, the paper's ablation)


class RunLogConfig(Section):
    """The mission's MCAP run log (app/run_log.py)."""

    enabled: bool = True                 # every mission writes one, beside its report (`--no-log`: off)
    folder: str = "runs"                 # without a report: <folder>/<kind>-<scene>-<seed>-<time>/mission.mcap
    jpeg_quality: int = Field(90, ge=1, le=100)    # camera frames are logged as JPEG of this quality
    queue_size: int = Field(2000, ge=10)           # records waiting for the writer; beyond, dropped and counted
    chunk_kib: int = Field(512, ge=16)             # a kill -9 loses at most the chunk being filled


LOOPBACK = ("127.0.0.1", "localhost", "::1")
MIN_TOKEN_CHARS = 16


def token_problem(host: str, token: str) -> str | None:
    """Why `token` cannot guard an annotation page on `host` (None: it can). Beyond loopback a token
    is required; any token is at least MIN_TOKEN_CHARS characters, at least half of them different
    (`python -c "import secrets; print(secrets.token_urlsafe(24))"` makes one)."""
    if not token:
        return None if host in LOOPBACK else f"required when host ({host!r}) is not loopback"
    if len(token) < MIN_TOKEN_CHARS or len(set(token)) < MIN_TOKEN_CHARS // 2:
        return (f"at least {MIN_TOKEN_CHARS} random characters (got {len(token)}, {len(set(token))} different); "
                "make one with: python -c 'import secrets; print(secrets.token_urlsafe(24))'")
    return None


class AnnotationConfig(Section):
    host: str = "127.0.0.1"
    port: int = Field(8765, ge=1, le=65535)
    token: str = ""                    # needed beyond loopback: at least 16 random characters
    allow_new_classes: bool = True     # the page may add a class by typing its name (TFOD meets new objects)

    @field_validator("token")
    @classmethod
    def _strong_token(cls, v: str) -> str:
        problem = token_problem("127.0.0.1", v)
        if problem:
            raise ValueError(problem)
        return v

    @model_validator(mode="after")
    def _token_when_exposed(self) -> AnnotationConfig:
        problem = token_problem(self.host, self.token)
        if problem:
            raise ValueError(f"token: {problem}")
        return self


class Config(Section):
    robot: RobotConfig = RobotConfig()
    zenoh: ZenohConfig = ZenohConfig()
    sim: SimConfig = SimConfig()
    detector: DetectorConfig = DetectorConfig()
    find: FindConfig = FindConfig()
    servo: ServoConfig = ServoConfig()
    vs_learning: VsLearningConfig = VsLearningConfig()
    depth: DepthConfig = DepthConfig()
    grasp: GraspConfig = GraspConfig()
    tfod: TfodConfig = TfodConfig()
    annotation: AnnotationConfig = AnnotationConfig()
    place: PlaceConfig = PlaceConfig()
    mission: MissionConfig = MissionConfig()
    run_log: RunLogConfig = RunLogConfig()

    @model_validator(mode="after")
    def _depth_method_fits_camera(self) -> Config:
        if self.depth.method != "box_ls":
            try:
                check_camera(self.robot.hand_camera)
            except ValueError as exc:
                raise ValueError(f"depth.method: {exc}") from None
        return self


def load_config(path: str | Path | None = None, overrides: list[str] | None = None) -> Config:
    """Read and validate a config file (default: the project's config.yaml); `overrides` are
    'dotted.field=value' strings. Raises ConfigError naming the file, the field and the reason."""
    return load_sections(Config, Path(path) if path else DEFAULT_CONFIG, overrides)
