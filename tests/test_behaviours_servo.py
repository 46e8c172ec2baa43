"""Servo's loop on a lost target (behaviours/servo.py): a small target the detector loses as the
camera centres it is approached along the optical axis, where it grows back into view; holding
still (the paper's rule, and what Servo did) waits out the same view until failure F."""

import numpy as np
import py_trees
from py_trees.common import Status

from app.config import load_config
from behaviours import keys
from behaviours.blackboard import init_blackboard
from behaviours.services import MissionServices, Perception
from behaviours.servo import approach_lost

CAM = load_config().robot.hand_camera


class VanishingBlock:
    """A 5 cm block on the floor, its box projected from the frame's camera pose; the detector loses
    it near the image centre while its box is under `seen_from_px` (a small thing against its
    neighbours, like the domino on its end in front of the bin)."""

    classes = ["domino"]
    version = 1

    def __init__(self, centre_xy, seen_from_px: float = 18.0, lost_within_px: float = 40.0):
        from helpers import cuboid_corners

        self.corners = cuboid_corners(centre_xy, 0.025, 0.05)
        self.seen_from_px, self.lost_within_px = seen_from_px, lost_within_px

    def predict_frame(self, frame):
        from helpers import projected_box

        from models.detector import Detection
        from models.servo import box_centre, box_size_px

        box = projected_box(self.corners, frame.camera_pose, CAM)
        near_centre = np.linalg.norm(box_centre(box) - np.array([CAM.cx, CAM.cy])) < self.lost_within_px
        if near_centre and box_size_px(box) < self.seen_from_px:
            return []
        return [Detection(box, "domino", 0.99)]


async def servo_on_vanishing_block(overrides=()):
    """Servo toward a VanishingBlock 0.2 m beside the point below the find pose's camera; returns the
    leaf, the start and end camera poses and the last box the detector gave."""
    from helpers import run_leaf, synthetic_robot

    from behaviours.servo import Servo
    from behaviours.target import Target
    from drivers.zenoh_driver import ZenohDriver

    cfg = load_config(None, ["robot.frame_timeout_s=10", *overrides])
    with synthetic_robot(rate=10, width=CAM.width, height=CAM.height) as endpoint:
        async with ZenohDriver(cfg.robot, cfg.zenoh, endpoint) as driver:
            await driver.go_to_pose("find_floor")
            start = np.asarray(driver.camera_pose("hand"))
            detector = VanishingBlock(start[:2, 3] + np.array([0.2, 0.1]))
            seen = []
            perception = Perception(detector)
            perception.observers.append(lambda frame, dets: seen.extend(d.box for d in dets))
            init_blackboard()
            bb = py_trees.blackboard.Client(name="test", namespace=keys.NAMESPACE)
            for key in (keys.LPLUS, keys.TARGET):
                bb.register_key(key=key, access=py_trees.common.Access.WRITE)
            lplus = np.zeros((6, 2))
            lplus[0, 0] = lplus[1, 1] = -(start[2, 3] - 0.05) / CAM.fx    # what LearnServo learns (optical frame)
            bb.set(keys.LPLUS, lplus)
            frame = await driver.latest_frame("hand", timeout=10)
            first = detector.predict_frame(frame)[0]
            bb.set(keys.TARGET, Target("domino", first.box, first.score, frame.stamp, np.asarray(frame.camera_pose)))
            leaf = Servo("Servo")
            await run_leaf(leaf, MissionServices(cfg=cfg, driver=driver, perception=perception, learner=None))
            return leaf, start, np.asarray(driver.camera_pose("hand")), seen[-1]


async def test_servo_approaches_a_small_target_it_lost_and_centres_it():
    from models.servo import box_centre

    leaf, start, end, last_box = await servo_on_vanishing_block()
    assert leaf.status == Status.SUCCESS, (leaf.failure, leaf.error)
    came = start[2, 3] - end[2, 3]                                        # the optical axis points down
    assert 0.05 < came <= load_config().servo.lost_approach_m + 0.05
    assert np.linalg.norm(box_centre(last_box) - np.array(load_config().servo.s_star)) < 10.0


async def test_holding_still_on_the_lost_target_fails_on_the_same_view():
    leaf, start, end, _ = await servo_on_vanishing_block(["servo.lost_small_px=0"])
    assert leaf.status == Status.FAILURE and leaf.failure is not None
    assert "not detected for 20 consecutive steps" in leaf.failure.reason
    assert abs(start[2, 3] - end[2, 3]) < 0.01                            # it never came nearer


def test_only_a_small_lost_target_is_approached_and_not_past_the_limits():
    from helpers import looking_down

    servo = load_config().servo
    small, big = (100, 100, 112, 110), (100, 100, 160, 150)
    high, low = looking_down(0.8), looking_down(0.3)
    assert approach_lost(small, 0.0, high, servo)
    assert not approach_lost(big, 0.0, high, servo)                       # a big target: hold still
    assert not approach_lost(small, servo.lost_approach_m, high, servo)   # come far enough
    assert not approach_lost(small, 0.0, low, servo)                      # the floor is near
    assert not approach_lost(None, 0.0, high, servo)
