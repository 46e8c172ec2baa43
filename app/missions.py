"""The mission composition root: `clickbot run tidy-up` and `clickbot run sentry`.

A `Mission` wires one robot, its detector, the TFOD store, trainer and annotator and the behaviour
tree, ticks the tree until it ends and writes the report (app/mission_report.py).

tidy-up starts from no annotation at all (a fresh TFOD store unless the spec names one with prior
examples): the robot learns the objects through task-focused failures and picks every object
into its bin. sentry: Find without its failure criterion, repeated every find.sentry_period_s,
manipulating what it finds; empty views make no examples. vosvs: the VOSVS benchmark's attempt per
object (Find, Servo, Depth, the gripper closed at the estimated depth; `clickbot bench vosvs`).

The mission sees only the robot interface. In simulation the CLI may add an `Evaluation`
(app/evaluation/): the sim oracle that plays the annotating person, the ground-truth-boxes
ablation detector and the scorer. It is the one door to simulator ground truth, handed in from
outside; nothing here imports it.
"""
from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Protocol

import numpy as np
from py_trees.common import Status

from app.annotation_server import Monitor, start_server
from app.annotators import Annotator, HumanAnnotator
from app.hot_swap import SwapListener
from app.mission_detector import MissionDetector
from app.mission_recording import MissionRecording, detection_context, run_log_path
from app.mission_report import build_report
from app.recorder import FrameRecorder
from app.runner import MissionRunner
from app.tfod_store import TfodStore
from app.trainer import Trainer
from behaviours.mission_loop import LoopLimits
from behaviours.place import build_place
from behaviours.services import DetectorSource, MissionServices, Perception
from behaviours.tfod import TfodLearner
from behaviours.tree import init_blackboard, sentry_tree, tidy_up_tree, vosvs_tree
from drivers.atomic_file import write_json_atomic
from drivers.factory import make_driver
from drivers.interface import Frame, RobotDriver
from drivers.zenoh_session import open_session

log = logging.getLogger(__name__)

MissionKind = Literal["tidy-up", "sentry", "vosvs"]
TREES = {"tidy-up": tidy_up_tree, "sentry": sentry_tree, "vosvs": vosvs_tree}   # the tree of each kind
REFIT_ATTEMPTS = 2          # a TFOD update whose fit fails is tried once more before the mission stops


@dataclass(frozen=True)
class MissionSpec:
    """What to run, as the CLI parsed it; the robot, scene and tuning come from the config."""

    kind: MissionKind = "tidy-up"
    annotator: Literal["oracle", "web"] = "oracle"   # oracle: the simulator plays the person
    report: Path | None = None                       # write the mission report JSON here
    store: Path | None = None                        # TFOD store folder (default: a new one in tfod.store_dir)
    max_seconds: float | None = None                 # stop after this much wall time
    record: Path | None = None                       # save hand-camera frames with their detections here
    monitor: bool = False                            # serve the live monitor (with the web annotator: always)
    log: Path | None = None                          # the MCAP run log (default: beside the report, else
                                                     # run_log.folder/<mission>/mission.mcap)


class Evaluation(Protocol):
    """What the simulator adds to a mission: the only parts that read ground truth (app/evaluation/)."""

    async def start(self, endpoint: str) -> list[str]:
        """Once the robot is connected on `endpoint`: set up the scene; returns its task objects."""

    def annotator(self, store: TfodStore) -> Annotator:
        """The annotator that plays the person from ground truth."""

    def detector(self) -> DetectorSource | None:
        """A detector to use instead of the learned one (a benchmark ablation), or None."""

    def remember(self, frame: Frame, detections: list) -> None:
        """Every frame the detector ran on (the oracle keeps its ground truth while it lasts)."""

    async def on_event(self, stage: str, label: str) -> None:
        """A mission stage happened to the object `label` (found, servoed, depth, closed, ...)."""

    def summary(self) -> dict:
        """The `scored` block of the report."""

    def close(self) -> None: ...


def store_saver(store: TfodStore):
    """The TFOD learner's `save`: a failure's images into the store with task, reason, time, pose, version."""
    def save(failure, robot_pose, version):
        return store.add_failure([im.image for im in failure.images], failure.task, failure.reason,
                                 stamp=failure.images[-1].stamp, robot_pose=robot_pose, detector_version=version,
                                 camera=failure.images[-1].camera,
                                 extra={"stamps": [im.stamp for im in failure.images],
                                        "labels": list(failure.labels),
                                        "camera_poses": [np.asarray(im.camera_pose).tolist() for im in failure.images]})
    return save


