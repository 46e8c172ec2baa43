"""Shared pieces of the tests (no tests here): robot-side processes on free loopback ports, small
test leaves, a gated fit function, synthetic TFOD stores and camera poses."""
from __future__ import annotations

import asyncio
import json
import math
import socket
import subprocess
import sys
import threading
from contextlib import contextmanager
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import py_trees

from app.config import load_config
from app.tfod_store import TfodStore
from behaviours.async_task import AsyncTask
from behaviours.failure import TaskFailure
from behaviours.grasp import fingertip_depth_in_camera, grasp_offset_in_camera
from behaviours.target import failure_image
from drivers import kinematics
from drivers.interface import Frame, GraspResult
from drivers.se3 import exp6
from drivers.sim_process import SimProcess
from models.detector import Detection


def free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


# Small renders (320x240 hand, 160x120 head) keep simulator tests fast; the camera model is scaled with them.
SMALL = ["robot.hand_camera.width=320", "robot.hand_camera.height=240", "robot.hand_camera.fx=102.75",
         "robot.hand_camera.fy=102.75", "robot.hand_camera.cx=160.5", "robot.hand_camera.cy=120.5",
         "robot.head_camera.width=160", "robot.head_camera.height=120", "robot.head_camera.f=137.5",
         "robot.head_camera.rate_hz=5"]


class SimForTest(SimProcess):
    """The simulator process of a test, with `cfg`: the whole config pointed at its endpoint."""

    def __init__(self, cfg, **kwargs):
        self.base_cfg = cfg
        super().__init__(cfg.robot, cfg.zenoh, cfg.sim, **kwargs)

    @property
    def cfg(self):
        return self.base_cfg.model_copy(update={"zenoh": self.zenoh})


def sim_process(scene: str = "empty", seed: int = 0, mode: str = "lockstep", overrides=(), namespace: str | None = None,
                port: int | None = None, timeout_s: float | None = None) -> SimForTest:
    """A (not yet started) simulator process with the project's config and `overrides`."""
    cfg = load_config(overrides=list(overrides) + ([f"robot.namespace={namespace}"] if namespace else []))
    cfg = cfg.model_copy(update={"sim": cfg.sim.model_copy(update={"scene": scene, "seed": seed, "mode": mode})})
    return SimForTest(cfg, port=port, timeout_s=timeout_s or cfg.sim.startup_timeout_s)


