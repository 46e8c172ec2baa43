"""The simulator node (`python -m sim_driver`, `clickbot sim`): the pybullet HSR as a zenoh node
that looks like an HSR behind zenoh-bridge-ros2dds.

Publishes (CDR, header.stamp = sim time): hand camera rgb8, head rgb8 + depth 32FC1, joint
states (arm, head, hand_motor_joint), odometry. Subscribes: base Twist, arm/head
JointTrajectory (velocity-only points stream velocities; points with positions are position
trajectories), gripper JointTrajectory on `gripper_cmd` (hand_motor_joint opening target, rad)
and std_msgs/Float64 on `gripper_grasp` (force grasp, N). Sim-only JSON queryables under
`<ns>/sim/`: reset, step, boxes, object_poses, contacts, status, move_object, spawn. Message use and the
JSON schemas are specified in sim_driver/README.md.

Everything runs on one thread: zenoh delivers samples and queries into FIFO channels that the
main loop drains between physics steps, so pybullet is never touched concurrently. Malformed
commands are dropped, counted per (key, kind) and logged once per (key, kind).
"""
from __future__ import annotations

import json
import logging
import math
import signal
import sys
import time
from collections import Counter, defaultdict

import numpy as np

from drivers import kinematics as kin
from drivers import wire
from drivers.zenoh_session import key, open_session, publish_time_attachment, sim_key
from sim_driver.config import SimNodeConfig

log = logging.getLogger("sim_driver.node")

SERVICES = ("reset", "step", "boxes", "object_poses", "contacts", "status", "move_object", "spawn")
REALTIME_MAX_LAG_S = 0.05
# further behind the wall clock than this, a realtime simulator slips (lets the lost time go) instead of
# catching up: physics slower than realtime (a loaded CPU) once kept it behind for good, rendering nothing
REALTIME_SLIP_S = 0.5
COMMANDS = ("base_cmd", "arm_cmd", "head_cmd", "gripper_cmd", "gripper_grasp")


class BadCommand(ValueError):
    """A command that decodes but cannot be obeyed; `kind` names why."""

    def __init__(self, kind: str, detail: str):
        super().__init__(detail)
        self.kind = kind


class BadRequest(ValueError):
    """A sim service request that cannot be served."""


