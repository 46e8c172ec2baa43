"""HeadFind and the head RGB-D map on the real simulator: a head box's median 3-D point lies on the
object's surface where the simulator's geometry puts it, a mapped bin that moved is re-found where it
went, a mapped bin that is not where the map has it is forgotten when the hand camera does not see it
there, and a HeadFind that sees nothing saves one example per head image (camera `head`).
"""
import math

import numpy as np
import py_trees
import pytest
from helpers import run_leaf, sim_process

from app.evaluation.oracle import OracleBoxesDetector
from app.evaluation.sim_services import SimServices
from app.missions import store_saver
from app.tfod_store import TfodStore
from behaviours import keys
from behaviours.blackboard import init_blackboard
from behaviours.head_find import HeadFind, head_map, tidied
from behaviours.mapped import GoToMapped
from behaviours.services import MissionServices, Perception
from behaviours.target import Target
from behaviours.tfod import AnnotationResult, TfodLearner, TfodOnFailure
from drivers.zenoh_driver import ZenohDriver
from models.head_map import PinholeCamera, Sighting, box_point
from sim_driver.objects import CUP_SIZE


@pytest.fixture(scope="module")
def sim():
    with sim_process(scene="empty", mode="realtime") as proc:
        yield proc


@pytest.fixture
def truth(sim):
    services = SimServices(sim.cfg.robot, sim.cfg.zenoh, sim.endpoint)
    yield services
    services.close()


def ray_hits_cylinder(origin, direction, axis_xy, radius, height) -> np.ndarray:
    """Where a ray first meets a vertical cylinder standing on the floor (its side or its top)."""
    o, d = np.asarray(origin, float), np.asarray(direction, float) / np.linalg.norm(direction)
    rel = o[:2] - np.asarray(axis_xy, float)
    a, b, c = d[:2] @ d[:2], 2 * rel @ d[:2], rel @ rel - radius**2
    t_side = (-b - math.sqrt(b * b - 4 * a * c)) / (2 * a)
    hit = o + t_side * d
    if hit[2] > height:                                 # above the side: it enters through the top
        hit = o + (height - o[2]) / d[2] * d
    return hit


async def test_a_head_box_2_m_away_maps_to_the_object_surface_within_2_cm(sim, truth):
    cfg = sim.cfg
    cup = truth.spawn("cup_red", (2.0, 0.3))
    try:
        async with ZenohDriver(cfg.robot, cfg.zenoh, sim.endpoint) as driver:
            await driver.go_to_pose("go")
            head = driver.camera_pose("head")[:3, 3]
            await driver.set_head(math.atan2(0.3 - head[1], 2.0 - head[0]), -math.atan2(head[2], 2.0 - head[0]))
            frame = await driver.latest_frame("head", newer_than=driver.joint_state().stamp, timeout=10)
            (box,) = [b for b in truth.boxes(frame.stamp, "head").boxes if b.id == cup.id]
            camera = PinholeCamera.head(cfg.robot.head_camera)
            point = box_point(frame.depth, box.box, camera, frame.camera_pose)
            u, v = (box.box[0] + box.box[2]) / 2, (box.box[1] + box.box[3]) / 2
            ray = frame.camera_pose[:3, :3] @ np.array([(u - camera.cx) / camera.f, (v - camera.cy) / camera.f, 1.0])
            surface = ray_hits_cylinder(frame.camera_pose[:3, 3], ray, cup.position[:2], *CUP_SIZE)
            range_m = float(np.linalg.norm(point - frame.camera_pose[:3, 3]))
            assert 1.9 < range_m < 2.4
            assert float(np.linalg.norm(point - surface)) < 0.02, (point, surface)
    finally:
        truth.move_object(cup.id, (30.0, 30.0, 0.2))


