"""Find on the real leaf lifecycle against a real zenoh robot process (the synthetic robot, and the
simulator where the base meets something).

Every sweep starts from the same kinematic pose: pose 0 drives the base back to where the mission
started (a placement can leave the base pressed against the bin, where the next servo stalls; when the
bin is in the straight way back, the base steps back from it first), and a detection there ends Find
with the target on the blackboard.
"""
import asyncio

import numpy as np
import py_trees
import pytest
from helpers import SMALL, SameBoxesLearner, ScriptedTask, sim_process, synthetic_robot, tick_until

from app.config import load_config
from behaviours import keys
from behaviours.blackboard import init_blackboard
from behaviours.find import Find, base_yaw, wrap_angle
from behaviours.mission_loop import MissionLoop
from behaviours.services import MissionServices, Perception
from behaviours.tfod import TfodOnFailure
from drivers.interface import BaseBlocked
from drivers.zenoh_driver import ZenohDriver
from models.detector import Detection


class OneObject:
    """A detector that sees one `cube` at the image centre."""

    classes = ["cube"]
    version = 1

    def predict(self, image, threshold=None):
        h, w = image.shape[:2]
        return [Detection((w / 2 - 10, h / 2 - 10, w / 2 + 10, h / 2 + 10), "cube", 0.99)]


class TwoTrials:
    """A detector that knows an earlier trial's `screwdriver` and sees one at the image centre (the nearest
    to s*), and this trial's `sugar_box` in the top-left corner."""

    classes = ["screwdriver", "sugar_box"]
    version = 1

    def predict(self, image, threshold=None):
        h, w = image.shape[:2]
        return [Detection((w / 2 - 10, h / 2 - 10, w / 2 + 10, h / 2 + 10), "screwdriver", 0.95),
                Detection((0, 0, 20, 20), "sugar_box", 0.9)]


async def run_find(driver, services, ticks=600) -> Find:
    find = Find()
    tree = py_trees.trees.BehaviourTree(find)
    tree.setup(services=services)
    for _ in range(ticks):
        tree.tick()
        if find.status != py_trees.common.Status.RUNNING:
            break
        await asyncio.sleep(0.05)
    return find


async def test_find_drives_the_base_back_to_the_first_position_then_finds_the_object():
    cfg = load_config(None, ["robot.frame_timeout_s=10"])
    with synthetic_robot() as endpoint:
        async with ZenohDriver(cfg.robot, cfg.zenoh, endpoint) as driver:
            mission_log = init_blackboard()
            services = MissionServices(cfg=cfg, driver=driver, perception=Perception(OneObject()), learner=None)
            services.extra["home_pose"] = np.asarray(driver.base_pose(), dtype=float)     # the mission's start
            home = services.extra["home_pose"][:2, 3].copy()
            await driver.move_base_relative(0.3, -0.2, 0.0)                                # e.g. placing moved it
            assert np.linalg.norm(driver.base_pose()[:2, 3] - home) > 0.25
            find = await run_find(driver, services)
            assert find.status == py_trees.common.Status.SUCCESS, find.error
            assert np.linalg.norm(driver.base_pose()[:2, 3] - home) < cfg.find.home_tolerance_m
            reader = py_trees.blackboard.Client(name="test", namespace=keys.NAMESPACE)
            reader.register_key(key=keys.TARGET, access=py_trees.common.Access.READ)
            assert reader.get(keys.TARGET).label == "cube"
            assert mission_log.task_seconds["Find"] == mission_log.robot_seconds > 0.3   # the drive home: Find's


async def test_find_looks_for_the_task_objects_only_when_it_is_given_them():
    """bench vosvs: a trial's mission knows the classes of the earlier trials; a food trial found an
    earlier trial's screwdriver three times (three updates). With find.targets it finds the sugar box."""
    found = {}
    for targets in ("[]", "[sugar_box]"):
        cfg = load_config(None, ["robot.frame_timeout_s=10", f"find.targets={targets}"])
        with synthetic_robot() as endpoint:
            async with ZenohDriver(cfg.robot, cfg.zenoh, endpoint) as driver:
                init_blackboard()
                services = MissionServices(cfg=cfg, driver=driver, perception=Perception(TwoTrials()), learner=None)
                services.extra["home_pose"] = np.asarray(driver.base_pose(), dtype=float)
                find = await run_find(driver, services)
                assert find.status == py_trees.common.Status.SUCCESS, find.error
                reader = py_trees.blackboard.Client(name="test", namespace=keys.NAMESPACE)
                reader.register_key(key=keys.TARGET, access=py_trees.common.Access.READ)
                found[targets] = reader.get(keys.TARGET).label
    assert found == {"[]": "screwdriver", "[sugar_box]": "sugar_box"}


