"""HSR-like robot description as data, its forward kinematics, hand-camera Jacobian and URDF.

The simulator loads the URDF written by `urdf()` and the drivers compute camera poses with
`camera_pose()` from the very same tables below, so the two can never disagree.

Frames
- `base_link`: on the floor under the base centre, x forward, y left, z up. Odometry gives
  base_link -> odom.
- Camera frames are optical (OpenCV): x right in the image, y down, z along the optical axis.
  `hand_camera_frame` is fixed on the palm beside the parallel gripper and looks along the
  gripper's approach axis; `head_rgbd_sensor_frame` is on the pan/tilt head.
- With arm_flex -1.85 and wrist_flex -1.29 (and arm_roll = wrist_roll = 0) the hand camera looks
  straight down (within 0.1 deg), image up = robot forward, image right = robot right;
  arm_lift then sets the height.

Joint conventions follow the HSR: arm_flex/wrist_flex/head_tilt turn about -y (negative flexes
the arm forward and down / tilts the head down), arm_lift is prismatic 0-0.69 m and raises the
torso (head) by half as much (torso_lift_joint mimics it, as on the HSR).

Gripper: hand_motor_joint is the HSR's single gripper motor in radians; here the finger
separation is linear in it: 0 rad = closed, 1.2 rad = fully open (0.135 m). See
`gripper_opening_m` and `hand_motor_position`.

Jacobian columns (`JACOBIAN_DOFS`): base_x, base_y, base_yaw are the omni base's velocities in
its own frame (what geometry_msgs/Twist on the base command carries: vx, vy, wz), followed by
the five arm joints. Rows: the camera twist (vx, vy, vz, wx, wy, wz) in the camera frame.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Literal
from xml.sax.saxutils import quoteattr

import numpy as np

from drivers.atomic_file import write_text_atomic

CameraName = Literal["hand", "head"]

# ---------------------------------------------------------------------------------------------
# description tables
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Shape:
    """One visual+collision primitive of a link (box size = full extents; cylinder along z)."""

    kind: Literal["box", "cylinder", "sphere"]
    size: tuple[float, ...]              # box (x, y, z); cylinder (radius, length); sphere (radius,)
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rgba: tuple[float, float, float, float] = (0.8, 0.8, 0.8, 1.0)
    collide: bool = True


@dataclass(frozen=True)
class Link:
    name: str
    mass: float = 0.0
    shapes: tuple[Shape, ...] = ()
    friction: float | None = None        # lateral friction override (fingertips)


@dataclass(frozen=True)
class Joint:
    name: str
    kind: Literal["revolute", "prismatic", "fixed"]
    parent: str
    child: str
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    lower: float = 0.0
    upper: float = 0.0
    velocity: float = 0.0                # limit, rad/s or m/s
    effort: float = 0.0                  # limit, Nm or N
    mimic: tuple[str, float] | None = None   # (driving joint, multiplier)


_WHITE = (0.92, 0.92, 0.92, 1.0)
_DARK = (0.15, 0.15, 0.17, 1.0)
_GREY = (0.55, 0.56, 0.6, 1.0)
_BLUE = (0.2, 0.3, 0.6, 1.0)

ARM_LIFT_Z = 0.30          # arm_lift_joint height above the floor at arm_lift = 0
ARM_LENGTH = 0.345         # arm_flex -> wrist_flex
WRIST_TO_ROLL = 0.06       # wrist_flex -> wrist_roll
ROLL_TO_PALM = 0.08        # wrist_roll -> palm
FINGER_LENGTH = 0.07       # palm -> fingertip along the approach axis
FINGER_WIDTH = 0.022       # finger extent across the closing direction (palm x)
FINGER_THICK = 0.012       # finger pad thickness along the closing direction (palm y)
HAND_CAMERA_OFFSET = 0.06   # camera beside the gripper: +x of the palm
HAND_CAMERA_BACK = 0.03     # and this far behind the palm plane (fingertips in view, finger roots not)
GRASP_DEPTH = 0.045        # grasp centre: this far from the palm along the approach axis

MAX_OPENING_M = 0.135
HAND_MOTOR_OPEN_RAD = 1.2

LINKS: tuple[Link, ...] = (
    Link("base_link", 50.0, (
        Shape("cylinder", (0.215, 0.30), (0.0, 0.0, 0.15), rgba=_WHITE),
        Shape("box", (0.16, 0.16, 0.50), (-0.05, 0.0, 0.55), rgba=_DARK),      # torso column
    )),
    Link("torso_lift_link", 3.0, (Shape("box", (0.14, 0.14, 0.25), (-0.05, 0.0, -0.05), rgba=_WHITE),)),
    Link("head_pan_link", 0.5, (Shape("cylinder", (0.04, 0.05), (0.0, 0.0, 0.06), rgba=_DARK),)),
    Link("head_tilt_link", 1.0, (Shape("box", (0.12, 0.22, 0.12), (0.0, 0.0, 0.10), rgba=_WHITE),)),
    Link("head_rgbd_sensor_frame"),
    Link("arm_lift_link", 2.0, (Shape("box", (0.10, 0.08, 0.10), (0.10, 0.078, 0.0), rgba=_WHITE),)),
    Link("arm_flex_link", 1.5, (Shape("box", (0.07, 0.07, ARM_LENGTH), (0.0, 0.0, ARM_LENGTH / 2), rgba=_WHITE),)),
    Link("arm_roll_link", 0.5, (Shape("cylinder", (0.035, 0.04), (0.0, 0.0, -0.02), rgba=_GREY),)),
    Link("wrist_flex_link", 0.5, (Shape("cylinder", (0.03, 0.06), (0.0, 0.0, WRIST_TO_ROLL / 2), rgba=_GREY),)),
    Link("wrist_roll_link", 0.4, (Shape("box", (0.04, 0.08, ROLL_TO_PALM), (0.0, 0.0, ROLL_TO_PALM / 2), rgba=_DARK),)),
    Link("hand_palm_link", 0.3, (Shape("box", (0.04, 0.16, 0.012), (0.0, 0.0, -0.006), rgba=_BLUE),
                                 Shape("box", (0.03, 0.03, 0.02), (HAND_CAMERA_OFFSET, 0.0, -HAND_CAMERA_BACK - 0.015),
                                       rgba=_DARK, collide=False))),
    Link("hand_l_finger_link", 0.05, (Shape("box", (FINGER_WIDTH, FINGER_THICK, FINGER_LENGTH),
                                            (0.0, FINGER_THICK / 2, FINGER_LENGTH / 2), rgba=_DARK),), friction=1.5),
    Link("hand_r_finger_link", 0.05, (Shape("box", (FINGER_WIDTH, FINGER_THICK, FINGER_LENGTH),
                                            (0.0, -FINGER_THICK / 2, FINGER_LENGTH / 2), rgba=_DARK),), friction=1.5),
    Link("hand_camera_frame"),
    Link("hand_grasp_frame"),
)

_OPTICAL_FROM_FORWARD_X = (-math.pi / 2, 0.0, -math.pi / 2)   # z_cam = +x, x_cam = -y, y_cam = -z

JOINTS: tuple[Joint, ...] = (
    Joint("arm_lift_joint", "prismatic", "base_link", "arm_lift_link", (0.0, 0.0, ARM_LIFT_Z),
          axis=(0, 0, 1), lower=0.0, upper=0.69, velocity=0.15, effort=1000.0),
    Joint("arm_flex_joint", "revolute", "arm_lift_link", "arm_flex_link", (0.141, 0.078, 0.0),
          axis=(0, -1, 0), lower=-2.62, upper=0.0, velocity=1.2, effort=200.0),
    Joint("arm_roll_joint", "revolute", "arm_flex_link", "arm_roll_link", (0.005, 0.0, ARM_LENGTH),
          axis=(0, 0, 1), lower=-2.09, upper=3.84, velocity=1.5, effort=50.0),
    Joint("wrist_flex_joint", "revolute", "arm_roll_link", "wrist_flex_link", (0.0, 0.0, 0.0),
          axis=(0, -1, 0), lower=-1.92, upper=1.22, velocity=1.5, effort=50.0),
    Joint("wrist_roll_joint", "revolute", "wrist_flex_link", "wrist_roll_link", (0.0, 0.0, WRIST_TO_ROLL),
          axis=(0, 0, 1), lower=-1.92, upper=3.67, velocity=1.5, effort=50.0),
    Joint("hand_palm_joint", "fixed", "wrist_roll_link", "hand_palm_link", (0.0, 0.0, ROLL_TO_PALM)),
    Joint("hand_l_finger_joint", "prismatic", "hand_palm_link", "hand_l_finger_link", (0.0, 0.0, 0.0),
          axis=(0, 1, 0), lower=0.0, upper=MAX_OPENING_M / 2, velocity=0.1, effort=100.0),
    Joint("hand_r_finger_joint", "prismatic", "hand_palm_link", "hand_r_finger_link", (0.0, 0.0, 0.0),
          axis=(0, -1, 0), lower=0.0, upper=MAX_OPENING_M / 2, velocity=0.1, effort=100.0),
    Joint("hand_camera_joint", "fixed", "hand_palm_link", "hand_camera_frame",
          (HAND_CAMERA_OFFSET, 0.0, -HAND_CAMERA_BACK),
          rpy=(0.0, 0.0, -math.pi / 2)),
    Joint("hand_grasp_joint", "fixed", "hand_palm_link", "hand_grasp_frame", (0.0, 0.0, GRASP_DEPTH)),
    Joint("torso_lift_joint", "prismatic", "base_link", "torso_lift_link", (0.0, 0.0, 0.752),
          axis=(0, 0, 1), lower=0.0, upper=0.345, velocity=0.075, effort=1000.0, mimic=("arm_lift_joint", 0.5)),
    Joint("head_pan_joint", "revolute", "torso_lift_link", "head_pan_link", (0.0, 0.0, 0.0),
          axis=(0, 0, 1), lower=-3.84, upper=1.75, velocity=1.0, effort=20.0),
    Joint("head_tilt_joint", "revolute", "head_pan_link", "head_tilt_link", (0.02, 0.0, 0.1),
          axis=(0, -1, 0), lower=-1.57, upper=0.52, velocity=1.0, effort=20.0),
    Joint("head_rgbd_sensor_joint", "fixed", "head_tilt_link", "head_rgbd_sensor_frame", (0.07, 0.0, 0.12),
          rpy=_OPTICAL_FROM_FORWARD_X),
)

ARM_JOINTS = ("arm_lift_joint", "arm_flex_joint", "arm_roll_joint", "wrist_flex_joint", "wrist_roll_joint")
HEAD_JOINTS = ("head_pan_joint", "head_tilt_joint")
FINGER_JOINTS = ("hand_l_finger_joint", "hand_r_finger_joint")
# what joint_states carries (the HSR's names; the fingers are reported through hand_motor_joint)
REPORTED_JOINTS = ARM_JOINTS + HEAD_JOINTS + ("hand_motor_joint",)
BASE_DOFS = ("base_x", "base_y", "base_yaw")
JACOBIAN_DOFS = BASE_DOFS + ARM_JOINTS


@dataclass(frozen=True)
class BaseLimits:
    """Omni base velocity limits (base frame)."""

    linear_m_s: float = 0.3
    angular_rad_s: float = 1.0


BASE_LIMITS = BaseLimits()

CAMERA_LINKS: dict[str, str] = {"hand": "hand_camera_frame", "head": "head_rgbd_sensor_frame"}

JOINT_BY_NAME: dict[str, Joint] = {j.name: j for j in JOINTS}
_JOINT_BY_CHILD: dict[str, Joint] = {j.child: j for j in JOINTS}
LINK_BY_NAME: dict[str, Link] = {link.name: link for link in LINKS}

# ---------------------------------------------------------------------------------------------
# named poses (joint targets; the base is not part of a named pose)
# ---------------------------------------------------------------------------------------------

LOOK_DOWN = {"arm_flex_joint": -1.85, "arm_roll_joint": 0.0, "wrist_flex_joint": -1.29, "wrist_roll_joint": 0.0}

NAMED_POSES: dict[str, dict[str, float]] = {
    # arm up, hand forward: the HSR's travelling pose
    "go": {"arm_lift_joint": 0.0, "arm_flex_joint": 0.0, "arm_roll_joint": -math.pi / 2,
           "wrist_flex_joint": -math.pi / 2, "wrist_roll_joint": 0.0, "head_pan_joint": 0.0, "head_tilt_joint": 0.0},
    "neutral": {"arm_lift_joint": 0.0, "arm_flex_joint": 0.0, "arm_roll_joint": 0.0,
                "wrist_flex_joint": 0.0, "wrist_roll_joint": 0.0, "head_pan_joint": 0.0, "head_tilt_joint": 0.0},
    # hand camera looking straight down from about 0.75 m: the Find pose for objects on the floor
    "find_floor": {"arm_lift_joint": 0.69, **LOOK_DOWN, "head_pan_joint": 0.0, "head_tilt_joint": -0.6},
    # hand camera straight down from about 0.45 m: closer view before servoing / grasping
    "grasp_view": {"arm_lift_joint": 0.38, **LOOK_DOWN, "head_pan_joint": 0.0, "head_tilt_joint": -0.6},
    # holding an object: hand forward and up, clear of the floor and the base
    "carry": {"arm_lift_joint": 0.15, "arm_flex_joint": 0.0, "arm_roll_joint": 0.0,
              "wrist_flex_joint": -math.pi / 2, "wrist_roll_joint": 0.0, "head_pan_joint": 0.0,
              "head_tilt_joint": -0.3},
    # hand over a bin in front of the robot, looking down
    "place": {"arm_lift_joint": 0.5, **LOOK_DOWN, "head_pan_joint": 0.0, "head_tilt_joint": -0.6},
}

# ---------------------------------------------------------------------------------------------
# transforms
# ---------------------------------------------------------------------------------------------


def rpy_matrix(rpy) -> np.ndarray:
    """URDF fixed-axis roll-pitch-yaw: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def axis_angle_matrix(axis, angle: float) -> np.ndarray:
    """Rodrigues' rotation about a unit axis."""
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * (k @ k)


