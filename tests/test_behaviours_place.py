"""Place's last approach and the leaf error policy.

Arriving under the gripper, the bin passes behind the held object: Place then moves the last few cm
open loop from the last box. These tests pin the geometry of that decision (which vanishing counts as
"hidden by the held object") and the direction of the final move (the same as the servo law's, for the
learned negative-diagonal L+ in the optical frame). A defect in a leaf (AttributeError, TypeError ...)
must stop the mission instead of being retried as a task failure.
"""
import asyncio

import numpy as np
import py_trees
import pytest
from py_trees.common import Status

from app.config import load_config
from behaviours import keys
from behaviours.async_task import AsyncTask
from behaviours.blackboard import init_blackboard
from behaviours.place import PutDownHeld, final_approach, hidden_by_held_object
from behaviours.services import MissionServices
from models.servo import control

CAM = load_config().robot.hand_camera


def test_a_target_vanishing_next_to_the_gripper_is_hidden_far_away_is_not():
    s_drop = np.array([320.0, 220.0])
    near = (321, 191, 425, 295)                     # centre 53 px from the gripper, box 104 px
    far = (500, 300, 560, 360)                      # centre 250 px away, box 60 px
    assert hidden_by_held_object(near, s_drop)
    assert not hidden_by_held_object(far, s_drop)
    held = (240, 0, 400, 290)                        # a big held box in front of the camera
    at_its_edge = (405, 200, 470, 280)               # the bin's last box, next to it, far from the gripper
    assert hidden_by_held_object(at_its_edge, s_drop, held)
    assert not hidden_by_held_object(far, s_drop, held)


def test_final_approach_moves_the_camera_like_the_servo_law_by_the_pinhole_distance():
    s_drop = np.array([320.0, 220.0])
    centre = (390.0, 250.0)                         # 70 px right, 30 px down of the gripper
    move = final_approach(centre, s_drop, 0.6, CAM)
    assert move[0] == pytest.approx(70 * 0.6 / CAM.fx) and move[1] == pytest.approx(30 * 0.6 / CAM.fy)
    assert not np.any(move[2:])
    lplus = np.zeros((6, 2))
    lplus[0, 0] = lplus[1, 1] = -0.6 / CAM.fx       # what LearnServo learns at 0.6 m (optical frame)
    v = control(lplus, np.array([70.0, 30.0]))
    assert np.allclose(v[:2], move[:2])              # same direction and size as one full servo step


class Broken(AsyncTask):
    task_name = "servo"

    async def run(self) -> None:
        _ = None.box                                # a defect in the leaf's code


class NullDriver:
    def __init__(self):
        self.opened = 0

    async def stop(self):
        pass

    async def open_gripper(self, width_m=None):
        self.opened += 1


async def test_a_defect_in_a_leaf_stops_the_mission_instead_of_failing_the_task():
    init_blackboard()
    leaf = Broken("Broken")
    tree = py_trees.trees.BehaviourTree(leaf)
    tree.setup(services=MissionServices(cfg=load_config(), driver=NullDriver(), perception=None, learner=None))
    tree.tick()
    await asyncio.sleep(0.05)
    with pytest.raises(RuntimeError, match="Broken: AttributeError"):
        tree.tick()
    assert leaf.status != Status.FAILURE


async def test_an_object_still_held_after_a_failed_place_is_put_down_before_the_next_find():
    init_blackboard()
    bb = py_trees.blackboard.Client(name="test", namespace=keys.NAMESPACE)
    bb.register_key(key=keys.HOLDING, access=py_trees.common.Access.WRITE)
    driver = NullDriver()
    leaf = PutDownHeld("PutDownHeld")
    tree = py_trees.trees.BehaviourTree(leaf)
    tree.setup(services=MissionServices(cfg=load_config(), driver=driver, perception=None, learner=None))
    for holding, opened in ((None, 0), ("cracker_box", 1)):
        bb.set(keys.HOLDING, holding)
        tree.tick()
        await asyncio.sleep(0.05)
        tree.tick()
        assert leaf.status == Status.SUCCESS
        assert driver.opened == opened and bb.get(keys.HOLDING) is None


