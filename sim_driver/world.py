"""The simulated world: a pybullet client with a scene, the robot, sim time, rendering and ground truth.

Single-threaded: only the node's main loop calls into it. Ground truth (boxes, poses, contacts)
is produced here for the sim-only services; it never goes on the robot topics.
"""
from __future__ import annotations

import math
import os
import tempfile
import time
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import pybullet as pb
import pybullet_data

from drivers import kinematics as kin
from sim_driver import camera as cam
from sim_driver import scenes
from sim_driver.config import SimNodeConfig
from sim_driver.robot import SimRobot

SETTLE_S = 0.5
FRAME_HISTORY = 200
REUSE_TOLERANCE = 2e-4     # m / rad / quaternion units: far below what a pixel shows at these ranges


def between_fingers(corners_in_palm: np.ndarray, opening_m: float) -> bool:
    """Whether an object stands between the fingers, from its bounding box's corners in the palm frame
    (x across the fingers, y the closing direction, z along them from the palm to the fingertips at
    FINGER_LENGTH): its centre within the opening along y and within the fingers' width (plus its own
    half size) along x, and some of its height within the fingers' reach along z. A tall object closed
    on 12 mm below its top is between them; one closed on from above its top is not."""
    lo, hi = corners_in_palm.min(axis=0), corners_in_palm.max(axis=0)
    centre = (lo + hi) / 2
    return bool(abs(centre[0]) < kin.FINGER_WIDTH / 2 + (hi[0] - lo[0]) / 2
                and abs(centre[1]) < opening_m / 2
                and lo[2] < kin.FINGER_LENGTH and hi[2] > 0.0)


@dataclass
class Frame:
    camera: str
    stamp: float
    rgb: np.ndarray | None          # None in the history (only the ground truth is kept)
    depth: np.ndarray | None
    boxes: list[cam.BoxRecord]


