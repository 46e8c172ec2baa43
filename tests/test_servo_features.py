"""Servo features from detections: label filter, nearest box, reuse on a miss, failure signals."""
import numpy as np
import pytest

from models.config import ServoConfig
from models.servo import FeatureTracker, control, feature_error, image_features


class Det:
    def __init__(self, cx, cy, label="cup", half=10.0, score=0.95):
        self.box, self.label, self.score = (cx - half, cy - half, cx + half, cy + half), label, score


def test_label_filter_and_nearest_to_previous():
    dets = [Det(100, 100, "bowl"), Det(300, 200), Det(500, 400)]
    s, det = image_features(dets, "cup", np.array([320.5, 240.5]))
    np.testing.assert_allclose(s, [300, 200])
    s, det = image_features(dets, "cup", np.array([480, 390]))
    np.testing.assert_allclose(s, [500, 400])
    s, det = image_features(dets[:1], "cup", np.array([1.0, 2.0]))
    assert det is None and tuple(s) == (1.0, 2.0)


def test_tracker_starts_from_s_star_reuses_on_miss_and_fails_after_max_missing():
    tr = FeatureTracker("cup", s_init=(320.5, 240.5), discontinuity_px=150, max_missing=3)
    first = tr.update([Det(50, 40), Det(400, 300)])          # far from s*: no jump failure on the lock
    assert first.failure is None and tuple(first.s) == (400, 300)
    for k in (1, 2):
        obs = tr.update([Det(10, 10, "bowl")])
        assert obs.failure is None and obs.box is None and tuple(obs.s) == (400, 300) and obs.missing_steps == k
    obs = tr.update([])
    assert obs.failure and "3 consecutive" in obs.failure
    assert tr.update([Det(402, 301)]).failure is None          # a detection resets the count
    assert tr.missing == 0


def test_tracker_flags_discontinuity_over_150px_l1():
    tr = FeatureTracker("cup", s_init=(320.5, 240.5))
    tr.update([Det(320, 240)])
    assert tr.update([Det(320 + 100, 240 + 49)]).failure is None       # L1 149
    bad = tr.update([Det(420 + 100, 289 + 51)])                         # L1 151
    assert bad.failure and "jumped 151 px" in bad.failure
    np.testing.assert_allclose(tr.s, [420, 289])                        # s_{t-1} kept


def test_a_tracked_target_is_kept_on_a_weaker_box_near_its_last_one_only():
    """Hysteresis on the score: below the 0.9 confidence a box of the label counts only once the
    target is locked and only within max(20 px, half the last box) of s_{t-1}; there it beats a
    confident box across the image (a wrong marker 225 px away ended a mission's Servo as a jump)."""
    tr = FeatureTracker("cup", s_init=(320.5, 240.5), max_missing=2, confidence=0.9, min_gate_px=20)
    assert tr.update([Det(320, 240, score=0.6)]).box is None                # not locked yet: ignored
    assert tr.update([Det(320, 240, half=30)]).box is not None             # locked on a 60 px box
    kept = tr.update([Det(345, 250, score=0.6), Det(100, 100, "bowl", score=0.99)])
    assert kept.box is not None and tuple(kept.s) == (345, 250)            # 25 px off: inside the 30 px gate
    lost = tr.update([Det(400, 250, score=0.6)])                           # 55 px off: outside
    assert lost.box is None and lost.missing_steps == 1
    both = tr.update([Det(346, 250, score=0.6), Det(560, 300, score=0.95)])
    assert both.failure is None and tuple(both.s) == (346, 250)            # the weak near one, no jump
    alone = tr.update([Det(420, 300, score=0.95)])
    assert alone.failure is None and tuple(alone.s) == (420, 300)          # a confident one counts anywhere
    paper = FeatureTracker("cup", s_init=(320.5, 240.5), confidence=0.0)   # default: every box given counts
    assert paper.update([Det(320, 240, score=0.1)]).box is not None


def test_a_tracker_seeded_with_the_previous_tasks_box_starts_locked_on_it():
    """Depth starts where Servo left the target, Grasp where Depth did: a weak box there counts
    from the first frame, a far one does not, and a jump from the seed is a discontinuity."""
    seed = (300.0, 220.0, 340.0, 260.0)                                    # centre (320, 240), 40 px
    tr = FeatureTracker("cup", s_init=(0.0, 0.0), confidence=0.9, min_gate_px=20, seed_box=seed)
    np.testing.assert_allclose(tr.s, [320, 240])
    assert tr.update([Det(330, 245, score=0.6)]).box is not None           # weak, near: kept
    far = FeatureTracker("cup", s_init=(0.0, 0.0), confidence=0.9, seed_box=seed)
    assert far.update([Det(400, 300, score=0.6)]).box is None              # weak, far: missing
    jump = FeatureTracker("cup", s_init=(0.0, 0.0), confidence=0.9, seed_box=seed)
    assert "jumped" in jump.update([Det(500, 240)]).failure                # 180 px from the seed


def test_error_and_control_law():
    e = feature_error([330.5, 230.5], (320.5, 240.5))
    np.testing.assert_allclose(e, [10, -10])
    lplus = np.zeros((6, 2))
    lplus[0, 0] = lplus[1, 1] = -6e-4
    v = control(lplus, e)
    np.testing.assert_allclose(v, [6e-3, -6e-3, 0, 0, 0, 0])
    with pytest.raises(ValueError, match="6x2"):
        control(np.zeros((2, 6)), e)


def test_lplus_learned_far_is_rescaled_to_the_grasp_depth_so_the_close_servo_does_not_overshoot():
    """L+ learned at 0.74 m (f 205.5 px) used 0.16 m from the object with 0.36 s detector steps:
    as learned, each step moves the image by more than the error (it swung +-30 px about the gripper
    pixel in a mission); rescaled to the depth, the error shrinks every step without changing sign."""
    from models.servo import learned_depth, lplus_at_depth

    f, z_learn, z, dt = 205.5, 0.74, 0.16, 0.36
    lplus = np.zeros((6, 2))
    lplus[0, 0] = lplus[1, 1] = -z_learn / f          # -L+ = Z/f on the lateral translations
    lplus[3, 1] = 0.5                                   # a rotation row: not depth-dependent
    assert learned_depth(lplus, f) == pytest.approx(z_learn)
    scaled = lplus_at_depth(lplus, z, f)
    assert scaled[0, 0] == pytest.approx(lplus[0, 0] * z / z_learn) and scaled[3, 1] == 0.5

    cap = ServoConfig().max_speed_m_s

    def run(lp):
        """The image error of a point, de = -(f/Z) v dt, v from the frame one step older (the
        detector's latency) and capped at servo.max_speed_m_s."""
        e_prev = e = np.array([0.0, 77.0])
        errors = []
        for _ in range(12):
            v = control(lp, e_prev)[:2]
            v = v * min(1.0, cap / max(float(np.linalg.norm(v)), 1e-12))
            e_prev, e = e, e - (f / z) * v * dt
            errors.append(float(e[1]))
        return np.array(errors)

    assert np.abs(run(lplus)[-4:]).max() > 30                         # as learned: keeps swinging
    close = run(scaled)
    assert np.abs(close[5:]).max() < 6 and abs(close[-1]) < 1         # rescaled: settles
