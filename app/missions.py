"""`clickbot run tidy-up` and `clickbot run sentry`: the missions, wired to robot, detector and TFOD.

tidy-up starts from no annotation at all (a fresh TFOD store unless --store names one with prior
examples): the robot learns the objects through task-focused failures and picks every object into
its bin. The report JSON has the columns of the paper's table "Task-Focused Few-Shot Annotation
Results": objects with their stages, examples per task, clicks, annotation / robot / training /
wall seconds. With the simulator, a scorer (app/bench/mission_score.py) checks the stages against
ground truth and adds a `scored` block; the mission itself never sees it.

sentry: Find without its failure criterion, repeated every find.sentry_period_s, manipulating what
it finds; empty views make no examples.
"""
from __future__ import annotations

import asyncio
import json
import logging
import threading
import time
from pathlib import Path

import numpy as np

from app.atomic_file import write_json_atomic

log = logging.getLogger(__name__)


# -- detector as the mission sees it ------------------------------------------------------------
class MissionDetector:
    """The detector D for one mission: starts with no classes, refitted on all of E by the Trainer.

    `fit` is the Trainer's fit function: it fits a fresh detector from the base model on E,
    saves the next versioned checkpoint (its version is the detector's), and swaps the
    mission over to it atomically (predictions never see a half-fitted model).
    """

    def __init__(self, cfg, fit_overrides: dict | None = None):
        import torch

        from models.detector import detector_from

        torch.set_num_threads(1)                  # 2 cores: the simulator renders on the other (2 threads oversubscribe and collapse)
        self.cfg = cfg
        self._det = detector_from(cfg.detector)
        self._version = 0
        self._lock = threading.Lock()
        self.fit_overrides = dict(fit_overrides or {})
        self.fits: list[dict] = []

    def predict(self, image, threshold: float | None = None):
        with self._lock:
            det = self._det
        return det.predict(image, threshold)

    @property
    def version(self) -> int:
        return self._version

    @property
    def classes(self) -> list[str]:
        return list(self._det.classes)

    def fit(self, coco: dict, image_root: Path, checkpoint_dir: Path, progress, cancel) -> int:
        from app.trainer import fit_and_save

        # the checkpoint file's version, so a mission resumed on a store goes on from its checkpoints
        det, version, report = fit_and_save(self.cfg, coco, image_root, checkpoint_dir, progress, cancel,
                                            **self.fit_overrides)
        with self._lock:
            self._det, self._version = det, version
        self.fits.append({"version": version, "seconds": round(report.seconds, 2), "images": report.images
                          if hasattr(report, "images") else None, "classes": list(det.classes)})
        return version


# -- wiring --------------------------------------------------------------------------------------
def store_saver(store):
    """The TFOD learner's `save`: a failure's images into the store with task, reason, time, pose, version."""
    def save(failure, robot_pose, version):
        return store.add_failure([im.image for im in failure.images], failure.task, failure.reason,
                                 stamp=failure.images[-1].stamp, robot_pose=robot_pose, detector_version=version,
                                 extra={"stamps": [im.stamp for im in failure.images],
                                        "labels": list(failure.labels),
                                        "camera_poses": [np.asarray(im.camera_pose).tolist() for im in failure.images]})
    return save


def _mission_config(args, cfg):
    """cfg with --scene / --seed applied (the simulator the mission starts)."""
    update = {}
    if getattr(args, "scene", None):
        update["scene"] = args.scene
    if getattr(args, "seed", None) is not None:
        update["seed"] = int(args.seed)
    if update:
        from sim_driver.scenes import SCENES
        if update.get("scene", cfg.sim.scene) not in SCENES:
            raise SystemExit(f"--scene {update['scene']!r}: unknown scene; known: {', '.join(SCENES)}")
        cfg = cfg.model_copy(update={"sim": cfg.sim.model_copy(update=update)})
    return cfg


def _store_dir(args, cfg, mission: str) -> Path:
    if getattr(args, "store", None):
        return Path(args.store)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path(cfg.tfod.store_dir) / f"{mission}-{cfg.sim.scene}-{cfg.sim.seed}-{stamp}"