async def test_a_mapped_bin_that_moved_is_refound_where_it_went(sim, truth):
    cfg = sim.cfg
    (bin_,) = [o for o in truth.object_poses().objects if o.label == "bin"]
    init_blackboard()
    async with ZenohDriver(cfg.robot, cfg.zenoh, sim.endpoint) as driver:
        services = MissionServices(cfg=cfg, driver=driver, perception=Perception(OracleBoxesDetector(truth)),
                                   learner=None)
        find = HeadFind("HeadFindPlacement", placement=True, variant="bin")
        assert await run_leaf(find, services) == py_trees.common.Status.SUCCESS, find.error
        the_map = head_map(services)
        (first,) = the_map.of(["bin"])
        assert float(np.linalg.norm(first.point[:2] - np.asarray(bin_.position[:2]))) < 0.1
        truth.move_object(bin_.id, (0.9, 0.6, bin_.position[2]))
        try:
            find = HeadFind("HeadFindPlacement", placement=True, variant="bin")
            assert await run_leaf(find, services) == py_trees.common.Status.SUCCESS, find.error
            (again,) = the_map.of(["bin"])                 # one bin: its old place, in view and empty, is dropped
            # within its footprint (0.16 m half side): the median depth point lies on the side the head sees,
            # 0.06-0.10 m from the centre depending on the view the sweep stopped at
            assert float(np.linalg.norm(again.point[:2] - np.array([0.9, 0.6]))) < 0.16
            reader = py_trees.blackboard.Client(name="test", namespace=keys.NAMESPACE)
            reader.register_key(key=keys.PLACEMENT, access=py_trees.common.Access.READ)
            assert reader.get(keys.PLACEMENT).map_id == again.id
        finally:
            truth.move_object(bin_.id, bin_.position)


async def test_a_placement_target_not_seen_where_the_map_has_it_is_forgotten(sim, truth):
    """The person (or a bin) walked off where no head view showed it: the map still has the old place;
    GoToMapped drives there, the hand camera sees nothing, and the entry goes, so the next HeadFind
    looks afresh instead of driving back to the same empty spot."""
    cfg = sim.cfg
    (bin_,) = [o for o in truth.object_poses().objects if o.label == "bin"]
    truth.move_object(bin_.id, (30.0, 30.0, bin_.position[2]))          # gone from where it was mapped
    init_blackboard()
    async with ZenohDriver(cfg.robot, cfg.zenoh, sim.endpoint) as driver:
        services = MissionServices(cfg=cfg, driver=driver, perception=Perception(OracleBoxesDetector(truth)),
                                   learner=None)
        the_map = head_map(services)
        (entry_id,) = the_map.observe([Sighting("bin", np.array([0.6, 0.7, 0.05]), 1.0, (0, 0, 10, 10))], 0.0)
        entry = the_map.entries[entry_id]
        writer = py_trees.blackboard.Client(name="test", namespace=keys.NAMESPACE)
        writer.register_key(key=keys.PLACEMENT, access=py_trees.common.Access.WRITE)
        writer.set(keys.PLACEMENT, Target("bin", entry.box, 1.0, 0.0, np.eye(4), entry.point.copy(), entry_id))
        start = np.asarray(driver.base_pose())[:2, 3].copy()
        go = GoToMapped("GoToMappedPlacement", placement=True)
        try:
            assert await run_leaf(go, services) == py_trees.common.Status.FAILURE
            assert "not detected over its mapped place" in str(go.failure)
            assert entry_id not in the_map.entries
            assert float(np.linalg.norm(np.asarray(driver.base_pose())[:2, 3] - start)) > 0.2   # it went to look
        finally:
            truth.move_object(bin_.id, bin_.position)
            await driver.move_base_relative(*(np.linalg.inv(np.asarray(driver.base_pose())) @ np.append(
                [*start, 0.0], 1.0))[:2], 0.0)


