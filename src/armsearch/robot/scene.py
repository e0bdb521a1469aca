"""What stands on the lattice of the pybullet world: the table, the conveyor, the railway gap.

Silaghi and Zheng, "POMDPs for Robotic Arm Search and Reach to Known Objects", name three settings:
an office table, a production line with a misplaced box, and the pin of a pin-and-link coupler between
two railway carriages "being slowly pushed by its engine". One :class:`Scene` each:

* :class:`TableScene` (``"table"``): the known box on its blocks; distractors (boxes, cylinders,
  spheres, a twin box of the object's size, in other colours) and a same-colour *decoy* of a very
  different size (a 1.5 cm cube or a flat 3 x 3-block plate) on other blocks.
* :class:`ConveyorScene` (``"conveyor"``): the table is a grey PVC belt between two aluminium side
  rails, with dark transverse markings every 10 cm; the box and the same distractors ride it. The belt
  markings, the box and the distractors all move at the belt speed (the box's).
* :class:`RailwayScene` (``"railway"``): a ballast bed with concrete sleepers and two rails along the
  motion axis; two carriage ends (rust-red, taller than the coupler) facing each other across a 20 cm
  gap, their buffers meeting in the middle, and between them a pin-and-link coupler: a drawbar pocket
  on each end, the link, and a pin through each pocket. The known object is the head of the trailing
  carriage's pin: a disc painted signal yellow (``WorldConfig.pin_rgb``) one block across, its top
  ``object_height_m`` above the ballast; the leading carriage's pin is bare steel and flush with its
  pocket. Everything but the track rolls at the carriage speed.

The world picks the scene by a rule any scenario can use (``WorldConfig.scene = "auto"``): a static
object is on a table; a drifting object of one block is a coupler pin in a railway gap; any other
drifting object rides a conveyor. :class:`KnownObject` tells the detector what to look for.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar, Literal, NamedTuple, Protocol

import numpy as np
import pybullet as p

from armsearch.robot.interfaces import RobotError
from armsearch.robot.worldview import WorldView

if TYPE_CHECKING:
    from armsearch.robot.bodies import BodyPool
    from armsearch.search.structured import SearchModel

SceneName = Literal["table", "conveyor", "railway"]
Vec3 = tuple[float, float, float]
#: Colours of the other-colour distractors (RGB in [0, 1]).
DISTRACTOR_COLOURS: dict[str, Vec3] = {
    "red": (0.80, 0.12, 0.10), "blue": (0.12, 0.25, 0.80), "yellow": (0.85, 0.78, 0.12),
    "orange": (0.90, 0.45, 0.08), "purple": (0.50, 0.15, 0.60), "white": (0.85, 0.85, 0.85),
}
DISTRACTOR_KINDS = ("box", "cylinder", "sphere", "twin-box")
TABLE_RGB: Vec3 = (0.55, 0.45, 0.35)
BELT_RGB: Vec3 = (0.50, 0.52, 0.55)
BALLAST_RGB: Vec3 = (0.50, 0.47, 0.42)
_DECOY_CUBE_M = 0.015
_PLATE_HEIGHT_M = 0.005
# Distractor sizes (metres) come from these few values so that the body pool stays small.
_BOX_SIDES_M = (0.02, 0.03, 0.04)
_HEIGHTS_M = (0.015, 0.03, 0.045)
_RADII_M = (0.01, 0.015, 0.02)
# the conveyor
_RAIL_RGB: Vec3 = (0.72, 0.72, 0.75)
_MARK_RGB: Vec3 = (0.28, 0.28, 0.30)
_MARK_PERIOD_M = 0.10
_MARK_WIDTH_M = 0.008
# the railway (metres; "along" is the motion axis, "cross" the other table axis)
_CARRIAGE_RGB: Vec3 = (0.45, 0.20, 0.14)
_STEEL_RGB: Vec3 = (0.55, 0.55, 0.58)
_DARK_RGB: Vec3 = (0.12, 0.12, 0.13)
_SLEEPER_RGB: Vec3 = (0.62, 0.62, 0.60)
_GAP_M = 0.20
_PIN_FROM_FACE_M = 0.04
_CARRIAGE_HEIGHT_M = 0.06
_CARRIAGE_LENGTH_M = 1.2
_POCKET_TOP_M = 0.016


class KnownObject(NamedTuple):
    """The look of the known object, for the detector: ``shape`` ``"box"`` (a rectangle from above) or
    ``"disc"``, ``size_m`` (length, width) seen from above, ``height_m`` of its top face above the table,
    and its colour (before jitter)."""

    shape: Literal["box", "disc"]
    size_m: tuple[float, float]
    height_m: float
    rgb: Vec3


class Distractor(NamedTuple):
    """A distractor: its kind, colour (as rendered, after jitter), centre (world, metres, where it was
    placed), the lattice blocks it stood on then, its size (x, y, z extents in metres) and its pybullet
    body id (as in :attr:`EyeInHandCamera.last_segmentation`)."""

    kind: str
    rgb: Vec3
    centre_m: Vec3
    blocks: tuple[int, ...]
    size_m: Vec3
    body: int


@dataclass(frozen=True)
class Footprint:
    """The known object's rectangle on the table at the placement (table frame, metres): its centre and
    half extents along the table's x and y."""

    centre_xy: tuple[float, float]
    half_xy: tuple[float, float]

    @property
    def centre(self) -> np.ndarray:
        return np.array(self.centre_xy)

    def blocks_mask(self, shape: tuple[int, int], block_m: float) -> np.ndarray:
        """Which blocks of a ``shape`` lattice the rectangle overlaps (more than a hair), (rows, cols) bool."""
        eps = 1e-6
        (cx, cy), (hx, hy) = self.centre_xy, self.half_xy
        c0, c1 = int(np.floor((cx - hx) / block_m + eps)), int(np.ceil((cx + hx) / block_m - eps))
        r0, r1 = int(np.floor((cy - hy) / block_m + eps)), int(np.ceil((cy + hy) / block_m - eps))
        mask = np.zeros(shape, dtype=bool)
        mask[max(r0, 0): max(r1, 0), max(c0, 0): max(c1, 0)] = True
        return mask


