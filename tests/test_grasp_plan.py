"""Grasp planning on a rotated rectangle seen while the camera turns through pi/2."""
import math

import numpy as np
import pytest
from helpers import looking_down, rotation_views

from models.grasp import GraspPlan, NotGraspable, farthest_distance_from_growth, plan_grasp

F, DEPTH = 205.5, 0.3


def views_of_rectangle(length_m, width_m, yaw, n=13, centre=(330.0, 250.0)):
    """Axis-aligned boxes (px) of a length x width rectangle at DEPTH for camera rotations 0..pi/2."""
    corners = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]]) * [length_m / 2, width_m / 2]
    views = []
    for theta in np.linspace(0, math.pi / 2, n):
        a = yaw - theta                               # turning the camera turns the image the other way
        r = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        px = corners @ r.T * F / DEPTH + centre
        views.append((float(theta), (px[:, 0].min(), px[:, 1].min(), px[:, 0].max(), px[:, 1].max())))
    return views


def test_narrowest_side_of_rotated_rectangle():
    yaw = math.radians(30)
    plan = plan_grasp(views_of_rectangle(0.12, 0.04, yaw), DEPTH, F, F, max_opening_m=0.135)
    assert isinstance(plan, GraspPlan)
    assert plan.width_m == pytest.approx(0.04, abs=0.002)
    # the rectangle's short side is along image y when the camera has turned by yaw (30 deg),
    # so the x-closing fingers need yaw +- pi/2; the candidate nearest the last view (pi/2)
    assert plan.view_angle == pytest.approx(yaw, abs=math.radians(4))
    assert plan.side == "height"
    assert plan.gripper_angle == pytest.approx(yaw + math.pi / 2, abs=math.radians(4))
    assert plan.centre_px == pytest.approx((330.0, 250.0))


def test_one_partial_box_does_not_decide_the_grasp():
    """The learned detector's boxes jitter by a few px and now and then cover part of the object;
    the single narrowest side is then that box (56 mm was planned across an 85 mm block). The
    rectangle fitted to all views keeps the width and the angle of the object."""
    rng = np.random.default_rng(0)
    for length, width, yaw in ((0.12, 0.04, math.radians(30)), (0.085, 0.085, math.radians(20))):
        views = [(a, np.asarray(b) + rng.normal(0, 3, 4)) for a, b in views_of_rectangle(length, width, yaw, n=7)]
        a, (x1, y1, x2, y2) = views[2]
        views[2] = (a, (x1, y1, x1 + 0.6 * (x2 - x1), y2))          # a box of 60 % of the object
        plan = plan_grasp(views, DEPTH, F, F)
        assert plan.width_m == pytest.approx(width, abs=0.006), (length, width)
        # across the short side: the fingers close along image x at gripper_angle (x-closing)
        if length > width:
            assert abs(math.remainder(plan.gripper_angle - (yaw + math.pi / 2), math.pi)) < math.radians(6)
        else:                                                        # a square: across a pair of faces
            assert abs(math.remainder(plan.gripper_angle - yaw, math.pi / 2)) < math.radians(6)


def test_closing_axis_y_turns_to_the_narrow_side_directly():
    yaw = math.radians(30)
    plan = plan_grasp(views_of_rectangle(0.12, 0.04, yaw), DEPTH, F, closing_axis="y")
    assert plan.gripper_angle == pytest.approx(yaw, abs=math.radians(4))


def test_too_wide_is_not_graspable_with_reason():
    plan = plan_grasp(views_of_rectangle(0.30, 0.20, 0.2), DEPTH, F, F, max_opening_m=0.135)
    assert isinstance(plan, NotGraspable)
    assert "135 mm" in plan.reason and 0.20 <= plan.width_m < 0.23


def test_no_views_and_bad_input():
    assert isinstance(plan_grasp([], DEPTH, F), NotGraspable)
    assert isinstance(plan_grasp([(0.0, (10, 10, 5, 20))], DEPTH, F), NotGraspable)   # x2 < x1
    with pytest.raises(ValueError, match="depth_m"):
        plan_grasp(views_of_rectangle(0.1, 0.05, 0), -0.1, F)
    with pytest.raises(ValueError, match="focal"):
        plan_grasp(views_of_rectangle(0.1, 0.05, 0), DEPTH, 0.0)


def test_fingertips_reach_deeper_where_the_depth_rests_on_a_small_box():
    """The web-annotated mission's domino: Depth ended on 25 px boxes at 0.200 m for 0.237 m true,
    and fingertips 1.5 cm past the estimate closed 4 mm above its top. A 120 px box's depth needs
    no such reach."""
    from models.grasp import fingertip_pass_m

    domino = fingertip_pass_m(0.015, 0.200, 25.0, 4.0)
    assert domino > (0.237 - 0.200) + 0.005                     # past the real top by more than 5 mm
    assert fingertip_pass_m(0.015, 0.200, 120.0, 4.0) < 0.025
    assert fingertip_pass_m(0.015, 0.200, 25.0, 0.0) == 0.015   # 0 px of error: the flat reach
    assert fingertip_pass_m(0.015, 0.2, 0.0, 4.0) > domino       # unknown box size: the deepest