def build_report(mission_log, store, scorer=None, scene_objects=None, wall_seconds=0.0, runner=None,
                 extra=None) -> dict:
    counters = store.counters()
    annotated_by_task = {t: 0 for t in ("find", "servo", "depth", "grasp", "place")}
    for image in store.images("annotated"):
        annotated_by_task[image["task"]] = annotated_by_task.get(image["task"], 0) + 1
    names = list(scene_objects or []) + [n for n in mission_log.objects if n not in (scene_objects or [])]
    objects = []
    for name in names:
        rec = mission_log.objects.get(name)
        row = rec.as_report() if rec else {"name": name, "found": False, "servoed": False, "depth": False,
                                           "grasped": False, "placed": False, "attempts": 0,
                                           "robot_seconds": 0.0, "wall_seconds": None}
        objects.append(row)
    n_obj = max(1, len(names))
    report = {
        "objects": objects,
        "examples": annotated_by_task,
        "negatives": counters["images"].get("negative", 0),
        "pending": counters["images"].get("pending", 0),
        "clicks": counters["clicks"],
        "annotation_seconds": counters["annotation_seconds"],
        "robot_seconds": round(mission_log.robot_seconds, 2),
        "training_seconds": round(mission_log.training_seconds, 2),
        "wall_seconds": round(wall_seconds, 2),
        "per_object": {"clicks": round(counters["clicks"] / n_obj, 2),
                       "annotation_seconds": round(counters["annotation_seconds"] / n_obj, 2),
                       "robot_seconds": round(mission_log.robot_seconds / n_obj, 2),
                       "training_seconds": round(mission_log.training_seconds / n_obj, 2),
                       "wall_seconds": round(wall_seconds / n_obj, 2)},
        "updates": [vars(u) for u in mission_log.updates],
        "depth_runs": mission_log.depth_runs,
        "store": str(store.root),
    }
    if runner is not None:
        report["passes"] = getattr(runner.root, "passes", None)
        report["ticks"] = runner.ticks
        report["swaps"] = runner.swaps
        report["stopped"] = runner.stop_reason
    if scorer is not None:
        report["scored"] = scorer.summary()
    if extra:
        report.update(extra)
    return report


