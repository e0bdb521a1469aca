"""A simulated eye-in-hand arm for Silaghi and Zheng, "POMDPs for Robotic Arm Search and Reach to Known
Objects": a pybullet Franka Panda over a table, a conveyor or a railway gap holding the known object,
with a world clock, distractors, and jittered colours and lighting.

:class:`PybulletWorld` implements the robot-layer contract of :mod:`armsearch.robot.interfaces` with
the arm of :mod:`armsearch.robot.arm` (IK moves charged their joint-space time, the push), the cameras
of :mod:`armsearch.robot.camera` (eye-in-hand pictures, a third-person view) and the scenes of
:mod:`armsearch.robot.scene` (table, conveyor, railway), built from the bodies of
:mod:`armsearch.robot.bodies`. They hold the world typed as :class:`armsearch.robot.worldview.WorldView`
(a scene as :class:`armsearch.robot.scene.Stage`), which it satisfies structurally: none imports this module.

Conventions (shared with :mod:`armsearch.robot.geometry`): world frame = the Panda's base frame, the
table top at ``table_top_m``, the lattice centred on ``table_centre_xy_m`` and turned by
``table_yaw_deg`` (a moving scene's belt or track runs past the arm, across its front). The camera sits
on the hand's z axis ``camera_offset_m`` below the ``panda_hand`` origin, just below the fingertips (the
closed fingers end 0.1165 m below the hand), so hand and fingers are behind the image plane and never in
the picture; it looks straight down, the image top along the table's +y axis.

The clock. :meth:`PybulletWorld.place` puts the object of a hypothesis at its place at time 0: for a
drifting scenario at its continuous position (``motion.along_blocks``, the phase included) with its
speed. :meth:`PybulletWorld.advance_to` moves everything that rides with the object (the box and the
distractors on the belt and the belt's markings; the carriages, buffers and coupler) at that speed,
kinematically; :attr:`PybulletWorld.truth` is the hypothesis of the current continuous state (the
nearest position along the object's line of hypotheses, same speed), "gone" once the object has passed
the downstream edge of the lattice by more than half a block (``Motion``'s convention). A static
scenario never moves. Per placement the colours (+-10 % per channel, with ``jitter``) and the lighting
of pybullet's TINY renderer (a coarse ``dim`` / ``normal`` / ``bright`` draw with jittered direction and
coefficients) are drawn too.

Fault injection: :attr:`PybulletWorld.faults` (a :class:`Faults`) makes the next IK move, reach,
capture or detection fail, for the executive's tests.
"""

from __future__ import annotations

import contextlib
import weakref
from dataclasses import dataclass, replace
from types import TracebackType
from typing import Literal

import numpy as np
import pybullet as p
import pybullet_data

from armsearch.robot import geometry
from armsearch.robot.arm import FINGERTIP_BELOW_HAND_M, PandaArm
from armsearch.robot.bodies import BodyPool
from armsearch.robot.camera import EyeInHandCamera, SceneCamera
from armsearch.robot.interfaces import CameraPose, DetectorFault, Intrinsics, RobotError
from armsearch.robot.scene import (
    SCENES,
    Distractor,
    Footprint,
    KnownObject,
    scene_name,
)
from armsearch.search.structured import SearchModel
from armsearch.search.timing import Timing

__all__ = ["LIGHTING", "Faults", "PybulletWorld", "WorldConfig", "WorldConfigError"]

#: Lighting draws: label -> (probability, brightness scale range) applied to ambient and diffuse.
LIGHTING: dict[str, tuple[float, tuple[float, float]]] = {
    "dim": (0.25, (0.45, 0.65)), "normal": (0.5, (0.85, 1.05)), "bright": (0.25, (1.2, 1.4)),
}
_AMBIENT, _DIFFUSE, _SPECULAR = 0.6, 0.35, 0.02  # near the TINY renderer's defaults (0.6, 0.35, 0.05)
Vec3 = tuple[float, float, float]


class WorldConfigError(RobotError, ValueError):
    """A :class:`WorldConfig` value is out of range."""


