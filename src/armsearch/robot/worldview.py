"""What the arm, the cameras and the scenes of the pybullet world see of it: :class:`WorldView`.

:class:`armsearch.robot.world.PybulletWorld` builds a :class:`~armsearch.robot.arm.PandaArm`, the cameras
of :mod:`armsearch.robot.camera` and a :class:`~armsearch.robot.scene.Scene`, each holding the world. They
type it with these protocols, which the world satisfies structurally, so that none of them imports
:mod:`armsearch.robot.world` (no import circle). A scene also registers bodies with the world: that part is
:class:`armsearch.robot.scene.Stage`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

import numpy as np

if TYPE_CHECKING:
    from armsearch.robot.geometry import TableFrame
    from armsearch.search.structured import SearchModel


class WorldSettings(Protocol):
    """The settings of :class:`armsearch.robot.world.WorldConfig` the parts read (metres, RGB in [0, 1])."""

    @property
    def velocity_scaling(self) -> float: ...
    @property
    def camera_offset_m(self) -> float: ...
    @property
    def ik_tolerance_m(self) -> float: ...
    @property
    def ik_tolerance_deg(self) -> float: ...
    @property
    def table_top_m(self) -> float: ...
    @property
    def table_margin_m(self) -> float: ...
    @property
    def near_m(self) -> float: ...
    @property
    def far_m(self) -> float: ...
    @property
    def shadows(self) -> bool: ...
    @property
    def object_height_m(self) -> float: ...
    @property
    def object_rgb(self) -> tuple[float, float, float]: ...
    @property
    def pin_rgb(self) -> tuple[float, float, float]: ...
    @property
    def n_distractors(self) -> int: ...
    @property
    def decoy(self) -> str: ...


class WorldLight(Protocol):
    """The TINY renderer's light of the current placement."""

    @property
    def direction(self) -> tuple[float, float, float]: ...
    @property
    def colour(self) -> tuple[float, float, float]: ...
    @property
    def ambient(self) -> float: ...
    @property
    def diffuse(self) -> float: ...
    @property
    def specular(self) -> float: ...


class FaultSwitch(Protocol):
    """Injected faults (:class:`armsearch.robot.world.Faults`)."""

    def take(self, kind: str) -> bool:
        """Consume one pending fault of ``kind``; whether there was one."""
        ...


class CameraMount(Protocol):
    """What carries the eye-in-hand camera (the arm)."""

    def camera_state(self) -> tuple[np.ndarray, np.ndarray]:
        """The camera's position (3,) and orientation matrix (3, 3) now."""
        ...


class WorldView(Protocol):
    """The world as the arm, the cameras and the scenes read it: pybullet clients, settings, table frame,
    light, faults, the clock and the known object's state."""

    @property
    def client(self) -> int: ...
    @property
    def render_client(self) -> int: ...
    @property
    def search(self) -> SearchModel: ...
    @property
    def config(self) -> WorldSettings: ...
    @property
    def frame(self) -> TableFrame: ...
    @property
    def motion_axis(self) -> str: ...
    @property
    def light(self) -> WorldLight: ...
    @property
    def faults(self) -> FaultSwitch: ...
    @property
    def arm(self) -> CameraMount: ...
    @property
    def now_s(self) -> float: ...
    @property
    def object_body(self) -> int | None: ...
    @property
    def object_gone(self) -> bool: ...
    @property
    def other_bodies(self) -> dict[int, str]: ...

    def advance_to(self, t: float) -> None:
        """Run the clock to ``t`` seconds (never backwards)."""
        ...

    def object_passed(self, point_m: np.ndarray, margin_m: float = 0.03) -> bool:
        """Whether the known object can no longer reach ``point_m`` on its way."""
        ...

    def segmentation_to_bodies(self, seg: np.ndarray) -> np.ndarray:
        """Render-client body ids (a segmentation mask) to physics-client ids (-1 = background)."""
        ...