async def run_mission(args, cfg, mission: str) -> int:
    from py_trees.common import Status

    from app.annotators import HumanAnnotator, OracleAnnotator
    from app.hot_swap import SwapListener
    from app.runner import MissionRunner
    from app.tfod_store import TfodStore
    from app.trainer import Trainer
    from behaviours.place import build_place
    from behaviours.services import MissionServices, Perception
    from behaviours.tfod import TfodLearner
    from behaviours.tree import init_blackboard, sentry_tree, tidy_up_tree
    from drivers.factory import make_driver

    cfg = _mission_config(args, cfg)
    store_dir = _store_dir(args, cfg, mission)
    store = TfodStore(store_dir, seconds_per_box=cfg.tfod.seconds_per_box,
                      allow_new_classes=cfg.annotation.allow_new_classes)
    detector = MissionDetector(cfg)
    trainer = Trainer(store, store_dir / "checkpoints", detector.fit)
    if store.examples().coco["annotations"]:
        log.info("store %s holds prior annotation: fitting on it first", store_dir)
        trainer.submit("prior annotation")
        await trainer.wait_async()
    t_start = time.monotonic()
    driver = (make_driver(cfg, start_sim=True, mode=cfg.mission.sim_mode) if cfg.robot.kind == "sim"
              else make_driver(cfg))
    sim = scorer = server = None
    report_path = getattr(args, "report", None)
    mission_log = init_blackboard()
    runner = None
    scene_objects: list[str] = []
    try:
        await driver.connect()
        if cfg.robot.kind == "sim":
            from app.bench.mission_score import MissionScorer
            from drivers.sim_services import SimServices
            sim = SimServices(cfg, endpoint=getattr(driver, "endpoint", None))
            scorer = MissionScorer(sim, cfg)
            if cfg.mission.sim_keep_targets or cfg.mission.sim_keep_labels:
                from app.bench.mission_score import prune_scene
                scene_objects = prune_scene(sim, cfg.mission.sim_keep_targets, cfg.mission.sim_keep_labels)
            else:
                scene_objects = [o.label for o in sim.object_poses().objects if o.kind in ("object", "cup")]
            scorer.remember_start()
        if args.annotator == "oracle":
            if sim is None:
                raise SystemExit("--annotator oracle needs the simulator (robot.kind: sim)")
            annotator = OracleAnnotator(store, sim, cfg)
        else:
            from app.annotation_server import Monitor, start_server
            monitor = Monitor()
            server = start_server(store, host=cfg.annotation.host, port=cfg.annotation.port, trainer=trainer,
                                  monitor=monitor, cfg=cfg)
            print(f"annotation page: {server.url}", flush=True)
            annotator = HumanAnnotator(store)

        if cfg.mission.detector == "oracle":
            if sim is None:
                raise SystemExit("mission.detector: oracle needs the simulator")
            from app.bench.mission_score import OracleBoxesDetector
            log.warning("ABLATION: detections are the simulator's ground-truth boxes (mission.detector=oracle)")
            perception = Perception(OracleBoxesDetector(sim, cfg, cfg.mission.oracle_min_visible))
        else:
            perception = Perception(detector, cfg.detector.confidence, cfg.detector.zoom, cfg.detector.zoom_below_px)
        original_detect = perception.detect
        recorder = None
        if getattr(args, "record", None):
            from app.recorder import FrameRecorder
            recorder = FrameRecorder(args.record)

        async def detect_and_remember(frame, labels=None, min_score=None, near=None):
            annotator.remember(frame)
            dets = await original_detect(frame, labels, min_score, near)
            if recorder is not None and runner is not None:
                tip = runner.root.tip()
                recorder.record(frame, perception.latest[1], tip.name if tip else None)
            return dets
        perception.detect = detect_and_remember

        async def refit() -> tuple[int, float]:
            t0 = time.monotonic()
            if cfg.mission.detector == "oracle":       # ablation: the learned detector is not used, don't fit it
                return perception.version, 0.0
            if not trainer.busy:
                trainer.submit("TFOD update")
            progress = await trainer.wait_async()
            if progress["state"] == "cancelled":   # the mission is stopping (Ctrl-C): end the TFOD step quietly
                raise asyncio.CancelledError("detector refit cancelled")
            if progress["state"] != "done":
                raise RuntimeError(f"detector refit {progress['state']}: {progress.get('error')}")
            return detector.version, time.monotonic() - t0

        learner = TfodLearner(save=store_saver(store), annotate=annotator.annotate, refit=refit,
                              detector_version=lambda: detector.version, robot_pose=driver.base_pose)
        services = MissionServices(cfg=cfg, driver=driver, perception=perception, learner=learner,
                                   lplus_path=Path(cfg.mission.lplus_file),
                                   on_event=scorer.on_event if scorer else None,
                                   placement_variant=cfg.place.variant)
        root = tidy_up_tree(cfg) if mission == "tidy-up" else sentry_tree(cfg)
        from drivers.zenoh_session import open_session
        swap_session = open_session(cfg, "driver", getattr(driver, "endpoint", None))
        swap = SwapListener(cfg, session=swap_session)

        def on_tick(r, frame):
            if server is not None:
                f, dets = perception.latest
                server.monitor.update(tree=r.root, frame=f, detections=dets,
                                      counters={**store.counters(), "picks": sum(
                                          1 for o in mission_log.objects.values() if o.placed)})

        runner = MissionRunner(root, services, swap_listener=swap, place_factory=lambda v: build_place(v, cfg),
                               max_seconds=getattr(args, "max_seconds", None), on_tick=on_tick)
        try:
            status = await runner.run()
        finally:
            swap.close()
            swap_session.close()
        log.info("%s finished: %s", mission, status.name)
        if status == Status.FAILURE:              # the robot is stuck (behaviours/mission_loop.py)
            runner.request_stop(getattr(root, "stop_reason", None) or "the mission tree failed")
            return 1
        return 0
    finally:
        trainer.close(cancel=True)
        mission_log.training_seconds = sum(f["seconds"] for f in detector.fits)
        if report_path:
            report = build_report(mission_log, store, scorer, scene_objects, time.monotonic() - t_start, runner,
                                  extra={"mission": mission, "scene": cfg.sim.scene, "seed": cfg.sim.seed,
                                         "annotator": args.annotator, "detector": cfg.mission.detector,
                                         "detector_fits": detector.fits})
            write_json_atomic(report_path, report)
            print(json.dumps({k: report[k] for k in ("examples", "clicks", "annotation_seconds", "robot_seconds",
                                                       "training_seconds", "wall_seconds")}), flush=True)
        try:
            await driver.close()
        except Exception as exc:
            log.warning("driver close: %s", exc)
        if sim is not None:
            sim.close()
        if server is not None:
            server.stop()


def tidy_up(args, cfg) -> int:
    return asyncio.run(run_mission(args, cfg, "tidy-up"))


def sentry(args, cfg) -> int:
    return asyncio.run(run_mission(args, cfg, "sentry"))