class SimNode:
    def __init__(self, cfg: SimNodeConfig, scene: str, seed: int, mode: str):
        from sim_driver.world import SimWorld  # pybullet only when the node really runs

        self.cfg = cfg
        self.robot_cfg = cfg.robot
        self.mode = mode
        self.world = SimWorld(cfg, scene, seed)
        # the simulator is the robot side and must listen: a client-mode setting is for drivers only
        zcfg = cfg.zenoh if cfg.zenoh.mode != "client" else cfg.zenoh.model_copy(update={"mode": "peer"})
        self.session = open_session(zcfg, "robot")
        t = cfg.robot.topics
        self.keys = {name: key(self.robot_cfg, getattr(t, name)) for name in
                     ("hand_image", "head_rgb", "head_depth", "joint_states", "odom") + COMMANDS}
        self.pubs = {name: self.session.declare_publisher(self.keys[name])
                     for name in ("hand_image", "head_rgb", "head_depth", "joint_states", "odom")}
        self.subs = {name: self.session.declare_subscriber(self.keys[name]) for name in COMMANDS}
        self.queryables = {name: self.session.declare_queryable(sim_key(self.robot_cfg, name)) for name in SERVICES}
        self.published: dict[str, int] = defaultdict(int)
        self.received: dict[str, int] = defaultdict(int)
        self.malformed: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
        self._logged: set[tuple[str, str]] = set()
        self.safety_stops = 0
        self.slips = 0                     # realtime: times wall time was let go (physics fell too far behind)
        self.paused = mode == "stepped"          # a stepped simulator moves only when its driver steps it
        self.last_published: dict[str, float | None] = {"state": None, "hand": None, "head": None}
        self.pending_steps = 0
        self.step_until_published = False
        self.step_after_commands: dict[str, int] = {}
        self.arrived: Counter = Counter()   # commands not yet announced by a step
        self.commands_late = 0
        self.step_queries: list = []
        self.running = True
        self._pace = time.monotonic()
        self._reset_clock()

    # -- time ------------------------------------------------------------------------------
    def _reset_clock(self) -> None:
        hc, hd = self.cfg.robot.hand_camera, self.cfg.robot.head_camera
        self.period = {"hand": 1.0 / hc.rate_hz, "head": 1.0 / hd.rate_hz, "state": 1.0 / self.cfg.sim.state_rate_hz}
        self.next_due = {"hand": 0.0, "head": 0.0, "state": 0.0}
        self.last_cmd = {"base_cmd": -math.inf, "arm_cmd": -math.inf, "head_cmd": -math.inf}
        self.wall0 = time.monotonic()
        self.sim0 = self.world.sim_time
        self.slipped_s = 0.0
        self.wall_spent = 0.0

    # -- publishing ------------------------------------------------------------------------
    def _put(self, name: str, payload: bytes) -> None:
        self.pubs[name].put(payload, attachment=publish_time_attachment())
        self.published[self.keys[name]] += 1

    def publish_state(self) -> None:
        st = self.world.robot.state()
        t = self.world.sim_time
        self._put("joint_states", wire.encode_joint_state(t, {n: st.positions[n] for n in kin.REPORTED_JOINTS},
                                                          st.velocities, st.efforts))
        self._put("odom", wire.encode_odometry(t, kin.base_pose_matrix(*self.world.odometry()), st.base_twist))
        self.last_published["state"] = t

    def publish_frame(self, camera: str) -> None:
        frame = self.world.render(camera)
        t = frame.stamp
        if camera == "hand":
            self._put("hand_image", wire.encode_image(frame.rgb, t, "rgb8", kin.CAMERA_LINKS["hand"]))
        else:
            self._put("head_rgb", wire.encode_image(frame.rgb, t, "rgb8", kin.CAMERA_LINKS["head"]))
            self._put("head_depth", wire.encode_image(frame.depth, t, "32FC1", kin.CAMERA_LINKS["head"]))
        self.last_published[camera] = t

    def publish_now(self) -> None:
        """The joint state, odometry and every watched camera's frame of the current instant."""
        self.publish_state()
        for camera in ("hand", "head") if self.cfg.sim.head_camera else ("hand",):
            if self.listened(camera):
                self.publish_frame(camera)

    def publish_due(self) -> None:
        t = self.world.sim_time + 1e-9
        if t >= self.next_due["state"]:
            self.publish_state()
            missed = math.floor((t - self.next_due["state"]) / self.period["state"])
            self.next_due["state"] += self.period["state"] * max(1, missed + 1)
        cams = ("hand", "head") if self.cfg.sim.head_camera else ("hand",)
        due = [c for c in cams if t >= self.next_due[c] and self.listened(c)]
        if not due:
            return
        if self.mode == "realtime":
            # keep pace with the wall clock: render only when not lagging, the most overdue camera
            # first; a frame that cannot be rendered in time waits (its rate drops), physics goes on
            if self._wall_sim() - self.world.sim_time > REALTIME_MAX_LAG_S:
                return
            due = [max(due, key=lambda c: (t - self.next_due[c]) / self.period[c])]
        for camera in due:
            self.publish_frame(camera)
            missed = math.floor((t - self.next_due[camera]) / self.period[camera])
            self.next_due[camera] += self.period[camera] * (missed + 1)

    def listened(self, camera: str) -> bool:
        """Whether anyone subscribes to the camera's images: a camera nobody watches is not rendered
        (rendering is most of the simulator's CPU; a mission that never reads the head RGB-D leaves
        the hand camera the whole renderer)."""
        names = ("hand_image",) if camera == "hand" else ("head_rgb", "head_depth")
        return any(self.pubs[name].matching_status.matching for name in names)

    def _wall_sim(self) -> float:
        """The sim time the wall clock says it should be (realtime), less the time slipped."""
        return self.sim0 + (time.monotonic() - self.wall0) - self.slipped_s

    def _slip(self, behind: float) -> None:
        self.slips += 1
        self.slipped_s += behind
        if self.slips == 1 or self.slips % 100 == 0:
            log.warning("realtime: %.2f s behind the wall clock, slipping (%d slips, %.1f s in all): physics "
                        "is slower than realtime here", behind, self.slips, self.slipped_s)

    # -- commands --------------------------------------------------------------------------
    def _count_malformed(self, name: str, kind: str, detail: str) -> None:
        k = self.keys[name]
        self.malformed[k][kind] += 1
        if (k, kind) not in self._logged:
            self._logged.add((k, kind))
            log.warning("dropped malformed %s on %s: %s (further ones of this kind are only counted)", kind, k, detail)

    def drain_commands(self) -> None:
        for name, sub in self.subs.items():
            while True:
                sample = sub.try_recv()
                if sample is None:
                    break
                self.received[self.keys[name]] += 1
                self.arrived[self.keys[name]] += 1
                try:
                    self.apply_command(name, sample.payload.to_bytes())
                except wire.MalformedMessage as exc:
                    self._count_malformed(name, exc.kind, exc.detail)
                except BadCommand as exc:
                    self._count_malformed(name, exc.kind, str(exc))
                except Exception as exc:   # rosbags raises assorted errors on garbage bytes
                    self._count_malformed(name, "cdr", f"{type(exc).__name__}: {exc}")

    def apply_command(self, name: str, payload: bytes) -> None:
        robot = self.world.robot
        t = self.world.sim_time
        if name == "base_cmd":
            v = wire.decode_twist(payload)
            robot.set_base_velocity(v[0], v[1], v[5])
            self.last_cmd["base_cmd"] = t
        elif name in ("arm_cmd", "head_cmd"):
            msg = wire.decode_joint_trajectory(payload)
            allowed = kin.ARM_JOINTS if name == "arm_cmd" else kin.HEAD_JOINTS
            unknown = [j for j in msg.joint_names if j not in allowed]
            if unknown or not msg.joint_names:
                raise BadCommand("joint", f"joint names {unknown or '[]'} not among {list(allowed)}")
            if len(set(msg.joint_names)) != len(msg.joint_names):
                raise BadCommand("joint", f"repeated joint names {msg.joint_names}")
            if not msg.points:
                raise BadCommand("empty", "JointTrajectory without points")
            if all(len(p.positions) == 0 for p in msg.points):
                if len(msg.points[0].velocities) == 0:
                    raise BadCommand("empty", "trajectory point with neither positions nor velocities")
                robot.set_joint_velocities(dict(zip(msg.joint_names, map(float, msg.points[0].velocities))))
                self.last_cmd[name] = t
            else:
                knots = [(p.time_from_start, list(p.positions)) for p in msg.points if len(p.positions)]
                robot.set_joint_trajectory(t, msg.joint_names, knots)
        elif name == "gripper_cmd":
            msg = wire.decode_joint_trajectory(payload)
            if msg.joint_names != ["hand_motor_joint"]:
                raise BadCommand("joint", "gripper command needs joint_names ['hand_motor_joint'], "
                                          f"got {msg.joint_names}")
            pts = [p for p in msg.points if len(p.positions)]
            if not pts:
                raise BadCommand("empty", "gripper command without a position")
            robot.set_gripper_opening(kin.gripper_opening_m(float(pts[-1].positions[0])))
        elif name == "gripper_grasp":
            force = wire.decode_float64(payload)
            if not force > 0:
                raise BadCommand("value", f"grasp force must be > 0 N, got {force}")
            robot.grasp(force)

    def safety_stop(self) -> None:
        t = self.world.sim_time
        limit = self.cfg.sim.safety_stop_s
        robot = self.world.robot
        if t - self.last_cmd["base_cmd"] > limit and np.any(robot.base_velocity != 0):
            robot.set_base_velocity(0.0, 0.0, 0.0)
            self.safety_stops += 1
        for name, joints in (("arm_cmd", kin.ARM_JOINTS), ("head_cmd", kin.HEAD_JOINTS)):
            if t - self.last_cmd[name] > limit and robot.stop_streaming(joints):
                self.safety_stops += 1

    # -- services --------------------------------------------------------------------------
    def drain_queries(self) -> None:
        for name, q in self.queryables.items():
            while True:
                query = q.try_recv()
                if query is None:
                    break
                self.serve(name, query)

    def _reply(self, query, data: dict) -> None:
        try:
            query.reply(query.key_expr, json.dumps(data).encode())
            query.drop()
        except Exception as exc:        # the asker may have given up (timeout): not our failure
            log.info("could not reply to %s: %s", query.key_expr, exc)

    def _reply_err(self, query, reason: str) -> None:
        try:
            query.reply_err(json.dumps({"error": reason}).encode())
            query.drop()
        except Exception as exc:
            log.info("could not send an error reply to %s: %s", query.key_expr, exc)

    def serve(self, name: str, query) -> None:
        try:
            raw = query.payload.to_bytes() if query.payload is not None else b""
            try:
                req = json.loads(raw) if raw.strip() else {}
            except ValueError:
                raise BadRequest(f"request is not JSON: {raw[:100]!r}") from None
            if not isinstance(req, dict):
                raise BadRequest("request must be a JSON object")
            if name == "step":
                if req.get("run"):
                    if self.mode == "stepped":
                        raise BadRequest("a stepped simulator runs only when its driver steps it")
                    self.paused, self.pending_steps = False, 0
                    self._reset_clock_keep_due()
                    self._reply(query, {"sim_time": self.world.sim_time, "step": self.world.steps, "paused": False})
                    return
                n = req.get("n", 1)
                if not isinstance(n, int) or isinstance(n, bool) or n < 0:
                    raise BadRequest(f"n must be an integer >= 0, got {n!r}")
                if req.get("republish"):        # a driver that just subscribed: state and frames of now again
                    self.publish_now()
                after = req.get("after_commands") or {}
                if not isinstance(after, dict) or not all(isinstance(v, int) for v in after.values()):
                    raise BadRequest(f"after_commands must map command keys to counts, got {after!r}")
                self.paused = True
                self.pending_steps += n
                self.step_until_published = bool(req.get("until_published"))
                self.step_after_commands = after
                if self.pending_steps == 0:
                    self._reply(query, self._step_reply())
                else:
                    self.step_queries.append(query)
                return
            self._reply(query, self.handle(name, req))
        except (BadRequest, ValueError, KeyError, TypeError) as exc:
            self._reply_err(query, str(exc))
        except Exception as exc:        # a service must never take the simulator down
            log.exception("sim/%s failed", name)
            self._reply_err(query, f"{type(exc).__name__}: {exc}")

    def _step_reply(self) -> dict:
        """What a step answers: the clock, and the stamps of the last state and frames published
        (a driver that steps the simulator waits until those have arrived)."""
        return {"sim_time": self.world.sim_time, "step": self.world.steps, "paused": True,
                "published": dict(self.last_published)}

    def _reset_clock_keep_due(self) -> None:
        self.wall0 = time.monotonic()
        self.sim0 = self.world.sim_time
        self.slipped_s = 0.0

    def handle(self, name: str, req: dict) -> dict:
        w = self.world
        if name == "status":
            return self.status()
        if name == "reset":
            scene = req.get("scene", w.scene.name)
            seed = req.get("seed", w.scene.seed)
            if not isinstance(seed, int) or isinstance(seed, bool):
                raise BadRequest(f"seed must be an integer, got {seed!r}")
            w.reset(str(scene), seed)
            for q in self.step_queries:
                self._reply_err(q, "interrupted by sim/reset")
            self.step_queries.clear()
            self.paused, self.pending_steps = self.mode == "stepped", 0
            self.last_published = dict.fromkeys(self.last_published)
            self.arrived.clear()
            self._reset_clock()
            self.publish_due()              # state and frames at t = 0 before the reply
            return {"ok": True, "scene": w.scene.name, "seed": w.scene.seed, "sim_time": w.sim_time,
                    "objects": w.object_records()}
        if name == "boxes":
            camera = req.get("camera", "hand")
            stamp = req.get("stamp")
            min_pixels = int(req.get("min_pixels", 1))
            frame = w.frame_at(camera, None if stamp is None else float(stamp))
            intr = w.intrinsics[camera]
            return {"stamp": frame.stamp, "camera": camera, "width": intr.width, "height": intr.height,
                    "boxes": [b.as_json() for b in frame.boxes if b.pixels >= min_pixels]}
        if name == "object_poses":
            return w.object_poses()
        if name == "contacts":
            return w.contacts()
        if name == "move_object":
            if "id" not in req or "position" not in req:
                raise BadRequest("move_object needs id and position")
            w.move_object(int(req["id"]), list(req["position"]), req.get("yaw"))
            return {"ok": True}
        if name == "spawn":
            if "label" not in req or "position" not in req:
                raise BadRequest("spawn needs label and position")
            return {"ok": True, "object": w.spawn(str(req["label"]), list(req["position"]), float(req.get("yaw", 0.0)),
                                                  str(req.get("role", "target")))}
        raise BadRequest(f"unknown service {name!r}")

    def status(self) -> dict:
        w = self.world
        sim_elapsed = max(w.sim_time - self.sim0, 1e-9)
        return {"sim_time": w.sim_time, "step": w.steps, "scene": w.scene.name, "seed": w.scene.seed,
                "mode": self.mode, "paused": self.paused, "physics_hz": self.cfg.sim.physics_hz,
                "state_rate_hz": self.cfg.sim.state_rate_hz, "published": dict(self.published),
                "received": dict(self.received),
                "malformed": {k: dict(v) for k, v in self.malformed.items()},
                "malformed_total": sum(sum(v.values()) for v in self.malformed.values()),
                "safety_stops": self.safety_stops, "commands_late": self.commands_late,
                "slips": self.slips, "slipped_s": round(self.slipped_s, 3),
                "render_ms": {c: round(float(np.mean(v)), 2) if v else 0.0 for c, v in w.render_ms.items()},
                "frames_reused": dict(w.frames_reused),
                "wall_per_sim": round((time.monotonic() - self.wall0) / sim_elapsed, 3)}

    # -- loop ------------------------------------------------------------------------------
    def step_once(self) -> None:
        self.world.step()
        self.safety_stop()
        self.publish_due()

    def wait_for_commands(self, timeout_s: float = 2.0) -> None:
        """Apply the commands that have arrived, and wait for those the step request says were sent
        since the previous one (`after_commands`: counts per key): commands and requests travel apart."""
        want = Counter(self.step_after_commands)
        deadline = time.monotonic() + timeout_s
        while True:
            self.drain_commands()
            if all(self.arrived[k] >= n for k, n in want.items()):
                break
            if time.monotonic() > deadline:
                self.commands_late += 1
                log.warning("stepping without commands announced but not received: %s",
                            {k: (self.arrived[k], n) for k, n in want.items() if self.arrived[k] < n})
                break
            time.sleep(0.0002)
        self.arrived -= want
        self.step_after_commands = {}

    def run_steps(self) -> None:
        """The pending steps of `sim/step` in one go, then its replies. The commands sent before the
        request apply from its first step; ones arriving meanwhile wait for the next request, so a
        stepped run does not depend on when they arrive. `until_published` stops after the first
        step that published something, so whoever steps sees nothing from the middle of a step."""
        self.wait_for_commands()
        while self.pending_steps > 0:
            before = sum(self.published.values())
            self.step_once()
            self.pending_steps -= 1
            if self.step_until_published and sum(self.published.values()) > before:
                self.pending_steps = 0
        for q in self.step_queries:
            self._reply(q, self._step_reply())
        self.step_queries.clear()

    def run(self, on_ready=None) -> None:
        self.publish_due()            # the first state and frames at t = 0
        if on_ready:
            on_ready()
        while self.running:
            self.drain_commands()
            self.drain_queries()
            if self.paused:
                if self.pending_steps > 0:
                    self.run_steps()
                else:
                    time.sleep(0.001)
                continue
            if self.mode == "realtime":
                ahead = self.world.sim_time - self._wall_sim()
                if ahead > 0:
                    time.sleep(min(ahead, 0.005))
                    continue
                if -ahead > REALTIME_SLIP_S:
                    self._slip(-ahead)
            self.step_once()
            if self.mode == "lockstep" and self.cfg.sim.max_speed > 0:
                self._pace_lockstep()

    def _pace_lockstep(self) -> None:
        """Lockstep never runs faster than sim.max_speed x the wall clock (no credit for slow spells),
        so an idle scene does not take a whole core from the rest of the machine."""
        now = time.monotonic()
        self._pace = max(self._pace, now - 0.05) + self.world.dt / self.cfg.sim.max_speed
        if self._pace - now > 0.002:
            time.sleep(self._pace - now)

    def close(self) -> None:
        for q in self.step_queries:
            try:
                self._reply_err(q, "simulator shutting down")
            except Exception:
                pass
        self.step_queries.clear()
        try:
            self.session.close()
        finally:
            self.world.close()


