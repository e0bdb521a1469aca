"""A simulated eye-in-hand arm for Silaghi and Zheng, "POMDPs for Robotic Arm Search and Reach to Known
Objects": a pybullet Franka Panda over a table holding the known object, distractors, and jittered
colours and lighting.

The world implements the robot-layer contract of :mod:`armsearch.robot.interfaces`:

* :class:`PandaArm` (an ``Arm``) positions the camera kinematically by inverse kinematics (path
  planning is the driver's business, paper section 2) and performs the final *reach*: a push down onto
  the object's centre confirmed by a contact in the simulation, as for the coupler pin of the paper's
  railway application.
* :class:`EyeInHandCamera` (a ``Camera``) renders what a downward camera in the hand sees, with the
  field of view of the current zoom level (section 4, "Zoom of Camera"): the picture from ``height_m``
  spans exactly the zoom's ``view_blocks`` x ``view_blocks`` square on the table top.

Conventions (shared with :mod:`armsearch.robot.geometry`): world frame = the Panda's base frame, the
table top at ``table_top_m``, the lattice centred on ``table_centre_xy_m``. The camera sits on the
hand's z axis ``camera_offset_m`` below the ``panda_hand`` origin, just below the fingertips (the closed
fingers end 0.116 m below the hand), so hand and fingers are behind the image plane and never in the
picture; the camera looks along the hand's z axis (straight down), and the image top is the hand's
-y axis, i.e. world +y when the hand is in its downward orientation (u along +x, v along -y).

Per placement (:meth:`PybulletWorld.place`) the world redraws the distractors -- boxes, cylinders,
spheres and a twin box of the object's size in other colours, plus one same-colour *decoy* of a very
different size (a 1.5 cm cube or a flat 3 x 3-block plate) -- on lattice blocks the object does not
cover, and, with ``jitter``, every colour (+-10 % per channel) and the lighting of pybullet's TINY
renderer (a coarse ``dim`` / ``normal`` / ``bright`` draw with jittered direction and coefficients).

Two pybullet clients per world, both headless (``p.DIRECT``): the *physics* client holds the Panda,
the table and the objects (IK, forward kinematics, contacts); the *render* client holds visual twins
of the table and the objects only. The arm is behind the image plane by construction, and drawing its
meshes would cost the TINY renderer ~40 ms a frame for nothing, so it is left out of the render client.
The picture is taken from the camera's actual pose (forward kinematics in the physics client), with a
half-pixel correction of the projection so that pixel ``(i, j)`` shows the point of its centre
``(i + 0.5, j + 0.5)`` in the :class:`~armsearch.robot.interfaces.Intrinsics` model. Objects are
static (mass 0); bodies are pooled and moved rather than recreated (pybullet cannot free shapes).

Fault injection: :attr:`PybulletWorld.faults` (a :class:`Faults`) makes the next IK move, reach,
capture or detection fail, for the executive's tests.
"""

from __future__ import annotations

import contextlib
import weakref
from dataclasses import dataclass
from types import TracebackType
from typing import Literal, NamedTuple

import numpy as np
import pybullet as p
import pybullet_data

from armsearch.robot import geometry
from armsearch.robot.interfaces import (
    ArmFault,
    CameraFault,
    CameraImage,
    CameraPose,
    DetectorFault,
    Intrinsics,
    ReachResult,
    RobotError,
    UnreachablePose,
)
from armsearch.search.structured import SearchModel

