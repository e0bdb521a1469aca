"""What a real arm plugs into: the ``Arm``, ``Camera`` and ``Detector`` protocols and their data.

As in Silaghi and Zheng, "POMDPs for Robotic Arm Search and Reach to Known Objects" (section 2), path
planning and collision avoidance stay in the arm driver: the executive only asks for a camera pose
over a block at a height, a picture, and a verdict on the picture. The pybullet world of
:mod:`armsearch.robot.world` implements all three; a real arm needs only these.

Frames: the world frame is the arm's base frame (metres, z up). The camera looks straight down; its
image ``u`` axis runs along the table's +x axis and ``v`` along its -y axis (image top = +y; the table
frame is the world's, or turned about z, see :mod:`armsearch.robot.geometry` for the table frame and
the pixel <-> table maps).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from armsearch.pomdp.errors import ArmsearchError


class RobotError(ArmsearchError):
    """A robot-layer failure a user or the executive can act on."""


class ArmFault(RobotError):  # noqa: N818 (fault is the robotics word)
    """The arm did not reach a commanded pose (IK failure, joint limits, collision, timeout)."""


class UnreachablePose(ArmFault):
    """No joint configuration puts the camera within tolerance of the pose."""


class CameraFault(RobotError):  # noqa: N818
    """The camera gave no usable picture (no frame, an empty or black image)."""


class DetectorFault(RobotError):  # noqa: N818
    """The detector failed on a picture."""


@dataclass(frozen=True)
class CameraPose:
    """A downward-looking camera at ``position_m`` (world frame, metres)."""

    position_m: tuple[float, float, float]

    @property
    def array(self) -> np.ndarray:
        return np.asarray(self.position_m, dtype=float)


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of a ``width`` x ``height`` image (pixels)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_fov(cls, width: int, height: int, vertical_fov_deg: float) -> Intrinsics:
        """Square pixels, principal point at the image centre (pybullet's projection model)."""
        f = (height / 2.0) / np.tan(np.radians(vertical_fov_deg) / 2.0)
        return cls(width, height, float(f), float(f), width / 2.0, height / 2.0)

    @property
    def vertical_fov_deg(self) -> float:
        return float(np.degrees(2.0 * np.arctan((self.height / 2.0) / self.fy)))


@dataclass(frozen=True)
class CameraImage:
    """One picture: ``rgb`` (height, width, 3) uint8, taken with ``intrinsics`` from ``pose``."""

    rgb: np.ndarray = field(repr=False)
    intrinsics: Intrinsics
    pose: CameraPose


@dataclass(frozen=True)
class Detection:
    """The detector's verdict: O1 (``seen``) or O2, its confidence P(object in picture | cues), and the
    lattice blocks (flat indices) the detected pixels fall on, with the pixel count on each."""

    seen: bool
    confidence: float
    blocks: tuple[int, ...] = ()
    pixels: tuple[int, ...] = ()
    cues: dict[str, int] = field(default_factory=dict)


@dataclass(frozen=True)
class ReachResult:
    """Whether the end effector pushed the object, where it ended (world frame), and when (robot clock,
    seconds): the contact, and the end of the push (None: the arm does not keep time)."""

    contact: bool
    position_m: tuple[float, float, float]
    detail: str = ""
    contact_s: float | None = None
    end_s: float | None = None


@runtime_checkable
class Arm(Protocol):
    """Moves the camera; path planning and collision avoidance are the driver's business."""

    def move_camera(self, pose: CameraPose) -> CameraPose:
        """Bring the camera to ``pose``; return the pose reached or raise :class:`ArmFault`."""
        ...

    def can_reach(self, pose: CameraPose) -> bool:
        """Whether ``pose`` is reachable within tolerance (checked before planning)."""
        ...

    def reach(self, target_m: tuple[float, float, float]) -> ReachResult:
        """Bring the end effector down onto ``target_m`` (a push) and report contact."""
        ...


@runtime_checkable
class Camera(Protocol):
    """The camera in the hand."""

    def capture(self) -> CameraImage:
        """A picture from the camera's current pose; raise :class:`CameraFault` when there is none."""
        ...


@runtime_checkable
class Detector(Protocol):
    """Picture -> O1/O2 for the known object."""

    def detect(self, image: CameraImage, view_blocks: np.ndarray) -> Detection:
        """The verdict on ``image``, counting only pixels on the blocks ``view_blocks`` (flat indices of
        the snapshot's view square); raise :class:`DetectorFault` on failure."""
        ...
