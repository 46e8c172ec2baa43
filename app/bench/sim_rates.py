"""`clickbot bench sim`: the simulator on the wire: sim speed, frame rates, render time, latency.

    clickbot bench sim --seconds 10 --mode lockstep [--scene vosvs] [--json out.json]

Starts the simulator on a free loopback port, listens like a driver does (hand, head and joint
state streams, publish -> receive latency from the publish-time attachment) and prints one JSON
object (and writes it atomically with --json).
"""
from __future__ import annotations

import json
import os
import threading
import time

import numpy as np

from app.bench import print_result
from drivers import wire
from drivers.sim_process import SimProcess
from drivers.zenoh_session import key, open_session, publish_time_of, sim_key


def measure(seconds: float, robot, zenoh, sim) -> dict:
    """Rates and latencies a listener sees during `seconds` of a simulator started with these sections."""
    mode, scene = sim.mode, sim.scene
    with SimProcess(robot, zenoh, sim, timeout_s=sim.startup_timeout_s) as proc:
        session = open_session(proc.zenoh, "driver")
        lock = threading.Lock()
        rec: dict[str, list[tuple[float, float, float | None]]] = {"hand": [], "head": [], "state": []}

        def on(name, decode):
            def cb(sample):
                now = time.time()
                msg = decode(sample.payload.to_bytes())
                with lock:
                    rec[name].append((now, msg.stamp, publish_time_of(sample)))
            return cb

        subs = [session.declare_subscriber(key(robot, robot.topics.hand_image), on("hand", wire.decode_image)),
                session.declare_subscriber(key(robot, robot.topics.head_rgb), on("head", wire.decode_image)),
                session.declare_subscriber(key(robot, robot.topics.joint_states), on("state", wire.decode_joint_state))]
        time.sleep(seconds)
        status = None
        for reply in session.get(sim_key(robot, "status"), timeout=10):
            if reply.ok is not None:
                status = json.loads(reply.ok.payload.to_bytes())
        for s in subs:
            s.undeclare()
        session.close()
    out = {"mode": mode, "scene": scene, "wall_s": seconds,
           "hand_size": [robot.hand_camera.width, robot.hand_camera.height],
           "head_size": [robot.head_camera.width, robot.head_camera.height],
           "cpu_count": os.cpu_count(), "load_avg_1min": round(os.getloadavg()[0], 2)}
    for name, rows in rec.items():
        if len(rows) < 2:
            out[name] = {"received": len(rows)}
            continue
        wall = np.array([r[0] for r in rows])
        stamps = np.array([r[1] for r in rows])
        lat = np.array([r[0] - r[2] for r in rows if r[2] is not None]) * 1000
        out[name] = {"received": len(rows),
                     "per_wall_s": round((len(rows) - 1) / (wall[-1] - wall[0]), 2),
                     "per_sim_s": round((len(rows) - 1) / max(stamps[-1] - stamps[0], 1e-9), 2),
                     "latency_ms_p50": round(float(np.percentile(lat, 50)), 2) if len(lat) else None,
                     "latency_ms_p95": round(float(np.percentile(lat, 95)), 2) if len(lat) else None}
    st = rec["state"]
    if len(st) >= 2:
        out["sim_s_per_wall_s"] = round((st[-1][1] - st[0][1]) / (st[-1][0] - st[0][0]), 3)
    if status:
        out["render_ms"] = status["render_ms"]
        out["malformed_total"] = status["malformed_total"]
    return out


def main(args, cfg) -> int:
    """Handler of `clickbot bench sim`."""
    sim = cfg.sim.model_copy(update={"scene": args.scene or cfg.sim.scene,
                                     "seed": cfg.sim.seed if args.seed is None else args.seed,
                                     "mode": args.mode or cfg.sim.mode})
    print_result(measure(args.seconds, cfg.robot, cfg.zenoh, sim), args.json)
    return 0
