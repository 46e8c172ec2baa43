"""`clickbot` command line: one subcommand per job.

Every subcommand reads config.yaml (or --config), applies --set overrides, then hands
(args, config) to a handler `main(args, cfg) -> int` in the module that owns the job. Handlers are
imported lazily so `clickbot sim` does not pay for torch, and `clickbot bench odmd` not for pybullet.

`clickbot run` is composed here: the CLI builds the typed MissionSpec, applies --scene / --seed to
the simulator's config and, when the robot is simulated, hands the mission its evaluation (the sim
oracle and the scorer, app/evaluation/), the only code that reads ground truth.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import sys

from app.config import ConfigError, load_config

# subcommand path -> "module:function"
HANDLERS = {
    "sim": "sim_driver.node:main",
    "demo": "app.demo:main",
    "run tidy-up": "app.cli:run_mission",
    "run sentry": "app.cli:run_mission",
    "swap place": "app.hot_swap:main",
    "annotate": "app.annotation_server:main",
    "bench transport": "app.bench.transport:main",
    "bench sim": "app.bench.sim_rates:main",
    "bench tfod": "app.bench.tfod:main",
    "bench store-transfer": "app.bench.store_transfer:main",
    "bench lost-targets": "app.bench.lost_targets:main",
    "bench vs-learning": "app.bench.vs_learning:main",
    "bench odmd": "app.bench.odmd:main",
    "bench depth-replay": "app.bench.depth_replay:main",
    "bench place-replay": "app.bench.place_replay:main",
    "bench run-log": "app.bench.run_log:main",
    "replay": "app.replay:main",
    "report": "app.report_plots:main",
    "bench missions": "app.bench.missions:main",
    "bench vosvs": "app.bench.vosvs:main",
    "bench pick-place": "app.bench.pick_place:main",
    "bench soak": "app.bench.soak:main",
    "bench faults": "app.bench.faults:main",
    "bench dynamic": "app.bench.dynamic:main",
}


def seed(text: str) -> int:
    """argparse type of --seed / --seeds: a scene or trial seed, an integer >= 0 (numpy's generators refuse others)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"{value}: a seed is an integer >= 0")
    return value


def mission_bench_options(p) -> None:
    """--detector and --stepped of the benchmarks that run simulated missions (app/bench mission_overrides)."""
    p.add_argument("--detector", choices=["learned", "oracle"], default=None, help="default: mission.detector")
    p.add_argument("--stepped", action="store_true",
                   help="a stepped simulator (mission.sim_mode=stepped): runs that do not depend on the machine's load")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="clickbot", description=__doc__.splitlines()[0])
    parser.add_argument("--config", default=None, help="config file (default: the project's config.yaml)")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                        help="override a config value, e.g. --set servo.alpha=0.3 (repeatable)")
    parser.add_argument("--log-level", default="INFO")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("sim", help="run the pybullet HSR simulation as a zenoh node (headless)")
    p.add_argument("--scene", default=None, help="scene name (config sim.scene)")
    p.add_argument("--seed", type=seed, default=None)
    p.add_argument("--mode", choices=["lockstep", "realtime", "stepped"], default=None)
    p.add_argument("--namespace", default=None, help="zenoh key prefix, e.g. bot1")
    p.set_defaults(handler="sim")

    p = sub.add_parser("demo", help="short sim demo: move the robot and save hand-camera frames")
    p.add_argument("--out", default="runs/demo", help="folder for the saved frames")
    p.add_argument("--seconds", type=float, default=5.0)
    p.set_defaults(handler="demo")

    run = sub.add_parser("run", help="run a mission").add_subparsers(dest="mission", required=True)
    for name, text in (("tidy-up", "learn and tidy up every object into its bin"),
                       ("sentry", "repeated Find without its failure criterion; manipulate what is found")):
        p = run.add_parser(name, help=text)
        p.add_argument("--scene", default=None)
        p.add_argument("--seed", type=seed, default=None)
        p.add_argument("--annotator", choices=["oracle", "web"], default="oracle")
        p.add_argument("--report", default=None, help="write the mission report JSON here")
        p.add_argument("--store", default=None, help="TFOD store folder (config tfod.store_dir)")
        p.add_argument("--max-seconds", type=float, default=None, help="stop after this much wall time")
        p.add_argument("--record", default=None, metavar="DIR",
                       help="save hand-camera frames with their detections here (about 1 per second)")
        p.add_argument("--log", default=None, metavar="F.mcap",
                       help="write the MCAP run log here (default: run_log.folder/<mission>/mission.mcap)")
        p.add_argument("--no-log", action="store_true", help="write no run log (run_log.enabled: false)")
        p.add_argument("--monitor", action="store_true",
                       help="serve the live monitor (and the annotation page) on annotation.host:port")
        p.set_defaults(handler=f"run {name}")

    p = sub.add_parser("replay", help="re-run detection and Depth on a mission's run log (MCAP)")
    p.add_argument("log", help="the mission's run log (runs/.../mission.mcap)")
    p.add_argument("--checkpoint", default=None, help="detector checkpoint (default: the newest of the log's store)")
    p.add_argument("--depth-method", default=None, help="depth method (default: depth.method)")
    p.add_argument("--every", type=int, default=1, help="replay every N-th detected frame")
    p.add_argument("--json", default=None)
    p.set_defaults(handler="replay")

    p = sub.add_parser("report", help="a mission report's timeline, depth convergence and clicks as PNGs")
    p.add_argument("report", help="mission report JSON (clickbot run ... --report R.json)")
    p.add_argument("--out", default=None, help="folder for the PNGs (default: the report's path without .json)")
    p.add_argument("--json", default=None)
    p.set_defaults(handler="report")

    swap = sub.add_parser("swap", help="hot-swap a subtree of the running mission").add_subparsers(
        dest="subtree", required=True)
    p = swap.add_parser("place", help="replace the Place subtree")
    p.add_argument("variant", help="bin-by-colour | moving-bin | person")
    p.set_defaults(handler="swap place")

    p = sub.add_parser("annotate", help="serve the annotation page for a TFOD store")
    p.add_argument("--store", default=None)
    p.add_argument("--host", default=None)
    p.add_argument("--port", type=int, default=None)
    p.add_argument("--no-train", action="store_true",
                   help="only annotate: no background refit of the detector after a submit")
    p.set_defaults(handler="annotate")

    bench = sub.add_parser("bench", help="benchmarks that print JSON").add_subparsers(dest="bench", required=True)
    p = bench.add_parser("transport", help="zenoh frame transport: rate, latency, drops")
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--source", choices=["sim", "synthetic"], default="sim",
                   help="publisher: the simulator (default) or sim_driver.synthetic (transport alone)")
    p.add_argument("--moving", action="store_true",
                   help="sim: the camera sways to and fro, so every frame is rendered anew (as in a mission)")
    p.add_argument("--json", default=None, help="also write the JSON here")
    p.set_defaults(handler="bench transport")

    p = bench.add_parser("sim", help="the simulator on the wire: sim speed, frame rates, render time, latency")
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--scene", default=None)
    p.add_argument("--seed", type=seed, default=None)
    p.add_argument("--mode", choices=["lockstep", "realtime", "stepped"], default=None)
    p.add_argument("--json", default=None, help="also write the JSON here")
    p.set_defaults(handler="bench sim")

    p = bench.add_parser("tfod", help="few-shot detection on the TFOD benchmark (COCO AP)")
    p.add_argument("--data", default="../shared/data/tfod")
    p.add_argument("--k", type=int, nargs="+", default=[1, 2, 4])
    p.add_argument("--trials", type=int, default=1)
    p.add_argument("--eval", default="tfod_benchmark.json", help="evaluation COCO file inside --data")
    p.add_argument("--out", default="runs/bench-tfod", help="finished trials (trials.json): a rerun resumes")
    p.add_argument("--plot", default=None, help="per-class AP bar figure (default: OUT/per_class_ap.png)")
    p.add_argument("--json", default=None)
    p.add_argument("--threads", type=int, default=1, choices=[1, 2],
                   help="torch CPU threads (1: on a shared, loaded 2-core box 2 threads run ~10x slower)")
    p.set_defaults(handler="bench tfod")

    p = bench.add_parser("store-transfer", help="fit on one mission's TFOD store, score other missions' failure images")
    p.add_argument("--train", required=True, help="TFOD store whose annotated + negative images are E")
    p.add_argument("--upto", type=int, default=None, help="only E's images with id <= this (the store at that point)")
    p.add_argument("--eval", nargs="+", required=True, help="TFOD stores whose annotated images are scored")
    p.add_argument("--fit", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a models.detector.FitConfig field, e.g. --fit paste_size_p=0 (repeatable)")
    p.add_argument("--json", default=None)
    p.set_defaults(handler="bench store-transfer")

    p = bench.add_parser("lost-targets", help="replay the track cut on a mission's lost-target failure images")
    p.add_argument("stores", nargs="+", help="TFOD stores (each with its checkpoints/ folder)")
    p.add_argument("--thresholds", default=None, help="comma-separated track cuts to count (default 0.2-0.5)")
    p.add_argument("--json", default=None)
    p.set_defaults(handler="bench lost-targets")

    p = bench.add_parser("vs-learning", help="learn visual servo control from detection (paper's table)")
    p.add_argument("--trials", type=int, default=10)
    p.add_argument("--oracle-boxes", action="store_true",
                   help="sim boxes with the detector-noise model instead of the fitted detector")
    p.add_argument("--json", default=None)
    p.add_argument("--plot", default=None, help="PNG of the learned entries per update")
    p.add_argument("--formulations", nargs="+", default=None,
                   choices=["clickbot", "vosvs", "broyden_4_12", "broyden_4_5"], help="default: all four")
    p.add_argument("--full-fit", action="store_true",
                   help="fit the detector with config detector.* instead of the fast one-object recipe")
    p.add_argument("--max-updates", type=int, default=200,
                   help="updates before a learning run stops unconverged (default 200; "
                        "missions stop at vs_learning.max_updates)")
    p.add_argument("--looser-stops", nargs="+", type=float, default=None, metavar="T",
                   help="also report the updates each run would stop at under ||dL+||_1 < T "
                        "(default 1e-5, the stop the paper's figure ran)")
    p.add_argument("--out", default="runs/bench-vs-learning", help="finished trials (trials.json): a rerun resumes")
    p.set_defaults(handler="bench vs-learning")

    p = bench.add_parser("odmd", help="depth from motion and detection on ODMD .npz sets")
    p.add_argument("--data", default="../shared/data/odmd")
    p.add_argument("--weights", default=None, help="depth network safetensors (default: models/weights/)")
    p.add_argument("--json", default=None)
    p.set_defaults(handler="bench odmd")

    p = bench.add_parser("missions", help="one simulated tidy-up per seed from zero annotation, scored and summed up")
    p.add_argument("--scene", default="vosvs")
    p.add_argument("--seeds", type=seed, nargs="+", default=[0, 1, 2])
    p.add_argument("--out", default="runs/bench-missions", help="a folder per run: its TFOD store and report")
    p.add_argument("--max-seconds", type=float, default=None, help="stop each mission after this much wall time")
    mission_bench_options(p)
    p.add_argument("--json", default=None)
    p.set_defaults(handler="bench missions")

    p = bench.add_parser("vosvs", help="the paper's VOSVS benchmark: 8 trials over 4 object sets, VS and DE success")
    p.add_argument("--seed", type=seed, default=0, help="draws the trials' objects and supports")
    p.add_argument("--trials", type=int, default=8, help="the first N of the 8 trials")
    p.add_argument("--out", default="runs/bench-vosvs", help="the shared TFOD store, each trial's report, trials.json")
    p.add_argument("--max-minutes", type=float, default=30.0, help="stop a trial's mission after this much wall time")
    mission_bench_options(p)
    p.add_argument("--json", default=None)
    p.set_defaults(handler="bench vosvs")

    p = bench.add_parser("pick-place", help="the paper's pick-and-place ablations: zero / prior annotation / no TFOD")
    p.add_argument("--config", dest="ablation", choices=["zero", "prior", "no-tfod"], required=True,
                   help="the configuration (after `pick-place`; before it, --config FILE is the config file)")
    p.add_argument("--scene", choices=["vosvs", "clutter"], default="vosvs")
    p.add_argument("--seeds", type=seed, nargs="+", default=[0, 1, 4, 5], help="vosvs: s %% 4 = 0 tool, 1 food")
    p.add_argument("--prior", default="runs/bench-vosvs/store", help="prior: the TFOD store of a finished bench vosvs")
    p.add_argument("--out", default=None, help="default: runs/bench-pick-place/<config>-<scene>")
    p.add_argument("--max-minutes", type=float, default=45.0, help="stop a mission after this much wall time")
    mission_bench_options(p)
    p.add_argument("--json", default=None)
    p.set_defaults(handler="bench pick-place")

    p = bench.add_parser("soak", help="sentry for a long while on a changing scene: memory, files, threads, ticks")
    p.add_argument("--minutes", type=float, default=60.0)
    p.add_argument("--change-minutes", type=float, default=3.0, help="take the bin's objects away, put a new one down")
    p.add_argument("--sample-seconds", type=float, default=30.0)
    p.add_argument("--warmup-minutes", type=float, default=5.0, help="growth is measured from this point on")
    p.add_argument("--scene", default="empty")
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--stepped", action="store_true", help="a stepped simulator (mission.sim_mode=stepped)")
    p.add_argument("--out", default="runs/bench-soak", help="the mission's TFOD store and report")
    p.add_argument("--json", default=None)
    p.set_defaults(handler="bench soak")

    p = bench.add_parser("faults", help="the app killed while it writes, the simulator killed under a mission")
    p.add_argument("--kills", type=int, default=100, help="SIGKILLs of the annotation page while it writes")
    p.add_argument("--kill-after", type=float, nargs=2, default=[0.2, 1.5], metavar=("LO", "HI"),
                   help="each kill comes a random LO..HI s after the page started")
    p.add_argument("--restarts", type=int, default=10, help="simulator SIGKILLs and restarts under a mission")
    p.add_argument("--restart-every-s", type=float, default=30.0)
    p.add_argument("--down-s", type=float, default=3.0, help="how long the killed simulator stays down")
    p.add_argument("--max-minutes", type=float, default=25.0, help="the mission's wall-time cap")
    p.add_argument("--scene", default="vosvs")
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--out", default="runs/bench-faults", help="the stores and the mission's report")
    p.add_argument("--json", default=None)
    p.set_defaults(handler="bench faults")

    p = bench.add_parser("dynamic", help="head RGB-D map pick-and-place, the bins or the person moved after every "
                         "placement: picks/hour")
    p.add_argument("--scene", default="cups", help="cups | person")
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--no-move-bins", action="store_true", help="cups: leave the bins where they are")
    p.add_argument("--handovers", type=int, default=10, help="person: releases per pass")
    p.add_argument("--max-minutes", type=float, default=30.0, help="each pass's wall-time cap")
    p.add_argument("--out", default="runs/bench-dynamic", help="the store and the passes' reports")
    p.add_argument("--json", default=None)
    p.set_defaults(handler="bench dynamic")

    p = bench.add_parser("run-log", help="the run log's cost per record and its writer's throughput")
    p.add_argument("--data", default="../shared/data/tfod", help="folder with images/ (640x480 PNGs)")
    p.add_argument("--frames", type=int, default=500)
    p.add_argument("--rate", type=float, default=25.0, help="frames per second handed in (0: as fast as possible)")
    p.add_argument("--json", default=None)
    p.set_defaults(handler="bench run-log")

    p = bench.add_parser("depth-replay", help="every depth method on the Depths of simulated missions' reports")
    p.add_argument("reports", nargs="+", help="mission report JSON files (clickbot run tidy-up --report) or run logs "
                                              "(.mcap)")
    p.add_argument("--json", default=None)
    p.add_argument("--plot", default=None, help="PNG: the depth convergence figure of one run")
    p.add_argument("--plot-run", type=int, default=0, help="which run (in the order of the JSON's rows)")
    p.set_defaults(handler="bench depth-replay")

    p = bench.add_parser("place-replay", help="Place's open-loop estimate of the bin's centre, replayed on run logs")
    p.add_argument("logs", nargs="+", help="simulated missions' run logs (.mcap: report.mcap beside a report)")
    p.add_argument("--json", default=None)
    p.set_defaults(handler="bench place-replay")
    return parser


def run_mission(args, cfg) -> int:
    """`clickbot run tidy-up|sentry`: the mission, with its evaluation when the robot is simulated."""
    import asyncio
    from pathlib import Path

    from app import missions
    from app.evaluation import SimEvaluation, with_scene

    try:
        cfg = with_scene(cfg, args.scene, args.seed)
    except ValueError as exc:
        raise SystemExit(str(exc)) from None
    spec = missions.MissionSpec(kind=args.mission, annotator=args.annotator,
                                report=Path(args.report) if args.report else None,
                                store=Path(args.store) if args.store else None,
                                max_seconds=args.max_seconds, record=Path(args.record) if args.record else None,
                                log=Path(args.log) if args.log else None, monitor=args.monitor)
    if args.no_log:
        if args.log:
            print("clickbot run: --log and --no-log contradict each other", file=sys.stderr)
            return 2
        cfg = cfg.model_copy(update={"run_log": cfg.run_log.model_copy(update={"enabled": False})})
    evaluation = SimEvaluation(cfg) if cfg.robot.kind == "sim" else None
    return asyncio.run(missions.run_mission(spec, cfg, evaluation))


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        cfg = load_config(args.config, args.set)
    except ConfigError as exc:
        print(f"clickbot: bad configuration\n{exc}", file=sys.stderr)
        return 2
    module_name, func_name = HANDLERS[args.handler].split(":")
    handler = getattr(importlib.import_module(module_name), func_name)
    try:
        return int(handler(args, cfg) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
