"""Repeated trials that survive an interruption: each finished trial is kept, a rerun skips it.

A benchmark of repeated trials (`bench tfod`, `bench vs-learning`, `bench vosvs`, `bench pick-place`)
keeps one `TrialLog` in its output folder: `trials.json` holds the run's arguments and every
finished trial's result, rewritten atomically after each trial. Running the same command again with
the same folder resumes where it stopped, without redoing a finished trial; with other arguments it
refuses (naming the first that differs) rather than mixing two experiments in one table.
A progress line per trial goes to stderr.
"""
from __future__ import annotations

import asyncio
import json
import sys
import time
from collections.abc import Iterable, Iterator
from pathlib import Path

from app.bench import print_result
from app.bench.store_cost import added, store_state
from drivers.atomic_file import write_json_atomic

FILE = "trials.json"


class TrialsMismatch(ValueError):
    """The output folder holds trials of a run with other arguments."""


class Interrupted(RuntimeError):
    """A trial's mission was stopped by Ctrl-C or SIGTERM: the benchmark stops, the trial is not kept."""


def check_interrupted(report: dict) -> None:
    """Raise Interrupted when a mission report says a signal stopped the mission (app/runner.py), so a
    cut-short mission is never kept as a finished trial; the next run redoes it."""
    if report.get("stopped") in ("SIGINT", "SIGTERM"):
        raise Interrupted(f"stopped by {report['stopped']}; the same command resumes from this trial")


async def mission_trial(spec, cfg, evaluation, labels=()) -> tuple[dict, dict]:
    """Run one trial's scored mission (`spec` names its report and store): (its report, the trial's cost
    columns: clicks, annotation seconds and examples it added to the store, `clicks_by_label` for
    `labels`, robot / training / wall seconds, fits, exit code, why it stopped). Interrupted when a signal
    cut the mission short."""
    from app.missions import run_mission

    before = store_state(spec.store)
    code = await run_mission(spec, cfg, evaluation)
    report = json.loads(spec.report.read_text())
    check_interrupted(report)
    cost = added(before, store_state(spec.store), labels)
    return report, {**cost, "robot_seconds": report["robot_seconds"], "training_seconds": report["training_seconds"],
                    "wall_seconds": report["wall_seconds"], "fits": len(report.get("detector_fits") or []),
                    "exit_code": code, "stopped": report.get("stopped"), "report": str(spec.report)}


class TrialLog:
    """The finished trials of one run, by key (a string such as "k=2 trial=3"), in `folder`/trials.json."""

    def __init__(self, folder: str | Path, bench: str, params: dict):
        self.folder, self.bench = Path(folder), bench
        self.path = self.folder / FILE
        self.params = json.loads(json.dumps(params))          # as it reads back from JSON
        self.results: dict[str, dict] = {}
        if self.path.is_file():
            try:
                old = json.loads(self.path.read_text())
            except json.JSONDecodeError as exc:
                raise TrialsMismatch(f"{self.path}: not valid JSON ({exc}); move it away to start over") from None
            if old.get("bench") != bench:
                raise TrialsMismatch(f"{self.path}: trials of bench {old.get('bench')!r}, not {bench!r}; "
                                     "use another --out")
            for name in sorted(set(old.get("params", {})) | set(self.params)):
                if old.get("params", {}).get(name) != self.params.get(name):
                    raise TrialsMismatch(
                        f"{self.path}: started with {name}={old.get('params', {}).get(name)!r}, now "
                        f"{self.params.get(name)!r}; use another --out (or the same arguments to resume)")
            self.results = dict(old.get("results", {}))

    def done(self, key: str) -> dict | None:
        return self.results.get(key)

    def record(self, key: str, result: dict) -> None:
        """Keep one finished trial (atomically: a kill leaves the log with or without it)."""
        self.results[key] = json.loads(json.dumps(result))
        write_json_atomic(self.path, {"bench": self.bench, "params": self.params, "results": self.results,
                                      "updated": time.strftime("%Y-%m-%d %H:%M:%S")})

    def pending(self, keys: Iterable[str]) -> Iterator[str]:
        """Each key not finished yet, in order, for the caller to run and `record`; one progress line per
        trial on stderr ("kept" for a trial a previous run finished)."""
        keys = list(keys)
        for i, key in enumerate(keys, 1):
            if key in self.results:
                print(f"bench {self.bench}: trial {i}/{len(keys)} {key}: kept from {self.path}", file=sys.stderr,
                      flush=True)
                continue
            print(f"bench {self.bench}: trial {i}/{len(keys)} {key} ...", file=sys.stderr, flush=True)
            t0 = time.monotonic()
            yield key
            print(f"bench {self.bench}: trial {i}/{len(keys)} {key}: done in {time.monotonic() - t0:.0f} s",
                  file=sys.stderr, flush=True)

    def ordered(self, keys: Iterable[str]) -> list[dict]:
        """The finished trials' results in the order of `keys` (those not finished left out)."""
        return [self.results[k] for k in keys if k in self.results]


def run_and_print(bench: str, coroutine, json_path: str | None) -> int:
    """Run a trial benchmark's coroutine and print its JSON (0); or say why it stopped: 2 when --out holds
    another run's trials, 130 when a signal interrupted a trial."""
    t0 = time.monotonic()
    try:
        result = asyncio.run(coroutine)
    except TrialsMismatch as exc:
        print(f"bench {bench}: {exc}", file=sys.stderr)
        return 2
    except Interrupted as exc:
        print(f"bench {bench}: {exc}", file=sys.stderr)
        return 130
    result["wall_seconds"] = round(time.monotonic() - t0, 1)
    print_result(result, json_path)
    return 0
