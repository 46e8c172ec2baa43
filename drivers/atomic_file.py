"""Crash-safe file writes, the project's one way to write a file that must survive a kill.

The data goes to a temporary file in the destination folder, is fsynced, then renamed over the
destination (os.replace is atomic within a file system) and the folder is fsynced so the rename
survives a power cut too. A process killed at any instant leaves the old file or the new one,
never half of one, and no temporary file behind once the writer returns or raises.

`overwrite=False` links the finished file under its name instead (FileExistsError when the name is
taken), for writers that must never replace an existing file (versioned detector checkpoints).
Lives beside the drivers because every part writes files (the simulator its generated meshes,
models their checkpoints, the app its store and reports) and drivers/ is the bottom layer.
"""
from __future__ import annotations

import json
import logging
import math
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)


def _fsync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_atomic(path: str | os.PathLike, data: bytes | Callable[[Path], None], *, overwrite: bool = True) -> Path:
    """Write `path` atomically (creating its folder); returns the path.

    `data` is the file's bytes, or a function that writes the file at the temporary path it is
    given (for libraries that save to a path, such as safetensors).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    tmp = Path(name)
    try:
        if callable(data):
            os.close(fd)
            data(tmp)
            with open(tmp, "rb+") as f:
                os.fsync(f.fileno())
        else:
            with os.fdopen(fd, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
        if overwrite:
            os.replace(tmp, path)
        else:
            os.link(tmp, path)
        _fsync_dir(path.parent)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> Path:
    return write_atomic(path, bytes(data))


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    return write_atomic(path, text.encode())


def _json_default(o):
    """numpy values (and anything else printable) in reports and benchmark JSON."""
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    return str(o)


def finite_json(obj, where: str = "") -> tuple[object, list[str]]:
    """`obj` as plain JSON values (numpy converted) with every NaN or infinity replaced by null, and
    the dotted paths where that happened: JSON has no such numbers, and strict readers refuse them."""
    if isinstance(obj, (np.ndarray, np.generic)):
        obj = _json_default(obj)
    if isinstance(obj, float):
        return (obj, []) if math.isfinite(obj) else (None, [where or "(value)"])
    if isinstance(obj, dict):
        out, bad = {}, []
        for k, v in obj.items():
            out[k], b = finite_json(v, f"{where}.{k}" if where else str(k))
            bad += b
        return out, bad
    if isinstance(obj, (list, tuple)):
        out, bad = [], []
        for i, v in enumerate(obj):
            value, b = finite_json(v, f"{where}[{i}]")
            out.append(value)
            bad += b
        return out, bad
    return obj, []


def write_json_atomic(path: str | os.PathLike, obj, indent: int = 2) -> Path:
    """Write `obj` as indented JSON (numpy values converted) atomically. A NaN or infinite number is
    written as null and logged with where it was (a report keeps every other figure)."""
    obj, bad = finite_json(obj)
    if bad:
        log.warning("%s: not finite, written as null: %s", Path(path).name, ", ".join(bad[:10]))
    return write_text_atomic(path, json.dumps(obj, indent=indent, default=_json_default, allow_nan=False) + "\n")