def test_the_rim_is_triangulated_from_sideways_motion_even_with_a_turned_camera():
    from drivers.kinematics import axis_angle_matrix, transform
    from models.depth import CannotEstimate, triangulate_from_motion

    rim = np.array([0.12, -0.04, 0.52, 1.0])                        # in the last camera's frame
    poses, pixels = [], []
    for dx, dy, yaw in ((-0.25, 0.15, 0.2), (-0.15, 0.08, 0.1), (-0.05, 0.02, 0.03), (0.0, 0.0, 0.0)):
        pose = transform(axis_angle_matrix((0, 0, 1), yaw), (dx, dy, 0.0))
        p = np.linalg.inv(pose) @ rim
        pixels.append((CAM.cx + CAM.fx * p[0] / p[2], CAM.cy + CAM.fy * p[1] / p[2]))
        poses.append(pose)
    found = triangulate_from_motion(pixels, poses, CAM.fx, CAM.fy, CAM.cx, CAM.cy)
    assert np.allclose(found.point, rim[:3], atol=1e-9) and found.baseline_m > 0.2
    assert isinstance(triangulate_from_motion(pixels[-1:], poses[-1:], CAM.fx, CAM.fy, CAM.cx, CAM.cy),
                      CannotEstimate)


class VirtualBin:
    """Detects a 0.32 m bin standing on the floor with its rim `rim_z` high: the box around its eight
    corners projected from the frame's kinematic camera pose (so its walls widen the box, as in the
    sim); it vanishes near the gripper pixel, as behind a held object. `held_region` (u1, v1, u2, v2):
    a held object (detected) covering that part of the image (columns across every row: a lying
    bottle): the bin's box is cut at its outline to the largest piece outside it and is lost once
    less than half of it shows. `weak_within_px`: nearer the gripper pixel than this the bin is
    detected only weakly (0.5), as a piece of its box on the gripper's side (two fifths of each
    side), like a bin the held object begins to cover. `merged_at`: that detection (0: the first, the
    placement Find's) boxes the bin together with something beside it, a third wider."""

    classes = ["bin"]
    version = 1

    def __init__(self, centre_xy, rim_z: float, hide_near, hide_px: float = 45.0, held_region=None,
                 weak_within_px: float = 0.0, merged_at: int | None = None):
        from helpers import cuboid_corners

        self.corners = cuboid_corners(centre_xy, 0.16, rim_z)
        self.hide_near, self.hide_px, self.held_region = np.asarray(hide_near, float), hide_px, held_region
        self.weak_within_px = weak_within_px
        self.merged_at, self.calls = merged_at, 0

    def predict_frame(self, frame):
        from helpers import projected_box

        from models.detector import Detection

        box = projected_box(self.corners, frame.camera_pose, CAM)
        if self.calls == self.merged_at:
            box = (box[0], box[1], box[2] + (box[2] - box[0]) / 3, box[3])
        self.calls += 1
        centre = np.array([(box[0] + box[2]) / 2, (box[1] + box[3]) / 2])
        if np.linalg.norm(centre - self.hide_near) < self.hide_px or box[2] < 0 or box[0] > 2 * CAM.cx:
            return []
        if np.linalg.norm(centre - self.hide_near) < self.weak_within_px:
            piece = [box[k] if centre[k % 2] > self.hide_near[k % 2] else box[k + 2] for k in (0, 1)]
            far = [p + 0.4 * (box[k + 2] - box[k]) * np.sign(centre[k] - self.hide_near[k])
                   for k, p in enumerate(piece)]
            return [Detection((min(piece[0], far[0]), min(piece[1], far[1]), max(piece[0], far[0]),
                               max(piece[1], far[1])), "bin", 0.5)]
        if self.held_region is None:
            return [Detection(box, "bin", 0.99)]
        u1, v1, u2, v2 = self.held_region
        held = [Detection((u1, v1, u2, v2), "soup_can", 0.95)]
        x1, y1, x2, y2 = box
        if not (x1 < u2 and u1 < x2 and y1 < v2 and v1 < y2):
            return held + [Detection(box, "bin", 0.99)]

        def area(b):
            return max(0.0, b[2] - b[0]) * max(0.0, b[3] - b[1])
        piece = max([(x1, y1, min(x2, u1), y2), (max(x1, u2), y1, x2, y2),      # left, right of it, above, below
                     (x1, y1, x2, min(y2, v1)), (x1, max(y1, v2), x2, y2)], key=area)
        if area(piece) < 0.5 * area(box):
            return held
        return held + [Detection(piece, "bin", 0.99)]


