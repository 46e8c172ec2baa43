"""`bench dynamic`'s scoring and harness: a cup counts when it rests inside the bin of its colour, in the
scene; a hand-over when the cup rests on the person's open hands, which turn with the person; after a
release the person harness moves the person (the hands with them) and throws the cup back."""
import random

import numpy as np
from helpers import sim_process

from app.bench.dynamic import PersonEvaluation, correctly_placed, in_scene
from app.config import load_config
from app.evaluation.scorer import in_frame_of, placed_on, yaw_of
from app.evaluation.sim_services import ObjectPose, SimServices


def body(id_, label, kind, xyz, size=(0.07, 0.07, 0.09), yaw=0.0, aabb=None):
    quaternion = (0.0, 0.0, float(np.sin(yaw / 2)), float(np.cos(yaw / 2)))
    return ObjectPose(id_, label, kind, "", tuple(xyz), quaternion, tuple(size), aabb)


def test_a_cup_counts_in_the_bin_of_its_colour_only_and_at_rest_inside_it():
    bins = [body(1, "bin_red", "bin", (1.0, 0.0, 0.001), (0.32, 0.32, 0.14)),
            body(2, "bin_blue", "bin", (0.0, 1.0, 0.001), (0.32, 0.32, 0.14))]
    cups = [body(3, "cup_red", "cup", (1.05, 0.05, 0.05)),      # in its bin
            body(4, "cup_red", "cup", (0.02, 0.98, 0.05)),      # in the wrong bin
            body(5, "cup_blue", "cup", (0.5, 0.5, 0.045)),      # on the floor
            body(6, "cup_blue", "cup", (0.0, 1.1, 0.6))]        # over its bin, not in it (held above it)
    assert correctly_placed(bins + cups) == 1
    assert not in_scene(body(7, "cup_red", "cup", (21.0, 20.0, 0.2))) and in_scene(cups[0])


def test_a_hand_over_is_a_cup_resting_on_the_turned_hands_not_under_them():
    # hands 16 x 24 cm turned by 90 degrees: 24 cm along x, 16 cm along y; their top at 0.315 m
    hands = body(1, "hands", "hands", (1.0, 0.0, 0.3), (0.16, 0.24, 0.03), yaw=np.pi / 2,
                 aabb=((0.88, -0.08, 0.285), (1.12, 0.08, 0.315)))
    def cup(x, y, bottom):
        return body(2, "cup_red", "cup", (x, y, bottom + 0.045), aabb=((x - 0.035, y - 0.035, bottom),
                                                                      (x + 0.035, y + 0.035, bottom + 0.09)))
    assert placed_on(cup(1.10, 0.0, 0.316), hands)           # 10 cm off along x: on the turned hands
    assert not placed_on(cup(1.0, 0.10, 0.316), hands)       # 10 cm off along y: past their 8 cm half width
    assert not placed_on(cup(1.0, 0.0, 0.12), hands)         # under them, on the lap
    assert abs(yaw_of(hands.quaternion) - np.pi / 2) < 1e-9


def test_after_a_release_the_person_walks_away_with_their_hands_and_throws_the_cup_back():
    with sim_process(scene="person", seed=1, mode="realtime") as sim:
        truth = SimServices(sim.cfg.robot, sim.cfg.zenoh, sim.endpoint)
        try:
            before = {o.label: o for o in truth.object_poses().objects}
            person, hands, cup = before["person"], before["hands"], before["cup_red"]
            # the cup held out on the hands, as a hand-over leaves it
            top = hands.aabb[1][2]
            truth.move_object(cup.id, (hands.position[0], hands.position[1], top + 0.047), 0.0)
            harness = PersonEvaluation(load_config(), random.Random(0), scatter=False, handovers=10)
            harness.sim = truth
            harness.after_placement("cup_red")
            after = {o.label: o for o in truth.object_poses().objects}
        finally:
            truth.close()
    assert harness.handed_over == 1 and harness.person_moves == 1
    moved = np.hypot(after["person"].position[0] - person.position[0], after["person"].position[1] - person.position[1])
    assert moved > 0.05
    # the hands are held where they were in the person's frame, at their height
    assert np.allclose(in_frame_of(after["hands"].position, after["person"]), in_frame_of(hands.position, person),
                       atol=1e-3)
    assert abs(after["hands"].position[2] - hands.position[2]) < 1e-3
    thrown = after["cup_red"]
    assert thrown.position[2] < 0.1                                               # back on the floor
    hands_xy = np.asarray(after["hands"].position[:2])
    assert np.hypot(*(np.asarray(thrown.position[:2]) - hands_xy)) > 0.4                 # away from the person
