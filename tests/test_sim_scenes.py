"""Object library, seeded scenes and rendered ground truth of the simulated world (in-process pybullet)."""
from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest

from app.config import load_config
from drivers import kinematics as kin
from sim_driver import objects as ob
from sim_driver import scenes
from sim_driver.world import SimWorld

SMALL = ["robot.hand_camera.width=320", "robot.hand_camera.height=240", "robot.hand_camera.fx=102.75",
         "robot.hand_camera.fy=102.75", "robot.hand_camera.cx=160.0", "robot.hand_camera.cy=120.0"]


@pytest.fixture(scope="module")
def world():
    w = SimWorld(load_config(None, SMALL), "empty", 0)
    yield w
    w.close()


def test_library_has_four_sets_of_graspable_ycb_sized_objects():
    usable = ob.scene_objects()
    assert len({s.label for s in usable}) >= 16
    for set_name in ob.SETS:
        assert len([s for s in usable if s.set == set_name]) >= 4, set_name
    with pytest.raises(ValueError, match="unknown object"):
        ob.spec("unicorn")
    assert ob.spec("bin_red").kind == "bin" and ob.spec("cup_blue").kind == "cup"


def test_spawned_sizes_are_ycb_like_and_graspable(world):
    for s in ob.OBJECTS:
        o = ob.spawn(s, world.cid, (20.0, 20.0))
        size = 2 * o.half_extents
        assert 0.004 <= size.min() and size.max() <= 0.47, (s.label, size)
        if s.in_scenes:
            assert sorted(size)[0] <= 0.12, (s.label, size)     # a narrow side fits the 135 mm gripper
        pb.removeBody(o.body, physicsClientId=world.cid)


def _layout(world):
    return [(o.label, tuple(np.round(pb.getBasePositionAndOrientation(o.body, physicsClientId=world.cid)[0], 4)))
            for o in world.scene.objects]


@pytest.mark.parametrize("scene", ["vosvs", "clutter", "cups", "empty", "person"])
def test_scenes_are_seeded_and_have_a_bin(world, scene):
    world.reset(scene, 3)
    first, light = _layout(world), world.scene.lighting
    labels = [label for label, _ in first]
    assert any(label == "bin" or label.startswith("bin_") for label in labels)
    world.reset(scene, 3)
    assert _layout(world) == first and world.scene.lighting == light
    world.reset(scene, 4)
    assert world.scene.lighting != light


def test_vosvs_objects_rest_at_the_three_support_heights(world):
    world.reset("vosvs", 2)
    bottoms = []
    for o in world.scene.objects:
        if world.scene.roles[o.body] != "target":
            continue
        lo, _ = pb.getAABB(o.body, physicsClientId=world.cid)
        bottoms.append(lo[2])
    assert sorted(np.round(bottoms, 2)) == pytest.approx([0.0, 0.125, 0.25], abs=0.015)


@pytest.mark.parametrize("scene, seed", [("vosvs", 0), ("vosvs", 1), ("vosvs", 8), ("vosvs", 13), ("clutter", 5),
                                         ("clutter", 23)])
def test_task_labels_names_the_built_scenes_objects(world, scene, seed):
    world.reset(scene, seed)
    built = [o.label for o in world.scene.objects if world.scene.roles[o.body] == "target"]
    assert len(built) == 3 and sorted(scenes.task_labels(scene, seed)) == sorted(built)
    with pytest.raises(ValueError, match="'cups' has no fixed object list"):
        scenes.task_labels("cups", seed)


@pytest.mark.parametrize("seed", [4, 5])
def test_clutter_is_a_trials_three_objects_touching_objects_of_the_other_sets(world, seed):
    world.reset("clutter", seed)
    roles = world.scene.roles
    targets = [o for o in world.scene.objects if roles[o.body] == "target"]
    clutter = [o for o in world.scene.objects if roles[o.body] == "distractor"]
    assert {o.set for o in targets} == {scenes.trial_set(seed)} and len(targets) == 3
    assert 4 <= len(clutter) <= 6 and scenes.trial_set(seed) not in {o.set for o in clutter}
    world.step()
    touching = {c[2] for o in targets for c in pb.getContactPoints(bodyA=o.body, physicsClientId=world.cid)}
    assert touching & {o.body for o in clutter}                         # a target is in the clutter, not beside it


