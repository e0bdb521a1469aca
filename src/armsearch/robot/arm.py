"""The simulated Franka Panda: camera moves by inverse kinematics, their joint-space time, and the push.

:class:`PandaArm` implements :class:`armsearch.robot.interfaces.Arm` for :class:`~armsearch.robot.world.
PybulletWorld`. Path planning is the driver's business (Silaghi and Zheng, section 2): the camera is
put at a pose kinematically (``resetJointState``), and the move is charged the time a synchronized
point-to-point joint move takes on the real arm (:func:`joint_move_seconds`): every arm joint follows a
trapezoidal (or, when short, triangular) velocity profile at the Panda's joint velocity and
acceleration limits times ``WorldConfig.velocity_scaling``; the slowest joint sets the time and the
others are slowed to finish with it. This is the time of the joint displacement the move really needs
(an elbow flip costs its true seconds), not of the Cartesian distance.

The push (Silaghi and Zheng's railway application: "hit/push" the pin of a carriage "being slowly
pushed by its engine"). The move above the push point takes its joint-space seconds on the world's
clock; the fingertips then come down under position control (``stepSimulation`` at 240 Hz, the world's
moving bodies advanced every physics step). A static object is *pressed* (:meth:`PandaArm.press`): the
fingertips come down on it, and only a press from above counts (a contact normal within 45 degrees of
vertical; a finger brushing a side of the box next to a wrong block does not). A moving object is
*waited for* (:meth:`PandaArm.wait_for`, what :func:`armsearch.search.interception.plan_reach` plans):
the fingertips come down onto its line of travel a little ahead of it, at a height below its top face
and above what rides with it lower down (the coupler's link), and hold there until it runs into them
(any contact with the object counts), until the robot gives up, or until it has passed or left the
reachable zone (the world's truth is "gone"): then no contact.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import pybullet as p

from armsearch.robot.interfaces import ArmFault, CameraPose, ReachResult, UnreachablePose

if TYPE_CHECKING:
    from armsearch.robot.worldview import WorldView

#: Lowest point of the closed Panda fingers below the ``panda_hand`` origin (collision AABB), metres.
FINGERTIP_BELOW_HAND_M = 0.1165
#: The Panda's "ready" configuration (7 arm joints, 2 fingers closed): the seed and rest pose of IK.
REST_POSE = (0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4, 0.0, 0.0)
#: The Panda's joint velocity (rad/s) and acceleration (rad/s^2) limits, joints 1-7 (Franka datasheet).
JOINT_VELOCITY_LIMITS = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])
JOINT_ACCELERATION_LIMITS = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])
#: Physics time step of the push (pybullet's default), seconds.
PHYSICS_STEP_S = 1.0 / 240.0
#: A contact normal this close to vertical (cosine) is a push from above.
TOP_CONTACT_COS = np.cos(np.radians(45.0))
_ARM_JOINTS = (0, 1, 2, 3, 4, 5, 6)
_FINGER_JOINTS = (9, 10)
_HAND_LINK = 8
#: How far above the push point the fingertips start their descent: a press, a wait for a moving object.
PRESS_APPROACH_M = 0.10
WAIT_APPROACH_M = 0.05
#: Descent speed of the fingertips (m/s) and physics steps per IK waypoint of the descent.
_DESCENT_M_S = 0.12
_STEPS_PER_WAYPOINT = 8


def joint_move_seconds(q_from: np.ndarray, q_to: np.ndarray, velocity: np.ndarray = JOINT_VELOCITY_LIMITS,
                       acceleration: np.ndarray = JOINT_ACCELERATION_LIMITS) -> np.ndarray:
    """Seconds of a synchronized point-to-point move between joint vectors (..., >= 7; the first 7 are the
    arm's): per joint a trapezoidal profile at ``velocity`` and ``acceleration`` (triangular when the
    joint never reaches full speed), the slowest joint's time."""
    d = np.abs(np.asarray(q_to, dtype=float)[..., :7] - np.asarray(q_from, dtype=float)[..., :7])
    v, a = np.asarray(velocity, dtype=float), np.asarray(acceleration, dtype=float)
    seconds = np.where(d <= v * v / a, 2.0 * np.sqrt(d / a), d / v + v / a)
    return seconds.max(axis=-1)


