"""`clickbot bench vs-learning`: learn visual servo control from detection in the simulator.

The paper's experiment (its VS-learning table and figure): a floor object under the hand camera,
detected by the project's few-shot detector fitted from ONE box (the "click", read from the
simulator's ground truth as the oracle annotator would draw it), then for each L+ update
formulation (models/vs_learning.FORMULATIONS) and trial: the 8-motion cycle of {-5, 0, 5} cm in x
and y, each motion's displacement measured by the driver (kinematics + odometry, so the real,
imprecise motion is what Δx is), one update per motion until ||ΔL+||_1 < 1e-6. Afterwards the
object is moved and the learned ClickBot controller must servo it back to s* within 5 px.

--oracle-boxes replaces the detector by the simulator's ground-truth box of the object passed
through the detector-noise model `ORACLE_NOISE` (each box edge + N(0, sigma_px), a detection
missed with probability miss_rate), stated in the JSON.

Each trial (a formulation's learning run, or a servo check) is kept in --out/trials.json as it
finishes: the same command resumes an interrupted run without redoing finished trials. The JSON
gives per formulation the mean and range of the updates and of each learned L+ entry; --plot the
paper's figure (learned entries per update).

The paper states the stop as ||ΔL+||_1 < 1e-6, but the run its figure plots (13 updates, its table's
13.6 comes from the same code) ends on a change of 6.1e-6, after one of 1.9e-5: that run stopped under a
threshold between the two, not under 1e-6 (tests/test_servo_updates.py replays the figure). Learning
runs under the configured `vs_learning.convergence`; the JSON also gives, per formulation, the updates
at each --looser-stops threshold (default `FIGURE_STOP` = 1e-5), read off the same runs' histories
(models/vs_learning.updates_to_converge), so the two stops are compared on the same trials.

Only this scorer touches ground truth (app/evaluation/sim_services.py): to stage the scene, to draw the
one click, and for --oracle-boxes; the learner sees detections and driver measurements only.
"""
from __future__ import annotations

import asyncio
import logging
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.bench import print_result
from app.bench.trials import TrialLog
from models.servo import FeatureTracker, control, feature_error
from models.vs_learning import ENTRY_NAMES, FORMULATIONS, LearningLost, ServoLearner, updates_to_converge

log = logging.getLogger(__name__)

ORACLE_NOISE = {"model": "tight ground-truth box (integer pixel edges, so +-0.5 px quantisation), each edge "
                         "+ N(0, sigma_px); a detection missed with probability miss_rate",
                "sigma_px": 0.1, "miss_rate": 0.02}
START_POSE = "grasp_view"          # hand camera straight down (drivers.kinematics)
ABOVE_OBJECT_M = 0.12              # camera this far above the object's top while learning (the paper's
                                   # learned 6e-4 m/px at f = 205.5 px means about 0.12 m)
SERVO_OFFSETS_M = 0.04             # how far the object is pushed before the servo check
SERVO_MAX_STEPS = 150
FIGURE_STOP = 1e-5                 # the round threshold between the paper's figure's last two changes
FRAME_HZ = 5.0                     # hand-camera rate in the bench: one frame per motion is all learning
                                   # needs, and 640x480 rendering is the simulator's main cost here


def bench_config(cfg, max_updates: int | None = None):
    """cfg with the hand camera at FRAME_HZ, a frame timeout that tolerates a loaded machine and, when
    given, the benchmark's own cap on updates (it counts updates, so it lets a run go on far past the
    mission's `vs_learning.max_updates`)."""
    cam = cfg.robot.hand_camera.model_copy(update={"rate_hz": FRAME_HZ})
    robot = cfg.robot.model_copy(update={"hand_camera": cam, "frame_timeout_s": max(cfg.robot.frame_timeout_s, 60.0)})
    update = {"robot": robot}
    if max_updates is not None:
        if max_updates < 1:
            raise ValueError(f"--max-updates must be >= 1, got {max_updates}")
        update["vs_learning"] = cfg.vs_learning.model_copy(update={"max_updates": int(max_updates)})
    return cfg.model_copy(update=update)


