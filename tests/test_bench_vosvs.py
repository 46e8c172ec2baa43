"""The VOSVS benchmark's protocol: eight trials, two per object set with six different objects of the
set, every support height once per trial; what a trial added to the shared store is counted per
object; the harness stages a trial's objects onto the support heights it was given."""
import subprocess
import sys
from pathlib import Path

import numpy as np
from helpers import sim_process

from app.bench.store_cost import added
from app.bench.vosvs import HEIGHTS, VosvsEvaluation, markdown, summarise, trial_plan
from app.evaluation.sim_services import SimServices

ROOT = Path(__file__).resolve().parents[1]


def test_eight_trials_two_per_set_six_different_objects_each_support_once():
    plan = trial_plan(0)
    assert [t["set"] for t in plan] == ["tool", "tool", "food", "food", "kitchen", "kitchen", "shape", "shape"]
    for k in range(0, 8, 2):
        objects = plan[k]["objects"] + plan[k + 1]["objects"]
        assert len(set(objects)) == 6, objects
    assert all(sorted(t["support_m"]) == sorted(HEIGHTS) for t in plan)
    assert trial_plan(0) == plan and trial_plan(1) != plan


def test_a_trial_counts_only_what_it_added_to_the_store():
    cats = [{"id": 1, "name": "mug"}, {"id": 2, "name": "tray"}]
    before = {"images": [{"id": 1, "task": "find", "state": "annotated", "seconds": 7.0}],
              "annotations": [{"image_id": 1, "category_id": 1}], "categories": cats}
    after = {"images": before["images"] + [{"id": 2, "task": "servo", "state": "annotated", "seconds": 14.0},
                                           {"id": 3, "task": "depth", "state": "pending"}],
             "annotations": before["annotations"] + [{"image_id": 2, "category_id": 1},
                                                     {"image_id": 2, "category_id": 2}], "categories": cats}
    cost = added(before, after, ["mug", "tray", "plate"])
    assert cost["clicks"] == 2 and cost["annotation_seconds"] == 14.0
    assert cost["examples"] == {"find": 0, "servo": 1, "depth": 0, "grasp": 0, "place": 0}
    assert cost["clicks_by_label"] == {"mug": 1, "tray": 1, "plate": 0}


def test_the_summary_rates_are_over_all_objects_and_the_table_lists_each():
    def obj(name, vs, de):
        return {"name": name, "support_m": 0.0, "vs": vs, "de": de, "clicks": 1}
    trials = [{"set": "tool", "objects": [obj("a", True, True), obj("b", True, False)], "clicks": 4,
               "annotation_seconds": 28.0, "robot_seconds": 100.0, "training_seconds": 50.0,
               "examples": {"find": 2, "servo": 1, "depth": 0, "grasp": 1}},
              {"set": "food", "objects": [obj("c", False, False), obj("d", True, True)], "clicks": 2,
               "annotation_seconds": 14.0, "robot_seconds": 60.0, "training_seconds": 30.0,
               "examples": {"find": 1, "servo": 0, "depth": 1}}]
    s = summarise(trials)
    assert s["objects"] == 4 and s["vs_rate"] == 0.75 and s["de_rate"] == 0.5
    assert s["clicks_per_object"] == 1.5 and s["robot_s_per_object"] == 40.0
    assert s["examples_per_object"] == {"find": 0.75, "servo": 0.25, "depth": 0.25, "grasp": 0.25}
    table = markdown({"trials": trials, "summary": s})
    assert table.count("\n| ") >= 4 + 3 and "| 75.0 % | 50.0 % |" in table


def test_a_bad_trial_count_is_refused():
    proc = subprocess.run([sys.executable, "-m", "app.cli", "bench", "vosvs", "--trials", "9"], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "--trials 9" in proc.stderr


def test_the_trial_objects_are_staged_on_their_supports_and_the_scene_objects_parked():
    trial = {"set": "kitchen", "objects": ["plate", "mug", "tumbler"], "support_m": [0.25, 0.125, 0.0]}
    with sim_process(scene="vosvs", seed=3, mode="realtime") as sim:
        truth = SimServices(sim.cfg.robot, sim.cfg.zenoh, sim.endpoint)
        try:
            before = {o.label for o in truth.object_poses().objects if o.kind == "object"}
            harness = VosvsEvaluation(sim.cfg, trial)
            harness.sim = truth
            harness._stage()
            import time
            time.sleep(1.0)                           # the bodies settle
            after = [o for o in truth.object_poses().objects if o.kind == "object"]
        finally:
            truth.close()
    near = {o.label: o for o in after if abs(o.position[0]) < 5}
    assert set(near) == {"plate", "mug", "tumbler"} and not before & set(near)
    # the plate is wider than a support's top: it takes the floor, the others keep their heights
    assert harness.support_m["plate"] == 0.0
    assert {harness.support_m["mug"], harness.support_m["tumbler"]} == {0.125, 0.25}
    for label, o in near.items():
        assert abs(o.aabb[0][2] - harness.support_m[label]) < 0.01, (label, o.aabb)
        assert np.hypot(o.position[0] - 0.75, 0) < 0.2                   # in the row before the robot
