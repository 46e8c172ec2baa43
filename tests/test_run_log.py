"""The mission's MCAP run log and live monitor: a short simulated mission run with `--monitor` shows its
frame, tree and servo error in Chromium, and its log decodes with the standard ROS 2 MCAP decoder
(channels, schemas, counts, image sizes); a mission killed with SIGKILL leaves a log that reads
up to its last complete chunk; a full writer queue drops and counts instead of blocking; a foreign or cut
file is refused naming the file and the offset; `clickbot replay` re-detects the logged frames and
reproduces the detections with the checkpoint that made them."""
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from helpers import FAST, SMALL, floor_with_square, free_endpoint, make_store
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from app.config import load_config
from app.replay import ReplayError
from app.replay import run as replay
from app.run_log import LogError, RunLog, decode_compressed_image, read_log
from drivers import wire
from drivers.interface import Frame
from models.checkpoint import save_checkpoint
from models.detector import FitConfig, detector_from

ROOT = Path(__file__).resolve().parent.parent
HAND = "/hsrb/hand_camera/image_raw/compressed"


def decoded_messages(path: Path) -> list[tuple[str, str, object]]:
    """(topic, schema name, message) of every message, decoded by mcap-ros2-support (not by ClickBot)."""
    factory, out = DecoderFactory(), []
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if channel.message_encoding == "json":
                out.append((channel.topic, schema.name, json.loads(message.data)))
            else:
                out.append((channel.topic, schema.name, factory.decoder_for("cdr", schema)(message.data)))
    return out


def mission_cmd(tmp_path: Path, *extra: str) -> list[str]:
    """A short oracle-boxes `vosvs` mission, L+ given (-Z/f at the 0.72 m Find distance, the small camera's f)
    so that it goes straight to Servo."""
    lplus = np.zeros((6, 2))
    lplus[0, 0] = lplus[1, 1] = -0.72 / 102.75
    np.save(tmp_path / "l.npy", lplus)
    sets = [*SMALL, "mission.detector=oracle", "mission.sim_keep_targets=1", f"mission.lplus_file={tmp_path / 'l.npy'}",
            f"mission.swap_file={tmp_path / 'swap.json'}", *extra]
    return [sys.executable, "-m", "app.cli", *[a for s in sets for a in ("--set", s)], "run", "tidy-up", "--scene",
            "vosvs", "--seed", "0", "--store", str(tmp_path / "store"), "--report", str(tmp_path / "report.json")]


