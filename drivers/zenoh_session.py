"""Zenoh sessions and key names shared by the drivers and the simulator node.

Keys follow zenoh-bridge-ros2dds: the ROS 2 topic name without its leading '/', prefixed by the
robot namespace when one is set (`bot1/hsrb/odom`), so the same driver talks to the simulator and
to a real HSR behind the bridge. The robot side (simulator, or the bridge's router) listens on
`zenoh.endpoint`; drivers, benchmarks and tests connect to it. Multicast scouting is off
unless configured, so tests on loopback ports never see each other. Zenoh's shared-memory
transport optimisation (large payloads between processes on one host go through shared memory
instead of the TCP socket) is on when `zenoh.shared_memory` is set.
"""
from __future__ import annotations

import json
import logging
import struct
import time
from collections.abc import Sequence
from typing import Literal

import zenoh

from drivers.config import RobotConfig, ZenohConfig

log = logging.getLogger(__name__)

Role = Literal["robot", "driver"]
RETRY_MS = 500          # a driver's reconnection attempts to a lost robot side, ms apart


def key(robot: RobotConfig, topic: str) -> str:
    """`<namespace>/<topic>` or `<topic>`; `topic` is a ROS 2 name with or without its leading '/'."""
    topic = topic.lstrip("/")
    if not topic:
        raise ValueError("empty topic name")
    return f"{robot.namespace}/{topic}" if robot.namespace else topic


def sim_key(robot: RobotConfig, service: str) -> str:
    """Key of a simulator-only service queryable: `<namespace>/sim/<service>`."""
    return key(robot, f"sim/{service}")


def _endpoints(zenoh_cfg: ZenohConfig, endpoint: str | Sequence[str] | None) -> list[str]:
    if endpoint is None:
        return [zenoh_cfg.endpoint]
    return [endpoint] if isinstance(endpoint, str) else list(endpoint)


def zenoh_config(zenoh_cfg: ZenohConfig, role: Role, endpoint: str | Sequence[str] | None = None) -> zenoh.Config:
    """The zenoh configuration for one side: the robot listens on the endpoint(s), a driver connects.

    Several endpoints are for a driver that reads from more than one robot-side process (zenoh
    peers do not forward between each other, so a driver connects to each publisher it needs).
    """
    endpoints = _endpoints(zenoh_cfg, endpoint)
    zc = zenoh.Config()
    zc.insert_json5("mode", json.dumps(zenoh_cfg.mode))
    if role == "robot":
        zc.insert_json5("listen/endpoints", json.dumps(endpoints))
    elif role == "driver":
        zc.insert_json5("connect/endpoints", json.dumps(endpoints))
        zc.insert_json5("listen/endpoints", json.dumps([]))
        # a robot side that went away (a restarted simulator, a dropped link) is tried again every
        # RETRY_MS, not at zenoh's default back-off of up to 4 s
        zc.insert_json5("connect/retry", json.dumps({"period_init_ms": RETRY_MS, "period_max_ms": RETRY_MS,
                                                     "period_increase_factor": 1.0}))
    else:
        raise ValueError(f"role must be 'robot' or 'driver', got {role!r}")
    zc.insert_json5("scouting/multicast/enabled", json.dumps(zenoh_cfg.multicast_scouting))
    zc.insert_json5("transport/shared_memory/enabled", json.dumps(zenoh_cfg.shared_memory))
    zc.insert_json5("transport/shared_memory/transport_optimization/enabled", json.dumps(zenoh_cfg.shared_memory))
    return zc


def open_session(zenoh_cfg: ZenohConfig, role: Role = "driver",
                 endpoint: str | Sequence[str] | None = None) -> zenoh.Session:
    """Open a zenoh session for `role` on `endpoint` (default: the config section's endpoint).

    A driver session opens even when nothing listens yet (zenoh retries in the background); the
    driver reports a missing robot when no data arrives within robot.frame_timeout_s.
    """
    zc = zenoh_config(zenoh_cfg, role, endpoint)
    try:
        return zenoh.open(zc)
    except zenoh.ZError as exc:
        where = endpoint or zenoh_cfg.endpoint
        raise ConnectionError(f"zenoh: cannot open a {role} session on {where}: {exc}") from None


# -- publish time, for transport latency ---------------------------------------------------
# A publisher may attach its wall-clock publish time (time.time(), seconds) to a sample as an
# 8-byte little-endian float64 zenoh attachment. The driver then measures publish -> receive
# latency; a real HSR behind the bridge sends no attachment and the latency is simply unknown.
_PUBLISH_TIME = struct.Struct("<d")


def publish_time_attachment(now: float | None = None) -> bytes:
    """The attachment bytes that carry the publish wall time (default: now)."""
    return _PUBLISH_TIME.pack(time.time() if now is None else now)


def publish_time_of(sample: zenoh.Sample) -> float | None:
    """The publish wall time a sample carries, or None when it has no (valid) attachment."""
    att = sample.attachment
    if att is None:
        return None
    raw = att.to_bytes()
    if len(raw) != _PUBLISH_TIME.size:
        return None
    return _PUBLISH_TIME.unpack(raw)[0]