@dataclass(frozen=True)
class BenchDetection:
    box: tuple[float, float, float, float]
    label: str
    score: float


class Stage:
    """The staged experiment in the simulator: one object on the floor under the hand camera."""

    def __init__(self, cfg, driver, services, seed: int) -> None:
        self.cfg, self.driver, self.services, self.seed = cfg, driver, services, seed
        self.rng = np.random.default_rng(seed)
        self.target = None
        self.home_xy = None
        self.home_pose = None
        self.yaw = None

    async def setup(self) -> None:
        res = await asyncio.to_thread(self.services.reset, "vosvs", self.seed)
        floor = [o for o in res.objects if o.kind == "object" and o.position[2] < 0.08]
        if not floor:
            raise RuntimeError("vosvs scene has no object on the floor to learn on")
        self.target = floor[0]
        for i, o in enumerate(res.objects):              # clear everything else out of view
            if o.id != self.target.id:
                await asyncio.to_thread(self.services.move_object, o.id, (20.0 + 2 * i, 20.0, o.position[2]))
        await self.home()
        pose = self.driver.camera_pose("hand")
        self.home_xy = pose[:2, 3].copy()
        await self.place_object(self.home_xy)

    @property
    def camera_height_m(self) -> float:
        return self.target.position[2] + self.target.size[2] / 2 + ABOVE_OBJECT_M

    async def home(self) -> None:
        """Camera straight down, ABOVE_OBJECT_M above the object's top (the first time from the
        named pose; then straight back to that camera pose, which is quicker and stays near it)."""
        from drivers.se3 import relative
        if self.home_pose is None:
            await self.driver.go_to_pose(START_POSE, timeout=120.0)
            pose = self.driver.camera_pose("hand")
            await self.driver.move_camera_by(np.array([0, 0, pose[2, 3] - self.camera_height_m, 0, 0, 0]),
                                             speed=0.1, timeout=120.0)
            self.home_pose = self.driver.camera_pose("hand")
            return
        back = relative(self.driver.camera_pose("hand"), self.home_pose)
        await self.driver.move_camera_by(back, speed=0.1, timeout=120.0)

    async def place_object(self, xy, yaw: float | None = None) -> None:
        """Teleport the object to xy on the floor; its yaw stays that of the staging (the one click
        shows one view of it; the paper's racquetball looks the same from every yaw)."""
        z = self.target.position[2]
        if yaw is None:
            if self.yaw is None:
                self.yaw = float(self.rng.uniform(-np.pi, np.pi))
            yaw = self.yaw
        await asyncio.to_thread(self.services.move_object, self.target.id, (float(xy[0]), float(xy[1]), z), yaw)
        await self.frame()                       # the first frame rendered after the move

    async def frame(self):
        return await self.driver.latest_frame("hand", newer_than=self.driver.joint_state().stamp,
                                              timeout=self.cfg.robot.frame_timeout_s)

    async def truth_box(self, frame):
        fb = await asyncio.to_thread(self.services.boxes, frame.stamp, "hand")
        for b in fb.boxes:
            if b.id == self.target.id:
                return b.box
        return None


async def fit_detector_from_one_click(stage: Stage, fast: bool):
    """The project's detector fitted on one frame with one box (the click)."""
    from PIL import Image

    from models.detector import FitConfig, detector_from, fit_config_from

    for _ in range(10):
        frame = await stage.frame()
        box = await stage.truth_box(frame)
        if box is not None:
            break
    if box is None:
        raise RuntimeError("the object is not in the hand camera's view; cannot draw the click")
    x1, y1, x2, y2 = box
    folder = Path(tempfile.mkdtemp(prefix="clickbot-vs-"))
    Image.fromarray(frame.image).save(folder / "click.png")
    h, w = frame.image.shape[:2]
    coco = {"images": [{"id": 1, "file_name": "click.png", "width": w, "height": h}],
            "annotations": [{"id": 1, "image_id": 1, "category_id": 1, "bbox": [x1, y1, x2 - x1, y2 - y1],
                             "area": (x2 - x1) * (y2 - y1), "iscrowd": 0}],
            "categories": [{"id": 1, "name": stage.target.label}]}
    det = detector_from(stage.cfg.detector)
    config = FitConfig.fast(seed=stage.cfg.detector.seed) if fast else fit_config_from(stage.cfg.detector)
    t0 = time.perf_counter()
    await asyncio.to_thread(det.fit, coco, folder, config=config, show_progress=False)
    return det, time.perf_counter() - t0


