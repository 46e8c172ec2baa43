"""The mission's run log: one MCAP file with everything the robot saw, did and learned, on one timeline.

Beside the mission's report (`--report runs/x.json` -> `runs/x.mcap`), else
`runs/<kind>-<scene>-<seed>-<time>/mission.mcap` (`run_log` config section; `clickbot run --no-log`
turns it off, `--log F` names it). ROS 2 message schemas (profile `ros2`, CDR), so Foxglove, Rerun and
the `mcap-ros2-support` decoder open it without ClickBot; the application's own records are JSON
channels with a JSON schema.

Topics (schema: what):
- /hsrb/hand_camera/image_raw/compressed (sensor_msgs/msg/CompressedImage): every hand frame the tree
  ticked on or the detector ran on, JPEG; /hsrb/head_rgbd_sensor/rgb/image_rect_color/compressed: the
  head frames the detector ran on, with their registered depth (sensor_msgs/msg/Image, 16UC1 mm) on
  /hsrb/head_rgbd_sensor/depth_registered/image_raw.
- /hsrb/joint_states, /hsrb/odom (sensor_msgs/msg/JointState, nav_msgs/msg/Odometry): every state
  message received; the command topics (/hsrb/command_velocity geometry_msgs/msg/Twist, the trajectory
  controllers' trajectory_msgs/msg/JointTrajectory, the grasp's std_msgs/msg/Float64): every command
  sent. Both are the CDR bytes as on the wire (drivers/zenoh_transport.py taps).
- /clickbot/<camera>/annotations (foxglove_msgs/msg/ImageAnnotations): the boxes of each detected
  frame, which Foxglove draws over the image.
- JSON: /clickbot/detections (per detected frame: stamp, camera, detector version, leaf, task, target,
  boxes with label and score), /clickbot/tree (the tree after each tick in which a node's status
  changed), /clickbot/tfod (failure saved, annotation, fit: the checkpoint the mission loads next),
  /clickbot/depth (each finished Depth's boxes and camera motion), /clickbot/grasp (each Grasp's
  rotation views and the top they located), /clickbot/scored (the simulator's
  scoring at the end of a simulated mission: benchmark truth, for `clickbot replay`), /clickbot/signals
  (the leaves' live signals: servo error, depth estimate, against robot time; a Foxglove plot).
- /rosout (rcl_interfaces/msg/Log): the mission's log lines.

The mission hands records to `RunLog` methods, which only enqueue: a background thread encodes
(JPEG, CDR, JSON) and writes, so a tick never waits for the disk. A full queue drops the record and
counts it (`dropped`). Chunks are small (`run_log.chunk_kib`) and the file is flushed after each
write, so a crash or kill -9 leaves a log that reads up to its last complete chunk (`read_log`).
"""
from __future__ import annotations

import json
import logging
import queue
import re
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from mcap.exceptions import McapError
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer
from rosbags.typesys import get_types_from_msg

from drivers import wire
from drivers.zenoh_transport import STREAM_TYPES

log = logging.getLogger(__name__)

COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
IMAGE_ANNOTATIONS = "foxglove_msgs/msg/ImageAnnotations"
ROS_LOG = "rcl_interfaces/msg/Log"
HEAD_RGB_COMPRESSED = "hsrb/head_rgbd_sensor/rgb/image_rect_color/compressed"