class Stage(WorldView, Protocol):
    """The world as a scene builds on it: :class:`~armsearch.robot.worldview.WorldView`, its body pool, and
    the registration of what the scene puts there (fixed bodies, riders, belt marks, distractors)."""

    @property
    def pool(self) -> BodyPool: ...

    def add_rider(self, body: int, centre: np.ndarray, *, kind: str | None = None,
                  orientation: tuple[float, float, float, float] | None = None) -> None:
        """``body`` (placed at ``centre`` at time 0) moves with the object; ``kind`` names it for contacts."""
        ...

    def add_fixed(self, body: int, kind: str) -> None:
        """A fixed body of the scene the arm may touch, named ``kind``."""
        ...

    def add_mark(self, body: int, along_m: float, span: tuple[float, float]) -> None:
        """A belt marking at ``along_m`` along the axis at time 0, wrapping round within ``span``."""
        ...

    def add_distractor(self, distractor: Distractor) -> None: ...

    def jitter_rgb(self, rgb: tuple[float, ...], rng: np.random.Generator) -> Vec3:
        """``rgb`` with the world's colour jitter."""
        ...


def scene_name(search: SearchModel, requested: str = "auto") -> SceneName:
    """The scene of a scenario: ``requested``, or by the rule of the module docstring for ``"auto"``."""
    if requested != "auto":
        return requested  # type: ignore[return-value]
    if search.is_static:
        return "table"
    return "railway" if tuple(search.placements.size_blocks) == (1, 1) else "conveyor"