def transform(rotation: np.ndarray | None = None, translation=(0.0, 0.0, 0.0)) -> np.ndarray:
    t = np.eye(4)
    if rotation is not None:
        t[:3, :3] = rotation
    t[:3, 3] = translation
    return t


def base_pose_matrix(x: float, y: float, yaw: float) -> np.ndarray:
    """base_link -> odom for a planar base pose."""
    return transform(axis_angle_matrix((0, 0, 1), yaw), (x, y, 0.0))


def joint_origin(joint: Joint) -> np.ndarray:
    return transform(rpy_matrix(joint.rpy), joint.xyz)


def joint_motion(joint: Joint, q: float) -> np.ndarray:
    """The joint's own motion (after its origin) at position q."""
    if joint.kind == "revolute":
        return transform(axis_angle_matrix(joint.axis, q))
    if joint.kind == "prismatic":
        return transform(None, q * np.asarray(joint.axis, dtype=float))
    return np.eye(4)


def joint_value(joint: Joint, positions: dict[str, float]) -> float:
    """The position of a joint, following mimic joints to their driver."""
    if joint.kind == "fixed":
        return 0.0
    if joint.mimic is not None:
        driver, ratio = joint.mimic
        return ratio * _position(positions, driver)
    if joint.name in FINGER_JOINTS and joint.name not in positions:   # the HSR reports the motor only
        return gripper_opening_m(float(positions.get("hand_motor_joint", HAND_MOTOR_OPEN_RAD))) / 2
    return _position(positions, joint.name)