def mission_name(cfg, kind: MissionKind) -> str:
    """`<kind>-<scene>-<seed>-<time>`: the folder name of a mission's store and run log."""
    return f"{kind}-{cfg.sim.scene}-{cfg.sim.seed}-{time.strftime('%Y%m%d-%H%M%S')}"


def default_store_dir(cfg, kind: MissionKind) -> Path:
    """A new store folder per mission: `<tfod.store_dir>/<mission name>`."""
    return Path(cfg.tfod.store_dir) / mission_name(cfg, kind)


def open_recording(spec: MissionSpec, cfg, store: Path) -> MissionRecording | None:
    """The mission's run log (None when `run_log.enabled` is off and the spec names none)."""
    if spec.log is None and not cfg.run_log.enabled:
        return None
    name = mission_name(cfg, spec.kind)
    return MissionRecording(run_log_path(cfg, spec.report, spec.log, name), cfg,
                            {"mission": spec.kind, "scene": cfg.sim.scene, "seed": cfg.sim.seed,
                             "robot": cfg.robot.kind, "detector": cfg.mission.detector, "store": str(store)})


class Mission:
    """One mission of `spec` on the robot `cfg` describes, optionally evaluated in simulation."""

    def __init__(self, spec: MissionSpec, cfg, evaluation: Evaluation | None = None):
        if spec.annotator == "oracle" and evaluation is None:
            raise SystemExit("--annotator oracle needs the simulator (robot.kind: sim)")
        if cfg.mission.detector == "oracle" and evaluation is None:
            raise SystemExit("mission.detector: oracle needs the simulator")
        self.spec, self.cfg, self.evaluation = spec, cfg, evaluation
        store_dir = spec.store or default_store_dir(cfg, spec.kind)
        self.store = TfodStore(store_dir, seconds_per_box=cfg.tfod.seconds_per_box,
                               allow_new_classes=cfg.annotation.allow_new_classes)
        self.detector = MissionDetector(cfg)
        self.trainer = Trainer(self.store, store_dir / "checkpoints", self.detector.fit)
        self.mission_log = init_blackboard()
        self.perception: Perception | None = None
        self.runner: MissionRunner | None = None
        self.server = None
        self.scene_objects: list[str] = []
        self.driver: RobotDriver | None = None
        self.connected_at: float | None = None      # monotonic time the robot answered
        self.recording: MissionRecording | None = None

    # -- the run ---------------------------------------------------------------------------------
    async def run(self) -> int:
        """Run the mission to its end; 0 when the tree succeeded, 1 when the robot was stuck."""
        self.recording = open_recording(self.spec, self.cfg, self.store.root)
        handler = self.recording.log.handler() if self.recording else None
        if handler:
            logging.getLogger().addHandler(handler)
            log.info("run log: %s", self.recording.path)
        try:
            return await self._run()
        finally:
            if handler:
                logging.getLogger().removeHandler(handler)
                self.recording.close()

    async def _run(self) -> int:
        if self.store.examples().coco["annotations"]:
            log.info("store %s holds prior annotation: fitting on it first", self.store.root)
            self.trainer.submit("prior annotation")
            await self.trainer.wait_async()
            self._tfod_event("fit", reason="prior annotation", version=self.detector.version)
        t_start = time.monotonic()
        driver = self.driver = self._driver()
        if self.recording:
            driver.add_tap(self.recording.log.wire)
            self.mission_log.listeners.append(self.recording.signal)
        try:
            await driver.connect()
            self.connected_at = time.monotonic()
            if self.evaluation is not None:
                self.scene_objects = await self.evaluation.start(driver.endpoint)
            services = self._services(driver, self._annotator())
            return await self._tick(services, driver)
        finally:
            self.trainer.close(cancel=True)
            self.mission_log.training_seconds = sum(f["seconds"] for f in self.detector.fits)
            if self.spec.report:
                self._write_report(time.monotonic() - t_start)
            try:
                await driver.close()
            except Exception as exc:
                log.warning("driver close: %s", exc)
            if self.evaluation is not None:
                self.evaluation.close()
            if self.server is not None:
                self.server.stop()

    def _driver(self) -> RobotDriver:
        cfg = self.cfg
        if cfg.robot.kind != "sim":
            return make_driver(cfg.robot, cfg.zenoh)
        sim = cfg.sim.model_copy(update={"mode": cfg.mission.sim_mode})   # the simulator runs like the robot
        return make_driver(cfg.robot, cfg.zenoh, sim, start_sim=True, startup_timeout_s=cfg.sim.startup_timeout_s)

    def _annotator(self) -> Annotator:
        if self.spec.annotator == "oracle":
            if self.spec.monitor:
                try:
                    self._serve()
                except RuntimeError as exc:     # the oracle needs no page: the mission goes on without it
                    log.warning("no live monitor: %s", exc)
            return self.evaluation.annotator(self.store)
        self._serve()
        return HumanAnnotator(self.store)

    def _serve(self) -> None:
        """The annotation page and the live monitor, one server."""
        self.server = start_server(self.store, host=self.cfg.annotation.host, port=self.cfg.annotation.port,
                                   trainer=self.trainer, monitor=Monitor(), cfg=self.cfg)
        self.mission_log.listeners.append(self.server.monitor.add_point)
        url = self.server.url.split("?")[0]
        print(f"annotation page: {self.server.url}\nlive monitor:    {url}monitor", flush=True)

    def _perception(self) -> Perception:
        cfg = self.cfg
        ablation = self.evaluation.detector() if self.evaluation is not None else None
        if ablation is not None:
            log.warning("ABLATION: detections are the simulator's ground-truth boxes (mission.detector=oracle)")
            perception = Perception(ablation)
        else:
            perception = Perception(self.detector, cfg.detector.confidence, cfg.detector.zoom,
                                    cfg.detector.zoom_below_px)
        if self.evaluation is not None:
            perception.observers.append(self.evaluation.remember)
        if self.recording:
            perception.observers.append(lambda frame, dets: self.recording.log.detections(
                frame, dets, **detection_context(self.runner, self.perception)))
        if self.spec.record:
            recorder = FrameRecorder(self.spec.record)

            def record(frame, detections) -> None:
                if self.runner is not None:
                    tip = self.runner.root.tip()
                    recorder.record(frame, detections, tip.name if tip else None)
            perception.observers.append(record)
        return perception

    async def _refit(self) -> tuple[int, float]:
        """The TFOD learner's refit: the detector fitted on all of E; (its version, seconds)."""
        t0 = time.monotonic()
        if self.perception.detector is not self.detector:   # the ablation's boxes: the learned detector is unused
            return self.perception.version, 0.0
        errors = []
        for attempt in range(REFIT_ATTEMPTS):   # a failed fit leaves the last checkpoint; it is tried once more
            if attempt or not self.trainer.busy:
                self.trainer.submit("TFOD update" if not attempt else "TFOD update (retry after a failed fit)")
            progress = await self.trainer.wait_async()
            if progress["state"] == "cancelled":   # the mission is stopping (Ctrl-C): end the TFOD step quietly
                raise asyncio.CancelledError("detector refit cancelled")
            if progress["state"] == "done":
                self._tfod_event("fit", version=self.detector.version, seconds=round(time.monotonic() - t0, 1))
                return self.detector.version, time.monotonic() - t0
            errors.append(f"{progress['state']}: {progress.get('error')}")
            log.warning("detector refit %s (%s); the detector stays at version %s", progress["state"],
                        progress.get("error"), self.detector.version)
        raise RuntimeError(f"detector refit failed {len(errors)} times: {'; '.join(errors)}")

    def _services(self, driver: RobotDriver, annotator: Annotator) -> MissionServices:
        self.perception = self._perception()
        # the robot waits for the person and the fit: in a stepped simulation that takes no robot time;
        # while it fits, the hand camera may pause (no frame is needed; a simulator's renderer is idle)
        save, annotate = store_saver(self.store), annotator.annotate
        if self.recording:
            save, annotate = self.recording.saving(save), self.recording.annotating(annotate)
        refit = _holding_time(driver, self._refit, pause_camera=self.cfg.mission.pause_camera_to_fit)
        learner = TfodLearner(save=save, annotate=_holding_time(driver, annotate), refit=refit,
                              detector_version=lambda: self.detector.version, robot_pose=driver.base_pose,
                              enabled=self.cfg.tfod.updates)
        return MissionServices(cfg=self.cfg, driver=driver, perception=self.perception, learner=learner,
                               lplus_path=Path(self.cfg.mission.lplus_file),
                               on_event=self.evaluation.on_event if self.evaluation is not None else None,
                               placement_variant=self.cfg.place.variant)

    async def _tick(self, services: MissionServices, driver: RobotDriver) -> int:
        """Tick the mission's tree until it ends (hot-swaps of Place applied between ticks)."""
        cfg = self.cfg
        limits = LoopLimits(cfg.mission.max_attempts, cfg.mission.max_passes_per_object, cfg.mission.max_errors_in_row,
                            cfg.mission.max_updates_in_row, cfg.mission.revisit_skipped)
        root = TREES[self.spec.kind](cfg, limits)
        swap_session = open_session(cfg.zenoh, "driver", driver.endpoint)
        swap = SwapListener(cfg, session=swap_session)
        self.runner = MissionRunner(root, services, swap_listener=swap, place_factory=lambda v: build_place(v, cfg),
                                    max_seconds=self.spec.max_seconds, on_tick=self._on_tick)
        try:
            status = await self.runner.run()
        finally:
            swap.close()
            swap_session.close()
        log.info("%s finished: %s", self.spec.kind, status.name)
        if status == Status.FAILURE:              # the robot is stuck (behaviours/mission_loop.py)
            self.runner.request_stop(getattr(root, "stop_reason", None) or "the mission tree failed")
            return 1
        return 0

    def _tfod_event(self, event: str, **fields) -> None:
        if self.recording:
            self.recording.tfod_event(event, **fields)

    def _on_tick(self, runner: MissionRunner, frame) -> None:
        if self.recording:
            self.recording.tick(runner, frame, self.mission_log)
        if self.server is not None:
            f, dets = self.perception.latest
            picks = sum(1 for o in self.mission_log.objects.values() if o.placed)
            self.server.monitor.update(tree=runner.root, frame=f, detections=dets,
                                       counters={**self.store.counters(), "picks": picks})

    def _link(self) -> dict | None:
        """What arrived from the robot (drivers/zenoh_transport.py DriverStats) and the hand-camera rate
        while it streamed (the fits' camera pauses left out)."""
        stats = getattr(self.driver, "stats", None)
        if stats is None or self.connected_at is None:
            return None
        seconds = time.monotonic() - self.connected_at
        streaming = seconds - stats.hand_paused_s
        return {**stats.as_dict(), "seconds": round(seconds, 1),
                "hand_rate_hz": round(stats.received["hand_image"] / max(streaming, 1e-9), 2)}

    def _perception_stats(self) -> dict | None:
        """Detector calls and the wall time they took (the zoomed second looks included)."""
        p = self.perception
        if p is None:
            return None
        return {"calls": p.calls, "seconds": round(p.seconds, 2),
                "ms_per_call": round(1000 * p.seconds / max(p.calls, 1), 1)}

    def _write_report(self, wall_seconds: float) -> None:
        cfg = self.cfg
        scored = self.evaluation.summary() if self.evaluation is not None else None
        report = build_report(self.mission_log, self.store, scored, self.scene_objects, wall_seconds, self.runner,
                              extra={"mission": self.spec.kind, "scene": cfg.sim.scene, "seed": cfg.sim.seed,
                                     "annotator": self.spec.annotator, "detector": cfg.mission.detector,
                                     "detector_fits": self.detector.fits, "link": self._link(),
                                     "perception": self._perception_stats()})
        if self.recording:              # the log is closed first, so the report holds its counts
            report["run_log"] = self.recording.close(scored)
        write_json_atomic(self.spec.report, report)
        print(json.dumps({k: report[k] for k in ("examples", "clicks", "annotation_seconds", "robot_seconds",
                                                   "training_seconds", "wall_seconds")}), flush=True)


async def run_mission(spec: MissionSpec, cfg, evaluation: Evaluation | None = None) -> int:
    """Run one mission (see `Mission`); the CLI's `clickbot run` calls this."""
    return await Mission(spec, cfg, evaluation).run()


def _holding_time(driver: RobotDriver, step, pause_camera: bool = False):
    """The coroutine function `step`, run with robot time held (`RobotDriver.hold_time`) and, with
    `pause_camera`, the hand camera paused (`RobotDriver.camera_paused`: a simulator leaves the CPU to a fit)."""
    async def held(*args, **kwargs):
        async with driver.hold_time(), (driver.camera_paused() if pause_camera else contextlib.nullcontext()):
            return await step(*args, **kwargs)
    return held
