"""`bench dynamic`'s scoring: a cup counts when it rests inside the bin of its colour, in the scene."""
from app.bench.dynamic import correctly_placed, in_scene
from app.evaluation.sim_services import ObjectPose


def body(id_, label, kind, xyz, size=(0.07, 0.07, 0.09)):
    return ObjectPose(id_, label, kind, "", tuple(xyz), (0.0, 0.0, 0.0, 1.0), tuple(size))


def test_a_cup_counts_in_the_bin_of_its_colour_only_and_at_rest_inside_it():
    bins = [body(1, "bin_red", "bin", (1.0, 0.0, 0.001), (0.32, 0.32, 0.14)),
            body(2, "bin_blue", "bin", (0.0, 1.0, 0.001), (0.32, 0.32, 0.14))]
    cups = [body(3, "cup_red", "cup", (1.05, 0.05, 0.05)),      # in its bin
            body(4, "cup_red", "cup", (0.02, 0.98, 0.05)),      # in the wrong bin
            body(5, "cup_blue", "cup", (0.5, 0.5, 0.045)),      # on the floor
            body(6, "cup_blue", "cup", (0.0, 1.1, 0.6))]        # over its bin, not in it (held above it)
    assert correctly_placed(bins + cups) == 1
    assert not in_scene(body(7, "cup_red", "cup", (21.0, 20.0, 0.2))) and in_scene(cups[0])