def _position(positions: dict[str, float], name: str) -> float:
    try:
        return float(positions[name])
    except KeyError:
        raise KeyError(f"joint position missing: {name!r} (have {sorted(positions)})") from None


def chain(link: str) -> list[Joint]:
    """Joints from base_link down to `link`, in order."""
    if link != "base_link" and link not in _JOINT_BY_CHILD:
        raise ValueError(f"unknown link {link!r}; known: {sorted(LINK_BY_NAME)}")
    joints: list[Joint] = []
    while link != "base_link":
        joint = _JOINT_BY_CHILD[link]
        joints.append(joint)
        link = joint.parent
    return joints[::-1]


def link_pose(link: str, joint_positions: dict[str, float], base_pose: np.ndarray | None = None) -> np.ndarray:
    """4x4 pose of `link` in odom (or in base_link when base_pose is None)."""
    t = np.eye(4) if base_pose is None else np.asarray(base_pose, dtype=float).copy()
    if t.shape != (4, 4):
        raise ValueError(f"base_pose must be 4x4, got shape {t.shape}")
    for joint in chain(link):
        t = t @ joint_origin(joint) @ joint_motion(joint, joint_value(joint, joint_positions))
    return t


def _camera_link(camera: str) -> str:
    try:
        return CAMERA_LINKS[camera]
    except KeyError:
        raise ValueError(f"unknown camera {camera!r}; use one of {sorted(CAMERA_LINKS)}") from None


