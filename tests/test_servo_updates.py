"""L+ update formulations against hand-worked examples, and the learner on a synthetic camera."""
import asyncio

import numpy as np
import pytest

from models import vs_learning as vl

DX = np.array([0.05, 0, 0, 0, 0, 0.0])


def test_clickbot_update_hand_worked():
    # (dx - 0) de^T / |de|^2 = 0.05 * -80 / 6400 = -6.25e-4 at (0, 0); alpha 0.5 halves it; H masks (0, 1)
    new = vl.clickbot_update(np.zeros((6, 2)), DX, [-80.0, 10.0], alpha=0.5)
    expected = np.zeros((6, 2))
    expected[0, 0] = 0.5 * 0.05 * -80 / 6500
    np.testing.assert_allclose(new, expected, atol=1e-15)
    assert new[0, 1] == 0.0


def test_broyden_4_12_is_hb_without_mask():
    new = vl.broyden_4_12_update(np.zeros((6, 2)), DX, [-80.0, 10.0], alpha=0.5)
    assert new[0, 0] == pytest.approx(-3.0769230769e-4)
    assert new[0, 1] == pytest.approx(0.5 * 0.05 * 10 / 6500)      # unmasked cross term
    assert np.count_nonzero(new) == 2


def test_vosvs_update_hand_worked():
    l0 = vl.H_OPTICAL * 1e-3
    # L de = (-0.08, 0); dx - L de = (0.13, 0); dx^T L = (5e-5, 0); denom = -4e-3
    new = vl.vosvs_update(l0, DX, [-80.0, 0.0], alpha=0.5)
    assert new[0, 0] == pytest.approx(1e-3 + 0.5 * 0.13 * 5e-5 / -4e-3)   # 1.875e-4
    assert new[1, 1] == pytest.approx(1e-3)
    assert np.count_nonzero(new) == 2


def test_broyden_4_5_vs_vosvs_cross_terms():
    l0 = vl.H_OPTICAL * 1e-3
    dx = np.array([0.05, 0.05, 0, 0, 0, 0.0])
    de = [-80.0, -80.0]
    step = 0.5 * 0.13 * 5e-5 / -8e-3                                    # -4.0625e-4
    b45 = vl.broyden_4_5_update(l0, dx, de, alpha=0.5)
    np.testing.assert_allclose(b45[:2], [[1e-3 + step, step], [step, 1e-3 + step]], rtol=1e-12)
    vos = vl.vosvs_update(l0, dx, de, alpha=0.5)
    np.testing.assert_allclose(vos[:2], [[1e-3 + step, 0], [0, 1e-3 + step]], rtol=1e-12)
    np.testing.assert_array_equal(b45[2:], 0)


def test_degenerate_updates_leave_lplus_unchanged():
    l0 = vl.H_OPTICAL * 1e-3
    np.testing.assert_array_equal(vl.clickbot_update(l0, DX, [0.0, 0.0]), l0)
    np.testing.assert_array_equal(vl.vosvs_update(np.zeros((6, 2)), DX, [-80.0, 0.0]), np.zeros((6, 2)))
    with pytest.raises(ValueError, match="6x2"):
        vl.clickbot_update(np.zeros((2, 6)), DX, [1.0, 0.0])


def test_motion_cycle_is_the_eight_combinations_and_returns_to_start():
    learner = vl.ServoLearner(step_m=0.05)
    moves = np.array([learner.motion(k)[:2] for k in range(8)])
    assert {tuple(m) for m in np.round(moves / 0.05).astype(int)} == \
        {(x, y) for x in (-1, 0, 1) for y in (-1, 0, 1)} - {(0, 0)}
    np.testing.assert_allclose(moves.sum(axis=0), 0, atol=1e-12)
    np.testing.assert_allclose(np.cumsum(moves, axis=0)[3], 0, atol=1e-12)


