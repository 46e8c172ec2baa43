"""Client of the simulator's `sim/` zenoh queryables: the ONLY door to simulator ground truth.

Ground-truth boxes, object poses and contact states exist only in simulation; a real HSR has
none of them. So this client lives in app/evaluation/ beside the oracle annotator (which plays the
person who clicks boxes) and the scorer, and is used by them and the benchmarks (app/bench/) only:
mission code never imports it (import-linter contract in pyproject.toml). It opens its own zenoh
session (the robot driver never hands its session out).

Requests and replies are JSON as documented in sim_driver/README.md; replies come back typed.
The calls are synchronous (a loopback query takes about a millisecond); from asyncio code use
`await asyncio.to_thread(services.boxes, stamp)` for long ones such as `step(n)` with a big n.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

from drivers.config import RobotConfig, ZenohConfig
from drivers.zenoh_session import open_session, sim_key


class SimServiceError(RuntimeError):
    """A sim service refused the request, gave an unreadable reply, or nobody answered."""


@dataclass(frozen=True)
class SimStatus:
    sim_time: float
    step: int
    scene: str
    seed: int
    mode: str
    paused: bool
    malformed_total: int
    safety_stops: int
    wall_per_sim: float
    published: dict[str, int] = field(default_factory=dict)
    received: dict[str, int] = field(default_factory=dict)
    malformed: dict[str, dict[str, int]] = field(default_factory=dict)
    render_ms: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class Box:
    """A ground-truth box in image pixels, [x1, y1, x2, y2] with x2/y2 exclusive."""

    id: int
    label: str
    kind: str
    box: tuple[float, float, float, float]
    pixels: int
    visible_fraction: float


@dataclass(frozen=True)
class FrameBoxes:
    stamp: float
    camera: str
    width: int
    height: int
    boxes: list[Box]


@dataclass(frozen=True)
class ObjectPose:
    id: int
    label: str
    kind: str            # object | bin | cup | support
    set: str
    position: tuple[float, float, float]
    quaternion: tuple[float, float, float, float]   # x, y, z, w
    size: tuple[float, float, float]
    aabb: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None   # world min, max corners


@dataclass(frozen=True)
class ObjectPoses:
    sim_time: float
    objects: list[ObjectPose]
    base: tuple[float, float, float]        # x, y, yaw in the world (= odom at reset)
    joints: dict[str, float]


@dataclass(frozen=True)
class Contacts:
    sim_time: float
    opening_m: float
    grasping: bool
    between_fingers: list[int]
    left_finger: list[int]
    right_finger: list[int]
    held: int | None
    on: dict[int, list]                    # object id -> ids it rests on, or "floor"


@dataclass(frozen=True)
class ResetResult:
    scene: str
    seed: int
    sim_time: float
    objects: list[ObjectPose]


@dataclass(frozen=True)
class StepResult:
    sim_time: float
    step: int | None
    paused: bool


def _object(d: dict) -> ObjectPose:
    return ObjectPose(id=int(d["id"]), label=str(d["label"]), kind=str(d.get("kind", "object")),
                      set=str(d.get("set", "")), position=tuple(map(float, d["position"])),
                      quaternion=tuple(map(float, d["quaternion"])), size=tuple(map(float, d.get("size", (0, 0, 0)))),
                      aabb=tuple(tuple(map(float, c)) for c in d["aabb"]) if "aabb" in d else None)


class SimServices:
    """Typed client of `<ns>/sim/*`. Ground truth: for the oracle annotator and scorers only."""

    def __init__(self, robot: RobotConfig, zenoh: ZenohConfig, endpoint: str | None = None, timeout_s: float = 5.0):
        self.robot = robot
        self.endpoint = endpoint or zenoh.endpoint
        self.timeout_s = timeout_s
        self._session = open_session(zenoh, "driver", self.endpoint)

    def close(self) -> None:
        if self._session is not None:
            self._session.close()
            self._session = None

    @property
    def closed(self) -> bool:
        """close() has run: the mission that opened the connection is ending."""
        return self._session is None

    def __enter__(self) -> SimServices:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def call(self, service: str, request: dict | None = None, timeout_s: float | None = None) -> dict[str, Any]:
        """One JSON query to `sim/<service>`; raises SimServiceError on error, bad JSON or no reply."""
        if self._session is None:
            raise SimServiceError("SimServices is closed")
        name = sim_key(self.robot, service)
        timeout = self.timeout_s if timeout_s is None else timeout_s
        replies = self._session.get(name, payload=json.dumps(request or {}).encode(), timeout=timeout)
        for reply in replies:
            if reply.ok is not None:
                raw = reply.ok.payload.to_bytes()
                try:
                    data = json.loads(raw)
                except ValueError:
                    raise SimServiceError(f"{name}: reply is not JSON: {raw[:200]!r}") from None
                if not isinstance(data, dict):
                    raise SimServiceError(f"{name}: reply is not a JSON object: {data!r:.200}")
                return data
            raw = reply.err.payload.to_bytes()
            try:
                reason = json.loads(raw).get("error", raw.decode(errors="replace"))
            except (ValueError, AttributeError):
                reason = raw.decode(errors="replace")
            raise SimServiceError(f"{name} refused {request or {}}: {reason}")
        raise SimServiceError(f"no simulator answered {name} within {timeout:g} s on {self.endpoint}: "
                              f"is `clickbot sim` running there?")

    # -- typed services ---------------------------------------------------------------------------
    def status(self) -> SimStatus:
        d = self.call("status")
        return SimStatus(sim_time=float(d["sim_time"]), step=int(d.get("step", 0)), scene=str(d.get("scene", "")),
                         seed=int(d.get("seed", 0)), mode=str(d.get("mode", "")), paused=bool(d.get("paused", False)),
                         malformed_total=int(d.get("malformed_total", 0)), safety_stops=int(d.get("safety_stops", 0)),
                         wall_per_sim=float(d.get("wall_per_sim", 0.0)), published=dict(d.get("published", {})),
                         received=dict(d.get("received", {})), malformed=dict(d.get("malformed", {})),
                         render_ms=dict(d.get("render_ms", {})))

    def reset(self, scene: str | None = None, seed: int | None = None) -> ResetResult:
        req: dict[str, Any] = {}
        if scene is not None:
            req["scene"] = scene
        if seed is not None:
            req["seed"] = int(seed)
        d = self.call("reset", req, timeout_s=max(self.timeout_s, 60.0))
        return ResetResult(scene=str(d["scene"]), seed=int(d["seed"]), sim_time=float(d.get("sim_time", 0.0)),
                           objects=[_object(o) for o in d.get("objects", [])])

    def step(self, n: int) -> StepResult:
        """Pause free running and advance exactly n physics steps."""
        if n < 0:
            raise ValueError("n must be >= 0")
        d = self.call("step", {"n": int(n)}, timeout_s=max(self.timeout_s, 60.0 + n / 50.0))
        return StepResult(sim_time=float(d["sim_time"]), step=d.get("step"), paused=bool(d.get("paused", True)))

    def run(self) -> StepResult:
        """Resume free running after `step`."""
        d = self.call("step", {"run": True})
        return StepResult(sim_time=float(d.get("sim_time", 0.0)), step=d.get("step"),
                          paused=bool(d.get("paused", False)))

    def boxes(self, stamp: float | None = None, camera: str = "hand", min_pixels: int = 1) -> FrameBoxes:
        """Ground-truth boxes of the frame published with `stamp` (default: the latest frame)."""
        req: dict[str, Any] = {"camera": camera, "min_pixels": int(min_pixels)}
        if stamp is not None:
            req["stamp"] = float(stamp)
        d = self.call("boxes", req)
        return FrameBoxes(stamp=float(d["stamp"]), camera=str(d.get("camera", camera)), width=int(d["width"]),
                          height=int(d["height"]),
                          boxes=[Box(id=int(b["id"]), label=str(b["label"]), kind=str(b.get("kind", "object")),
                                     box=tuple(map(float, b["box"])), pixels=int(b.get("pixels", 0)),
                                     visible_fraction=float(b.get("visible_fraction", 1.0)))
                                 for b in d.get("boxes", [])])

    def object_poses(self) -> ObjectPoses:
        d = self.call("object_poses")
        return ObjectPoses(sim_time=float(d["sim_time"]), objects=[_object(o) for o in d.get("objects", [])],
                           base=tuple(map(float, d.get("base", (0.0, 0.0, 0.0)))),
                           joints={k: float(v) for k, v in d.get("joints", {}).items()})

    def contacts(self) -> Contacts:
        d = self.call("contacts")
        held = d.get("held")
        return Contacts(sim_time=float(d["sim_time"]), opening_m=float(d.get("opening_m", 0.0)),
                        grasping=bool(d.get("grasping", False)),
                        between_fingers=[int(i) for i in d.get("between_fingers", [])],
                        left_finger=[int(i) for i in d.get("left_finger", [])],
                        right_finger=[int(i) for i in d.get("right_finger", [])],
                        held=None if held is None else int(held),
                        on={int(k): list(v) for k, v in d.get("on", {}).items()})

    def spawn(self, label: str, position, yaw: float = 0.0, role: str = "target") -> ObjectPose:
        """Add a library body (sim_driver/objects.py label) resting at position (x, y[, z_floor])."""
        d = self.call("spawn", {"label": str(label), "position": [float(p) for p in position], "yaw": float(yaw),
                                "role": str(role)})
        return _object(d["object"])

    def move_object(self, object_id: int, position, yaw: float | None = None) -> None:
        """Teleport a body (moving bins for dynamic placement)."""
        req: dict[str, Any] = {"id": int(object_id), "position": [float(p) for p in position]}
        if yaw is not None:
            req["yaw"] = float(yaw)
        self.call("move_object", req)