def make_observer(stage: Stage, detector, rng: np.random.Generator, stats: dict):
    """observe() -> detections of a fresh frame: the detector's, or noisy ground truth (oracle)."""
    label = stage.target.label

    async def observe():
        frame = await stage.frame()
        stage.last_frame = frame
        if detector is None:
            box = await stage.truth_box(frame)
            if box is None or rng.random() < ORACLE_NOISE["miss_rate"]:
                return []
            noisy = np.asarray(box, float) + rng.normal(0, ORACLE_NOISE["sigma_px"], 4)
            return [BenchDetection(tuple(noisy), label, 1.0)]
        t0 = time.perf_counter()
        dets = await asyncio.to_thread(detector.predict, frame.image)
        stats.setdefault("detect_ms", []).append((time.perf_counter() - t0) * 1000)
        truth = await stage.truth_box(frame)
        mine = [d for d in dets if d.label == label]
        if truth is not None and mine:
            c_true = np.array([(truth[0] + truth[2]) / 2, (truth[1] + truth[3]) / 2])
            err = min(float(np.linalg.norm(np.array(d.center) - c_true)) for d in mine)
            stats.setdefault("centre_error_px", []).append(err)
        return dets

    return observe


async def servo_check(stage: Stage, observe, lplus: np.ndarray, tolerance_px: float) -> dict:
    """Push the object, then servo it back to s* with v = -L+ e; success when ||e|| < tolerance."""
    cfg = stage.cfg
    s_star = np.asarray(cfg.servo.s_star, float)
    ang = stage.rng.uniform(0, 2 * np.pi)
    await stage.place_object(stage.home_xy + SERVO_OFFSETS_M * np.array([np.cos(ang), np.sin(ang)]))
    tracker = FeatureTracker.from_config(cfg, stage.target.label)
    e = np.array([np.inf, np.inf])
    for step in range(SERVO_MAX_STEPS):
        obs = tracker.update(await observe())
        if obs.failure:
            await stage.driver.stop()
            return {"success": False, "steps": step, "final_error_px": None, "failure": obs.failure}
        e = feature_error(obs.s, s_star)
        if obs.detection is not None and np.linalg.norm(e) < tolerance_px:
            await stage.driver.stop()
            return {"success": True, "steps": step, "final_error_px": round(float(np.linalg.norm(e)), 2)}
        v = control(lplus, e)
        speed = np.linalg.norm(v[:3])
        if speed > 0.05:
            v *= 0.05 / speed
        await stage.driver.move_camera(v)
    await stage.driver.stop()
    return {"success": False, "steps": SERVO_MAX_STEPS, "final_error_px": round(float(np.linalg.norm(e)), 2)}


def trial_record(record, robot_seconds: float) -> dict:
    """One learning trial as JSON: its updates, whether it converged, L+ after every update."""
    return {"updates": record.updates, "converged": bool(record.converged),
            "lplus": np.asarray(record.lplus).tolist(), "history": [np.asarray(h).tolist() for h in record.history],
            "seconds": round(float(record.seconds), 2), "robot_seconds": round(float(robot_seconds), 2)}


def summarise_updates(updates: list[int], finals: np.ndarray) -> dict:
    """Mean and range of the updates and of each learned L+ entry (finals: trials x 6 x 2)."""
    return {"updates_mean": round(float(np.mean(updates)), 2), "updates_min": int(min(updates)),
            "updates_max": int(max(updates)), "updates": updates,
            "entry_mean": {name: float(finals[:, i, j].mean()) for name, (i, j) in ENTRY_NAMES.items()},
            "entry_range": {name: [float(finals[:, i, j].min()), float(finals[:, i, j].max())]
                            for name, (i, j) in ENTRY_NAMES.items()}}


