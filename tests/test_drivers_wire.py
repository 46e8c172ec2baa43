"""Wire codecs: round trips and strict rejection of malformed payloads (with the kind of fault)."""
import numpy as np
import pytest

from drivers import wire
from drivers.wire import MalformedMessage


def _image_msg(width=4, height=3, encoding="rgb8", step=None, data=None):
    """Hand-built Image messages, to forge what a broken publisher could send."""
    T = wire.TYPESTORE.types
    channels = {"rgb8": 3, "bgr8": 3, "mono8": 1, "32FC1": 4, "16UC1": 2, "yuv422": 2}[encoding]
    step = width * channels if step is None else step
    data = np.zeros(step * height, np.uint8) if data is None else data
    msg = T["sensor_msgs/msg/Image"](
        header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id=""),
        height=height, width=width, encoding=encoding, is_bigendian=0, step=step, data=data)
    return bytes(wire.TYPESTORE.serialize_cdr(msg, wire.IMAGE))


@pytest.mark.parametrize("encoding,shape,dtype", [("rgb8", (48, 64, 3), np.uint8), ("bgr8", (48, 64, 3), np.uint8),
                                                  ("mono8", (48, 64), np.uint8), ("32FC1", (48, 64), np.float32),
                                                  ("16UC1", (48, 64), np.uint16)])
def test_image_round_trip(encoding, shape, dtype):
    rng = np.random.default_rng(0)
    array = (rng.random(shape) * 200).astype(dtype)
    msg = wire.decode_image(wire.encode_image(array, 12.345678, encoding, "hand_camera_frame"))
    assert msg.encoding == encoding and msg.frame_id == "hand_camera_frame"
    assert msg.stamp == pytest.approx(12.345678, abs=1e-9)
    np.testing.assert_array_equal(msg.array, array)     # bgr8 comes back as RGB too


def test_bgr8_channels_are_swapped_on_the_wire():
    rgb = np.zeros((2, 2, 3), np.uint8)
    rgb[..., 0] = 255                                     # pure red
    payload = wire.encode_image(rgb, 0.0, "bgr8")
    raw = wire.TYPESTORE.deserialize_cdr(payload, wire.IMAGE)
    assert list(np.asarray(raw.data)[:3]) == [0, 0, 255]  # blue, green, red order on the wire


def test_padded_rows_are_cropped():
    width, height, step = 3, 2, 12                        # 9 bytes of pixels + 3 bytes padding per row
    data = np.arange(step * height, dtype=np.uint8)
    msg = wire.decode_image(_image_msg(width, height, "rgb8", step, data))
    assert msg.array.shape == (2, 3, 3)
    assert msg.array[1, 0, 0] == 12


def test_wrong_size_is_rejected_with_kind_size():
    with pytest.raises(MalformedMessage) as err:
        wire.decode_image(_image_msg(4, 3, "rgb8", data=np.zeros(4 * 3 * 3 - 1, np.uint8)))
    assert err.value.kind == "size"
    with pytest.raises(MalformedMessage) as err:
        wire.decode_image(_image_msg(4, 3, "rgb8", step=5))   # step shorter than a row
    assert err.value.kind == "size"


def test_unknown_encoding_is_rejected():
    with pytest.raises(MalformedMessage) as err:
        wire.decode_image(_image_msg(4, 3, "yuv422"))
    assert err.value.kind == "encoding" and "yuv422" in str(err.value)
    with pytest.raises(ValueError, match="unknown image encoding"):
        wire.encode_image(np.zeros((2, 2, 3), np.uint8), 0.0, "rgba16")


@pytest.mark.parametrize("cut", [0, 3, 10, 50, -1])
def test_truncated_cdr_is_rejected(cut):
    payload = wire.encode_image(np.zeros((48, 64, 3), np.uint8), 1.0)
    with pytest.raises(MalformedMessage) as err:
        wire.decode_image(payload[:cut])
    assert err.value.kind == "cdr"


def test_garbage_and_wrong_type_are_rejected():
    for decode in (wire.decode_image, wire.decode_joint_state, wire.decode_odometry, wire.decode_twist,
                   wire.decode_joint_trajectory, wire.decode_float64):
        with pytest.raises(MalformedMessage):
            decode(b"\x00\x01\x00\x00not a message")
    with pytest.raises(MalformedMessage):     # a Twist is too short to be an Image
        wire.decode_image(wire.encode_twist(np.zeros(6)))