def camera_pose(joint_positions: dict[str, float], base_pose: np.ndarray, camera: CameraName = "hand") -> np.ndarray:
    """Camera optical frame (x right, y down, z forward) -> odom, from joints and odometry."""
    return link_pose(_camera_link(camera), joint_positions, base_pose)


def fingertips(joint_positions: dict[str, float], base_pose: np.ndarray) -> np.ndarray:
    """World (odom) position of the fingertips: the palm plus the finger length along its z (the approach)."""
    palm = link_pose("hand_palm_link", joint_positions, base_pose)
    return palm[:3, 3] + palm[:3, 2] * FINGER_LENGTH


def jacobian(joint_positions: dict[str, float], camera: CameraName = "hand") -> np.ndarray:
    """6x8 Jacobian of the camera twist (v, w in the camera frame) w.r.t. `JACOBIAN_DOFS`.

    Base columns are the omni base's own-frame velocities (vx, vy, wz). Exact (geometric),
    independent of where the base is in odom.
    """
    link = _camera_link(camera)
    cam = link_pose(link, joint_positions)
    c = cam[:3, 3]
    r_t = cam[:3, :3].T
    cols = {name: np.zeros(6) for name in JACOBIAN_DOFS}
    cols["base_x"][:3] = (1.0, 0.0, 0.0)
    cols["base_y"][:3] = (0.0, 1.0, 0.0)
    z = np.array([0.0, 0.0, 1.0])
    cols["base_yaw"][:3] = np.cross(z, c)
    cols["base_yaw"][3:] = z
    t = np.eye(4)
    for joint in chain(link):
        t = t @ joint_origin(joint)
        if joint.kind != "fixed":
            driver, ratio = joint.mimic if joint.mimic else (joint.name, 1.0)
            axis_w = t[:3, :3] @ np.asarray(joint.axis, dtype=float)
            if driver in cols:
                if joint.kind == "revolute":
                    cols[driver][:3] += ratio * np.cross(axis_w, c - t[:3, 3])
                    cols[driver][3:] += ratio * axis_w
                else:
                    cols[driver][:3] += ratio * axis_w
        t = t @ joint_motion(joint, joint_value(joint, joint_positions))
    jac = np.stack([cols[name] for name in JACOBIAN_DOFS], axis=1)
    jac[:3] = r_t @ jac[:3]
    jac[3:] = r_t @ jac[3:]
    return jac


