"""Box_LS and the active depth estimator: exact on clean data, bounded under noise, explicit on
degenerate input."""
import numpy as np
import pytest

from behaviours.config import DepthConfig
from behaviours.depth import approach_done
from models.depth import ActiveDepthEstimator, CannotEstimate, DepthEstimate, box_ls, fill_missing_boxes, relative_dz


def sequence(z_final=0.6, size=(0.05, 0.08), f=205.5, n=10, travel=0.3):
    """Camera advancing `travel` m toward an object; boxes [xc, yc, w, h] in px, dz per ODMD."""
    dz = np.linspace(-travel, 0.0, n)                # observation i was |dz_i| farther away
    z_i = z_final - dz
    boxes = np.stack([np.full(n, 320.0), np.full(n, 240.0), f * size[0] / z_i, f * size[1] / z_i], axis=1)
    return boxes, dz


def test_box_ls_exact_on_synthetic_sequence():
    boxes, dz = sequence()
    r = box_ls(boxes, dz)
    assert isinstance(r, DepthEstimate)
    assert r.depth_m == pytest.approx(0.6, abs=1e-9)
    assert r.n_observations == 10


def test_box_ls_error_bounded_under_box_noise():
    rng = np.random.default_rng(0)
    errs = []
    for _ in range(200):
        z_true = rng.uniform(0.3, 1.0)
        boxes, dz = sequence(z_final=z_true)
        noisy = boxes.copy()
        noisy[:, 2:] *= 1 + 0.01 * rng.standard_normal(noisy[:, 2:].shape)    # 1 % size noise
        r = box_ls(noisy, dz)
        assert isinstance(r, DepthEstimate)
        errs.append(abs(r.depth_m - z_true) / z_true)
    assert np.mean(errs) < 0.05 and np.max(errs) < 0.3


def test_missing_boxes_take_nearest_valid_observation():
    boxes, dz = sequence()
    holed = boxes.copy()
    holed[[0, 5, 9]] = 0.0
    filled = fill_missing_boxes(holed)
    np.testing.assert_array_equal(filled[0], boxes[1])
    np.testing.assert_array_equal(filled[5], boxes[4])        # tie 4 / 6 -> the earlier
    np.testing.assert_array_equal(filled[9], boxes[8])
    r = box_ls(holed, dz)
    assert isinstance(r, DepthEstimate) and r.n_observations == 7


@pytest.mark.parametrize("boxes, dz, reason", [
    (sequence()[0][:1], [0.0], "only one observation"),
    (np.zeros((5, 4)), np.linspace(-0.2, 0, 5), "no observation has a detection"),
    (sequence()[0], np.zeros(10), "no camera motion"),
    (sequence()[0], np.r_[np.nan, np.zeros(9)], "NaN"),
    (np.r_[sequence()[0][:9], [[np.nan, 1, 2, 3]]], sequence()[1], "NaN"),
    (np.tile([[320, 240, 20.0, 30.0]], (10, 1)), sequence()[1], "does not change"),
])
def test_degenerate_input_is_cannot_estimate(boxes, dz, reason):
    r = box_ls(np.asarray(boxes, float), np.asarray(dz, float))
    assert isinstance(r, CannotEstimate)
    assert reason in r.reason


def test_shrinking_box_while_advancing_gives_no_number():
    boxes, dz = sequence()
    r = box_ls(boxes[::-1].copy(), dz)          # inconsistent: box shrinks while approaching
    assert isinstance(r, CannotEstimate) and "non-positive" in r.reason


