"""A colour, size and shape detector for the known object (OpenCV), with a Bayesian-network verdict.

Silaghi and Zheng, "POMDPs for Robotic Arm Search and Reach to Known Objects": the observation O1
("the view contains parts of the object") or O2 comes from a detector that interprets the camera
signal as colour, shape and texture under varying orientation and lighting (section 2.1, Figure 2).
Here:

1. pixels of the object's hue (HSV band, saturation and value floors: robust to ~10 % colour
   jitter and to lighting, which scales value but keeps hue) on the snapshot's view blocks are
   cleaned by a morphological opening and closing and split into connected components;
2. per component, at the depth of the object's top face (``object_height_m`` above the table): the
   metric length, width and fill of its minimum-area rectangle, whether it touches the border of the
   view (then only part of it is seen and its size is a lower bound: the zoom-1 close-up shows one
   block, half of the box), its median hue and saturation, its surface detail and principal axis,
   and the picture's background brightness, give the discrete cues of
   :mod:`armsearch.robot.bayesnet`;
3. a component whose size is a mismatch may be two same-hue objects side by side (the box touching
   a same-colour plate): it is also cut along colour edges (two paints differ by a few levels) and
   its pieces are candidates too;
4. the :class:`~armsearch.robot.bayesnet.CueNetwork` posterior P(present | cues) of the best
   candidate is the confidence; O1 iff it reaches ``threshold``; the reported blocks are the blocks
   (at the top-face depth) under that candidate's pixels.

A distractor of another hue yields no component (colour ``none``); a same-colour object of a very
different size (a 1.5 cm cube in full view, a 3 x 3-block plate) yields ``shape_size = mismatch``.

Two looks of the known object (``object_shape``): the seed paper's ``"box"`` (a green cuboid of the
placement's size, seen from above as a rectangle that fills at least 75 % of its minimum-area
rectangle) and the coupler's ``"disc"``: the pin head of the railway application, a cylinder painted
signal yellow (RGB 0.95, 0.75, 0.05: hue 44 degrees, far from the rust-red carriages, the bare-steel
coupler parts, the grey ballast and sleepers), one block across (4 cm on the coupler's blocks) with its
top 3 cm above the ballast. A disc fills pi / 4 of its bounding square: a full view matches
when length and width are within tolerance of the diameter and the fill lies in [0.6, 0.9] (a
same-size square plate, fill 1, is a mismatch); a cut view (a sliver of the disc at the border, the
zoom-1 close-up that sees only the middle of the head) is ``partial`` when it fits inside the disc's
square and fills at least half of its rectangle.
Limits: a part cut by the view border is only a lower bound on size, so a same-colour object of
which only a box-sized part is visible (the plate in a zoom-1 close-up, a corner of it at the
border, a small cube flush with the border) looks like a cut box and is reported as ``partial``;
calibration (``armsearch calibrate fit``) measures how often that happens.
"""

from __future__ import annotations

import colorsys
from collections import OrderedDict
from dataclasses import dataclass

import cv2
import numpy as np

from armsearch.robot.bayesnet import CueNetwork, NetworkError
from armsearch.robot.geometry import TableFrame, pixel_blocks, table_to_pixel
from armsearch.robot.interfaces import CameraImage, CameraPose, Detection, DetectorFault, Intrinsics, RobotError

#: A clear green (the pybullet world's default object colour).
DEFAULT_OBJECT_RGB = (0.1, 0.7, 0.15)
#: Cue states the detector reports, per network variable (the network must have these states).
CUE_STATES: dict[str, tuple[str, ...]] = {
    "lighting": ("dim", "normal", "bright"),
    "orientation": ("aligned", "oblique"),
    "colour": ("none", "weak", "strong"),
    "shape_size": ("none", "mismatch", "partial", "match"),
    "texture": ("none", "uniform", "textured"),
}
#: With ``block_centres``: how far around a view block's centre a blob must reach (metres, at the top face).
CENTRE_MARGIN_M = 0.001
#: Per object shape: the fill (area / minimum-area rectangle) range of a full view that matches, and the
#: smallest fill of a part cut by the view border.
SHAPE_FILLS: dict[str, tuple[tuple[float, float], float]] = {"box": ((0.75, np.inf), 0.6), "disc": ((0.6, 0.9), 0.5)}
_KERNEL = np.ones((3, 3), np.uint8)
_KERNEL5 = np.ones((5, 5), np.uint8)
_CACHE_SIZE = 64


