"""Benchmarks that print JSON (one module per `clickbot bench` subcommand)."""
from __future__ import annotations

import json

from drivers.atomic_file import write_json_atomic


def print_result(result: dict, json_path: str | None) -> None:
    """Print a benchmark's result as JSON; with `--json PATH` also write it there, atomically."""
    print(json.dumps(result, indent=2))
    if json_path:
        write_json_atomic(json_path, result)