async def place_over_virtual_bin(offset_xy, blockers=(), expect=Status.SUCCESS, **bin_kwargs):
    """GoToPlacement toward a VirtualBin `offset_xy` from the find pose's camera, on the synthetic robot,
    holding a soup can (`blockers`: keys.VIEW_BLOCKERS); asserts the leaf ends `expect`; returns (bin
    centre, gripper axis point at the end, start camera pose, end camera pose, LOWERED)."""
    from helpers import run_leaf, synthetic_robot

    from behaviours.grasp import grasp_offset_in_camera, gripper_pixel
    from behaviours.place import GoToPlacement
    from behaviours.services import Perception
    from behaviours.target import Target
    from drivers.zenoh_driver import ZenohDriver

    cfg = load_config(None, ["robot.frame_timeout_s=10"])
    with synthetic_robot(rate=10, width=CAM.width, height=CAM.height) as endpoint:     # boxes in camera pixels
        async with ZenohDriver(cfg.robot, cfg.zenoh, endpoint) as driver:
            await driver.go_to_pose("find_floor")
            start = np.asarray(driver.camera_pose("hand"))
            bin_xy = start[:2, 3] + np.asarray(offset_xy)
            rim_z = 0.14
            detector = VirtualBin(bin_xy, rim_z, gripper_pixel(grasp_offset_in_camera(), 0.5, CAM), **bin_kwargs)
            init_blackboard()
            bb = py_trees.blackboard.Client(name="test", namespace=keys.NAMESPACE)
            for key in (keys.LPLUS, keys.PLACEMENT, keys.HOLDING, keys.LOWERED, keys.VIEW_BLOCKERS):
                bb.register_key(key=key, access=py_trees.common.Access.WRITE)
            bb.set(keys.VIEW_BLOCKERS, frozenset(blockers))
            z = start[2, 3] - rim_z
            lplus = np.zeros((6, 2))
            lplus[0, 0] = lplus[1, 1] = -z / CAM.fx                     # what LearnServo learns (optical frame)
            bb.set(keys.LPLUS, lplus)
            bb.set(keys.HOLDING, "soup_can")
            frame = await driver.latest_frame("hand", timeout=10)
            first = next(d for d in detector.predict_frame(frame) if d.label == "bin")
            bb.set(keys.PLACEMENT, Target("bin", first.box, first.score, frame.stamp, np.asarray(frame.camera_pose)))
            leaf = GoToPlacement("GoToPlacement")
            perception = Perception(detector, cfg.detector.confidence)     # weaker boxes reach the tracker only
            await run_leaf(leaf, MissionServices(cfg=cfg, driver=driver, perception=perception, learner=None))
            assert leaf.status == expect, leaf.error
            end = np.asarray(driver.camera_pose("hand"))
            gripper = (end @ np.append(grasp_offset_in_camera(), 1.0))[:3]
            return bin_xy, gripper, start, end, bb.get(keys.LOWERED)


async def test_place_servos_over_the_bin_then_lowers_to_the_triangulated_rim():
    cfg = load_config()
    bin_xy, gripper, start, end, lowered = await place_over_virtual_bin([0.30, -0.40])   # off to a corner
    assert np.linalg.norm(gripper[:2] - bin_xy) < 0.05                  # over the bin
    fingertips_z = end[2, 3] - 0.10                                     # the optical axis points down
    assert fingertips_z == pytest.approx(0.14 + cfg.place.release_above_rim_m, abs=0.02)
    assert start[2, 3] - end[2, 3] > 0.3                                # lowered from the find pose
    assert lowered == pytest.approx(start[2, 3] - end[2, 3], abs=0.02)  # for Release


async def test_a_bin_half_hidden_under_a_lying_held_object_is_approached_from_its_far_edges():
    """A held object lying across the view (image columns 250-390 round the gripper pixel) hides the
    bin's near side as it arrives: the open-loop rest from the cut box's centre overshot (the bin's
    centre lay nearer the gripper than the visible part's)."""
    bin_xy, gripper, *_ = await place_over_virtual_bin([0.30, -0.40], hide_px=0.0,
                                                   held_region=(250.0, 0.0, 390.0, 2 * CAM.cy))
    assert np.linalg.norm(gripper[:2] - bin_xy) < 0.04, np.linalg.norm(gripper[:2] - bin_xy)