def joint_limits(name: str) -> tuple[float, float]:
    """(lower, upper) position limits of a joint (hand_motor_joint: radians, closed..open)."""
    if name == "hand_motor_joint":
        return 0.0, HAND_MOTOR_OPEN_RAD
    joint = JOINT_BY_NAME.get(name)
    if joint is None or joint.kind == "fixed":
        raise ValueError(f"unknown joint {name!r}")
    return joint.lower, joint.upper


def velocity_limit(name: str) -> float:
    if name in ("base_x", "base_y"):
        return BASE_LIMITS.linear_m_s
    if name == "base_yaw":
        return BASE_LIMITS.angular_rad_s
    if name == "hand_motor_joint":
        return 2.0
    joint = JOINT_BY_NAME.get(name)
    if joint is None or joint.kind == "fixed":
        raise ValueError(f"unknown joint {name!r}")
    return joint.velocity


def gripper_opening_m(hand_motor_rad: float) -> float:
    """Finger separation (m) for a hand_motor_joint position (rad)."""
    return MAX_OPENING_M * min(max(hand_motor_rad / HAND_MOTOR_OPEN_RAD, 0.0), 1.0)


def hand_motor_position(opening_m: float) -> float:
    """hand_motor_joint position (rad) for a finger separation (m)."""
    return HAND_MOTOR_OPEN_RAD * min(max(opening_m / MAX_OPENING_M, 0.0), 1.0)


def pose_joints(name: str) -> dict[str, float]:
    """A copy of a named pose; ValueError naming the known ones."""
    try:
        return dict(NAMED_POSES[name])
    except KeyError:
        raise ValueError(f"unknown pose {name!r}; known: {sorted(NAMED_POSES)}") from None


# ---------------------------------------------------------------------------------------------
# URDF
# ---------------------------------------------------------------------------------------------


def _fmt(values) -> str:
    return " ".join(f"{v:.6g}" for v in values)


def _geometry(shape: Shape) -> str:
    if shape.kind == "box":
        return f'<box size="{_fmt(shape.size)}"/>'
    if shape.kind == "cylinder":
        return f'<cylinder radius="{shape.size[0]:.6g}" length="{shape.size[1]:.6g}"/>'
    return f'<sphere radius="{shape.size[0]:.6g}"/>'


