"""One step ahead on the structured search model: information gains, action costs, end values and
the exact one-step layer of rows of beliefs, for every viewpoint at once.

The model is the fast path of Silaghi and Zheng, "POMDPs for Robotic Arm Search and Reach to Known
Objects" (:class:`armsearch.search.SearchModel`): a belief over hypotheses, a known camera pose, and
likelihood vectors L[v][o] with P(O1 | v, h) = false_alarm + D[v, h], whose in-view part D =
``seen_excess`` is sparse. The planners build on these pieces:

* :func:`binary_entropy`, :func:`entropies` and :class:`InformationGains`: the expected information
  gain IG(v) = h2(P(O1 | b, v)) - sum_h b(h) h2(P(O1 | v, h)) of every viewpoint, two sparse products
  (folded over the drift for a moving object, :mod:`armsearch.search.folding`);
* :func:`travel_from`, :func:`snapshot_costs` and :func:`per_unit`: what a snapshot costs from a pose;
* :class:`EndValues` (:class:`DriftingEndValues` for a drifting object): the end value F(b) (stop
  for the mode reward, the best declaration for declare) and, for every viewpoint v and observation o,
  P(o | b, v) and P(o | b, v) F(b^{v,o}) (:class:`Successors`), from a compact one-step state
  (:class:`Layers`) that a snapshot updates locally.

Local updates: a snapshot v changes only the hypotheses in view v; beyond one common scale factor the
child's D b' and touched maxima differ from the parent's only on the views sharing a hypothesis (or
group) with view v. A fresh layer costs O(nnz(D)); a child O(V + H) plus that local part.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from armsearch.pomdp.belief import IMPOSSIBLE_BELOW
from armsearch.pomdp.errors import ModelError
from armsearch.search.folding import shared
from armsearch.search.structured import SearchModel

#: Bytes of local-update index arrays (per view) kept between snapshots and decisions.
VIEW_CACHE_BYTES = 16 << 20


# ---------------------------------------------------------------------------- information and costs


def binary_entropy(p: np.ndarray | float) -> np.ndarray:
    """h2(p) = -p log2 p - (1 - p) log2 (1 - p) in bits, elementwise, with h2(0) = h2(1) = 0."""
    p = np.clip(np.asarray(p, dtype=float), 0.0, 1.0)
    q = 1.0 - p
    with np.errstate(divide="ignore", invalid="ignore"):
        out = -np.where(p > 0, p * np.log2(p), 0.0) - np.where(q > 0, q * np.log2(q), 0.0)
    return out


def entropies(beliefs: np.ndarray) -> np.ndarray:
    """H(b) in bits for rows of normalized beliefs, shape (R,)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(beliefs > 0, beliefs * np.log2(np.where(beliefs > 0, beliefs, 1.0)), 0.0)
    return -terms.sum(axis=1)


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


class InformationGains:
    """IG(v) in bits of every viewpoint for rows of beliefs: ``InformationGains(search)(beliefs, poses)``.

    For a binary observation IG(v) = h2(P(O1 | b, v)) - sum_h b(h) h2(P(O1 | v, h)). The second term is
    h2(false_alarm) + E @ b with E[v, h] = h2(false_alarm + D[v, h]) - h2(false_alarm) on the nonzeros of
    D only, so two sparse products give IG for every viewpoint. For a drifting object b is the belief at
    the picture, predicted over the interval to each viewpoint: D and E are folded over the drift.
    """

    def __init__(self, search: SearchModel) -> None:
        self.search = search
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

    def __call__(self, beliefs: np.ndarray, poses: np.ndarray | None = None) -> np.ndarray:
        """IG(v) for rows of normalized beliefs (R, H) at camera ``poses`` (R,) (needed for a drifting
        object), shape (R, V)."""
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