@contextmanager
def synthetic_robot(seconds: float = 300, rate: float = 25, width: int = 160, height: int = 120):
    """sim_driver.synthetic as a real subprocess on a free loopback port (real zenoh, no physics)."""
    endpoint = free_endpoint()
    proc = subprocess.Popen([sys.executable, "-m", "sim_driver.synthetic", "--endpoint", endpoint,
                             "--rate", str(rate), "--width", str(width), "--height", str(height),
                             "--seconds", str(seconds)],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        yield endpoint
    finally:
        proc.terminate()
        proc.wait(10)


class TcpProxy:
    """A TCP relay on a free loopback port to `target_port`, whose link can be cut: `cut()` closes every
    connection through it and refuses new ones until `restore()`. `endpoint` is its zenoh endpoint."""

    def __init__(self, target_port: int):
        self.target_port = target_port
        self._server = socket.create_server(("127.0.0.1", 0))
        self.endpoint = f"tcp/127.0.0.1:{self._server.getsockname()[1]}"
        self._lock = threading.Lock()
        self._open: list[socket.socket] = []
        self._cut = False
        self._closed = False
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while not self._closed:
            try:
                client, _ = self._server.accept()
            except OSError:
                return
            with self._lock:
                refused = self._cut or self._closed
            if refused:
                client.close()
                continue
            try:
                upstream = socket.create_connection(("127.0.0.1", self.target_port), timeout=2)
            except OSError:
                client.close()
                continue
            with self._lock:
                self._open += [client, upstream]
            for a, b in ((client, upstream), (upstream, client)):
                threading.Thread(target=self._pump, args=(a, b), daemon=True).start()

    @staticmethod
    def _pump(src: socket.socket, dst: socket.socket) -> None:
        try:
            while data := src.recv(65536):
                dst.sendall(data)
        except OSError:
            pass
        for sock in (src, dst):
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    def cut(self) -> None:
        with self._lock:
            self._cut = True
            sockets, self._open = self._open, []
        for sock in sockets:
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            sock.close()

    def restore(self) -> None:
        with self._lock:
            self._cut = False

    def close(self) -> None:
        self._closed = True
        self.cut()
        self._server.close()


class ScriptedTask(AsyncTask):
    """A leaf whose run fails its task's criterion F the first `fail_times` runs (saving the current
    hand frame), then succeeds. It exercises the real leaf lifecycle, decorators and store."""

    def __init__(self, name: str, task: str, fail_times: int = 1, seconds: float = 0.0):
        super().__init__(name)
        self.task_name = task
        self.fail_times = fail_times
        self.seconds = seconds
        self.runs = 0
        self.successes = 0
        self.last_frame = None

    async def run(self) -> None:
        import asyncio
        self.runs += 1
        frame = self.last_frame = await self.driver.latest_frame("hand", timeout=5.0)
        if self.seconds:
            await asyncio.sleep(self.seconds)
        if self.runs <= self.fail_times:
            raise TaskFailure(self.task_name, f"forced failure {self.runs}", [failure_image(frame)])
        self.successes += 1


class SameBoxesLearner:
    """Every Find failure is annotated with the same boxes, and nothing it learns makes Find find them
    (an object lying against the bin, which Find takes as tidied)."""

    training_seconds = 0.0
    enabled = True

    def __init__(self, labels):
        self.labels, self.updates = list(labels), 0

    async def learn(self, failure, done_labels=(), placed_labels=()):
        from behaviours.failure import LearningOutcome

        self.updates += 1
        return LearningOutcome(task=failure.task, reason=failure.reason, annotated=1, boxes=len(self.labels),
                               labels=self.labels, nothing_new=not set(self.labels) - set(done_labels))


class Mover(AsyncTask):
    """Streams a camera twist (so the base moves) for `seconds`, then fails its criterion F (or,
    with fail=False, succeeds); `runs` counts its starts."""

    task_name = "servo"

    def __init__(self, name: str = "Mover", seconds: float = 0.6, fail: bool = True):
        super().__init__(name)
        self.seconds = seconds
        self.fail = fail
        self.runs = 0

    async def run(self) -> None:
        import asyncio

        import numpy as np
        self.runs += 1
        loop = asyncio.get_running_loop()
        end = loop.time() + self.seconds
        while loop.time() < end:
            await self.driver.move_camera(np.array([0.05, 0.0, 0.0, 0.0, 0.0, 0.0]))
            await asyncio.sleep(0.04)
        if not self.fail:
            await self.driver.stop()
            return
        frame = await self.driver.latest_frame("hand", timeout=5.0)
        raise TaskFailure("servo", "forced after moving", [failure_image(frame)])


class GatedFit:
    """Reports progress, waits for the test to release it, writes checkpoint N as JSON."""

    def __init__(self, fail: bool = False, gate: bool = True):
        self.gate = gate
        self.release = threading.Event()
        self.entered = threading.Event()
        self.calls: list[int] = []      # number of images in E per call
        self.fail = fail

    def __call__(self, coco, image_root, checkpoint_dir: Path, progress, cancel):
        self.calls.append(len(coco["images"]))
        assert all((image_root / i["file_name"]).is_file() for i in coco["images"])
        progress(0.5)
        self.entered.set()
        while not self.release.wait(0.01):
            if cancel.is_set():
                progress(0.5)           # the trainer turns a cancelled progress report into Cancelled
        if self.gate:
            self.release.clear()
        if self.fail:
            raise RuntimeError("loss is NaN")
        version = len(self.calls)
        (checkpoint_dir / f"v{version:04d}.json").write_text(json.dumps({"images": self.calls[-1]}))
        progress(1.0)
        return version


FAST = {"samples": 32, "rpn_iterations": 120, "iterations": 300, "roi_batch": 256, "cls_lr": 0.05}


def floor_with_square(rng, size: int, at: tuple[int, int]) -> tuple[np.ndarray, tuple]:
    img = rng.integers(70, 110, (480, 640, 3)).astype(np.uint8)        # a textured grey floor
    x, y = at
    img[y:y + size, x:x + size] = (200, 30, 30)
    img[y + size // 3:y + 2 * size // 3, x:x + size] = (240, 240, 240)   # a white stripe: not just "red"
    return img, (x, y, x + size, y + size)


def make_store(root, rng, squares, label="block", extra_label=None) -> TfodStore:
    store = TfodStore(root)
    for size, at in squares:
        img, box = floor_with_square(rng, size, at)
        (image_id,) = store.add_failure(img, "servo", "test", 0.0)
        boxes = [(*box, label)]
        if extra_label:
            boxes.append((20, 20, 60, 60, extra_label))
        store.annotate(image_id, boxes)
    return store


def projected_box(corners_odom: np.ndarray, camera_pose, cam) -> tuple[float, float, float, float]:
    """The image box (x1, y1, x2, y2) round 3D points (n x 4, homogeneous, odom) seen from
    `camera_pose` (optical frame -> odom) through the pinhole `cam` (fx, fy, cx, cy)."""
    p = (np.linalg.inv(np.asarray(camera_pose, dtype=float)) @ np.asarray(corners_odom, dtype=float).T).T
    u, v = cam.cx + cam.fx * p[:, 0] / p[:, 2], cam.cy + cam.fy * p[:, 1] / p[:, 2]
    return float(u.min()), float(v.min()), float(u.max()), float(v.max())


def cuboid_corners(centre_xy, half_xy: float, top_z: float) -> np.ndarray:
    """The eight corners (homogeneous, odom) of a square cuboid standing on the floor."""
    return np.array([[centre_xy[0] + sx * half_xy, centre_xy[1] + sy * half_xy, z, 1.0]
                     for sx in (-1, 1) for sy in (-1, 1) for z in (0.0, top_z)])


async def tick_until(tree, cond, timeout=20.0, period=0.04):
    """Tick `tree` until `cond()` holds; fails the test after `timeout` seconds."""
    import asyncio
    deadline = asyncio.get_running_loop().time() + timeout
    while not cond():
        assert asyncio.get_running_loop().time() < deadline, "condition not reached in time"
        tree.tick()
        await asyncio.sleep(period)


async def run_leaf(leaf, services, seconds=60.0):
    """Tick a tree of `leaf` alone (set up with `services`) until it ends; its status. AssertionError
    when it still runs after `seconds`."""
    tree = py_trees.trees.BehaviourTree(leaf)
    tree.setup(services=services)
    loop = asyncio.get_running_loop()
    end = loop.time() + seconds
    while loop.time() < end:
        tree.tick()
        if leaf.status != py_trees.common.Status.RUNNING:
            return leaf.status
        await asyncio.sleep(0.05)
    raise AssertionError(f"{leaf.name} still running after {seconds} s")


def looking_down(height_m=0.5):
    """A camera pose in odom looking straight down from `height_m` (image x along odom x)."""
    pose = np.diag([1.0, -1.0, -1.0, 1.0])
    pose[2, 3] = height_m
    return pose


def kill_mission_main(endpoint: str, store_dir: str) -> None:
    """A mission process for the kill test: moves the base, fails, is annotated (a person thread),
    re-fitted, retried — forever, writing the store all the time — until it is killed."""
    import asyncio
    import threading
    import time

    import py_trees

    from app.annotators import HumanAnnotator
    from app.config import load_config
    from app.missions import store_saver
    from app.runner import MissionRunner
    from app.tfod_store import TfodStore
    from behaviours.blackboard import init_blackboard
    from behaviours.mission_loop import MissionLoop
    from behaviours.services import MissionServices
    from behaviours.tfod import TfodLearner, TfodOnFailure
    from drivers.zenoh_driver import ZenohDriver

    cfg = load_config()
    store = TfodStore(store_dir)

    def person():
        while True:
            for image in store.pending():
                store.annotate(image["id"], [(5, 5, 50, 40, "mug")])
            time.sleep(0.05)

    threading.Thread(target=person, daemon=True).start()
    version = [0]

    async def refit():
        version[0] += 1
        await asyncio.sleep(0.05)
        return version[0], 0.05

    async def main():
        init_blackboard()
        async with ZenohDriver(cfg.robot, cfg.zenoh, endpoint) as driver:
            learner = TfodLearner(save=store_saver(store), annotate=HumanAnnotator(store, poll_s=0.05).annotate,
                                  refit=refit, detector_version=lambda: version[0], robot_pose=driver.base_pose)
            services = MissionServices(cfg=cfg, driver=driver, perception=None, learner=learner)
            root = MissionLoop(py_trees.composites.Sequence("Pass", memory=True, children=[
                TfodOnFailure("servo", Mover())]), max_attempts=10**6, max_passes_per_object=10**6)
            print("running", flush=True)
            await MissionRunner(root, services, print_tree=False).run()

    asyncio.run(main())


if __name__ == "__main__":
    import sys as _sys
    if _sys.argv[1] == "kill-mission":
        kill_mission_main(_sys.argv[2], _sys.argv[3])


def rotation_views(top_odom, start_pose, cam, n=7, jitter_px=0.0, rng=None):
    """Boxes (x1, y1, x2, y2) of a 4 cm top and the camera poses while the camera turns through pi/2
    about the gripper axis, as Grasp turns it (behaviours/grasp.py rotation_about_axis)."""
    from behaviours.grasp import grasp_offset_in_camera, rotation_about_axis
    from drivers.se3 import exp6
    offset = grasp_offset_in_camera()
    boxes, poses = [], []
    for k in range(n):
        move = rotation_about_axis(k * (math.pi / 2) / (n - 1), offset)
        pose = start_pose @ exp6(np.concatenate([move[:3], move[3:]])) if k else start_pose
        q = np.linalg.inv(pose) @ np.append(top_odom, 1.0)
        u, v = cam.cx + cam.fx * q[0] / q[2], cam.cy + cam.fy * q[1] / q[2]
        if rng is not None:
            u, v = u + rng.normal(0, jitter_px), v + rng.normal(0, jitter_px)
        half = cam.fx * 0.02 / q[2]
        boxes.append((u - half, v - half, u + half, v + half))
        poses.append(pose)
    return boxes, poses


class RotatingWorld:
    """Robot and detector in one (for Grasp and CloseAtDepth): a camera `cam` looking straight down (pose
    in odom, moved as commanded) over a square-topped block standing on the floor; every detection is
    the box of the block's top face. The gripper holds the block when the fingertips close within its
    top face and between its top and its bottom."""

    def __init__(self, cam, camera_height_m: float, top_xy=(0.0, 0.06), width_m=0.05, height_m=0.04):
        self.cam = cam
        self.pose = looking_down(camera_height_m)
        self.top = np.array([top_xy[0], top_xy[1], height_m])
        self.width, self.height = width_m, height_m
        self.stamp, self.q, self.closed_at, self.held = 0.0, 0.0, None, False
        self.partial_boxes = False                         # half boxes in 4 of the 7 rotation views
        self.unseen = None                                 # (from, to) rad of the turn with no detection
        self.blocked = 0                                   # this many closings leave the fingers where they opened
        self.closings = []                                 # (camera yaw, fingertip point) of every closing
        self.aborted = None                                # the TaskAborted Grasp ended in

    def camera_pose(self, camera="hand"):
        return self.pose.copy()

    async def move_camera_by(self, delta, speed=None, timeout=20.0):
        self.pose = self.pose @ exp6(np.asarray(delta, dtype=float))
        return np.asarray(delta, dtype=float)

    async def move_camera(self, v):
        self.pose = self.pose @ exp6(0.04 * np.asarray(v, dtype=float))   # held for one frame period (25 Hz)

    async def stop(self):
        pass

    async def open_gripper(self, width_m=None):
        self.q = kinematics.hand_motor_position(0.1)

    def joint_state(self):
        return SimpleNamespace(stamp=self.stamp, position={"hand_motor_joint": self.q})

    async def latest_frame(self, camera, newer_than=None, timeout=None):
        self.stamp += 0.04
        return Frame(image=np.zeros((self.cam.height, self.cam.width, 3), np.uint8), stamp=self.stamp,
                     camera_pose=self.camera_pose())

    def box(self, pose):
        half = self.width / 2
        corners = [self.top + [sx * half, sy * half, 0.0] for sx in (-1, 1) for sy in (-1, 1)]
        q = np.array([(np.linalg.inv(pose) @ np.append(c, 1.0))[:3] for c in corners])
        cam = self.cam
        u, v = cam.cx + cam.fx * q[:, 0] / q[:, 2], cam.cy + cam.fy * q[:, 1] / q[:, 2]
        return (u.min(), v.min(), u.max(), v.max())

    async def detect(self, frame, labels=None, min_score=None, near=None):
        x1, y1, x2, y2 = self.box(frame.camera_pose)
        turned = abs(float(np.arctan2(frame.camera_pose[1, 0], frame.camera_pose[0, 0])))
        if self.partial_boxes and (0.2 < turned < 0.6 or 1.0 < turned < 1.4):
            x2 = (x1 + x2) / 2                            # a partial box: the block's left half
        if self.unseen is not None and self.unseen[0] < turned < self.unseen[1]:
            return []
        return [Detection(box=(x1, y1, x2, y2), label="block", score=0.95)]

    def fingertips(self) -> np.ndarray:
        """Where the closing fingertips are (world), from the camera pose."""
        return (self.pose @ np.append(grasp_offset_in_camera()[:2].tolist() + [fingertip_depth_in_camera()], 1.0))[:3]

    async def grasp(self, force_n=None):
        tips = self.fingertips()
        self.closed_at = tips - self.top
        self.closings.append((float(np.arctan2(self.pose[1, 0], self.pose[0, 0])), tips))
        if self.blocked:
            self.blocked -= 1
            return GraspResult(held=True, opening_m=kinematics.gripper_opening_m(self.q))
        between = np.all(np.abs(self.closed_at[:2]) < self.width / 2)
        held = self.held = bool(between and -self.height < self.closed_at[2] < 0)
        self.q = kinematics.hand_motor_position(self.width if held else 0.0)
        return GraspResult(held=held, opening_m=self.width if held else 0.0)
