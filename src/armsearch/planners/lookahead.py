"""Online belief-tree search on the structured search model: the ``lookahead`` planner.

The model is the fast path of Silaghi and Zheng, "POMDPs for Robotic Arm Search and Reach to Known
Objects" (:class:`armsearch.search.SearchModel`): a belief over hypotheses, a known camera pose, and
likelihood vectors L[v][o] whose in-view part D = ``seen_excess`` is sparse. The search is the
online lookahead of Ross, Pineau, Paquet and Chaib-draa, "Online Planning Algorithms for POMDPs"
(JAIR 32, 2008): an AND-OR tree over snapshots and observations rooted at the current belief, its
fringe valued by offline bounds (with lower-bound leaves the tree value is itself a lower bound on
V*, the value of a policy), deepened one whole level at a time until the budget ends (iterative
deepening: the answer is always that of the deepest complete tree). The Bellman recursion is the
one of :mod:`armsearch.search.values`::

    V(b, p) = max( F(b), max_v Q(b, p, v) )           F = stop (mode) or best declaration
    Q(b, p, v) = R(b, p, v) + gamma sum_o P(o | b, v) V(b^{v,o}, v)
    V(b, p) = leaf(b, p) at the fringe

    plan(b0, p0):
        score(root)                      # Q1(v) = R + gamma sum_o P(o|b,v) leaf(b^{v,o}, v), for EVERY v
        while depth < max depth and the next level fits the budget (nodes, time):
            for every node of the last level, its ``width`` best viewpoints per zoom (by Q1), o in {O1, O2}:
                child = b^{v,o}; score(child)
        back up V level by level; return the argmax over {end, viewpoints} at the root

Structure that keeps it fast (no loss of exactness in what is computed):

* *Scoring* is the exact one-step layer for every viewpoint at once. P(O1 | b, v) = false_alarm +
  (D b)_v, and the end value of every posterior follows from the largest group mass after (v, o),
  split into the groups the view touches (a segment maximum over D's entries) and those it does
  not (the largest untouched mass, from the few largest masses): see :class:`EndValues`.
* *Local updates*: a snapshot v changes only the hypotheses in view v; beyond one common scale
  factor the child's D b' and touched maxima differ from the parent's only on the views sharing a
  hypothesis (or group) with view v, a few hundred whatever the lattice size. The root costs
  O(nnz(D)); every other node O(V + H) plus that local part.
* *Pruning by value and zoom*: only the ``width`` best viewpoints of each zoom level (by the
  one-step score) get children, so that coarse views, whose worth shows only one step later, are
  always searched next to the close-ups. The others keep their one-step value (a lower bound).

With ``width=None``, no node or time budget and :class:`ZeroLeaf`, the tree is the full depth-d tree
and the root value is exactly :func:`armsearch.search.values.horizon_value` (tested).

Why whole levels rather than AEMS-style best-first expansion of the fringe node with the largest
gap (Ross and Chaib-draa, IJCAI 2007): the cheap lower bound (end now) is far below V* on a spread
belief, so in a tree of uneven depth the actions whose subtrees were expanded more look better for
that reason alone; on the built-in scenario best-first with 40-100 nodes searched worse than the
naive close-up scan, while equal-depth trees of similar size (157 nodes) beat it clearly.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import scipy.sparse as sp

from armsearch.planners.base import Decision
from armsearch.planners.rollout import RolloutPlanner
from armsearch.pomdp.belief import IMPOSSIBLE_BELOW
from armsearch.pomdp.errors import ModelError
from armsearch.search.detection import SEEN
from armsearch.search.planning import ScenarioPolicy
from armsearch.search.structured import HOME, SearchModel

#: Default tree depth (snapshots ahead), width (viewpoints expanded per node and zoom level) and
#: node budget per decision (a level is only started when all of it fits).
DEFAULT_DEPTH = 3
DEFAULT_WIDTH = 2
DEFAULT_EXPANSIONS = 400
#: Greedy rollouts that check an ending the tree chooses (0: none; see LookaheadPlanner).
DEFAULT_FLOOR_ROLLOUTS = 32
#: Nodes x viewpoints scored in one vectorized chunk.
SCORE_CHUNK = 1 << 19
#: Bytes of local-update index arrays (per view) kept between snapshots and decisions.
VIEW_CACHE_BYTES = 16 << 20
#: Solvers whose alpha vectors bound V* from above (the others' vectors are values of policies).
UPPER_BOUND_SOLVERS = frozenset({"qmdp", "fib"})


# ---------------------------------------------------------------------------- end values, one step ahead


@dataclass(frozen=True, eq=False)
class Successors:
    """One step ahead of rows of beliefs, for every viewpoint v and observation o.

    ``probabilities[i, j, o] = P(o | b_i, v)``; ``ends[i, j, o] = P(o | b_i, v) F(b_i^{v,o})``, the end
    value of the posterior weighted by its probability; ``modes[i, j, o] = P(o | b_i, v) max_h
    b_i^{v,o}(h)`` when the groups are the hypotheses (else None). Column j is viewpoint j, or
    ``viewpoints[i, j]`` when ``viewpoints`` (n, k) is given (a subset of the viewpoints per row).
    """

    beliefs: np.ndarray
    poses: np.ndarray
    probabilities: np.ndarray
    ends: np.ndarray
    modes: np.ndarray | None
    viewpoints: np.ndarray | None = None
    #: a drifting object's belief at each viewpoint's picture, (n, V or k, H); None when it is static
    at_pictures: np.ndarray | None = None

    def select(self, viewpoints: np.ndarray) -> Successors:
        """The columns ``viewpoints`` (n, k) of every row (of successors over all viewpoints)."""
        rows = np.arange(self.beliefs.shape[0])[:, None]
        modes = None if self.modes is None else self.modes[rows, viewpoints]
        pictures = None if self.at_pictures is None else self.at_pictures[rows, viewpoints]
        return Successors(self.beliefs, self.poses, self.probabilities[rows, viewpoints],
                          self.ends[rows, viewpoints], modes, viewpoints, pictures)


@dataclass(frozen=True, eq=False)
class Layers:
    """The one-step state of rows of beliefs: ``excess = D b`` (n, V), group ``masses`` (n, G), and
    ``inside`` (n, V, 2), the largest exact group mass of ``b * L[v][o]`` over the groups view v
    touches."""

    beliefs: np.ndarray
    excess: np.ndarray
    masses: np.ndarray
    inside: np.ndarray
    totals: np.ndarray

    @property
    def size(self) -> int:
        return int(self.beliefs.shape[0])


@dataclass(frozen=True, eq=False)
class _ViewUpdate:
    """Index arrays of the local update after a snapshot of one view (see :meth:`EndValues.children`)."""

    hyps: np.ndarray  # J, the hypotheses in view
    seen: np.ndarray  # P(O1 | v, h) on J
    excess_rows: np.ndarray  # views with an entry in J ...
    excess_matrix: np.ndarray  # ... and D restricted to them and J, dense
    changed: np.ndarray  # groups whose mass changes beyond the scale
    group_matrix: np.ndarray | None  # G^T restricted to them and J, dense (None: groups = hypotheses)
    rows: np.ndarray  # views touching a changed group: their ``inside`` is recomputed
    starts: np.ndarray  # where each of those rows starts in the entry arrays below
    at: np.ndarray  # hypothesis (groups = hypotheses) or group of each pattern entry of ``rows``
    seen_at: np.ndarray | None  # P(O1 | v, h) on those entries (groups = hypotheses)
    expand_starts: np.ndarray | None  # block groups: start of each pattern entry's D entries ...
    expand_hyps: np.ndarray | None  # ... their hypotheses ...
    expand_data: np.ndarray | None  # ... and D values

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for a in vars(self).values() if isinstance(a, np.ndarray))


class EndValues:
    """The end value F(b) of a :class:`SearchModel` and its one-step successors, on sparse structure.

    F(b) = alpha sum_h b(h) + beta max_g m_g(b), with group masses m = G^T b:

    * mode reward: groups = hypotheses, alpha = 0, beta = correct / (1 - gamma) (``stop``);
    * declare a placement: groups = hypotheses, alpha = wrong, beta = correct - wrong;
    * declare a block: groups = the blocks (the placements covering each) and absent, same alpha, beta.

    Group g is declaration g. After snapshot v and observation o the group masses of b * L[v][o] are
    c_o m_g + S[v, g] (O1) and c_o m_g - S[v, g] (O2), with c_O1 = false_alarm, c_O2 = 1 - false_alarm,
    S[v, g] = sum_{h in g} D[v, h] b(h) nonzero only on the groups view v touches. Hence

        max_g (G^T (L[v][o] b))_g = max( max over the touched g of the exact masses,
                                         c_o max over the untouched g of m_g ):

    a segment maximum over the entries of S, and the largest mass outside the view, found in the
    ``top_k`` largest masses (a view touches fewer groups than that).
    """

    def __init__(self, search: SearchModel) -> None:
        if search.discount >= 1.0:
            raise ModelError(f"{search.name}: discount = {search.discount:g}; the lookahead planner's end and "
                             "blind values need discount < 1")
        self.search = search
        self.gamma = float(search.discount)
        self.false_alarm = float(search.detection.false_alarm)
        self.n_hypotheses = search.n_hypotheses
        self.n_viewpoints = n_v = search.n_viewpoints
        d = sp.csr_array(search.seen_excess, copy=True)
        d.sum_duplicates()
        d.sort_indices()
        self.d = d
        self.d_csc = sp.csc_array(d)
        self.d_csc.sort_indices()
        self.seen_data = self.false_alarm + d.data  # P(O1 | v, h) on D's entries
        if search.reward_kind == "mode":
            self.alpha, self.beta = 0.0, search.declare_correct / (1.0 - self.gamma)
            groups = None
        else:
            self.alpha = float(search.declare_wrong)
            self.beta = float(search.declare_correct - search.declare_wrong)
            groups = self._block_groups(search) if search.declare_target == "block" else None
        if self.beta < 0:
            raise ModelError(f"{search.name}: reward.correct = {search.declare_correct:g} makes a surer belief "
                             "worth less; the lookahead planner needs reward.correct >= 0 (and >= reward.wrong "
                             "for declare)")
        self.groups = groups  # None: the groups are the hypotheses
        if groups is None:
            self.n_groups = self.n_hypotheses
            pattern = d
            self.expand = None
        else:
            self.n_groups = groups.shape[1]
            pattern, self.expand = self._pattern(d, groups)
        self.pattern = pattern
        self.pattern_csc = sp.csc_array(sp.csr_array((np.ones(pattern.indices.size), pattern.indices,
                                                      pattern.indptr), shape=(n_v, self.n_groups)))
        self.pattern_csc.sort_indices()
        rows = np.repeat(np.arange(n_v), np.diff(pattern.indptr))
        self.pattern_keys = rows.astype(np.int64) * self.n_groups + pattern.indices
        sizes = np.diff(pattern.indptr)
        self.nonempty = np.flatnonzero(sizes > 0)
        self.top_k = int(min(self.n_groups, (sizes.max() if sizes.size else 0) + 1))
        self.snapshot_cost = float(search.snapshot_cost)
        self.motion = float(search.motion_cost_per_m)
        self.viewpoint_m = search.viewpoints.positions_m
        self.pose_m = search.pose_positions_m
        self.mode_weight = float(search.declare_correct) if search.reward_kind == "mode" else 0.0
        self._views: dict[int, _ViewUpdate] = {}
        self._view_bytes = 0

    @staticmethod
    def _block_groups(search: SearchModel) -> sp.csr_array:
        """G (H, D): a hypothesis belongs to the blocks it covers, absent (and gone) to groups of their own,
        in the order of ``search.declaration_names``."""
        member = sp.coo_array(search.hypothesis_blocks)
        n_h, n_b = member.shape
        ends = [search.absent_index] + ([] if search.gone_index is None else [search.gone_index])
        rows = np.concatenate([member.row, ends])
        cols = np.concatenate([member.col, n_b + np.arange(len(ends))])
        return sp.csr_array((np.ones(rows.size), (rows, cols)), shape=(n_h, n_b + len(ends)))

    @staticmethod
    def _pattern(d: sp.csr_array, groups: sp.csr_array) -> tuple[sp.csr_array, sp.csr_array]:
        """The groups each view touches (V, G), and E mapping D's entries onto that pattern's entries."""
        binary = sp.csr_array((np.ones(d.indices.size), d.indices, d.indptr), shape=d.shape)
        pattern = sp.csr_array(binary @ groups)
        pattern.sort_indices()
        n_g = groups.shape[1]
        keys = np.repeat(np.arange(d.shape[0]), np.diff(pattern.indptr)).astype(np.int64) * n_g + pattern.indices
        entry_rows = np.repeat(np.arange(d.shape[0]), np.diff(d.indptr))
        per_entry = np.diff(groups.indptr)[d.indices]
        entry = np.repeat(np.arange(d.indices.size), per_entry)
        group = groups.indices[_ranges(groups.indptr[d.indices], per_entry)]
        target = np.searchsorted(keys, entry_rows[entry].astype(np.int64) * n_g + group)
        expand = sp.csr_array((np.ones(entry.size), (target, entry)), shape=(keys.size, d.indices.size))
        expand.sort_indices()
        return pattern, expand

    # ------------------------------------------------------------------ values of explicit beliefs
    def masses(self, beliefs: np.ndarray) -> np.ndarray:
        """Group masses m = G^T b of rows of beliefs, (n, G)."""
        b = np.asarray(beliefs, dtype=float)
        return b if self.groups is None else np.asarray((self.groups.T @ b.T).T)

    def values(self, beliefs: np.ndarray, masses: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """F(b) of rows of beliefs and the group (declaration) reaching it: ``(values (n,), groups (n,))``."""
        b = np.asarray(beliefs, dtype=float)
        m = self.masses(b) if masses is None else masses
        best = np.argmax(m, axis=1)
        top = np.take_along_axis(m, best[:, None], axis=1)[:, 0]
        return self.alpha * b.sum(axis=1) + self.beta * top, best

    def snapshot_rewards(self, beliefs: np.ndarray, poses: np.ndarray) -> np.ndarray:
        """R(b, p, v) for every viewpoint, (n, V): -snapshot - motion - time, plus correct * max_h b(h) (mode)."""
        b = np.asarray(beliefs, dtype=float)
        rewards = np.full((b.shape[0], self.n_viewpoints), -self.snapshot_cost)
        if self.search.time_cost_per_s > 0:
            rewards = -self.search.action_costs(np.atleast_1d(np.asarray(poses)))
        elif self.motion > 0:
            start = self.pose_m[np.asarray(poses) + 1]
            rewards -= self.motion * np.linalg.norm(self.viewpoint_m[None, :, :] - start[:, None, :], axis=2)
        if self.mode_weight:
            rewards += self.mode_weight * b.max(axis=1)[:, None]
        return rewards

    # ------------------------------------------------------------------ one step ahead, every viewpoint
    def successors(self, beliefs: np.ndarray, poses: np.ndarray) -> Successors:
        """P(o | b, v) and the weighted end values P(o | b, v) F(b^{v,o}) for every row, v and o."""
        b = np.atleast_2d(np.asarray(beliefs, dtype=float))
        masses = self.masses(b)
        return self._successors(b, poses, np.asarray(self.d @ b.T).T, masses, self._inside(b, masses))

    def layer(self, belief: np.ndarray) -> Layers:
        """The one-step state of one belief, from every in-view pair: O(nnz(D))."""
        b = np.asarray(belief, dtype=float)[None, :]
        masses = self.masses(b)
        return Layers(b, np.asarray(self.d @ b[0])[None, :], masses, self._inside(b, masses),
                      b.sum(axis=1))

    def layers_successors(self, layers: Layers, poses: np.ndarray) -> Successors:
        """:meth:`successors` of the rows of ``layers``: O(V + G) each, no pass over D."""
        return self._successors(layers.beliefs, poses, layers.excess, layers.masses, layers.inside)

    def children(self, layers: Layers, rows: np.ndarray, viewpoints: np.ndarray,
                 observations: np.ndarray, poses: np.ndarray | None = None) -> tuple[np.ndarray, Layers]:
        """``(P(o | b, v), layers of b^{v,o})`` for row ``rows[j]``, viewpoint ``viewpoints[j]`` and
        observation ``observations[j]``, every j; each updated locally (``poses``, the rows' camera
        poses, matter only for a drifting object).

        b' = s b + delta with s = c_o / P(o | b, v) and delta nonzero on view v's hypotheses J only, so
        D b' = s D b + D[:, J] delta, m' = s m + G[J]^T delta, and ``inside`` is s times the parent's
        except on the views touching a group that delta changes, which are recomputed.
        """
        m = len(rows)
        n_h, n_v = self.n_hypotheses, self.n_viewpoints
        beliefs = np.empty((m, n_h))
        excess = np.empty((m, n_v))
        masses = beliefs if self.groups is None else np.empty((m, self.n_groups))
        inside = np.empty((m, n_v, 2))
        probabilities = np.empty(m)
        fa = self.false_alarm
        for j, (i, v, o) in enumerate(zip(rows.tolist(), viewpoints.tolist(), observations.tolist(), strict=True)):
            u = self._view(v)
            b = layers.beliefs[i]
            total = float(layers.totals[i])
            p_seen = fa * total + float(layers.excess[i, v])
            if o == 0:
                scale, likelihood, probability = fa, u.seen, p_seen
            else:
                scale, likelihood, probability = 1.0 - fa, 1.0 - u.seen, total - p_seen
            if not probability > IMPOSSIBLE_BELOW:
                raise ModelError(f"snapshot {self.search.viewpoint_names[v]} cannot observe "
                                 f"{'O1' if o == 0 else 'O2'} at this belief (probability 0)")
            s = scale / probability
            delta = (likelihood - scale) * b[u.hyps] / probability
            np.multiply(b, s, out=beliefs[j])
            beliefs[j, u.hyps] += delta
            np.multiply(layers.excess[i], s, out=excess[j])
            excess[j, u.excess_rows] += u.excess_matrix @ delta
            if u.group_matrix is not None:
                np.multiply(layers.masses[i], s, out=masses[j])
                masses[j, u.changed] += u.group_matrix @ delta
            np.multiply(layers.inside[i], s, out=inside[j])
            if u.rows.size:
                self._inside_rows(beliefs[j], masses[j], u, inside[j])
            probabilities[j] = probability
        return probabilities, Layers(beliefs, excess, masses, inside, np.ones(m))

    def _view(self, viewpoint: int) -> _ViewUpdate:
        cached = self._views.get(viewpoint)
        if cached is not None:
            return cached
        d = self.d
        lo, hi = d.indptr[viewpoint], d.indptr[viewpoint + 1]
        hyps = d.indices[lo:hi].copy()
        positions = np.arange(hyps.size)
        excess_rows, excess_matrix = _dense_block(self.d_csc, hyps, positions)
        if self.groups is None:
            changed, group_matrix = hyps, None
        else:
            changed, group_matrix = _dense_block(self.groups, hyps, positions)
        c_lo = self.pattern_csc.indptr[changed]
        rows = np.unique(self.pattern_csc.indices[_ranges(c_lo, self.pattern_csc.indptr[changed + 1] - c_lo)])
        p_lo = self.pattern.indptr[rows]
        counts = self.pattern.indptr[rows + 1] - p_lo
        entries = _ranges(p_lo, counts)
        starts = _starts(counts)
        if self.expand is None:
            at, seen_at = d.indices[entries], self.seen_data[entries]
            expand_starts = expand_hyps = expand_data = None
        else:
            at, seen_at = self.pattern.indices[entries], None
            e_lo = self.expand.indptr[entries]
            e_counts = self.expand.indptr[entries + 1] - e_lo
            d_entries = self.expand.indices[_ranges(e_lo, e_counts)]
            expand_starts, expand_hyps, expand_data = _starts(e_counts), d.indices[d_entries], d.data[d_entries]
        update = _ViewUpdate(hyps, self.seen_data[lo:hi].copy(), excess_rows, excess_matrix, changed, group_matrix,
                             rows, starts, at, seen_at, expand_starts, expand_hyps, expand_data)
        self._views[viewpoint] = update
        self._view_bytes += update.nbytes
        while self._view_bytes > VIEW_CACHE_BYTES and len(self._views) > 1:  # the oldest go first
            self._view_bytes -= self._views.pop(next(iter(self._views))).nbytes
        return update

    def _inside_rows(self, b: np.ndarray, masses: np.ndarray, u: _ViewUpdate, inside: np.ndarray) -> None:
        """Recompute ``inside`` (V, 2) of one belief on the rows of a view update only."""
        if u.seen_at is not None:
            values = b[u.at]
            touched = (u.seen_at * values, (1.0 - u.seen_at) * values)
        else:
            assert u.expand_starts is not None and u.expand_hyps is not None and u.expand_data is not None
            excess = np.add.reduceat(u.expand_data * b[u.expand_hyps], u.expand_starts)
            base = masses[u.at]
            fa = self.false_alarm
            touched = (fa * base + excess, (1.0 - fa) * base - excess)
        for o, t in enumerate(touched):
            inside[u.rows, o] = np.maximum.reduceat(t, u.starts)

    def _inside(self, b: np.ndarray, masses: np.ndarray) -> np.ndarray:
        """The largest touched group mass after (v, o), from every in-view pair, (n, V, 2)."""
        n, n_v = b.shape[0], self.n_viewpoints
        at_entries = b[:, self.d.indices]
        if self.expand is None:
            touched = (self.seen_data * at_entries, (1.0 - self.seen_data) * at_entries)
        else:
            fa = self.false_alarm
            excess = np.asarray(self.expand @ (self.d.data * at_entries).T).T  # S on the pattern, (n, nnzP)
            base = masses[:, self.pattern.indices]
            touched = (fa * base + excess, (1.0 - fa) * base - excess)
        inside = np.full((n, n_v, 2), -np.inf)
        if self.nonempty.size:
            starts = self.pattern.indptr[self.nonempty]
            for o in (0, 1):
                inside[:, self.nonempty, o] = np.maximum.reduceat(touched[o], starts, axis=1)
        return inside

    def _successors(self, b: np.ndarray, poses: np.ndarray, excess: np.ndarray, masses: np.ndarray,
                    inside: np.ndarray) -> Successors:
        fa = self.false_alarm
        n, n_v = excess.shape
        total = b.sum(axis=1)[:, None]
        probabilities = np.empty((n, n_v, 2))
        np.add(fa * total, excess, out=probabilities[:, :, 0])
        np.subtract(total, probabilities[:, :, 0], out=probabilities[:, :, 1])
        untouched = self._untouched_max(masses)  # (n, V), -inf where the view touches every group
        best = np.empty((n, n_v, 2))
        for o, scale in enumerate((fa, 1.0 - fa)):
            outside = scale * untouched if scale > 0 else np.where(np.isneginf(untouched), -np.inf, 0.0)
            np.maximum(inside[:, :, o], outside, out=best[:, :, o])
        ends = self.beta * best
        if self.alpha:
            ends += self.alpha * probabilities
        return Successors(b, np.asarray(poses), probabilities, ends, best if self.groups is None else None)

    def _untouched_max(self, masses: np.ndarray) -> np.ndarray:
        """max_g m_g over the groups view v does not touch, for every row and v (-inf if none)."""
        n, n_g = masses.shape
        k = self.top_k
        if k >= n_g:
            top = np.argsort(-masses, axis=1, kind="stable")
        else:
            part = np.argpartition(-masses, k - 1, axis=1)[:, :k]
            order = np.argsort(-np.take_along_axis(masses, part, axis=1), axis=1, kind="stable")
            top = np.take_along_axis(part, order, axis=1)
        top_values = np.take_along_axis(masses, top, axis=1)
        out = np.repeat(top_values[:, :1], self.n_viewpoints, axis=1)
        # only the views touching the largest group look further down the list
        first = top[:, 0]
        starts = self.pattern_csc.indptr[first]
        counts = self.pattern_csc.indptr[first + 1] - starts
        if counts.sum() == 0:
            return out
        row_of = np.repeat(np.arange(n), counts)
        views = self.pattern_csc.indices[_ranges(starts, counts)]
        value = np.full(views.size, -np.inf)  # stays -inf only when k = G and the view touches every group
        pending = np.arange(views.size)
        last = self.pattern_keys.size - 1
        for j in range(1, k):  # the next largest group, for the views touching all larger ones
            keys = views[pending].astype(np.int64) * n_g + top[row_of[pending], j]
            touched = self.pattern_keys[np.minimum(np.searchsorted(self.pattern_keys, keys), last)] == keys
            free = pending[~touched]
            value[free] = top_values[row_of[free], j]
            pending = pending[touched]
            if pending.size == 0:
                break
        out[row_of, views] = value
        return out


class DriftingEndValues(EndValues):
    """:class:`EndValues` of a drifting object: the one-step layer of each node is computed explicitly from
    its belief predicted to every viewpoint's picture (:meth:`SearchModel.predicted_at`), O(V H) per node,
    since a drift moves every hypothesis and the local updates of the static object do not apply."""

    def __init__(self, search: SearchModel) -> None:
        super().__init__(search)
        seen = search.seen_excess.toarray() + self.false_alarm  # (V, H)
        self._likelihood = np.stack([seen, 1.0 - seen], axis=1)  # (V, 2, H)

    def layer(self, belief: np.ndarray) -> Layers:
        b = np.asarray(belief, dtype=float)[None, :]
        return Layers(b, np.zeros((1, 0)), self.masses(b), np.zeros((1, 0, 2)), b.sum(axis=1))

    def successors(self, beliefs: np.ndarray, poses: np.ndarray) -> Successors:
        b = np.atleast_2d(np.asarray(beliefs, dtype=float))
        return self.layers_successors(Layers(b, np.zeros((b.shape[0], 0)), self.masses(b),
                                             np.zeros((b.shape[0], 0, 2)), b.sum(axis=1)), poses)

    def layers_successors(self, layers: Layers, poses: np.ndarray) -> Successors:
        n, n_v = layers.size, self.n_viewpoints
        pictures = np.stack([self.search.predicted_at(b, int(p)) for b, p in zip(layers.beliefs, poses,
                                                                                  strict=True)])  # (n, V, H)
        joint = pictures[:, :, None, :] * self._likelihood[None]  # (n, V, 2, H)
        probabilities = joint.sum(axis=3)
        posteriors = joint / np.maximum(probabilities, 1e-300)[..., None]
        values, _ = self.values(posteriors.reshape(n * n_v * 2, -1))
        ends = probabilities * values.reshape(n, n_v, 2)
        modes = probabilities * posteriors.max(axis=3) if self.groups is None else None
        return Successors(layers.beliefs, np.asarray(poses), probabilities, ends, modes, None, pictures)

    def children(self, layers: Layers, rows: np.ndarray, viewpoints: np.ndarray,
                 observations: np.ndarray, poses: np.ndarray | None = None) -> tuple[np.ndarray, Layers]:
        if poses is None:
            raise ModelError("the children of a drifting object's nodes need their camera poses")
        search = self.search
        poses = np.asarray(poses)[rows]
        predicted = search.predict(layers.beliefs[rows], search.pair_interval_s(poses, viewpoints))
        joint = predicted * self._likelihood[viewpoints, observations]
        probabilities = joint.sum(axis=1)
        if np.any(~(probabilities > IMPOSSIBLE_BELOW)):
            raise ModelError("a snapshot of the lookahead tree cannot observe what it expands (probability 0)")
        beliefs = joint / probabilities[:, None]
        m = len(rows)
        return probabilities, Layers(beliefs, np.zeros((m, 0)), self.masses(beliefs), np.zeros((m, 0, 2)),
                                     np.ones(m))


def _ranges(starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Concatenated ``arange(start, start + count)`` for every pair, vectorized."""
    counts = np.asarray(counts, dtype=np.int64)
    total = int(counts.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    offsets = np.repeat(np.asarray(starts, dtype=np.int64) - np.cumsum(counts) + counts, counts)
    return offsets + np.arange(total)


def _dense_block(matrix: sp.csr_array | sp.csc_array, lines: np.ndarray,
                 positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The cross-lines met by ``matrix``'s lines ``lines`` (columns of a CSC, rows of a CSR) and the
    dense block there: ``(others, block)`` with ``block[i, j] = matrix[lines[j], others[i]]`` (CSR)."""
    lo = matrix.indptr[lines]
    counts = matrix.indptr[lines + 1] - lo
    entries = _ranges(lo, counts)
    cross = matrix.indices[entries]
    others = np.unique(cross)
    block = np.zeros((others.size, lines.size))
    block[np.searchsorted(others, cross), np.repeat(positions, counts)] = matrix.data[entries]
    return others, block


def _starts(counts: np.ndarray) -> np.ndarray:
    """Start offsets of consecutive segments of the given lengths."""
    return np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)


# ---------------------------------------------------------------------------- leaf evaluators


class LeafEvaluator(Protocol):
    """Values the fringe of the tree: a lower bound on V* (``is_lower_bound``), an upper bound, or an
    estimate.

    ``successor_values`` gives ``P(o | b, v) value(b^{v,o}, v)`` for every row of beliefs, viewpoint
    and observation, shape (n, V, 2), from the shared one-step quantities; weighting by the
    probability per observation lets evaluators be combined by a maximum (:class:`MaxLeaf`). An
    evaluator may also have ``begin(belief, pose)``, which the planner calls at every root first.
    """

    is_lower_bound: bool

    def values(self, beliefs: np.ndarray, poses: np.ndarray) -> np.ndarray:
        """Values of rows of beliefs with the camera at ``poses``, shape (n,)."""
        ...

    def successor_values(self, successors: Successors) -> np.ndarray:
        """``P(o | b, v) value(b^{v,o}, v)``, shape (n, V, 2)."""
        ...


class ZeroLeaf:
    """V_0 = 0: the tree is the exact finite-horizon value of :mod:`armsearch.search.values` (no bound)."""

    is_lower_bound = False

    def values(self, beliefs: np.ndarray, poses: np.ndarray) -> np.ndarray:
        return np.zeros(np.atleast_2d(beliefs).shape[0])

    def successor_values(self, successors: Successors) -> np.ndarray:
        return np.zeros_like(successors.probabilities)


class EndLeaf:
    """The cheap lower bound max(F(b), blind(b, p)): end now, or repeat one snapshot forever.

    A blind policy (Hauskrecht 1997) repeating snapshot v from pose p earns, with the declare
    reward, -(snapshot + motion(p, v)) - gamma snapshot / (1 - gamma), which is the better of the two
    when every declaration is worse than searching forever. With the mode reward and the linear
    reward of the likeliest hypothesis it earns F(b) - snapshot / (1 - gamma) - motion(p, v), never
    above F(b) (costs are >= 0), so the bound is F(b). Both are values of policies.
    """

    is_lower_bound = True

    def __init__(self, ends: EndValues) -> None:
        self.ends = ends
        search = ends.search
        views = np.arange(search.n_viewpoints)
        # repeating a snapshot costs its snapshot and time costs, after the first move to it
        repeat = float(np.min(search.action_costs(views)[views, views])) if search.time_cost_per_s else \
            ends.snapshot_cost
        self.blind = -repeat / (1.0 - ends.gamma) if search.reward_kind == "declare" else None
        # from home the first snapshot also pays the shortest move (0 once at a viewpoint)
        self.home_move = (float(np.min(search.action_costs(HOME))) - repeat if search.time_cost_per_s else
                          ends.motion * float(np.min(search.travel_m(HOME, views))))

    def values(self, beliefs: np.ndarray, poses: np.ndarray) -> np.ndarray:
        value, _ = self.ends.values(np.atleast_2d(beliefs))
        if self.blind is None:
            return value
        return np.maximum(value, self.blind - np.where(np.asarray(poses) == HOME, self.home_move, 0.0))

    def successor_values(self, successors: Successors) -> np.ndarray:
        if self.blind is None:
            return successors.ends
        return np.maximum(successors.ends, self.blind * successors.probabilities)


class ModeUpperBound:
    """A cheap upper bound on V*, never below F(b).

    Mode reward: a binary snapshot multiplies sum_histories max_h P(history | h) b(h) by at most
    rho = max_v sum_o max_h L[v][o](h) <= 2, so E[max_h b_t(h)] <= min(1, rho^t max_h b(h)) after t
    snapshots, stopped or not. Dropping every cost after the first snapshot,

        U(b) = max( F(b), -snapshot + correct sum_t gamma^t min(1, rho^t max_h b(h)) ).

    Declare reward: U(b) = max(F(b), -snapshot + gamma max(correct, wrong, 0)). A drift can merge
    hypotheses, so for a drifting object the mode bound uses max_h b(h) <= sum_h b(h) throughout.
    """

    is_lower_bound = False

    def __init__(self, ends: EndValues) -> None:
        self.ends = ends
        search = ends.search
        self.drifting = not search.is_static
        self.kind = search.reward_kind
        self.correct = float(search.declare_correct)
        self.cost = ends.snapshot_cost
        self.gamma = ends.gamma
        fa, d = ends.false_alarm, ends.d
        row_max = np.zeros(ends.n_viewpoints)
        row_min = np.zeros(ends.n_viewpoints)
        full = np.flatnonzero(np.diff(d.indptr))
        if full.size:
            row_max[full] = np.maximum.reduceat(d.data, d.indptr[full])
            row_min[full] = np.minimum.reduceat(d.data, d.indptr[full])
        spread = fa + np.maximum(row_max, 0.0) + 1.0 - fa - np.minimum(row_min, 0.0)
        self.rho = float(np.max(spread)) if spread.size else 1.0
        # tables over T: sum_{t<T} (gamma rho)^t and gamma^T / (1 - gamma), for every T that P / M allows
        self._log_rho = math.log(self.rho) if self.rho > 1.0 + 1e-12 else 0.0
        t = np.arange(min(100_000, int(709.0 / max(1e-9, self._log_rho)) + 2))
        growth = self.gamma * self.rho
        self._head = t.astype(float) if abs(growth - 1.0) < 1e-12 else (1.0 - growth ** t) / (1.0 - growth)
        self._tail = self.gamma ** t / (1.0 - self.gamma)
        self.best_end = max(float(search.declare_correct), float(search.declare_wrong), 0.0)

    def _discounted_modes(self, probability: np.ndarray, mode: np.ndarray) -> np.ndarray:
        """sum_t gamma^t min(P, rho^t M) (homogeneous in (P, M)); T = the first t with rho^t M >= P."""
        p = np.asarray(probability, dtype=float)
        m = np.clip(np.asarray(mode, dtype=float), 0.0, p)
        if self._log_rho <= 0.0:
            return m / (1.0 - self.gamma)
        small = (m > 0) & (m < p)
        ratio = np.where(small, p, 1.0) / np.where(small, m, 1.0)
        # an off-by-one in T only raises the sum: min(P, rho^t M) is replaced by its larger argument
        steps = np.minimum(np.ceil(np.log(ratio) / self._log_rho), self._head.size - 1).astype(np.int64)
        summed = m * self._head[steps] + p * self._tail[steps]
        return np.where(small, summed, np.where(m > 0, p / (1.0 - self.gamma), 0.0))

    def values(self, beliefs: np.ndarray, poses: np.ndarray) -> np.ndarray:
        b = np.atleast_2d(np.asarray(beliefs, dtype=float))
        value, _ = self.ends.values(b)
        if self.kind == "mode":
            mode = b.sum(axis=1) if self.drifting else b.max(axis=1)
            more = -self.cost + self.correct * self._discounted_modes(b.sum(axis=1), mode)
        else:
            more = np.full(b.shape[0], -self.cost + self.gamma * self.best_end)
        return np.maximum(value, more)

    def successor_values(self, successors: Successors) -> np.ndarray:
        p = successors.probabilities
        if self.kind == "mode":
            assert successors.modes is not None
            mode = p if self.drifting else successors.modes
            more = -self.cost * p + self.correct * self._discounted_modes(p, mode)
        else:
            more = (-self.cost + self.gamma * self.best_end) * p
        return np.maximum(successors.ends, more)


class PolicyLeaf:
    """The value function max_k alpha_k . b of an offline :class:`ScenarioPolicy` (``armsearch plan``,
    :func:`armsearch.search.planning.solve_scenario`) as a leaf value.

    Point-based vectors (sarsop, pbvi, perseus, exact, blind) are values of policies: a lower bound.
    QMDP and FIB vectors bound V* from above: pass such a leaf as the planner's ``upper``. The
    successor values use the dense likelihood table (V, 2, H): a scenario small enough to solve offline.

    Focus: a solver may return thousands of vectors, and scoring every viewpoint of every node against
    all of them dominates a decision. :meth:`begin` (called by the planner at each root) keeps only
    the vectors maximal at the root or at one of its one-step posteriors (at most 2V + 1, usually far
    fewer); the tree below uses those. Every vector is the value of a conditional plan, so the
    maximum over a subset is still a lower bound (an upper bound for QMDP and FIB, where the subset is
    not taken: dropping vectors would break the bound).
    """

    def __init__(self, policy: ScenarioPolicy) -> None:
        self.policy = policy
        search = policy.search
        self.is_lower_bound = policy.solver not in UPPER_BOUND_SOLVERS
        n_h, n_v = search.n_hypotheses, search.n_viewpoints
        alphas = policy.policy.alphas
        self.in_state = policy.tabular.formulation == "camera-in-state"
        if self.in_state:  # state (pose, h) has index (pose + 1) * H + h, pose -1 = home
            self._blocks = alphas[:, : n_h * (n_v + 1)].reshape(len(alphas), n_v + 1, n_h)
        else:
            self._alphas = alphas[:, :n_h]
        self._likelihood = search.likelihood_table()  # (V, 2, H)
        self._all = (self._blocks if self.in_state else self._alphas)
        self.focused = False

    def begin(self, belief: np.ndarray, pose: int) -> None:
        """Focus on the vectors maximal at ``belief`` or one of its one-step posteriors (lower bounds only)."""
        self._set(self._all)
        if not self.is_lower_bound:
            return
        joint = self._likelihood * np.asarray(belief, dtype=float)[None, None, :]  # (V, 2, H)
        if self.in_state:
            at_root = np.einsum("kh,h->k", self._all[:, int(pose) + 1, :], belief)
            after = np.einsum("voh,kvh->vok", joint, self._all[:, 1:, :])
        else:
            at_root = self._all @ belief
            after = joint @ self._all.T  # (V, 2, K)
        keep = np.union1d(np.unique(np.argmax(after, axis=2)), [int(np.argmax(at_root))])
        self._set(self._all[keep])
        self.focused = True

    def _set(self, vectors: np.ndarray) -> None:
        if self.in_state:
            self._blocks = vectors
        else:
            self._alphas = vectors

    def values(self, beliefs: np.ndarray, poses: np.ndarray) -> np.ndarray:
        b = np.atleast_2d(np.asarray(beliefs, dtype=float))
        if not self.in_state:
            return np.max(b @ self._alphas.T, axis=1)
        blocks = self._blocks[:, np.asarray(poses) + 1, :]  # (K, n, H)
        return np.max(np.einsum("knh,nh->kn", blocks, b), axis=0)

    def successor_values(self, successors: Successors) -> np.ndarray:
        out = np.empty_like(successors.probabilities)
        every = np.arange(self._likelihood.shape[0])
        for i, b in enumerate(successors.beliefs):
            views = every if successors.viewpoints is None else successors.viewpoints[i]
            at_picture = b[None, None, :] if successors.at_pictures is None else successors.at_pictures[i][:, None, :]
            joint = self._likelihood[views] * at_picture  # P(o | h, v) b(h), (k, 2, H)
            if self.in_state:
                out[i] = np.max(np.einsum("voh,kvh->vok", joint, self._blocks[:, 1 + views, :]), axis=2)
            else:
                out[i] = np.max(joint @ self._alphas.T, axis=2)
        return out


class MaxLeaf:
    """The pointwise maximum of leaf evaluators (of lower bounds: again a lower bound)."""

    def __init__(self, *leaves: LeafEvaluator) -> None:
        if not leaves:
            raise ModelError("MaxLeaf needs at least one leaf evaluator")
        self.leaves = leaves
        self.is_lower_bound = all(leaf.is_lower_bound for leaf in leaves)

    def values(self, beliefs: np.ndarray, poses: np.ndarray) -> np.ndarray:
        return np.max([leaf.values(beliefs, poses) for leaf in self.leaves], axis=0)

    def successor_values(self, successors: Successors) -> np.ndarray:
        return np.max([leaf.successor_values(successors) for leaf in self.leaves], axis=0)

    def begin(self, belief: np.ndarray, pose: int) -> None:
        for leaf in self.leaves:
            begin = getattr(leaf, "begin", None)
            if callable(begin):
                begin(belief, pose)


# ---------------------------------------------------------------------------- the tree


@dataclass(frozen=True)
class SearchStats:
    """What the last :meth:`LookaheadPlanner.plan` found.

    ``value`` / ``upper``: the root value backed up from the leaf evaluator and from the upper bound
    (with a lower-bound leaf and a valid upper bound they bracket V*); ``end_value``: F(b) at the
    root; ``viewpoints`` / ``q_values``: the root's expanded viewpoints and their backed-up Q;
    ``other_value``: the best one-step Q of the others (-inf unless the leaf is a lower bound);
    ``depth``: the depth to which the tree is complete; ``expansions``: the nodes scored.
    """

    decision: Decision
    value: float
    upper: float
    end_value: float
    viewpoints: np.ndarray
    q_values: np.ndarray
    other_value: float
    expansions: int
    depth: int
    seconds: float
    #: the floor's Monte Carlo return of going on greedily, when the tree chose to end (else nan)
    floor: float = math.nan


@dataclass(eq=False)
class _Level:
    """The nodes at one depth, as arrays: k expanded actions per node, children in the next level."""

    layers: Layers | None  # kept while the next level is built
    poses: np.ndarray
    end_value: np.ndarray  # (n,)
    end_group: np.ndarray  # (n,)
    actions: np.ndarray  # (n, k)
    rewards: np.ndarray  # (n, k)
    probabilities: np.ndarray  # (n, k, 2)
    lower: np.ndarray  # (n, k, 2): P(o) leaf(child)
    upper: np.ndarray  # (n, k, 2): P(o) U(child)
    other_lower: np.ndarray  # (n,): the best one-step Q of the unexpanded actions (lower-bound leaves)
    other_upper: np.ndarray  # (n,): an upper bound on their Q
    other_action: np.ndarray  # (n,)
    terminal: np.ndarray  # (n, k, 2): the scenario's stop rule ends the search at that child
    children: np.ndarray | None = None  # (n, k, 2) index into the next level, -1 if none


class LookaheadPlanner:
    """Online belief-tree search on the structured model (see the module docstring).

    ``depth``: snapshots ahead, the fringe being valued by ``leaf``; ``width``: viewpoints expanded per
    node and zoom level, the best by the one-step score (None: every viewpoint); ``expansions``: a
    budget of scored nodes per decision, a level being started only when all of it fits (None: no
    limit); ``time_budget_s``: a wall-clock budget per decision (None: none), a level that cannot
    finish in time being dropped. The root is always scored, so there is always a decision; without
    a time budget the search is deterministic. ``leaf`` defaults to :class:`EndLeaf`, ``upper`` to
    :class:`ModeUpperBound` (it only bounds the root from above: ``last.upper``). With ``stop_rule``
    the tree knows the scenario's ``zoom1-positive`` rule: a positive zoom-1 view ends the search, so
    that child is worth its end value F and is never expanded (as in the episode loop). The default
    (False) plans as if the search could go on after it (the model of ``search.values`` and of the
    offline policy). Measured on the built-in scenario (300 paired episodes): with the rule, 13.2
    snapshots and 98.7% success; without, 9.8 and 94.7%: under the mode reward, knowing that a
    close-up positive ends the search makes the planner confirm with wide views first.

    The floor: a tree of a few snapshots valued by ending at its fringe cannot see a search that pays
    off later, so on a large table it would end at once (at 20 x 20 and discount 0.95: F = 0.26 while
    the greedy search earns 32). When the tree chooses to end, ``floor_rollouts`` simulations of the
    greedy policy (:class:`~armsearch.planners.rollout.RolloutPlanner`, the scenario's own reward and
    stop rule) estimate the value of going on; if it beats ending with 95% confidence, the planner takes
    greedy's snapshot instead (the better of two policies at this belief). ``seed`` and
    :meth:`reseed` make it reproducible; ``floor_rollouts=0`` turns it off.
    """

    name = "lookahead"

    def __init__(self, search: SearchModel, *, depth: int = DEFAULT_DEPTH, width: int | None = DEFAULT_WIDTH,
                 expansions: int | None = DEFAULT_EXPANSIONS, time_budget_s: float | None = None,
                 leaf: LeafEvaluator | None = None, upper: LeafEvaluator | None = None,
                 stop_rule: bool = False, floor_rollouts: int = DEFAULT_FLOOR_ROLLOUTS, seed: int = 0) -> None:
        if depth < 1:
            raise ModelError(f"lookahead depth must be >= 1 snapshot, got {depth}")
        if width is not None and width < 1:
            raise ModelError(f"lookahead width must be >= 1 viewpoint per zoom level (or None for all), got {width}")
        if expansions is not None and expansions < 1:
            raise ModelError(f"lookahead expansions must be >= 1 node (or None for no limit), got {expansions}")
        if floor_rollouts < 0:
            raise ModelError(f"lookahead floor_rollouts must be >= 0 (0: no floor), got {floor_rollouts}")
        if time_budget_s is not None and not time_budget_s > 0:
            raise ModelError(f"lookahead time_budget_s must be > 0 seconds (or None), got {time_budget_s}")
        self.search = search
        self.ends = EndValues(search) if search.is_static else DriftingEndValues(search)
        self.depth = depth
        self.width = width
        self.expansions = expansions
        self.time_budget_s = time_budget_s
        self.leaf: LeafEvaluator = leaf if leaf is not None else EndLeaf(self.ends)
        self.upper: LeafEvaluator = upper if upper is not None else ModeUpperBound(self.ends)
        levels = search.viewpoints.level
        self._zooms = [np.flatnonzero(levels == z) for z in np.unique(levels)]
        per_node = search.n_viewpoints * (1 if search.is_static else 4 * search.n_hypotheses)
        self._chunk = max(1, min(256, SCORE_CHUNK // max(1, per_node)))
        rule = search.scenario.stop.rule if search.scenario is not None else "zoom1-positive"
        self.stop_rule = bool(stop_rule) and rule == "zoom1-positive"
        #: viewpoints whose positive ends the search (the lowest zoom level under the zoom1-positive rule)
        self._stops = levels == levels.min() if self.stop_rule else np.zeros(search.n_viewpoints, dtype=bool)
        self.floor = (RolloutPlanner(search, estimator="sampled", rollouts=floor_rollouts, seed=seed)
                      if floor_rollouts else None)
        self.last: SearchStats | None = None

    def reseed(self, rng: np.random.Generator) -> None:
        """Use ``rng`` for the floor's rollouts from now on (kept by :meth:`reset`)."""
        if self.floor is not None:
            self.floor.reseed(rng)

    def reset(self) -> None:
        """Nothing carries over between episodes (``last`` only records the latest search)."""
        self.last = None

    # ------------------------------------------------------------------ planning
    def plan(self, belief: np.ndarray, pose: int) -> Decision:
        started = time.perf_counter()
        search = self.search
        b = np.asarray(belief, dtype=float)
        if b.shape != (search.n_hypotheses,):
            raise ModelError(f"{search.name}: a belief over hypotheses needs {search.n_hypotheses} entries, "
                             f"got shape {b.shape}")
        if not (np.all(np.isfinite(b)) and np.all(b >= 0) and b.sum() > IMPOSSIBLE_BELOW):
            raise ModelError(f"{search.name}: the belief must be finite, non-negative and not all zero")
        if not HOME <= pose < search.n_viewpoints:
            raise ModelError(f"camera pose {pose} is neither HOME ({HOME}) nor a viewpoint "
                             f"0..{search.n_viewpoints - 1}")
        deadline = None if self.time_budget_s is None else started + self.time_budget_s
        for evaluator in (self.leaf, self.upper):
            begin = getattr(evaluator, "begin", None)
            if callable(begin):  # e.g. PolicyLeaf: focus on the vectors that matter near this belief
                begin(b / b.sum(), int(pose))
        root = self._score(self.ends.layer(b), np.array([int(pose)]), keep=self.depth > 1, full_upper=True)
        levels = [root]
        scored = 1
        seconds_per_node = None
        while len(levels) < self.depth:
            last = levels[-1]
            parents, slots, obs = np.nonzero((last.probabilities > IMPOSSIBLE_BELOW) & ~last.terminal)
            count = parents.size
            if count == 0 or (self.expansions is not None and scored + count > self.expansions):
                break
            level_started = time.perf_counter()
            if deadline is not None and seconds_per_node is not None \
                    and level_started + seconds_per_node * count > deadline:
                break  # this level cannot finish in time
            level = self._deepen(last, parents, slots, obs, keep=len(levels) + 1 < self.depth, deadline=deadline)
            if level is None:
                break  # out of time: the partial level is dropped, the complete tree stands
            seconds_per_node = (time.perf_counter() - level_started) / count
            children = np.full(last.probabilities.shape, -1, dtype=np.int64)
            children[parents, slots, obs] = np.arange(count)
            last.children, last.layers = children, None
            levels.append(level)
            scored += count
        decision, value, upper, q = self._back_up(levels)
        floor = math.nan
        if decision.is_final and self.floor is not None:
            decision, floor = self._check_end(b / b.sum(), int(pose), decision, float(root.end_value[0]))
        self.last = SearchStats(decision=decision, value=value, upper=upper, end_value=float(root.end_value[0]),
                                viewpoints=root.actions[0].copy(), q_values=q,
                                other_value=float(root.other_lower[0]), expansions=scored, depth=len(levels),
                                seconds=time.perf_counter() - started, floor=floor)
        return decision

    def _check_end(self, belief: np.ndarray, pose: int, decision: Decision, end: float) -> tuple[Decision, float]:
        """The floor: end only if the greedy policy's return from here does not beat ending (95%)."""
        assert self.floor is not None
        start = self.floor.base.plan(belief, pose)
        if start.is_final:
            return decision, end
        _, returns, _ = self.floor.simulate_rows(belief, pose, np.array([start.viewpoint]))
        mean = float(returns.mean())
        spread = 2.0 * float(returns.std(ddof=1)) / math.sqrt(returns.size) if returns.size > 1 else 0.0
        return (start if mean - spread > end else decision), mean

    def _deepen(self, last: _Level, parents: np.ndarray, slots: np.ndarray, obs: np.ndarray, *, keep: bool,
                deadline: float | None) -> _Level | None:
        """The next level: every (node, expanded action, observation) child, scored in chunks; None if
        the deadline passes first."""
        assert last.layers is not None
        viewpoints = last.actions[parents, slots]
        parts = []
        for lo in range(0, parents.size, self._chunk):
            if deadline is not None and time.perf_counter() > deadline:
                return None
            part = slice(lo, lo + self._chunk)
            _, layers = self.ends.children(last.layers, parents[part], viewpoints[part], obs[part], last.poses)
            parts.append(self._score(layers, viewpoints[part], keep=keep))
        return _concatenate(parts)

    def _score(self, layers: Layers, poses: np.ndarray, *, keep: bool, full_upper: bool = False) -> _Level:
        """Score nodes: end values, the one-step Q of every viewpoint, the expanded actions.

        The upper bound is evaluated on the expanded actions (on every viewpoint with ``full_upper``);
        the others' Q is then bounded by the node's own upper bound.
        """
        gamma = self.ends.gamma
        n = layers.size
        successors = self.ends.layers_successors(layers, poses)
        rewards = self.ends.snapshot_rewards(successors.beliefs, poses)
        lower = self.leaf.successor_values(successors)
        if self.stop_rule:  # a positive close-up ends the search: the child is worth its end value
            lower[:, self._stops, SEEN] = successors.ends[:, self._stops, SEEN]
        end_value, end_group = self.ends.values(successors.beliefs, layers.masses)
        q_lower = rewards + gamma * lower.sum(axis=2)
        actions = self._candidates(q_lower)
        rows = np.arange(n)[:, None]
        others = np.ones(q_lower.shape, dtype=bool)
        others[rows, actions] = False
        masked = np.where(others, q_lower, -np.inf)
        other_action = np.argmax(masked, axis=1)
        other_lower = masked[rows[:, 0], other_action] if self.leaf.is_lower_bound else np.full(n, -np.inf)
        terminal = np.zeros((n, actions.shape[1], 2), dtype=bool)
        terminal[:, :, SEEN] = self._stops[actions]
        if full_upper:
            upper_all = self.upper.successor_values(successors)
            if self.stop_rule:
                upper_all[:, self._stops, SEEN] = successors.ends[:, self._stops, SEEN]
            q_upper = rewards + gamma * upper_all.sum(axis=2)
            upper = upper_all[rows, actions]
            other_upper = np.max(np.where(others, q_upper, -np.inf), axis=1)
        else:
            selected = successors.select(actions)
            upper = np.where(terminal, selected.ends, self.upper.successor_values(selected))
            has_others = others.any(axis=1)
            other_upper = np.where(has_others, self.upper.values(successors.beliefs, poses), -np.inf)
        return _Level(layers=layers if keep else None, poses=np.asarray(poses), end_value=end_value,
                      end_group=end_group, actions=actions, rewards=rewards[rows, actions],
                      probabilities=successors.probabilities[rows, actions], lower=lower[rows, actions],
                      upper=upper, other_lower=other_lower, other_upper=other_upper, other_action=other_action,
                      terminal=terminal)

    def _candidates(self, q: np.ndarray) -> np.ndarray:
        """The viewpoints to expand, best first (ties: lowest index): the ``width`` best of every zoom
        level by one-step Q (all if ``width`` is None), shape (n, k)."""
        n, n_v = q.shape
        if self.width is None:
            chosen = np.broadcast_to(np.arange(n_v), (n, n_v))
        else:
            picked = []
            for ids in self._zooms:
                if ids.size <= self.width:
                    picked.append(np.broadcast_to(ids, (n, ids.size)))
                else:
                    best = np.argpartition(-q[:, ids], self.width - 1, axis=1)[:, : self.width]
                    picked.append(ids[best])
            chosen = np.sort(np.concatenate(picked, axis=1), axis=1)
        order = np.argsort(-np.take_along_axis(q, chosen, axis=1), axis=1, kind="stable")
        return np.take_along_axis(chosen, order, axis=1)

    def _back_up(self, levels: list[_Level]) -> tuple[Decision, float, float, np.ndarray]:
        """V from the fringe up; the root's decision, lower and upper values, and Q of its expanded actions."""
        gamma = self.ends.gamma
        below_lower = below_upper = np.zeros(0)
        for level in reversed(levels):
            low, high = level.lower, level.upper
            if level.children is not None:
                scored = level.children >= 0
                index = np.maximum(level.children, 0)
                low = np.where(scored, level.probabilities * below_lower[index], low)
                high = np.where(scored, level.probabilities * below_upper[index], high)
            q_lower = level.rewards + gamma * low.sum(axis=2)
            q_upper = level.rewards + gamma * high.sum(axis=2)
            below_lower = np.maximum(np.maximum(level.end_value, q_lower.max(axis=1)), level.other_lower)
            below_upper = np.maximum(np.maximum(level.end_value, q_upper.max(axis=1)), level.other_upper)
        root, q = levels[0], q_lower[0]
        end, best = float(root.end_value[0]), int(np.argmax(q))
        other = float(root.other_lower[0])
        if end >= max(float(q[best]), other):  # ending wins ties
            declaration = int(root.end_group[0]) if self.search.reward_kind == "declare" else None
            decision = Decision(declaration=declaration)
        elif float(q[best]) >= other:
            decision = Decision(viewpoint=int(root.actions[0, best]))
        else:
            decision = Decision(viewpoint=int(root.other_action[0]))
        return decision, float(below_lower[0]), float(below_upper[0]), q


def _concatenate(parts: list[_Level]) -> _Level:
    """One level from levels scored in chunks (their layers too, when kept)."""
    if len(parts) == 1:
        return parts[0]
    layers = None
    if parts[0].layers is not None:
        chunks = [p.layers for p in parts if p.layers is not None]
        groups_are_beliefs = chunks[0].masses is chunks[0].beliefs
        beliefs = np.concatenate([c.beliefs for c in chunks])
        layers = Layers(beliefs, np.concatenate([c.excess for c in chunks]),
                        beliefs if groups_are_beliefs else np.concatenate([c.masses for c in chunks]),
                        np.concatenate([c.inside for c in chunks]), np.concatenate([c.totals for c in chunks]))
    names = ("poses", "end_value", "end_group", "actions", "rewards", "probabilities", "lower", "upper",
             "other_lower", "other_upper", "other_action", "terminal")
    return _Level(layers=layers, **{name: np.concatenate([getattr(p, name) for p in parts]) for name in names})