class Scene:
    """One setting of the world: ``dress()`` builds its fixed bodies once; per placement ``place_object``
    puts the known object (and what rides with it) on its footprint and ``scatter`` the distractors on
    free blocks, each registering the bodies that move with the object (``world.add_rider``)."""

    name: ClassVar[SceneName]
    surface_rgb: ClassVar[Vec3] = TABLE_RGB

    def __init__(self, world: Stage) -> None:
        self.world = world
        self.dress()

    def dress(self) -> None:
        """The fixed bodies of the scene (the table itself is the world's)."""

    def _fixed_box(self, along: float, cross: float, half: tuple[float, float, float], rgb: Vec3, z: float,
                   kind: str, *, collide: bool = True) -> int:
        """A permanent box at (along, cross) and height ``z`` with half extents in (along, cross, up)."""
        world = self.world
        centre = world.frame.to_world(_table_xy(world, along, cross))
        centre[2] = z
        body = world.pool.create("box", _table_half(world, half), rgb, tuple(centre), world.frame.quaternion,
                                 collide=collide)
        if collide:
            world.add_fixed(body, kind)
        return body

    def known(self) -> KnownObject:
        cfg, search = self.world.config, self.world.search
        b = search.lattice.block_m
        length, width = search.placements.size_blocks
        return KnownObject("box", (length * b, width * b), cfg.object_height_m, tuple(cfg.object_rgb))

    def place_object(self, footprint: Footprint, rgb: Vec3, rng: np.random.Generator) -> int:
        """The known box on ``footprint``; returns its body."""
        world = self.world
        centre = world.frame.to_world(footprint.centre)
        centre[2] += world.config.object_height_m / 2
        hx, hy = footprint.half_xy
        body = world.pool.acquire("box", (hx, hy, world.config.object_height_m / 2), rgb, tuple(centre),
                                  world.frame.quaternion)
        world.add_rider(body, centre)
        return body

    def scatter(self, free: np.ndarray, rng: np.random.Generator) -> None:
        """The decoy and ``n_distractors`` distractors on free blocks (each a rider)."""
        world = self.world
        cfg, b = world.config, world.search.lattice.block_m
        size = world.search.placements.size_blocks
        # the decoy first: a 3 x 3 plate needs the room before the others fragment the free blocks
        specs: list[tuple[str, tuple[float, ...]]] = []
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
            rgb = world.jitter_rgb(base_rgb, rng)
            half = _distractor_half(kind, fh, fw, b, cfg.object_height_m, rng)
            slack = np.maximum(np.array([fw * b / 2 - half[0], fh * b / 2 - half[1]]) - 0.002, 0.0)
            offset = rng.uniform(-slack, slack)
            xy = np.array([(c0 + fw / 2) * b, (r0 + fh / 2) * b]) + offset
            centre = world.frame.to_world(xy)
            centre[2] += half[2]
            shape = "cylinder" if kind == "cylinder" else "sphere" if kind == "sphere" else "box"
            body = world.pool.acquire(shape, half, rgb, tuple(centre), world.frame.quaternion)
            world.add_rider(body, centre, kind=kind)
            blocks = tuple(int(r * free.shape[1] + c) for r in range(r0, r0 + fh) for c in range(c0, c0 + fw))
            world.add_distractor(Distractor(kind, rgb, (float(centre[0]), float(centre[1]), float(centre[2])),
                                            blocks, (2 * half[0], 2 * half[1], 2 * half[2]), body))


class TableScene(Scene):
    """The known box and distractors on a wooden table (the seed paper's office setting)."""

    name = "table"


class ConveyorScene(Scene):
    """A belt between side rails, transverse markings moving with it; the box and distractors ride it."""

    name = "conveyor"
    surface_rgb = BELT_RGB

    def dress(self) -> None:
        world = self.world
        along, cross = _extents(world)
        margin = world.config.table_margin_m
        top = world.config.table_top_m
        for c in (-0.015, cross + 0.015):  # the side rails, just outside the lattice
            self._fixed_box(along / 2, c, (along / 2 + margin, 0.01, 0.01), _RAIL_RGB, top + 0.01, "rail")
        count = int(np.ceil((along + 2 * margin) / _MARK_PERIOD_M))
        span = (-margin, -margin + count * _MARK_PERIOD_M)
        for k in range(count):
            a = -margin + (k + 0.5) * _MARK_PERIOD_M
            body = self._fixed_box(a, cross / 2, (_MARK_WIDTH_M / 2, cross / 2, 0.0005), _MARK_RGB, top + 0.0005,
                                   "mark", collide=False)
            world.add_mark(body, a, span)


