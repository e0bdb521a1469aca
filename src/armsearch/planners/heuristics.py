"""Baseline planners for the structured search model: greedy information gain, Blackwell's index rule,
a boustrophedon raster and a rule-based coarse-to-fine search.

References:

* greedy: one-step expected information gain per unit cost, the myopic rule of the seed paper's
  introduction (Silaghi and Zheng, "POMDPs for Robotic Arm Search and Reach to Known Objects": "one of
  the possible points of observation is selected such as to maximize the expected amount of
  information gathered"). For a binary observation the gain is the mutual information

      IG(v) = H(b) - sum_o P(o | b, v) H(b^{v,o}) = h2(P(O1 | b, v)) - sum_h b(h) h2(P(O1 | v, h))

  (h2 the binary entropy, bits). With P(O1 | v, h) = false_alarm + D[v, h] and D sparse, the second
  term is h2(false_alarm) + E @ b with E[v, h] = h2(false_alarm + D[v, h]) - h2(false_alarm) on the
  nonzeros of D only: two sparse products give IG for every viewpoint at once. For a drifting object
  b is the belief at the picture, predicted over the interval to each viewpoint: D and E are folded
  over the drift (:mod:`armsearch.search.folding`) and the products stay two. The unit is the
  action's cost, or its seconds when the scenario gives a ``[timing]`` table (information per
  second of robot time).
* index: Blackwell's index rule for a stationary object and single-cell looks (Blackwell 1962, in
  Matula, "A periodic optimal search", Amer. Math. Monthly 71, 1964; Ross, "Introduction to Stochastic
  Dynamic Programming", 1983, ch. III; Stone, "Theory of Optimal Search", 1975): look next at the cell
  maximizing p_i q_i / c_i. It minimizes the expected cost of detection when only single-cell looks
  exist and there are no false alarms.
* raster, coarse-to-fine and flow-sweep: rule-based sweeps, documented on their classes (flow-sweep:
  the coarse tiles from the downstream end against the flow, the baseline for a moving object).

Stopping. These planners only choose snapshots; the episode loop (``armsearch.evaluation.episode``)
applies the scenario's stop rule (``zoom1-positive`` or ``confidence``) and the snapshot budget. A
planner ends the search itself (``Decision(viewpoint=None)``, declaration left to the loop) only when
its own criterion finds nothing worth looking at: greedy when no snapshot gains ``min_gain_bits``,
index when no close-up view can detect the object with probability ``min_detection``, raster after
its ``passes`` (default: never) or when no view holds ``min_mass``, coarse-to-fine when no view holds
``min_mass``.

Every per-decision computation is a sparse matrix-vector product over (viewpoints x hypotheses) plus
O(V) vector work; none loops in Python over hypotheses or viewpoints.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any

import numpy as np
import scipy.sparse as sp

from armsearch.planners.base import Decision, Planner
from armsearch.pomdp.errors import ArmsearchError, ModelError
from armsearch.search.folding import FoldedTable, shared
from armsearch.search.structured import SearchModel

#: Relative tolerance under which two scores count as tied (ties go to the shorter camera travel).
TIE_TOLERANCE = 1e-9


# ---------------------------------------------------------------------------- shared pieces


def binary_entropy(p: np.ndarray | float) -> np.ndarray:
    """h2(p) = -p log2 p - (1 - p) log2 (1 - p) in bits, elementwise, with h2(0) = h2(1) = 0."""
    p = np.clip(np.asarray(p, dtype=float), 0.0, 1.0)
    q = 1.0 - p
    with np.errstate(divide="ignore", invalid="ignore"):
        out = -np.where(p > 0, p * np.log2(p), 0.0) - np.where(q > 0, q * np.log2(q), 0.0)
    return out


def travel_from(search: SearchModel, pose: int, viewpoints: np.ndarray | None = None) -> np.ndarray:
    """Camera travel in metres from ``pose`` to each of ``viewpoints`` (default: all), shape (len,)."""
    positions = search.viewpoints.positions_m
    if viewpoints is not None:
        positions = positions[viewpoints]
    d = positions - search.pose_positions_m[pose + 1]
    return np.sqrt(np.einsum("ij,ij->i", d, d))


def snapshot_costs(search: SearchModel, pose: int, viewpoints: np.ndarray | None = None) -> np.ndarray:
    """snapshot_cost + motion_cost_per_m * travel (+ time_cost_per_s * interval) from ``pose``, for
    ``viewpoints`` (default: all)."""
    n = search.n_viewpoints if viewpoints is None else len(viewpoints)
    if search.time_cost_per_s > 0:
        return search.action_costs(pose, viewpoints)
    if search.motion_cost_per_m == 0:
        return np.full(n, search.snapshot_cost)
    return search.snapshot_cost + search.motion_cost_per_m * travel_from(search, pose, viewpoints)


def per_unit(search: SearchModel, poses: np.ndarray) -> np.ndarray:
    """What a score is divided by, per row's pose and viewpoint (R, V): the action's seconds when the
    scenario gives a ``[timing]`` table, else its cost (snapshot, motion and time costs)."""
    poses = np.atleast_1d(np.asarray(poses))
    if search.timing.given:
        return search.interval_s(poses)
    return search.action_costs(poses)


def in_view(search: SearchModel, viewpoints: np.ndarray | None = None) -> sp.csr_array:
    """M[v, h] = 1 if hypothesis ``h`` has a block in the view of ``viewpoints[v]``; sparse (len, H).

    The absent (and gone) columns are empty, so ``in_view(search) @ b`` is P(object in view) for each
    viewpoint.
    """
    coverage = search.viewpoints.coverage
    if viewpoints is not None:
        coverage = coverage[np.asarray(viewpoints)]
    meets = sp.csr_array(coverage @ search.hypothesis_blocks.T)
    meets.data[:] = 1.0
    return meets


def _normalized(search: SearchModel, belief: np.ndarray) -> np.ndarray:
    b = np.asarray(belief, dtype=float)
    if b.shape != (search.n_hypotheses,):
        raise ModelError(f"{search.name}: a belief over hypotheses needs {search.n_hypotheses} entries, "
                         f"got shape {b.shape}")
    total = b.sum()
    if not total > 0 or np.any(b < 0) or not np.all(np.isfinite(b)):
        raise ModelError(f"{search.name}: a belief must be finite, >= 0 and not all zero")
    return b / total


def _best(scores: np.ndarray, search: SearchModel, pose: int, viewpoints: np.ndarray | None = None) -> int:
    """Position of the highest score; among (near) ties, the shortest travel from ``pose`` to
    ``viewpoints[position]`` (default: position = viewpoint), then the first."""
    top = scores.max()
    tied = np.flatnonzero(scores >= top - TIE_TOLERANCE * max(abs(top), 1e-300))
    if tied.size == 1:
        return int(tied[0])
    ids = tied if viewpoints is None else viewpoints[tied]
    return int(tied[np.argmin(travel_from(search, pose, ids))])


def _levels(search: SearchModel) -> np.ndarray:
    """Zoom levels of the scenario, ascending (the first is the close-up)."""
    return np.array(sorted(z.level for z in search.viewpoints.zooms))


# ---------------------------------------------------------------------------- greedy


class GreedyPlanner:
    """One-step expected information gain (bits) per unit cost, or per second of the action when the
    scenario gives ``[timing]``; ends when no snapshot gains ``min_gain_bits``. A zero cost (free
    snapshot, no motion) is floored at ``min_cost``, so with all costs zero the planner maximizes the
    gain itself. A drifting object is scored where it will be at each picture."""

    name = "greedy"

    def __init__(self, search: SearchModel, min_gain_bits: float = 1e-6, min_cost: float = 1e-9) -> None:
        if not min_cost > 0:
            raise ModelError(f"greedy planner: min_cost must be positive, got {min_cost}")
        self.search = search
        self.min_gain_bits = float(min_gain_bits)
        self.min_cost = float(min_cost)
        fa = search.detection.false_alarm
        excess = search.seen_excess.tocsr()
        self._excess = excess
        self._h2_false_alarm = float(binary_entropy(fa))
        self._entropy_excess = sp.csr_array(
            (binary_entropy(fa + excess.data) - self._h2_false_alarm, excess.indices, excess.indptr),
            shape=excess.shape)
        # D and E stacked, (2V, H): one folded product per pose gives both
        self._folded = shared(search, "seen_and_entropy_excess",
                              lambda: sp.csr_array(sp.vstack([self._excess, self._entropy_excess], format="csr")))

    def reset(self) -> None:
        """The planner keeps no state between decisions."""

    def information_gain(self, belief: np.ndarray, pose: int = -1) -> np.ndarray:
        """IG(v) in bits for every viewpoint from camera pose ``pose``, shape (V,); the belief is normalized
        first (``pose`` matters only for a drifting object)."""
        return self.information_gains(_normalized(self.search, belief)[None, :], np.array([pose]))[0]

    def information_gains(self, beliefs: np.ndarray, poses: np.ndarray | None = None) -> np.ndarray:
        """IG(v) in bits for rows of normalized beliefs (R, H) at camera ``poses`` (R,) (needed for a
        drifting object), shape (R, V): two (folded) products."""
        if self.search.is_static:
            excess = np.asarray(self._excess @ beliefs.T).T
            entropy_excess = np.asarray(self._entropy_excess @ beliefs.T).T
        else:
            if poses is None:
                raise ModelError("information gains of a drifting object need the camera poses")
            both = self._folded.dot(beliefs, poses)
            excess, entropy_excess = both[:, : self.search.n_viewpoints], both[:, self.search.n_viewpoints:]
        p_seen = np.clip(self.search.detection.false_alarm + excess, 0.0, 1.0)
        conditional = self._h2_false_alarm + entropy_excess
        return np.maximum(binary_entropy(p_seen) - conditional, 0.0)

    def scores(self, beliefs: np.ndarray, poses: np.ndarray) -> np.ndarray:
        """Gain per unit (:func:`per_unit`) for rows of normalized beliefs at ``poses``, (R, V); -inf where
        a snapshot gains less than ``min_gain_bits``."""
        gain = self.information_gains(beliefs, poses)
        return np.where(gain >= self.min_gain_bits,
                        gain / np.maximum(per_unit(self.search, poses), self.min_cost), -np.inf)

    def plan(self, belief: np.ndarray, pose: int) -> Decision:
        ratio = self.scores(_normalized(self.search, belief)[None, :], np.array([pose]))[0]
        if not np.isfinite(ratio.max()):
            return Decision()
        return Decision(viewpoint=_best(ratio, self.search, pose))


# ---------------------------------------------------------------------------- index rule


class IndexPlanner:
    """Blackwell's index rule over the close-up (lowest-zoom) viewpoints: argmax p_v q_v / c_v.

    p_v q_v is the probability that snapshot v detects the object: sum over placements in view of
    b(h) P(O1 | v, h). For 1x1 views this is exactly P(object covers block) * (detection probability at
    distance 0) -- the classical index; for a larger close-up view it counts each placement at its own
    distance. c_v is the snapshot cost from the current pose (floored at ``min_cost``). Optimal (least
    expected cost to detection) when every view is 1x1, there are no false alarms and the costs do not
    depend on the pose; otherwise a heuristic. Ends when no view detects with probability
    ``min_detection``.
    """

    name = "index"

    def __init__(self, search: SearchModel, min_detection: float = 1e-12, min_cost: float = 1e-9) -> None:
        if not min_cost > 0:
            raise ModelError(f"index planner: min_cost must be positive, got {min_cost}")
        self.search = search
        self.min_detection = float(min_detection)
        self.min_cost = float(min_cost)
        level = _levels(search)[0]
        self.viewpoints = np.flatnonzero(search.viewpoints.level == level)
        meets = in_view(search, self.viewpoints)
        excess = search.seen_excess.tocsr()[self.viewpoints]
        self._detect = (search.detection.false_alarm * meets + excess).tocsr()
        self._folded = FoldedTable(search, self._detect, self.viewpoints)

    def reset(self) -> None:
        """The planner keeps no state between decisions."""

    def detection_probabilities(self, belief: np.ndarray, pose: int = -1) -> np.ndarray:
        """p_v q_v for the close-up viewpoints ``self.viewpoints`` (at the picture's time for a drifting
        object, whose interval depends on the camera ``pose``), shape (len(self.viewpoints),)."""
        b = _normalized(self.search, belief)
        return self._detect @ b if self.search.is_static else self._folded.dot(b, np.array([pose]))[0]

    def plan(self, belief: np.ndarray, pose: int) -> Decision:
        detect = self.detection_probabilities(belief, pose)
        if not detect.max() >= self.min_detection:
            return Decision()
        costs = snapshot_costs(self.search, pose, self.viewpoints)
        index = np.where(detect >= self.min_detection, detect / np.maximum(costs, self.min_cost), -np.inf)
        return Decision(viewpoint=int(self.viewpoints[int(np.argmax(index))]))


# ---------------------------------------------------------------------------- raster


def boustrophedon_order(search: SearchModel, level: int | None = None) -> np.ndarray:
    """The viewpoints of a zoom level (default: the lowest) row by row, left to right on the first row
    holding one, right to left on the next, and so on."""
    lvl = _levels(search)[0] if level is None else level
    ids = np.flatnonzero(search.viewpoints.level == lvl)
    if ids.size == 0:
        raise ModelError(f"{search.name}: no viewpoints at zoom level {lvl}")
    rows, cols = np.divmod(search.viewpoints.centre[ids], search.lattice.cols)
    rank = np.unique(rows, return_inverse=True)[1]  # 0, 1, 2, ... over the rows that hold a view
    key_col = np.where(rank % 2 == 0, cols, -cols)
    return ids[np.lexsort((key_col, rows))]


class RasterPlanner:
    """A boustrophedon scan of the close-up viewpoints (see :func:`boustrophedon_order`).

    Viewpoints whose view holds less than ``min_mass`` of the belief (P(object in view)) are skipped.
    After a full pass the scan turns round and runs the path backwards (so the camera does not fly
    back to the start), pass after pass: the snapshot budget or the stop rule ends it, or ``passes``
    when given. It also ends when no viewpoint holds ``min_mass``.
    """

    name = "raster"

    def __init__(self, search: SearchModel, min_mass: float = 1e-9, passes: int | None = None) -> None:
        if passes is not None and passes < 1:
            raise ModelError(f"raster planner: passes must be at least 1 (or None for no limit), got {passes}")
        self.search = search
        self.min_mass = float(min_mass)
        self.passes = passes
        self.order = boustrophedon_order(search)
        self._meets = FoldedTable(search, in_view(search, self.order), self.order)  # rows follow self.order
        self.reset()

    def reset(self) -> None:
        """Start again at the beginning of the first pass."""
        self._pass = 0
        self._cursor = 0  # position in the current pass

    def plan(self, belief: np.ndarray, pose: int) -> Decision:
        mass = self._meets.dot(_normalized(self.search, belief), np.array([pose]))[0]
        if not mass.max() >= self.min_mass:
            return Decision()
        while self.passes is None or self._pass < self.passes:
            along = mass if self._pass % 2 == 0 else mass[::-1]
            ahead = np.flatnonzero(along[self._cursor:] >= self.min_mass)
            if ahead.size:
                position = self._cursor + int(ahead[0])
                self._cursor = position + 1
                k = position if self._pass % 2 == 0 else self.order.size - 1 - position
                return Decision(viewpoint=int(self.order[k]))
            self._pass += 1
            self._cursor = 0
        return Decision()


# ---------------------------------------------------------------------------- coarse-to-fine


def tile_centres(n: int, radius: int) -> np.ndarray:
    """Centres (0..n-1) of views of half-width ``radius`` covering a line of ``n`` blocks, without
    overlap where possible: tile j starts at j (2 radius + 1) and is centred radius blocks further, or
    on the last block when that lies off the table (then it overlaps its neighbour only if it must)."""
    width = 2 * radius + 1
    if n <= width:
        return np.array([(n - 1) // 2])
    starts = np.arange(0, n, width)
    return np.minimum(starts + radius, n - 1)


class CoarseToFinePlanner:
    """A rule-based hierarchical search over the zoom levels, coarsest first.

    Let m_l = the largest P(object in view) over the viewpoints of zoom level l. Going from the
    coarsest level down, the search works at the first level whose m_l is below ``confident`` (at the
    lowest level if every coarser one reaches it): while no large view is confidently known to hold
    the object, it looks with large views; once one is, it descends a level, and so on to the close-up;
    when negative looks drain a level's confidence it climbs back. At the chosen level it takes the
    viewpoint with the most mass in view (ties: the shortest camera travel). At the coarsest level it
    chooses among tiles of the table only (:func:`tile_centres` along rows and columns), when that
    level keeps all of them. Ends when no viewpoint holds ``min_mass``.
    """

    name = "coarse-to-fine"

    def __init__(self, search: SearchModel, confident: float = 0.8, min_mass: float = 1e-9) -> None:
        if not 0.0 < confident <= 1.0:
            raise ModelError(f"coarse-to-fine planner: confident must lie in (0, 1], got {confident}")
        self.search = search
        self.confident = float(confident)
        self.min_mass = float(min_mass)
        vp = search.viewpoints
        self.levels = _levels(search)[::-1]  # coarsest first
        self._meets = FoldedTable(search, in_view(search))
        self._members = [np.flatnonzero(vp.level == level) for level in self.levels]
        self.tiles = self._tiles()

    def _tiles(self) -> np.ndarray:
        """Viewpoints of the coarsest level tiling the table (all of that level's if one is missing)."""
        vp, lattice = self.search.viewpoints, self.search.lattice
        zoom = next(z for z in vp.zooms if z.level == self.levels[0])
        r = tile_centres(lattice.rows, zoom.radius)
        c = tile_centres(lattice.cols, zoom.radius)
        blocks = (r[:, None] * lattice.cols + c[None, :]).ravel()
        members = self._members[0]
        position = np.full(lattice.n_blocks, -1)
        position[vp.centre[members]] = members
        tiles = position[blocks]
        return members if np.any(tiles < 0) else tiles

    def reset(self) -> None:
        """The planner keeps no state between decisions."""

    def level_index(self, mass: np.ndarray) -> int:
        """Index into ``self.levels`` (coarsest first) of the level to work at, given the mass in view."""
        for k, members in enumerate(self._members[:-1]):
            if mass[members].max() < self.confident:
                return k
        return len(self._members) - 1

    def mass_in_view(self, belief: np.ndarray, pose: int) -> np.ndarray:
        """P(object in view) at each viewpoint's picture, from camera ``pose``, shape (V,)."""
        return self._meets.dot(_normalized(self.search, belief), np.array([pose]))[0]

    def plan(self, belief: np.ndarray, pose: int) -> Decision:
        mass = self.mass_in_view(belief, pose)
        if not mass.max() >= self.min_mass:
            return Decision()
        k = self.level_index(mass)
        candidates = self.tiles if k == 0 else self._members[k]
        if not mass[candidates].max() >= self.min_mass:  # only if a tile could miss some mass
            candidates = np.flatnonzero(mass >= self.min_mass)
        return Decision(viewpoint=int(candidates[_best(mass[candidates], self.search, pose, candidates)]))


# ---------------------------------------------------------------------------- flow sweep


def sweep_order(search: SearchModel, viewpoints: np.ndarray) -> np.ndarray:
    """``viewpoints`` sorted against the flow: downstream end first (highest index along the motion axis;
    columns for a static object), then upstream, crossing the flow back and forth (boustrophedon)."""
    rows, cols = np.divmod(search.viewpoints.centre[viewpoints], search.lattice.cols)
    along, across = (cols, rows) if search.motion.axis == "cols" else (rows, cols)
    rank = np.unique(-along, return_inverse=True)[1]  # 0 at the downstream end
    key = np.where(rank % 2 == 0, across, -across)
    return np.asarray(viewpoints)[np.lexsort((key, -along))]


class FlowSweepPlanner(CoarseToFinePlanner):
    """The sweep a production-line engineer would write: the coarsest level's tiles of the table
    (:func:`tile_centres`), from the downstream end, where a moving object leaves first, upstream
    against the flow (:func:`sweep_order`; a tile the object may drift into later is met again by the
    front coming the other way), over and over; once a view holds the object with probability
    ``confident`` it descends the zoom levels like :class:`CoarseToFinePlanner`. Tiles holding less
    than ``min_mass`` are skipped; ends when no viewpoint holds ``min_mass``."""

    name = "flow-sweep"

    def __init__(self, search: SearchModel, confident: float = 0.8, min_mass: float = 1e-9) -> None:
        super().__init__(search, confident, min_mass)
        self.sweep = sweep_order(search, self.tiles)
        self.reset()

    def reset(self) -> None:
        """Start again at the downstream end."""
        self._cursor = 0

    def plan(self, belief: np.ndarray, pose: int) -> Decision:
        mass = self.mass_in_view(belief, pose)
        if not mass.max() >= self.min_mass:
            return Decision()
        k = self.level_index(mass)
        if k > 0:
            candidates = self._members[k]
            return Decision(viewpoint=int(candidates[_best(mass[candidates], self.search, pose, candidates)]))
        n = self.sweep.size
        for step in range(n):
            position = (self._cursor + step) % n
            if mass[self.sweep[position]] >= self.min_mass:
                self._cursor = (position + 1) % n
                return Decision(viewpoint=int(self.sweep[position]))
        candidates = np.flatnonzero(mass >= self.min_mass)  # only if no tile holds the mass left
        return Decision(viewpoint=int(candidates[_best(mass[candidates], self.search, pose, candidates)]))


# ---------------------------------------------------------------------------- registry

PLANNERS: dict[str, Callable[..., Planner]] = {
    "greedy": GreedyPlanner,
    "index": IndexPlanner,
    "raster": RasterPlanner,
    "coarse-to-fine": CoarseToFinePlanner,
    "flow-sweep": FlowSweepPlanner,
}


def make_heuristic_planner(name: str, search: SearchModel, **options: Any) -> Planner:
    """The baseline planner ``name`` (a key of :data:`PLANNERS`) for ``search``, with its keyword options."""
    try:
        factory = PLANNERS[name]
    except KeyError:
        raise ArmsearchError(f"unknown planner {name!r}; heuristic planners: {', '.join(PLANNERS)}") from None
    parameters = inspect.signature(factory).parameters
    unknown = sorted(set(options) - (set(parameters) - {"search"}))
    if unknown:
        allowed = ", ".join(p for p in parameters if p != "search")
        raise ArmsearchError(f"planner {name!r}: unknown option(s) {', '.join(unknown)} (options: {allowed})")
    return factory(search, **options)