async def test_a_mapped_cup_seen_inside_a_bin_that_moved_there_is_tidied_not_picked(sim, truth):
    """The bins moved with their cups in them: the map has a cup where no bin is mapped. Over it, the
    hand camera sees it inside the bin's box: the bin is mapped there, the cup counts as tidied, and
    the pass ends without picking it out."""
    cfg = sim.cfg
    (bin_,) = [o for o in truth.object_poses().objects if o.label == "bin"]
    cup = truth.spawn("cup_red", (bin_.position[0], bin_.position[1]))
    init_blackboard()
    try:
        async with ZenohDriver(cfg.robot, cfg.zenoh, sim.endpoint) as driver:
            services = MissionServices(cfg=cfg, driver=driver, perception=Perception(OracleBoxesDetector(truth)),
                                       learner=None)
            the_map = head_map(services)
            point = np.array([bin_.position[0], bin_.position[1], 0.08])
            cup_id, bin_id = the_map.observe([Sighting("cup_red", point, 1.0, (0, 0, 10, 10)),
                                              Sighting("bin", np.array([0.3, -0.8, 0.07]), 1.0, (0, 0, 10, 10))],
                                             0.0)
            assert not tidied(the_map.entries[cup_id], the_map, cfg.place)      # the map has the bin elsewhere
            writer = py_trees.blackboard.Client(name="test", namespace=keys.NAMESPACE)
            writer.register_key(key=keys.TARGET, access=py_trees.common.Access.WRITE)
            writer.set(keys.TARGET, Target("cup_red", (0, 0, 10, 10), 1.0, 0.0, np.eye(4), point, cup_id))
            start = np.asarray(driver.base_pose())[:2, 3].copy()
            go = GoToMapped("GoToMapped")
            try:
                assert await run_leaf(go, services) == py_trees.common.Status.FAILURE
                assert "tidied already" in str(go.error)
                assert float(np.linalg.norm(the_map.entries[bin_id].point[:2] - point[:2])) < 0.01
                assert tidied(the_map.entries[cup_id], the_map, cfg.place)
            finally:
                await driver.go_to_pose("find_floor")
                await driver.move_base_relative(*(np.linalg.inv(np.asarray(driver.base_pose())) @ np.append(
                    [*start, 0.0], 1.0))[:2], 0.0)
    finally:
        truth.move_object(cup.id, (30.0, 31.0, 0.2))


async def test_a_head_find_that_sees_nothing_away_from_the_start_looks_again_from_there(sim, truth):
    """The robot faces away from the scene (it handed a cup over there): the cup behind it is in no head
    pose's view; HeadFind drives back to the first base position and heading and finds it from there."""
    cfg = sim.cfg
    cup = truth.spawn("cup_red", (1.0, 0.3))
    init_blackboard()
    try:
        async with ZenohDriver(cfg.robot, cfg.zenoh, sim.endpoint) as driver:
            services = MissionServices(cfg=cfg, driver=driver, perception=Perception(OracleBoxesDetector(truth)),
                                       learner=None)
            home = np.asarray(driver.base_pose(), dtype=float)
            services.extra["home_pose"] = home
            await driver.move_base_relative(0.2, 0.0, math.pi)
            find = HeadFind("HeadFind")
            assert await run_leaf(find, services, seconds=90) == py_trees.common.Status.SUCCESS, find.error
            (entry,) = head_map(services).of(["cup_red"])
            assert float(np.linalg.norm(entry.point[:2] - np.asarray(cup.position[:2]))) < 0.1
            back = np.linalg.inv(np.asarray(driver.base_pose())) @ home
            assert float(np.hypot(back[0, 3], back[1, 3])) < 0.05                    # it went back to look
    finally:
        truth.move_object(cup.id, (30.0, 32.0, 0.2))


class KnowsNothing:
    classes: list = []
    version = 0

    def predict(self, image, threshold=None):
        return []


async def test_a_head_find_that_sees_nothing_saves_one_example_per_head_image(sim, tmp_path):
    cfg = sim.cfg
    store = TfodStore(tmp_path / "store")

    async def no_one_answers(ids, failure, done_labels=(), placed_labels=()):
        return AnnotationResult(annotated=[], negatives=[], boxes=0, seconds=0.0, unanswered=len(ids))

    async def never_refit():
        raise AssertionError("nothing was annotated: no refit")

    init_blackboard()
    async with ZenohDriver(cfg.robot, cfg.zenoh, sim.endpoint) as driver:
        learner = TfodLearner(save=store_saver(store), annotate=no_one_answers, refit=never_refit,
                              detector_version=lambda: 0, robot_pose=driver.base_pose)
        services = MissionServices(cfg=cfg, driver=driver, perception=Perception(KnowsNothing()), learner=learner)
        decorated = TfodOnFailure("find", HeadFind("HeadFind"))
        assert await run_leaf(decorated, services) == py_trees.common.Status.FAILURE
    images = store.pending()
    assert len(images) == len(cfg.find.head_poses)
    assert all(i["task"] == "find" and i["camera"] == "head" for i in images)
    assert (images[0]["height"], images[0]["width"]) == (cfg.robot.head_camera.height, cfg.robot.head_camera.width)