def summarise(records: list[dict], looser_stops: tuple[float, ...] = ()) -> dict:
    """A formulation's trials: updates and learned entries under the run's stop, and under each looser
    stop (the trials that stop under it, with the L+ they would have stopped with)."""
    out = summarise_updates([r["updates"] for r in records], np.array([r["lplus"] for r in records]))
    out.update(converged=int(sum(r["converged"] for r in records)),
               seconds=round(float(np.mean([r["seconds"] for r in records])), 2),
               robot_seconds=round(float(np.mean([r["robot_seconds"] for r in records])), 2))
    out["looser_stops"] = {}
    for stop in looser_stops:
        at = [(n, r["history"][n]) for r in records if (n := updates_to_converge(r["history"], stop)) is not None]
        key = f"{stop:g}"
        out["looser_stops"][key] = {"stopped": len(at)}
        if at:
            out["looser_stops"][key].update(summarise_updates([n for n, _ in at], np.array([h for _, h in at])))
    return out


def plot_entries(path: str, results: dict[str, list]) -> None:
    """The paper's figure: learned L+ entries per update, one panel per formulation."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(results), figsize=(4.2 * len(results), 3.4), sharey=True, squeeze=False)
    for ax, (name, records) in zip(axes[0], results.items()):
        for k, r in enumerate(records):
            h = np.array(r["history"])
            ax.plot(h[:, 0, 0], color="tab:red", alpha=0.6, label="dx/ds_x" if k == 0 else None)
            ax.plot(h[:, 1, 1], color="tab:blue", alpha=0.6, label="dy/ds_y" if k == 0 else None)
            ax.plot(h[:, 0, 1], color="0.5", lw=0.8, alpha=0.5, label="cross terms" if k == 0 else None)
            ax.plot(h[:, 1, 0], color="0.5", lw=0.8, alpha=0.5)
        ax.set_title(name)
        ax.set_xlabel("number of updates")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("parameter value")
    axes[0][0].legend(loc="best", fontsize=8)
    fig.tight_layout()
    tmp = Path(path).with_suffix(".tmp.png")
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)


async def run(args, cfg) -> dict:
    from app.evaluation.sim_services import SimServices
    from drivers.factory import make_driver

    cfg = bench_config(cfg, getattr(args, "max_updates", None))
    trials = int(args.trials)
    if trials < 1:
        raise ValueError("--trials must be >= 1")
    formulations = list(getattr(args, "formulations", None) or FORMULATIONS)
    looser_stops = getattr(args, "looser_stops", None)
    if looser_stops is None:
        looser_stops = tuple(s for s in (FIGURE_STOP,) if s > cfg.vs_learning.convergence)
    if any(stop <= cfg.vs_learning.convergence for stop in looser_stops):
        raise ValueError(f"--looser-stops {list(looser_stops)}: each must be above vs_learning.convergence "
                         f"{cfg.vs_learning.convergence:g} (a run cannot show where a tighter stop would end)")
    seed = cfg.sim.seed
    full_fit = bool(getattr(args, "full_fit", False))
    trial_log = TrialLog(getattr(args, "out", None) or "runs/bench-vs-learning", "vs-learning",
                         {"trials": trials, "oracle_boxes": bool(args.oracle_boxes), "formulations": formulations,
                          "seed": seed, "full_fit": full_fit, "vs_learning": cfg.vs_learning.model_dump(),
                          "servo": cfg.servo.model_dump()})
    learn_keys = {name: [f"{name} trial={t}" for t in range(trials)] for name in formulations}
    servo_keys = [f"servo trial={t}" for t in range(trials)] if "clickbot" in formulations else []
    every = [k for keys in learn_keys.values() for k in keys] + servo_keys
    rng = np.random.default_rng([seed, len(trial_log.results)])     # a resumed run draws on, not again
    t_start = time.perf_counter()
    sim = cfg.sim.model_copy(update={"scene": "vosvs", "seed": seed, "head_camera": False})
    driver = make_driver(cfg.robot, cfg.zenoh, sim, start_sim=True, startup_timeout_s=cfg.sim.startup_timeout_s)
    stats, fit_s = {}, 0.0
    async with driver:
        services = SimServices(cfg.robot, cfg.zenoh, driver.endpoint)
        try:
            stage = Stage(cfg, driver, services, seed)
            await stage.setup()
            log.info("staged %s on the floor under the hand camera at %s", stage.target.label,
                     np.round(stage.home_xy, 3).tolist())
            detector = None
            if not args.oracle_boxes and any(trial_log.done(k) is None for k in every):
                detector, fit_s = await fit_detector_from_one_click(stage, fast=not full_fit)
                log.info("detector fitted from one click in %.0f s", fit_s)
            observe = make_observer(stage, detector, rng, stats)
            for key in trial_log.pending(every):
                name = key.split()[0]
                await stage.home()
                if name == "servo":
                    # the learned controller (median over the trials) servos a pushed object back
                    done = trial_log.ordered(learn_keys["clickbot"])
                    learned = [r for r in done if "lplus" in r]
                    if not learned:
                        trial_log.record(key, {"success": False, "skipped": "no ClickBot trial learned L+"})
                        continue
                    lplus = np.median(np.array([r["lplus"] for r in learned]), axis=0)
                    trial_log.record(key, await servo_check(stage, observe, lplus, cfg.servo.tolerance_grasp_px))
                    continue
                await stage.place_object(stage.home_xy + rng.uniform(-0.01, 0.01, 2))
                learner = ServoLearner.from_config(cfg, name)
                t_robot = driver.joint_state().stamp
                try:
                    await learner.learn(driver, observe, stage.target.label, s_star=cfg.servo.s_star)
                except LearningLost as exc:
                    log.warning("%s: lost the object: %s", key, exc)
                    trial_log.record(key, {"lost": str(exc)})
                    continue
                trial_log.record(key, trial_record(learner.record, driver.joint_state().stamp - t_robot))
                log.info("%s: %d updates, L+ diag %s", key, learner.updates,
                         np.round(np.diag(learner.lplus[:2]), 6).tolist())
        finally:
            services.close()
    results = {name: [r for r in trial_log.ordered(keys) if "lplus" in r] for name, keys in learn_keys.items()}
    servo = trial_log.ordered(servo_keys)
    out = {"benchmark": "vs-learning", "boxes": "oracle" if args.oracle_boxes else "detector", "trials": trials,
           "object": stage.target.label, "camera_height_m": round(stage.camera_height_m, 3),
           "image_size": [cfg.robot.hand_camera.width, cfg.robot.hand_camera.height], "frame_hz": FRAME_HZ,
           "motion_speed_m_s": cfg.vs_learning.speed_m_s, "convergence": cfg.vs_learning.convergence,
           "max_updates": cfg.vs_learning.max_updates,
           "formulations": {n: summarise(r, looser_stops) for n, r in results.items() if r},
           "lost_trials": {n: sum(1 for r in trial_log.ordered(keys) if "lost" in r) for n, keys in learn_keys.items()},
           "servo_success_rate": round(sum(bool(c.get("success")) for c in servo) / len(servo), 3) if servo else None,
           "servo_trials": servo, "wall_seconds": round(time.perf_counter() - t_start, 1),
           "trials_file": str(trial_log.path)}
    if args.oracle_boxes:
        out["oracle_noise"] = ORACLE_NOISE
    elif detector is not None:
        ce = stats.get("centre_error_px") or [float("nan")]
        out["detector"] = {"fit_seconds": round(fit_s, 1), "clicks": 1,
                           "detect_ms_median": round(float(np.median(stats.get("detect_ms") or [np.nan])), 1),
                           "centre_error_px_vs_truth": {"mean": round(float(np.mean(ce)), 2),
                                                        "p90": round(float(np.percentile(ce, 90)), 2)}}
    if getattr(args, "plot", None) and any(results.values()):
        plot_entries(args.plot, {n: r for n, r in results.items() if r})
        out["plot"] = args.plot
    return out


def main(args, cfg) -> int:
    try:
        out = asyncio.run(run(args, cfg))
    except (RuntimeError, ValueError, TimeoutError) as exc:    # TrialsMismatch is a ValueError
        print(f"clickbot bench vs-learning: {exc}", file=sys.stderr)
        return 2
    print_result(out, args.json)
    return 0