def test_joint_state_round_trip_and_ragged_arrays():
    msg = wire.decode_joint_state(wire.encode_joint_state(2.5, {"a": 1.0, "b": -2.0}, {"a": 0.5, "b": 0.0}))
    assert msg.stamp == 2.5 and msg.position == {"a": 1.0, "b": -2.0} and msg.velocity["a"] == 0.5
    T = wire.TYPESTORE.types
    ragged = T["sensor_msgs/msg/JointState"](
        header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id=""),
        name=["a", "b"], position=np.zeros(1), velocity=np.zeros(0), effort=np.zeros(0))
    with pytest.raises(MalformedMessage) as err:
        wire.decode_joint_state(bytes(wire.TYPESTORE.serialize_cdr(ragged, wire.JOINT_STATE)))
    assert err.value.kind == "size"


def test_odometry_twist_trajectory_float_round_trip():
    pose = np.eye(4)
    c, s = np.cos(0.7), np.sin(0.7)
    pose[:2, :2] = [[c, -s], [s, c]]
    pose[:3, 3] = (1.0, -2.0, 0.0)
    odom = wire.decode_odometry(wire.encode_odometry(3.0, pose, np.array([0.1, 0, 0, 0, 0, 0.2])))
    np.testing.assert_allclose(odom.pose, pose, atol=1e-12)
    assert odom.twist[5] == pytest.approx(0.2)
    np.testing.assert_array_equal(wire.decode_twist(wire.encode_twist(np.arange(6.0))), np.arange(6.0))
    traj = wire.decode_joint_trajectory(wire.encode_joint_trajectory(
        ["j1", "j2"], [wire.TrajectoryPoint([], [0.1, -0.2], 0.05), wire.TrajectoryPoint([1.0, 2.0], [], 1.5)]))
    assert traj.joint_names == ["j1", "j2"] and len(traj.points) == 2
    assert list(traj.points[0].velocities) == [0.1, -0.2] and len(traj.points[0].positions) == 0
    assert traj.points[1].time_from_start == pytest.approx(1.5)
    assert wire.decode_float64(wire.encode_float64(12.5)) == 12.5
    with pytest.raises(ValueError):
        wire.encode_twist(np.array([0, 0, np.nan, 0, 0, 0]))


def _joint_state_with(stamp_ns: int = 0, **arrays) -> bytes:
    T = wire.TYPESTORE.types
    fields = {"position": np.zeros(2), "velocity": np.zeros(2), "effort": np.zeros(2), **arrays}
    msg = T["sensor_msgs/msg/JointState"](
        header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=stamp_ns), frame_id=""),
        name=["a", "b"], **fields)
    return bytes(wire.TYPESTORE.serialize_cdr(msg, wire.JOINT_STATE))


NAN = np.array([0.0, np.nan])
INF = np.array([np.inf, 0.0])


@pytest.mark.parametrize("payload, decode, kind", [
    (_joint_state_with(velocity=NAN), wire.decode_joint_state, "field"),
    (_joint_state_with(effort=INF), wire.decode_joint_state, "field"),
    (_joint_state_with(position=INF), wire.decode_joint_state, "field"),
    (_joint_state_with(stamp_ns=2_000_000_000), wire.decode_joint_state, "stamp"),
    (wire.encode_odometry(1.0, np.eye(4), np.array([0, np.nan, 0, 0, 0, 0])), wire.decode_odometry, "field"),
    (wire.encode_joint_trajectory(["j1", "j2"], [wire.TrajectoryPoint([], NAN, 0.05)]),
     wire.decode_joint_trajectory, "field"),
    (wire.encode_joint_trajectory(["j1", "j2"], [wire.TrajectoryPoint(INF, [], 1.0)]),
     wire.decode_joint_trajectory, "field"),
])
def test_non_finite_values_and_impossible_stamps_are_malformed(payload, decode, kind):
    with pytest.raises(MalformedMessage) as err:
        decode(payload)
    assert err.value.kind == kind