def test_a_closing_across_a_round_object_reaches_past_its_widest_line():
    """Clutter seed 7's lying bottle (64 mm across) slipped out of closings 12 and 14 mm below its
    top: the reach for a closing across 64 mm passes the 32 mm to its widest line; a thin object's
    stays the base reach's order, and no reach puts the palm on the top."""
    from models.grasp import reach_past_equator_m

    assert reach_past_equator_m(0.015, 0.064, 0.5, 0.06) > 0.032 + 0.01
    assert reach_past_equator_m(0.015, 0.010, 0.5, 0.06) < 0.025
    assert reach_past_equator_m(0.015, 0.135, 0.5, 0.06) == 0.06
    assert reach_past_equator_m(0.015, 0.064, 0.0, 0.06) == 0.015           # 0: off, the base reach


def test_the_lowering_keeps_the_fingertips_above_the_floor():
    """A 2 cm marker on the floor: the deeper reach would have put the fingertips 1 cm into it."""
    from models.grasp import lowering_above_floor

    down = np.diag([1.0, -1.0, -1.0, 1.0])                 # optical axis straight down
    down[2, 3] = 0.30                                       # camera 0.30 m above the floor
    assert lowering_above_floor(0.25, down, 0.10, 0.005) == pytest.approx(0.195)
    assert lowering_above_floor(0.05, down, 0.10, 0.005) == 0.05       # far above the floor: unchanged
    level = np.eye(4)
    level[2, 3] = 0.30                                      # not looking down: the floor says nothing
    assert lowering_above_floor(0.25, level, 0.10, 0.005) == 0.25


def test_the_back_off_after_a_contact_returns_to_the_lowering_line_without_its_tilt():
    """Pressing on a support tilted the wrist by 1.4 deg; the back-off must aim at the lowering's own
    line and orientation, 5 mm above where it stopped, not 5 mm above the pressed, tilted pose."""
    from behaviours.grasp import move_along_lowering
    from drivers.se3 import exp6

    before = np.diag([1.0, -1.0, -1.0, 1.0])
    before[:3, 3] = [0.7, -0.46, 0.42]
    pressed = before @ exp6(np.array([-0.0005, -0.0051, 0.0763, 0.0296, -0.0014, -0.0021]))
    move = move_along_lowering(before, pressed, 0.0763 - 0.005)
    reached = pressed @ exp6(move)
    assert np.allclose(reached[:3, :3], before[:3, :3], atol=1e-9)         # untilted
    assert reached[:3, 3] == pytest.approx(before[:3, 3] + [0, 0, -0.0713], abs=1e-9)  # on the line, 5 mm up


def test_the_growth_over_a_descent_bounds_how_far_the_object_can_be():
    # the swept-off marker (19:11 run): Depth's 86 px box grew to 152 px over a 38 mm descent
    assert farthest_distance_from_growth(85.9, 152.3, 0.038, 6.0) == pytest.approx(0.064, abs=0.001)
    # a lego brick grasped at its first closing in the same run: 50.5 -> 75.9 px over 30 mm
    assert farthest_distance_from_growth(50.5, 75.9, 0.030, 6.0) > 0.12
    # exact pinhole sizes and no error give the distance itself
    assert farthest_distance_from_growth(100.0, 125.0, 0.04, 0.0) == pytest.approx(0.16)
    # growth within the box error is no evidence at all
    assert farthest_distance_from_growth(25.0, 30.0, 0.04, 4.0) == math.inf
    with pytest.raises(ValueError, match="must be > 0"):
        farthest_distance_from_growth(0.0, 30.0, 0.04, 4.0)


def hand_camera():
    from app.config import load_config
    return load_config().robot.hand_camera


