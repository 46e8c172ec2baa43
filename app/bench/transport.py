"""`clickbot bench transport`: hand-camera frames over zenoh, measured where the driver gets them.

Frames received, rate, publish -> driver latency percentiles, dropped and malformed counts for
the hand camera stream (640x480 rgb8 at 25 Hz by default), received by the real `ZenohDriver`
while a consumer reads `frames()`. The publish time comes from the 8-byte wall-clock attachment
that both publishers put on every sample (`drivers.zenoh_session.publish_time_attachment`):

- `--source sim` (default): the simulator; one is started (realtime mode) unless one answers on
  cfg.zenoh.endpoint. Its rate is bounded by rendering on this machine.
- `--source synthetic`: `sim_driver.synthetic` in its own process, same codec and keys, no
  rendering: the transport alone at the camera rate.

`latency_ms` is publish -> decoded in the zenoh callback; `delivered_latency_ms` is publish ->
Frame ready on the asyncio side (what `frames()` consumers see). `dropped` counts frames the
publisher sent that never arrived (sim: its published counter; synthetic: gaps in the stamps).
`wakeup_late_ms` (how late a 10 ms sleep in this process wakes) and `load_average_1min` give the
machine's scheduling delay during the run, which bounds the tail on a shared 2-core box.
"""
from __future__ import annotations

import asyncio
import collections
import datetime
import os
import platform
import socket
import subprocess
import sys
import threading
import time

import numpy as np

from app.bench import percentiles, print_result
from app.config import Config
from drivers.zenoh_driver import ZenohDriver
from drivers.zenoh_session import key


def _free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


class _WakeupProbe:
    """How late a sleeping thread of this process wakes up (10 ms sleeps): the machine's own
    scheduling delay, to read the latency tail against (a loaded 2-core box adds milliseconds)."""

    def __init__(self):
        self.late_ms: list[float] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            t = time.perf_counter()
            time.sleep(0.01)
            self.late_ms.append((time.perf_counter() - t - 0.01) * 1e3)

    def __enter__(self) -> _WakeupProbe:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()


async def _measure(driver: ZenohDriver, seconds: float, warmup_s: float = 1.0,
                   published_count=None) -> dict:
    """Consume frames for warmup + `seconds`; counts and latencies of the measured window only."""
    consumed = 0

    async def consume():
        nonlocal consumed
        async for _ in driver.frames("hand"):
            consumed += 1

    task = asyncio.create_task(consume())
    try:
        await asyncio.sleep(warmup_s)
        stats = driver.stats
        for kind in ("hand_image", "hand_frame"):
            stats.latency_ms.setdefault(kind, collections.deque(maxlen=200000)).clear()
        received0, gaps0 = stats.received["hand_image"], stats.gaps["hand_image"]
        malformed0 = sum(stats.malformed.values())
        published0 = published_count() if published_count else None
        consumed0, t0 = consumed, time.monotonic()
        with _WakeupProbe() as probe:
            await asyncio.sleep(seconds)
        elapsed = time.monotonic() - t0
        published1 = published_count() if published_count else None
        received = stats.received["hand_image"] - received0
        gaps = stats.gaps["hand_image"] - gaps0
        result = {
            "frames": int(received),
            "rate_hz": round(received / elapsed, 3),
            "latency_ms": percentiles(stats.latency_ms["hand_image"]),
            "dropped": int(max(published1 - published0 - received, 0)) if published_count else int(gaps),
            "malformed": int(sum(stats.malformed.values()) - malformed0),
            "delivered_latency_ms": percentiles(stats.latency_ms["hand_frame"]),
            "stamp_gaps": int(gaps),
            "consumed_frames": consumed - consumed0,
            "seconds": round(elapsed, 3),
            "wakeup_late_ms": percentiles(probe.late_ms),
            "load_average_1min": round(os.getloadavg()[0], 2),
        }
        if published_count:
            result["published"] = int(published1 - published0)
        return result
    finally:
        task.cancel()
        try:
            await task
        except (asyncio.CancelledError, Exception):
            pass


