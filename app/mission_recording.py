"""What a mission puts on its run log (app/run_log.py), beside the wire and the log lines the log taps.

`MissionRecording` is handed each event of the mission at the point it happens: a detection with
what it was for (`detection_context`), a TFOD failure, annotation and fit, a leaf's live signal, the
tree and the frame of each tick, every Depth and Grasp record, and at the end the scorer's truth.
"""
from __future__ import annotations

import time
from pathlib import Path

import py_trees

from app.run_log import RunLog
from behaviours import keys
from behaviours.tfod import TfodOnFailure


def run_log_path(cfg, report: Path | None, log: Path | None, name: str) -> Path:
    """`--log F`, else beside the report (runs/x.json -> runs/x.mcap), else `run_log.folder/<name>/mission.mcap`."""
    if log is not None:
        return log
    if report is not None:
        return report.with_suffix(".mcap")
    return Path(cfg.run_log.folder) / name / "mission.mcap"


def detection_context(runner, perception) -> dict:
    """What a detection was for: the detector version, the running leaf, its TFOD task, the target."""
    tip = runner.root.tip() if runner is not None else None
    node = tip
    while node is not None and not isinstance(node, TfodOnFailure):
        node = node.parent
    task = node.task if node else None
    key = keys.PLACEMENT if task == "place" else keys.TARGET        # Place looks for the bin, not the object
    target = py_trees.blackboard.Blackboard.storage.get(f"{keys.NAMESPACE}/{key}")
    return {"detector_version": perception.version if perception else None,
            "leaf": tip.name if tip else None, "task": task, "target": getattr(target, "label", None)}


class MissionRecording:
    """One mission's records on its run log."""

    def __init__(self, path: Path, cfg, metadata: dict):
        c = cfg.run_log
        self.log = RunLog(path, cfg.robot.topics, jpeg_quality=c.jpeg_quality, queue_size=c.queue_size,
                          chunk_kib=c.chunk_kib,
                          metadata={**metadata, "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                                    "config": cfg.model_dump_json()})
        self._logged: dict[str, int] = {}           # records of each list already on the log, per topic

    @property
    def path(self) -> Path:
        return self.log.path

    def signal(self, name: str, stamp: float, value: float) -> None:
        """A leaf's live signal (`MissionLog.listeners`)."""
        self.log.record("/clickbot/signals", {"name": name, "stamp": stamp, "value": value})

    def tfod_event(self, event: str, **fields) -> None:
        """A TFOD failure, annotation or fit (the checkpoint loaded)."""
        self.log.record("/clickbot/tfod", {"event": event, **fields})

    def saving(self, save):
        """The TFOD learner's `save`, its failure recorded."""
        def logged(failure, robot_pose, version):
            ids = save(failure, robot_pose, version)
            self.tfod_event("failure", task=failure.task, reason=failure.reason, labels=list(failure.labels),
                            image_ids=list(ids), detector_version=version)
            return ids
        return logged

    def annotating(self, annotate):
        """The TFOD learner's `annotate`, the person's answer recorded."""
        async def logged(ids, failure, *args):
            result = await annotate(ids, failure, *args)
            self.tfod_event("annotation", task=failure.task, annotated=list(result.annotated),
                            negatives=list(result.negatives), boxes=result.boxes, seconds=result.seconds,
                            labels=list(result.labels), unanswered=result.unanswered)
            return result
        return logged

    def tick(self, runner, frame, mission_log) -> None:
        """A tick: the frame it ran on, the tree when it changed, the Depth and Grasp records since the last."""
        if frame is not None:
            self.log.image(frame)
        if runner.last_changes:
            tip = runner.root.tip()
            self.log.record("/clickbot/tree", {"tick": runner.ticks, "tip": tip.name if tip else None,
                                               "changes": runner.last_changes})
        for topic, records in (("/clickbot/depth", mission_log.depth_runs),
                               ("/clickbot/grasp", mission_log.grasp_views)):
            for record in records[self._logged.get(topic, 0):]:
                self.log.record(topic, record)
            self._logged[topic] = len(records)

    def close(self, scored: dict | None = None) -> dict:
        """The scorer's truth recorded, the log closed; its counts (a second close only counts)."""
        if scored is not None:
            self.log.record("/clickbot/scored", scored)
        return self.log.close()
