"""Hot-swap of the Place subtree: `clickbot swap place <variant>` and the runner's listener.

The command travels two ways, both of which the running mission watches: a zenoh put on
`<ns>/clickbot/swap` (JSON `{"id", "subtree", "variant", "time"}`), and the same JSON written
atomically to cfg.mission.swap_file (for a mission without a reachable zenoh peer). The runner
applies a command between ticks with py_trees' `replace_subtree`, never while the robot grasps or
places: a swap that arrives then waits, and takes effect on the next placement.
"""
from __future__ import annotations

import json
import logging
import os
import sys
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

from behaviours.placement_labels import VARIANTS
from drivers.atomic_file import write_text_atomic

log = logging.getLogger(__name__)

SUBTREES = ("place",)
SWAP_KEY = "clickbot/swap"


@dataclass(frozen=True)
class SwapCommand:
    id: str
    subtree: str
    variant: str
    time: float

    @classmethod
    def parse(cls, payload: bytes | str) -> SwapCommand:
        """Validate a swap message; raises ValueError naming what is wrong."""
        try:
            data = json.loads(payload)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ValueError(f"swap command is not JSON: {exc}") from None
        if not isinstance(data, dict):
            raise ValueError("swap command must be a JSON object")
        subtree, variant = data.get("subtree"), data.get("variant")
        if subtree not in SUBTREES:
            raise ValueError(f"swap command: subtree {subtree!r}: expected one of {SUBTREES}")
        if variant not in VARIANTS:
            raise ValueError(f"swap command: variant {variant!r}: expected one of {VARIANTS}")
        return cls(id=str(data.get("id") or uuid.uuid4().hex), subtree=subtree, variant=variant,
                   time=float(data.get("time") or time.time()))

    def to_json(self) -> str:
        return json.dumps({"id": self.id, "subtree": self.subtree, "variant": self.variant, "time": self.time})


def swap_key(cfg) -> str:
    ns = cfg.robot.namespace
    return f"{ns}/{SWAP_KEY}" if ns else SWAP_KEY


def write_swap_file(path: str | os.PathLike, command: SwapCommand) -> None:
    path = Path(path)
    write_text_atomic(path, command.to_json())


class SwapListener:
    """Collects swap commands from zenoh and the swap file; `poll()` returns the newest unseen one.

    Malformed messages are dropped and counted (`malformed`), logged once.
    """

    def __init__(self, cfg, session=None):
        self.cfg = cfg
        self.path = Path(cfg.mission.swap_file)
        self.malformed = 0
        self._seen: set[str] = set()
        self._lock = threading.Lock()
        self._pending: SwapCommand | None = None
        self._file_mtime = self.path.stat().st_mtime_ns if self.path.exists() else None
        self._warned = False
        self._sub = None
        if session is not None:
            self._sub = session.declare_subscriber(swap_key(cfg), self._on_sample)
        if self.path.exists():            # a stale command from an earlier run is not replayed
            try:
                self._seen.add(SwapCommand.parse(self.path.read_text()).id)
            except ValueError:
                pass

    def _on_sample(self, sample) -> None:
        self._offer(bytes(sample.payload.to_bytes()))

    def _offer(self, payload: bytes | str) -> None:
        try:
            cmd = SwapCommand.parse(payload)
        except ValueError as exc:
            with self._lock:
                self.malformed += 1
                if not self._warned:
                    log.warning("dropping malformed swap command: %s", exc)
                    self._warned = True
            return
        with self._lock:
            if cmd.id in self._seen:
                return
            self._seen.add(cmd.id)
            self._pending = cmd
        log.info("swap command received: %s -> %s", cmd.subtree, cmd.variant)

    def _check_file(self) -> None:
        try:
            mtime = self.path.stat().st_mtime_ns
        except FileNotFoundError:
            mtime = None
        if mtime is not None and mtime != self._file_mtime:
            self._file_mtime = mtime
            try:
                self._offer(self.path.read_text())
            except OSError:
                pass

    def poll(self) -> SwapCommand | None:
        """The newest command not yet taken (checks the swap file); None if there is none."""
        self._check_file()
        with self._lock:
            cmd, self._pending = self._pending, None
            return cmd

    def peek(self) -> SwapCommand | None:
        """The newest command not yet taken, left in place."""
        self._check_file()
        with self._lock:
            return self._pending

    def requeue(self, cmd: SwapCommand) -> None:
        """Put back a command that could not be applied yet (unless a newer one arrived)."""
        with self._lock:
            if self._pending is None:
                self._pending = cmd

    def close(self) -> None:
        if self._sub is not None:
            try:
                self._sub.undeclare()
            except Exception:
                pass
            self._sub = None


def main(args, cfg) -> int:
    """`clickbot swap place <variant>`: tell the running mission to use another Place subtree."""
    if args.variant not in VARIANTS:
        print(f"clickbot swap place: unknown variant {args.variant!r}; expected one of: {', '.join(VARIANTS)}",
              file=sys.stderr)
        return 2
    cmd = SwapCommand(id=uuid.uuid4().hex, subtree=args.subtree, variant=args.variant, time=time.time())
    write_swap_file(cfg.mission.swap_file, cmd)
    sent = False
    try:
        from drivers.zenoh_session import open_session
        session = open_session(cfg.zenoh)
        try:
            session.put(swap_key(cfg), cmd.to_json().encode())
            sent = True
        finally:
            session.close()
    except Exception as exc:   # no zenoh peer reachable: the swap file still carries the command
        log.info("zenoh put of the swap command failed (%s); the swap file carries it", exc)
    print(json.dumps({"swap": cmd.subtree, "variant": cmd.variant, "id": cmd.id,
                      "file": str(cfg.mission.swap_file), "zenoh": swap_key(cfg) if sent else None}))
    return 0