async def bench_synthetic(cfg: Config, seconds: float) -> dict:
    endpoint = _free_endpoint()
    cmd = [sys.executable, "-m", "sim_driver.synthetic", "--endpoint", endpoint,
           "--seconds", str(seconds + 30.0), "--set", f"zenoh.shared_memory={str(cfg.zenoh.shared_memory).lower()}"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    try:
        line = await asyncio.wait_for(asyncio.to_thread(proc.stdout.readline), 30.0)
        if line.strip() != "ready":
            raise RuntimeError(f"synthetic publisher did not start: {line!r}")
        async with ZenohDriver(cfg.robot, cfg.zenoh, endpoint) as driver:
            result = await _measure(driver, seconds)
    finally:
        proc.terminate()
        proc.wait(10)
    result["source"] = "synthetic"
    result["publish_time"] = "synthetic publisher attachment (sim_driver.synthetic, same codec and keys)"
    return result


async def _sway(driver, speed_m_s: float = 0.02, period_s: float = 2.0) -> None:
    """Move the hand camera to and fro along its x axis, streaming the twist at 10 Hz: every frame
    shows a new view, so the simulator renders each one as it must during a mission."""
    t0 = time.monotonic()
    while True:
        sign = 1.0 if int((time.monotonic() - t0) / period_s) % 2 == 0 else -1.0
        await driver.move_camera(np.array([sign * speed_m_s, 0.0, 0.0, 0.0, 0.0, 0.0]))
        await asyncio.sleep(0.1)


async def bench_sim(cfg: Config, seconds: float, moving: bool = False) -> dict:
    from app.evaluation.sim_services import SimServices
    from drivers.sim import SimDriver

    driver = SimDriver(cfg.robot, cfg.zenoh, cfg.sim.model_copy(update={"mode": "realtime"}), start_sim=None,
                       startup_timeout_s=cfg.sim.startup_timeout_s)
    async with driver:
        services = SimServices(cfg.robot, cfg.zenoh, driver.endpoint)
        image_key = key(cfg.robot, cfg.robot.topics.hand_image)
        try:
            def published() -> int:
                return int(services.status().published.get(image_key, 0))
            sway = asyncio.create_task(_sway(driver)) if moving else None
            try:
                result = await _measure(driver, seconds, published_count=published)
            finally:
                if sway is not None:
                    sway.cancel()
                    await asyncio.gather(sway, return_exceptions=True)
                    await driver.stop()
            status = services.status()
        finally:
            services.close()
    result["source"] = "sim"
    result["publish_time"] = "simulator attachment (wall clock at publish)"
    result["sim_mode"] = status.mode
    result["sim_render_ms"] = status.render_ms
    result["sim_started_here"] = driver.started_sim
    result["moving"] = moving
    return result


def main(args, cfg: Config) -> int:
    seconds = float(args.seconds)
    if not seconds > 0:
        print("bench transport: --seconds must be > 0", file=sys.stderr)
        return 2
    source = getattr(args, "source", "sim")
    try:
        if source == "sim":
            result = asyncio.run(bench_sim(cfg, seconds, moving=bool(getattr(args, "moving", False))))
        else:
            result = asyncio.run(bench_synthetic(cfg, seconds))
    except (TimeoutError, ConnectionError, RuntimeError) as exc:   # no robot/sim, sim failed to start
        print(f"bench transport: {exc}", file=sys.stderr)
        return 1
    result.update({
        "image": f"{cfg.robot.hand_camera.width}x{cfg.robot.hand_camera.height} rgb8",
        "target_rate_hz": cfg.robot.hand_camera.rate_hz,
        "shared_memory": cfg.zenoh.shared_memory,
        "machine": f"{platform.machine()} {os.cpu_count()} cores",
        "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
    })
    print_result(result, args.json)
    return 0
