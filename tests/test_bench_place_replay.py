"""`clickbot bench place-replay`: a placement written to a run log as a mission writes it, replayed.

The log holds what a simulated mission's log holds: joint states and odometry (the arm at the find
pose, the base driving toward a bin), GoToPlacement's detection records of the bin, the tree's log
lines, the gripper opening over the bin and the scorer's release offset. The servo is scripted to
stop over the inner half of the bin's box, 8 cm short of its centre, which is where the mission
released; the replay must find that offset in the log and put the release at the bin's centre.
"""
import logging
import time

import numpy as np
import pytest
from helpers import cuboid_corners, projected_box

from app.bench.place_replay import MissionLog, bin_centre, placements, replay
from app.config import load_config
from app.run_log import RunLog, ros_log
from drivers import kinematics, wire

BIN_XY, RIM_Z = np.array([1.0, -0.35]), 0.14


def line(run_log: RunLog, message: str) -> None:
    """A log line on /rosout, stamped now, as the mission's logging handler puts it."""
    record = logging.LogRecord("app.runner", logging.INFO, "", 0, message, None, None)
    run_log.offer("/rosout", lambda: ros_log(record, message))
    time.sleep(0.002)


def state(run_log: RunLog, t: float, base_xy, opening_rad: float) -> np.ndarray:
    """Joint states and odometry at robot time t; the hand camera's pose."""
    q = {**kinematics.pose_joints("find_floor"), "hand_motor_joint": opening_rad}
    base = kinematics.base_pose_matrix(float(base_xy[0]), float(base_xy[1]), 0.0)
    run_log.wire("joint_states", wire.encode_joint_state(t, q))
    run_log.wire("odom", wire.encode_odometry(t, base))
    time.sleep(0.002)
    return kinematics.camera_pose(q, base, "hand")


def write_placement(path, cfg) -> float:
    """The log of one placement; returns how far from the bin's centre the fingertips opened (m)."""
    cam = cfg.robot.hand_camera
    corners = cuboid_corners(BIN_XY, 0.16, RIM_Z)
    run_log = RunLog(path, cfg.robot.topics)
    held_rad, t = 0.3, 0.0
    start = np.zeros(2)
    # where the base stands with the gripper 8 cm short of the bin's centre along x
    q = kinematics.pose_joints("find_floor")
    tips0 = kinematics.link_pose("hand_palm_link", q, kinematics.base_pose_matrix(0.0, 0.0, 0.0))
    tips0 = tips0[:3, 3] + tips0[:3, 2] * kinematics.FINGER_LENGTH
    end = BIN_XY - tips0[:2] - np.array([0.08, 0.0])
    state(run_log, t, start, held_rad)
    line(run_log, "Grasp: holding soup_can (opening 66 mm)")
    line(run_log, "[tick 10] GoToPlacement: INVALID -> RUNNING")
    for k in range(40):
        t += 0.1
        pose = state(run_log, t, start + (end - start) * k / 39, held_rad)
        x1, y1, x2, y2 = projected_box(corners, pose, cam)
        if k == 3:                                   # one box merged with something beside the bin
            x2 += (x2 - x1) / 3
        run_log.record("/clickbot/detections", {"stamp": t, "camera": "hand", "leaf": "GoToPlacement",
                                                "task": "place", "target": "bin",
                                                "detections": [{"label": "bin", "score": 0.99,
                                                                "box": [x1, y1, x2, y2]}]})
        time.sleep(0.002)
    line(run_log, "[tick 60] GoToPlacement: RUNNING -> SUCCESS")
    line(run_log, "[tick 61] Release: INVALID -> RUNNING")
    for k in range(5):                               # the gripper opens over the bin
        t += 0.1
        state(run_log, t, end, held_rad + 0.2 * k)
    tips = kinematics.link_pose("hand_palm_link", {**q, "hand_motor_joint": held_rad},
                                kinematics.base_pose_matrix(float(end[0]), float(end[1]), 0.0))
    tips = tips[:3, 3] + tips[:3, 2] * kinematics.FINGER_LENGTH
    offset = tips - np.array([BIN_XY[0], BIN_XY[1], 0.0])
    run_log.record("/clickbot/scored", {"objects": {"soup_can": {"release_from_bin_m": offset.tolist()}}})
    run_log.close()
    return float(np.linalg.norm(offset[:2]))


def test_a_servo_that_stopped_over_the_bins_inner_half_is_replayed_to_its_centre(tmp_path):
    cfg = load_config()
    off = write_placement(tmp_path / "report.mcap", cfg)
    assert off == pytest.approx(0.08, abs=1e-6)
    log = MissionLog(tmp_path / "report.mcap")
    episodes = placements(log)
    assert [e["held"] for e in episodes] == ["soup_can"] and episodes[0]["how"] is None
    centre, spread = bin_centre(log, episodes)
    assert np.allclose(centre[:2], BIN_XY, atol=1e-3) and spread < 1e-3
    row = replay(log, episodes[0], centre, cfg)
    assert row["mission_off_m"] == pytest.approx(0.08, abs=0.005)     # where the log says it opened
    assert row["replayed_how"].startswith("ended ") and row["replayed_how"].endswith("from its rim's centre")
    assert row["replayed_off_m"] < 0.02, row                          # the rest moved to the bin's centre