class SimWorld:
    def __init__(self, cfg: SimNodeConfig, scene: str, seed: int):
        self.cfg = cfg
        self.cid = pb.connect(pb.DIRECT)
        self.dt = 1.0 / cfg.sim.physics_hz
        self._tmp = tempfile.mkdtemp(prefix="clickbot_sim_")
        self.urdf_path = kin.write_urdf(os.path.join(self._tmp, "hsr_like.urdf"))
        hc, hd = cfg.robot.hand_camera, cfg.robot.head_camera
        self.intrinsics = {
            "hand": cam.Intrinsics(hc.width, hc.height, hc.fx, hc.fy, hc.cx, hc.cy),
            "head": cam.Intrinsics(hd.width, hd.height, hd.f, hd.f, (hd.width - 1) / 2, (hd.height - 1) / 2),
        }
        self.history: dict[str, OrderedDict[float, Frame]] = {"hand": OrderedDict(), "head": OrderedDict()}
        self.render_ms: dict[str, list[float]] = {"hand": [], "head": []}
        self.frames_reused: dict[str, int] = {"hand": 0, "head": 0}
        self._last_render: dict[str, tuple] = {}
        self.reset(scene, seed)

    def close(self) -> None:
        try:
            pb.disconnect(self.cid)
        except pb.error:
            pass
        for name in os.listdir(self._tmp):
            os.unlink(os.path.join(self._tmp, name))
        os.rmdir(self._tmp)

    # -- scene -----------------------------------------------------------------------------
    def reset(self, scene: str, seed: int) -> None:
        if scene not in scenes.SCENES:
            raise ValueError(f"unknown scene {scene!r}; known: {list(scenes.SCENES)}")
        pb.resetSimulation(physicsClientId=self.cid)
        pb.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=self.cid)
        pb.setGravity(0, 0, -9.81, physicsClientId=self.cid)
        pb.setTimeStep(self.dt, physicsClientId=self.cid)
        pb.setPhysicsEngineParameter(numSolverIterations=60, deterministicOverlappingPairs=1, physicsClientId=self.cid)
        self.scene = scenes.build(scene, seed, self.cid)
        self.robot = SimRobot(self.cid, self.urdf_path)
        self.lighting = self.scene.lighting.camera_kwargs()
        self._objects = self.scene.by_body()
        self.sim_time = 0.0
        for _ in range(int(SETTLE_S / self.dt)):
            self.robot.apply(0.0, self.dt)
            pb.stepSimulation(physicsClientId=self.cid)
        self.steps = 0
        # odometry: the true base pose, or (sim.odom_drift > 0) the base twist integrated with a
        # per-reset scale error drawn from the seed, as wheel odometry drifts
        rng = np.random.default_rng([seed, 7])
        drift = self.cfg.sim.odom_drift
        self.odom_scale = (1.0 + drift * rng.standard_normal(), 1.0 + drift * rng.standard_normal()) if drift else None
        self.odom = np.array(self.robot.state().base, dtype=float)
        for h in self.history.values():
            h.clear()
        self._last_render.clear()

    def step(self) -> None:
        self.robot.apply(self.sim_time, self.dt)
        pb.stepSimulation(physicsClientId=self.cid)
        self.steps += 1
        self.sim_time = self.steps * self.dt
        if self.odom_scale is not None:
            tw = self.robot.state().base_twist
            lin, ang = self.odom_scale
            yaw = self.odom[2]
            vx, vy = lin * tw[0], lin * tw[1]
            self.odom += self.dt * np.array([math.cos(yaw) * vx - math.sin(yaw) * vy,
                                             math.sin(yaw) * vx + math.cos(yaw) * vy, ang * tw[5]])

    def odometry(self) -> tuple[float, float, float]:
        """The base pose odometry reports (x, y, yaw in odom); the true pose when there is no drift."""
        if self.odom_scale is None:
            return self.robot.state().base
        return tuple(float(v) for v in self.odom)

    # -- sensing ---------------------------------------------------------------------------
    def camera_pose(self, camera: str) -> np.ndarray:
        return self.robot.link_pose(kin.CAMERA_LINKS[camera])

    def _corners(self, body: int) -> np.ndarray:
        o = self._objects[body]
        pos, orn = pb.getBasePositionAndOrientation(body, physicsClientId=self.cid)
        r = np.array(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
        local = o.center_offset + signs * o.half_extents
        return local @ r.T + np.asarray(pos)

    def _state_signature(self) -> tuple:
        """Everything a camera image depends on: joint positions and body poses."""
        rb = self.robot.body
        joints = pb.getJointStates(rb, range(pb.getNumJoints(rb, physicsClientId=self.cid)), physicsClientId=self.cid)
        sig = [j[0] for j in joints]
        for b in self._objects:
            pos, orn = pb.getBasePositionAndOrientation(b, physicsClientId=self.cid)
            sig.extend(pos + orn)
        return np.array(sig)

    def _visible_fraction(self, body: int, intr: cam.Intrinsics, pose: np.ndarray) -> float:
        o = self._objects[body]
        if len(o.surface) == 0:
            return cam.in_image_fraction(intr, pose, self._corners(body))
        pos, orn = pb.getBasePositionAndOrientation(body, physicsClientId=self.cid)
        r = np.array(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)
        return cam.visible_surface_fraction(self.cid, body, o.surface @ r.T + np.asarray(pos), o.normals @ r.T,
                                            intr, pose)

    def render(self, camera: str) -> Frame:
        """Render a camera now; a world unchanged since its last image reuses that image (same pixels)."""
        intr = self.intrinsics[camera]
        sig = self._state_signature()
        last = self._last_render.get(camera)
        if last is not None and last[0].shape == sig.shape and np.max(np.abs(last[0] - sig)) < REUSE_TOLERANCE:
            r, boxes = last[1], last[2]
            self.frames_reused[camera] += 1
        else:
            pose = self.camera_pose(camera)
            t0 = time.perf_counter()
            r = cam.render(self.cid, intr, pose, self.lighting, want_depth=(camera == "head"),
                           scale=self.cfg.sim.render_scale)
            ms = (time.perf_counter() - t0) * 1000
            log = self.render_ms[camera]
            log.append(ms)
            del log[:-100]
            bodies = {b: (o.label, o.kind) for b, o in self._objects.items()}
            boxes = cam.boxes_from_segmentation(r.segmentation, bodies,
                                                lambda b: self._visible_fraction(b, intr, pose))
            self._last_render[camera] = (sig, r, boxes)
        frame = Frame(camera, self.sim_time, r.rgb, r.depth, boxes)
        hist = self.history[camera]
        hist[round(self.sim_time, 6)] = Frame(camera, frame.stamp, None, None, boxes)   # GT only, no pixels
        while len(hist) > FRAME_HISTORY:
            hist.popitem(last=False)
        return frame

    # -- ground truth ----------------------------------------------------------------------
    def frame_at(self, camera: str, stamp: float | None) -> Frame:
        if camera not in self.history:
            raise ValueError(f"unknown camera {camera!r}; use hand or head")
        hist = self.history[camera]
        if not hist:
            raise ValueError(f"no {camera} frame rendered yet")
        if stamp is None:
            return next(reversed(hist.values()))
        key = round(float(stamp), 6)
        if key in hist:
            return hist[key]
        near = min(hist, key=lambda k: abs(k - stamp))
        if abs(near - stamp) <= 1e-6:
            return hist[near]
        first, last = next(iter(hist)), next(reversed(hist))
        raise ValueError(f"no {camera} frame with stamp {stamp:.6f}; kept {len(hist)} frames "
                         f"from {first:.6f} to {last:.6f}")

    def object_records(self) -> list[dict]:
        out = []
        for b, o in self._objects.items():
            pos, orn = pb.getBasePositionAndOrientation(b, physicsClientId=self.cid)
            lo, hi = pb.getAABB(b, physicsClientId=self.cid)
            out.append({"id": b, "label": o.label, "kind": o.kind, "set": o.set,
                        "role": self.scene.roles.get(b, ""),
                        "position": [round(v, 5) for v in pos], "quaternion": [round(v, 6) for v in orn],
                        "size": o.size, "aabb": [[round(v, 5) for v in lo], [round(v, 5) for v in hi]]})
        return out

    def object_poses(self) -> dict:
        st = self.robot.state()
        return {"sim_time": self.sim_time, "objects": self.object_records(), "base": list(st.base),
                "joints": {n: st.positions[n] for n in kin.REPORTED_JOINTS}}

    def _touching(self, body: int, link: int | None = None) -> set[int]:
        kw = {} if link is None else {"linkIndexA": link}
        return {c[2] for c in pb.getContactPoints(bodyA=body, physicsClientId=self.cid, **kw)}

    def contacts(self) -> dict:
        rb = self.robot.body
        left = self._touching(rb, self.robot.finger_links[0]) & set(self._objects)
        right = self._touching(rb, self.robot.finger_links[1]) & set(self._objects)
        st = self.robot.state()
        palm_inv = np.linalg.inv(self.robot.link_pose("hand_palm_link"))
        between = []
        for b, o in self._objects.items():
            pos, orn = pb.getBasePositionAndOrientation(b, physicsClientId=self.cid)
            r = np.array(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)
            corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * o.half_extents
            world = (r @ (corners + o.center_offset).T).T + np.asarray(pos)
            in_palm = (palm_inv @ np.c_[world, np.ones(len(world))].T).T[:, :3]
            if between_fingers(in_palm, st.opening_m):
                between.append(b)
        on: dict[str, list] = {}
        held = None
        for b in self._objects:
            rests = []
            z_centre = pb.getBasePositionAndOrientation(b, physicsClientId=self.cid)[0][2]
            for c in pb.getContactPoints(bodyA=b, physicsClientId=self.cid):
                other = c[2]
                if other == rb:
                    continue
                if c[5][2] < z_centre and c[7][2] > 0.5:       # contact below, normal (on B -> A) up
                    name = "floor" if other == self.scene.floor else other
                    if name not in rests:
                        rests.append(name)
            if rests:
                on[str(b)] = rests
            if b in left and b in right:
                others = {c[2] for c in pb.getContactPoints(bodyA=b, physicsClientId=self.cid)} - {rb}
                if not others:
                    held = b
        return {"sim_time": self.sim_time, "opening_m": st.opening_m, "grasping": self.robot.gripper.mode == "force",
                "between_fingers": between, "left_finger": sorted(left), "right_finger": sorted(right),
                "held": held, "on": on}

    def spawn(self, label: str, position, yaw: float = 0.0, role: str = "target") -> dict:
        """Add a library body (object, bin_<c>, cup_<c>, person) resting at position (x, y[, z_floor])."""
        from sim_driver import objects as ob

        s = ob.spec(label)
        if len(position) not in (2, 3) or not all(math.isfinite(float(v)) for v in position):
            raise ValueError("position must be [x, y] or [x, y, z_floor], finite")
        z = float(position[2]) if len(position) == 3 else 0.0
        obj = ob.spawn(s, self.cid, (float(position[0]), float(position[1])), yaw=float(yaw), z_floor=z,
                       texture_seed=len(self.scene.objects))
        self.scene.objects.append(obj)
        self.scene.roles[obj.body] = role
        self._objects[obj.body] = obj
        self._last_render.clear()
        return next(r for r in self.object_records() if r["id"] == obj.body)

    def move_object(self, body: int, position, yaw: float | None) -> None:
        if body not in self._objects:
            raise ValueError(f"unknown object id {body}; known: {sorted(self._objects)}")
        if len(position) != 3 or not all(math.isfinite(float(v)) for v in position):
            raise ValueError("position must be 3 finite numbers")
        orn = pb.getBasePositionAndOrientation(body, physicsClientId=self.cid)[1]
        if yaw is not None:
            orn = pb.getQuaternionFromEuler([0, 0, float(yaw)])
        pb.resetBasePositionAndOrientation(body, [float(v) for v in position], orn, physicsClientId=self.cid)
        pb.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0], physicsClientId=self.cid)
