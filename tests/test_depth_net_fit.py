"""Pinhole fits (models/depth_fit.py), the ODMD-recipe generator and the learned estimator's
features: exact on clean data, each fit beats Box_LS under the noise it models, a swapped box is
muted, the generator keeps ODMD's geometry, and the shipped network improves on its own reference
fit quickly enough for the Depth task."""

import numpy as np
import pytest

from models.depth_fit import fit_boxes, fit_motion
from models.depth_net import (
    DEFAULT_WEIGHTS,
    N_FEATURES,
    HybridDepth,
    LearnedDepth,
    box_ls_batch,
    ensemble,
    features,
)
from models.depth_synth import generate


def _err(z_hat, z):
    return float(np.mean(np.abs(z_hat - z) / z))


@pytest.fixture(scope="module")
def clean():
    return generate(400, np.random.default_rng(11), "none")


def test_fits_are_exact_on_clean_sequences(clean):
    for theta, _ in (fit_motion(clean.boxes, clean.camera_movement), fit_boxes(clean.boxes, clean.camera_movement)):
        np.testing.assert_allclose(theta[:, 0], clean.depth, rtol=1e-6)
        assert np.all((theta[:, 3] > 0.009) & (theta[:, 3] < 0.176))      # object width within the recipe's sizes


def test_each_fit_beats_box_ls_under_the_noise_it_models():
    rng = np.random.default_rng(5)
    motion = generate(1500, rng, "motion")
    z_ls, _ = box_ls_batch(motion.boxes, motion.camera_movement[..., 2])
    z_mot = fit_motion(motion.boxes, motion.camera_movement)[0][:, 0]
    assert _err(z_mot, motion.depth) < 0.6 * _err(z_ls, motion.depth)     # centres + lateral motion add information
    det = generate(1500, rng, "detection")
    z_ls, _ = box_ls_batch(det.boxes, det.camera_movement[..., 2])
    z_rob = fit_boxes(det.boxes, det.camera_movement, iters=6, robust=0.002)[0][:, 0]
    assert _err(z_rob, det.depth) < 0.3 * _err(z_ls, det.depth)           # swapped boxes no longer dominate


def test_robust_box_fit_mutes_one_swapped_box(clean):
    boxes = clean.boxes[:50].copy()
    boxes[:, 4] = clean.boxes[50:100, 4]                                   # observation 4 from other sequences
    z_plain = fit_boxes(boxes, clean.camera_movement[:50], iters=3)[0][:, 0]
    theta, res = fit_boxes(boxes, clean.camera_movement[:50], iters=8, robust=0.002)
    assert _err(theta[:, 0], clean.depth[:50]) < 0.01 < _err(z_plain, clean.depth[:50])
    assert np.mean(np.argmax(res, axis=1) == 4) > 0.9                      # and points at the bad observation


def test_generator_keeps_odmd_geometry():
    rng = np.random.default_rng(2)
    b = generate(3000, rng, "none")
    assert np.all((b.boxes[..., :2] > 0) & (b.boxes[..., :2] < 1))         # objects stay in view
    start = b.depth - b.camera_movement[:, 0, 2]

    def in_range(z):
        return np.mean((z >= 0.55) & (z <= 1.0))
    assert 0.7 < in_range(start) < 0.9 and 0.7 < in_range(b.depth) < 0.9  # start and end swapped in half
    assert np.all(np.abs(b.camera_movement[:, 0, 2]) >= 0.05 - 1e-12)
    both = generate(500, rng, "all")
    r = both.boxes[..., 2] / both.boxes[..., 3]
    assert np.all(r.std(1) > 1e-6) and np.abs(both.camera_movement[:, 0, 2]).min() < 0.05   # boxes and motion noisy
    robot = generate(300, rng, "robot")
    steps = np.diff(robot.camera_movement, axis=1)
    np.testing.assert_allclose(steps, steps[:, :1].repeat(9, axis=1), atol=1e-12)   # straight, evenly spaced


def test_features_are_finite_and_sized_and_reference_is_exact_on_clean(clean):
    x, z_ref = features(clean.boxes, clean.camera_movement)
    assert x.shape == (len(clean.depth), N_FEATURES) and np.all(np.isfinite(x))
    inside = (clean.depth > 0.08) & (clean.depth < 2.5)
    np.testing.assert_allclose(z_ref[inside], clean.depth[inside], rtol=1e-6)


def test_shipped_network_improves_its_reference_and_answers_one_sequence():
    rng = np.random.default_rng(9)
    hybrid = HybridDepth(DEFAULT_WEIGHTS)
    for kind in ("detection", "all"):
        b = generate(800, rng, kind)
        _, z_ref = features(b.boxes, b.camera_movement)
        assert _err(hybrid.predict(b.boxes, b.camera_movement), b.depth) < 0.9 * _err(z_ref, b.depth), kind
    one = generate(1, rng, "detection")
    r = hybrid(one.boxes[0], one.camera_movement[0])     # the Depth task's call (its speed: `clickbot bench odmd`)
    assert r.depth_m > 0 and abs(r.depth_m - one.depth[0]) / one.depth[0] < 0.5


def test_ensemble_file_holds_every_member_and_averages_them(tmp_path):
    out = tmp_path / "ens.safetensors"
    ensemble([DEFAULT_WEIGHTS, DEFAULT_WEIGHTS], out)
    single, both = LearnedDepth(DEFAULT_WEIGHTS), LearnedDepth(out)
    assert len(both.nets) == 2 * len(single.nets)
    b = generate(40, np.random.default_rng(4), "all")
    np.testing.assert_allclose(both.predict(b.boxes, b.camera_movement), single.predict(b.boxes, b.camera_movement),
                               rtol=1e-6)