@dataclass(frozen=True)
class WorldConfig:
    """Settings of the simulated world (metres, seconds, RGB in [0, 1]).

    ``scene``: ``"table"``, ``"conveyor"``, ``"railway"`` or ``"auto"`` (static: table; a drifting
    one-block object: railway; any other drifting object: conveyor). ``table_yaw_deg`` turns the
    lattice about the vertical (None: 90 degrees for a drifting scenario, so that the belt or track runs
    past the arm, 0 for a static one). ``decoy`` is the same-colour object of a very different size the
    detector must reject on a table or a belt: ``"cube"`` (a 1.5 cm cube), ``"plate"`` (a flat 3 x
    3-block plate, 5 mm thick) or ``"none"``. ``object_rgb`` paints the box, ``pin_rgb`` the coupler's pin
    head. ``camera_offset_m`` puts the camera that far below the ``panda_hand`` origin along the hand's z
    axis; it must clear the fingertips (0.1165 m) so that the fingers stay out of the picture.
    ``table_margin_m`` is the table beyond the lattice on every side (the widest zoom looks past the
    lattice edge). ``velocity_scaling`` is the fraction of the Panda's joint velocity and acceleration
    limits its moves use; ``scene_pixels`` the (width, height) of the third-person view. ``settle_s``,
    ``capture_s`` and ``detect_s`` are the arm's settling after a move, the camera's capture and the
    detector's seconds (None: the scenario's ``[timing]`` values): the world's own, whatever timing a
    planning model assumes.
    """

    pixels: int = 96
    table_centre_xy_m: tuple[float, float] = (0.5, 0.0)
    table_top_m: float = 0.0
    table_margin_m: float = 0.15
    table_yaw_deg: float | None = None
    scene: Literal["auto", "table", "conveyor", "railway"] = "auto"
    object_height_m: float = 0.03
    object_rgb: tuple[float, float, float] = (0.1, 0.7, 0.15)
    pin_rgb: tuple[float, float, float] = (0.95, 0.75, 0.05)
    n_distractors: int = 3
    decoy: Literal["cube", "plate", "none"] = "cube"
    jitter: bool = True
    ik_tolerance_m: float = 0.01
    ik_tolerance_deg: float = 3.0
    camera_offset_m: float = 0.12
    near_m: float = 0.01
    far_m: float = 2.0
    shadows: bool = False
    velocity_scaling: float = 0.5
    scene_pixels: tuple[int, int] = (200, 150)
    settle_s: float | None = None
    capture_s: float | None = None
    detect_s: float | None = None

    def __post_init__(self) -> None:
        problems = []
        if int(self.pixels) != self.pixels or self.pixels < 8:
            problems.append(f"pixels must be an integer >= 8, got {self.pixels}")
        if not (self.object_height_m > 0 and self.table_margin_m >= 0):
            problems.append("object_height_m must be > 0 and table_margin_m >= 0, got "
                            f"{self.object_height_m} and {self.table_margin_m}")
        for name in ("object_rgb", "pin_rgb"):
            rgb = getattr(self, name)
            if len(rgb) != 3 or not all(0.0 <= c <= 1.0 for c in rgb):
                problems.append(f"{name} must be three values in [0, 1], got {rgb}")
        if int(self.n_distractors) != self.n_distractors or self.n_distractors < 0:
            problems.append(f"n_distractors must be an integer >= 0, got {self.n_distractors}")
        if self.decoy not in ("cube", "plate", "none"):
            problems.append(f"decoy must be 'cube', 'plate' or 'none', got {self.decoy!r}")
        if self.scene not in ("auto", "table", "conveyor", "railway"):
            problems.append(f"scene must be 'auto', 'table', 'conveyor' or 'railway', got {self.scene!r}")
        if not (self.ik_tolerance_m > 0 and self.ik_tolerance_deg > 0):
            problems.append(f"ik_tolerance_m and ik_tolerance_deg must be > 0, got {self.ik_tolerance_m} and "
                            f"{self.ik_tolerance_deg}")
        if self.camera_offset_m < FINGERTIP_BELOW_HAND_M:
            problems.append(f"camera_offset_m = {self.camera_offset_m} m would put the fingers (down to "
                            f"{FINGERTIP_BELOW_HAND_M} m below the hand) in the picture; use >= "
                            f"{FINGERTIP_BELOW_HAND_M}")
        if not 0 < self.near_m < self.far_m:
            problems.append(f"need 0 < near_m < far_m, got {self.near_m} and {self.far_m}")
        for name in ("settle_s", "capture_s", "detect_s"):
            value = getattr(self, name)
            if value is not None and not (np.isfinite(value) and value >= 0):
                problems.append(f"{name} must be None or seconds >= 0, got {value}")
        if not 0 < self.velocity_scaling <= 1:
            problems.append(f"velocity_scaling is a fraction of the Panda's limits in (0, 1], got "
                            f"{self.velocity_scaling}")
        if problems:
            raise WorldConfigError("WorldConfig: " + "; ".join(problems))


