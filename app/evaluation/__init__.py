"""Evaluation in simulation: the only code that reads simulator ground truth.

- `sim_services.py`: the client of the simulator's `sim/` services (ground-truth boxes, object
  poses, contacts; reset, step, moving objects);
- `oracle.py`: the sim oracle that plays the annotating person, and the ground-truth-boxes
  detector of the `mission.detector: oracle` ablation;
- `scorer.py`: the mission scorer (each stage checked against ground truth) and scene pruning.

`SimEvaluation` bundles them as the mission's `Evaluation` (app/missions.py). The CLI composes it
with a simulated mission; the mission never imports this package (an import-linter contract in
pyproject.toml keeps it so), which is what "the mission never sees ground truth" means in code.
"""
from __future__ import annotations

from app.evaluation.oracle import OracleAnnotator, OracleBoxesDetector
from app.evaluation.scorer import TASK_OBJECT_KINDS, MissionScorer, prune_scene
from app.evaluation.sim_services import SimServices


def with_scene(cfg, scene: str | None = None, seed: int | None = None):
    """cfg with the simulator's scene and seed set (None keeps the config's); ValueError names an
    unknown scene and the known ones."""
    update = {}
    if scene:
        from sim_driver.scenes import SCENES  # pybullet: only when a scene is named
        if scene not in SCENES:
            raise ValueError(f"--scene {scene!r}: unknown scene; known: {', '.join(SCENES)}")
        update["scene"] = scene
    if seed is not None:
        update["seed"] = int(seed)
    return cfg.model_copy(update={"sim": cfg.sim.model_copy(update=update)}) if update else cfg


class SimEvaluation:
    """Oracle annotator, ablation detector (mission.detector: oracle) and scorer of one simulated mission."""

    def __init__(self, cfg):
        self.cfg = cfg
        self.sim: SimServices | None = None
        self.scorer: MissionScorer | None = None
        self._annotator: OracleAnnotator | None = None

    async def start(self, endpoint: str) -> list[str]:
        cfg = self.cfg
        self.sim = SimServices(cfg.robot, cfg.zenoh, endpoint=endpoint)
        self.scorer = MissionScorer(self.sim, cfg)
        if cfg.mission.sim_keep_targets or cfg.mission.sim_keep_labels:
            objects = prune_scene(self.sim, cfg.mission.sim_keep_targets, cfg.mission.sim_keep_labels)
        else:
            objects = [o.label for o in self.sim.object_poses().objects if o.kind in TASK_OBJECT_KINDS]
        targets = set(cfg.find.targets)
        if targets:                          # told the trial's objects: the rest of the scene is clutter
            objects = [label for label in objects if label in targets]
        self.scorer.remember_start()
        return objects

    def annotator(self, store) -> OracleAnnotator:
        self._annotator = OracleAnnotator(store, self.sim, self.cfg)
        return self._annotator

    def detector(self) -> OracleBoxesDetector | None:
        if self.cfg.mission.detector != "oracle":
            return None
        return OracleBoxesDetector(self.sim, self.cfg.mission.oracle_min_visible)

    def remember(self, frame, detections) -> None:
        if self._annotator is not None:
            self._annotator.remember(frame)

    async def on_event(self, stage: str, label: str) -> None:
        await self.scorer.on_event(stage, label)

    def summary(self) -> dict | None:
        return self.scorer.summary() if self.scorer is not None else None

    def close(self) -> None:
        if self.sim is not None:
            self.sim.close()