async def test_an_arm_held_beside_a_support_reaches_the_find_pose_from_home():
    """bench vosvs seed 1, trial 2: after a Depth failure low over a support the arm stayed 0.07 rad off
    the find pose (held by what the base stood beside) and five Finds in a row timed out there. Here the
    pose cannot be reached while the base is away from home: Find drives home and tries again."""
    cfg = load_config(None, ["robot.frame_timeout_s=10"])
    with synthetic_robot() as endpoint:
        async with ZenohDriver(cfg.robot, cfg.zenoh, endpoint) as driver:
            init_blackboard()
            services = MissionServices(cfg=cfg, driver=driver, perception=Perception(OneObject()), learner=None)
            services.extra["home_pose"] = np.asarray(driver.base_pose(), dtype=float)
            home = services.extra["home_pose"][:2, 3].copy()
            reach, tries = driver.go_to_pose, []

            async def held_away_from_home(name, timeout=20.0):
                tries.append(float(np.linalg.norm(driver.base_pose()[:2, 3] - home)))
                if tries[-1] > cfg.find.home_tolerance_m:
                    raise TimeoutError(f"pose {name!r} (arm) not reached after 20 s; off by arm_roll_joint -0.070")
                await reach(name, timeout)
            driver.go_to_pose = held_away_from_home
            await driver.move_base_relative(0.3, -0.2, 0.0)
            find = await run_find(driver, services)
            assert find.status == py_trees.common.Status.SUCCESS, find.error
            assert len(tries) == 2 and tries[0] > 0.25 and tries[1] < cfg.find.home_tolerance_m, tries


async def test_weak_detections_reach_the_tracker_that_asked_but_not_the_monitor():
    """A tracker asks for boxes down to 0.5; the monitor, recorder and Place read `latest`, which
    keeps the detector's 0.9 cut."""
    class Scored:
        classes, version = ["cube"], 1

        def predict(self, image, threshold=None):
            dets = [Detection((0, 0, 10, 10), "cube", 0.95), Detection((20, 20, 30, 30), "cube", 0.6)]
            return [d for d in dets if d.score >= (0.9 if threshold is None else threshold)]

    class FakeFrame:
        image = np.zeros((48, 64, 3), np.uint8)

    perception = Perception(Scored(), confidence=0.9)
    assert [d.score for d in await perception.detect(FakeFrame(), ["cube"], min_score=0.5)] == [0.95, 0.6]
    assert [d.score for d in perception.latest[1]] == [0.95]
    assert [d.score for d in await perception.detect(FakeFrame(), ["cube"])] == [0.95]


async def test_a_bin_in_the_straight_way_back_is_stepped_back_from_and_the_base_gets_home():
    """The base beside the bin it placed into, as in a clutter mission (the empty scene's bin, 0.32 m
    square 0.8 m ahead; the base, 0.215 m in radius, 7 mm off the bin's corner, as seen from the corner
    0.18 m back and 0.13 m to the right), the mission's start 0.8 m to its left: the straight way back
    runs into the corner; Find steps back and gets home."""
    with sim_process(scene="empty", mode="lockstep", overrides=SMALL) as proc:
        cfg = proc.cfg
        async with ZenohDriver(cfg.robot, cfg.zenoh, proc.endpoint) as driver:
            init_blackboard()
            services = MissionServices(cfg=cfg, driver=driver, perception=Perception(OneObject()), learner=None)
            await driver.move_base_relative(0.46, -0.29, 0.0)            # placed: beside the bin's corner
            start = np.asarray(driver.base_pose(), dtype=float)
            services.extra["home_pose"] = start @ np.array([[1, 0, 0, 0], [0, 1, 0, 0.8], [0, 0, 1, 0], [0, 0, 0, 1.0]])
            with pytest.raises(BaseBlocked):                              # the bin is in the straight way
                await driver.move_base_relative(0.0, 0.8, 0.0)
            find = await run_find(driver, services)
            assert find.status == py_trees.common.Status.SUCCESS, find.error
            home = services.extra["home_pose"][:2, 3]
            assert np.linalg.norm(driver.base_pose()[:2, 3] - home) < cfg.find.home_tolerance_m

            services.cfg = cfg.model_copy(update={"find": cfg.find.model_copy(update={"home_back_off_m": 0.0})})
            await driver.move_base_relative(-0.2, -0.8, 0.0)              # beside the bin again, the way it went
            await driver.move_base_relative(0.2, 0.0, 0.0)
            find = await run_find(driver, services)                       # without stepping back: stuck
            assert find.status == py_trees.common.Status.FAILURE and isinstance(find.error, BaseBlocked), find.error