#: Lowest point of the closed Panda fingers below the ``panda_hand`` origin (collision AABB), metres.
FINGERTIP_BELOW_HAND_M = 0.1165
#: The Panda's "ready" configuration (7 arm joints, 2 fingers closed): the seed and rest pose of IK.
REST_POSE = (0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4, 0.0, 0.0)
#: The hand's downward orientation (quaternion x, y, z, w): hand z = world -z, hand -y = world +y.
DOWN_QUATERNION = (1.0, 0.0, 0.0, 0.0)
#: Colours of the other-colour distractors (RGB in [0, 1]).
DISTRACTOR_COLOURS: dict[str, tuple[float, float, float]] = {
    "red": (0.80, 0.12, 0.10), "blue": (0.12, 0.25, 0.80), "yellow": (0.85, 0.78, 0.12),
    "orange": (0.90, 0.45, 0.08), "purple": (0.50, 0.15, 0.60), "white": (0.85, 0.85, 0.85),
}
DISTRACTOR_KINDS = ("box", "cylinder", "sphere", "twin-box")
#: Lighting draws: label -> (probability, brightness scale range) applied to ambient and diffuse.
LIGHTING: dict[str, tuple[float, tuple[float, float]]] = {
    "dim": (0.25, (0.45, 0.65)), "normal": (0.5, (0.85, 1.05)), "bright": (0.25, (1.2, 1.4)),
}
_AMBIENT, _DIFFUSE, _SPECULAR = 0.6, 0.35, 0.02  # near the TINY renderer's defaults (0.6, 0.35, 0.05)
_TABLE_RGB = (0.55, 0.45, 0.35)
_DECOY_CUBE_M = 0.015
_PLATE_HEIGHT_M = 0.005
_PARKING_Z_M = -10.0  # unused pooled bodies wait here, out of the physics and out of every picture
# Distractor sizes (metres) come from these few values so that the body pool stays small.
_BOX_SIDES_M = (0.02, 0.03, 0.04)
_HEIGHTS_M = (0.015, 0.03, 0.045)
_RADII_M = (0.01, 0.015, 0.02)
_ARM_JOINTS = (0, 1, 2, 3, 4, 5, 6)
_FINGER_JOINTS = (9, 10)
_HAND_LINK = 8


class WorldConfigError(RobotError, ValueError):
    """A :class:`WorldConfig` value is out of range."""


class Distractor(NamedTuple):
    """A distractor on the table: its kind, colour (as rendered, after jitter), centre (world, metres),
    the lattice blocks it stands on, its size (x, y, z extents in metres) and its pybullet body id (as in
    :attr:`EyeInHandCamera.last_segmentation`)."""

    kind: str
    rgb: tuple[float, float, float]
    centre_m: tuple[float, float, float]
    blocks: tuple[int, ...]
    size_m: tuple[float, float, float]
    body: int


@dataclass(frozen=True)
class WorldConfig:
    """Settings of the simulated world (metres, RGB in [0, 1]).

    ``decoy`` is the same-colour object of a very different size the detector must reject: ``"cube"``
    (a 1.5 cm cube), ``"plate"`` (a flat 3 x 3-block plate, 5 mm thick) or ``"none"``. ``camera_offset_m``
    puts the camera that far below the ``panda_hand`` origin along the hand's z axis; it must clear the
    fingertips (0.1165 m) so that the fingers stay out of the picture. ``table_margin_m`` is the table
    beyond the lattice on every side (the widest zoom looks past the lattice edge).
    """

    pixels: int = 96
    table_centre_xy_m: tuple[float, float] = (0.5, 0.0)
    table_top_m: float = 0.0
    table_margin_m: float = 0.15
    object_height_m: float = 0.03
    object_rgb: tuple[float, float, float] = (0.1, 0.7, 0.15)
    n_distractors: int = 3
    decoy: Literal["cube", "plate", "none"] = "cube"
    jitter: bool = True
    ik_tolerance_m: float = 0.01
    ik_tolerance_deg: float = 3.0
    camera_offset_m: float = 0.12
    near_m: float = 0.01
    far_m: float = 2.0
    shadows: bool = False

    def __post_init__(self) -> None:
        problems = []
        if int(self.pixels) != self.pixels or self.pixels < 8:
            problems.append(f"pixels must be an integer >= 8, got {self.pixels}")
        if not (self.object_height_m > 0 and self.table_margin_m >= 0):
            problems.append("object_height_m must be > 0 and table_margin_m >= 0, got "
                            f"{self.object_height_m} and {self.table_margin_m}")
        if len(self.object_rgb) != 3 or not all(0.0 <= c <= 1.0 for c in self.object_rgb):
            problems.append(f"object_rgb must be three values in [0, 1], got {self.object_rgb}")
        if int(self.n_distractors) != self.n_distractors or self.n_distractors < 0:
            problems.append(f"n_distractors must be an integer >= 0, got {self.n_distractors}")
        if self.decoy not in ("cube", "plate", "none"):
            problems.append(f"decoy must be 'cube', 'plate' or 'none', got {self.decoy!r}")
        if not (self.ik_tolerance_m > 0 and self.ik_tolerance_deg > 0):
            problems.append(f"ik_tolerance_m and ik_tolerance_deg must be > 0, got {self.ik_tolerance_m} and "
                            f"{self.ik_tolerance_deg}")
        if self.camera_offset_m < FINGERTIP_BELOW_HAND_M:
            problems.append(f"camera_offset_m = {self.camera_offset_m} m would put the fingers (down to "
                            f"{FINGERTIP_BELOW_HAND_M} m below the hand) in the picture; use >= "
                            f"{FINGERTIP_BELOW_HAND_M}")
        if not 0 < self.near_m < self.far_m:
            problems.append(f"need 0 < near_m < far_m, got {self.near_m} and {self.far_m}")
        if problems:
            raise WorldConfigError("WorldConfig: " + "; ".join(problems))


