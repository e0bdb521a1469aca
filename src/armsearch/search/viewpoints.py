"""Viewpoints snapshot[C_j, Z_k] and the space reduction of Silaghi and Zheng, "POMDPs for Robotic Arm
Search and Reach to Known Objects", section 4 ("Space reduction", "Zoom of Camera", Figure 4).

A viewpoint puts the camera over the centre of block C_j at zoom level k: the view is the square of
``view_blocks`` x ``view_blocks`` blocks around C_j, clipped at the table edge; zoom is realised by
the camera height ``height_m``. The camera position in metres is the block centre (see
:mod:`armsearch.search.lattice`) at that height.

Space reduction ("auto") applies to the lowest zoom level only (the paper's zoom 1, the close-up
that confirms the object). The paper keeps one checkerboard colour for its 2x1 box (Figure 4a):
every placement covers two adjacent blocks, which have different colours. Generalised, two proven
rules are tried and the one keeping fewer centres wins:

* diagonal stripes ``(row + col) % m == p`` with ``m = min(h + w - 1)`` over the footprints
  (an ``h`` x ``w`` rectangle covers ``h + w - 1`` consecutive values of row + col, so it meets
  every residue class mod ``m``; ``m = 2`` is the checkerboard);
* a grid ``row % hm == p and col % wm == q`` with ``hm, wm`` the smallest footprint height, width.

Whatever rule is chosen, the coverage is then verified by computation: every placement must still
intersect at least one kept view, otherwise nothing is removed. Larger zoom levels keep every centre.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Literal

import numpy as np
import scipy.sparse as sp

from armsearch.pomdp.errors import ModelError
from armsearch.search.footprints import Placements
from armsearch.search.lattice import Lattice

Reduction = Literal["auto", "none"]


@dataclass(frozen=True)
class Zoom:
    """One zoom level: the view is ``view_blocks`` x ``view_blocks`` (odd) taken from ``height_m``."""

    level: int
    view_blocks: int
    height_m: float

    def __post_init__(self) -> None:
        if self.view_blocks < 1 or self.view_blocks % 2 == 0:
            raise ModelError(f"zoom level {self.level}: view_blocks must be odd and positive (1, 3, 5, ...) so "
                             f"that the view is centred on a block, got {self.view_blocks}")
        if not self.height_m > 0:
            raise ModelError(f"zoom level {self.level}: height_m must be positive, got {self.height_m}")

    @property
    def radius(self) -> int:
        """Blocks from the centre to the edge of the view (Chebyshev radius)."""
        return (self.view_blocks - 1) // 2


@dataclass(frozen=True, eq=False)
class Viewpoints:
    """All snapshot viewpoints, as arrays indexed by viewpoint (sorted by zoom level, then centre)."""

    lattice: Lattice
    zooms: tuple[Zoom, ...]
    centre: np.ndarray
    level: np.ndarray
    view_blocks: np.ndarray
    height_m: np.ndarray
    notes: tuple[str, ...]

    @property
    def n_viewpoints(self) -> int:
        return int(self.centre.size)

    @cached_property
    def names(self) -> tuple[str, ...]:
        r, c = np.divmod(self.centre, self.lattice.cols)
        return tuple(f"snap-r{a}c{b}z{k}" for a, b, k in zip(r, c, self.level, strict=True))

    @cached_property
    def positions_m(self) -> np.ndarray:
        """Camera positions (x, y, height) in metres, shape (V, 3)."""
        xy = self.lattice.centres_m()[self.centre]
        return np.column_stack([xy, self.height_m])

    @cached_property
    def coverage(self) -> sp.csr_array:
        """C[v, block] = 1 if viewpoint ``v`` sees ``block`` (clipped square); sparse (V, N)."""
        rows, cols = [], []
        r0, c0 = np.divmod(self.centre, self.lattice.cols)
        for zoom in self.zooms:
            ids = np.flatnonzero(self.level == zoom.level)
            k = zoom.radius
            dr, dc = (a.ravel() for a in np.meshgrid(np.arange(-k, k + 1), np.arange(-k, k + 1), indexing="ij"))
            r = r0[ids, None] + dr[None, :]
            c = c0[ids, None] + dc[None, :]
            inside = (r >= 0) & (r < self.lattice.rows) & (c >= 0) & (c < self.lattice.cols)
            rows.append(np.broadcast_to(ids[:, None], r.shape)[inside])
            cols.append((r * self.lattice.cols + c)[inside])
        row, col = np.concatenate(rows), np.concatenate(cols)
        return sp.csr_array((np.ones(row.size), (row, col)), shape=(self.n_viewpoints, self.lattice.n_blocks))

    def subset(self, keep: np.ndarray, reason: str = "") -> Viewpoints:
        """The viewpoints where ``keep`` (bool, shape (V,)) is True, in the same order."""
        keep = np.asarray(keep, dtype=bool)
        if keep.shape != (self.n_viewpoints,):
            raise ModelError(f"a viewpoint subset needs one flag per viewpoint ({self.n_viewpoints}), "
                             f"got shape {keep.shape}")
        if not keep.any():
            raise ModelError("a viewpoint subset must keep at least one viewpoint")
        note = (f"{int((~keep).sum())} viewpoint(s) removed" + (f": {reason}" if reason else ""),) \
            if not keep.all() else ()
        return Viewpoints(self.lattice, self.zooms, self.centre[keep], self.level[keep], self.view_blocks[keep],
                          self.height_m[keep], self.notes + note)

    def index(self, block: int | tuple[int, int], level: int) -> int:
        """Viewpoint index of snapshot[block, level]; raises if that viewpoint was reduced away."""
        b = self.lattice.index(*block) if isinstance(block, tuple) else int(block)
        hits = np.flatnonzero((self.centre == b) & (self.level == level))
        if hits.size == 0:
            levels = ", ".join(str(z.level) for z in self.zooms)
            raise ModelError(f"no viewpoint over block {self.lattice.block_name(b)} at zoom {level} "
                             f"(zoom levels: {levels}; the space reduction may have removed it)")
        return int(hits[0])


def _kept_by_rule(lattice: Lattice, placements: Placements) -> tuple[np.ndarray, str] | None:
    """The reduced set of zoom-1 centres (boolean mask over blocks) and its description, or None."""
    r, c = np.divmod(np.arange(lattice.n_blocks), lattice.cols)
    heights = [h for h, _, _, _ in placements.shapes]
    widths = [w for _, w, _, _ in placements.shapes]
    candidates: list[tuple[np.ndarray, str]] = []
    m = min(h + w - 1 for h, w, _, _ in placements.shapes)
    if m > 1:
        masks = [(r + c) % m == p for p in range(m)]
        p = int(np.argmin([x.sum() for x in masks]))
        name = "checkerboard" if m == 2 else "diagonal stripes"
        candidates.append((masks[p], f"{name} (row + col) % {m} == {p}"))
    hm, wm = min(heights), min(widths)
    if hm * wm > 1:
        masks = [(r % hm == p) & (c % wm == q) for p in range(hm) for q in range(wm)]
        k = int(np.argmin([x.sum() for x in masks]))
        p, q = divmod(k, wm)
        candidates.append((masks[k], f"grid row % {hm} == {p} and col % {wm} == {q}"))
    if not candidates:
        return None
    return min(candidates, key=lambda mc: int(mc[0].sum()))  # stable: the diagonal rule wins ties


def build_viewpoints(lattice: Lattice, zooms: Sequence[Zoom], placements: Placements,
                     reduction: Reduction = "auto") -> Viewpoints:
    """Viewpoints for every zoom level over every block, minus the zoom-1 space reduction."""
    if not zooms:
        raise ModelError("at least one zoom level is needed")
    levels = [z.level for z in zooms]
    if len(set(levels)) != len(levels):
        raise ModelError(f"duplicate zoom levels: {levels}")
    if reduction not in ("auto", "none"):
        raise ModelError(f"viewpoint reduction must be 'auto' or 'none', got {reduction!r}")
    ordered = tuple(sorted(zooms, key=lambda z: z.level))
    n = lattice.n_blocks
    lowest = ordered[0]
    keep = np.ones(n, dtype=bool)
    size = f"{placements.size_blocks[0]}x{placements.size_blocks[1]}"
    if reduction == "none":
        notes = [f"zoom {lowest.level}: kept all {n} viewpoints (reduction = none)"]
    else:
        rule = _kept_by_rule(lattice, placements)
        if rule is None:
            notes = [f"zoom {lowest.level}: kept all {n} viewpoints (a placement of the {size} object can cover "
                     "a single block, so every block needs its own view)"]
        else:
            mask, description = rule
            coverage = _single_level(lattice, lowest, np.flatnonzero(mask)).coverage
            hit = (placements.membership @ coverage.T).sum(axis=1) > 0
            if np.all(hit):
                keep = mask
                notes = [f"zoom {lowest.level}: kept {int(mask.sum())} of {n} viewpoints ({description}; every "
                         f"placement of the {size} object still covers a kept view, verified for all "
                         f"{placements.n_placements} placements)"]
            else:
                notes = [f"zoom {lowest.level}: kept all {n} viewpoints ({description} would leave "
                         f"{int((~hit).sum())} placements unseen)"]
    if len(ordered) > 1:
        notes.append(f"zoom {', '.join(str(z.level) for z in ordered[1:])}: kept all {n} centres each")
    centres = [np.flatnonzero(keep)] + [np.arange(n)] * (len(ordered) - 1)
    return _assemble(lattice, ordered, centres, tuple(notes))


def _single_level(lattice: Lattice, zoom: Zoom, centres: np.ndarray) -> Viewpoints:
    return _assemble(lattice, (zoom,), [centres], ())


def _assemble(lattice: Lattice, zooms: tuple[Zoom, ...], centres: list[np.ndarray],
              notes: tuple[str, ...]) -> Viewpoints:
    sizes = [c.size for c in centres]
    return Viewpoints(
        lattice=lattice,
        zooms=zooms,
        centre=np.concatenate(centres).astype(np.int64),
        level=np.repeat([z.level for z in zooms], sizes).astype(np.int64),
        view_blocks=np.repeat([z.view_blocks for z in zooms], sizes).astype(np.int64),
        height_m=np.repeat([float(z.height_m) for z in zooms], sizes),
        notes=notes,
    )