class HiddenFromHome:
    """A detector that knows a `marker` and sees it only from left of the mission's start (from the
    start it lies behind a cube: clutter seed 60's marker, pushed 3 cm, was never in view again)."""

    classes = ["marker"]
    version = 1

    def __init__(self, driver, home_xy):
        self.driver, self.home_xy = driver, home_xy

    def predict(self, image, threshold=None):
        h, w = image.shape[:2]
        left = float(self.driver.base_pose()[1, 3] - self.home_xy[1])
        return [Detection((w / 2 - 10, h / 2 - 10, w / 2 + 10, h / 2 + 10), "marker", 0.99)] if left > 0.3 else []


async def tidy_up_a_hidden_marker(vantages: int):
    """Find (hand sweep) then a pick that always succeeds, under the mission loop, until the scene is
    clear; (the skipped labels, the vantage Find ended at, the base's last offset from the start)."""
    cfg = load_config(None, ["robot.frame_timeout_s=10", "find.n_poses=2"])
    init_blackboard()
    with synthetic_robot() as endpoint:
        async with ZenohDriver(cfg.robot, cfg.zenoh, endpoint) as driver:
            home = np.asarray(driver.base_pose(), dtype=float)
            hidden = Perception(HiddenFromHome(driver, home[:2, 3]))
            services = MissionServices(cfg=cfg, driver=driver, perception=hidden,
                                       learner=SameBoxesLearner([]))     # the person: nothing new to box
            services.extra["home_pose"] = home
            root = MissionLoop(py_trees.composites.Sequence("Pass", memory=True, children=[
                TfodOnFailure("find", Find()), ScriptedTask("Pick", "grasp", fail_times=0)]), vantages=vantages)
            tree = py_trees.trees.BehaviourTree(root)
            tree.setup(services=services)
            await tick_until(tree, lambda: root.status == py_trees.common.Status.SUCCESS, timeout=120.0, period=0.05)
            storage = py_trees.blackboard.Blackboard.storage
            offset = (np.linalg.inv(home) @ np.asarray(driver.base_pose(), dtype=float))[:2, 3]
            skipped, vantage = (storage[f"{keys.NAMESPACE}/{key}"] for key in (keys.SKIP_LABELS, keys.VANTAGE))
            return skipped, vantage, offset


async def test_an_object_not_seen_from_the_start_is_found_from_the_next_vantage():
    """The scene clear from the start but for the learned marker: Find sweeps from find.vantages_m's
    first place (0.45 m left), finds and tidies it, and the mission ends there (nothing wanted is left,
    so the second vantage is not visited). Without vantages the mission ends with the marker out."""
    cfg = load_config()
    skipped, vantage, offset = await tidy_up_a_hidden_marker(vantages=len(cfg.find.vantages_m))
    assert skipped == {"marker": "done"} and vantage == 1
    assert np.allclose(offset, cfg.find.vantages_m[0], atol=cfg.find.home_tolerance_m), offset
    skipped, vantage, offset = await tidy_up_a_hidden_marker(vantages=0)
    assert skipped == {} and vantage == 0 and np.linalg.norm(offset) < cfg.find.home_tolerance_m


def placement_find(cfg, driver, detector):
    """A placement Find (variant bin) over `detector`, set up in a tree from the robot's pose now: (find, tree)."""
    init_blackboard()
    services = MissionServices(cfg=cfg, driver=driver, perception=Perception(detector), learner=None)
    services.extra["home_pose"] = np.asarray(driver.base_pose(), dtype=float)
    find = Find("FindPlacement", placement=True, variant="bin")
    tree = py_trees.trees.BehaviourTree(find)
    tree.setup(services=services)
    return find, tree


