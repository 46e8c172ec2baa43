"""The simulated HSR body: its controllers (omni base, arm/head trajectories, force-limited gripper).

Joints are driven like the HSR's controllers: every physics step a target position per joint is
advanced (by a streamed velocity, or along a position trajectory, within the joint's velocity
and position limits) and held by a stiff position servo. The omni base is three virtual joints
(x, y, yaw) under the same servo, so it moves as commanded in its own frame. The two fingers are
coupled by a gear constraint (one motor, as on the HSR) and either servo to an opening or close
with a force limit until they stop on an object.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pybullet as pb

from drivers import kinematics as kin

GRIPPER_POSITION_FORCE_N = 30.0
GRIPPER_CLOSE_SPEED = 0.08        # m/s per finger while force-grasping
MAX_GRASP_FORCE_N = 100.0
BASE_LEAD = (0.02, 0.02, 0.05)    # m, m, rad: how far the base's servo target may lead the base itself


@dataclass
class Trajectory:
    """Linear segments through (absolute time, position) knots for one joint."""

    knots: list[tuple[float, float]]

    def at(self, t: float) -> float:
        ks = self.knots
        if t <= ks[0][0]:
            return ks[0][1]
        for (t0, q0), (t1, q1) in zip(ks, ks[1:]):
            if t <= t1:
                return q0 + (q1 - q0) * (t - t0) / max(t1 - t0, 1e-9)
        return ks[-1][1]


@dataclass
class JointControl:
    """Per-joint command state: a streamed velocity or a trajectory; `target` is servoed."""

    target: float
    lower: float
    upper: float
    vmax: float
    velocity: float = 0.0
    trajectory: Trajectory | None = None
    streaming: bool = False

    def advance(self, t: float, dt: float) -> float:
        if self.trajectory is not None:
            goal = self.trajectory.at(t)
            step = float(np.clip(goal - self.target, -self.vmax * dt, self.vmax * dt))
            v = step / dt
        else:
            v = float(np.clip(self.velocity, -self.vmax, self.vmax))
        new = float(np.clip(self.target + v * dt, self.lower, self.upper))
        rate = (new - self.target) / dt
        self.target = new
        return rate


@dataclass
class GripperControl:
    mode: str = "position"              # position | force
    opening_target: float = kin.MAX_OPENING_M
    force_n: float = 0.0


@dataclass
class RobotState:
    positions: dict[str, float] = field(default_factory=dict)      # reported joints (hand_motor_joint in rad)
    velocities: dict[str, float] = field(default_factory=dict)
    efforts: dict[str, float] = field(default_factory=dict)
    base: tuple[float, float, float] = (0.0, 0.0, 0.0)            # x, y, yaw in the world
    base_twist: np.ndarray = field(default_factory=lambda: np.zeros(6))   # base frame
    opening_m: float = 0.0


class SimRobot:
    """The HSR-like robot in a pybullet world, loaded from kinematics.urdf()."""

    def __init__(self, cid: int, urdf_path: str, pose: str = "find_floor"):
        self.cid = cid
        self.body = pb.loadURDF(urdf_path, useFixedBase=True, physicsClientId=cid,
                                flags=pb.URDF_USE_INERTIA_FROM_FILE)
        n = pb.getNumJoints(self.body, physicsClientId=cid)
        info = [pb.getJointInfo(self.body, i, physicsClientId=cid) for i in range(n)]
        self.joint_index = {i[1].decode(): i[0] for i in info}
        self.link_index = {i[12].decode(): i[0] for i in info}
        self.finger_links = (self.link_index["hand_l_finger_link"], self.link_index["hand_r_finger_link"])
        self.palm_link = self.link_index["hand_palm_link"]
        # no damping or motors except ours
        for j in range(n):
            pb.setJointMotorControl2(self.body, j, pb.VELOCITY_CONTROL, force=0.0, physicsClientId=cid)
            pb.changeDynamics(self.body, j, linearDamping=0.0, angularDamping=0.0, physicsClientId=cid)
        for link in self.finger_links:
            pb.changeDynamics(self.body, link, lateralFriction=1.5, spinningFriction=0.02, rollingFriction=0.001,
                              frictionAnchor=1, physicsClientId=cid)
        gear = pb.createConstraint(self.body, self.finger_links[0], self.body, self.finger_links[1], pb.JOINT_GEAR,
                                   [0, 1, 0], [0, 0, 0], [0, 0, 0], physicsClientId=cid)
        pb.changeConstraint(gear, gearRatio=-1, erp=0.2, maxForce=200, physicsClientId=cid)
        self.controls: dict[str, JointControl] = {}
        start = kin.pose_joints(pose)
        for name, vmax in zip(kin.VIRTUAL_BASE_JOINTS, (kin.BASE_LIMITS.linear_m_s, kin.BASE_LIMITS.linear_m_s,
                                                        kin.BASE_LIMITS.angular_rad_s)):
            self.controls[name] = JointControl(0.0, -1e4, 1e4, vmax)
        for name in kin.ARM_JOINTS + kin.HEAD_JOINTS:
            lo, hi = kin.joint_limits(name)
            self.controls[name] = JointControl(start[name], lo, hi, kin.velocity_limit(name))
        self.base_velocity = np.zeros(3)         # vx, vy, wz in the base frame
        self.gripper = GripperControl()
        for name, c in self.controls.items():
            pb.resetJointState(self.body, self.joint_index[name], c.target, physicsClientId=cid)
        pb.resetJointState(self.body, self.joint_index["torso_lift_joint"], 0.5 * start["arm_lift_joint"],
                           physicsClientId=cid)
        for f in kin.FINGER_JOINTS:
            pb.resetJointState(self.body, self.joint_index[f], kin.MAX_OPENING_M / 2, physicsClientId=cid)
        self._servo_ids = [self.joint_index[n] for n in self.controls] + [self.joint_index["torso_lift_joint"]]
        self._forces = [1e4 if n in kin.VIRTUAL_BASE_JOINTS else kin.JOINT_BY_NAME[n].effort * 5
                        for n in self.controls] + [1e4]

    # -- commands --------------------------------------------------------------------------
    def set_base_velocity(self, vx: float, vy: float, wz: float) -> None:
        lin = math.hypot(vx, vy)
        scale = min(1.0, kin.BASE_LIMITS.linear_m_s / lin) if lin > 0 else 1.0
        wmax = kin.BASE_LIMITS.angular_rad_s
        self.base_velocity = np.array([vx * scale, vy * scale, float(np.clip(wz, -wmax, wmax))])

    def set_joint_velocities(self, velocities: dict[str, float]) -> None:
        for name, v in velocities.items():
            c = self.controls[name]
            c.trajectory, c.velocity, c.streaming = None, float(v), True

    def set_joint_trajectory(self, t_now: float, names: list[str], knots: list[tuple[float, list[float]]]) -> None:
        """knots: (time_from_start, positions) for `names`, starting from where the joints are."""
        for i, name in enumerate(names):
            c = self.controls[name]
            pts = [(t_now, c.target)] + [(t_now + max(tfs, 0.0), float(np.clip(q[i], c.lower, c.upper)))
                                         for tfs, q in knots]
            pts.sort(key=lambda k: k[0])
            c.trajectory, c.velocity, c.streaming = Trajectory(pts), 0.0, False

    def stop_streaming(self, names) -> bool:
        """Safety stop: zero streamed velocities of `names`; True if anything was moving."""
        moved = False
        for name in names:
            c = self.controls[name]
            if c.streaming and c.velocity != 0.0:
                moved = True
            if c.streaming:
                c.velocity = 0.0
        return moved

    def set_gripper_opening(self, opening_m: float) -> None:
        self.gripper = GripperControl("position", float(np.clip(opening_m, 0.0, kin.MAX_OPENING_M)), 0.0)

    def grasp(self, force_n: float) -> None:
        self.gripper = GripperControl("force", 0.0, float(min(force_n, MAX_GRASP_FORCE_N)))

    # -- physics ---------------------------------------------------------------------------
    def apply(self, t: float, dt: float) -> None:
        """Advance every joint's target by one step and command the servos."""
        yaw = self.controls["base_yaw_joint"].target
        vx, vy, wz = self.base_velocity
        world = (math.cos(yaw) * vx - math.sin(yaw) * vy, math.sin(yaw) * vx + math.cos(yaw) * vy, wz)
        for name, v in zip(kin.VIRTUAL_BASE_JOINTS, world):
            c = self.controls[name]
            c.velocity, c.trajectory = v, None
        rates = [c.advance(t, dt) for c in self.controls.values()]
        self._limit_base_lead()
        targets = [c.target for c in self.controls.values()]
        lift = self.controls["arm_lift_joint"]
        targets.append(0.5 * lift.target)
        rates.append(0.5 * rates[list(self.controls).index("arm_lift_joint")])
        pb.setJointMotorControlArray(self.body, self._servo_ids, pb.POSITION_CONTROL, targetPositions=targets,
                                     targetVelocities=rates, forces=self._forces,
                                     positionGains=[0.6] * len(targets), velocityGains=[1.0] * len(targets),
                                     physicsClientId=self.cid)
        fingers = [self.joint_index[f] for f in kin.FINGER_JOINTS]
        if self.gripper.mode == "force":
            pb.setJointMotorControlArray(self.body, fingers, pb.VELOCITY_CONTROL,
                                         targetVelocities=[-GRIPPER_CLOSE_SPEED] * 2,
                                         forces=[self.gripper.force_n] * 2, physicsClientId=self.cid)
        else:
            half = self.gripper.opening_target / 2
            for j in fingers:
                pb.setJointMotorControl2(self.body, j, pb.POSITION_CONTROL, targetPosition=half,
                                         force=GRIPPER_POSITION_FORCE_N, maxVelocity=0.15, positionGain=0.5,
                                         physicsClientId=self.cid)

    def _limit_base_lead(self) -> None:
        """A blocked base does not wind up: its target stays within BASE_LEAD of where it is.

        Why: the base is velocity-commanded like the HSR's, but the sim integrates those velocities
        into a servo target. Pressed against a static bin, the target ran on 0.26 m past the base, and
        a later command away from the bin first had to wind that back: the base stood still, pressed
        into the bin, and a mission's drive home timed out on every retry. A real base stalls while
        blocked and moves off as soon as the command turns."""
        names = kin.VIRTUAL_BASE_JOINTS
        states = pb.getJointStates(self.body, [self.joint_index[n] for n in names], physicsClientId=self.cid)
        for name, (q, *_), lead in zip(names, states, BASE_LEAD):
            c = self.controls[name]
            c.target = float(np.clip(c.target, q - lead, q + lead))

    def state(self) -> RobotState:
        names = list(kin.VIRTUAL_BASE_JOINTS) + list(kin.ARM_JOINTS + kin.HEAD_JOINTS) + list(kin.FINGER_JOINTS)
        js = pb.getJointStates(self.body, [self.joint_index[n] for n in names], physicsClientId=self.cid)
        q = {n: s[0] for n, s in zip(names, js)}
        v = {n: s[1] for n, s in zip(names, js)}
        e = {n: s[3] for n, s in zip(names, js)}
        st = RobotState()
        for n in kin.ARM_JOINTS + kin.HEAD_JOINTS:
            st.positions[n], st.velocities[n], st.efforts[n] = q[n], v[n], e[n]
        opening = max(0.0, q["hand_l_finger_joint"] + q["hand_r_finger_joint"])
        st.opening_m = opening
        st.positions["hand_motor_joint"] = kin.hand_motor_position(opening)
        st.velocities["hand_motor_joint"] = (v["hand_l_finger_joint"] + v["hand_r_finger_joint"]) \
            * kin.HAND_MOTOR_OPEN_RAD / kin.MAX_OPENING_M
        st.efforts["hand_motor_joint"] = self.gripper.force_n if self.gripper.mode == "force" else 0.0
        x, y, yaw = (q[n] for n in kin.VIRTUAL_BASE_JOINTS)
        st.base = (x, y, yaw)
        vxw, vyw, wz = (v[n] for n in kin.VIRTUAL_BASE_JOINTS)
        c, s = math.cos(yaw), math.sin(yaw)
        st.base_twist = np.array([c * vxw + s * vyw, -s * vxw + c * vyw, 0.0, 0.0, 0.0, wz])
        return st

    def link_pose(self, link: str) -> np.ndarray:
        s = pb.getLinkState(self.body, self.link_index[link], computeForwardKinematics=True, physicsClientId=self.cid)
        t = np.eye(4)
        t[:3, :3] = np.array(pb.getMatrixFromQuaternion(s[5])).reshape(3, 3)
        t[:3, 3] = s[4]
        return t
