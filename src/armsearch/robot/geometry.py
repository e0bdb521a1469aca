"""Where the lattice lies in the world, and what a picture sees of it.

The table frame of :mod:`armsearch.search.lattice` (origin at the outer corner of block (0, 0), x along
the columns, y along the rows) sits at ``origin_m`` in the world frame with the same axes, on the
table top. Snapshot ``[C_j, Z_k]`` puts the camera ``height_m`` of zoom k above the centre of block
C_j; zoom is a field of view: at zoom k the picture spans exactly the ``view_blocks`` x ``view_blocks``
square around C_j (Silaghi and Zheng, section 4, "Zoom of Camera"), which
:func:`view_corners_on_table` lets a test check by projecting the image corners onto the table.

Pixels: a downward camera at ``p`` sees the table point ``x = p_x + (u - c_x) d / f_x``,
``y = p_y - (v - c_y) d / f_y`` with ``d`` the camera's height above the table.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from armsearch.robot.interfaces import CameraPose, Intrinsics
from armsearch.search.structured import SearchModel


@dataclass(frozen=True)
class TableFrame:
    """A ``rows`` x ``cols`` lattice of ``block_m`` blocks whose block-(0, 0) outer corner is at
    ``origin_m`` (world frame; its z is the table top)."""

    origin_m: tuple[float, float, float]
    rows: int
    cols: int
    block_m: float

    @classmethod
    def centred_at(cls, search: SearchModel, centre_xy_m: tuple[float, float], table_top_m: float) -> TableFrame:
        lat = search.lattice
        width, depth = lat.cols * lat.block_m, lat.rows * lat.block_m
        return cls((centre_xy_m[0] - width / 2.0, centre_xy_m[1] - depth / 2.0, table_top_m), lat.rows, lat.cols,
                   lat.block_m)

    @property
    def table_top_m(self) -> float:
        return float(self.origin_m[2])

    def to_world(self, xy_table_m: np.ndarray) -> np.ndarray:
        """Table-frame (x, y) points, shape (..., 2), to world (x, y, z) on the table top."""
        xy = np.asarray(xy_table_m, dtype=float)
        z = np.full((*xy.shape[:-1], 1), self.table_top_m)
        return np.concatenate([xy + np.asarray(self.origin_m[:2]), z], axis=-1)

    def to_table(self, xyz_world_m: np.ndarray) -> np.ndarray:
        """World points, shape (..., 3) or (..., 2), to table-frame (x, y)."""
        return np.asarray(xyz_world_m, dtype=float)[..., :2] - np.asarray(self.origin_m[:2])

    def block_of(self, xy_table_m: np.ndarray) -> np.ndarray:
        """Flat block index of table-frame points, -1 off the lattice; shape (...,)."""
        xy = np.asarray(xy_table_m, dtype=float)
        col = np.floor(xy[..., 0] / self.block_m).astype(np.int64)
        row = np.floor(xy[..., 1] / self.block_m).astype(np.int64)
        inside = (row >= 0) & (row < self.rows) & (col >= 0) & (col < self.cols)
        return np.where(inside, row * self.cols + col, -1)

    def block_centre_world(self, block: int) -> np.ndarray:
        row, col = divmod(int(block), self.cols)
        return self.to_world(np.array([(col + 0.5) * self.block_m, (row + 0.5) * self.block_m]))


def zoom_fov_deg(view_blocks: int, block_m: float, height_m: float) -> float:
    """The field of view whose picture from ``height_m`` spans exactly ``view_blocks`` blocks."""
    return float(np.degrees(2.0 * np.arctan(view_blocks * block_m / 2.0 / height_m)))


def viewpoint_pose(search: SearchModel, frame: TableFrame, viewpoint: int) -> CameraPose:
    """The camera pose of snapshot ``viewpoint``: ``height_m`` above its block centre."""
    vp = search.viewpoints
    centre = frame.block_centre_world(int(vp.centre[viewpoint]))
    return CameraPose((float(centre[0]), float(centre[1]), frame.table_top_m + float(vp.height_m[viewpoint])))


def viewpoint_intrinsics(search: SearchModel, viewpoint: int, pixels: int) -> Intrinsics:
    """A square ``pixels`` x ``pixels`` picture whose field of view is the viewpoint's zoom."""
    vp = search.viewpoints
    fov = zoom_fov_deg(int(vp.view_blocks[viewpoint]), search.lattice.block_m, float(vp.height_m[viewpoint]))
    return Intrinsics.from_fov(pixels, pixels, fov)


def pixel_to_table(intrinsics: Intrinsics, pose: CameraPose, frame: TableFrame, u: np.ndarray,
                   v: np.ndarray) -> np.ndarray:
    """Table-frame (x, y) of pixel coordinates (u right, v down), shape (..., 2)."""
    depth = pose.position_m[2] - frame.table_top_m
    x = pose.position_m[0] + (np.asarray(u, dtype=float) - intrinsics.cx) * depth / intrinsics.fx
    y = pose.position_m[1] - (np.asarray(v, dtype=float) - intrinsics.cy) * depth / intrinsics.fy
    return frame.to_table(np.stack([x, y], axis=-1))


def table_to_pixel(intrinsics: Intrinsics, pose: CameraPose, frame: TableFrame, xyz_world_m: np.ndarray
                   ) -> np.ndarray:
    """Pixel (u, v) of world points (..., 3) seen by the downward camera."""
    p = np.asarray(xyz_world_m, dtype=float)
    depth = pose.position_m[2] - p[..., 2]
    u = intrinsics.cx + (p[..., 0] - pose.position_m[0]) * intrinsics.fx / depth
    v = intrinsics.cy - (p[..., 1] - pose.position_m[1]) * intrinsics.fy / depth
    return np.stack([u, v], axis=-1)


def view_corners_on_table(intrinsics: Intrinsics, pose: CameraPose, frame: TableFrame) -> np.ndarray:
    """Table-frame (x, y) of the four image corners (top-left, top-right, bottom-right, bottom-left)."""
    w, h = intrinsics.width, intrinsics.height
    return pixel_to_table(intrinsics, pose, frame, np.array([0.0, w, w, 0.0]), np.array([0.0, 0.0, h, h]))


def pixel_blocks(intrinsics: Intrinsics, pose: CameraPose, frame: TableFrame) -> np.ndarray:
    """The flat block index under every pixel centre (-1 off the lattice), shape (height, width)."""
    v, u = np.mgrid[0: intrinsics.height, 0: intrinsics.width]
    return frame.block_of(pixel_to_table(intrinsics, pose, frame, u + 0.5, v + 0.5))


def view_square(search: SearchModel, viewpoint: int) -> np.ndarray:
    """Flat indices of the blocks in the (clipped) view square of ``viewpoint``."""
    lat, vp = search.lattice, search.viewpoints
    row, col = divmod(int(vp.centre[viewpoint]), lat.cols)
    k = (int(vp.view_blocks[viewpoint]) - 1) // 2
    rows = np.arange(max(0, row - k), min(lat.rows, row + k + 1))
    cols = np.arange(max(0, col - k), min(lat.cols, col + k + 1))
    return (rows[:, None] * lat.cols + cols[None, :]).ravel()