@dataclass
class Faults:
    """Fault injection for tests: each counter makes that many next calls fail, one failure per call.

    ``ik``: :meth:`PandaArm.move_camera` raises :class:`UnreachablePose`; ``reach``: :meth:`PandaArm.reach`
    raises :class:`ArmFault`; ``black_image`` / ``empty_image``: :meth:`EyeInHandCamera.capture` gets an
    all-black / a 0 x 0 picture (and so raises :class:`CameraFault`); ``detector``: for a detector
    wrapper, which calls :meth:`raise_if` with ``"detector"`` (raises :class:`DetectorFault`).
    """

    ik: int = 0
    reach: int = 0
    black_image: int = 0
    empty_image: int = 0
    detector: int = 0

    def fail_next_ik(self, n: int = 1) -> None:
        self.ik += n

    def fail_next_reach(self, n: int = 1) -> None:
        self.reach += n

    def black_next_image(self, n: int = 1) -> None:
        self.black_image += n

    def empty_next_image(self, n: int = 1) -> None:
        self.empty_image += n

    def fail_next_detection(self, n: int = 1) -> None:
        self.detector += n

    def take(self, kind: str) -> bool:
        """Consume one pending fault of ``kind``; whether there was one."""
        pending = getattr(self, kind)
        if pending > 0:
            setattr(self, kind, pending - 1)
            return True
        return False

    def raise_if(self, kind: str) -> None:
        """Raise the injected fault of ``kind`` if one is pending (for detector wrappers: ``"detector"``)."""
        if kind == "detector" and self.take("detector"):
            raise DetectorFault("injected fault (world.faults.detector): the detector failed on this picture")
        if kind not in ("detector", "ik", "reach", "black_image", "empty_image"):
            raise ValueError(f"unknown fault kind {kind!r}")


@dataclass
class _Lighting:
    label: str = "normal"
    direction: tuple[float, float, float] = (0.3, 0.2, 1.0)
    ambient: float = _AMBIENT
    diffuse: float = _DIFFUSE
    specular: float = _SPECULAR
    colour: tuple[float, float, float] = (1.0, 1.0, 1.0)