class PandaArm:
    """The Panda positioning its hand camera by IK (kinematic, ``resetJointState``), each move charged its
    joint-space time (:attr:`last_move_s`), and pushing by position control (:meth:`intercept`).
    Implements :class:`armsearch.robot.interfaces.Arm`."""

    def __init__(self, world: WorldView) -> None:
        self._world = world
        self._cid = world.client
        self.body = p.loadURDF("franka_panda/panda.urdf", [0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0],
                               useFixedBase=True, physicsClientId=self._cid)
        self._joints = _ARM_JOINTS + _FINGER_JOINTS
        info = [p.getJointInfo(self.body, j, physicsClientId=self._cid) for j in self._joints]
        self._lower = np.array([i[8] for i in info])
        self._upper = np.array([i[9] for i in info])
        self._forces = np.array([max(float(i[10]), 20.0) for i in info])
        n_links = p.getNumJoints(self.body, physicsClientId=self._cid)
        self._link_names = {j: p.getJointInfo(self.body, j, physicsClientId=self._cid)[12].decode()
                            for j in range(n_links)}
        self._link_names[-1] = "panda_link0"
        scale = world.config.velocity_scaling
        self.velocity = JOINT_VELOCITY_LIMITS * scale
        self.acceleration = JOINT_ACCELERATION_LIMITS * scale
        self.travel_m = 0.0
        #: joint-space seconds of the last :meth:`move_camera` (0 before the first)
        self.last_move_s = 0.0
        self.set_joints(np.asarray(REST_POSE))
        self._reach_cache: dict[tuple[float, float, float], bool] = {}

    # -- kinematics -----------------------------------------------------------------------------------
    @property
    def joint_positions(self) -> np.ndarray:
        """Positions of the 7 arm joints and 2 finger joints (radians, metres)."""
        states = p.getJointStates(self.body, self._joints, physicsClientId=self._cid)
        return np.array([s[0] for s in states])

    def set_joints(self, q: np.ndarray) -> None:
        """Put the joints at ``q`` (9 values) with zero velocity."""
        for j, x in zip(self._joints, q, strict=True):
            p.resetJointState(self.body, j, float(x), 0.0, physicsClientId=self._cid)

    def move_seconds(self, q_from: np.ndarray, q_to: np.ndarray) -> float:
        """Joint-space seconds of a move between two joint vectors at this arm's scaled limits."""
        return float(joint_move_seconds(q_from, q_to, self.velocity, self.acceleration))

    def camera_state(self) -> tuple[np.ndarray, np.ndarray]:
        """The camera's actual position (3,) and orientation matrix (3, 3) (columns: camera x, y, z =
        the hand's axes) by forward kinematics."""
        state = p.getLinkState(self.body, _HAND_LINK, computeForwardKinematics=True, physicsClientId=self._cid)
        rot = np.array(p.getMatrixFromQuaternion(state[5])).reshape(3, 3)
        return np.asarray(state[4]) + rot[:, 2] * self._world.config.camera_offset_m, rot

    @property
    def camera_pose(self) -> CameraPose:
        pos, _ = self.camera_state()
        return CameraPose((float(pos[0]), float(pos[1]), float(pos[2])))

    def _solve(self, target_m: np.ndarray, seed: np.ndarray | None = None) -> tuple[float, float]:
        """IK for the camera at ``target_m`` looking down. Without ``seed``: from the rest pose, one
        null-space pass (keeps the arm near the rest pose, tidy) then plain refinements; with ``seed``
        (joint positions near the answer): plain refinements from there. Leaves the joints at the
        solution; returns (position error in metres, tilt from straight down in degrees)."""
        hand = np.asarray(target_m, dtype=float) + np.array([0.0, 0.0, self._world.config.camera_offset_m])
        self.set_joints(np.asarray(REST_POSE) if seed is None else seed)
        err, tilt = np.inf, 180.0
        down = self._world.frame.down_quaternion
        for it in range(6):
            extra = {}
            if it == 0 and seed is None:
                extra = dict(lowerLimits=self._lower.tolist(), upperLimits=self._upper.tolist(),
                             jointRanges=(self._upper - self._lower).tolist(), restPoses=list(REST_POSE))
            q = p.calculateInverseKinematics(self.body, _HAND_LINK, hand.tolist(), down,
                                             maxNumIterations=100, residualThreshold=1e-6,
                                             physicsClientId=self._cid, **extra)
            q = np.clip(np.asarray(q), self._lower, self._upper)
            q[7:] = 0.0
            self.set_joints(q)
            pos, rot = self.camera_state()
            err = float(np.linalg.norm(pos - target_m))
            tilt = float(np.degrees(np.arccos(np.clip(-rot[2, 2], -1.0, 1.0))))
            if err < 1e-4:
                break
        return err, tilt

    def _within(self, err: float, tilt: float) -> bool:
        cfg = self._world.config
        return err <= cfg.ik_tolerance_m and tilt <= cfg.ik_tolerance_deg

    def move_camera(self, pose: CameraPose) -> CameraPose:
        """Bring the camera to ``pose`` looking down; the reached pose (forward kinematics), or
        :class:`UnreachablePose` (joints unchanged) when IK misses the tolerance. :attr:`last_move_s` is
        the move's joint-space seconds."""
        target = pose.array
        if self._world.faults.take("ik"):
            raise UnreachablePose(f"camera pose {fmt_m(pose.position_m)}: injected IK failure "
                                  "(world.faults.ik); clear the fault or retry")
        before = self.joint_positions
        start, _ = self.camera_state()
        err, tilt = self._solve(target)
        if not self._within(err, tilt):
            self.set_joints(before)
            cfg = self._world.config
            raise UnreachablePose(
                f"camera pose {fmt_m(pose.position_m)} is out of the Panda's reach: IK gets within "
                f"{err * 1000:.1f} mm, tilted {tilt:.1f} deg from straight down (tolerance "
                f"{cfg.ik_tolerance_m * 1000:.1f} mm, {cfg.ik_tolerance_deg:.1f} deg); move the table "
                "(WorldConfig.table_centre_xy_m) or lower the zoom heights, or drop this viewpoint "
                "(reachable_viewpoints)")
        reached = self.camera_pose
        self.travel_m += float(np.linalg.norm(reached.array - start))
        self.last_move_s = self.move_seconds(before, self.joint_positions)
        return reached

    def put_camera(self, pose: CameraPose) -> bool:
        """Put the camera at ``pose`` without charging travel or time (the start of a run); whether IK
        reached it within tolerance (else the joints are unchanged)."""
        before = self.joint_positions
        if self._within(*self._solve(pose.array)):
            return True
        self.set_joints(before)
        return False

    def can_reach(self, pose: CameraPose) -> bool:
        """Whether IK puts the camera within tolerance of ``pose`` (cached; joints restored)."""
        key = tuple(round(float(x), 9) for x in pose.position_m)
        if key not in self._reach_cache:
            before = self.joint_positions
            self._reach_cache[key] = self._within(*self._solve(pose.array))
            self.set_joints(before)
        return self._reach_cache[key]

    # -- the push --------------------------------------------------------------------------------------
    def seconds_to(self, pose: CameraPose) -> tuple[float, float]:
        """(joint-space seconds of the move from the current joints to ``pose``, IK error in metres); the
        joints are left as they were."""
        before = self.joint_positions
        err, _ = self._solve(pose.array)
        seconds = self.move_seconds(before, self.joint_positions)
        self.set_joints(before)
        return seconds, err

    def reach(self, target_m: tuple[float, float, float], *, approach_m: float = PRESS_APPROACH_M,
              depth_m: float = 0.03) -> ReachResult:
        """Push down onto the point ``target_m`` (world, metres) from ``approach_m`` above it to ``depth_m``
        below it (never closer than 5 mm to the table top), starting at the world's clock
        (:meth:`press`)."""
        return self.press(target_m, self._world.now_s, approach_m=approach_m, depth_m=depth_m)

    def press(self, target_m: tuple[float, float, float] | np.ndarray, start_s: float, *,
              approach_m: float = PRESS_APPROACH_M, depth_m: float = 0.03) -> ReachResult:
        """The push on a static object: from ``start_s`` move ``approach_m`` above ``target_m`` (its joint-space
        seconds pass on the world's clock), then come down under position control to ``depth_m`` below it
        (never closer than 5 mm to the table top); contact counts when the fingers press on the known
        object from above."""
        target = np.asarray(target_m, dtype=float)
        bottom = max(target[2] - depth_m, self._world.config.table_top_m + 0.005)
        return self._push(target, start_s, target[2] + approach_m, bottom, hold_until_s=None)

    def arrival_s(self, target_m: tuple[float, float, float] | np.ndarray, start_s: float, *,
                  approach_m: float = WAIT_APPROACH_M) -> float:
        """When a push starting at ``start_s`` gets the fingertips to ``target_m`` (world): the joint-space move
        to ``approach_m`` above it, then the descent."""
        x, y, z = (float(v) for v in target_m)
        move_s, _ = self.seconds_to(CameraPose((x, y, z + approach_m)))
        return start_s + move_s + approach_m / _DESCENT_M_S

    def wait_for(self, target_m: tuple[float, float, float] | np.ndarray, start_s: float, *, until_s: float,
                 approach_m: float = WAIT_APPROACH_M) -> ReachResult:
        """The push on a moving object: from ``start_s`` move ``approach_m`` above the hold point ``target_m``
        (world; on the object's line of travel, below its top), come down to it and hold there until the
        object touches the fingers (any contact with the known object: it runs into them, or they land on
        it), until ``until_s``, or until it has passed or left the reachable zone."""
        target = np.asarray(target_m, dtype=float)
        return self._push(target, start_s, target[2] + approach_m, target[2], hold_until_s=until_s)

    def _push(self, target: np.ndarray, start_s: float, top_z: float, bottom_z: float,
              hold_until_s: float | None) -> ReachResult:
        """Move above ``target`` to ``top_z`` (its joint-space seconds on the world's clock from ``start_s``),
        come down to ``bottom_z`` (and hold there until ``hold_until_s``, see :meth:`_descend`)."""
        world = self._world
        if world.faults.take("reach"):
            raise ArmFault(f"reach to {fmt_m(target)}: injected arm fault (world.faults.reach); retry")
        if bottom_z < world.config.table_top_m:
            raise ArmFault(f"reach to {fmt_m(target)}: the target lies below the table top "
                           f"({world.config.table_top_m} m); aim at a point on or above the table")
        start, _ = self.camera_state()
        before = self.joint_positions
        world.advance_to(start_s)
        err, _ = self._solve(np.array([target[0], target[1], top_z]))
        move_s = self.move_seconds(before, self.joint_positions)
        world.advance_to(start_s + move_s)
        step = _DESCENT_M_S * _STEPS_PER_WAYPOINT * PHYSICS_STEP_S
        heights = np.append(np.arange(top_z, bottom_z, -step), bottom_z)
        goals = [self.joint_positions]
        for z in heights[1:]:
            self._solve(np.array([target[0], target[1], z]), seed=goals[-1])
            goals.append(self.joint_positions)
        self.set_joints(goals[0])
        links, touched, when = self._descend(goals, start_s + move_s, hold_until_s, target)
        end, _ = self.camera_state()
        self.travel_m += float(np.linalg.norm(end - start))
        return self._result(links, touched, when, end, err)

    def _descend(self, goals: list[np.ndarray], t0: float, hold_until_s: float | None, target: np.ndarray
                 ) -> tuple[set[str], set[str], float]:
        """Position control through the joint ``goals`` from world time ``t0`` (the world advanced every physics
        step), then, with ``hold_until_s``, holding the last until then (giving up at once when the object
        has passed or left: the clock then runs to ``hold_until_s``); (object links in contact, other bodies
        touched, world time at the end). Without ``hold_until_s`` only a press from above counts."""
        world, cid = self._world, self._cid
        links: set[str] = set()
        touched: set[str] = set()
        t, hopeless = t0, False
        schedule = [(goal, _STEPS_PER_WAYPOINT) for goal in goals[1:]]
        if hold_until_s is not None:
            schedule.append((goals[-1], max(int(np.ceil((hold_until_s - t0) / PHYSICS_STEP_S))
                                            - len(schedule) * _STEPS_PER_WAYPOINT, 0)))
        for goal, steps in schedule:
            p.setJointMotorControlArray(self.body, list(self._joints), p.POSITION_CONTROL,
                                        targetPositions=goal.tolist(), forces=self._forces.tolist(),
                                        physicsClientId=cid)
            for _ in range(steps):
                hopeless = world.object_gone or (hold_until_s is not None and world.object_passed(target))
                if hopeless:
                    break
                t += PHYSICS_STEP_S
                world.advance_to(t)
                p.stepSimulation(physicsClientId=cid)
                links |= self._object_links(top_only=hold_until_s is None)
                if links:
                    break
                touched |= {kind for body, kind in world.other_bodies.items()
                            if p.getContactPoints(bodyA=self.body, bodyB=body, physicsClientId=cid)}
            if links or hopeless:
                break
        if hopeless and hold_until_s is not None:
            t = max(t, hold_until_s)
        p.setJointMotorControlArray(self.body, list(self._joints), p.VELOCITY_CONTROL,
                                    targetVelocities=[0.0] * len(self._joints), forces=[0.0] * len(self._joints),
                                    physicsClientId=cid)
        return links, touched, t

    def _object_links(self, top_only: bool) -> set[str]:
        """The arm links touching the known object (``top_only``: pressing on it from above, a contact normal
        near vertical)."""
        body = self._world.object_body
        if body is None:
            return set()
        points = p.getContactPoints(bodyA=self.body, bodyB=body, physicsClientId=self._cid)
        return {self._link_names[pt[3]] for pt in points if not top_only or pt[7][2] >= TOP_CONTACT_COS}

    def _result(self, links: set[str], touched: set[str], when: float, end: np.ndarray, ik_error_m: float
                ) -> ReachResult:
        world = self._world
        top = world.config.table_top_m
        position = (float(end[0]), float(end[1]), float(end[2]))
        if links:
            detail = (f"contact with the object ({', '.join(sorted(links))}) at {when:.2f} s, the fingertip plane "
                      f"{end[2] - top:.3f} m above the table")
            return ReachResult(True, position, detail, contact_s=when, end_s=when)
        if world.object_gone:
            detail = f"no contact: the object left the reachable zone (at {when:.2f} s)"
        else:
            detail = f"no contact with the object down to {end[2] - top:.3f} m above the table (until {when:.2f} s)"
        if ik_error_m > world.config.ik_tolerance_m:
            detail += f" (the push point was {ik_error_m * 1000:.0f} mm out of reach)"
        if touched:
            detail += f" (touched: {', '.join(sorted(touched))})"
        return ReachResult(False, position, detail, contact_s=None, end_s=when)


def fmt_m(xyz: tuple[float, ...] | np.ndarray) -> str:
    return "(" + ", ".join(f"{float(v):.3f}" for v in xyz) + ") m"
