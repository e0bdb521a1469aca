"""The bodies of the pybullet world, each in two headless clients: physics and pictures.

The *physics* client holds every body with its collision shape (IK, forward kinematics, contacts) and
the arm; the *render* client holds visual twins of the bodies only (the eye-in-hand pictures: the arm
is behind the image plane, and its meshes would cost the TINY renderer ~40 ms a frame for nothing).
Physics bodies are coloured like their twins, so that a third-person picture rendered in the physics
client shows the arm among the same scene (:class:`armsearch.robot.camera.SceneCamera`).

Bodies are static (mass 0) and pooled: pybullet cannot free shapes and ``createMultiBody`` costs
~2 ms, so :meth:`BodyPool.acquire` reuses a parked body of the same geometry, and moving scenes move
their bodies kinematically (:meth:`BodyPool.move`). A *visual* body (``collide=False``) has no
collision shape: belt markings, painted stripes.

    pool = BodyPool(physics_client, render_client)
    body = pool.acquire("box", (0.05, 0.025, 0.015), (0.1, 0.7, 0.15), (0.5, 0.0, 0.015))
    pool.move(body, (0.52, 0.0, 0.015))
    pool.park_all()
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pybullet as p

Vec3 = tuple[float, float, float]
Quaternion = tuple[float, float, float, float]
IDENTITY: Quaternion = (0.0, 0.0, 0.0, 1.0)
#: Unused pooled bodies wait here, out of the physics and out of every picture.
PARKING_Z_M = -10.0
SHAPES = ("box", "cylinder", "sphere")


class BodyPool:
    """Static bodies with render twins, pooled by geometry. ``half`` is the half extents (x, y, z) of a
    box, (radius, radius, half length) of a cylinder along its z axis, (radius,) * 3 of a sphere."""

    def __init__(self, client: int, render_client: int) -> None:
        self.client = client
        self.render_client = render_client
        self.twins: dict[int, int] = {}  # physics body -> render twin
        self._physics_id: dict[int, int] = {}  # render twin -> physics body
        self._pool: dict[tuple, list[int]] = {}  # geometry -> bodies of that geometry
        self.in_use: set[int] = set()

    def create(self, shape: str, half: Sequence[float], rgb: Sequence[float], centre: Sequence[float],
               orientation: Quaternion = IDENTITY, *, collide: bool = True) -> int:
        """A new static body and its twin; returns the physics id."""
        if shape not in SHAPES:
            raise ValueError(f"body shape must be one of {SHAPES}, got {shape!r}")
        cid, rid = self.client, self.render_client
        # a colliding body is drawn from its collision shape in the physics client; a visual one needs its own
        col = _collision_shape(shape, half, cid) if collide else -1
        visual = -1 if collide else _visual_shape(shape, half, rgb, cid)
        body = p.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=col, baseVisualShapeIndex=visual,
                                 basePosition=list(centre), baseOrientation=list(orientation), physicsClientId=cid)
        twin = p.createMultiBody(baseMass=0.0, baseVisualShapeIndex=_visual_shape(shape, half, rgb, rid),
                                 basePosition=list(centre), baseOrientation=list(orientation), physicsClientId=rid)
        self.twins[body] = twin
        self._physics_id[twin] = body
        self.recolour(body, rgb)
        return body

    def acquire(self, shape: str, half: Sequence[float], rgb: Sequence[float], centre: Sequence[float],
                orientation: Quaternion = IDENTITY, *, collide: bool = True) -> int:
        """A pooled body of this geometry (created on first need), moved to ``centre`` and coloured ``rgb``."""
        key = (shape, collide, *(round(float(x), 5) for x in half))
        bodies = self._pool.setdefault(key, [])
        free = [b for b in bodies if b not in self.in_use]
        if free:
            body = free[0]
        else:
            body = self.create(shape, half, rgb, centre, orientation, collide=collide)
            bodies.append(body)
        self.move(body, centre, orientation)
        self.recolour(body, rgb)
        self.in_use.add(body)
        return body

    def move(self, body: int, centre: Sequence[float], orientation: Quaternion = IDENTITY) -> None:
        """Put ``body`` and its twin at ``centre`` (world, metres) with ``orientation``."""
        p.resetBasePositionAndOrientation(body, list(centre), list(orientation), physicsClientId=self.client)
        p.resetBasePositionAndOrientation(self.twins[body], list(centre), list(orientation),
                                          physicsClientId=self.render_client)

    def recolour(self, body: int, rgb: Sequence[float]) -> None:
        """Paint ``body`` (its twin for the pictures, itself for the third-person view)."""
        rgba = [*(float(c) for c in rgb), 1.0]
        p.changeVisualShape(self.twins[body], -1, rgbaColor=rgba, physicsClientId=self.render_client)
        p.changeVisualShape(body, -1, rgbaColor=rgba, physicsClientId=self.client)

    def park_all(self) -> None:
        """Move every pooled body out of the scene (below the table, beyond the camera's far plane)."""
        for i, body in enumerate(sorted(self.in_use)):
            self.move(body, (0.0, 0.2 * i, PARKING_Z_M))
        self.in_use.clear()

    def segmentation_to_bodies(self, seg: np.ndarray) -> np.ndarray:
        """Render-client body ids (a segmentation mask) to physics-client ids (-1 = background)."""
        seg = np.asarray(seg)
        body = np.where(seg >= 0, seg & ((1 << 24) - 1), -1)
        lut = np.full(max(self._physics_id, default=0) + 2, -1, dtype=np.int64)
        for twin, phys in self._physics_id.items():
            lut[twin] = phys
        return np.where(body >= 0, lut[np.clip(body, 0, lut.size - 1)], -1)


def _collision_shape(shape: str, half: Sequence[float], client: int) -> int:
    if shape == "box":
        return p.createCollisionShape(p.GEOM_BOX, halfExtents=list(half), physicsClientId=client)
    if shape == "cylinder":
        return p.createCollisionShape(p.GEOM_CYLINDER, radius=half[0], height=2 * half[2], physicsClientId=client)
    return p.createCollisionShape(p.GEOM_SPHERE, radius=half[0], physicsClientId=client)


def _visual_shape(shape: str, half: Sequence[float], rgb: Sequence[float], client: int) -> int:
    rgba = [*(float(c) for c in rgb), 1.0]
    if shape == "box":
        return p.createVisualShape(p.GEOM_BOX, halfExtents=list(half), rgbaColor=rgba, physicsClientId=client)
    if shape == "cylinder":
        return p.createVisualShape(p.GEOM_CYLINDER, radius=half[0], length=2 * half[2], rgbaColor=rgba,
                                   physicsClientId=client)
    return p.createVisualShape(p.GEOM_SPHERE, radius=half[0], rgbaColor=rgba, physicsClientId=client)
