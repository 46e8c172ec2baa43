"""Measure the simulator on the wire: sim speed, frame rates, render time, publish->receive latency.

    python -m sim_driver.measure --seconds 10 --mode lockstep [--scene vosvs] [--json out.json]

Starts `clickbot sim` on a free loopback port, listens like a driver does and prints one JSON
object (and writes it atomically with --json).
"""
from __future__ import annotations

import argparse
import json
import os
import threading
import time

import numpy as np

from app.atomic_file import write_text_atomic
from drivers import wire
from drivers.zenoh_session import key, open_session, publish_time_of, sim_key
from sim_driver.process import SimProcess


def measure(seconds: float, mode: str, scene: str, seed: int, overrides: list[str]) -> dict:
    with SimProcess(scene=scene, seed=seed, mode=mode, overrides=overrides) as sim:
        robot = sim.cfg.robot
        session = open_session(sim.cfg, "driver")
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


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--mode", choices=["lockstep", "realtime"], default="lockstep")
    p.add_argument("--scene", default="vosvs")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", action="append", default=[], help="config override, as for clickbot --set")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    result = measure(args.seconds, args.mode, args.scene, args.seed, args.set)
    text = json.dumps(result, indent=2)
    print(text)
    if args.json:
        write_text_atomic(args.json, text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
