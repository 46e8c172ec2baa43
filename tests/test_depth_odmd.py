"""ODMD: Box_LS reproduces the published validation numbers; the learned/hybrid estimator loads,
is exact on clean data and beats Box_LS on perturbed ODMD-recipe data; the bench writes JSON."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from models.depth import CannotEstimate, DepthEstimate, box_ls_solve, fill_missing_boxes
from models.depth_net import DEFAULT_WEIGHTS, HybridDepth, LearnedDepth
from models.depth_synth import generate

ROOT = Path(__file__).resolve().parent.parent
ODMD = ROOT.parent / "shared" / "data" / "odmd"
PUBLISHED = {"val_normal": 0.00, "val_perturb_detection": 22.01, "val_perturb_motion": 4.57, "val_robot": 22.09}


@pytest.mark.skipif(not ODMD.is_dir(), reason="ODMD validation data not present")
@pytest.mark.parametrize("stem", sorted(PUBLISHED))
def test_box_ls_reproduces_published_validation_error(stem):
    d = np.load(ODMD / f"{stem}.npz")
    z = np.array([box_ls_solve(*fill_missing_boxes(b)[:, 2:].T, m[:, 2])[0]
                  for b, m in zip(d["boxes"], d["camera_movement"])])
    err = np.mean(np.abs(z - d["depth"]) / d["depth"]) * 100
    assert round(err, 2) == pytest.approx(PUBLISHED[stem], abs=1e-9)


def test_generator_recipe_matches_box_ls_behaviour():
    rng = np.random.default_rng(3)
    clean = generate(300, rng, "none")
    assert clean.boxes.shape == (300, 10, 4) and np.all(clean.camera_movement[:, -1] == 0)
    z = np.array([box_ls_solve(b[:, 2], b[:, 3], m[:, 2])[0] for b, m in zip(clean.boxes, clean.camera_movement)])
    np.testing.assert_allclose(z, clean.depth, rtol=1e-9)
    assert 0.2 < clean.depth.min() and clean.depth.max() < 1.35
    with pytest.raises(ValueError, match="perturbation"):
        generate(5, rng, "sideways")


@pytest.fixture(scope="module")
def hybrid():
    return HybridDepth(DEFAULT_WEIGHTS)


def test_hybrid_is_exact_on_clean_and_better_than_box_ls_on_perturbed(hybrid):
    rng = np.random.default_rng(7)
    clean = generate(200, rng, "none")
    np.testing.assert_allclose(hybrid.predict(clean.boxes, clean.camera_movement), clean.depth, rtol=1e-9)
    for kind in ("motion", "detection"):
        b = generate(600, rng, kind)
        boxes = np.stack([fill_missing_boxes(x) for x in b.boxes])
        z_ls = np.array([box_ls_solve(x[:, 2], x[:, 3], m[:, 2])[0] for x, m in zip(boxes, b.camera_movement)])
        err_ls = np.mean(np.abs(z_ls - b.depth) / b.depth)
        err_h = np.mean(np.abs(hybrid.predict(boxes, b.camera_movement) - b.depth) / b.depth)
        assert err_h < 0.8 * err_ls, (kind, err_h, err_ls)


def test_learned_estimator_single_sequence_and_degenerate(hybrid):
    b = generate(1, np.random.default_rng(1), "detection")
    r = hybrid(b.boxes[0], b.camera_movement[0])
    assert isinstance(r, DepthEstimate) and r.depth_m > 0
    assert isinstance(hybrid(b.boxes[0], b.camera_movement[0][:, 2]), CannotEstimate)      # needs 3-D motion
    assert isinstance(hybrid(np.zeros((10, 4)), b.camera_movement[0]), CannotEstimate)
    assert isinstance(hybrid(b.boxes[0], np.zeros((10, 3))), CannotEstimate)
    with pytest.raises(FileNotFoundError, match="weights not found"):
        LearnedDepth("/nonexistent/w.safetensors")


def test_bench_odmd_cli_writes_json(tmp_path, capsys):
    data = tmp_path / "sets"
    data.mkdir()
    rng = np.random.default_rng(0)
    for kind in ("none", "motion"):
        b = generate(50, rng, kind)
        np.savez(data / f"syn_{kind}.npz", boxes=b.boxes, camera_movement=b.camera_movement, depth=b.depth)
    (data / "broken.npz").write_bytes(b"not a zip")
    out = tmp_path / "odmd.json"
    from app.cli import main
    assert main(["bench", "odmd", "--data", str(data), "--json", str(out)]) == 2
    assert "broken.npz" in capsys.readouterr().err                  # a bad file is named, not skipped silently
    assert not out.exists()
    (data / "broken.npz").unlink()
    r = subprocess.run([sys.executable, "-m", "app.cli", "bench", "odmd", "--data", str(data), "--json", str(out)],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    res = json.loads(out.read_text())
    assert json.loads(r.stdout) == res
    assert res["sets"]["syn_none"]["box_ls"] == 0.0 and res["sets"]["syn_none"]["best"] == 0.0
    assert res["sets"]["syn_motion"]["n"] == 50 and res["sets"]["syn_motion"]["best_method"] == "hybrid_box_ls_net"
