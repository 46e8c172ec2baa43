"""The Depth task's estimators by name (models/depth_methods.py) on pixel boxes, and the replay bench
that scores them on what missions' Depths saw (app/bench/depth_replay.py)."""
import json

import numpy as np
import pytest

from app.bench.depth_replay import convergence, plot_convergence, replay_runs
from app.bench.depth_replay import main as replay_main
from app.config import ConfigError, load_config
from behaviours.mission_log import MissionLog
from models.depth import DepthEstimate
from models.depth_methods import METHODS, active_estimator, depth_method

CFG = load_config()
CAM = CFG.robot.hand_camera


def approach(rng, n=30, partial=(), top_m=0.18, size_m=(0.07, 0.05), noise_px=0.0):
    """A Depth-like approach from 0.55 m to `top_m` over an object with the servo's sideways wobble:
    (pixel boxes [xc, yc, w, h] (n,4), camera movement in the last camera's frame (n,3), camera
    positions (n,3) in a frame whose z is the optical axis). Boxes in `partial` cover 60 % of the width."""
    z = np.linspace(0.55, top_m, n)
    xy = np.cumsum(rng.normal(0.0, 0.002, (n, 2)), axis=0)
    cams = np.column_stack([xy, -z])
    movement = cams - cams[-1]
    xc, yc = CAM.cx - CAM.fx * xy[:, 0] / z, CAM.cy - CAM.fy * xy[:, 1] / z
    boxes = np.column_stack([xc, yc, CAM.fx * size_m[0] / z, CAM.fy * size_m[1] / z])
    boxes += rng.normal(0.0, noise_px, boxes.shape)
    for i in partial:
        boxes[i, 2] *= 0.6
    return boxes, movement, cams


@pytest.mark.parametrize("name", METHODS)
def test_every_method_is_exact_on_a_clean_approach(name):
    boxes, movement, _ = approach(np.random.default_rng(0))
    result = depth_method(name, CAM)(boxes, movement)
    assert isinstance(result, DepthEstimate) and result.depth_m == pytest.approx(0.18, abs=1e-3), result


def test_the_fits_are_dragged_less_than_box_ls_by_partial_boxes():
    """12 approaches, each with three boxes at 60 % width and 1.5 px jitter (a learned detector's
    partial boxes). Measured: mean error box_ls 9.1 mm, fits 5.0 mm (the hybrid 14.8 mm: its network
    never saw depths below 0.225 m, so it is not asserted here)."""
    fits, box_ls = depth_method("fits", CAM), depth_method("box_ls", CAM)
    err = {"fits": [], "box_ls": []}
    for seed in range(12):
        boxes, movement, _ = approach(np.random.default_rng(seed), partial=(20, 25, 29), noise_px=1.5)
        err["fits"].append(abs(fits(boxes, movement).depth_m - 0.18))
        err["box_ls"].append(abs(box_ls(boxes, movement).depth_m - 0.18))
    assert np.mean(err["fits"]) < 0.7 * np.mean(err["box_ls"]), err


def test_the_estimator_from_config_uses_depth_method():
    cfg = load_config(overrides=["depth.method=fits"])
    est = active_estimator(cfg.depth, cfg.robot.hand_camera)
    boxes, _, cams = approach(np.random.default_rng(2))
    for box, c in zip(boxes, cams):
        pose = np.eye(4)
        pose[:3, 3] = c
        est.add(box, pose)
    assert est.latest.method == "pinhole_fits" and est.latest.depth_m == pytest.approx(0.18, abs=1e-3)
    assert est.movement().shape == (30, 3) and np.allclose(est.movement()[-1], 0.0)


def test_a_camera_the_fits_do_not_model_is_a_config_error():
    with pytest.raises(ConfigError, match="depth.method"):
        load_config(overrides=["depth.method=hybrid", "robot.hand_camera.fx=300"])
    load_config(overrides=["depth.method=box_ls", "robot.hand_camera.fx=300"])     # Box_LS is scale-free


def mission_report(tops, n_runs=1, top_m=0.18):
    """A report as a simulated mission writes it: the Depth runs of the mission log and the scorer's tops."""
    log = MissionLog()
    boxes, movement, cams = approach(np.random.default_rng(3), top_m=top_m)
    pose = np.eye(4)
    pose[:3, 3] = cams[-1]
    for _ in range(n_runs):
        log.record_depth("mug", boxes, movement, pose, 0.18, "box_ls")
    return {"depth_runs": log.depth_runs, "scored": {"objects": {"mug": {"depth_tops": tops}}}}


def test_replay_scores_each_run_against_the_top_along_its_last_optical_axis(tmp_path, capsys):
    # the camera ends at z = -0.18 looking along +z: a top at the origin is 0.18 m ahead; one 2 cm farther
    path = tmp_path / "report.json"
    path.write_text(json.dumps(mission_report([[0.0, 0.0, 0.02]], top_m=0.18)))
    assert replay_main(type("A", (), {"reports": [str(path)], "json": None})(), CFG) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["compared"] == 1 and out["rows"][0]["truth_m"] == pytest.approx(0.20)
    for name in METHODS:                        # every method estimates 0.18: 2 cm short of the truth
        assert out["methods"][name]["bias_m"] == pytest.approx(-0.02, abs=1e-3), out["methods"]


def test_runs_and_tops_that_do_not_pair_up_are_reported_not_guessed():
    runs, problems = replay_runs(mission_report([[0.0, 0.0, 0.0]], n_runs=2))
    assert runs == [] and problems == ["mug: 2 Depth runs but 1 scored tops: not joined"]


def test_the_convergence_figure_follows_the_estimate_along_the_approach(tmp_path, capsys):
    import matplotlib.image

    path = tmp_path / "report.json"
    boxes, movement, _ = approach(np.random.default_rng(5), noise_px=1.0)
    report = mission_report([[0.0, 0.0, 0.0]])
    report["depth_runs"][0].update(boxes=boxes.tolist(), movement=movement.tolist())
    path.write_text(json.dumps(report))
    run = replay_runs(report)[0][0]
    series = convergence(run, depth_method("box_ls", CAM))
    travel = [t for t, _ in series]
    assert travel == sorted(travel) and travel[-1] == pytest.approx(0.55 - 0.18)
    first, last = abs(series[2][1] - 0.18), abs(series[-1][1] - 0.18)
    assert last < 0.01 and last < first                 # the estimate settles on the true depth as the camera nears
    png = tmp_path / "depth.png"
    args = type("A", (), {"reports": [str(path)], "json": None, "plot": str(png), "plot_run": 0})()
    assert replay_main(args, CFG) == 0
    assert json.loads(capsys.readouterr().out)["plot"]["label"] == "mug"
    assert matplotlib.image.imread(png).shape[1] > 400
    args.plot_run = 3
    assert replay_main(args, CFG) == 2 and "--plot-run 3" in capsys.readouterr().err
    plot_convergence(run, {"box_ls": []}, tmp_path / "empty.png")       # a method with no estimate: no line
