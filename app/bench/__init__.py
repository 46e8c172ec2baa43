"""Benchmarks that print JSON (one module per `clickbot bench` subcommand)."""
from __future__ import annotations

import json

import numpy as np

from drivers.atomic_file import write_json_atomic


def print_result(result: dict, json_path: str | None) -> None:
    """Print a benchmark's result as JSON; with `--json PATH` also write it there, atomically."""
    print(json.dumps(result, indent=2))
    if json_path:
        write_json_atomic(json_path, result)


def percentiles(values, qs=(50, 95, 99), digits: int = 3) -> dict[str, float | None]:
    """{"p50": ..., ...} of `values` for the percentiles `qs`, rounded; None each when there are none."""
    v = np.asarray(list(values), float)
    if not len(v):
        return {f"p{q}": None for q in qs}
    return {f"p{q}": round(float(p), digits) for q, p in zip(qs, np.percentile(v, list(qs)))}
