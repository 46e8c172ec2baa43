"""Benchmarks that print JSON (one module per `clickbot bench` subcommand)."""
from __future__ import annotations

import json
import sys

import numpy as np

from drivers.atomic_file import write_json_atomic


def print_result(result: dict, json_path: str | None) -> None:
    """Print a benchmark's result as JSON; with `--json PATH` also write it there, atomically."""
    print(json.dumps(result, indent=2))
    if json_path:
        write_json_atomic(json_path, result)


class NotSimulated(ValueError):
    """A benchmark of simulated missions asked for what the config cannot give."""


def simulated(cfg, bench: str, scene: str | None, seed: int | None = None, **mission):
    """cfg for a benchmark that runs simulated missions: robot.kind must be sim, the scene (and seed) set,
    the `mission` fields given overridden. NotSimulated, naming the benchmark, when that cannot be."""
    from app.evaluation import with_scene

    if cfg.robot.kind != "sim":
        raise NotSimulated(f"bench {bench}: needs the simulator (robot.kind: sim)")
    try:
        cfg = with_scene(cfg, scene, seed)
    except ValueError as exc:
        raise NotSimulated(f"bench {bench}: {exc}") from None
    return cfg.model_copy(update={"mission": cfg.mission.model_copy(update=mission)}) if mission else cfg


def with_targets(cfg, labels):
    """cfg whose Find looks for `labels` only (`find.targets`): a benchmark's trial objects, the task it
    gives the robot ("for each trial object")."""
    return cfg.model_copy(update={"find": cfg.find.model_copy(update={"targets": tuple(labels)})})


def mission_overrides(args) -> dict:
    """The `mission` fields a mission benchmark's --detector and --stepped set."""
    mission = {"detector": args.detector} if getattr(args, "detector", None) else {}
    if getattr(args, "stepped", False):
        mission["sim_mode"] = "stepped"
    return mission


def refused(exc: Exception) -> int:
    """Print why a benchmark cannot run; its exit code (2)."""
    print(exc, file=sys.stderr)
    return 2


def percentiles(values, qs=(50, 95, 99), digits: int = 3) -> dict[str, float | None]:
    """{"p50": ..., ...} of `values` for the percentiles `qs`, rounded; None each when there are none."""
    v = np.asarray(list(values), float)
    if not len(v):
        return {f"p{q}": None for q in qs}
    return {f"p{q}": round(float(p), digits) for q, p in zip(qs, np.percentile(v, list(qs)))}