def _inertia(link: Link) -> str:
    m = max(link.mass, 0.0)
    if m == 0.0:
        return ('<inertial><origin xyz="0 0 0"/><mass value="0"/>'
                '<inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>')
    if link.shapes and link.shapes[0].kind == "box":
        sx, sy, sz = link.shapes[0].size
    elif link.shapes:
        r = link.shapes[0].size[0]
        sx = sy = sz = 2 * r
    else:
        sx = sy = sz = 0.05
    ixx, iyy, izz = m * (sy**2 + sz**2) / 12, m * (sx**2 + sz**2) / 12, m * (sx**2 + sy**2) / 12
    com = link.shapes[0].xyz if link.shapes else (0.0, 0.0, 0.0)
    return (f'<inertial><origin xyz="{_fmt(com)}"/><mass value="{m:.6g}"/>'
            f'<inertia ixx="{ixx:.6g}" ixy="0" ixz="0" iyy="{iyy:.6g}" iyz="0" izz="{izz:.6g}"/></inertial>')


def _link_xml(link: Link) -> str:
    parts = [f"  <link name={quoteattr(link.name)}>", "    " + _inertia(link)]
    if link.friction is not None:
        parts.append(f'    <contact><lateral_friction value="{link.friction:.6g}"/>'
                     '<spinning_friction value="0.01"/><rolling_friction value="0.001"/></contact>')
    for i, s in enumerate(link.shapes):
        origin = f'<origin xyz="{_fmt(s.xyz)}" rpy="{_fmt(s.rpy)}"/>'
        parts.append(f'    <visual>{origin}<geometry>{_geometry(s)}</geometry>'
                     f'<material name="{link.name}_{i}"><color rgba="{_fmt(s.rgba)}"/></material></visual>')
        if s.collide:
            parts.append(f"    <collision>{origin}<geometry>{_geometry(s)}</geometry></collision>")
    parts.append("  </link>")
    return "\n".join(parts)


def _joint_xml(j: Joint) -> str:
    lines = [f'  <joint name={quoteattr(j.name)} type="{j.kind}">',
             f'    <parent link={quoteattr(j.parent)}/><child link={quoteattr(j.child)}/>',
             f'    <origin xyz="{_fmt(j.xyz)}" rpy="{_fmt(j.rpy)}"/>']
    if j.kind != "fixed":
        lines.append(f'    <axis xyz="{_fmt(j.axis)}"/>')
        lines.append(f'    <limit lower="{j.lower:.6g}" upper="{j.upper:.6g}" '
                     f'velocity="{j.velocity:.6g}" effort="{j.effort:.6g}"/>')
        if j.mimic:
            lines.append(f'    <mimic joint={quoteattr(j.mimic[0])} multiplier="{j.mimic[1]:.6g}"/>')
    lines.append("  </joint>")
    return "\n".join(lines)


VIRTUAL_BASE_JOINTS = ("base_x_joint", "base_y_joint", "base_yaw_joint")


def urdf(virtual_base: bool = True) -> str:
    """The robot's URDF. With `virtual_base` the omni base hangs off a fixed `odom` link by
    prismatic x, prismatic y and revolute yaw joints (how the simulator drives it)."""
    parts = ['<?xml version="1.0"?>', '<robot name="hsr_like">']
    if virtual_base:
        big = 1e4
        for name in ("odom", "base_x_link", "base_y_link"):
            parts.append(_link_xml(Link(name, 0.0 if name == "odom" else 1.0)))
        for j in (Joint("base_x_joint", "prismatic", "odom", "base_x_link", axis=(1, 0, 0),
                        lower=-big, upper=big, velocity=BASE_LIMITS.linear_m_s, effort=big),
                  Joint("base_y_joint", "prismatic", "base_x_link", "base_y_link", axis=(0, 1, 0),
                        lower=-big, upper=big, velocity=BASE_LIMITS.linear_m_s, effort=big),
                  Joint("base_yaw_joint", "revolute", "base_y_link", "base_link", axis=(0, 0, 1),
                        lower=-big, upper=big, velocity=BASE_LIMITS.angular_rad_s, effort=big)):
            parts.append(_joint_xml(j))
    parts.extend(_link_xml(link) for link in LINKS)
    parts.extend(_joint_xml(j) for j in JOINTS)
    parts.append("</robot>")
    return "\n".join(parts) + "\n"


def write_urdf(path: str | os.PathLike, virtual_base: bool = True) -> str:
    """Write `urdf()` atomically to `path`; returns the path."""
    return os.fspath(write_text_atomic(path, urdf(virtual_base)))