def test_the_rotation_views_locate_a_top_the_gripper_is_not_over():
    """Depth said 0.16 m but the top is 0.20 m below the camera, so the servo left it 15 mm off the
    gripper axis (the gripper pixel was computed for 0.16 m). The rotation's parallax finds it, with
    2 px of jitter per box centre, and the correction puts the gripper axis through it."""
    from behaviours.grasp import grasp_offset_in_camera, gripper_pixel
    from models.grasp import LocatedTop, gripper_correction, locate_from_rotation
    cam, offset, start = hand_camera(), grasp_offset_in_camera(), looking_down(0.5)
    s_grip = gripper_pixel(offset, 0.16, cam)                 # where the servo put the box centre
    ray = np.array([(s_grip[0] - cam.cx) / cam.fx, (s_grip[1] - cam.cy) / cam.fy, 1.0])
    top = (start @ np.append(ray * 0.20, 1.0))[:3]            # ... which is the object's at 0.20 m
    _, before = gripper_correction(top, start, offset)
    off_axis = gripper_correction(top, start, offset)[0]
    assert before == pytest.approx(0.20) and np.linalg.norm(off_axis) == pytest.approx(0.015, abs=1e-3)
    exact = locate_from_rotation(*rotation_views(top, start, cam), cam, min_baseline_m=0.03, max_rms_px=4.0)
    assert isinstance(exact, LocatedTop) and np.linalg.norm(exact.point - top) < 1e-6 and exact.baseline_m > 0.06
    boxes, poses = rotation_views(top, start, cam, jitter_px=2.0, rng=np.random.default_rng(0))
    located = locate_from_rotation(boxes, poses, cam, min_baseline_m=0.03, max_rms_px=4.0)
    assert isinstance(located, LocatedTop) and np.linalg.norm(located.point - top) < 0.01, located
    sideways, depth = gripper_correction(located.point, poses[-1], offset)
    moved = poses[-1].copy()
    moved[:3, 3] += moved[:3, :3] @ np.array([sideways[0], sideways[1], 0.0])
    now = np.linalg.inv(moved) @ np.append(top, 1.0)
    assert np.linalg.norm(now[:2] - offset[:2]) < 0.005 and depth == pytest.approx(0.20, abs=0.01)


def test_one_off_view_is_left_out_but_views_that_disagree_or_barely_move_locate_nothing():
    from models.grasp import locate_from_rotation
    cam, start, top = hand_camera(), looking_down(0.5), np.array([0.0, 0.06, 0.3])
    boxes, poses = rotation_views(top, start, cam)
    boxes[3] = tuple(v + 40.0 for v in boxes[3])              # one box on something else: left out
    one_off = locate_from_rotation(boxes, poses, cam, 0.03, 4.0)
    assert one_off.views == 6 and np.linalg.norm(one_off.point - top) < 1e-6
    boxes[5] = tuple(v - 30.0 for v in boxes[5])              # two: the views disagree
    disagree = locate_from_rotation(boxes, poses, cam, 0.03, 4.0)
    assert disagree.boxes_disagree and "px rms" in disagree.reason
    boxes, poses = rotation_views(top, start, cam, n=2)       # 2 views
    two = locate_from_rotation(boxes, poses, cam, 0.03, 4.0)
    assert "3 or more" in two.reason and not two.boxes_disagree
    boxes, poses = rotation_views(top, start, cam)
    near = locate_from_rotation(boxes[:3], poses[:3], cam, 0.5, 4.0)
    assert "apart" in near.reason and not near.boxes_disagree


def test_boxes_cut_by_the_image_border_locate_nothing_and_whole_ones_still_do():
    """A 0.3 m tray under the gripper at 0.16 m overfills the view: its boxes, clipped to the image, have
    centres that follow the border, not the tray, so they locate no top (Grasp goes by Depth's
    estimate); this is not the views disagreeing (no TFOD failure). A small top's boxes, two of them
    cut, are located from the five whole ones."""
    from behaviours.grasp import grasp_offset_in_camera, gripper_pixel
    from models.grasp import LocatedTop, NotLocated, locate_from_rotation
    cam, start = hand_camera(), looking_down(0.5)
    u, v = gripper_pixel(grasp_offset_in_camera(), 0.16, cam)     # the servo put the tray's centre there
    top = (start @ np.array([(u - cam.cx) / cam.fx * 0.16, (v - cam.cy) / cam.fy * 0.16, 0.16, 1.0]))[:3]
    boxes, poses = rotation_views(top, start, cam)
    half = cam.fx * 0.15 / 0.16
    clip = lambda u, v: (max(u - half, 0.0), max(v - half, 0.0),            # noqa: E731
                         min(u + half, cam.width - 1.0), min(v + half, cam.height - 1.0))
    tray = [clip((b[0] + b[2]) / 2, (b[1] + b[3]) / 2) for b in boxes]
    cut = locate_from_rotation(tray, poses, cam, 0.03, 4.0, max_rms_fraction=0.04)
    assert isinstance(cut, NotLocated) and "cut by the image border" in cut.reason and not cut.boxes_disagree
    boxes[2] = (0.0,) + tuple(boxes[2][1:])
    boxes[4] = tuple(boxes[4][:2]) + (boxes[4][2], cam.height - 1.0)
    whole = locate_from_rotation(boxes, poses, cam, 0.03, 4.0)
    assert isinstance(whole, LocatedTop) and whole.views <= 5 and np.linalg.norm(whole.point - top) < 1e-6


