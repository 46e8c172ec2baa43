"""`clickbot bench run-log`: what the mission's run log costs a tick, and what the writer keeps up with.

Hands a RunLog what a mission hands it per hand frame (the frame, its detections, about 8 state
messages and 2 commands at the robot's 100 Hz state and 20 Hz control over a 10 Hz camera) for
`--frames` frames of the TFOD data's 640x480 images, at `--rate` frames per second (25: the camera's
rate, the fastest a mission ticks; 0: as fast as it can, the writer's ceiling). Reports the caller's
cost per record (`offer`, what a tick pays: enqueue only), the writer's throughput (frames per second
encoded and written: JPEG at run_log.jpeg_quality, CDR, zstd chunks), what it dropped, how long the
writer took after the last frame to write what was queued, and bytes per frame.
"""
from __future__ import annotations

import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np

from app.bench import print_result
from app.run_log import RunLog
from drivers import wire
from drivers.interface import Frame


def frames(data: Path, n: int) -> list[np.ndarray]:
    paths = sorted((data / "images").rglob("*.png"))[:64]
    if not paths:
        raise FileNotFoundError(f"{data}/images: no PNG images")
    images = [cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB) for p in paths]
    return [images[k % len(images)] for k in range(n)]


def run(cfg, data: Path, n: int, rate: float = 25.0) -> dict:
    images = frames(data, n)
    joint = wire.encode_joint_state(0.0, {name: 0.1 for name in ("arm_lift_joint", "arm_flex_joint", "arm_roll_joint",
                                                                  "wrist_flex_joint", "wrist_roll_joint")})
    twist = wire.encode_twist(np.zeros(6))
    dets = [SimpleNamespace(label="mug", score=0.97, box=(100.0, 120.0, 180.0, 200.0))]
    c = cfg.run_log
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.mcap"
        log = RunLog(path, cfg.robot.topics, jpeg_quality=c.jpeg_quality, queue_size=c.queue_size,
                     chunk_kib=c.chunk_kib)
        costs = []
        t0 = time.perf_counter()
        for k, image in enumerate(images):
            if rate > 0:
                time.sleep(max(0.0, t0 + k / rate - time.perf_counter()))
            frame = Frame(image, 0.1 * k, np.eye(4), seq=k)
            t = time.perf_counter()
            log.detections(frame, dets, detector_version=1, leaf="Servo", task="servo", target="mug")
            for _ in range(8):
                log.wire("joint_states", joint)
            for _ in range(2):
                log.wire("base_cmd", twist)
            costs.append((time.perf_counter() - t) / 13)         # 13 records: image, 2 detection, 10 wire
        offered_s = time.perf_counter() - t0
        summary = log.close()
        total_s = time.perf_counter() - t0
        drain_s = total_s - offered_s
        size = path.stat().st_size
    cost_us = np.asarray(costs) * 1e6
    written = summary["messages"].get("/hsrb/hand_camera/image_raw/compressed", 0)
    return {"benchmark": "run-log", "frames": n, "rate_hz": rate, "image": list(images[0].shape),
            "jpeg_quality": c.jpeg_quality,
            "offer_us": {"median": round(float(np.median(cost_us)), 1), "p99": round(float(np.percentile(cost_us, 99)),
                                                                                    1)},
            "offered_s": round(offered_s, 2), "drain_s": round(drain_s, 2), "written_frames": written,
            "writer_frames_per_s": round(written / total_s, 1), "dropped": summary["dropped"],
            "bytes_per_frame": round(size / max(written, 1)), "file_bytes": size}


def main(args, cfg) -> int:
    """Handler of `clickbot bench run-log`."""
    try:
        out = run(cfg, Path(args.data), args.frames, args.rate)
    except FileNotFoundError as exc:
        print(f"clickbot bench run-log: {exc}")
        return 2
    print_result(out, args.json)
    return 0