# Foxglove's image annotation messages (foxglove_msgs), which rosbags' ROS 2 store does not ship
_FOXGLOVE_MSGS = {
    "foxglove_msgs/msg/Point2": "float64 x\nfloat64 y\n",
    "foxglove_msgs/msg/Color": "float64 r\nfloat64 g\nfloat64 b\nfloat64 a\n",
    "foxglove_msgs/msg/CircleAnnotation": (
        "builtin_interfaces/Time timestamp\nfoxglove_msgs/Point2 position\nfloat64 diameter\nfloat64 thickness\n"
        "foxglove_msgs/Color fill_color\nfoxglove_msgs/Color outline_color\n"),
    "foxglove_msgs/msg/PointsAnnotation": (
        "uint8 UNKNOWN=0\nuint8 POINTS=1\nuint8 LINE_LOOP=2\nuint8 LINE_STRIP=3\nuint8 LINE_LIST=4\n"
        "builtin_interfaces/Time timestamp\nuint8 type\nfoxglove_msgs/Point2[] points\n"
        "foxglove_msgs/Color outline_color\nfoxglove_msgs/Color[] outline_colors\nfoxglove_msgs/Color fill_color\n"
        "float64 thickness\n"),
    "foxglove_msgs/msg/TextAnnotation": (
        "builtin_interfaces/Time timestamp\nfoxglove_msgs/Point2 position\nstring text\nfloat64 font_size\n"
        "foxglove_msgs/Color text_color\nfoxglove_msgs/Color background_color\n"),
    IMAGE_ANNOTATIONS: ("foxglove_msgs/CircleAnnotation[] circles\nfoxglove_msgs/PointsAnnotation[] points\n"
                        "foxglove_msgs/TextAnnotation[] texts\n"),
}
for _name, _text in _FOXGLOVE_MSGS.items():
    wire.TYPESTORE.register(get_types_from_msg(_text, _name))
_T = wire.TYPESTORE.types

# the JSON channels: topic -> what one message holds (its JSON schema's description)
JSON_CHANNELS = {
    "/clickbot/detections": "detections of one frame: stamp, camera, detector_version, leaf, task, target, "
                            "detections [{label, score, box [x1, y1, x2, y2]}]",
    "/clickbot/tree": "tick, tip (the running leaf), changes [{node, from, to}] of the tick",
    "/clickbot/tfod": "event (failure | annotation | fit) and its fields",
    "/clickbot/depth": "one finished Depth: label, boxes, movement, camera_pose, method, depth_m",
    "/clickbot/grasp": "one Grasp's rotation views: label, boxes, camera_poses, point (the top they located)",
    "/clickbot/scored": "the simulator's scoring of the mission (the report's `scored` block)",
    "/clickbot/signals": "a leaf's live signal: name (servo_error_px, depth_estimate_m, ...), stamp, value",
}


class LogError(ValueError):
    """A file that is not a run log, or one cut short; the message names the file and the byte offset."""


def _ros_msgdef(msgtype: str) -> bytes:
    """The ros2msg schema text of a type with the definitions of every type it uses, as ROS 2 bags hold it."""
    if msgtype not in _FOXGLOVE_MSGS:       # rosbags writes definitions only for the types it ships
        return wire.TYPESTORE.generate_msgdef(msgtype, ros_version=2)[0].encode()
    order, todo = [], [msgtype]
    while todo:
        name = todo.pop(0)
        if name in order:
            continue
        order.append(name)
        for used in re.findall(r"^(\w+)/(\w+)(?:\[\])? ", _FOXGLOVE_MSGS.get(name, ""), re.M):
            todo.append(f"{used[0]}/msg/{used[1]}")
    sep = "=" * 80
    text = _FOXGLOVE_MSGS[msgtype]
    for name in order[1:]:
        body = _FOXGLOVE_MSGS.get(name) or "int32 sec\nuint32 nanosec\n"      # builtin_interfaces/Time
        text += f"{sep}\nMSG: {name.replace('/msg/', '/')}\n{body}"
    return text.encode()