class Box:
    def __init__(self, cx, cy, label="ball"):
        self.box, self.label, self.score = (cx - 10, cy - 10, cx + 10, cy + 10), label, 0.99


class PinholePlant:
    """A camera 0.3 m above a floor point: s = c + f * (X - x) / Z (optical frame), imprecise motion."""

    def __init__(self, rng, z=0.3, f=205.5, motion_noise=0.0, pixel_noise=0.0):
        self.x = np.zeros(2)
        self.pixel_noise = pixel_noise
        self.obj = np.array([0.01, -0.02])
        self.z, self.f, self.rng, self.motion_noise = z, f, rng, motion_noise

    async def move_camera_by(self, delta, speed=0.05, timeout=20.0):
        made = np.asarray(delta, float).copy()
        made[:2] *= 1 + self.motion_noise * self.rng.standard_normal(2)
        self.x += made[:2]
        return made

    async def observe(self):
        s = np.array([320.5, 240.5]) + self.f * (self.obj - self.x) / self.z
        s = s + self.pixel_noise * self.rng.standard_normal(2)
        return [Box(*s), Box(s[0] + 300, s[1], "other")]


@pytest.mark.parametrize("name", sorted(vl.FORMULATIONS))
def test_learner_learns_pinhole_jacobian(name):
    plant = PinholePlant(np.random.default_rng(0), motion_noise=0.05)
    learner = vl.ServoLearner(name, max_updates=200)
    lplus = asyncio.run(learner.learn(plant, plant.observe, label="ball"))
    assert learner.record.converged, name
    # exact answer: ds = -f/Z dx -> dx/ds = -Z/f on the diagonal, 0 across
    np.testing.assert_allclose(np.diag(lplus[:2]), -0.3 / 205.5, rtol=0.02)
    assert abs(lplus[0, 1]) < 2e-5 and abs(lplus[1, 0]) < 2e-5


def test_mask_makes_clickbot_learn_faster_and_cleaner_under_detection_noise():
    counts, cross = {}, {}
    for name in ("clickbot", "broyden_4_12"):
        n, c = [], []
        for seed in range(8):
            plant = PinholePlant(np.random.default_rng(seed), motion_noise=0.02, pixel_noise=0.05)
            learner = vl.ServoLearner(name, max_updates=200)
            lplus = asyncio.run(learner.learn(plant, plant.observe, label="ball"))
            n.append(learner.updates)
            c.append(abs(lplus[0, 1]) + abs(lplus[1, 0]) + np.abs(lplus[2:]).sum())
        counts[name], cross[name] = np.mean(n), np.mean(c)
    assert counts["clickbot"] < counts["broyden_4_12"], counts
    assert cross["clickbot"] == 0.0 and cross["broyden_4_12"] > 0, cross


def test_on_clean_motions_the_papers_rule_needs_19_updates_at_the_papers_scale():
    """Why ClickBot needs ~19 updates where the paper reports 13.6 (docs/experiments/2026-12-17-paper-experiments.md):
    with alpha 0.5 and L+_0 = 0 an entry halves its error per motion along its axis, and the 1e-6 stop needs it
    within ~2e-6 of 6.45e-4 m/px; a larger step does not help, a looser threshold would."""
    jac = np.zeros((2, 6))
    jac[0, 0], jac[1, 1] = -1 / 6.45e-4, -1 / 6.48e-4          # px per m, camera 0.12 m above the object

    def updates(step_m=0.05, convergence=1e-6):
        lplus = np.zeros((6, 2))
        for n in range(100):
            mx, my = vl.MOTION_CYCLE[n % len(vl.MOTION_CYCLE)]
            dx = np.array([mx * step_m, my * step_m, 0, 0, 0, 0])
            new = vl.clickbot_update(lplus, dx, jac @ dx)
            change, lplus = vl.lplus_change(new, lplus), new
            if change < convergence:
                return n + 1, lplus
        return None, lplus

    n, lplus = updates()
    assert n == 19 and lplus[0, 0] == pytest.approx(-6.45e-4, rel=1e-2)
    assert updates(step_m=0.02)[0] == 19                      # scale-free in the step
    assert updates(convergence=6e-6)[0] == 14                 # the paper's count needs a 6x looser stop
    assert updates(convergence=1e-5)[0] == 13                 # the stop its figure ran (next test)