def test_up_to_max_left_out_off_views_are_left_out_while_four_views_agree():
    """Boxes over a neighbour in two or three of the seven views (clutter): the other views still locate
    the top. Four off views leave three, too few to tell which agree."""
    from models.grasp import LocatedTop, NotLocated, locate_from_rotation
    cam, start, top = hand_camera(), looking_down(0.5), np.array([0.0, 0.06, 0.3])
    boxes, poses = rotation_views(top, start, cam)
    for k, shift in ((1, 35.0), (3, 40.0), (5, -30.0)):
        boxes[k] = tuple(v + shift for v in boxes[k])
    assert isinstance(locate_from_rotation(boxes, poses, cam, 0.03, 4.0), NotLocated)       # one at most
    three_out = locate_from_rotation(boxes, poses, cam, 0.03, 4.0, max_left_out=3)
    assert isinstance(three_out, LocatedTop) and three_out.views == 4 and np.linalg.norm(three_out.point - top) < 1e-6
    boxes[0] = tuple(v - 45.0 for v in boxes[0])
    four_off = locate_from_rotation(boxes, poses, cam, 0.03, 4.0, max_left_out=3)
    assert isinstance(four_off, NotLocated) and four_off.boxes_disagree


def test_big_boxes_may_disagree_by_a_share_of_their_size():
    """4 px of jitter per axis on 160 px boxes: refused at a flat 4 px, located at 4 % of the box size (6.4 px)."""
    from models.grasp import LocatedTop, NotLocated, locate_from_rotation
    cam, start, top = hand_camera(), looking_down(0.5), np.array([0.0, 0.06, 0.3])
    boxes, poses = rotation_views(top, start, cam)
    rng = np.random.default_rng(1)
    big = []
    for x1, y1, x2, y2 in boxes:
        du, dv = rng.choice([-1.0, 1.0], 2) * 4.0
        cu, cv = (x1 + x2) / 2 + du, (y1 + y2) / 2 + dv
        big.append((cu - 80, cv - 80, cu + 80, cv + 80))
    assert isinstance(locate_from_rotation(big, poses, cam, 0.03, 4.0), NotLocated)
    located = locate_from_rotation(big, poses, cam, 0.03, 4.0, max_rms_fraction=0.04)
    assert isinstance(located, LocatedTop) and np.linalg.norm(located.point - top) < 0.02


def test_jittering_boxes_are_located_without_their_worst_view_within_the_looser_bound():
    """A few-shot detector's close-up boxes: 6 px of jitter per axis and one box 30 px off. Refused at
    4 px (every such Grasp in clutter became a TFOD update), located near the top at 12 px without
    the off view; boxes jittering by 20 px still disagree."""
    from models.grasp import LocatedTop, NotLocated, locate_from_rotation
    cam, start, top = hand_camera(), looking_down(0.5), np.array([0.0, 0.06, 0.3])
    boxes, poses = rotation_views(top, start, cam)
    rng = np.random.default_rng(3)

    def jittered(px: float):
        out = [tuple(np.asarray(b) + np.tile(rng.choice([-1.0, 1.0], 2) * px, 2)) for b in boxes]
        out[2] = tuple(np.asarray(out[2]) + 30.0)
        return out

    views = jittered(6.0)
    assert isinstance(locate_from_rotation(views, poses, cam, 0.03, 4.0), NotLocated)
    located = locate_from_rotation(views, poses, cam, 0.03, 4.0, max_rms_worst_out_px=12.0)
    assert isinstance(located, LocatedTop) and located.views == len(boxes) - 1
    assert np.linalg.norm(located.point[:2] - top[:2]) < 0.02
    far = locate_from_rotation(jittered(20.0), poses, cam, 0.03, 4.0, max_rms_worst_out_px=12.0)
    assert isinstance(far, NotLocated) and far.boxes_disagree


def test_the_turning_twist_keeps_the_gripper_axis_fixed_while_the_camera_turns():
    """Grasp streams this twist while it collects rotation views: a point on the gripper axis must
    stay put (the object stays under the gripper), and the camera must turn by rate * time."""
    from behaviours.grasp import grasp_offset_in_camera, turning_twist
    from drivers.se3 import exp6, relative
    offset = grasp_offset_in_camera()
    below = np.array([offset[0], offset[1], 0.2, 1.0])          # 0.2 m down the gripper axis, camera frame
    pose = start = np.eye(4)
    for _ in range(2000):                                       # 0.4 rad/s for 4 s, integrated in 2 ms steps
        pose = pose @ exp6(turning_twist(0.4, offset) * 0.002)
    assert np.allclose(pose @ below, start @ below, atol=1e-4)
    assert relative(start, pose)[5] == pytest.approx(1.6, abs=1e-4)
    assert np.linalg.norm(pose[:3, 3] - start[:3, 3]) > 0.05    # the camera itself swung round the axis
