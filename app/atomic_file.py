"""Crash-safe file writes: a temporary file in the same folder, fsync, then rename.

A process killed at any instant leaves either the old file or the new one, never half of one
(os.replace is atomic within a file system). Every report, benchmark JSON, learned controller and
generated asset of the project is written through here; the TFOD store adds its own lock and folder
fsync on top (app/tfod_store.py).
"""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> Path:
    """Write `data` to `path` atomically (creating the folder); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    return write_bytes_atomic(path, text.encode())


def _json_default(o):
    """numpy values (and anything else printable) in reports and benchmark JSON."""
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    return str(o)


def write_json_atomic(path: str | os.PathLike, obj) -> Path:
    """Write `obj` as indented JSON (numpy values converted) atomically."""
    return write_text_atomic(path, json.dumps(obj, indent=2, default=_json_default) + "\n")
