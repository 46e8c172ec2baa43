"""`clickbot bench place-replay LOG...`: where Place releases over the bin, replayed from run logs.

GoToPlacement servos the bin under the gripper, then, unless the servo ended within
place.tolerance_px of the bin's centre, moves the rest open loop to where it takes that centre to
be (behaviours/place.py `rim_and_whole_views`, `hidden_centre`, `open_loop_reason`): the bin passes
behind the held object, or the servo ended on a box that shows only part of it, or over the inner
half of its box. This bench replays that decision with the current code on every placement of
simulated missions' run logs (.mcap) and scores where it would release against the bin's true
centre, beside where the mission released. Per placement it reads:

- the servo's bin boxes: the GoToPlacement detection records between its start and end (the
  tree's log lines); the record holds the boxes at or above detector.confidence, the ones the code
  trusts, not the tracker's weaker ones; the tracked box is the one nearest the last;
- each box's camera pose: forward kinematics of the logged joint states and odometry (exact in
  the simulator with sim.odom_drift 0, the default);
- whether the servo itself ended on a loss of the bin (its log line);
- the truth, which only this bench and the scorer read: the bin's centre, each placed object's
  fingertips at its last release less the scorer's `release_from_bin_m` (the median over the
  mission's objects; a bin that does not move, not the moving-bin variant).

The servo is not re-run: where the current code would have servoed differently (a weaker box it now
trusts), the replay still starts from the logged servo's end. The summaries leave out releases the
mission made more than NOT_THE_BIN_M from the bin (a box of something else taken for it: the
no-tfod ablation's); the rows keep them.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from app.bench import print_result
from app.run_log import LogError, read_log
from behaviours.close_at_depth import point_on_ray
from behaviours.place import drop_pixel, hidden_centre, open_loop_reason, rim_and_whole_views
from drivers import kinematics, wire
from models.servo import box_centre

OFF_M = 0.08            # a release this far from the bin's centre (its rim is 0.16 m from it) risks the rim
NOT_THE_BIN_M = 0.3     # a mission release this far from the bin was over something else (a wrong box)


def _stamp(header_stamp) -> float:
    return header_stamp.sec + header_stamp.nanosec * 1e-9


class MissionLog:
    """The parts of one run log the replay reads: robot state over time, Place's detection records,
    the tree's log lines (wall time) and the scorer's record."""

    def __init__(self, path: str | Path):
        wall, sim, joints, odom_t, odom = [], [], [], [], []
        self.detections, self.lines, self.scored = [], [], None
        for m in read_log(path):
            if m.topic == "/hsrb/joint_states":
                state = wire.decode_joint_state(m.data)
                wall.append(m.log_time * 1e-9)
                sim.append(state.stamp)
                joints.append(state.position)
            elif m.topic == "/hsrb/odom":
                odometry = wire.decode_odometry(m.data)
                odom_t.append(odometry.stamp)
                odom.append(odometry.pose)
            elif m.topic == "/clickbot/detections":
                d = m.decoded()
                if d.get("leaf") == "GoToPlacement":
                    self.detections.append(d)
            elif m.topic == "/rosout":
                d = m.decoded()
                self.lines.append((_stamp(d.stamp), d.msg))
            elif m.topic == "/clickbot/scored":
                self.scored = m.decoded()
        if not sim or not odom:
            raise LogError(f"{path}: no joint states or odometry")
        self.wall, self.sim, self.joints = np.asarray(wall), np.asarray(sim), joints
        self.odom_t, self.odom = np.asarray(odom_t), odom

    def sim_time(self, wall: float) -> float:
        """Robot time of a wall-clock stamp (a log line's), from the joint states' log times."""
        return float(self.sim[min(int(np.searchsorted(self.wall, wall)), len(self.sim) - 1)])

    def _state(self, t: float):
        i = min(int(np.searchsorted(self.sim, t)), len(self.sim) - 1)
        k = min(int(np.searchsorted(self.odom_t, t)), len(self.odom) - 1)
        return self.joints[i], self.odom[k]

    def camera_pose(self, t: float) -> np.ndarray:
        return kinematics.camera_pose(*self._state(t), "hand")

    def fingertips(self, t: float) -> np.ndarray:
        """Where the scorer's fingertips were (app/evaluation/scorer.py reads the same `kinematics.fingertips`)."""
        return kinematics.fingertips(*self._state(t))


def placements(log: MissionLog) -> list[dict]:
    """Each GoToPlacement that ended in a release: its robot-time span, the held label, whether it
    moved the rest open loop (and why, from its log line) and when Release began (it opens the
    gripper where GoToPlacement left it, then rises)."""
    out, held, cur = [], None, None
    for wall, msg in log.lines:
        if msg.startswith("Grasp: holding "):
            held = msg.split()[2]
        elif msg.endswith("GoToPlacement: INVALID -> RUNNING"):
            cur = {"start": log.sim_time(wall), "held": held, "how": None}
        elif cur is not None and "GoToPlacement: RUNNING -> " in msg:
            cur.update(end=log.sim_time(wall), ok=msg.endswith("SUCCESS"))
        elif cur is not None and msg.startswith("GoToPlacement: ") and "open loop" in msg:
            cur["how"] = msg.split(": ", 1)[1].split(",")[0]
        elif cur is not None and msg.endswith("Release: INVALID -> RUNNING") and cur.get("ok"):
            cur["release"] = log.sim_time(wall)       # lowered over the bin: Release opens where it stands
            out.append(cur)
            cur = None
        elif msg.startswith("Release: ") and "was lost on the way" in msg and out:
            out.pop()                                 # the fingers held nothing: no release to score
    return out


def bin_centre(log: MissionLog, episodes: list[dict]) -> tuple[np.ndarray, float] | None:
    """The bin's true centre (world) and the spread of its estimates (m): each scored object's
    fingertips at its last release less the scorer's offset of them from the bin."""
    estimates = []
    for label, rec in ((log.scored or {}).get("objects") or {}).items():
        offset = rec.get("release_from_bin_m")
        mine = [e for e in episodes if e["held"] == label]
        if offset is not None and mine:
            estimates.append(log.fingertips(mine[-1]["release"]) - np.asarray(offset, dtype=float))
    if not estimates:
        return None
    centre = np.median(estimates, axis=0)
    return centre, max(float(np.linalg.norm(e[:2] - centre[:2])) for e in estimates)


def servo_views(log: MissionLog, episode: dict, cfg) -> tuple[list, list[int], list[list]]:
    """GoToPlacement's `seen` (box, camera pose, image size) and `sure` (indices) as the log shows them,
    and the held object's boxes in each of those records."""
    cam, seen, held, last = cfg.robot.hand_camera, [], [], None
    for d in log.detections:
        if not episode["start"] <= d["stamp"] <= episode["end"]:
            continue
        bins = [x for x in d["detections"] if x["label"].startswith("bin")]
        if not bins:
            continue
        if last is None:
            b = max(bins, key=lambda x: (x["box"][2] - x["box"][0]) * (x["box"][3] - x["box"][1]))
        else:
            b = min(bins, key=lambda x: float(np.linalg.norm(box_centre(x["box"]) - last)))
        last = box_centre(b["box"])
        seen.append((tuple(b["box"]), log.camera_pose(d["stamp"]), (cam.height, cam.width)))
        held.append([x["box"] for x in d["detections"] if x["label"] == episode["held"]])
    return seen, list(range(len(seen))), held      # the record holds sure boxes only


def on_plane(pose: np.ndarray, pixel, depth_m: float, cam) -> np.ndarray:
    """World point of `pixel` seen from `pose`, `depth_m` ahead along the optical axis."""
    return pose[:3, :3] @ point_on_ray(pixel, depth_m, cam) + pose[:3, 3]


SERVO_REASONS = ("hidden under the held object", "ended on a weaker box")   # GoToPlacement's, from the servo itself


def replay(log: MissionLog, episode: dict, centre_true: np.ndarray, cfg) -> dict | None:
    """One placement: where the current code would release (the open-loop rest's centre, or where the
    servo ended) and where the mission released, as distances from the bin's centre (m, rim plane)."""
    cam = cfg.robot.hand_camera
    seen, sure, held = servo_views(log, episode, cfg)
    if len(seen) < 2:
        return None
    depth_guess, s_drop = drop_pixel(seen[0][1], cam)          # the first box's camera stands in for Find's
    held_boxes = [min(boxes, key=lambda b: float(np.linalg.norm(box_centre(b) - s_drop))) if boxes else None
                  for boxes in held]
    _, depth, whole = rim_and_whole_views(seen, sure, s_drop, depth_guess, cfg, held_boxes)
    pose_now = seen[-1][1]
    centre = hidden_centre(seen, sure, whole, s_drop, pose_now, depth, cam)
    servo_reason = next((r for r in SERVO_REASONS if (episode["how"] or "").endswith(r)), None)
    how = open_loop_reason(servo_reason, sure, whole, centre, s_drop, cfg.place.tolerance_px)
    replayed = on_plane(pose_now, centre if how is not None else s_drop, depth, cam)
    released = log.fingertips(episode["release"])
    return {"held": episode["held"], "mission_how": episode["how"], "replayed_how": how, "views": len(seen),
            "whole_views": len(whole),
            "replayed_off_m": round(float(np.linalg.norm(replayed[:2] - centre_true[:2])), 4),
            "mission_off_m": round(float(np.linalg.norm(released[:2] - centre_true[:2])), 4)}


def summary(offs: list[float]) -> dict:
    e = np.asarray(offs)
    if not len(e):
        return {"n": 0}
    return {"n": int(len(e)), "mean_m": round(float(e.mean()), 4), "median_m": round(float(np.median(e)), 4),
            "p90_m": round(float(np.percentile(e, 90)), 4), "max_m": round(float(e.max()), 4),
            f"over_{OFF_M:g}_m": int((e > OFF_M).sum())}


def main(args, cfg) -> int:
    rows, problems = [], []
    for path in args.logs:
        try:
            log = MissionLog(path)
        except (OSError, LogError, wire.MalformedMessage) as exc:
            print(f"clickbot bench place-replay: {path}: not a readable run log: {exc}", file=sys.stderr)
            return 2
        episodes = placements(log)
        truth = bin_centre(log, episodes)
        if truth is None:
            problems.append(f"{path}: no scored release to locate the bin by")
            continue
        centre, spread = truth
        for episode in episodes:
            row = replay(log, episode, centre, cfg)
            if row is None:
                problems.append(f"{path}: {episode['held']}: fewer than two bin boxes logged")
                continue
            rows.append({"log": str(path), **row, "bin_spread_m": round(spread, 4)})
        print(f"bench place-replay: {path}: {len(episodes)} placements", file=sys.stderr)
    if not rows:
        print(f"clickbot bench place-replay: no placement with a scored release in {', '.join(args.logs)}",
              file=sys.stderr)
        return 2
    over = [r for r in rows if r["mission_off_m"] <= NOT_THE_BIN_M]     # the others: the servo's target was no bin
    out = {"benchmark": "place-replay", "error": "distance from the bin's centre on the rim's plane (m)",
           "placements": len(rows), "over_the_bin": len(over), "problems": problems,
           "replayed": summary([r["replayed_off_m"] for r in over]),
           "mission": summary([r["mission_off_m"] for r in over]),
           "replayed_farther_by_2cm": sum(r["replayed_off_m"] > r["mission_off_m"] + 0.02 for r in over),
           "rows": rows}
    print_result(out, args.json)
    return 0