def compressed_image(image: np.ndarray, stamp: float, frame_id: str, quality: int) -> bytes:
    """sensor_msgs/CompressedImage (JPEG) of an HxWx3 RGB image, CDR."""
    ok, jpg = cv2.imencode(".jpg", cv2.cvtColor(np.asarray(image), cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    msg = _T[COMPRESSED_IMAGE](header=_T["std_msgs/msg/Header"](stamp=wire.stamp_msg(stamp), frame_id=frame_id),
                               format="rgb8; jpeg compressed bgr8", data=np.frombuffer(jpg.tobytes(), np.uint8))
    return bytes(wire.TYPESTORE.serialize_cdr(msg, COMPRESSED_IMAGE))


def depth_millimetres(depth_m: np.ndarray) -> np.ndarray:
    """A float depth image in metres as 16UC1 millimetres (0: no return), the HSR's depth encoding."""
    d = np.nan_to_num(np.asarray(depth_m, dtype=np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    return np.clip(np.round(d * 1000.0), 0, 65535).astype(np.uint16)


def compressed_image_stamp(payload: bytes) -> float:
    """The stamp of a logged CompressedImage, without decoding its pixels."""
    stamp = wire.TYPESTORE.deserialize_cdr(payload, COMPRESSED_IMAGE).header.stamp
    return stamp.sec + stamp.nanosec * 1e-9


def decode_compressed_image(payload: bytes) -> tuple[np.ndarray, float]:
    """(HxWx3 RGB image, stamp) of a logged CompressedImage."""
    msg = wire.TYPESTORE.deserialize_cdr(payload, COMPRESSED_IMAGE)
    image = cv2.imdecode(np.asarray(msg.data, np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        raise ValueError("not a decodable JPEG")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB), msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def image_annotations(detections: list[dict], stamp: float) -> bytes:
    """foxglove_msgs/ImageAnnotations: each box as a closed outline, its label and score as text."""
    colour, back = _T["foxglove_msgs/msg/Color"], _T["foxglove_msgs/msg/Color"](r=0.0, g=0.0, b=0.0, a=0.6)
    green, t = colour(r=0.1, g=1.0, b=0.2, a=1.0), wire.stamp_msg(stamp)
    point = _T["foxglove_msgs/msg/Point2"]
    points, texts = [], []
    for d in detections:
        x1, y1, x2, y2 = (float(v) for v in d["box"])
        points.append(_T["foxglove_msgs/msg/PointsAnnotation"](
            timestamp=t, type=2, points=[point(x=x1, y=y1), point(x=x2, y=y1), point(x=x2, y=y2), point(x=x1, y=y2)],
            outline_color=green, outline_colors=[], fill_color=colour(r=0.0, g=0.0, b=0.0, a=0.0), thickness=2.0))
        texts.append(_T["foxglove_msgs/msg/TextAnnotation"](
            timestamp=t, position=point(x=x1, y=max(y1 - 4.0, 10.0)), text=f"{d['label']} {d['score']:.2f}",
            font_size=12.0, text_color=green, background_color=back))
    msg = _T[IMAGE_ANNOTATIONS](circles=[], points=points, texts=texts)
    return bytes(wire.TYPESTORE.serialize_cdr(msg, IMAGE_ANNOTATIONS))


_LEVELS = {logging.DEBUG: 10, logging.INFO: 20, logging.WARNING: 30, logging.ERROR: 40, logging.CRITICAL: 50}


def ros_log(record: logging.LogRecord, message: str) -> bytes:
    """rcl_interfaces/Log of one log record (what Foxglove's Log panel lists)."""
    msg = _T[ROS_LOG](stamp=wire.stamp_msg(record.created), level=_LEVELS.get(record.levelno, 20), name=record.name,
                      msg=message, file=record.pathname or "", function=record.funcName or "",
                      line=int(record.lineno or 0))
    return bytes(wire.TYPESTORE.serialize_cdr(msg, ROS_LOG))


@dataclass(frozen=True)
class _Item:
    topic: str
    log_time: int                  # ns, wall clock when the record was handed in
    encode: Callable[[], bytes]


class RunLog:
    """The writer of one mission's MCAP log (see the module doc)."""

    def __init__(self, path: str | Path, topics, *, jpeg_quality: int = 90, queue_size: int = 2000,
                 chunk_kib: int = 512, metadata: dict | None = None):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.jpeg_quality = jpeg_quality
        self.wire_topics = {s: "/" + getattr(topics, s) for s in STREAM_TYPES}
        self.image_topics = {"hand": "/" + topics.hand_image + "/compressed", "head": "/" + HEAD_RGB_COMPRESSED}
        self.depth_topic = "/" + topics.head_depth
        self.counts: Counter = Counter()       # messages written per topic
        self.dropped: Counter = Counter()      # records the full queue refused, per topic
        self.errors: Counter = Counter()       # records that failed to encode, per topic
        self._logged_images: dict[str, float] = {}   # camera -> stamp of the last image logged
        self._file = open(self.path, "wb")        # noqa: SIM115 - closed by close()
        self._writer = Writer(self._file, chunk_size=chunk_kib * 1024, compression=CompressionType.ZSTD)
        self._writer.start(profile="ros2", library="clickbot")
        if metadata:
            self._writer.add_metadata("clickbot", {k: str(v) for k, v in metadata.items()})
        self._channels: dict[str, int] = {}
        self._queue: queue.Queue[_Item | None] = queue.Queue(maxsize=queue_size)
        self._closed = False
        self._thread = threading.Thread(target=self._write_loop, name="run-log", daemon=True)
        self._thread.start()

    # -- records (any thread; never blocks) -------------------------------------------------------
    def offer(self, topic: str, encode: Callable[[], bytes]) -> None:
        """Enqueue one message of `topic`, encoded later by `encode()` on the writer thread."""
        if self._closed:
            return
        try:
            self._queue.put_nowait(_Item(topic, time.time_ns(), encode))
        except queue.Full:
            self.dropped[topic] += 1

    def wire(self, stream: str, payload: bytes) -> None:
        """The driver's tap: a state message received or a command sent, CDR as on the wire."""
        self.offer(self.wire_topics[stream], lambda: payload)

    def image(self, frame) -> None:
        """A camera frame (once per frame: the tick and the detector may both hand it in)."""
        camera = getattr(frame, "camera", "hand")
        if self._logged_images.get(camera) == frame.stamp:
            return
        self._logged_images[camera] = frame.stamp
        image, stamp, quality = frame.image, float(frame.stamp), self.jpeg_quality
        self.offer(self.image_topics[camera], lambda: compressed_image(image, stamp, f"{camera}_camera", quality))
        depth = getattr(frame, "depth", None)
        if depth is not None:                 # the head's registered depth, millimetres as the HSR sends it
            self.offer(self.depth_topic, lambda: wire.encode_image(depth_millimetres(depth), stamp, "16UC1",
                                                                   "head_camera"))

    def detections(self, frame, detections, **context) -> None:
        """The detections of one frame (and the frame), with context: detector_version, leaf, task, target."""
        self.image(frame)
        camera, stamp = getattr(frame, "camera", "hand"), float(frame.stamp)
        boxes = [{"label": d.label, "score": round(float(d.score), 4), "box": [round(float(v), 2) for v in d.box]}
                 for d in detections]
        self.offer(f"/clickbot/{camera}/annotations", lambda: image_annotations(boxes, stamp))
        self.record("/clickbot/detections", {"stamp": stamp, "camera": camera, **context, "detections": boxes})

    def record(self, topic: str, data: dict) -> None:
        """One JSON record on one of JSON_CHANNELS."""
        self.offer(topic, lambda: json.dumps(data, default=_jsonable).encode())

    def handler(self) -> logging.Handler:
        """A logging handler that puts every log line on /rosout."""
        return _RosoutHandler(self)

    # -- the writer thread ------------------------------------------------------------------------
    def _channel(self, topic: str) -> int:
        if topic not in self._channels:
            if topic in JSON_CHANNELS:
                schema = {"type": "object", "title": topic.rsplit("/", 1)[-1], "description": JSON_CHANNELS[topic]}
                sid = self._writer.register_schema(topic.rsplit("/", 1)[-1], "jsonschema", json.dumps(schema).encode())
                self._channels[topic] = self._writer.register_channel(topic, "json", sid)
            else:
                msgtype = self._msgtype(topic)
                sid = self._writer.register_schema(msgtype, "ros2msg", _ros_msgdef(msgtype))
                self._channels[topic] = self._writer.register_channel(topic, "cdr", sid)
        return self._channels[topic]

    def _msgtype(self, topic: str) -> str:
        if topic in self.image_topics.values():
            return COMPRESSED_IMAGE
        if topic == self.depth_topic:
            return wire.IMAGE
        if topic.endswith("/annotations"):
            return IMAGE_ANNOTATIONS
        if topic == "/rosout":
            return ROS_LOG
        stream = next(s for s, t in self.wire_topics.items() if t == topic)
        return STREAM_TYPES[stream]

    def _write_loop(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            try:
                data = item.encode()
                self._writer.add_message(self._channel(item.topic), log_time=item.log_time, data=data,
                                         publish_time=item.log_time, sequence=self.counts[item.topic])
                self.counts[item.topic] += 1
            except Exception as exc:          # one bad record must not end the log
                if not self.errors[item.topic]:
                    log.warning("run log: a %s record failed to encode (%r); further ones are only counted",
                                item.topic, exc)
                self.errors[item.topic] += 1
            if self._queue.empty():
                self._file.flush()            # what is written survives a kill

    def close(self) -> dict:
        """Write what is queued, the summary and the footer; returns the counts."""
        if not self._closed:
            self._closed = True
            self._queue.put(None)
            self._thread.join()
            self._writer.finish()
            self._file.close()
            log.info("run log %s: %d messages (%d dropped)", self.path, sum(self.counts.values()),
                     sum(self.dropped.values()))
        return {"path": str(self.path), "messages": dict(self.counts), "dropped": dict(self.dropped),
                "errors": dict(self.errors)}


class _RosoutHandler(logging.Handler):
    def __init__(self, run_log: RunLog):
        super().__init__(logging.INFO)
        self.run_log = run_log

    def emit(self, record: logging.LogRecord) -> None:
        try:
            message = record.getMessage()
        except Exception:                     # a bad format string: log what there is
            message = str(record.msg)
        self.run_log.offer("/rosout", lambda: ros_log(record, message))


def _jsonable(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


# -- reading ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LoggedMessage:
    topic: str
    schema: str                  # schema name (a ROS 2 type, or a JSON channel's title)
    encoding: str                # cdr | json
    log_time: int                # ns
    data: bytes

    def decoded(self):
        """The message: a dict for JSON, a rosbags message for CDR."""
        if self.encoding == "json":
            return json.loads(self.data)
        return wire.TYPESTORE.deserialize_cdr(self.data, self.schema)


def read_log(path: str | Path, *, truncated: list | None = None,
             metadata: dict | None = None) -> Iterator[LoggedMessage]:
    """Every message of a run log in file order (its metadata records into `metadata`). A file cut short
    (a killed mission) reads up to its last complete record; the byte offset where it ends is appended to
    `truncated` when a list is given (else it is logged). LogError for a file that is not MCAP, naming the
    file and the offset."""
    path = Path(path)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    with open(path, "rb") as f:
        reader = StreamReader(f, skip_magic=False)
        try:
            for record in reader.records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Metadata) and metadata is not None:
                    metadata.update(record.metadata)
                elif isinstance(record, Message):
                    channel = channels.get(record.channel_id)
                    if channel is None:
                        raise LogError(f"{path}: message of unknown channel {record.channel_id} at offset {f.tell()}")
                    schema = schemas.get(channel.schema_id)
                    yield LoggedMessage(channel.topic, schema.name if schema else "", channel.message_encoding,
                                        record.log_time, record.data)
        except (McapError, EOFError, ValueError, KeyError) as exc:   # mcap raises assorted errors on bad bytes
            if isinstance(exc, LogError):
                raise
            offset = f.tell()
            if not channels and not schemas:
                raise LogError(f"{path}: not an MCAP run log ({type(exc).__name__}: {exc}) "
                               f"at offset {offset}") from None
            if truncated is not None:
                truncated.append(offset)
            else:
                log.warning("%s ends early at offset %d (%s): read up to its last complete record", path, offset,
                            type(exc).__name__)


class ReplayError(ValueError):
    """What a replay cannot do with this log or checkpoint (the message says why)."""


def load_log(path: str | Path) -> dict:
    """The records a replay needs: frames by (camera, stamp) (CDR bytes, decoded on use), detection
    records, Depth runs, the scoring, the metadata, and where a cut-short log ends."""
    path = Path(path)
    if not path.is_file():
        raise ReplayError(f"{path}: no such run log")
    truncated: list[int] = []
    frames, detections, depths, grasps, scored, metadata = [], [], [], [], None, {}
    for m in read_log(path, truncated=truncated, metadata=metadata):
        if m.schema == COMPRESSED_IMAGE:
            frames.append(("head" if "head" in m.topic else "hand", m.data))
        elif m.topic == "/clickbot/detections":
            detections.append(m.decoded())
        elif m.topic == "/clickbot/depth":
            depths.append(m.decoded())
        elif m.topic == "/clickbot/grasp":
            grasps.append(m.decoded())
        elif m.topic == "/clickbot/scored":
            scored = m.decoded()
    return {"path": path, "frames": frames, "detections": detections, "depth_runs": depths, "grasp_views": grasps,
            "scored": scored,
            "metadata": metadata, "truncated_at": truncated[0] if truncated else None}
