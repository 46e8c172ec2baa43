"""The one validated config.yaml schema, composed of the sections each part owns.

| section | owner | model |
|---|---|---|
| robot, zenoh | drivers/config.py | RobotConfig, ZenohConfig |
| sim | sim_driver/config.py | SimConfig |
| detector, servo, vs_learning | models/config.py | DetectorConfig, ServoConfig, VsLearningConfig |
| find, depth, grasp, place | behaviours/config.py | FindConfig, DepthConfig, GraspConfig, PlaceConfig |
| tfod, annotation, mission | here | TfodConfig, AnnotationConfig, MissionConfig |

`load_config` turns any validation problem into a `ConfigError` that names the file, the dotted
field and the reason, so a bad value stops the program with a readable line.
"""
from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, model_validator

from behaviours.config import DepthConfig, FindConfig, GraspConfig, PlaceConfig
from drivers.config import ConfigError, RobotConfig, Section, ZenohConfig, load_sections
from models.config import DetectorConfig, ServoConfig, VsLearningConfig
from models.depth_methods import check_camera
from sim_driver.config import SimConfig

__all__ = ["DEFAULT_CONFIG", "Config", "ConfigError", "load_config"]

DEFAULT_CONFIG = Path(__file__).resolve().parent.parent / "config.yaml"


class MissionConfig(Section):
    max_attempts: int = Field(3, ge=1)                 # passes in a row without a TFOD update before skipping an object
    max_passes_per_object: int = Field(12, ge=1)
    max_errors_in_row: int = Field(5, ge=1)           # passes in a row failed on a robot error end the mission
    lplus_file: str = "runs/lplus.npy"                 # learned L+ (6x2); learned once, reused by later missions
    swap_file: str = "runs/swap_place.json"            # `clickbot swap` writes here too; the runner watches it
    oracle_min_visible: float = Field(0.3, ge=0, le=1) # the sim oracle boxes objects at least this visible
    # the simulator a mission starts: realtime, like the robot; stepped: the same run however busy the machine
    sim_mode: Literal["lockstep", "realtime", "stepped"] = "realtime"
    fit_recipe: Literal["full", "fast"] = "full"       # detector recipe per TFOD update; fast = CI-sized missions
    sim_keep_targets: int = Field(0, ge=0)             # sim only: keep this many task objects (0 = all), for CI
    sim_keep_labels: list[str] = []                    # sim only: keep just these task objects (focused runs)
    detector: Literal["learned", "oracle"] = "learned"  # oracle: sim ground-truth boxes (benchmark ablation only)


class TfodConfig(Section):
    store_dir: str = "runs/tfod"
    seconds_per_box: float = Field(7.0, ge=0)
    images_per_update: int = Field(1, ge=1)
    add_negatives: bool = True


class AnnotationConfig(Section):
    host: str = "127.0.0.1"
    port: int = Field(8765, ge=1, le=65535)
    token: str = ""
    allow_new_classes: bool = True     # the page may add a class by typing its name (TFOD meets new objects)

    @model_validator(mode="after")
    def _token_when_exposed(self) -> AnnotationConfig:
        if self.host not in ("127.0.0.1", "localhost", "::1") and not self.token:
            raise ValueError("token: required when host is not loopback")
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