async def test_a_bin_half_hidden_on_its_far_side_is_placed_from_its_last_whole_box():
    """A held tumbler hid the lower half of the bin as its box came under the gripper pixel: the servo
    ended on the half it saw, and the far edges took the covered side for the near one (seed 24: the
    tumbler landed 25 cm off). Here a held object below the gripper pixel covers the bin's lower part
    as it comes up under it: the servo ends over the part it sees, 8 cm off the bin's centre on the old
    code. The rest is moved from the last box that showed the whole bin, carried by the camera's motion."""
    bin_xy, gripper, *_ = await place_over_virtual_bin([0.15, 0.40], hide_px=0.0,
                                                       held_region=(200.0, 250.0, 440.0, 2 * CAM.cy))
    assert np.linalg.norm(gripper[:2] - bin_xy) < 0.02, np.linalg.norm(gripper[:2] - bin_xy)


async def test_one_merged_box_does_not_keep_the_whole_bin_from_counting_as_whole():
    """One box of the bin merged with something beside it, a third wider than the bin, was the widest
    the servo saw; against it no later box looked whole, and the far edges of the part the held object
    left were taken for the bin's (clutter seed 33: three releases 4-11 cm off, a cracker box fell out).
    The whole extent is the median of the boxes seen away from the held object."""
    bin_xy, gripper, *_ = await place_over_virtual_bin([0.15, 0.40], hide_px=0.0, merged_at=2,
                                                       held_region=(200.0, 250.0, 440.0, 2 * CAM.cy))
    assert np.linalg.norm(gripper[:2] - bin_xy) < 0.02, np.linalg.norm(gripper[:2] - bin_xy)


async def test_a_bin_lost_far_from_the_gripper_is_hidden_only_behind_a_held_object_that_hid_it_before():
    """A big held object (a sugar box held across 91 mm) covered the bin 200 px from the gripper pixel,
    farther than one box size: taken for a detection failure, Place failed on it 12 times (clutter
    seed 19). Here the bin (a box of about 120 px) vanishes 160 px from it. Once PlaceRetry knows the
    held object hides the view, the rest is moved open loop."""
    await place_over_virtual_bin([0.45, -0.60], expect=Status.FAILURE, hide_px=160.0)
    bin_xy, gripper, *_ = await place_over_virtual_bin([0.45, -0.60], blockers={"soup_can"}, hide_px=160.0)
    assert np.linalg.norm(gripper[:2] - bin_xy) < 0.02, np.linalg.norm(gripper[:2] - bin_xy)


async def test_a_bin_seen_only_weakly_as_it_vanishes_is_approached_from_its_last_sure_box():
    """Within 120 px of the gripper pixel the bin is seen only as a weak piece of itself on the gripper's
    side, then vanishes 45 px from it: the servo brings the piece under the gripper, or the far edges
    of the piece put the bin's centre short of it, and the release missed the bin (clutter seed 21).
    The last sure box, carried by the camera's own motion, does not."""
    bin_xy, gripper, *_ = await place_over_virtual_bin([0.45, -0.60], weak_within_px=120.0)
    assert np.linalg.norm(gripper[:2] - bin_xy) < 0.02, np.linalg.norm(gripper[:2] - bin_xy)


def test_a_point_seen_before_a_sideways_move_is_carried_into_the_new_view():
    from behaviours.place import carried_into_view
    from drivers.kinematics import axis_angle_matrix, transform

    then = transform(axis_angle_matrix((0, 0, 1), 0.0), (0.0, 0.0, 1.0))
    now = transform(axis_angle_matrix((0, 0, 1), 0.3), (0.10, -0.05, 1.0))   # moved and turned about the axis
    world = np.array([0.2, 0.1, 1.5])                                   # 0.5 m ahead of both cameras (axis +z)
    def seen_from(pose):
        p = np.linalg.inv(pose) @ np.append(world, 1.0)
        return np.array([CAM.cx + CAM.fx * p[0] / p[2], CAM.cy + CAM.fy * p[1] / p[2]])
    assert carried_into_view(seen_from(then), then, now, 0.5, CAM) == pytest.approx(seen_from(now), abs=1e-6)


def test_the_far_edges_give_the_centre_of_a_box_cut_on_its_near_side():
    from behaviours.place import centre_from_far_edges

    s_drop = np.array([320.0, 220.0])
    size = (480, 640)
    whole = [((500.0, 300.0, 620.0, 420.0), None, size), ((470.0, 280.0, 590.0, 400.0), None, size),
             ((560.0, 380.0, 640.0, 480.0), None, size)]           # cut by the border: not its extent
    cut = (400.0, 250.0, 470.0, 370.0)                                 # the true box is 350-470: 50 px hidden
    centre = centre_from_far_edges(whole + [(cut, None, size)], s_drop)
    assert centre == pytest.approx([410.0, 310.0])
    left_of_it = (200.0, 100.0, 260.0, 220.0)                         # hidden on its right (near) side
    assert centre_from_far_edges(whole + [(left_of_it, None, size)], s_drop) == pytest.approx([260.0, 160.0])