def test_ground_truth_boxes_contain_projected_object_centres(world):
    world.reset("vosvs", 1)
    frame = world.render("hand")
    state = world.robot.state()
    pose = kin.camera_pose(state.positions, kin.base_pose_matrix(*state.base), "hand")
    intr = world.intrinsics["hand"]
    by_id = {b.id: b for b in frame.boxes}
    checked = 0
    for o in world.scene.objects:
        if world.scene.roles[o.body] != "target" or o.body not in by_id:
            continue
        pos, orn = pb.getBasePositionAndOrientation(o.body, physicsClientId=world.cid)
        r = np.array(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)
        centre = np.r_[r @ o.center_offset + pos, 1.0]
        p_cam = (np.linalg.inv(pose) @ centre)[:3]
        u, v = intr.project(p_cam[None])[0]
        x1, y1, x2, y2 = by_id[o.body].box
        assert x1 - 1 <= u <= x2 + 1 and y1 - 1 <= v <= y2 + 1, (o.label, (u, v), by_id[o.body].box)
        checked += 1
    assert checked >= 2
    assert frame.rgb.shape == (240, 320, 3)


def test_lockstep_physics_is_deterministic_for_a_seed(world):
    runs = []
    for _ in range(2):
        world.reset("clutter", 2)
        world.robot.set_base_velocity(0.1, 0.05, 0.2)
        world.robot.set_joint_velocities({"arm_lift_joint": -0.05})
        for _ in range(240):
            world.step()
        runs.append((_layout(world), world.robot.state().base))
    assert runs[0] == runs[1]
    assert runs[0][1][0] > 0.05                      # the base did move


def test_odometry_is_exact_by_default_and_drifts_when_configured():
    for drift in (0.0, 0.05):
        w = SimWorld(load_config(None, SMALL + [f"sim.odom_drift={drift}"]), "empty", 1)
        try:
            w.robot.set_base_velocity(0.3, 0.0, 0.5)
            for _ in range(480):
                w.step()
            true, odom = np.array(w.robot.state().base), np.array(w.odometry())
            assert np.linalg.norm(true[:2]) > 0.3
            err = np.abs(odom - true)
            if drift == 0.0:
                assert err.max() == 0.0
            else:
                assert 1e-4 < err.max() < 0.2
        finally:
            w.close()


def test_head_depth_is_metric_distance_along_the_optical_axis(world):
    world.reset("empty", 0)
    world.robot.set_joint_trajectory(world.sim_time, ["head_pan_joint", "head_tilt_joint"], [(0.5, [1.5, -0.8])])
    for _ in range(240):
        world.step()
    frame = world.render("head")
    pose = world.camera_pose("head")
    intr = world.intrinsics["head"]
    # a floor point seen at pixel (u, v): ray d = K^-1 [u, v, 1]; depth z = -h / (R d)_z with d_z = 1
    for u, v in ((intr.cx, intr.cy), (100.0, 400.0), (500.0, 300.0)):
        ray = np.array([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, 1.0])
        z = -pose[2, 3] / (pose[:3, :3] @ ray)[2]
        assert frame.depth[int(round(v)), int(round(u))] == pytest.approx(z, rel=0.01)


def test_unchanged_world_reuses_the_last_image_and_motion_renders_anew(world):
    world.reset("vosvs", 0)
    first = world.render("hand")
    reused = world.frames_reused["hand"]
    for _ in range(10):
        world.step()
    again = world.render("hand")                       # nothing moved: same pixels, new stamp
    assert world.frames_reused["hand"] == reused + 1
    assert again.stamp > first.stamp and np.array_equal(again.rgb, first.rgb)
    world.robot.set_joint_velocities({"wrist_roll_joint": 0.5})
    for _ in range(24):
        world.step()
    moved = world.render("hand")
    assert world.frames_reused["hand"] == reused + 1 and not np.array_equal(moved.rgb, first.rgb)


