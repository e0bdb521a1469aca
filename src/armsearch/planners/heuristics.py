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

from armsearch.errors import require_at_least, require_positive
from armsearch.planners.base import Decision, Planner, best_viewpoint, normalized_belief
from armsearch.pomdp.errors import ConfigurationError, ModelError, PlannerOptionError
from armsearch.search.folding import FoldedTable
from armsearch.search.onestep import InformationGains, per_unit, snapshot_costs
from armsearch.search.structured import SearchModel

# ---------------------------------------------------------------------------- shared pieces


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


def _levels(search: SearchModel) -> np.ndarray:
    """Zoom levels of the scenario, ascending (the first is the close-up)."""
    return np.array(sorted(z.level for z in search.viewpoints.zooms))


# ---------------------------------------------------------------------------- greedy


class GreedyPlanner:
    """One-step expected information gain (bits, :class:`~armsearch.search.onestep.InformationGains`) per
    unit cost, or per second of the action when the scenario gives ``[timing]``; ends when no snapshot
    gains ``min_gain_bits``. A drifting object is scored where it will be at each picture. Options:

    * ``min_gain_bits``: the least gain (bits) worth a snapshot; default 1e-6.
    * ``min_cost``: floor of the unit a gain is divided by, so that with all costs zero the planner
      maximizes the gain itself; default 1e-9.
    """

    name = "greedy"

    def __init__(self, search: SearchModel, min_gain_bits: float = 1e-6, min_cost: float = 1e-9) -> None:
        require_positive("greedy", "min_cost", min_cost, error=PlannerOptionError)
        self.search = search
        self.min_gain_bits = float(min_gain_bits)
        self.min_cost = float(min_cost)
        self._gains = InformationGains(search)

    def reset(self) -> None:
        """The planner keeps no state between decisions."""

    def information_gain(self, belief: np.ndarray, pose: int = -1) -> np.ndarray:
        """IG(v) in bits for every viewpoint from camera pose ``pose``, shape (V,); the belief is normalized
        first (``pose`` matters only for a drifting object)."""
        return self.information_gains(normalized_belief(self.search, belief)[None, :], np.array([pose]))[0]

    def information_gains(self, beliefs: np.ndarray, poses: np.ndarray | None = None) -> np.ndarray:
        """IG(v) in bits for rows of normalized beliefs (R, H) at camera ``poses`` (R,) (needed for a
        drifting object), shape (R, V): two (folded) products."""
        return self._gains(beliefs, poses)

    def scores(self, beliefs: np.ndarray, poses: np.ndarray) -> np.ndarray:
        """Gain per unit (:func:`per_unit`) for rows of normalized beliefs at ``poses``, (R, V); -inf where
        a snapshot gains less than ``min_gain_bits``."""
        gain = self.information_gains(beliefs, poses)
        return np.where(gain >= self.min_gain_bits,
                        gain / np.maximum(per_unit(self.search, poses), self.min_cost), -np.inf)

    def plan(self, belief: np.ndarray, pose: int) -> Decision:
        ratio = self.scores(normalized_belief(self.search, belief)[None, :], np.array([pose]))[0]
        if not np.isfinite(ratio.max()):
            return Decision()
        return Decision(viewpoint=best_viewpoint(ratio, self.search, pose))


# ---------------------------------------------------------------------------- index rule


class IndexPlanner:
    """Blackwell's index rule over the close-up (lowest-zoom) viewpoints: argmax p_v q_v / c_v.

    p_v q_v is the probability that snapshot v detects the object: sum over placements in view of
    b(h) P(O1 | v, h). For 1x1 views this is exactly P(object covers block) * (detection probability at
    distance 0) -- the classical index; for a larger close-up view it counts each placement at its own
    distance. c_v is the snapshot cost from the current pose. Optimal (least expected cost to
    detection) when every view is 1x1, there are no false alarms and the costs do not depend on the
    pose; otherwise a heuristic. Options:

    * ``min_detection``: the least detection probability worth a snapshot (none: the search ends);
      default 1e-12.
    * ``min_cost``: floor of c_v; default 1e-9.
    """

    name = "index"

    def __init__(self, search: SearchModel, min_detection: float = 1e-12, min_cost: float = 1e-9) -> None:
        require_positive("index", "min_cost", min_cost, error=PlannerOptionError)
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
        b = normalized_belief(self.search, belief)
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

    After a full pass the scan turns round and runs the path backwards (so the camera does not fly
    back to the start), pass after pass, until the snapshot budget or the stop rule ends it. Options:

    * ``min_mass``: viewpoints whose view holds less of the belief (P(object in view)) are skipped, and
      the search ends when none holds it; default 1e-9.
    * ``passes``: passes after which the scan ends; None: no limit; default None.
    """

    name = "raster"

    def __init__(self, search: SearchModel, min_mass: float = 1e-9, passes: int | None = None) -> None:
        require_at_least("raster", "passes", passes, 1, error=PlannerOptionError, none_means="no limit")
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
        mass = self._meets.dot(normalized_belief(self.search, belief), np.array([pose]))[0]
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
    level keeps all of them. Options:

    * ``confident``: the mass in view at which the search descends a level; default 0.8.
    * ``min_mass``: the search ends when no viewpoint holds this much of the belief; default 1e-9.
    """

    name = "coarse-to-fine"

    def __init__(self, search: SearchModel, confident: float = 0.8, min_mass: float = 1e-9) -> None:
        if not 0.0 < confident <= 1.0:
            raise PlannerOptionError(f"coarse-to-fine: confident must lie in (0, 1], got {confident}; give "
                                     "0 < confident <= 1")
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
        return self._meets.dot(normalized_belief(self.search, belief), np.array([pose]))[0]

    def plan(self, belief: np.ndarray, pose: int) -> Decision:
        mass = self.mass_in_view(belief, pose)
        if not mass.max() >= self.min_mass:
            return Decision()
        k = self.level_index(mass)
        candidates = self.tiles if k == 0 else self._members[k]
        if not mass[candidates].max() >= self.min_mass:  # only if a tile could miss some mass
            candidates = np.flatnonzero(mass >= self.min_mass)
        return Decision(viewpoint=int(candidates[best_viewpoint(mass[candidates], self.search, pose, candidates)]))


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
    ``confident`` it descends the zoom levels like :class:`CoarseToFinePlanner`. Options:

    * ``confident``: the mass in view at which the search descends a level; default 0.8.
    * ``min_mass``: tiles holding less of the belief are skipped, and the search ends when no viewpoint
      holds it; default 1e-9.
    """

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
            return Decision(viewpoint=int(candidates[best_viewpoint(mass[candidates], self.search, pose, candidates)]))
        n = self.sweep.size
        for step in range(n):
            position = (self._cursor + step) % n
            if mass[self.sweep[position]] >= self.min_mass:
                self._cursor = (position + 1) % n
                return Decision(viewpoint=int(self.sweep[position]))
        candidates = np.flatnonzero(mass >= self.min_mass)  # only if no tile holds the mass left
        return Decision(viewpoint=int(candidates[best_viewpoint(mass[candidates], self.search, pose, candidates)]))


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
        raise ConfigurationError(f"unknown planner {name!r}; heuristic planners: {', '.join(PLANNERS)}") from None
    parameters = inspect.signature(factory).parameters
    unknown = sorted(set(options) - (set(parameters) - {"search"}))
    if unknown:
        allowed = ", ".join(p for p in parameters if p != "search")
        raise PlannerOptionError(f"planner {name!r}: unknown option(s) {', '.join(unknown)} (options: {allowed}); "
                                 "give only these options")
    return factory(search, **options)