class Hand(NullDriver):
    """A driver whose fingers stand `opening_m` apart; it records the camera moves asked of it."""

    def __init__(self, opening_m: float):
        super().__init__()
        from drivers import kinematics

        self.position = {"hand_motor_joint": kinematics.hand_motor_position(opening_m)}
        self.moves = []

    async def move_camera_by(self, delta, speed=None, timeout=20.0):
        self.moves.append(np.asarray(delta, dtype=float))
        return self.moves[-1]

    def joint_state(self):
        import types
        return types.SimpleNamespace(position=self.position, stamp=0.0)

    async def latest_frame(self, camera="hand", newer_than=None, timeout=None):
        from drivers.interface import Frame
        return Frame(np.zeros((CAM.height, CAM.width, 3), np.uint8), 1.0, np.eye(4), camera=camera)


class Seen:
    """A perception that sees the same boxes in every frame, filtered by label like the real one."""

    def __init__(self, *detections):
        self.detections = detections

    async def detect(self, frame, labels=None, min_score=None, near=None):
        return [d for d in self.detections if labels is None or d.label in labels]


@pytest.mark.parametrize("opening_m, placed", [(0.04, True), (0.0, False)])
async def test_release_places_only_an_object_still_between_the_fingers_then_rises(opening_m, placed):
    """Placed or found lost, the hand rises by what GoToPlacement lowered it: left low over the bin,
    the next Find's arm motion caught on it five passes in a row (clutter seed 5)."""
    from behaviours.place import Release

    mission_log = init_blackboard()
    bb = py_trees.blackboard.Client(name="test", namespace=keys.NAMESPACE)
    for key in (keys.HOLDING, keys.LOWERED):
        bb.register_key(key=key, access=py_trees.common.Access.WRITE)
    bb.set(keys.HOLDING, "lego_brick")
    bb.set(keys.LOWERED, 0.31)
    driver = Hand(opening_m)
    leaf = Release("Release")
    tree = py_trees.trees.BehaviourTree(leaf)
    tree.setup(services=MissionServices(cfg=load_config(), driver=driver, perception=None, learner=None))
    tree.tick()
    await asyncio.sleep(0.05)
    tree.tick()
    assert leaf.status == (Status.SUCCESS if placed else Status.FAILURE)
    assert mission_log.obj("lego_brick").placed is placed and bb.get(keys.HOLDING) is None
    assert driver.opened == (1 if placed else 0)
    assert len(driver.moves) == 1 and np.allclose(driver.moves[0], [0, 0, -0.31, 0, 0, 0])   # up the optical axis
    assert bb.get(keys.LOWERED) == 0.0


@pytest.mark.parametrize("holding, after_one_failure", [("soup_can", Status.RUNNING), (None, Status.FAILURE)])
def test_place_is_retried_only_while_the_gripper_holds_the_object(holding, after_one_failure):
    """A can that slipped out on the way: each retry swept for the bin and aborted again."""
    from behaviours.place import PlaceRetry

    py_trees.blackboard.Blackboard.clear()
    writer = py_trees.blackboard.Client(name="test", namespace=keys.NAMESPACE)
    writer.register_key(key=keys.HOLDING, access=py_trees.common.Access.WRITE)
    writer.set(keys.HOLDING, holding)
    node = PlaceRetry("PlaceRetry[bin]", py_trees.behaviours.Failure(name="Place"), num_failures=3)
    node.tick_once()
    assert node.status == after_one_failure


@pytest.mark.parametrize("unseen, blockers, after", [(True, {"sugar_box"}, Status.RUNNING),
                                                     (False, set(), Status.FAILURE)])
