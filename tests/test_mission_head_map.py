"""A short `cups` mission with the head RGB-D map and ground-truth boxes: the cup is found by the head
camera, picked from the map (no Depth task) and put into the bin of its colour, as the simulator scores it.
Marked slow."""
import json
import random

import pytest

from app.bench.dynamic import DynamicEvaluation
from app.config import load_config
from app.evaluation import with_scene
from app.missions import Mission, MissionSpec


@pytest.mark.slow                 # about 3 min: run with `-m slow` (the default suite keeps under 15 min on 2 cores)
async def test_a_cup_is_picked_from_the_head_map_and_placed_in_the_bin_of_its_colour(tmp_path):
    cfg = with_scene(load_config(overrides=[
        "find.camera=head", "place.variant=bin-by-colour", "mission.detector=oracle", "mission.sim_keep_targets=1",
        "vs_learning.max_updates=8", f"mission.lplus_file={tmp_path / 'lplus.npy'}",
        f"mission.swap_file={tmp_path / 'swap.json'}"]), "cups", 0)
    evaluation = DynamicEvaluation(cfg, random.Random(0), scatter=False, move_bins=False)
    spec = MissionSpec(kind="tidy-up", annotator="oracle", report=tmp_path / "report.json", store=tmp_path / "store",
                       max_seconds=400)
    assert await Mission(spec, cfg, evaluation).run() == 0
    report = json.loads(spec.report.read_text())
    assert evaluation.objects == 1 and evaluation.picks == 1
    assert evaluation.placed_correct == 1, report["stopped"]
    leaves = set(report["robot_seconds_by_task"])       # the leaves that ran: the map's, no Depth
    assert {"HeadFind", "GoToMapped", "MapDepth", "HeadFindPlacement[bin-by-colour]"} <= leaves
    assert "Depth" not in leaves and "Find" not in leaves