def test_half_scale_rendering_keeps_size_and_geometry():
    full = SimWorld(load_config(None, SMALL), "vosvs", 1)
    half = SimWorld(load_config(None, SMALL + ["sim.render_scale=0.5"]), "vosvs", 1)
    try:
        a, b = full.render("hand"), half.render("hand")
        assert b.rgb.shape == a.rgb.shape
        boxes_a = {x.label: np.array(x.box) for x in a.boxes if x.pixels > 100}
        boxes_b = {x.label: np.array(x.box) for x in b.boxes}
        assert len(boxes_a) >= 3
        for label, box in boxes_a.items():
            assert np.abs(boxes_b[label] - box).max() <= 3, label
    finally:
        full.close()
        half.close()


def test_visible_fraction_drops_with_occlusion(world):
    world.reset("empty", 0)
    q = kin.pose_joints("find_floor")
    below = kin.camera_pose(q, np.eye(4))[:3, 3]                  # the floor point under the camera
    can = world.spawn("soup_can", [below[0] + 0.1, below[1]])
    frame = world.render("hand")
    alone = next(b for b in frame.boxes if b.id == can["id"])
    assert alone.visible_fraction > 0.9
    # a plate floating between camera and can, its edge on the line of sight to the can's axis,
    # hides about half of what the camera saw of it
    cam_pos = world.camera_pose("hand")[:3, 3]
    can_pos = np.array(can["position"])
    z_plate = 0.3
    edge_x = cam_pos[0] + (can_pos[0] - cam_pos[0]) * (cam_pos[2] - z_plate) / (cam_pos[2] - can_pos[2])
    half = [0.05, 0.1, 0.005]
    plate = pb.createMultiBody(0, pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=world.cid),
                               pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=world.cid),
                               basePosition=[edge_x + half[0], below[1], z_plate], physicsClientId=world.cid)
    pb.performCollisionDetection(physicsClientId=world.cid)
    world._last_render.clear()
    covered = next(b for b in world.render("hand").boxes if b.id == can["id"])
    assert 0.2 < covered.visible_fraction < 0.8 and covered.pixels < alone.pixels
    pb.removeBody(plate, physicsClientId=world.cid)


def test_a_pushed_apple_rolls_to_a_stop_on_the_floor(world):
    """Bullet multiplies the two bodies' rolling friction; with none on the floor a clutter run's
    apple, nudged by a grasp, rolled 52 m away and no Find view ever showed it again."""
    world.reset("empty", 0)
    apple = ob.spawn(ob.spec("apple"), world.cid, (1.5, 0.0))       # in front of the robot, clear of it
    world._objects[apple.body] = apple
    for _ in range(120):
        world.step()
    start = np.array(pb.getBasePositionAndOrientation(apple.body, physicsClientId=world.cid)[0])
    pb.resetBaseVelocity(apple.body, [0.5, 0.0, 0.0], [0.0, 0.5 / 0.037, 0.0], physicsClientId=world.cid)
    for _ in range(240 * 8):
        world.step()
    end = np.array(pb.getBasePositionAndOrientation(apple.body, physicsClientId=world.cid)[0])
    speed = np.linalg.norm(pb.getBaseVelocity(apple.body, physicsClientId=world.cid)[0])
    assert np.linalg.norm(end[:2] - start[:2]) < 1.0 and speed < 0.02, (end - start, speed)   # 0.40 m here


def test_a_base_pressed_against_the_bin_backs_off_as_soon_as_commanded(world):
    """Velocity commands were integrated into the base's servo target even while the base was
    blocked: pressed 3 s against the (static) bin, the target ran 0.5 m past it, and a command
    away from the bin first had to wind that back, so the base stood still and a mission's drive
    home timed out on every retry."""
    world.reset("empty", 0)                                          # the bin 0.8 m ahead
    world.robot.set_base_velocity(0.3, 0.0, 0.0)
    for _ in range(int(4.0 / world.dt)):
        world.step()
    pressed = world.robot.state().base[0]
    assert pressed < 0.6                                             # stopped by the bin
    world.robot.set_base_velocity(-0.3, 0.0, 0.0)
    for _ in range(int(1.0 / world.dt)):
        world.step()
    assert pressed - world.robot.state().base[0] > 0.2               # 0.28 m back in the 1 s
