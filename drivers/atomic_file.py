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
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np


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


def write_json_atomic(path: str | os.PathLike, obj, indent: int = 2) -> Path:
    """Write `obj` as indented JSON (numpy values converted) atomically."""
    return write_text_atomic(path, json.dumps(obj, indent=indent, default=_json_default) + "\n")