def pose(z, yaw=0.0, x=0.0):
    """Camera looking straight down (optical z = -world z) from height z, yawed about the axis."""
    c, s = np.cos(yaw), np.sin(yaw)
    t = np.eye(4)
    t[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ np.diag([1, -1, -1])
    t[:3, 3] = [x, 0, z]
    return t


def test_relative_dz_uses_the_last_optical_axis():
    poses = [pose(1.0, 0.3), pose(0.8, 0.1, x=0.05), pose(0.5)]
    np.testing.assert_allclose(relative_dz(poses), [-0.5, -0.3, 0.0], atol=1e-12)


def test_active_estimator_done_within_stop_and_median_for_grasping():
    rng = np.random.default_rng(1)
    est = ActiveDepthEstimator(stop_m=0.2, aggregate_every_m=0.05)
    obj_h, size = 0.05, 0.06                    # object top 5 cm above the floor
    results = []
    for cam_h in np.arange(0.9, 0.1, -0.01):
        z = cam_h - obj_h
        w = 205.5 * size / z * (1 + 0.005 * rng.standard_normal())
        results.append(est.add([320, 240, w, w], pose(cam_h)))
        if est.done:
            break
    assert isinstance(results[0], CannotEstimate)
    assert est.done and est.latest.depth_m <= 0.2
    g = est.grasp_depth()
    true = cam_h - obj_h
    assert isinstance(g, DepthEstimate) and abs(g.depth_m - true) < 0.01
    assert g.n_observations == len(est.aggregated_points()) >= 10
    # the aggregate refers to the object: from a pose 0.1 m higher the depth is 0.1 m more
    assert est.grasp_depth(pose(cam_h + 0.1)).depth_m == pytest.approx(g.depth_m + 0.1, abs=1e-9)


def test_active_estimator_missing_detection_and_bad_pose():
    est = ActiveDepthEstimator()
    assert isinstance(est.add(None, pose(0.8)), CannotEstimate)
    with pytest.raises(ValueError, match="4x4"):
        est.add([1, 2, 3, 4], np.eye(3))
    assert not est.done
    assert isinstance(est.grasp_depth(), CannotEstimate)


def test_final_estimate_beats_the_median_of_early_estimates_on_pixel_count_boxes():
    """Boxes counted in whole pixels (rounded, half a pixel short, as the simulator's segmentation
    gives them) of a 3.5 cm object: the early 5 cm estimates have tiny baselines and drag the
    paper's median down; Box_LS on the whole approach ("final", the Depth task's default) does not."""
    obj_h, size = 0.2, 0.035
    estimators = {a: ActiveDepthEstimator(stop_m=0.2, aggregate_every_m=0.05, aggregate=a)
                  for a in ("median", "final")}
    for cam_h in np.arange(0.78, 0.3, -0.012):
        w = np.round(205.5 * size / (cam_h - obj_h) - 0.5)
        for est in estimators.values():
            est.add([320, 240, w, w], pose(cam_h))
        if estimators["final"].done:
            break
    true = cam_h - obj_h
    errors = {a: abs(est.grasp_depth().depth_m - true) for a, est in estimators.items()}
    assert errors["final"] < 0.5 * errors["median"], errors
    assert errors["final"] < 0.02, errors
    with pytest.raises(ValueError, match="aggregate"):
        ActiveDepthEstimator(aggregate="mean")


def test_growth_check_refuses_an_estimate_the_boxes_did_not_grow_for():
    """A standing domino seen from above (Depth in a web-annotated mission): 12-17 px boxes over
    0.16 m of approach, one small early box; Box_LS says within 0.2 m although the boxes grew by
    a third of what that depth implies. Pixel-count boxes of a 3.5 cm object that did grow pass."""
    w = [9, 13, 13, 13, 13, 13, 12, 13, 12, 13, 13, 13]
    h = [9, 12, 13, 11, 12, 14, 13, 15, 15, 17, 15, 17]
    est = ActiveDepthEstimator(stop_m=0.2)
    for cam_h, bw, bh in zip(np.linspace(0.46, 0.30, len(w)), w, h):
        est.add([320, 240, bw, bh], pose(cam_h))
    assert est.done and est.latest.depth_m < 0.2                   # the estimate alone would stop Depth
    assert not est.growth_supports(0.5)
    assert est.growth_supports(0.0)                                 # 0 = the check is off

    grown = ActiveDepthEstimator(stop_m=0.2)
    for cam_h in np.arange(0.46, 0.15, -0.01):
        bw = np.round(205.5 * 0.035 / cam_h - 0.5)
        grown.add([320, 240, bw, bw], pose(cam_h))
        if grown.done:
            break
    assert abs(grown.latest.depth_m - cam_h) < 0.02 and grown.growth_supports(0.5)


def test_an_estimate_still_rising_is_not_settled_and_a_steady_one_is():
    """A standing domino on a learned detector's boxes (mission log, 2026-12-13 23:59): 10-17 px over
    0.165 m of approach. Box_LS said 0.150 m and every other stop rule passed, but over the last
    5 cm the estimated top had moved 8 cm deeper; the fingers closed 5 cm past that estimate and on
    nothing. Exact boxes of the same approach settle within millimetres."""
    w = [10.1, 12.8, 11.4, 11.5, 15.8, 17.1, 15.8, 17.1, 16.3, 15.6, 15.9, 15.7, 17.5]
    h = [11.0, 9.9, 10.5, 11.1, 15.3, 14.0, 15.2, 13.9, 13.7, 14.5, 15.4, 13.9, 17.3]
    dz = [-0.165, -0.165, -0.151, -0.132, -0.116, -0.108, -0.083, -0.077, -0.062, -0.046, -0.039, -0.015, 0.0]
    top = 0.10                                                     # any height: only dz matters
    noisy, exact = ActiveDepthEstimator(stop_m=0.2), ActiveDepthEstimator(stop_m=0.2)
    for bw, bh, d in zip(w, h, dz):
        cam_h = top + 0.35 - d                                     # the true depth at the end: 0.35 m
        noisy.add([320, 240, bw, bh], pose(cam_h))
        side = 205.5 * 0.024 / (cam_h - top)
        exact.add([320, 240, side, side], pose(cam_h))
    assert noisy.done and noisy.growth_supports(0.5)               # the earlier rules would stop here ...
    assert not noisy.settled(0.03)                                 # ... this one goes on approaching
    assert exact.settled(0.03) and exact.latest.depth_m == pytest.approx(0.35, abs=1e-6)
    early = ActiveDepthEstimator(stop_m=0.2)
    for d in (0.0, -0.01, -0.02):                                  # under 5 cm of approach: nothing to compare
        early.add([320, 240, 20, 20], pose(0.5 + d))
    assert not early.settled(0.03)


def test_a_near_estimate_the_widths_and_heights_disagree_on_is_not_near_by_each_size():
    """A standing domino on a learned detector's boxes (bench vosvs seed 2, 2026-12-22): the heights
    jumped from 5-6 px to 10-13 px after 0.1 m of approach. Box_LS said 0.12 m when the domino
    was 0.43 m away, under depth.unsettled_stop_m, and Depth stopped unsettled; the widths alone
    put it much farther. Exact boxes of an object that is that near agree on both sizes."""
    w = [12.61, 14.03, 12.65, 14.99, 13.95, 15.12, 17.39, 18.02, 18.22, 15.77, 17.55, 16.92, 18.81]
    h = [5.26, 5.95, 5.21, 5.56, 5.03, 5.94, 12.65, 11.73, 11.6, 9.81, 12.54, 11.65, 10.74]
    dz = [-0.152, -0.152, -0.149, -0.131, -0.109, -0.088, -0.056, -0.051, -0.042, -0.032, -0.022, -0.011, 0.0]
    noisy, exact = ActiveDepthEstimator(stop_m=0.2), ActiveDepthEstimator(stop_m=0.2)
    for bw, bh, d in zip(w, h, dz):
        noisy.add([320, 240, bw, bh], pose(0.63 - d))
        depth = 0.12 - d                                               # exact: 0.12 m away at the end
        exact.add([320, 240, 205.5 * 0.024 / depth, 205.5 * 0.008 / depth], pose(0.63 - d))
    assert noisy.latest.depth_m < 0.13 and not noisy.settled(0.03)      # the unsettled stop would fire
    assert not noisy.near_by_each_size(0.13)
    assert exact.near_by_each_size(0.13) and not exact.near_by_each_size(0.10)
    assert not approach_done(noisy, 0.152, DepthConfig())               # Depth goes on approaching
    assert approach_done(exact, 0.152, DepthConfig())