class PandaArm:
    """The Panda positioning its hand camera by IK (kinematic, ``resetJointState``) and pushing by
    position control (:meth:`reach`). Implements :class:`armsearch.robot.interfaces.Arm`."""

    def __init__(self, world: PybulletWorld) -> None:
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
        self.travel_m = 0.0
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
        for it in range(6):
            extra = {}
            if it == 0 and seed is None:
                extra = dict(lowerLimits=self._lower.tolist(), upperLimits=self._upper.tolist(),
                             jointRanges=(self._upper - self._lower).tolist(), restPoses=list(REST_POSE))
            q = p.calculateInverseKinematics(self.body, _HAND_LINK, hand.tolist(), DOWN_QUATERNION,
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
        :class:`UnreachablePose` (joints unchanged) when IK misses the tolerance."""
        target = pose.array
        if self._world.faults.take("ik"):
            raise UnreachablePose(f"camera pose {_fmt(pose.position_m)}: injected IK failure "
                                  "(world.faults.ik); clear the fault or retry")
        before = self.joint_positions
        start, _ = self.camera_state()
        err, tilt = self._solve(target)
        if not self._within(err, tilt):
            self.set_joints(before)
            cfg = self._world.config
            raise UnreachablePose(
                f"camera pose {_fmt(pose.position_m)} is out of the Panda's reach: IK gets within "
                f"{err * 1000:.1f} mm, tilted {tilt:.1f} deg from straight down (tolerance "
                f"{cfg.ik_tolerance_m * 1000:.1f} mm, {cfg.ik_tolerance_deg:.1f} deg); move the table "
                "(WorldConfig.table_centre_xy_m) or lower the zoom heights, or drop this viewpoint "
                "(reachable_viewpoints)")
        reached = self.camera_pose
        self.travel_m += float(np.linalg.norm(reached.array - start))
        return reached

    def can_reach(self, pose: CameraPose) -> bool:
        """Whether IK puts the camera within tolerance of ``pose`` (cached; joints restored)."""
        key = tuple(round(float(x), 9) for x in pose.position_m)
        if key not in self._reach_cache:
            before = self.joint_positions
            self._reach_cache[key] = self._within(*self._solve(pose.array))
            self.set_joints(before)
        return self._reach_cache[key]

    # -- the push --------------------------------------------------------------------------------------
    def reach(self, target_m: tuple[float, float, float], *, approach_m: float = 0.10,
              depth_m: float = 0.03, step_m: float = 0.004, steps_per_waypoint: int = 8) -> ReachResult:
        """Push down onto ``target_m``: the fingertip point (the camera point, at the fingertip plane) goes
        ``approach_m`` above the target, then descends under position control (``stepSimulation``) in
        ``step_m`` waypoints until an arm link touches the known object, or until ``depth_m`` below the
        target (never closer than 5 mm to the table top). Contact with a distractor or the table does not
        count."""
        if self._world.faults.take("reach"):
            raise ArmFault(f"reach to {_fmt(target_m)}: injected arm fault (world.faults.reach); retry")
        world = self._world
        target = np.asarray(target_m, dtype=float)
        top = world.config.table_top_m
        start_z = target[2] + approach_m
        stop_z = max(target[2] - depth_m, top + 0.005)
        if stop_z >= start_z:
            raise ArmFault(f"reach to {_fmt(target_m)}: the target lies below the table top ({top} m); "
                           "aim at a point on or above the table")
        waypoints = np.arange(start_z, stop_z - 1e-9, -step_m)
        if waypoints[-1] > stop_z:
            waypoints = np.append(waypoints, stop_z)
        self.move_camera(CameraPose((float(target[0]), float(target[1]), float(start_z))))
        start_q = self.joint_positions
        goals = [start_q]
        for z in waypoints[1:]:
            self._solve(np.array([target[0], target[1], z]), seed=goals[-1])
            goals.append(self.joint_positions)
        self.set_joints(start_q)
        cid = self._cid
        before, _ = self.camera_state()
        touched: set[str] = set()
        links: set[str] = set()
        for goal in goals[1:]:
            p.setJointMotorControlArray(self.body, list(self._joints), p.POSITION_CONTROL,
                                        targetPositions=goal.tolist(), forces=self._forces.tolist(),
                                        physicsClientId=cid)
            for _ in range(steps_per_waypoint):
                p.stepSimulation(physicsClientId=cid)
                if world.object_body is not None:
                    points = p.getContactPoints(bodyA=self.body, bodyB=world.object_body, physicsClientId=cid)
                    links.update(self._link_names[pt[3]] for pt in points)
                    if links:
                        break
                for body, kind in world._distractor_bodies.items():
                    if p.getContactPoints(bodyA=self.body, bodyB=body, physicsClientId=cid):
                        touched.add(kind)
            if links:
                break
        p.setJointMotorControlArray(self.body, list(self._joints), p.VELOCITY_CONTROL,
                                    targetVelocities=[0.0] * len(self._joints), forces=[0.0] * len(self._joints),
                                    physicsClientId=cid)
        end, _ = self.camera_state()
        self.travel_m += float(np.linalg.norm(end - before))
        position = (float(end[0]), float(end[1]), float(end[2]))
        contact = bool(links)
        if contact:
            detail = (f"contact with the object ({', '.join(sorted(links))}) with the fingertip plane "
                      f"{end[2] - top:.3f} m above the table")
        else:
            detail = f"no contact with the object down to {end[2] - top:.3f} m above the table"
            if touched:
                detail += f" (touched a distractor: {', '.join(sorted(touched))})"
        return ReachResult(contact, position, detail)


class EyeInHandCamera:
    """The downward camera at the fingertip plane of the hand. Implements
    :class:`armsearch.robot.interfaces.Camera`. ``intrinsics`` is the current zoom's (set by
    :meth:`PybulletWorld.set_zoom`; initially viewpoint 0's); ``last_segmentation`` keeps the physics body
    id under every pixel of the last picture (ground truth for tests and calibration; -1 = background)."""

    def __init__(self, world: PybulletWorld, intrinsics: Intrinsics) -> None:
        self._world = world
        self.intrinsics = intrinsics
        self.last_segmentation: np.ndarray | None = None

    def capture(self) -> CameraImage:
        """Render the view from the camera's actual pose; :class:`CameraFault` on an empty or black image."""
        world, cfg = self._world, self._world.config
        pos, rot = world.arm.camera_state()
        intr = self.intrinsics
        view = p.computeViewMatrix(pos.tolist(), (pos + rot[:, 2]).tolist(), (-rot[:, 1]).tolist(),
                                   physicsClientId=world.render_client)
        proj = list(p.computeProjectionMatrixFOV(intr.vertical_fov_deg, intr.width / intr.height, cfg.near_m,
                                                 cfg.far_m, physicsClientId=world.render_client))
        # The TINY renderer samples pixel (i, j) at (u, v) = (i, j + 1); shift by half a pixel so that it samples
        # the pixel centres (i + 0.5, j + 0.5) of the Intrinsics model (checked against geometry in the tests).
        proj[8] += 1.0 / intr.width
        proj[9] += 1.0 / intr.height
        light = world._lighting
        _, _, rgba, _, seg = p.getCameraImage(
            intr.width, intr.height, view, proj, lightDirection=list(light.direction), lightColor=list(light.colour),
            shadow=int(cfg.shadows), lightAmbientCoeff=light.ambient, lightDiffuseCoeff=light.diffuse,
            lightSpecularCoeff=light.specular, renderer=p.ER_TINY_RENDERER, physicsClientId=world.render_client)
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(intr.height, intr.width, 4)[..., :3].copy()
        self.last_segmentation = world.segmentation_to_bodies(np.asarray(seg).reshape(intr.height, intr.width))
        pose = CameraPose((float(pos[0]), float(pos[1]), float(pos[2])))
        if world.faults.take("empty_image"):
            rgb = np.zeros((0, 0, 3), dtype=np.uint8)
        if world.faults.take("black_image"):
            rgb = np.zeros_like(rgb)
        if rgb.size == 0:
            raise CameraFault(f"camera at {_fmt(pose.position_m)} returned an empty picture ({rgb.shape}); "
                              "retry the capture")
        if int(rgb.max()) < 8:
            raise CameraFault(f"camera at {_fmt(pose.position_m)} returned a black picture (max value "
                              f"{int(rgb.max())}); check the lighting or retry the capture")
        return CameraImage(rgb, intr, pose)


class PybulletWorld:
    """A Panda, a table with the lattice of ``search``, the known object and distractors, in its own two
    headless pybullet clients (``client`` for physics, ``render_client`` for pictures; several worlds may
    coexist). ``seed`` seeds the draws of :meth:`place` when it is given no ``rng``."""

    def __init__(self, search: SearchModel, config: WorldConfig | None = None, *, seed: int = 0) -> None:
        self.search = search
        self.config = cfg = config if config is not None else WorldConfig()
        self.frame = geometry.TableFrame.centred_at(search, cfg.table_centre_xy_m, cfg.table_top_m)
        self.faults = Faults()
        self._rng = np.random.default_rng(seed)
        self.client = p.connect(p.DIRECT)
        self.render_client = p.connect(p.DIRECT)
        self._finalizer = weakref.finalize(self, _disconnect, self.client, self.render_client)
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=self.client)
        p.setGravity(0.0, 0.0, -9.81, physicsClientId=self.client)
        self._twins: dict[int, tuple[int, int]] = {}  # physics body -> (render twin, collision shape)
        self._physics_id: dict[int, int] = {}  # render twin -> physics body
        self._pool: dict[tuple, list[int]] = {}  # geometry -> bodies of that geometry
        self._in_use: set[int] = set()
        self._lighting = _Lighting()
        self.object_body: int | None = None
        self._distractor_bodies: dict[int, str] = {}
        self._distractors: list[Distractor] = []
        self._truth = search.absent_index
        self._object_centre: tuple[float, float, float] | None = None
        self._object_rgb = tuple(cfg.object_rgb)
        self.arm = PandaArm(self)
        lat = search.lattice
        half = (lat.cols * lat.block_m / 2 + cfg.table_margin_m, lat.rows * lat.block_m / 2 + cfg.table_margin_m, 0.01)
        cx, cy = cfg.table_centre_xy_m
        self.table_body = self._body("box", half, _TABLE_RGB, (cx, cy, cfg.table_top_m - 0.01))
        self.camera = EyeInHandCamera(self, self.intrinsics(0))

    # -- lifecycle ------------------------------------------------------------------------------------------
    def close(self) -> None:
        """Disconnect the pybullet client (idempotent)."""
        self._finalizer()

    def __enter__(self) -> PybulletWorld:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    # -- geometry of the viewpoints ---------------------------------------------------------------------------
    def viewpoint_pose(self, viewpoint: int) -> CameraPose:
        return geometry.viewpoint_pose(self.search, self.frame, viewpoint)

    def intrinsics(self, viewpoint: int) -> Intrinsics:
        return geometry.viewpoint_intrinsics(self.search, viewpoint, self.config.pixels)

    def set_zoom(self, viewpoint: int) -> None:
        """Give the camera the field of view of ``viewpoint``'s zoom level."""
        self.camera.intrinsics = self.intrinsics(viewpoint)

    def reachable_viewpoints(self) -> np.ndarray:
        """Whether IK reaches every viewpoint's camera pose within tolerance, shape (V,) bool (cached per
        pose; the arm's joints are restored)."""
        before = self.arm.joint_positions
        try:
            return np.array([self.arm.can_reach(self.viewpoint_pose(v)) for v in range(self.search.n_viewpoints)],
                            dtype=bool)
        finally:
            self.arm.set_joints(before)

    # -- the scene ----------------------------------------------------------------------------------------------
    @property
    def truth(self) -> int:
        """The current hypothesis (placement index, or ``search.absent_index``)."""
        return self._truth

    @property
    def object_centre_m(self) -> tuple[float, float, float] | None:
        """Centre of the object's box (world, metres), None when absent."""
        return self._object_centre

    @property
    def object_rgb(self) -> tuple[float, float, float]:
        """The object's colour as rendered (after jitter)."""
        return self._object_rgb  # type: ignore[return-value]

    @property
    def distractors(self) -> list[Distractor]:
        """The distractors of the current placement, the same-colour decoy (if any) first."""
        return list(self._distractors)

    @property
    def lighting(self) -> str:
        """The coarse label of the current lighting draw: ``"dim"``, ``"normal"`` or ``"bright"``."""
        return self._lighting.label

    def place(self, hypothesis: int, rng: np.random.Generator | None = None) -> None:
        """Put the object on the blocks of placement ``hypothesis`` (or remove it for the absent
        hypothesis), redraw the distractors on free blocks and, with ``jitter``, colours and lighting.
        ``rng`` (default: the world's own, seeded generator) makes every draw."""
        search, cfg = self.search, self.config
        if not 0 <= int(hypothesis) < search.n_hypotheses:
            raise RobotError(f"place: hypothesis {hypothesis} is out of range 0..{search.n_hypotheses - 1} "
                             f"({search.placements.n_placements} placements, absent = {search.absent_index})")
        rng = self._rng if rng is None else rng
        self._park_all()
        self.object_body, self._distractor_bodies, self._distractors = None, {}, []
        self._object_centre = None
        lat, b = search.lattice, search.lattice.block_m
        free = np.ones(lat.shape, dtype=bool)
        self._truth = int(hypothesis)
        self._object_rgb = self._jitter_rgb(cfg.object_rgb, rng)
        if hypothesis != search.absent_index:
            pl = search.placements
            top, left, h, w = (int(a[hypothesis]) for a in (pl.top, pl.left, pl.height, pl.width))
            free[top:top + h, left:left + w] = False
            centre = self.frame.to_world(np.array([(left + w / 2) * b, (top + h / 2) * b]))
            centre[2] += cfg.object_height_m / 2
            self.object_body = self._acquire("box", (w * b / 2, h * b / 2, cfg.object_height_m / 2), self._object_rgb,
                                          tuple(centre))
            self._object_centre = (float(centre[0]), float(centre[1]), float(centre[2]))
        self._scatter(free, rng)
        self._draw_lighting(rng)
        p.changeVisualShape(self._twins[self.table_body][0], -1, rgbaColor=[*self._jitter_rgb(_TABLE_RGB, rng), 1.0],
                            physicsClientId=self.render_client)

    def _scatter(self, free: np.ndarray, rng: np.random.Generator) -> None:
        cfg, b = self.config, self.search.lattice.block_m
        size = self.search.placements.size_blocks
        # the decoy first: a 3 x 3 plate needs the room before the others fragment the free blocks
        specs: list[tuple[str, tuple[float, float, float]]] = []
        if cfg.decoy != "none":
            specs.append((f"decoy-{cfg.decoy}", tuple(cfg.object_rgb)))
        names = list(DISTRACTOR_COLOURS)
        for _ in range(int(cfg.n_distractors)):
            specs.append((DISTRACTOR_KINDS[int(rng.integers(len(DISTRACTOR_KINDS)))],
                          DISTRACTOR_COLOURS[names[int(rng.integers(len(names)))]]))
        for kind, base_rgb in specs:
            if kind == "twin-box":
                fh, fw = (size[1], size[0]) if rng.random() < 0.5 else (size[0], size[1])
            elif kind == "decoy-plate":
                fh = fw = 3
            else:
                fh = fw = 1
            anchors = _free_anchors(free, fh, fw)
            if anchors.size == 0:
                raise RobotError(f"place: no free {fh}x{fw}-block area left on the {free.shape[0]}x{free.shape[1]} "
                                 f"lattice for distractor {kind!r}; lower WorldConfig.n_distractors "
                                 f"({cfg.n_distractors}) or use decoy='cube'")
            r0, c0 = divmod(int(anchors[int(rng.integers(anchors.size))]), free.shape[1])
            free[r0:r0 + fh, c0:c0 + fw] = False
            rgb = self._jitter_rgb(base_rgb, rng)
            if kind == "twin-box":
                half = (fw * b / 2, fh * b / 2, cfg.object_height_m / 2)
            elif kind == "decoy-plate":
                half = (1.5 * b, 1.5 * b, _PLATE_HEIGHT_M / 2)
            elif kind == "decoy-cube":
                half = (_DECOY_CUBE_M / 2,) * 3
            elif kind == "box":
                sx, sy = (float(x) for x in rng.choice(_BOX_SIDES_M, size=2))
                sz = float(rng.choice(_HEIGHTS_M))
                half = (sx / 2, sy / 2, sz / 2)
            elif kind == "cylinder":
                r, hz = float(rng.choice(_RADII_M)), float(rng.choice(_HEIGHTS_M))
                half = (r, r, hz / 2)
            else:
                r = float(rng.choice(_RADII_M))
                half = (r, r, r)
            slack = np.maximum(np.array([fw * b / 2 - half[0], fh * b / 2 - half[1]]) - 0.002, 0.0)
            offset = rng.uniform(-slack, slack)
            xy = np.array([(c0 + fw / 2) * b, (r0 + fh / 2) * b]) + offset
            centre = self.frame.to_world(xy)
            centre[2] += half[2]
            shape = "cylinder" if kind == "cylinder" else "sphere" if kind == "sphere" else "box"
            body = self._acquire(shape, half, rgb, tuple(centre))
            blocks = tuple(int(r * free.shape[1] + c) for r in range(r0, r0 + fh) for c in range(c0, c0 + fw))
            self._distractor_bodies[body] = kind
            self._distractors.append(Distractor(kind, rgb, (float(centre[0]), float(centre[1]), float(centre[2])),
                                                blocks, (2 * half[0], 2 * half[1], 2 * half[2]), body))

    def _jitter_rgb(self, rgb: tuple[float, ...], rng: np.random.Generator) -> tuple[float, float, float]:
        if not self.config.jitter:
            return (float(rgb[0]), float(rgb[1]), float(rgb[2]))
        out = np.clip(np.asarray(rgb, dtype=float) * rng.uniform(0.9, 1.1, size=3), 0.0, 1.0)
        return (float(out[0]), float(out[1]), float(out[2]))

    def _draw_lighting(self, rng: np.random.Generator) -> None:
        if not self.config.jitter:
            self._lighting = _Lighting()
            return
        labels = list(LIGHTING)
        label = labels[int(rng.choice(len(labels), p=[LIGHTING[k][0] for k in labels]))]
        scale = rng.uniform(*LIGHTING[label][1])
        elevation, azimuth = np.radians(rng.uniform(55.0, 90.0)), rng.uniform(0.0, 2 * np.pi)
        direction = (np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation))
        tint = rng.uniform(0.95, 1.0, size=3)
        self._lighting = _Lighting(label, tuple(float(x) for x in direction),  # type: ignore[arg-type]
                                   _AMBIENT * scale * rng.uniform(0.9, 1.1), _DIFFUSE * scale * rng.uniform(0.9, 1.1),
                                   _SPECULAR, tuple(float(x) for x in tint))  # type: ignore[arg-type]

    def _body(self, shape: str, half: tuple[float, float, float], rgb: tuple[float, float, float],
              centre: tuple[float, float, float]) -> int:
        """A static body (mass 0) of a box / cylinder / sphere with half extents ``half``: with a collision
        shape in the physics client, and its visual twin in the render client. Returns the physics id."""
        cid = self.client
        if shape == "box":
            col = p.createCollisionShape(p.GEOM_BOX, halfExtents=list(half), physicsClientId=cid)
        elif shape == "cylinder":
            col = p.createCollisionShape(p.GEOM_CYLINDER, radius=half[0], height=2 * half[2], physicsClientId=cid)
        else:
            col = p.createCollisionShape(p.GEOM_SPHERE, radius=half[0], physicsClientId=cid)
        body = p.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=col, basePosition=list(centre),
                                 physicsClientId=cid)
        rid = self.render_client
        if shape == "box":
            vis = p.createVisualShape(p.GEOM_BOX, halfExtents=list(half), rgbaColor=[*rgb, 1.0], physicsClientId=rid)
        elif shape == "cylinder":
            vis = p.createVisualShape(p.GEOM_CYLINDER, radius=half[0], length=2 * half[2], rgbaColor=[*rgb, 1.0],
                                      physicsClientId=rid)
        else:
            vis = p.createVisualShape(p.GEOM_SPHERE, radius=half[0], rgbaColor=[*rgb, 1.0], physicsClientId=rid)
        twin = p.createMultiBody(baseMass=0.0, baseVisualShapeIndex=vis, basePosition=list(centre),
                                 physicsClientId=rid)
        self._twins[body] = (twin, col)
        self._physics_id[twin] = body
        return body

    def _acquire(self, shape: str, half: tuple[float, float, float], rgb: tuple[float, float, float],
                 centre: tuple[float, float, float]) -> int:
        """A pooled static body of this geometry (created on first need), moved to ``centre`` and coloured
        ``rgb``. Pybullet cannot free shapes and ``createMultiBody`` costs ~2 ms, so bodies are reused."""
        key = (shape, *(round(float(x), 5) for x in half))
        bodies = self._pool.setdefault(key, [])
        free = [b for b in bodies if b not in self._in_use]
        if free:
            body = free[0]
        else:
            body = self._body(shape, half, rgb, centre)
            bodies.append(body)
        twin = self._twins[body][0]
        p.resetBasePositionAndOrientation(body, list(centre), [0.0, 0.0, 0.0, 1.0], physicsClientId=self.client)
        p.resetBasePositionAndOrientation(twin, list(centre), [0.0, 0.0, 0.0, 1.0], physicsClientId=self.render_client)
        p.changeVisualShape(twin, -1, rgbaColor=[*rgb, 1.0], physicsClientId=self.render_client)
        self._in_use.add(body)
        return body

    def _park_all(self) -> None:
        """Move every pooled body out of the scene (below the table, beyond the camera's far plane)."""
        for i, body in enumerate(sorted(self._in_use)):
            spot = [0.0, 0.2 * i, _PARKING_Z_M]
            p.resetBasePositionAndOrientation(body, spot, [0.0, 0.0, 0.0, 1.0], physicsClientId=self.client)
            p.resetBasePositionAndOrientation(self._twins[body][0], spot, [0.0, 0.0, 0.0, 1.0],
                                              physicsClientId=self.render_client)
        self._in_use.clear()

    def segmentation_to_bodies(self, seg: np.ndarray) -> np.ndarray:
        """Render-client body ids (a segmentation mask) to physics-client ids (-1 = background)."""
        seg = np.asarray(seg)
        body = np.where(seg >= 0, seg & ((1 << 24) - 1), -1)
        lut = np.full(max(self._physics_id, default=0) + 2, -1, dtype=np.int64)
        for twin, phys in self._physics_id.items():
            lut[twin] = phys
        return np.where(body >= 0, lut[np.clip(body, 0, lut.size - 1)], -1)


def _free_anchors(free: np.ndarray, h: int, w: int) -> np.ndarray:
    """Flat (row * cols + col) top-left anchors where an ``h`` x ``w`` block rectangle is entirely free."""
    rows, cols = free.shape
    if h > rows or w > cols:
        return np.empty(0, dtype=np.int64)
    window = np.lib.stride_tricks.sliding_window_view(free, (h, w)).all(axis=(2, 3))
    r, c = np.nonzero(window)
    return r * cols + c


def _disconnect(*clients: int) -> None:
    for client in clients:
        with contextlib.suppress(p.error):  # already gone (interpreter shutdown)
            p.disconnect(physicsClientId=client)


def _fmt(xyz: tuple[float, ...] | np.ndarray) -> str:
    return "(" + ", ".join(f"{float(v):.3f}" for v in xyz) + ") m"