def _median_u8(values: np.ndarray) -> float:
    """The (lower) median of uint8 values, by counting."""
    cumulative = np.cumsum(np.bincount(values, minlength=256))
    return float(np.searchsorted(cumulative, (cumulative[-1] + 1) // 2))


def _erode(mask: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """Erosion with everything beyond the picture counted as background."""
    return cv2.erode(mask, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0)


@dataclass(frozen=True)
class Component:
    """One same-hue blob: its pixels, measurements and discrete cues (state names)."""

    mask: np.ndarray
    area_px: int
    length_m: float
    width_m: float
    fill: float
    touches_border: bool
    cues: dict[str, str]
    #: a piece of a mismatched blob cut along colour edges (two same-hue objects side by side)
    piece: bool = False


class ColourShapeDetector:
    """Detects the ``object_size_m`` = (length, width) box (``object_shape = "box"``), or the disc of that
    diameter (``"disc"``; see the module docstring), of colour ``object_rgb`` (RGB in [0, 1]).

    ``network`` (default :meth:`CueNetwork.default`, a prior guess until calibration) turns the cues
    into the confidence; ``object_height_m`` puts the measured top face at its true depth.
    Tolerances: ``hue_tolerance_deg`` is the half-width of the hue band (strong colour within half of
    it); ``size_tolerance`` the relative length/width error of a match; ``partial_tolerance`` how much
    a part cut by the view border may exceed the object (visible side faces, pixels) before it is a
    mismatch; ``lighting_bins`` the background value (HSV V in [0, 1]) below which the light is dim
    and above which it is bright (set for the pybullet world's table, whose median V is 0.22-0.35 /
    0.42-0.59 / 0.58-0.73 under its dim / normal / bright draws: re-set them for another table);
    ``texture_threshold`` the Laplacian energy (relative to brightness) above which a surface is
    textured; ``edge_threshold`` the smallest colour step (0-255, any channel) that separates two
    same-hue objects side by side (the step must also stand five noise levels above the blob's noise);
    ``min_area_px`` the smallest blob considered. ``block_centres`` (for a moving object): a blob counts
    only if it covers the centre of a view block, with ``CENTRE_MARGIN_M`` to spare (else it is left
    out), so that the object is seen when the lattice rounds its position onto the view, not when part of
    it is passing in from a neighbour (a moving object covers exactly the centres of its rounded
    placement's blocks).
    """

    def __init__(self, frame: TableFrame, object_size_m: tuple[float, float],
                 object_rgb: tuple[float, float, float] = DEFAULT_OBJECT_RGB, network: CueNetwork | None = None,
                 threshold: float = 0.5, *, object_height_m: float = 0.03, hue_tolerance_deg: float = 25.0,
                 size_tolerance: float = 0.3, partial_tolerance: float = 0.2,
                 lighting_bins: tuple[float, float] = (0.37, 0.6), texture_threshold: float = 0.12,
                 edge_threshold: float = 2.5, min_area_px: int = 6, object_shape: str = "box",
                 block_centres: bool = False) -> None:
        size = tuple(float(s) for s in object_size_m)
        if len(size) != 2 or not all(np.isfinite(size)) or min(size) <= 0:
            raise RobotError(f"detector: object_size_m must be (length, width) in metres, both > 0, got "
                             f"{object_size_m}")
        rgb = tuple(float(c) for c in object_rgb)
        if len(rgb) != 3 or not all(0.0 <= c <= 1.0 for c in rgb):
            raise RobotError(f"detector: object_rgb must be three values in [0, 1], got {object_rgb}")
        hue, sat, val = colorsys.rgb_to_hsv(*rgb)
        if sat < 0.3 or val < 0.2:
            raise RobotError(f"detector: object_rgb {object_rgb} is too grey or dark (saturation {sat:.2f}, value "
                             f"{val:.2f}) to find by hue; use a colour with saturation >= 0.3 and value >= 0.2")
        if not 0.0 <= threshold <= 1.0:
            raise RobotError(f"detector: threshold is a probability in [0, 1], got {threshold}")
        if not (0.0 < hue_tolerance_deg < 90.0 and 0.0 < size_tolerance < 1.0 and 0.0 < partial_tolerance < 1.0):
            raise RobotError(f"detector: hue_tolerance_deg must lie in (0, 90) and size_tolerance, partial_tolerance "
                             f"in (0, 1), got {hue_tolerance_deg}, {size_tolerance} and {partial_tolerance}")
        if not 0.0 < lighting_bins[0] < lighting_bins[1] < 1.0:
            raise RobotError(f"detector: lighting_bins must be increasing values in (0, 1), got {lighting_bins}")
        if object_height_m < 0:
            raise RobotError(f"detector: object_height_m must be >= 0, got {object_height_m}")
        if object_shape not in SHAPE_FILLS:
            raise RobotError(f"detector: object_shape must be one of {sorted(SHAPE_FILLS)}, got {object_shape!r}")
        self.object_shape = object_shape
        self.block_centres = bool(block_centres)
        self._fill_match, self._fill_partial = SHAPE_FILLS[object_shape]
        self.frame = frame
        self.object_size_m = (max(size), min(size))
        self.object_rgb = rgb
        self.object_height_m = float(object_height_m)
        self.network = CueNetwork.default() if network is None else network
        self.threshold = float(threshold)
        self.size_tolerance = float(size_tolerance)
        self.partial_tolerance = float(partial_tolerance)
        self.edge_threshold = float(edge_threshold)
        self.lighting_bins = (float(lighting_bins[0]), float(lighting_bins[1]))
        self.texture_threshold = float(texture_threshold)
        self.min_area_px = int(min_area_px)
        self._hue = hue * 180.0  # OpenCV hue units (degrees / 2)
        self._hue_band = hue_tolerance_deg / 2.0
        self._sat = sat
        self._s_min = 0.45 * sat * 255.0
        self._v_min = 0.08 * 255.0
        self._check_network(self.network)
        self._block_maps: OrderedDict[tuple[Intrinsics, CameraPose], np.ndarray] = OrderedDict()

    @staticmethod
    def _check_network(network: CueNetwork) -> None:
        for name, states in CUE_STATES.items():
            if name not in network.names:
                raise RobotError(f"detector: the cue network has no variable {name!r} (it has {list(network.names)});"
                                 " fit it from detector cues (`armsearch calibrate fit`) or use CueNetwork.default()")
            if set(states) - set(network.states(name)):
                raise RobotError(f"detector: the network's {name!r} states {list(network.states(name))} lack "
                                 f"{sorted(set(states) - set(network.states(name)))}")

    # ----------------------------------------------------------------------------- public API
    def detect(self, image: CameraImage, view_blocks: np.ndarray) -> Detection:
        """O1/O2 on ``image``, counting only pixels on the blocks ``view_blocks`` (flat indices)."""
        cues, mask, confidence, block_map = self._best(image, view_blocks)
        seen = confidence >= self.threshold
        blocks: tuple[int, ...] = ()
        pixels: tuple[int, ...] = ()
        if seen and mask.any():
            ids, counts = np.unique(block_map[mask], return_counts=True)
            order = np.lexsort((ids, -counts))
            blocks = tuple(int(b) for b in ids[order])
            pixels = tuple(int(c) for c in counts[order])
        return Detection(seen=bool(seen), confidence=confidence, blocks=blocks, pixels=pixels, cues=cues)

    def cues(self, image: CameraImage, view_blocks: np.ndarray) -> tuple[dict[str, int], np.ndarray]:
        """The best component's cue states (network state indices; unknown cues omitted) and its pixel mask."""
        cues, mask, _, _ = self._best(image, view_blocks)
        return cues, mask

    def components(self, image: CameraImage, view_blocks: np.ndarray) -> tuple[list[Component], str | None]:
        """Every candidate (same-hue component, and pieces of mismatched ones) on the view blocks with its
        measurements, and the lighting label (None: too little background to tell)."""
        try:
            components, lighting, _ = self._analyse(image, view_blocks)
        except cv2.error as exc:
            raise DetectorFault(f"detector: {exc}") from exc
        return components, lighting

    # ----------------------------------------------------------------------------- internals
    def _best(self, image: CameraImage, view_blocks: np.ndarray
              ) -> tuple[dict[str, int], np.ndarray, float, np.ndarray]:
        try:
            return self._best_unchecked(image, view_blocks)
        except (cv2.error, NetworkError) as exc:
            raise DetectorFault(f"detector: {exc}") from exc

    def _best_unchecked(self, image: CameraImage, view_blocks: np.ndarray
                        ) -> tuple[dict[str, int], np.ndarray, float, np.ndarray]:
        components, lighting, block_map = self._analyse(image, view_blocks)
        if self.block_centres:
            components = self._over_centres(components, image, np.ravel(view_blocks))
        base = {} if lighting is None else {"lighting": lighting}
        best_cues: dict[str, str] = {**base, "colour": "none", "shape_size": "none", "texture": "none"}
        best_mask = np.zeros(block_map.shape, dtype=bool)
        best = self.network.posterior(best_cues) if not components else -1.0
        best_area = 0
        for comp in components:  # the most object-like blob (ties: the larger)
            cues = {**base, **comp.cues}
            p = self.network.posterior(cues)
            if (p, comp.area_px) > (best, best_area):
                best, best_cues, best_mask, best_area = p, cues, comp.mask, comp.area_px
        indices = {name: self.network.state_index(name, state) for name, state in best_cues.items()}
        return indices, best_mask, float(best), block_map

    def _over_centres(self, components: list[Component], image: CameraImage, view_blocks: np.ndarray
                      ) -> list[Component]:
        """The components that cover a view block's centre (at the top-face depth) and the points
        ``CENTRE_MARGIN_M`` from it along both table axes: a blob that only grazes a centre, at the boundary
        between two blocks, or covers none (part of an object passing in from a neighbour) is left out."""
        centres = np.array([self.frame.block_centre_world(int(b)) for b in view_blocks])
        centres[:, 2] += self.object_height_m
        offsets = self.frame.rotate(np.array([[0.0, 0.0], [1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
                                    * CENTRE_MARGIN_M)
        points = centres[:, None, :] + np.concatenate([offsets, np.zeros((5, 1))], axis=1)[None, :, :]
        uv = np.floor(table_to_pixel(image.intrinsics, image.pose, self.frame, points)).astype(int)  # (n, 5, 2)
        height, width = image.rgb.shape[:2]
        inside = ((uv[..., 0] >= 0) & (uv[..., 0] < width) & (uv[..., 1] >= 0) & (uv[..., 1] < height)).all(axis=1)
        cols, rows = uv[inside, :, 0], uv[inside, :, 1]
        return [c for c in components if c.mask[rows, cols].all(axis=1).any()]

    def _analyse(self, image: CameraImage, view_blocks: np.ndarray
                 ) -> tuple[list[Component], str | None, np.ndarray]:
        rgb, intr, pose = self._checked(image)
        depth = pose.position_m[2] - self.frame.table_top_m - self.object_height_m
        if not depth > 0:
            raise DetectorFault(f"detector: the camera at z = {pose.position_m[2]:.3f} m is not above the object's "
                                f"top face (table top {self.frame.table_top_m:.3f} m + {self.object_height_m:.3f} m);"
                                " the picture's pose must be the camera's")
        block_map = self._block_map(intr, pose)
        on_view = np.zeros(self.frame.rows * self.frame.cols + 1, dtype=bool)  # last entry: off the lattice (-1)
        on_view[self._checked_blocks(view_blocks)] = True
        valid = on_view[block_map]
        hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
        hue, sat, val = hsv[..., 0].astype(np.float32), hsv[..., 1], hsv[..., 2]
        dh = np.abs(hue - np.float32(self._hue))
        dh = np.minimum(dh, 180.0 - dh)
        raw = ((dh <= self._hue_band) & (sat >= self._s_min) & (val >= self._v_min)).astype(np.uint8)
        mask = cv2.morphologyEx(cv2.morphologyEx(raw * valid, cv2.MORPH_OPEN, _KERNEL), cv2.MORPH_CLOSE, _KERNEL)
        mask *= valid
        lighting = self._lighting(val, valid & (cv2.dilate(raw, _KERNEL) == 0))
        if not mask.any():
            return [], lighting, block_map
        border = valid & (_erode(valid.astype(np.uint8), _KERNEL) == 0)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        metres_per_px = depth / float(np.sqrt(intr.fx * intr.fy))
        grey = cv2.GaussianBlur(val, (3, 3), 0).astype(np.float32)
        detail = np.abs(cv2.Laplacian(grey, cv2.CV_32F, ksize=3))
        components = []
        smooth = None
        lo_l, lo_w = ((1.0 - self.size_tolerance) * s for s in self.object_size_m)
        min_split_px = lo_l * lo_w / metres_per_px**2
        for label in range(1, n):
            x, y, w, h, area = (int(v) for v in stats[label])
            if area < self.min_area_px:
                continue
            window = np.s_[y: y + h, x: x + w]
            pixels = labels[window] == label
            measured = self._measure(pixels, area, border[window], dh[window], sat[window], grey[window],
                                     detail[window], metres_per_px)
            components.append(Component(labels == label, area, *measured))
            if measured[-1]["shape_size"] != "mismatch" or (area < min_split_px and not measured[3]):
                continue  # only a mismatched blob at least as large as the object (or cut) can hide it
            # a same-hue neighbour may have merged with the object: try the blob's pieces between colour edges
            smooth = cv2.medianBlur(rgb, 3) if smooth is None else smooth
            for piece in self._pieces(pixels, smooth[window]):
                full = np.zeros(labels.shape, dtype=bool)
                full[window] = piece
                count = int(piece.sum())
                measured = self._measure(piece, count, border[window], dh[window], sat[window], grey[window],
                                         detail[window], metres_per_px)
                components.append(Component(full, count, *measured, piece=True))
        return components, lighting, block_map

    def _pieces(self, blob: np.ndarray, smooth: np.ndarray) -> list[np.ndarray]:
        """The parts of ``blob`` separated by colour edges, each regrown over the edge pixels; [] when the
        blob does not split. An edge is a step (largest over the channels, median-filtered picture) above
        ``edge_threshold`` and above five times the blob's own noise (robust spread of the steps)."""
        rgb = smooth.astype(np.int16)
        step_x = np.abs(np.diff(rgb, axis=1)).max(axis=2)
        step_y = np.abs(np.diff(rgb, axis=0)).max(axis=2)
        inside = step_x[blob[:, 1:] & blob[:, :-1]]
        noise = 1.4826 * float(np.median(inside)) if inside.size else 0.0
        threshold = max(self.edge_threshold, 5.0 * noise)
        dx, dy = step_x > threshold, step_y > threshold
        edge = np.zeros(blob.shape, dtype=bool)
        edge[:, 1:] |= dx
        edge[:, :-1] |= dx
        edge[1:] |= dy
        edge[:-1] |= dy
        n, labels, stats, _ = cv2.connectedComponentsWithStats((blob & ~edge).astype(np.uint8), connectivity=4)
        keep = [k for k in range(1, n) if stats[k, cv2.CC_STAT_AREA] >= self.min_area_px]
        if len(keep) < 2:
            return []
        grown = np.zeros(blob.shape, dtype=np.uint16)
        for i, k in enumerate(keep, start=1):
            grown[labels == k] = i
        for _ in range(3):  # edges are two pixels wide: give each side back to its piece
            reach = cv2.dilate(grown, _KERNEL)
            gain = blob & (grown == 0) & (reach > 0)
            if not gain.any():
                break
            grown[gain] = reach[gain]
        return [grown == i for i in range(1, len(keep) + 1)]

    def _measure(self, comp: np.ndarray, area: int, border: np.ndarray, dh: np.ndarray, sat: np.ndarray,
                 grey: np.ndarray, detail: np.ndarray, metres_per_px: float
                 ) -> tuple[float, float, float, bool, dict[str, str]]:
        """(length_m, width_m, fill, touches_border, cues) of one component (arrays cut to its bounding box)."""
        comp8 = comp.astype(np.uint8)
        contours, _ = cv2.findContours(comp8, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        (_, _), (rw, rh), angle = cv2.minAreaRect(np.vstack(contours))
        # the rectangle runs through pixel centres: a pixel's footprint adds one pixel to each side
        long_px, short_px = max(rw, rh) + 1.0, min(rw, rh) + 1.0
        if rw < rh:
            angle += 90.0
        fill = area / (long_px * short_px)
        length, width = long_px * metres_per_px, short_px * metres_per_px
        touches = bool(np.any(comp & border))
        hue_off = _median_u8(np.rint(dh[comp]).astype(np.uint8))
        sat_med = _median_u8(sat[comp]) / 255.0
        cues = {"colour": "strong" if hue_off <= self._hue_band / 2.0 and sat_med >= 0.7 * self._sat else "weak"}
        # shape and size against the object's (length, width), with a two-pixel allowance
        L, W = self.object_size_m
        slack = 2.0 * metres_per_px
        tol_l, tol_w = self.size_tolerance * L + slack, self.size_tolerance * W + slack
        if touches:  # only part is in view: the visible part must fit inside the object
            tol_l, tol_w = self.partial_tolerance * L + slack, self.partial_tolerance * W + slack
            fits = length <= L + tol_l and width <= W + tol_w and area * metres_per_px**2 <= (L + tol_l) * (W + tol_w)
            cues["shape_size"] = "partial" if fits and fill >= self._fill_partial else "mismatch"
        else:
            sized = abs(length - L) <= tol_l and abs(width - W) <= tol_w
            low, high = self._fill_match
            cues["shape_size"] = "match" if sized and low <= fill <= high else "mismatch"
        # texture: Laplacian energy of the blurred value channel two pixels inside the outline (so that the
        # outline itself does not count); blobs too small for that leave texture unobserved
        inner = _erode(comp8, _KERNEL5)
        if cv2.countNonZero(inner) >= 9:
            energy = cv2.mean(detail, mask=inner)[0] / max(cv2.mean(grey, mask=inner)[0], 1.0)
            cues["texture"] = "textured" if energy > self.texture_threshold else "uniform"
        if long_px >= 1.25 * short_px:
            tilt = abs(((angle + 45.0) % 90.0) - 45.0)
            cues["orientation"] = "aligned" if tilt <= 15.0 else "oblique"
        return length, width, fill, touches, cues

    def _lighting(self, val: np.ndarray, background: np.ndarray) -> str | None:
        """Background brightness bin, or None (unknown) when too little background is visible."""
        count = int(background.sum())
        if count < max(20, 0.05 * background.size):
            return None
        level = float(np.median(val[background])) / 255.0
        dim, bright = self.lighting_bins
        return "dim" if level < dim else ("bright" if level > bright else "normal")

    def _checked(self, image: CameraImage) -> tuple[np.ndarray, Intrinsics, CameraPose]:
        try:
            rgb, intr, pose = image.rgb, image.intrinsics, image.pose
        except AttributeError:
            raise DetectorFault(f"detector: expected a CameraImage (rgb, intrinsics, pose), got "
                                f"{type(image).__name__}") from None
        if not isinstance(rgb, np.ndarray) or rgb.ndim != 3 or rgb.shape[2] != 3:
            shape = getattr(rgb, "shape", None)
            raise DetectorFault(f"detector: the picture must be an RGB array (height, width, 3), got shape {shape}; "
                                "convert grey or RGBA frames to RGB in the camera driver")
        if rgb.dtype != np.uint8:
            raise DetectorFault(f"detector: the picture must be uint8 (0..255), got {rgb.dtype}; scale and convert "
                                "it in the camera driver")
        if rgb.shape[:2] != (intr.height, intr.width):
            raise DetectorFault(f"detector: the picture is {rgb.shape[1]}x{rgb.shape[0]} but its intrinsics say "
                                f"{intr.width}x{intr.height}; the camera must report the intrinsics of this frame")
        if rgb.shape[0] < 8 or rgb.shape[1] < 8:
            raise DetectorFault(f"detector: the picture {rgb.shape[1]}x{rgb.shape[0]} is too small (at least 8x8)")
        return np.ascontiguousarray(rgb), intr, pose

    def _checked_blocks(self, view_blocks: np.ndarray) -> np.ndarray:
        blocks = np.asarray(view_blocks)
        n = self.frame.rows * self.frame.cols
        if blocks.ndim != 1 or blocks.size == 0 or not np.issubdtype(blocks.dtype, np.integer) \
                or blocks.min() < 0 or blocks.max() >= n:
            raise DetectorFault(f"detector: view_blocks must be a non-empty 1-d array of flat block indices in "
                                f"0..{n - 1} (geometry.view_square), got {view_blocks!r}")
        return blocks

    def _block_map(self, intr: Intrinsics, pose: CameraPose) -> np.ndarray:
        """The block under every pixel at the depth of the object's top face (cached per camera)."""
        key = (intr, pose)
        found = self._block_maps.get(key)
        if found is None:
            top = CameraPose((pose.position_m[0], pose.position_m[1], pose.position_m[2] - self.object_height_m))
            found = pixel_blocks(intr, top, self.frame)
            found.setflags(write=False)
            self._block_maps[key] = found
            if len(self._block_maps) > _CACHE_SIZE:
                self._block_maps.popitem(last=False)
        return found