def test_a_mission_shows_the_live_monitor_in_chromium_and_logs_ros2_messages(tmp_path, browser_page):
    """`--monitor` (the main job's flag) serves the monitor though no person annotates: the hand frame, the
    mission's tree and a strip chart fed by Servo's error; the MCAP log beside the report decodes with the
    standard ROS 2 decoder: frames, state, commands, detections, tree, log lines."""
    port = int(free_endpoint().rsplit(":", 1)[1])
    proc = subprocess.Popen(mission_cmd(tmp_path, f"annotation.port={port}") + ["--monitor", "--max-seconds", "120"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                            start_new_session=True)
    page = browser_page
    try:
        line = proc.stdout.readline()
        while "live monitor:" not in line:
            assert line, "the mission ended without serving the monitor"
            line = proc.stdout.readline()
        url = line.split("live monitor:")[1].strip()
        assert url == f"http://127.0.0.1:{port}/monitor"
        page.goto(url)
        page.wait_for_function("document.getElementById('frame').naturalWidth === 320", timeout=60_000)
        page.wait_for_selector("li[data-name='TidyUp'][data-status='RUNNING']", timeout=30_000)
        page.wait_for_function("Number(document.getElementById('chart-error').dataset.points) >= 5",
                               timeout=120_000)               # Servo ran: its error, point by point
        assert "TFOD queue (images to annotate): 0" in page.inner_text("#counters")
        page.screenshot(path=str(tmp_path / "mission_monitor.png"), full_page=True)
        os.killpg(proc.pid, signal.SIGINT)                    # Ctrl-C: the mission stops, writes report and log
        assert proc.wait(timeout=120) == 0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    log = tmp_path / "report.mcap"                            # beside the report
    messages = decoded_messages(log)
    schemas = {topic: schema for topic, schema, _ in messages}
    assert schemas[HAND] == "sensor_msgs/msg/CompressedImage"
    assert schemas["/hsrb/joint_states"] == "sensor_msgs/msg/JointState"
    assert schemas["/hsrb/odom"] == "nav_msgs/msg/Odometry"
    assert schemas["/hsrb/command_velocity"] == "geometry_msgs/msg/Twist"
    assert schemas["/clickbot/hand/annotations"] == "foxglove_msgs/msg/ImageAnnotations"
    assert schemas["/rosout"] == "rcl_interfaces/msg/Log"
    count = {t: sum(1 for m in messages if m[0] == t) for t in schemas}
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["stopped"] == "SIGINT"
    assert count[HAND] >= report["ticks"] * 0.5 and count["/hsrb/joint_states"] > count[HAND]
    assert next(m for t, _, m in messages if t == HAND).format.endswith("jpeg compressed bgr8")
    rgb, _ = decode_compressed_image(next(_raw(log, HAND)))
    assert rgb.shape == (240, 320, 3)                          # the configured hand camera
    detections = [m for t, _, m in messages if t == "/clickbot/detections"]
    assert any(d["detections"] and d["task"] == "find" and d["leaf"] == "Find" for d in detections)
    assert any(d["task"] == "servo" and d["target"] for d in detections)
    boxes = [m for t, _, m in messages if t == "/clickbot/hand/annotations" and m.points]
    assert boxes and len(boxes[0].points[0].points) == 4            # each box drawn as a closed outline
    tree = [m for t, _, m in messages if t == "/clickbot/tree"]
    assert tree[0]["tick"] == 1 and {c["to"] for c in tree[0]["changes"]} == {"RUNNING"}
    assert any(s["name"] == "servo_error_px" for t, _, s in messages if t == "/clickbot/signals")
    assert any("Find" in line.msg for t, _, line in messages if t == "/rosout")
    assert report["run_log"]["dropped"] == {}
    finds = [s for s in report["spans"] if s["node"] == "Find"]      # the report's timeline
    assert finds and 0 <= finds[0]["start_s"] < finds[0]["end_s"] <= report["wall_seconds"]


def _raw(path: Path, topic: str):
    with open(path, "rb") as f:
        for _, _channel, message in make_reader(f).iter_messages(topics=[topic]):
            yield message.data


def test_a_mission_killed_with_sigkill_leaves_a_log_that_reads_up_to_its_last_chunk(tmp_path):
    log = tmp_path / "report.mcap"
    proc = subprocess.Popen(mission_cmd(tmp_path, "run_log.chunk_kib=32") + ["--max-seconds", "120"], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 180
        while not (log.exists() and log.stat().st_size > 400_000):     # a dozen chunks written
            assert proc.poll() is None and time.monotonic() < deadline, "the mission ended before it was killed"
            time.sleep(0.5)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)                  # the mission and its simulator
        proc.wait(timeout=30)
    truncated: list[int] = []
    messages = list(read_log(log, truncated=truncated))
    assert truncated and truncated[0] <= log.stat().st_size      # no footer: the reader says where it ended
    topics = {m.topic for m in messages}
    assert {HAND, "/hsrb/joint_states", "/clickbot/tree"} <= topics
    frames = [m for m in messages if m.topic == HAND]
    assert len(frames) >= 5 and sum(len(m.data) for m in messages) > 200_000


def test_a_full_queue_drops_and_counts_and_the_writer_goes_on(tmp_path):
    cfg = load_config()
    run_log = RunLog(tmp_path / "q.mcap", cfg.robot.topics, queue_size=10)
    release = threading.Event()
    run_log.offer("/clickbot/tfod", lambda: (release.wait(10), b'{"event": "held"}')[1])   # holds the writer
    time.sleep(0.2)
    for k in range(30):
        run_log.record("/clickbot/tfod", {"event": "fit", "version": k})
    release.set()
    summary = run_log.close()
    assert summary["dropped"] == {"/clickbot/tfod": 20}
    assert summary["messages"] == {"/clickbot/tfod": 11}
    assert [m.decoded().get("version") for m in read_log(tmp_path / "q.mcap")][1:] == list(range(10))


def test_a_foreign_file_and_a_cut_log_are_reported_with_the_file_and_the_offset(tmp_path):
    cfg = load_config()
    run_log = RunLog(tmp_path / "m.mcap", cfg.robot.topics, chunk_kib=16)
    rng = np.random.default_rng(0)
    for k in range(40):
        run_log.image(Frame(rng.integers(0, 255, (120, 160, 3), dtype=np.uint8), 1.0 + k, np.eye(4)))
        run_log.wire("joint_states", wire.encode_joint_state(1.0 + k, {"arm_lift_joint": 0.1 * k}))
    run_log.close()
    data = (tmp_path / "m.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) // 2])
    truncated: list[int] = []
    cut = list(read_log(tmp_path / "cut.mcap", truncated=truncated))
    assert 0 < len(cut) < 80 and truncated
    states = [wire.decode_joint_state(m.data).position["arm_lift_joint"] for m in cut
              if m.topic == "/hsrb/joint_states"]
    assert states == pytest.approx([0.1 * k for k in range(len(states))])       # a prefix, in order
    (tmp_path / "foreign.mcap").write_bytes(b"%PDF-1.7 not a log" * 20)
    with pytest.raises(LogError, match=r"foreign\.mcap: not an MCAP run log .* at offset \d+"):
        list(read_log(tmp_path / "foreign.mcap"))


def test_replay_with_the_missions_checkpoint_reproduces_its_detections_and_names_missing_classes(tmp_path):
    torch.set_num_threads(1)
    cfg = load_config(None, ["detector.input_long=320"])
    rng = np.random.default_rng(3)
    taught = make_store(tmp_path / "taught", rng, [(60, (300, 200)), (80, (120, 280)), (70, (420, 120))])
    detector = detector_from(cfg.detector)
    detector.fit(taught.examples().coco, taught.image_dir, config=FitConfig(**FAST), show_progress=False)
    checkpoint = save_checkpoint(detector, tmp_path / "store" / "checkpoints")
    run_log = RunLog(tmp_path / "m.mcap", cfg.robot.topics, metadata={"store": tmp_path / "store"})
    logged = 0
    for k, (size, at) in enumerate([(60, (300, 200)), (75, (200, 150)), (65, (380, 260))]):
        image, _ = floor_with_square(rng, size, at)
        frame = Frame(image, 2.0 + k, np.eye(4))
        dets = [d for d in detector.predict(image) if d.score >= cfg.detector.confidence]
        logged += bool(dets)
        run_log.detections(frame, dets, detector_version=1, leaf="Servo", task="servo", target="block")
    run_log.close()
    assert logged == 3                                       # the block was boxed in every view

    out = replay(cfg, tmp_path / "m.mcap")                    # default: the newest checkpoint of the log's store
    assert out["checkpoint"] == str(checkpoint) and out["frames"] == 3
    servo = out["tasks"]["servo"]
    assert {k: servo[k] for k in ("frames", "targets", "found", "lost", "gained")} == {
        "frames": 3, "targets": 3, "found": 3, "lost": 0, "gained": 0}
    # the CI-sized detector boxes a square twice in some views (two boxes of IoU ~0.5, both above 0.99), and
    # the JPEG frame may merge such a pair: which frame does depends on the CPU's arithmetic
    assert servo["same"] >= 2
    assert servo["box_iou"] > 0.6                             # JPEG frames: the same boxes, a few pixels off

    detector.classes = ("ball",)                           # a checkpoint of other classes
    with pytest.raises(ReplayError, match=r"knows none of the log's labels .*\['ball'\].*\['block'\]"):
        replay(cfg, tmp_path / "m.mcap", checkpoint=save_checkpoint(detector, tmp_path / "other-ckpt"))


def test_replay_refuses_a_missing_log_and_a_log_without_a_store(tmp_path):
    cfg = load_config()
    with pytest.raises(ReplayError, match="no such run log"):
        replay(cfg, tmp_path / "none.mcap")
    run_log = RunLog(tmp_path / "m.mcap", cfg.robot.topics)
    run_log.detections(Frame(np.zeros((48, 64, 3), np.uint8), 1.0, np.eye(4)),
                       [SimpleNamespace(label="mug", score=0.95, box=(1, 2, 30, 40))], task="find")
    run_log.close()
    with pytest.raises(ReplayError, match="names no TFOD store"):
        replay(cfg, tmp_path / "m.mcap")


def test_a_head_rgbd_frame_is_logged_as_jpeg_and_16uc1_millimetres(tmp_path):
    cfg = load_config()
    run_log = RunLog(tmp_path / "h.mcap", cfg.robot.topics)
    depth = np.full((120, 160), 1.234, np.float32)
    depth[0, 0] = np.nan                                  # no return
    run_log.image(Frame(np.zeros((120, 160, 3), np.uint8), 5.0, np.eye(4), depth=depth, camera="head"))
    run_log.close()
    messages = {topic: m for topic, _, m in decoded_messages(tmp_path / "h.mcap")}
    image = messages["/hsrb/head_rgbd_sensor/depth_registered/image_raw"]
    assert image.encoding == "16UC1" and (image.height, image.width) == (120, 160)
    mm = np.frombuffer(bytes(image.data), np.uint16).reshape(120, 160)
    assert mm[0, 0] == 0 and mm[5, 5] == 1234
    assert "/hsrb/head_rgbd_sensor/rgb/image_rect_color/compressed" in messages


@pytest.mark.skipif(not (ROOT.parent / "shared" / "data" / "tfod" / "images").is_dir(), reason="TFOD data not present")
def test_bench_run_log_at_camera_rate_writes_every_frame_and_a_tick_only_enqueues():
    from app.bench.run_log import run
    out = run(load_config(), ROOT.parent / "shared" / "data" / "tfod", 30, rate=10.0)
    assert out["written_frames"] == 30 and out["dropped"] == {}
    assert out["offer_us"]["median"] < 1000              # enqueue only: no encoding on the caller's thread
    assert out["bytes_per_frame"] > 10_000               # 640x480 JPEG, not an empty record


def test_replay_relocates_each_logged_grasp_and_scores_it_against_the_true_top(tmp_path):
    from helpers import looking_down, rotation_views
    cfg = load_config()
    top = np.array([0.0, 0.06, 0.3])
    boxes, poses = rotation_views(top, looking_down(0.5), cfg.robot.hand_camera)
    run_log = RunLog(tmp_path / "g.mcap", cfg.robot.topics)
    run_log.record("/clickbot/grasp", {"label": "mug", "boxes": [list(b) for b in boxes],
                                       "camera_poses": [p.tolist() for p in poses], "point": [0.0, 0.06, 0.31]})
    run_log.record("/clickbot/grasp", {"label": "mug", "boxes": [list(b) for b in boxes[:2]],
                                       "camera_poses": [p.tolist() for p in poses[:2]], "point": None})
    run_log.record("/clickbot/scored", {"objects": {"mug": {"depth_tops": [top.tolist()]}}})
    run_log.close()
    located, refused = replay(cfg, tmp_path / "g.mcap")["grasps"]
    assert located["replay_error_m"] < 1e-4 and located["mission_error_m"] == pytest.approx(0.01, abs=1e-4)
    assert located["views"] == 7 and located["reason"] is None
    assert refused["replay_point"] is None and "3 or more" in refused["reason"]


def test_replay_scores_each_grasp_against_its_own_depths_top_when_the_object_moved_between(tmp_path):
    from helpers import looking_down, rotation_views
    cfg = load_config()
    tops = [np.array([0.0, 0.06, 0.3]), np.array([0.05, 0.0, 0.3])]        # pushed 8 cm by the first grasp
    run_log = RunLog(tmp_path / "g.mcap", cfg.robot.topics)
    for top in tops:
        boxes, poses = rotation_views(top, looking_down(0.5), cfg.robot.hand_camera)
        run_log.record("/clickbot/grasp", {"label": "mug", "boxes": [list(b) for b in boxes],
                                           "camera_poses": [p.tolist() for p in poses], "point": top.tolist()})
    run_log.record("/clickbot/scored", {"objects": {"mug": {"depth_tops": [t.tolist() for t in tops]}}})
    run_log.close()
    first, second = replay(cfg, tmp_path / "g.mcap")["grasps"]
    assert first["replay_error_m"] < 1e-4 and second["replay_error_m"] < 1e-4