def test_a_place_update_the_person_saw_no_bin_in_marks_the_held_object_as_hiding_the_view(unseen, blockers, after):
    """Marked, the held object gets one attempt more than place.max_attempts (1 here): the next moves differently."""
    from behaviours.failure import LearningOutcome
    from behaviours.place import PlaceRetry

    init_blackboard()
    writer = py_trees.blackboard.Client(name="test", namespace=keys.NAMESPACE)
    for key in (keys.HOLDING, keys.VIEW_BLOCKERS):
        writer.register_key(key=key, access=py_trees.common.Access.WRITE)
    writer.set(keys.HOLDING, "sugar_box")
    learned = py_trees.behaviours.Failure(name="TFOD(place)")

    def fail_once():
        learned.last_outcome = LearningOutcome(task="place", reason="bin not detected for 3 consecutive steps",
                                               negatives=1, target_unseen=unseen, refitted=not unseen)
        node.tick_once()

    node = PlaceRetry("PlaceRetry[bin]", learned, num_failures=1)
    fail_once()
    assert node.status == after
    assert writer.get(keys.VIEW_BLOCKERS) == blockers
    fail_once()                                                 # hidden again: this one counts
    assert node.status == Status.FAILURE


async def release_over_the_bin(opening_m: float, *seen, lowered_m: float = 0.0):
    """Release ticked to its end with the fingers `opening_m` apart, holding a lego brick over a bin box
    (200, 150, 420, 330), the risen camera seeing `seen`: (leaf, driver, blackboard client, mission log)."""
    from behaviours.place import Release
    from behaviours.target import Target

    mission_log = init_blackboard()
    bb = py_trees.blackboard.Client(name="test", namespace=keys.NAMESPACE)
    for key in (keys.HOLDING, keys.PLACEMENT, keys.LOWERED):
        bb.register_key(key=key, access=py_trees.common.Access.WRITE)
    bb.set(keys.HOLDING, "lego_brick")
    bb.set(keys.LOWERED, lowered_m)
    bb.set(keys.PLACEMENT, Target("bin", (200, 150, 420, 330), 0.99, 0.0, np.eye(4)))
    driver = Hand(opening_m)
    leaf = Release("Release")
    tree = py_trees.trees.BehaviourTree(leaf)
    tree.setup(services=MissionServices(cfg=load_config(), driver=driver, perception=Seen(*seen), learner=None))
    tree.tick()
    await asyncio.sleep(0.05)
    tree.tick()
    return leaf, driver, bb, mission_log


@pytest.mark.parametrize("brick_box, placed", [
    ((300, 200, 340, 240), True),                  # its centre inside the bin's box
    ((520, 40, 560, 80), False),                   # beside the bin: it fell over the edge
    (None, True),                                  # out of sight: nothing says it missed
])
async def test_release_looks_after_rising_and_an_object_beside_the_bin_is_not_placed(brick_box, placed):
    from models.detector import Detection

    seen = [Detection((200, 150, 420, 330), "bin", 0.98), Detection((0, 0, 40, 40), "mug", 0.97)]
    if brick_box is not None:
        seen.append(Detection(brick_box, "lego_brick", 0.95))
    leaf, driver, bb, mission_log = await release_over_the_bin(0.04, *seen)
    assert driver.opened == 1 and bb.get(keys.HOLDING) is None          # released either way
    assert leaf.status == (Status.SUCCESS if placed else Status.FAILURE)
    assert mission_log.obj("lego_brick").placed is placed
    if not placed:
        assert "landed outside the bin" in str(leaf.error)


@pytest.mark.parametrize("brick_box, placed", [
    ((300, 200, 340, 240), True),                  # seen in the bin: it fell in at the end of the lowering
    ((520, 40, 560, 80), False),                   # seen beside it
    (None, False),                                 # not seen: nothing says it is in the bin
])
async def test_an_object_lost_on_the_way_is_placed_only_where_the_risen_camera_sees_it_in_the_bin(brick_box, placed):
    """Counted lost, a soup can that fell into the bin at the end of the lowering was picked at again,
    from the bin, four times (clutter seed 69)."""
    from models.detector import Detection

    seen = [Detection((200, 150, 420, 330), "bin", 0.98)]
    if brick_box is not None:
        seen.append(Detection(brick_box, "lego_brick", 0.95))
    leaf, driver, bb, mission_log = await release_over_the_bin(0.0, *seen, lowered_m=0.45)   # closed on nothing
    assert driver.opened == 0 and bb.get(keys.HOLDING) is None
    assert np.allclose(driver.moves[0], [0, 0, -0.45, 0, 0, 0])      # risen before it looked
    assert leaf.status == (Status.SUCCESS if placed else Status.FAILURE)
    assert mission_log.obj("lego_brick").placed is placed
    if not placed:
        assert "was lost on the way" in str(leaf.error)
