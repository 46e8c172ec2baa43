"""Find on the real leaf lifecycle against a real zenoh robot process (the synthetic robot).

Every sweep starts from the same kinematic pose: pose 0 drives the base back to where the mission
started (a placement can leave the base pressed against the bin, where the next servo stalls), and
a detection there ends Find with the target on the blackboard.
"""
import asyncio

import numpy as np
import py_trees
from helpers import synthetic_robot

from app.config import load_config
from behaviours import keys
from behaviours.blackboard import init_blackboard
from behaviours.find import Find
from behaviours.services import MissionServices, Perception
from drivers.zenoh_driver import ZenohDriver
from models.detector import Detection


class OneObject:
    """A detector that sees one `cube` at the image centre."""

    classes = ["cube"]
    version = 1

    def predict(self, image, threshold=None):
        h, w = image.shape[:2]
        return [Detection((w / 2 - 10, h / 2 - 10, w / 2 + 10, h / 2 + 10), "cube", 0.99)]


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
            find = Find()
            tree = py_trees.trees.BehaviourTree(find)
            tree.setup(services=services)
            for _ in range(600):
                tree.tick()
                if find.status != py_trees.common.Status.RUNNING:
                    break
                await asyncio.sleep(0.05)
            assert find.status == py_trees.common.Status.SUCCESS, find.error
            assert np.linalg.norm(driver.base_pose()[:2, 3] - home) < cfg.find.home_tolerance_m
            reader = py_trees.blackboard.Client(name="test", namespace=keys.NAMESPACE)
            reader.register_key(key=keys.TARGET, access=py_trees.common.Access.READ)
            assert reader.get(keys.TARGET).label == "cube"
            assert mission_log.task_seconds["Find"] == mission_log.robot_seconds > 0.3   # the drive home: Find's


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