def main(args, cfg: SimNodeConfig) -> int:
    """Run the node until SIGTERM/SIGINT: `args` has scene, seed, mode and namespace (None: the
    config's); `cfg` has the robot, zenoh and sim sections (SimNodeConfig or the whole config)."""
    scene = args.scene or cfg.sim.scene
    seed = cfg.sim.seed if args.seed is None else args.seed
    mode = args.mode or cfg.sim.mode
    if args.namespace is not None:
        cfg = cfg.model_copy(update={"robot": cfg.robot.model_copy(update={"namespace": args.namespace})})
    from sim_driver.scenes import SCENES
    if scene not in SCENES:
        print(f"clickbot sim: unknown scene {scene!r}; known: {', '.join(SCENES)}", file=sys.stderr)
        return 2
    if seed < 0:
        print(f"clickbot sim: --seed {seed}: a scene seed is an integer >= 0", file=sys.stderr)
        return 2
    try:
        node = SimNode(cfg, scene, seed, mode)
    except ConnectionError as exc:
        print(f"clickbot sim: {exc}", file=sys.stderr)
        return 1

    def stop(*_):
        node.running = False

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)

    def ready():
        info = {"endpoint": cfg.zenoh.endpoint, "namespace": cfg.robot.namespace, "scene": scene, "seed": seed,
                "mode": mode, "keys": node.keys}
        print("ready " + json.dumps(info), flush=True)

    try:
        node.run(on_ready=ready)
    finally:
        node.close()
    return 0
