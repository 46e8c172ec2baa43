"""The tasks' config sections: `find`, `depth`, `grasp` and `place`.

Read by the leaves of the behaviour tree (each leaf reads its own section of the mission config);
the servo sections belong to the servo model (models/config.py).
"""
from __future__ import annotations

import math
from typing import Literal

from pydantic import Field

from drivers.config import Section


class FindConfig(Section):
    n_poses: int = Field(8, ge=1)
    sentry_period_s: float = Field(10.0, gt=0)
    pose: str = "find_floor"                           # named pose of the first sweep image
    yaw_step_rad: float = Field(math.pi / 4, gt=0)     # base turn between sweep images (8 x 45 deg = all around)
    home_tolerance_m: float = Field(0.05, gt=0)        # pose 0 drives back to the first base position beyond this
    home_back_off_m: float = Field(0.2, ge=0)          # blocked on the way back: step back this far first (0 = off)
    camera: Literal["hand", "head"] = "hand"           # head: the head RGB-D sweep and map (behaviours/head_find.py)
    head_poses: tuple[tuple[float, float], ...] = ((0.0, -0.7), (0.9, -0.6), (-0.9, -0.6), (1.7, -0.5), (-1.8, -0.5))
    head_arm_pose: str = "go"                          # named arm pose out of the head camera's view
    merge_radius_m: float = Field(0.15, gt=0)          # a sighting this near a mapped one of its label is that one
    approach_height_m: float = Field(0.45, gt=0)       # GoToMapped: the hand camera this far above the mapped point
    targets: tuple[str, ...] = ()                      # the classes Find looks for (empty: all the detector knows)
    # tidy-up: places beside the first (m: x forward, y left, in its frame) Find sweeps from in turn when the
    # scene is clear from where it stands but for learned objects not tidied (empty: the first place only)
    vantages_m: tuple[tuple[float, float], ...] = ((0.0, 0.45), (0.0, -0.45))


class DepthConfig(Section):
    stop_m: float = Field(0.2, gt=0)
    aggregate_every_m: float = Field(0.05, gt=0)
    speed_m_s: float = Field(0.08, gt=0)
    max_missing: int = Field(3, ge=1)                  # failure F: the detection is gone this many frames in a row
    max_travel_m: float = Field(1.0, gt=0)             # give up (no example) after advancing this far
    min_estimates: int = Field(3, ge=1)                # done only with estimates from this many 0.05 m steps
    min_travel_m: float = Field(0.15, ge=0)            # ... and only after advancing this far
    min_growth_fraction: float = Field(0.5, ge=0, le=1)   # ... and once the boxes grew this share of what the
                                                       # estimate implies (0 = off; models/depth.py growth_supports)
    settle_m: float = Field(0.03, ge=0)                # ... and once the estimate moved less than this over the last
                                                       # aggregate_every_m of approach (0 = off; depth.py settled)
    unsettled_stop_m: float = Field(0.13, ge=0)        # ... or, settled or not, once both box sizes say within this
    grasp_estimate: Literal["median", "final"] = "final"   # median of the 5 cm estimates (paper) | Box_LS on all
    method: Literal["box_ls", "fits", "hybrid"] = "box_ls"   # the estimator (models/depth_methods.py)


class GraspConfig(Section):
    above_m: float = Field(0.16, gt=0)
    rotate_rad: float = Field(math.pi / 2, gt=0, le=math.pi)
    lift_m: float = Field(0.2, gt=0)
    rotate_steps: int = Field(6, ge=1)                 # views while rotating through rotate_rad
    rotate_speed_rad_s: float = Field(0.4, gt=0)       # the camera turns through rotate_rad at this speed, not stopping
    max_missing: int = Field(3, ge=1)                  # failure F: the detection is gone this many frames in a row
    rotate_max_gap_rad: float = Field(math.pi / 6, gt=0)   # failure F while rotating: not detected over this much turn
    held_min_opening_m: float = Field(0.005, ge=0)     # after the lift, fingers further apart than this = held
    tip_below_top_m: float = Field(0.015, ge=0)       # lowered so the fingertips pass the estimated depth by this
    depth_error_px: float = Field(4.0, ge=0)          # ... plus the depth error this box size error makes
    reach_width_fraction: float = Field(0.5, ge=0, le=1)  # ... and at least this much of the closing width past it
    floor_clearance_m: float = Field(0.005, ge=0)     # ... but the fingertips stay this far above the floor (odom z 0)
    contact_tolerance_m: float = Field(0.002, gt=0)    # lowering that ends this much short stopped on contact
    contact_backoff_m: float = Field(0.005, ge=0)      # ... then the gripper backs off this far before closing,
    contact_clear_m: float = Field(0.02, gt=0)         # ... lifting this far clear of the contact first
    blocked_within_m: float = Field(0.005, ge=0)      # fingers that close less than this did not close: again turned
    descent_error_px: float = Field(6.0, ge=0)         # box size error the descent check allows (models/grasp.py)
    locate_top: bool = True                            # triangulate the box centre from the rotation views and move the
                                                       # gripper over it, lowered to its depth (models/grasp.py)
    locate_min_baseline_m: float = Field(0.03, gt=0)   # ... only from views this far apart across the line of sight,
    locate_max_rms_px: float = Field(4.0, gt=0)        # ... whose box centres reproject to one point within this,
    locate_max_rms_fraction: float = Field(0.04, ge=0)  # ... or within this share of the median box size if more,
    locate_max_rms_worst_out_px: float = Field(0.0, ge=0)  # ... or, leaving their worst view out, within this (0: off)
    locate_max_left_out: int = Field(3, ge=0)          # ... leaving out up to this many off views (at least 4 kept)
    locate_max_shift_m: float = Field(0.3, gt=0)       # ... and only when the fix moves the gripper less than this
    relocate_beyond_m: float = Field(0.05, gt=0)       # a top located this far below above_m: go over it, look again
    disagreeing_views_fail: bool = True                # rotation boxes that triangulate to no point: failure F (TFOD)
    close_reach_m: float = Field(0.012, ge=0)          # CloseAtDepth (VOSVS benchmark): fingertips this far past the
                                                       # estimated top when the gripper closes
    close_locate_top: bool = True                      # CloseAtDepth first makes Grasp's approach (turn, located top);
                                                       # off: it closes at Depth's estimate over Depth's box


class PlaceConfig(Section):
    variant: Literal["bin", "bin-by-colour", "moving-bin", "person"] = "bin"
    bin_prefix: str = "bin"                            # detector labels starting with this are bins
    person_label: str = "hands"
    tolerance_px: float = Field(10.0, gt=0)            # servo the bin under the gripper to this before release
    max_attempts: int = Field(3, ge=1)
    hidden_steps: int = Field(3, ge=1)                 # target gone this long by the gripper: hidden by the held object
    # a target box this share of its median rim box (seen away from the held object) shows it whole
    whole_box_share: float = Field(0.95, gt=0, le=1)
    release_above_rim_m: float = Field(0.08, ge=0)     # lower the fingertips to this above the target's rim, release
    min_baseline_m: float = Field(0.03, gt=0)          # sideways camera motion that triangulates the rim
    check_landing: bool = True                         # after a release into a bin, look: seen outside, not placed;
                                                       # a hold lost on the way placed only if seen in the bin
    min_bin_size_m: float = Field(0.3, ge=0)           # placement Find: a bin box spanning less on the floor is no bin
    bin_radius_m: float = Field(0.2, gt=0)             # head map: an object mapped this near a bin is in it (tidied)
    standoff_m: float = Field(0.55, ge=0)              # head map: the hand camera stops this far beside a target
