"""The head RGB-D map: a box becomes the median 3-D point of its depth, in odom; the map merges a
label's repeated sightings, keeps two objects of one label apart, drops what the camera should see but
does not, and keeps what it could not see."""
import numpy as np
import pytest

from behaviours.head_find import aim_at, nearest_first
from drivers import kinematics
from models.head_map import ObjectMap, PinholeCamera, Sighting, View, box_point, to_camera

CAM = PinholeCamera(f=550.0, cx=320.0, cy=240.0, width=640, height=480)


def looking_along_x(height_m=1.0):
    """Camera -> odom for a camera at (0, 0, height) looking along odom +x (optical z = x, x = -y, y = -z)."""
    pose = np.eye(4)
    pose[:3, :3] = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    pose[2, 3] = height_m
    return pose


def test_a_box_on_a_surface_2_m_away_maps_to_its_centre_in_odom():
    depth = np.full((480, 640), 5.0, np.float32)
    depth[200:260, 340:400] = 2.0                       # an object's face 2 m in front, right of the centre
    point = box_point(depth, (340, 200, 400, 260), CAM, looking_along_x())
    u, v = 370.0, 230.0                                 # the box centre
    expected = np.array([2.0, -(u - CAM.cx) * 2.0 / CAM.f, 1.0 - (v - CAM.cy) * 2.0 / CAM.f])
    np.testing.assert_allclose(point, expected, atol=2e-3)


def test_the_median_keeps_the_object_when_background_fills_less_than_half_of_its_box():
    depth = np.full((480, 640), 4.0, np.float32)
    depth[200:260, 340:400] = 2.0
    depth[205:215, 345:360] = np.nan                    # holes in the depth image are left out
    point = box_point(depth, (330, 190, 405, 265), CAM, looking_along_x())   # 36 % background
    assert point[0] == pytest.approx(2.0, abs=1e-6)
    assert box_point(np.full((480, 640), np.nan, np.float32), (330, 190, 405, 265), CAM, looking_along_x()) is None
    assert box_point(depth, (700, 500, 720, 520), CAM, looking_along_x()) is None        # outside the image


def test_repeated_sightings_merge_and_two_objects_of_one_label_stay_apart():
    m = ObjectMap(merge_radius_m=0.15)
    a, b = m.observe([Sighting("cup_red", [1.0, 0.0, 0.05], 0.9), Sighting("cup_red", [1.1, 0.0, 0.05], 0.8)],
                     stamp=1.0)
    assert a != b and len(m.entries) == 2              # two cups 10 cm apart in one image: two objects
    (c,) = m.observe([Sighting("cup_red", [1.03, 0.01, 0.05], 0.7)], stamp=2.0)
    assert c == a and m.entries[a].sightings == 2 and m.entries[a].stamp == 2.0
    np.testing.assert_allclose(m.entries[a].point, [1.03, 0.01, 0.05])   # it moved a little: the latest point
    (d,) = m.observe([Sighting("cup_red", [2.0, 1.0, 0.05], 0.9)], stamp=3.0)
    assert d not in (a, b) and len(m.entries) == 3
    (e,) = m.observe([Sighting("bin_red", [1.0, 0.0, 0.1], 0.9)], stamp=3.0)
    assert e not in (a, b, d)                          # another label is another entry, however near
    assert m.nearest(["cup_red"], (1.9, 0.9)).id == d
    m.remove(d)
    assert m.nearest(["cup_red"], (1.9, 0.9)).id in (a, b)


def test_an_entry_in_view_but_not_seen_is_dropped_one_out_of_view_or_hidden_is_kept():
    m = ObjectMap()
    pose = looking_along_x()
    (moved,) = m.observe([Sighting("cup_blue", [2.0, 0.0, 0.5], 0.9)], stamp=1.0)
    (behind,) = m.observe([Sighting("cup_red", [-2.0, 0.0, 0.5], 0.9)], stamp=1.0)       # behind the camera
    (hidden,) = m.observe([Sighting("cup_green", [3.0, 0.3, 0.5], 0.9)], stamp=1.0)
    depth = np.full((480, 640), 6.0, np.float32)
    cam = np.linalg.inv(pose) @ np.array([3.0, 0.3, 0.5, 1.0])
    u, v = CAM.project(cam[:3])
    depth[int(v) - 30:int(v) + 30, int(u) - 30:int(u) + 30] = 1.2                 # something in front of it
    (now,) = m.observe([Sighting("cup_blue", [2.5, 1.5, 0.5], 0.9)], stamp=2.0, view=View(CAM, pose, depth))
    assert now != moved and moved not in m.entries     # a blue cup there now, and its old place, in view, empty
    assert [e.point[1] for e in m.of(["cup_blue"])] == [1.5]
    assert behind in m.entries and hidden in m.entries


def test_a_placement_target_has_one_entry_a_sighting_moves_and_a_miss_does_not_drop():
    m = ObjectMap(unique=lambda label: label.startswith("bin"))
    pose = looking_along_x()
    (first,) = m.observe([Sighting("bin_blue", [2.0, 0.0, 0.1], 0.9)], stamp=1.0)
    m.observe([], stamp=2.0, view=View(CAM, pose, np.full((480, 640), 6.0, np.float32)))   # missed, in view
    assert first in m.entries
    (again,) = m.observe([Sighting("bin_blue", [0.5, 1.5, 0.1], 0.9)], stamp=3.0)           # moved far
    assert again == first and len(m.entries) == 1 and m.entries[first].point[1] == pytest.approx(1.5)


@pytest.mark.parametrize("point", [(1.0, 0.5, 0.05), (0.6, -0.8, 0.3), (-0.2, 1.2, 0.0), (2.0, 0.0, 0.1)])
def test_aiming_the_head_at_a_mapped_point_brings_it_near_the_image_centre(point):
    """The pan/tilt HeadFind looks first with: the point projects within a tenth of the image of its centre
    (the pan axis and the camera are a few cm apart, so the aim from the camera's position is close, not exact)."""
    base = kinematics.base_pose_matrix(0.3, -0.2, 0.4)
    joints = dict(kinematics.pose_joints("go"))
    pan, tilt = aim_at(np.asarray(point), kinematics.camera_pose(joints, base, "head"), base)
    joints.update(head_pan_joint=pan, head_tilt_joint=tilt)
    u, v = CAM.project(to_camera(np.asarray(point), kinematics.camera_pose(joints, base, "head")))
    assert abs(u - CAM.cx) < 64 and abs(v - CAM.cy) < 48, (u, v)


def test_the_head_poses_are_visited_nearest_first_from_where_the_head_points():
    poses = [(0.0, -0.7), (0.9, -0.6), (-0.9, -0.6), (1.7, -0.5), (-1.8, -0.5)]
    assert nearest_first(poses, 0.0) == [(0.0, -0.7), (0.9, -0.6), (1.7, -0.5), (-0.9, -0.6), (-1.8, -0.5)]
    assert nearest_first(poses, -2.0)[0] == (-1.8, -0.5)