@dataclass
class Faults:
    """Fault injection for tests: each counter makes that many next calls fail, one failure per call.

    ``ik``: :meth:`PandaArm.move_camera` raises :class:`UnreachablePose`; ``reach``: :meth:`PandaArm.reach`
    and :meth:`PandaArm.intercept` raise :class:`ArmFault`; ``black_image`` / ``empty_image``:
    :meth:`EyeInHandCamera.capture` gets an all-black / a 0 x 0 picture (and so raises
    :class:`CameraFault`); ``detector``: for a detector wrapper, which calls :meth:`raise_if` with
    ``"detector"`` (raises :class:`DetectorFault`).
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
class Lighting:
    """The TINY renderer's light of the current placement (``label`` is the coarse draw)."""

    label: str = "normal"
    direction: tuple[float, float, float] = (0.3, 0.2, 1.0)
    ambient: float = _AMBIENT
    diffuse: float = _DIFFUSE
    specular: float = _SPECULAR
    colour: tuple[float, float, float] = (1.0, 1.0, 1.0)


@dataclass(frozen=True)
class Track:
    """Where the placed hypothesis goes: its line of hypotheses (same speed, shape and cross position;
    ``start`` .. ``start + length - 1``), positions per block, the anchor along the axis at time 0 (blocks)
    and the speed (m/s). ``hypothesis`` is what was placed (absent, gone or static: it never changes)."""

    hypothesis: int
    moving: bool = False
    start: int = 0
    length: int = 0
    resolution: int = 1
    along0: float = 0.0
    speed_m_s: float = 0.0
    block_m: float = 1.0
    gone: int = -1

    @classmethod
    def of(cls, search: SearchModel, hypothesis: int, offset: float = 0.0) -> Track:
        """The track of ``hypothesis``, its anchor ``offset`` (in 1 / resolution of a block, in [-0.5, 0.5))
        from the hypothesis' position."""
        motion = search.motion
        if motion.is_static or hypothesis >= motion.n_live:
            return cls(hypothesis)
        h = np.array([hypothesis])
        along0 = float(motion.along_blocks(h)[0])
        r = motion.resolution
        placement = int(motion.placement[hypothesis])
        pl, lat = search.placements, search.lattice
        size = int(pl.width[placement]) if motion.axis == "cols" else int(pl.height[placement])
        n_along = (lat.cols if motion.axis == "cols" else lat.rows) - size + 1
        u0 = int(np.floor((along0 + 0.5) * r))
        return cls(hypothesis, True, hypothesis - u0, n_along * r, r, along0 + offset / r,
                   float(motion.speeds_of(h)[0]), lat.block_m, int(search.gone_index))  # type: ignore[arg-type]

    def along(self, t: float) -> float:
        """The anchor along the axis at time ``t`` (blocks; block centres at integers)."""
        return self.along0 + self.speed_m_s * t / self.block_m

    def truth(self, t: float) -> int:
        if not self.moving:
            return self.hypothesis
        u = int(np.floor((self.along(t) + 0.5) * self.resolution))
        return self.gone if u >= self.length else self.start + max(u, 0)