class RailwayScene(Scene):
    """Two carriage ends with buffers and a pin-and-link coupler between them, on a track."""

    name = "railway"
    surface_rgb = BALLAST_RGB

    def dress(self) -> None:
        world = self.world
        along, cross = _extents(world)
        margin, top = world.config.table_margin_m, world.config.table_top_m
        for a in np.arange(-margin + 0.05, along + margin, 0.15):  # concrete sleepers across the track
            self._fixed_box(float(a), cross / 2, (0.025, cross / 2 + 0.06, 0.003), _SLEEPER_RGB, top + 0.003,
                            "sleeper")
        for c in (-0.03, cross + 0.03):  # the rails
            self._fixed_box(along / 2, c, (along / 2 + margin, 0.005, 0.006), _STEEL_RGB, top + 0.012, "rail")

    def known(self) -> KnownObject:
        cfg, b = self.world.config, self.world.search.lattice.block_m
        return KnownObject("disc", (b, b), cfg.object_height_m, tuple(cfg.pin_rgb))

    def place_object(self, footprint: Footprint, rgb: Vec3, rng: np.random.Generator) -> int:
        """The coupler with the painted pin head on ``footprint``, and the two carriage ends; the pin head.

        Along the motion axis (from the pin's centre): the trailing carriage's end face 4 cm behind, its
        drawbar pocket reaching into the gap under the pin; the leading carriage's face 20 cm ahead of the
        trailing one's, with its pocket and a flush, bare pin 12 cm ahead; the link between the pins; the
        buffers of both ends meeting in the middle of the gap, outside the lattice. Nothing in the gap ahead
        of the painted head stands higher than the pocket and the flush pin (1.8 cm), so fingertips that
        wait there above that height meet the head first."""
        world = self.world
        cfg = world.config
        _, cross = _extents(world)
        pin_a, pin_c = _along_cross(world, footprint.centre)
        top = cfg.table_top_m
        radius = 0.5 * world.search.lattice.block_m
        up_face = pin_a - _PIN_FROM_FACE_M
        down_face = up_face + _GAP_M
        other_a = down_face - _PIN_FROM_FACE_M
        for a0, a1 in ((up_face - _CARRIAGE_LENGTH_M, up_face), (down_face, down_face + _CARRIAGE_LENGTH_M)):
            self._part("box", (a0 + a1) / 2, cross / 2, ((a1 - a0) / 2, cross / 2 + 0.08, _CARRIAGE_HEIGHT_M / 2),
                       _CARRIAGE_RGB, top + _CARRIAGE_HEIGHT_M / 2, "carriage")
        buffer = (_GAP_M / 2 - 0.008) / 2  # half the length of a buffer's body: the heads meet mid-gap
        for face, sign in ((up_face, 1.0), (down_face, -1.0)):
            for c in (cross / 2 - 0.11, cross / 2 + 0.11):
                self._part("cylinder", face + sign * buffer, c, (0.018, 0.018, buffer), _DARK_RGB, top + 0.035,
                           "buffer", along=True)
                self._part("cylinder", face + sign * (2 * buffer + 0.004), c, (0.028, 0.028, 0.004), _STEEL_RGB,
                           top + 0.035, "buffer", along=True)
            self._part("box", face + sign * 0.03, pin_c, (0.03, 0.016, _POCKET_TOP_M / 2), _STEEL_RGB,
                       top + _POCKET_TOP_M / 2, "pocket")
        self._part("box", (pin_a + other_a) / 2, pin_c, ((other_a - pin_a) / 2, 0.008, 0.004), _DARK_RGB,
                   top + _POCKET_TOP_M - 0.008, "link")
        self._part("cylinder", other_a, pin_c, (0.8 * radius, 0.8 * radius, 0.001), _STEEL_RGB,
                   top + _POCKET_TOP_M + 0.001, "pin")
        head = (cfg.object_height_m - _POCKET_TOP_M) / 2
        centre = world.frame.to_world(_table_xy(world, pin_a, pin_c))
        centre[2] = top + _POCKET_TOP_M + head
        body = world.pool.acquire("cylinder", (radius, radius, head), rgb, tuple(centre), world.frame.quaternion)
        world.add_rider(body, centre)
        return body

    def scatter(self, free: np.ndarray, rng: np.random.Generator) -> None:
        """Nothing else lies in a railway gap."""

    def _part(self, shape: str, a: float, c: float, half: tuple[float, float, float], rgb: Vec3, z: float,
              kind: str, *, along: bool = False) -> int:
        """A body of the train at (along ``a``, cross ``c``) and height ``z``: half extents in (along, cross,
        up) for a box, a cylinder upright or (``along``) lying along the motion axis."""
        world = self.world
        centre = world.frame.to_world(_table_xy(world, a, c))
        centre[2] = z
        orientation = world.frame.quaternion
        if shape == "box":
            half = _table_half(world, half)
        if along:  # the cylinder's z axis turned onto the motion axis
            tilt = (0.0, np.pi / 2, 0.0) if world.motion_axis == "cols" else (-np.pi / 2, 0.0, 0.0)
            orientation = p.multiplyTransforms([0, 0, 0], orientation, [0, 0, 0], p.getQuaternionFromEuler(tilt))[1]
        body = world.pool.acquire(shape, half, rgb, tuple(centre), tuple(orientation))
        world.add_rider(body, centre, kind=kind, orientation=tuple(orientation))
        return body


