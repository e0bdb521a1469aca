"""Where the lattice lies in the world, and what a picture sees of it.

The table frame of :mod:`armsearch.search.lattice` (origin at the outer corner of block (0, 0), x along
the columns, y along the rows) sits at ``origin_m`` in the world frame, on the table top, turned by
``yaw_deg`` about the world z axis (0: the same axes as the world; a conveyor or a track running past
the arm is turned by 90 degrees). The downward camera is turned with the table: its image ``u`` axis
runs along the table's x axis and ``v`` along its -y axis. Snapshot ``[C_j, Z_k]`` puts the camera
``height_m`` of zoom k above the centre of block C_j; zoom is a field of view: at zoom k the picture
spans exactly the ``view_blocks`` x ``view_blocks`` square around C_j (Silaghi and Zheng, section 4,
"Zoom of Camera"), which :func:`view_corners_on_table` lets a test check by projecting the image
corners onto the table.

Pixels: a downward camera at ``p`` (table coordinates ``p_x, p_y``) sees the table point
``x = p_x + (u - c_x) d / f_x``, ``y = p_y - (v - c_y) d / f_y`` with ``d`` the camera's height above
the table.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from armsearch.robot.interfaces import CameraPose, Intrinsics
from armsearch.search.structured import SearchModel


@dataclass(frozen=True)
class TableFrame:
    """A ``rows`` x ``cols`` lattice of ``block_m`` blocks whose block-(0, 0) outer corner is at
    ``origin_m`` (world frame; its z is the table top), its x axis turned ``yaw_deg`` from the world's."""

    origin_m: tuple[float, float, float]
    rows: int
    cols: int
    block_m: float
    yaw_deg: float = 0.0

    @classmethod
    def centred_at(cls, search: SearchModel, centre_xy_m: tuple[float, float], table_top_m: float,
                   yaw_deg: float = 0.0) -> TableFrame:
        lat = search.lattice
        width, depth = lat.cols * lat.block_m, lat.rows * lat.block_m
        c, s = _cos_sin(yaw_deg)
        half = (c * width / 2.0 - s * depth / 2.0, s * width / 2.0 + c * depth / 2.0)
        return cls((centre_xy_m[0] - half[0], centre_xy_m[1] - half[1], table_top_m), lat.rows, lat.cols,
                   lat.block_m, float(yaw_deg))

    @property
    def table_top_m(self) -> float:
        return float(self.origin_m[2])

    @property
    def rotation(self) -> np.ndarray:
        """The 2 x 2 rotation from table axes to world axes (columns: the table's x and y in the world)."""
        c, s = _cos_sin(self.yaw_deg)
        return np.array([[c, -s], [s, c]])

    @property
    def quaternion(self) -> tuple[float, float, float, float]:
        """The table's orientation in the world (x, y, z, w): the yaw about world z."""
        half = np.radians(self.yaw_deg) / 2.0
        return (0.0, 0.0, float(np.sin(half)), float(np.cos(half))) if self.yaw_deg else (0.0, 0.0, 0.0, 1.0)

    @property
    def down_quaternion(self) -> tuple[float, float, float, float]:
        """The hand looking straight down with its x axis along the table's x (x, y, z, w)."""
        half = np.radians(self.yaw_deg) / 2.0
        return (float(np.cos(half)), float(np.sin(half)), 0.0, 0.0) if self.yaw_deg else (1.0, 0.0, 0.0, 0.0)

    def axis_world(self, axis: str) -> np.ndarray:
        """The world (x, y, 0) direction of the table's ``"cols"`` (x) or ``"rows"`` (y) axis."""
        column = self.rotation[:, 0 if axis == "cols" else 1]
        return np.array([column[0], column[1], 0.0])

    def rotate(self, xy_table: np.ndarray) -> np.ndarray:
        """Table-axis offsets (..., 2) as world-axis offsets (..., 2)."""
        xy = np.asarray(xy_table, dtype=float)
        c, s = _cos_sin(self.yaw_deg)
        return np.stack([c * xy[..., 0] - s * xy[..., 1], s * xy[..., 0] + c * xy[..., 1]], axis=-1)

    def unrotate(self, xy_world: np.ndarray) -> np.ndarray:
        """World-axis offsets (..., 2) as table-axis offsets (..., 2)."""
        xy = np.asarray(xy_world, dtype=float)
        c, s = _cos_sin(self.yaw_deg)
        return np.stack([c * xy[..., 0] + s * xy[..., 1], c * xy[..., 1] - s * xy[..., 0]], axis=-1)

    def to_world(self, xy_table_m: np.ndarray) -> np.ndarray:
        """Table-frame (x, y) points, shape (..., 2), to world (x, y, z) on the table top."""
        xy = self.rotate(xy_table_m)
        z = np.full((*xy.shape[:-1], 1), self.table_top_m)
        return np.concatenate([xy + np.asarray(self.origin_m[:2]), z], axis=-1)

    def to_table(self, xyz_world_m: np.ndarray) -> np.ndarray:
        """World points, shape (..., 3) or (..., 2), to table-frame (x, y)."""
        return self.unrotate(np.asarray(xyz_world_m, dtype=float)[..., :2] - np.asarray(self.origin_m[:2]))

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


def _cos_sin(yaw_deg: float) -> tuple[float, float]:
    """cos and sin of a yaw, exactly (1, 0) at 0 and exactly (0, +-1), (-1, 0) at the right angles."""
    quarter = float(yaw_deg) / 90.0
    if quarter == round(quarter):
        return ((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0))[round(quarter) % 4]
    angle = np.radians(yaw_deg)
    return float(np.cos(angle)), float(np.sin(angle))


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
    du = (np.asarray(u, dtype=float) - intrinsics.cx) * depth / intrinsics.fx
    dv = -((np.asarray(v, dtype=float) - intrinsics.cy) * depth / intrinsics.fy)
    offset = frame.rotate(np.stack(np.broadcast_arrays(du, dv), axis=-1))
    return frame.to_table(np.stack([pose.position_m[0] + offset[..., 0], pose.position_m[1] + offset[..., 1]],
                                   axis=-1))


def table_to_pixel(intrinsics: Intrinsics, pose: CameraPose, frame: TableFrame, xyz_world_m: np.ndarray
                   ) -> np.ndarray:
    """Pixel (u, v) of world points (..., 3) seen by the downward camera."""
    p = np.asarray(xyz_world_m, dtype=float)
    depth = pose.position_m[2] - p[..., 2]
    offset = frame.unrotate(np.stack([p[..., 0] - pose.position_m[0], p[..., 1] - pose.position_m[1]], axis=-1))
    u = intrinsics.cx + offset[..., 0] * intrinsics.fx / depth
    v = intrinsics.cy - offset[..., 1] * intrinsics.fy / depth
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