class PybulletWorld:
    """A Panda and the scene of ``search`` (table, conveyor or railway, :mod:`armsearch.robot.scene`) in
    its own two headless pybullet clients (``client`` for physics, ``render_client`` for pictures; several
    worlds may coexist), with a clock (:attr:`now_s`, :meth:`advance_to`). ``seed`` seeds the draws of
    :meth:`place` when it is given no ``rng``."""

    def __init__(self, search: SearchModel, config: WorldConfig | None = None, *, seed: int = 0) -> None:
        self.search = search
        self.config = cfg = config if config is not None else WorldConfig()
        self.scene_name = scene_name(search, cfg.scene)
        yaw = cfg.table_yaw_deg if cfg.table_yaw_deg is not None else (0.0 if search.is_static else 90.0)
        self.frame = geometry.TableFrame.centred_at(search, cfg.table_centre_xy_m, cfg.table_top_m, yaw)
        self.motion_axis = search.motion.axis
        self.faults = Faults()
        self._rng = np.random.default_rng(seed)
        self.client = p.connect(p.DIRECT)
        self.render_client = p.connect(p.DIRECT)
        self._finalizer = weakref.finalize(self, _disconnect, self.client, self.render_client)
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=self.client)
        p.setGravity(0.0, 0.0, -9.81, physicsClientId=self.client)
        self.pool = BodyPool(self.client, self.render_client)
        self.light = Lighting()
        self.now_s = 0.0
        self.object_body: int | None = None
        self._fixed_kinds: dict[int, str] = {}  # the scene's fixed bodies -> kind
        self._moving_kinds: dict[int, str] = {}  # this placement's bodies other than the object -> kind
        self._distractors: list[Distractor] = []
        self._riders: list[tuple[int, np.ndarray, tuple[float, float, float, float]]] = []
        self._marks: list[tuple[int, np.ndarray, float, tuple[float, float]]] = []
        self._track = Track(search.absent_index)
        self._speed = 0.0
        self._object_rgb: Vec3 = tuple(cfg.object_rgb)  # type: ignore[assignment]
        self.arm = PandaArm(self)
        lat = search.lattice
        half = (lat.cols * lat.block_m / 2 + cfg.table_margin_m, lat.rows * lat.block_m / 2 + cfg.table_margin_m, 0.01)
        cx, cy = cfg.table_centre_xy_m
        scene_type = SCENES[self.scene_name]
        self.table_body = self.pool.create("box", half, scene_type.surface_rgb, (cx, cy, cfg.table_top_m - 0.01),
                                           self.frame.quaternion)
        self.scene = scene_type(self)
        self.camera = EyeInHandCamera(self, self.intrinsics(0))
        self._scene_camera: SceneCamera | None = None

    # -- lifecycle ------------------------------------------------------------------------------------------
    def close(self) -> None:
        """Disconnect the pybullet clients (idempotent)."""
        self._finalizer()

    def __enter__(self) -> PybulletWorld:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    # -- geometry of the viewpoints ---------------------------------------------------------------------------
    def viewpoint_pose(self, viewpoint: int) -> CameraPose:
        return geometry.viewpoint_pose(self.search, self.frame, viewpoint)

    @property
    def timing(self) -> Timing:
        """The world's own seconds: the scenario's ``[timing]`` with the config's ``settle_s``, ``capture_s``
        and ``detect_s`` where given (a move's travel is the arm's joint-space time, not this speed)."""
        cfg, timing = self.config, self.search.timing
        return replace(timing, **{name: getattr(cfg, name) for name in ("settle_s", "capture_s", "detect_s")
                                  if getattr(cfg, name) is not None})

    def home_pose(self) -> CameraPose:
        """The camera's pose at the start of a search: the planning model's home (``search.home_m``)."""
        home = self.search.home_m
        xyz = self.frame.to_world(np.asarray(home[:2], dtype=float))
        return CameraPose((float(xyz[0]), float(xyz[1]), self.frame.table_top_m + float(home[2])))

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

    def scene_image(self) -> np.ndarray:
        """A third-person picture of the arm and the scene now (RGB, ``config.scene_pixels``)."""
        if self._scene_camera is None:
            self._scene_camera = SceneCamera(self, *self.config.scene_pixels)
        return self._scene_camera.render()

    # -- the scene ----------------------------------------------------------------------------------------------
    @property
    def known_object(self) -> KnownObject:
        """The look of the known object (shape, size, top height, colour) the detector needs."""
        return self.scene.known()

    @property
    def truth(self) -> int:
        """The hypothesis of the current state (placement index, or (speed, placement, phase) of a drifting
        scenario; ``search.absent_index``, ``search.gone_index``)."""
        return self._track.truth(self.now_s)

    @property
    def object_gone(self) -> bool:
        """Whether the object has left the reachable zone (the truth is "gone")."""
        return self.search.gone_index is not None and self.truth == self.search.gone_index

    def object_passed(self, point_m: np.ndarray, margin_m: float = 0.03) -> bool:
        """Whether the known object can no longer reach the world point ``point_m`` on its way: absent, gone,
        or its rear edge more than ``margin_m`` past the point along the motion axis (simulation bookkeeping
        for a push that waits: nothing can touch the fingers after that)."""
        if self.object_body is None or self.object_gone:
            return True
        if not self._track.moving:
            return False
        axis = 0 if self.motion_axis == "cols" else 1
        rear_m = self._track.along(self.now_s) * self.search.lattice.block_m
        return bool(rear_m > float(self.frame.to_table(np.asarray(point_m, dtype=float))[axis]) + margin_m)

    @property
    def speed_m_s(self) -> float:
        """The speed of whatever rides with the object (the belt, the carriages), m/s."""
        return self._speed

    @property
    def object_centre_m(self) -> tuple[float, float, float] | None:
        """Centre of the known object's body now (world, metres), None when absent."""
        if self.object_body is None:
            return None
        pos, _ = p.getBasePositionAndOrientation(self.object_body, physicsClientId=self.client)
        return (float(pos[0]), float(pos[1]), float(pos[2]))

    @property
    def object_rgb(self) -> tuple[float, float, float]:
        """The object's colour as rendered (after jitter)."""
        return self._object_rgb

    @property
    def distractors(self) -> list[Distractor]:
        """The distractors of the current placement, the same-colour decoy (if any) first."""
        return list(self._distractors)

    @property
    def lighting(self) -> str:
        """The coarse label of the current lighting draw: ``"dim"``, ``"normal"`` or ``"bright"``."""
        return self.light.label

    def place(self, hypothesis: int, rng: np.random.Generator | None = None, *, within_cell: bool = False) -> None:
        """Put the object of ``hypothesis`` at its place at time 0 (or none for absent and gone), redraw the
        distractors on free blocks and, with ``jitter``, colours and lighting; a drifting scene gets the
        hypothesis' speed (absent, gone: one drawn from the speed prior). ``rng`` (default: the world's own,
        seeded generator) makes every draw. ``within_cell`` puts a drifting object anywhere (uniformly) among
        the positions whose nearest hypothesis is ``hypothesis``, not at its exact position (calibration:
        a moving object is seen at every position)."""
        search = self.search
        if not 0 <= int(hypothesis) < search.n_hypotheses:
            raise RobotError(f"place: hypothesis {hypothesis} is out of range 0..{search.n_hypotheses - 1} "
                             f"({search.placements.n_placements} placements, absent = {search.absent_index})")
        rng = self._rng if rng is None else rng
        self.pool.park_all()
        self.object_body, self._distractors, self._riders, self._moving_kinds = None, [], [], {}
        self.now_s = 0.0
        offset = float(rng.uniform(-0.5, 0.5)) if within_cell and not search.is_static else 0.0
        self._track = Track.of(search, int(hypothesis), offset)
        self._object_rgb = self.jitter_rgb(self.scene.known().rgb, rng)
        free = np.ones(search.lattice.shape, dtype=bool)
        footprint = self._footprint(int(hypothesis))
        if footprint is not None:
            free &= ~footprint.blocks_mask(search.lattice.shape, search.lattice.block_m)
            self.object_body = self.scene.place_object(footprint, self._object_rgb, rng)
        self.scene.scatter(free, rng)
        self._draw_lighting(rng)
        self.pool.recolour(self.table_body, self.jitter_rgb(self.scene.surface_rgb, rng))
        self._speed = self._track.speed_m_s
        if not search.is_static and not self._track.moving:
            self._speed = float(rng.choice(search.motion.speeds_m_s, p=search.motion.speed_probabilities))
        self._move_riders(force=True)

    def _footprint(self, hypothesis: int) -> Footprint | None:
        """The object's rectangle at time 0 (table frame), None when absent or gone."""
        search = self.search
        placement = int(search.motion.placement[hypothesis])
        if placement < 0:
            return None
        pl, b = search.placements, search.lattice.block_m
        top, left = float(pl.top[placement]), float(pl.left[placement])
        h, w = int(pl.height[placement]), int(pl.width[placement])
        if self._track.moving:
            if self.motion_axis == "cols":
                left = self._track.along0
            else:
                top = self._track.along0
        return Footprint(((left + w / 2) * b, (top + h / 2) * b), (w * b / 2, h * b / 2))

    # -- the clock ----------------------------------------------------------------------------------------------
    def advance_to(self, t: float) -> None:
        """Run the world's clock to ``t`` seconds (never backwards): what rides with the object moves."""
        if t > self.now_s:
            self.now_s = float(t)
            self._move_riders()

    def _move_riders(self, force: bool = False) -> None:
        if self._speed == 0.0 and not force:
            return
        axis = self.frame.axis_world(self.motion_axis)
        shift = self._speed * self.now_s
        for body, centre, orientation in self._riders:
            self.pool.move(body, centre + axis * shift, orientation)
        for body, centre, along0, (lo, hi) in self._marks:
            along = lo + (along0 - lo + shift) % (hi - lo)
            self.pool.move(body, centre + axis * (along - along0), self.frame.quaternion)

    # -- what scenes register ---------------------------------------------------------------------------------
    def add_rider(self, body: int, centre: np.ndarray, *, kind: str | None = None,
                  orientation: tuple[float, float, float, float] | None = None) -> None:
        """``body`` (placed at ``centre`` at time 0) moves with the object; ``kind`` names it for contacts."""
        self._riders.append((body, np.asarray(centre, dtype=float).copy(),
                             self.frame.quaternion if orientation is None else orientation))
        if kind is not None:
            self._moving_kinds[body] = kind

    def add_fixed(self, body: int, kind: str) -> None:
        """A fixed body of the scene the arm may touch (a rail, a sleeper), named ``kind``."""
        self._fixed_kinds[body] = kind

    @property
    def other_bodies(self) -> dict[int, str]:
        """The bodies other than the known object the arm may touch: body -> kind."""
        return self._fixed_kinds | self._moving_kinds

    def add_mark(self, body: int, along_m: float, span: tuple[float, float]) -> None:
        """A belt marking at ``along_m`` along the axis at time 0, wrapping round within ``span``."""
        pos, _ = p.getBasePositionAndOrientation(body, physicsClientId=self.client)
        self._marks.append((body, np.asarray(pos, dtype=float), float(along_m), span))

    def add_distractor(self, distractor: Distractor) -> None:
        self._distractors.append(distractor)

    def jitter_rgb(self, rgb: tuple[float, ...], rng: np.random.Generator) -> Vec3:
        """``rgb`` with +-10 % per channel (with ``config.jitter``; else as given)."""
        if not self.config.jitter:
            return (float(rgb[0]), float(rgb[1]), float(rgb[2]))
        out = np.clip(np.asarray(rgb, dtype=float) * rng.uniform(0.9, 1.1, size=3), 0.0, 1.0)
        return (float(out[0]), float(out[1]), float(out[2]))

    def _draw_lighting(self, rng: np.random.Generator) -> None:
        if not self.config.jitter:
            self.light = Lighting()
            return
        labels = list(LIGHTING)
        label = labels[int(rng.choice(len(labels), p=[LIGHTING[k][0] for k in labels]))]
        scale = rng.uniform(*LIGHTING[label][1])
        elevation, azimuth = np.radians(rng.uniform(55.0, 90.0)), rng.uniform(0.0, 2 * np.pi)
        direction = (np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation))
        tint = rng.uniform(0.95, 1.0, size=3)
        self.light = Lighting(label, tuple(float(x) for x in direction),  # type: ignore[arg-type]
                              _AMBIENT * scale * rng.uniform(0.9, 1.1), _DIFFUSE * scale * rng.uniform(0.9, 1.1),
                              _SPECULAR, tuple(float(x) for x in tint))  # type: ignore[arg-type]

    def segmentation_to_bodies(self, seg: np.ndarray) -> np.ndarray:
        """Render-client body ids (a segmentation mask) to physics-client ids (-1 = background)."""
        return self.pool.segmentation_to_bodies(seg)


def _disconnect(*clients: int) -> None:
    for client in clients:
        with contextlib.suppress(p.error):  # already gone (interpreter shutdown)
            p.disconnect(physicsClientId=client)

