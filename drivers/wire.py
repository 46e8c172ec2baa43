"""ROS 2 messages <-> numpy over the wire: CDR (rosbags) codecs for the HSR topics.

The simulator and a real HSR behind zenoh-bridge-ros2dds both put CDR-serialised ROS 2 messages
on zenoh, so one codec serves both. Decoding is strict: a payload that is not valid CDR, an image
whose data does not match width*height*channels, or an unknown encoding raises
`MalformedMessage` with a `kind` naming what was wrong, so the driver can drop and count it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from rosbags.typesys import Stores, get_typestore

TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)
_T = TYPESTORE.types
_Header = _T["std_msgs/msg/Header"]
_Time = _T["builtin_interfaces/msg/Time"]
_Duration = _T["builtin_interfaces/msg/Duration"]
_Image = _T["sensor_msgs/msg/Image"]
_JointState = _T["sensor_msgs/msg/JointState"]
_Odometry = _T["nav_msgs/msg/Odometry"]
_PoseWithCov = _T["geometry_msgs/msg/PoseWithCovariance"]
_TwistWithCov = _T["geometry_msgs/msg/TwistWithCovariance"]
_Pose = _T["geometry_msgs/msg/Pose"]
_Point = _T["geometry_msgs/msg/Point"]
_Quaternion = _T["geometry_msgs/msg/Quaternion"]
_Twist = _T["geometry_msgs/msg/Twist"]
_Vector3 = _T["geometry_msgs/msg/Vector3"]
_JointTrajectory = _T["trajectory_msgs/msg/JointTrajectory"]
_JointTrajectoryPoint = _T["trajectory_msgs/msg/JointTrajectoryPoint"]
_Float64 = _T["std_msgs/msg/Float64"]

IMAGE = "sensor_msgs/msg/Image"
JOINT_STATE = "sensor_msgs/msg/JointState"
ODOMETRY = "nav_msgs/msg/Odometry"
TWIST = "geometry_msgs/msg/Twist"
JOINT_TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
FLOAT64 = "std_msgs/msg/Float64"

# encoding -> (numpy dtype, channels)
IMAGE_ENCODINGS: dict[str, tuple[np.dtype, int]] = {
    "rgb8": (np.dtype(np.uint8), 3),
    "bgr8": (np.dtype(np.uint8), 3),
    "mono8": (np.dtype(np.uint8), 1),
    "32FC1": (np.dtype(np.float32), 1),
    "16UC1": (np.dtype(np.uint16), 1),
}


class MalformedMessage(ValueError):
    """A payload that cannot be decoded; `kind` says why (cdr, encoding, size, type, field, stamp)."""

    def __init__(self, kind: str, detail: str):
        super().__init__(f"malformed message ({kind}): {detail}")
        self.kind = kind
        self.detail = detail


# -- helpers ---------------------------------------------------------------------------------
def stamp_msg(stamp: float):
    """builtin_interfaces/Time of a robot time in seconds (ValueError unless finite and >= 0)."""
    if not np.isfinite(stamp) or stamp < 0:
        raise ValueError(f"stamp must be a finite non-negative time in seconds, got {stamp!r}")
    sec = int(stamp)
    nanosec = int(round((stamp - sec) * 1e9))
    if nanosec >= 1_000_000_000:
        sec, nanosec = sec + 1, nanosec - 1_000_000_000
    return _Time(sec=sec, nanosec=nanosec)


def _header(stamp: float, frame_id: str = ""):
    return _Header(stamp=stamp_msg(stamp), frame_id=frame_id)


def _stamp_of(header) -> float:
    return _seconds(header.stamp, "header.stamp")


def _seconds(t, what: str) -> float:
    """A builtin_interfaces Time or Duration as seconds; MalformedMessage when it is not a valid time
    (nanoseconds outside 0..999999999, a stamp before 0)."""
    if not 0 <= t.nanosec < 1_000_000_000:
        raise MalformedMessage("stamp", f"{what}: nanosec {t.nanosec} outside 0..999999999")
    if t.sec < 0:
        raise MalformedMessage("stamp", f"{what}: negative time {t.sec} s")
    return t.sec + t.nanosec * 1e-9


def _all_finite(values, what: str) -> None:
    if not np.all(np.isfinite(values)):
        raise MalformedMessage("field", f"{what} not finite")


def _duration(seconds: float):
    sec = int(np.floor(seconds))
    return _Duration(sec=sec, nanosec=int(round((seconds - sec) * 1e9)) % 1_000_000_000)


def _deserialize(payload: bytes | bytearray | memoryview, msgtype: str):
    try:
        return TYPESTORE.deserialize_cdr(payload, msgtype)
    except Exception as exc:  # rosbags raises SerdeError, struct/Index errors on truncation
        raise MalformedMessage("cdr", f"{msgtype}: {exc}") from None


def _serialize(msg, msgtype: str) -> bytes:
    return bytes(TYPESTORE.serialize_cdr(msg, msgtype))


# -- sensor_msgs/Image -----------------------------------------------------------------------
@dataclass(frozen=True)
class ImageMsg:
    """A decoded image: rgb8/bgr8 come back as HxWx3 RGB, mono8/32FC1/16UC1 as HxW."""

    array: np.ndarray
    stamp: float
    encoding: str
    frame_id: str = ""


def encode_image(array: np.ndarray, stamp: float, encoding: str = "rgb8", frame_id: str = "") -> bytes:
    """Serialise an HxWx3 (rgb8/bgr8; given as RGB for both) or HxW array as sensor_msgs/Image."""
    if encoding not in IMAGE_ENCODINGS:
        raise ValueError(f"unknown image encoding {encoding!r}; known: {sorted(IMAGE_ENCODINGS)}")
    dtype, channels = IMAGE_ENCODINGS[encoding]
    array = np.asarray(array)
    expected_ndim = 3 if channels == 3 else 2
    if array.ndim != expected_ndim or (channels == 3 and array.shape[2] != 3):
        raise ValueError(f"{encoding} needs an array of shape {'HxWx3' if channels == 3 else 'HxW'}, "
                         f"got {array.shape}")
    if array.dtype != dtype:
        raise ValueError(f"{encoding} needs dtype {dtype}, got {array.dtype}")
    if encoding == "bgr8":
        array = array[:, :, ::-1]
    array = np.ascontiguousarray(array)
    height, width = array.shape[:2]
    msg = _Image(header=_header(stamp, frame_id), height=height, width=width, encoding=encoding,
                 is_bigendian=0, step=width * channels * dtype.itemsize,
                 data=array.reshape(-1).view(np.uint8))
    return _serialize(msg, IMAGE)


def decode_image(payload: bytes | bytearray | memoryview) -> ImageMsg:
    """Parse sensor_msgs/Image; raises MalformedMessage (cdr | encoding | size)."""
    msg = _deserialize(payload, IMAGE)
    if msg.encoding not in IMAGE_ENCODINGS:
        raise MalformedMessage("encoding", f"unknown image encoding {msg.encoding!r}")
    dtype, channels = IMAGE_ENCODINGS[msg.encoding]
    row = msg.width * channels * dtype.itemsize
    if msg.width == 0 or msg.height == 0:
        raise MalformedMessage("size", f"empty image {msg.width}x{msg.height}")
    if msg.step < row:
        raise MalformedMessage("size", f"step {msg.step} < width*channels*bytes = {row}")
    if len(msg.data) != msg.step * msg.height:
        raise MalformedMessage("size", f"{len(msg.data)} data bytes for {msg.width}x{msg.height} "
                                       f"{msg.encoding} with step {msg.step} "
                                       f"(expected {msg.step * msg.height})")
    rows = np.asarray(msg.data).reshape(msg.height, msg.step)[:, :row]
    pixels = rows.view(dtype.newbyteorder(">") if msg.is_bigendian else dtype)
    if msg.is_bigendian and dtype.itemsize > 1:
        pixels = pixels.astype(dtype)
    if channels == 3:
        pixels = pixels.reshape(msg.height, msg.width, 3)
        if msg.encoding == "bgr8":
            pixels = pixels[:, :, ::-1]
    else:
        pixels = pixels.reshape(msg.height, msg.width)
    return ImageMsg(array=pixels, stamp=_stamp_of(msg.header), encoding=msg.encoding,
                    frame_id=msg.header.frame_id)


# -- sensor_msgs/JointState ------------------------------------------------------------------
@dataclass(frozen=True)
class JointStateMsg:
    stamp: float
    position: dict[str, float]
    velocity: dict[str, float]
    effort: dict[str, float]


def encode_joint_state(stamp: float, position: dict[str, float], velocity: dict[str, float] | None = None,
                       effort: dict[str, float] | None = None) -> bytes:
    names = list(position)
    vel = np.array([(velocity or {}).get(n, 0.0) for n in names], float) if velocity is not None else np.zeros(0)
    eff = np.array([(effort or {}).get(n, 0.0) for n in names], float) if effort is not None else np.zeros(0)
    msg = _JointState(header=_header(stamp), name=names,
                      position=np.array([position[n] for n in names], float), velocity=vel, effort=eff)
    return _serialize(msg, JOINT_STATE)


def decode_joint_state(payload: bytes | bytearray | memoryview) -> JointStateMsg:
    """Parse sensor_msgs/JointState; velocity/effort may be empty (ROS convention) but not ragged."""
    msg = _deserialize(payload, JOINT_STATE)
    n = len(msg.name)
    for field_name in ("position", "velocity", "effort"):
        size = len(getattr(msg, field_name))
        if size not in (0, n) or (field_name == "position" and size != n):
            raise MalformedMessage("size", f"JointState.{field_name} has {size} entries for {n} names")
    for field_name in ("position", "velocity", "effort"):
        _all_finite(getattr(msg, field_name), f"JointState.{field_name}")

    def as_dict(values) -> dict[str, float]:
        return {name: float(v) for name, v in zip(msg.name, values)} if len(values) else {}

    return JointStateMsg(stamp=_stamp_of(msg.header), position=as_dict(msg.position),
                         velocity=as_dict(msg.velocity), effort=as_dict(msg.effort))


# -- nav_msgs/Odometry -----------------------------------------------------------------------
def quat_to_matrix(x: float, y: float, z: float, w: float) -> np.ndarray:
    q = np.array([w, x, y, z], float)
    norm = np.linalg.norm(q)
    if not np.isfinite(norm) or norm < 1e-9:
        raise ValueError("quaternion has zero or non-finite norm")
    w, x, y, z = q / norm
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def matrix_to_quat(rot: np.ndarray) -> tuple[float, float, float, float]:
    """3x3 rotation -> (x, y, z, w)."""
    m = np.asarray(rot, float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = np.sqrt(tr + 1.0) * 2
        w, x, y, z = 0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        w, x, y, z = (m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        w, x, y, z = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        w, x, y, z = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s
    return float(x), float(y), float(z), float(w)


@dataclass(frozen=True)
class OdometryMsg:
    stamp: float
    pose: np.ndarray      # 4x4 base -> odom
    twist: np.ndarray     # (vx, vy, vz, wx, wy, wz) in the base frame


def encode_odometry(stamp: float, pose: np.ndarray, twist: np.ndarray | None = None,
                    frame_id: str = "odom", child_frame_id: str = "base_footprint") -> bytes:
    pose = np.asarray(pose, float)
    tw = np.zeros(6) if twist is None else np.asarray(twist, float)
    qx, qy, qz, qw = matrix_to_quat(pose[:3, :3])
    msg = _Odometry(
        header=_header(stamp, frame_id), child_frame_id=child_frame_id,
        pose=_PoseWithCov(pose=_Pose(position=_Point(x=pose[0, 3], y=pose[1, 3], z=pose[2, 3]),
                                     orientation=_Quaternion(x=qx, y=qy, z=qz, w=qw)),
                          covariance=np.zeros(36)),
        twist=_TwistWithCov(twist=_twist_msg(tw), covariance=np.zeros(36)))
    return _serialize(msg, ODOMETRY)


def decode_odometry(payload: bytes | bytearray | memoryview) -> OdometryMsg:
    msg = _deserialize(payload, ODOMETRY)
    p, o = msg.pose.pose.position, msg.pose.pose.orientation
    try:
        rot = quat_to_matrix(o.x, o.y, o.z, o.w)
    except ValueError as exc:
        raise MalformedMessage("field", f"Odometry orientation: {exc}") from None
    pose = np.eye(4)
    pose[:3, :3] = rot
    pose[:3, 3] = (p.x, p.y, p.z)
    _all_finite(pose, "Odometry position")
    twist = _twist_array(msg.twist.twist)
    _all_finite(twist, "Odometry twist")
    return OdometryMsg(stamp=_stamp_of(msg.header), pose=pose, twist=twist)


# -- geometry_msgs/Twist ---------------------------------------------------------------------
def _twist_msg(v: np.ndarray):
    return _Twist(linear=_Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2])),
                  angular=_Vector3(x=float(v[3]), y=float(v[4]), z=float(v[5])))


def _twist_array(t) -> np.ndarray:
    return np.array([t.linear.x, t.linear.y, t.linear.z, t.angular.x, t.angular.y, t.angular.z], float)


def encode_twist(v: np.ndarray) -> bytes:
    """(vx, vy, vz, wx, wy, wz) -> geometry_msgs/Twist."""
    v = np.asarray(v, float).reshape(-1)
    if v.shape != (6,) or not np.all(np.isfinite(v)):
        raise ValueError(f"a twist is 6 finite numbers, got {v!r}")
    return _serialize(_twist_msg(v), TWIST)


def decode_twist(payload: bytes | bytearray | memoryview) -> np.ndarray:
    v = _twist_array(_deserialize(payload, TWIST))
    _all_finite(v, "Twist")
    return v


# -- trajectory_msgs/JointTrajectory ---------------------------------------------------------
@dataclass(frozen=True)
class TrajectoryPoint:
    positions: np.ndarray            # may be empty (velocity-only point)
    velocities: np.ndarray           # may be empty (position-only point)
    time_from_start: float


@dataclass(frozen=True)
class JointTrajectoryMsg:
    joint_names: list[str]
    points: list[TrajectoryPoint]
    stamp: float = 0.0


def encode_joint_trajectory(joint_names: list[str], points: list[TrajectoryPoint], stamp: float = 0.0) -> bytes:
    n = len(joint_names)
    msg_points = []
    for pt in points:
        pos, vel = np.asarray(pt.positions, float), np.asarray(pt.velocities, float)
        if len(pos) not in (0, n) or len(vel) not in (0, n) or (len(pos) == 0 and len(vel) == 0):
            raise ValueError(f"a trajectory point needs positions and/or velocities for the {n} joints")
        msg_points.append(_JointTrajectoryPoint(positions=pos, velocities=vel, accelerations=np.zeros(0),
                                                effort=np.zeros(0), time_from_start=_duration(pt.time_from_start)))
    msg = _JointTrajectory(header=_header(stamp), joint_names=list(joint_names), points=msg_points)
    return _serialize(msg, JOINT_TRAJECTORY)


def decode_joint_trajectory(payload: bytes | bytearray | memoryview) -> JointTrajectoryMsg:
    msg = _deserialize(payload, JOINT_TRAJECTORY)
    n = len(msg.joint_names)
    points = []
    for i, pt in enumerate(msg.points):
        if len(pt.positions) not in (0, n) or len(pt.velocities) not in (0, n):
            raise MalformedMessage("size", f"JointTrajectory point {i}: {len(pt.positions)} positions / "
                                           f"{len(pt.velocities)} velocities for {n} joints")
        _all_finite(pt.positions, f"JointTrajectory point {i} positions")
        _all_finite(pt.velocities, f"JointTrajectory point {i} velocities")
        points.append(TrajectoryPoint(positions=np.asarray(pt.positions, float),
                                      velocities=np.asarray(pt.velocities, float),
                                      time_from_start=_seconds(pt.time_from_start, f"point {i} time_from_start")))
    return JointTrajectoryMsg(joint_names=list(msg.joint_names), points=points, stamp=_stamp_of(msg.header))


# -- std_msgs/Float64 ------------------------------------------------------------------------
def encode_float64(value: float) -> bytes:
    return _serialize(_Float64(data=float(value)), FLOAT64)


def decode_float64(payload: bytes | bytearray | memoryview) -> float:
    value = float(_deserialize(payload, FLOAT64).data)
    _all_finite(value, "Float64")
    return value