def _extents(world: WorldView) -> tuple[float, float]:
    """The lattice's length along the motion axis and across it (metres)."""
    lat = world.search.lattice
    along, cross = lat.cols * lat.block_m, lat.rows * lat.block_m
    return (along, cross) if world.motion_axis == "cols" else (cross, along)


def _table_xy(world: WorldView, along: float, cross: float) -> np.ndarray:
    """Table-frame (x, y) of (along, cross) coordinates."""
    return np.array([along, cross]) if world.motion_axis == "cols" else np.array([cross, along])


def _table_half(world: WorldView, half: tuple[float, float, float]) -> tuple[float, float, float]:
    """Half extents in (along, cross, up) as table (x, y, z) half extents."""
    return half if world.motion_axis == "cols" else (half[1], half[0], half[2])


def _along_cross(world: WorldView, xy: np.ndarray) -> tuple[float, float]:
    return (float(xy[0]), float(xy[1])) if world.motion_axis == "cols" else (float(xy[1]), float(xy[0]))


def _distractor_half(kind: str, fh: int, fw: int, b: float, object_height: float, rng: np.random.Generator
                     ) -> tuple[float, float, float]:
    """Half extents of a distractor of ``kind`` on an ``fh`` x ``fw``-block area (draws its sizes)."""
    if kind == "twin-box":
        return (fw * b / 2, fh * b / 2, object_height / 2)
    if kind == "decoy-plate":
        return (1.5 * b, 1.5 * b, _PLATE_HEIGHT_M / 2)
    if kind == "decoy-cube":
        return (_DECOY_CUBE_M / 2,) * 3
    if kind == "box":
        sx, sy = (float(x) for x in rng.choice(_BOX_SIDES_M, size=2))
        sz = float(rng.choice(_HEIGHTS_M))
        return (sx / 2, sy / 2, sz / 2)
    if kind == "cylinder":
        r, hz = float(rng.choice(_RADII_M)), float(rng.choice(_HEIGHTS_M))
        return (r, r, hz / 2)
    r = float(rng.choice(_RADII_M))
    return (r, r, r)


def _free_anchors(free: np.ndarray, h: int, w: int) -> np.ndarray:
    """Flat (row * cols + col) top-left anchors where an ``h`` x ``w`` block rectangle is entirely free."""
    rows, cols = free.shape
    if h > rows or w > cols:
        return np.empty(0, dtype=np.int64)
    window = np.lib.stride_tricks.sliding_window_view(free, (h, w)).all(axis=(2, 3))
    r, c = np.nonzero(window)
    return r * cols + c


#: The scenes by name.
SCENES: dict[str, type[Scene]] = {"table": TableScene, "conveyor": ConveyorScene, "railway": RailwayScene}