# The paper's figure of the learned entries per update (dx/ds_x, dy/ds_y after updates 1-13) and the camera
# motions it measured for them (base forward, lateral; m), as printed in the paper.
PAPER_DX_DSX = [-1.6851e-4, -2.7179e-4, -3.7079e-4, -4.4657e-4, -5.3809e-4, -5.7704e-4, -5.7551e-4,
                -5.7536e-4, -5.8485e-4, -5.9060e-4, -6.0270e-4, -6.1003e-4, -6.0461e-4]
PAPER_DY_DSY = [1.4908e-4, 2.5015e-4, 3.4058e-4, 4.2442e-4, 4.2398e-4, 4.2357e-4, 5.3076e-4,
                5.7221e-4, 6.1358e-4, 5.8128e-4, 6.1995e-4, 6.0857e-4, 6.0927e-4]
PAPER_FORWARD = [0.02636, -0.02709, -0.02369, 0.02749, -0.02777, 0.02711, -0.00009, -0.00082, 0.02665,
                 -0.02685, -0.02505, 0.02757, -0.02666]
PAPER_LATERAL = [0.02787, 0.02541, -0.02261, -0.02738, -0.00127, -0.00005, -0.02557, 0.02639, 0.02698,
                 0.02405, -0.02261, -0.02654, -0.00263]


def test_the_papers_figure_stopped_under_1e_5_not_the_stated_1e_6():
    """The run the paper plots ends after 13 updates on a change of 6.1e-6 (the one before: 1.9e-5), so it
    stopped under a threshold between the two; its own motions, replayed without noise, need 13 updates
    at 1e-5 and 20 at 1e-6."""
    history = [np.zeros((6, 2))]
    for xx, yy in zip(PAPER_DX_DSX, PAPER_DY_DSY):
        lplus = np.zeros((6, 2))
        lplus[0, 0], lplus[1, 1] = xx, yy
        history.append(lplus)
    assert vl.updates_to_converge(history, 1e-5) == 13
    assert vl.updates_to_converge(history, 1e-6) is None
    assert vl.lplus_change(history[13], history[12]) == pytest.approx(6.1e-6, rel=0.02)

    jac = np.diag([-1 / 6.07e-4, 1 / 6.07e-4])                 # the figure's final entries
    replay = [np.zeros((6, 2))]
    for k in range(40):
        dx = np.zeros(6)
        i = k if k < 13 else k % 8                                # then the cycle of 8 again
        dx[:2] = PAPER_FORWARD[i], PAPER_LATERAL[i]
        replay.append(vl.clickbot_update(replay[-1], dx, jac @ dx[:2]))
    assert vl.updates_to_converge(replay, 1e-5) == 13
    assert vl.updates_to_converge(replay, 1e-6) == 20


def test_a_looser_stop_read_off_a_run_is_where_a_run_under_it_stops():
    counts = {}
    for convergence in (1e-6, 1e-5):
        plant = PinholePlant(np.random.default_rng(3), motion_noise=0.02, pixel_noise=0.1)
        learner = vl.ServoLearner("clickbot", convergence=convergence, max_updates=200)
        asyncio.run(learner.learn(plant, plant.observe, label="ball"))
        counts[convergence] = learner.record
    tight, loose = counts[1e-6], counts[1e-5]
    assert loose.converged and tight.updates > loose.updates
    assert vl.updates_to_converge(tight.history, 1e-5) == loose.updates
    assert vl.updates_to_converge(tight.history, 1e-6) == tight.updates
    assert vl.updates_to_converge(tight.history[:loose.updates], 1e-5) is None
