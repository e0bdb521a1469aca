"""The cameras of the pybullet world: the eye-in-hand camera the search uses, and a third-person view.

* :class:`EyeInHandCamera` (an :class:`armsearch.robot.interfaces.Camera`) renders what a downward
  camera at the fingertip plane sees, with the field of view of the current zoom level (Silaghi and
  Zheng, section 4, "Zoom of Camera"): the picture from ``height_m`` spans exactly the zoom's
  ``view_blocks`` x ``view_blocks`` square on the table top. It renders the *render* client (the scene's
  visual twins; the arm is behind the image plane) from the camera's actual pose (forward kinematics in
  the physics client), with a half-pixel correction of the projection so that pixel ``(i, j)`` shows
  the point of its centre ``(i + 0.5, j + 0.5)`` in the :class:`~armsearch.robot.interfaces.Intrinsics`
  model. The scene is drawn as it is on the world's clock: the caller advances the clock to the time
  of the picture first.
* :class:`SceneCamera` renders the *physics* client (the arm's meshes and the scene's bodies, painted
  like their twins) from a fixed point beside the table: the third-person view of the GIF.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import pybullet as p

from armsearch.robot.arm import fmt_m
from armsearch.robot.interfaces import CameraFault, CameraImage, CameraPose, Intrinsics

if TYPE_CHECKING:
    from armsearch.robot.worldview import WorldView


class EyeInHandCamera:
    """The downward camera at the fingertip plane of the hand. Implements
    :class:`armsearch.robot.interfaces.Camera`. ``intrinsics`` is the current zoom's (set by
    :meth:`PybulletWorld.set_zoom`; initially viewpoint 0's); ``last_segmentation`` keeps the physics body
    id under every pixel of the last picture (ground truth for tests and calibration; -1 = background)."""

    def __init__(self, world: WorldView, intrinsics: Intrinsics) -> None:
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
        light = world.light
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
            raise CameraFault(f"camera at {fmt_m(pose.position_m)} returned an empty picture ({rgb.shape}); "
                              "retry the capture")
        if int(rgb.max()) < 8:
            raise CameraFault(f"camera at {fmt_m(pose.position_m)} returned a black picture (max value "
                              f"{int(rgb.max())}); check the lighting or retry the capture")
        return CameraImage(rgb, intr, pose)


class SceneCamera:
    """A fixed third-person camera beside the table, looking at the arm and the lattice: ``render()`` gives
    an RGB picture (height, width, 3) of the physics client as it is now (the arm included)."""

    def __init__(self, world: WorldView, width: int = 200, height: int = 150, fov_deg: float = 50.0) -> None:
        self._world = world
        self.width, self.height = int(width), int(height)
        frame = world.frame
        lat = world.search.lattice
        centre = frame.to_world(np.array([lat.cols * lat.block_m / 2, lat.rows * lat.block_m / 2]))
        span = max(lat.cols, lat.rows) * lat.block_m
        # from beyond the table's far side, off to one side and above, looking at the table and the arm
        away = np.array([centre[0], centre[1], 0.0]) / max(float(np.linalg.norm(centre[:2])), 1e-9)
        side = np.array([-away[1], away[0], 0.0])
        target = 0.6 * centre + np.array([0.0, 0.0, 0.25])
        distance = 0.9 + 0.9 * span
        self.eye = target + distance * (0.6 * away + 0.6 * side + np.array([0.0, 0.0, 0.55]))
        self._view = p.computeViewMatrix(self.eye.tolist(), target.tolist(), [0.0, 0.0, 1.0],
                                         physicsClientId=world.client)
        self._proj = p.computeProjectionMatrixFOV(fov_deg, self.width / self.height, 0.05, 6.0,
                                                  physicsClientId=world.client)

    def render(self) -> np.ndarray:
        world = self._world
        light = world.light
        _, _, rgba, _, _ = p.getCameraImage(
            self.width, self.height, self._view, self._proj, lightDirection=list(light.direction),
            lightColor=list(light.colour), lightAmbientCoeff=light.ambient, lightDiffuseCoeff=light.diffuse,
            lightSpecularCoeff=light.specular, renderer=p.ER_TINY_RENDERER, physicsClientId=world.client)
        return np.asarray(rgba, dtype=np.uint8).reshape(self.height, self.width, 4)[..., :3].copy()
