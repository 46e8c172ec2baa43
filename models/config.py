"""The models' config sections: `detector` (confidence cuts, fit recipe, zoomed second look), `servo`
(features, failure criteria, tolerances) and `vs_learning` (learning L+)."""
from __future__ import annotations

from pydantic import Field, model_validator

from drivers.config import Section


class DetectorConfig(Section):
    confidence: float = Field(0.9, ge=0, le=1)
    track_confidence: float = Field(0.35, ge=0, le=1)   # a tracked target is kept on weaker boxes near its last one
    checkpoint_dir: str = "runs/checkpoints"
    iterations: int = Field(600, gt=0)       # box-classifier steps on cached RoI features (paper: 1,000 full-model)
    seed: int = 0
    samples: int = Field(128, gt=0)          # augmented training images per update (one frozen-backbone pass each)
    rpn_iterations: int = Field(300, gt=0)   # proposal-net steps per update on the cached feature maps
    recent_images: int = Field(4, ge=1)      # the store's newest images are each drawn at least recent_views
    recent_views: int = Field(16, ge=0)      # times per update, however big the store (0 = uniform draw)
    fit_threads: int = Field(2, ge=1)        # CPU threads of an update (the robot waits, the still sim renders nothing)
    input_long: int = Field(640, ge=64)      # long image side fed to the network (640 = the hand camera's full size)
    zoom: float = Field(2.0, ge=1)           # a tracked target smaller than zoom_below_px that the full frame
    zoom_below_px: float = Field(40.0, ge=0)  # missed is looked for on a 1/zoom crop around it (models/zoom.py)
    label_scope: bool = False                # fit each failure image on its task's objects only (app/annotators.py)

    @model_validator(mode="after")
    def _track_below_confidence(self) -> DetectorConfig:
        if self.track_confidence > self.confidence:
            raise ValueError(f"track_confidence: {self.track_confidence} is above confidence {self.confidence} "
                             "(it keeps a tracked target on weaker detections; equal to confidence turns that off)")
        return self


class ServoConfig(Section):
    discontinuity_px: float = Field(150.0, gt=0)
    max_missing: int = Field(20, ge=1)
    track_gate_px: float = Field(20.0, gt=0)   # weaker boxes count within max(this, half the last box) of s_{t-1}
    tolerance_depth_px: float = Field(10.0, gt=0)
    tolerance_grasp_px: float = Field(5.0, gt=0)
    s_star: tuple[float, float] = (320.5, 240.5)
    max_speed_m_s: float = Field(0.15, gt=0)           # camera speed cap of the servo law
    max_steps: int = Field(400, ge=1)
    stall_steps: int = Field(60, ge=1)                 # give up (no example) when ||e|| stops shrinking this long
    hold_when_missing: bool = True                     # no detection this step: s_{t-1} is kept, the camera waits
    lost_small_px: float = Field(20.0, ge=0)           # Servo: a target lost while its box was smaller than this
    lost_approach_m: float = Field(0.25, ge=0)         # ... is approached along the optical axis at most this far
    lost_floor_m: float = Field(0.35, gt=0)            # ... while the floor stays farther than this along the axis


class VsLearningConfig(Section):
    alpha: float = Field(0.5, gt=0, le=1)
    convergence: float = Field(1e-6, gt=0)
    step_m: float = Field(0.05, gt=0)
    max_updates: int = Field(32, ge=1)                 # a learning that has not converged stops here
    speed_m_s: float = Field(0.05, gt=0)               # camera speed of each learning motion