class BinAtHeading:
    """A detector that knows a `bin` and sees it only with the base turned `steps` sweep steps from the
    mission's first heading (within half a step); it counts the images it is given (one per pose Find visits)."""

    classes = ["bin"]
    version = 1

    def __init__(self, driver, step_rad: float, steps: int):
        self.driver, self.step_rad, self.steps, self.images = driver, step_rad, steps, 0
        self.home_yaw = base_yaw(driver.base_pose())

    def predict(self, image, threshold=None):
        self.images += 1
        h, w = image.shape[:2]
        off = wrap_angle(base_yaw(self.driver.base_pose()) - self.home_yaw - self.steps * self.step_rad)
        seen = abs(off) < self.step_rad / 2
        bin_size = (w / 2 - 60, h / 2 - 50, w / 2 + 60, h / 2 + 50)   # 0.46 m on the floor: place.min_bin_size_m
        return [Detection(bin_size, "bin", 0.99)] if seen else []


async def test_the_placement_sweep_looks_first_where_it_found_the_bin_and_still_finds_a_moved_one():
    """The first placement sweep finds the bin at pose 5 after poses 0-4; the next one looks there first
    (one image). The bin moved to pose 2: the sweep after looks at pose 5, then 0, 1, 2, and finds it."""
    cfg = load_config(None, ["robot.frame_timeout_s=10"])
    with synthetic_robot() as endpoint:
        async with ZenohDriver(cfg.robot, cfg.zenoh, endpoint) as driver:
            detector = BinAtHeading(driver, cfg.find.yaw_step_rad, steps=5)
            find, tree = placement_find(cfg, driver, detector)
            images, ended = [], (py_trees.common.Status.SUCCESS, py_trees.common.Status.FAILURE)
            for steps in (5, 5, 2):
                detector.steps, detector.images = steps, 0
                find.stop(py_trees.common.Status.INVALID)
                await tick_until(tree, lambda: find.status in ended, timeout=60.0)
                assert find.status == py_trees.common.Status.SUCCESS, find.error
                images.append(detector.images)
            assert images == [6, 1, 4]
            assert find.found_at == [2, 5]


REAL_BIN_IN_THE_CORNER = (501, 394, 640, 480)
FALSE_BINS = {"seed 77": (447, 206, 468, 232),      # a 26 px object: 0.10 m on the floor
              "seed 92": (440, 220, 496, 258)}      # the wood block: 0.21 m


class FalseBinNearTheCentre:
    """A detector that boxes a `bin` at 1.00 on an object near the image centre and the real bin, cut by the
    image's corner, at 0.93 (0.53 m on the floor): clutter seeds 77's and 92's placement sweeps, in their
    640 x 480 pixels."""

    classes = ["bin"]
    version = 1

    def __init__(self, false_box):
        self.false_box = false_box

    def predict(self, image, threshold=None):
        return [Detection(self.false_box, "bin", 1.0), Detection(REAL_BIN_IN_THE_CORNER, "bin", 0.93)]


@pytest.mark.parametrize("seed, check, takes", [("seed 77", "default", "real"), ("seed 92", "default", "real"),
                                                ("seed 77", "off", "false")])
async def test_the_placement_find_takes_no_bin_box_too_small_to_be_a_bin(seed, check, takes):
    """Seed 77's soup can was released on the floor, seed 92's on the wood block: the placement Find took
    the false bin nearer s*. With place.min_bin_size_m at its default it takes the real one; with the
    check off, the false one."""
    overrides = ["robot.frame_timeout_s=10"] + (["place.min_bin_size_m=0"] if check == "off" else [])
    cfg = load_config(None, overrides)
    with synthetic_robot() as endpoint:
        async with ZenohDriver(cfg.robot, cfg.zenoh, endpoint) as driver:
            find, tree = placement_find(cfg, driver, FalseBinNearTheCentre(FALSE_BINS[seed]))
            await tick_until(tree, lambda: find.status == py_trees.common.Status.SUCCESS, timeout=60.0)
            reader = py_trees.blackboard.Client(name="test", namespace=keys.NAMESPACE)
            reader.register_key(key=keys.PLACEMENT, access=py_trees.common.Access.READ)
            assert reader.get(keys.PLACEMENT).box == (REAL_BIN_IN_THE_CORNER if takes == "real" else FALSE_BINS[seed])
