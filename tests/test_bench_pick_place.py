"""The pick-and-place ablations: without TFOD the mission makes no updates and detects and tracks at 0.1; a prior
store is copied fresh for every seed (images and annotation, never its checkpoints, never changed);
rates are over every task object; a missing prior store is refused with its path."""
import json
import subprocess
import sys
from pathlib import Path

from app.bench import with_targets
from app.bench.pick_place import configured, copy_prior, markdown, seed_config, summarise
from app.config import load_config

ROOT = Path(__file__).resolve().parents[1]


def test_no_tfod_turns_updates_off_and_the_threshold_down_the_others_keep_the_config():
    cfg = load_config()
    off = configured(cfg, "no-tfod")
    assert off.tfod.updates is False and off.detector.confidence == 0.1
    assert off.detector.track_confidence == 0.1     # the tracked target's cut too: Servo..Place see boxes of 0.1 up
    assert cfg.tfod.updates is True and configured(cfg, "prior") is cfg


def test_each_seed_names_the_scenes_objects_to_find_and_the_config_keeps_none():
    cfg = load_config()
    run_cfg = seed_config(cfg, "vosvs", 12)
    assert run_cfg.sim.scene == "vosvs" and run_cfg.sim.seed == 12
    assert len(run_cfg.find.targets) == 3 and "bin" not in run_cfg.find.targets
    assert len(seed_config(cfg, "clutter", 23).find.targets) == 3      # the trial's objects, not the clutter
    assert cfg.find.targets == ()


def test_the_prior_store_is_copied_fresh_without_its_checkpoints(tmp_path):
    prior = tmp_path / "prior"
    (prior / "images").mkdir(parents=True)
    (prior / "checkpoints").mkdir()
    (prior / "images" / "1.png").write_bytes(b"png")
    (prior / "store.json").write_text(json.dumps({"images": [1]}))
    store = tmp_path / "run" / "store"
    (store / "images").mkdir(parents=True)
    (store / "images" / "9.png").write_bytes(b"left by an interrupted run")
    copy_prior(prior, store)
    assert sorted(p.name for p in store.iterdir()) == ["images", "store.json"]
    assert [p.name for p in (store / "images").iterdir()] == ["1.png"]
    (store / "store.json").write_text("changed by the mission")
    assert json.loads((prior / "store.json").read_text()) == {"images": [1]}


def test_rates_are_over_all_objects_of_all_runs():
    runs = [{"objects": [{"vs": True, "de": True, "grasp": True}, {"vs": True, "de": False, "grasp": False}],
             "clicks": 3, "placement_clicks": 1, "robot_seconds": 200.0, "training_seconds": 40.0},
            {"objects": [{"vs": False, "de": False, "grasp": False}], "clicks": 0, "robot_seconds": 100.0,
             "training_seconds": 0.0}]
    s = summarise(runs)
    assert s["objects"] == 3 and s["vs_rate"] == 0.6667 and s["de_rate"] == 0.3333 and s["grasp_rate"] == 0.3333
    assert s["clicks_per_object"] == 1.0 and s["placement_clicks_per_object"] == 0.33
    assert s["robot_s_per_object"] == 100.0
    table = markdown({"config": "prior", "scene": "vosvs", "summary": s,
                      "runs": [{**r, "seed": k} for k, r in enumerate(runs)]})
    assert "| prior | vosvs | 3 | 66.7 % | 33.3 % | 33.3 % | 1.0 (0.33 bin) |" in table
    assert "| 0 | 2 | 2 / 2 | 1 / 2 | 1 / 2 | 3 (1) |" in table


def test_a_missing_prior_store_is_refused_with_its_path(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "app.cli", "bench", "pick-place", "--config", "no-tfod",
                           "--prior", str(tmp_path / "none")], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and f"{tmp_path / 'none'}/store.json not found" in proc.stderr


def test_no_tfod_refuses_a_prior_store_that_has_no_bin(tmp_path):
    """Without TFOD nothing would learn the bin: every Grasp would fail for want of a placement."""
    prior = tmp_path / "vosvs-store"
    (prior / "images").mkdir(parents=True)
    (prior / "store.json").write_text(json.dumps({
        "images": [{"id": 1}], "categories": [{"id": 1, "name": "domino"}, {"id": 2, "name": "bin"}],
        "annotations": [{"image_id": 1, "category_id": 1}]}))     # a bin category, but no bin box
    proc = subprocess.run([sys.executable, "-m", "app.cli", "bench", "pick-place", "--config", "no-tfod",
                           "--prior", str(prior)], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "has no 'bin' boxes" in proc.stderr


def test_a_detected_label_that_is_not_in_the_scene_is_no_object_of_the_rates():
    from app.bench.pick_place import scene_objects
    report = {"task_objects": ["orange", "soup_can"],
              "objects": [{"name": "orange"}, {"name": "soup_can"}, {"name": "bottle"}],   # bottle: a false box
              "scored": {"objects": {"orange": {"servoed": True, "depth": True, "placed": True},
                                     "soup_can": {"servoed": True}, "bottle": {}}}}
    assert scene_objects(report) == [{"name": "orange", "vs": True, "de": True, "grasp": True},
                                     {"name": "soup_can", "vs": True, "de": False, "grasp": False}]


def test_a_negative_seed_is_refused_by_name_before_anything_runs():
    proc = subprocess.run([sys.executable, "-m", "app.cli", "bench", "pick-place", "--config", "zero", "--seeds", "4",
                           "-1"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "--seeds: -1: a seed is an integer >= 0" in proc.stderr, proc.stderr


async def test_told_the_trials_objects_the_evaluation_scores_them_and_not_the_clutter(monkeypatch):
    """A clutter scene holds the trial's three objects among others: the mission's task objects
    (the report's `task_objects`, the pick-place rate's denominator) are those Find was told."""
    import types

    import app.evaluation as evaluation

    poses = types.SimpleNamespace(objects=[types.SimpleNamespace(label=label, kind=kind, position=(1.0, 0.0, 0.0))
                                           for label, kind in (("domino", "object"), ("mug", "object"),
                                                               ("marker", "object"), ("bin", "bin"))])

    class Sim:
        def __init__(self, *args, **kwargs):
            pass

        def object_poses(self):
            return poses

    monkeypatch.setattr(evaluation, "SimServices", Sim)
    told = with_targets(load_config(), ["marker", "domino", "lego_brick"])
    assert await evaluation.SimEvaluation(told).start("tcp/x") == ["domino", "marker"]
    assert await evaluation.SimEvaluation(load_config()).start("tcp/x") == ["domino", "mug", "marker"]
