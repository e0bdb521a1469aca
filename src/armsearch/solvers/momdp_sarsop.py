"""SARSOP on a mixed observability POMDP: beliefs over the hidden variable, alpha vectors per observed value.

Ong, Png, Hsu and Lee (2009), "POMDPs for robotic tasks with mixed observability" (RSS), section IV:
a belief is (x, b_Y), the lower bound is one set Gamma_x of alpha vectors over Y per observed value x
(only Gamma_x is scored at a belief with x) and the upper bound one sawtooth over Y per x. The search
itself is that of Kurniawati, Hsu and Lee (2008), "SARSOP" (RSS), Algorithms 1-2, with the trial
heuristics of Smith and Simmons (2005), "Point-based POMDP algorithms: improved analysis and
implementation" (UAI, HSVI2); :mod:`armsearch.solvers.sarsop` is the flat version::

    Gamma_x <- blind-policy vectors of every action, restricted to x;  U_x <- sawtooth over QMDP corners
    repeat
        path <- SAMPLE((x0, b0))                     # a trial towards the optimally reachable space
        for (x, b) in reversed(path): BACKUP((x, b))  # lower: point backup into Gamma_x; upper: lookahead
        every so often: PRUNE
    until U(x0, b0) - L(x0, b0) <= precision, or the time budget ends, or Ctrl-C

    SAMPLE at (x, b), trial gap epsilon, depth t, targets L, U (as SARSOP):
        stop if U(x, b) - L(x, b) <= epsilon gamma^-t, or if L(x, b) <= L and U(x, b) <= U
        a' <- argmax_a Q_U((x, b), a)                (ties, as where U is flat, broken by Q_L)
        (x', z') <- argmax p(x', z | x, b, a') (U - L at tau(x, b, a', x', z) - epsilon gamma^-(t+1))
        move the targets through a' and (x', z') as in SARSOP; (x, b) <- (x', tau(x, b, a', x', z'))

    BACKUP at (x, b), a = argmax_a Q_L((x, b), a):
        alpha(y) = R(x, y, a) + gamma sum_{x', z} sum_{y'} P(x', y' | x, y, a) O(z | x', y', a) alpha_{x', z}(y')
        with alpha_{x', z} the best vector of Gamma_{x'} at tau(x, b, a, x', z); alpha joins Gamma_x
        SHARE: for every x2 with P(x', y' | x2, y, a) = P(x', y' | x, y, a) (``model.same_dynamics``)
        the same plan from x2 has alpha + R(x2, ., a) - R(x, ., a); it joins Gamma_{x2} where it raises L(x2, b)

Successors are branches r = (a, x') (:class:`armsearch.pomdp.momdp.Branches`) and observations z; a
successor pair is ``r * Z + z``. Every vector records, per (branch of its action, z), the vector it
continues with; PRUNE keeps the vectors best at some sampled belief of their x and every vector those
continue with (as :class:`armsearch.solvers.sarsop._LowerBound` does), so the greedy policy earns at
least the reported lower bound; a shared vector keeps its source's links, which are valid from x2 since
the successors of a are the same. Plan sharing is exact for the camera-in-state form (a snapshot's next
pose and target do not depend on the pose it leaves; only the motion cost does). Both bounds stay valid
throughout: every vector is the value of a conditional plan, and every upper value is a Bellman backup
of an upper bound.

Use it as any solver: ``MOMDPSARSOPSolver().solve(momdp, Budget(time_s=10))`` on a
:class:`~armsearch.pomdp.momdp.MixedObservabilityPOMDP`, or ``MOMDPSARSOPSolver(factors=f).solve(flat)``
on a flat model with its state factors; ``result.mixed`` is the :class:`MixedPolicy` and
``result.policy`` its flat placement (:meth:`MixedPolicy.flat`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from armsearch.pomdp.belief import IMPOSSIBLE_BELOW
from armsearch.pomdp.errors import ModelError
from armsearch.pomdp.model import TabularPOMDP
from armsearch.pomdp.momdp import MixedObservabilityPOMDP
from armsearch.pomdp.policy import AlphaVectorPolicy
from armsearch.pomdp.pomdpx_factors import StateFactors
from armsearch.solvers.base import (
    AnytimeClock,
    Budget,
    ProgressCallback,
    SolverModelOptionError,
    SolverResult,
    check_trial_options,
)
from armsearch.solvers.sarsop import (  # the flat solver's tolerances and schedules, shared
    BELIEF_LOG_DECIMALS,
    LOWER_IMPROVEMENT,
    MAX_TREE_BYTES,
    MIN_POLICY_SHARE,
    POLICY_SHARE_DECAY,
    RENUMBER_DEPTH,
    TIE_TOLERANCE,
    single_threaded_blas,
)
from armsearch.solvers.sawtooth import SawtoothUpperBound

#: The initial bounds' iterations stop once the change certifies this relative accuracy, or after
#: MAX_BOUND_ITERATIONS (they are valid wherever they stop).
BOUND_TOLERANCE = 1e-7
MAX_BOUND_ITERATIONS = 100
MAX_POLICY_ITERATIONS = 20
#: Value iterations before the policy iterations of the QMDP corners.
QMDP_VALUE_ITERATIONS = 3
#: Pairs x new vectors up to which one masked product scores a node's successors (else one per x').
DENSE_SCORES = 200_000
#: A prune waits until Gamma grew by this fraction (or the upper bounds by as many points) since the last.
PRUNE_GROWTH = 0.1
#: At most this many vector entries are placed on the flat states by :meth:`MixedPolicy.flat`.
MAX_FLAT_ENTRIES = 100_000_000


def _tied(values: np.ndarray) -> np.ndarray:
    best = float(values.max())
    return values >= best - TIE_TOLERANCE * max(1.0, abs(best))


# ---------------------------------------------------------------------------------------------- the policy
@dataclass(frozen=True, eq=False)
class MixedPolicy:
    """Alpha vectors over Y (K, Y), each with its observed value x (K,) and action (K,).

    ``value(x, b)`` is max over the vectors of x of alpha . b and ``action(x, b)`` that vector's action.
    """

    alphas: np.ndarray
    observed: np.ndarray
    actions: np.ndarray
    n_observed: int

    def _scores(self, x: int, belief: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mine = np.flatnonzero(self.observed == x)
        if mine.size == 0:
            raise ModelError(f"the policy has no vector for observed value {x}")
        return mine, self.alphas[mine] @ np.asarray(belief, dtype=float)

    def value(self, x: int, belief: np.ndarray) -> float:
        return float(self._scores(x, belief)[1].max())

    def action(self, x: int, belief: np.ndarray) -> int:
        mine, scores = self._scores(x, belief)
        return int(self.actions[mine[int(np.argmax(scores))]])

    def floor(self) -> float:
        """A value below every vector's entries: what :meth:`flat` puts off a vector's own x."""
        low, high = float(self.alphas.min()), float(self.alphas.max())
        return low - max(1.0, high - low)

    def flat(self, observed_of_state: np.ndarray, hidden_of_state: np.ndarray) -> AlphaVectorPolicy:
        """The same policy over flat states s with (x, y) = (observed_of_state[s], hidden_of_state[s]).

        Each flat vector packs vectors of one action, at most one per x: on the states of x it takes
        that vector's values, or :meth:`floor` where it has none. At a flat belief on the states of one x
        the flat maximum is then the maximum over that x's vectors, with the same value and action. A
        state with ``observed_of_state[s] < 0`` belongs to every x (as the single ``done`` of the
        camera-in-state form, where every vector is 0): there a flat vector takes the largest value its
        vectors have at y.
        """
        observed_of_state = np.asarray(observed_of_state, dtype=np.int64)
        hidden_of_state = np.asarray(hidden_of_state, dtype=np.int64)
        group = self.actions * self.n_observed + self.observed  # (action, x)
        order = np.argsort(group, kind="stable")
        rank = np.empty_like(order)
        rank[order] = np.arange(order.size) - np.searchsorted(group[order], group[order])
        columns, column = np.unique(self.actions * order.size + rank, return_inverse=True)
        if columns.size * observed_of_state.size > MAX_FLAT_ENTRIES:
            raise ModelError(f"{columns.size} flat vectors over {observed_of_state.size} states are too many to "
                             "place; use the mixed policy")
        values = np.full((columns.size, self.n_observed, self.alphas.shape[1]), self.floor())
        values[column, self.observed] = self.alphas
        shared = observed_of_state < 0
        flat = values[:, np.maximum(observed_of_state, 0), hidden_of_state]
        if shared.any():
            flat[:, shared] = values[:, :, hidden_of_state[shared]].max(axis=1)
        return AlphaVectorPolicy(flat, columns // order.size)

    def product(self) -> AlphaVectorPolicy:
        """:meth:`flat` over the x-major product states s = x * Y + y."""
        n_y = self.alphas.shape[1]
        grid = np.indices((self.n_observed, n_y)).reshape(2, -1)
        return self.flat(grid[0], grid[1])


@dataclass
class MixedSolverResult(SolverResult):
    """A :class:`SolverResult` that also holds the :class:`MixedPolicy` (``policy`` is its flat form)."""

    mixed: MixedPolicy | None = None


# ---------------------------------------------------------------------------------------------- bounds
class _Splitting:
    """E[V | x, y, a] split into its diagonal d_a(s) = P(s | s, a) and the rest, for the Jacobi-type
    iterations V(s) <- (R_a(s) + gamma sum_{s' != s} P(s' | s, a) V(s')) / (1 - gamma d_a(s)) (s = (x, y)).

    They have the fixed points of the Bellman equations and are monotone; from a super-solution
    (V >= HV) they decrease and from a sub-solution they increase, and every iterate stays on its side
    of the fixed point, so they may stop anywhere. A self-loop (a terminal state, a camera that stays)
    is solved in one step."""

    def __init__(self, model: MixedObservabilityPOMDP) -> None:
        n_a = model.n_actions
        self.n_states = model.n_observed * model.n_hidden
        self.gamma = model.discount
        expectation = model.expectation
        n_rows = expectation.shape[0]
        rows = np.repeat(np.arange(n_rows), np.diff(expectation.indptr))
        diagonal = rows % self.n_states == expectation.indices
        self.scale = 1.0 - self.gamma * np.bincount(rows[diagonal], expectation.data[diagonal], n_rows)
        self.scale = self.scale.reshape(n_a, self.n_states)  # 1 - gamma d_a(s)
        keep = ~diagonal
        self.rows, self.cols, self.data = rows[keep], expectation.indices[keep], expectation.data[keep]
        indptr = np.concatenate([[0], np.cumsum(np.bincount(self.rows, minlength=n_rows))])
        self.off = sp.csr_array((self.data, self.cols, indptr), shape=expectation.shape)
        self.gather = (self.rows // self.n_states) * self.n_states + self.cols  # a * S + s' of each entry
        self.rewards = model.rewards.reshape(n_a, -1)

    def optimal_step(self, value: np.ndarray) -> np.ndarray:
        """max_a of the split update of V (S,): the MDP's optimal values."""
        return ((self.rewards + self.gamma * (self.off @ value).reshape(self.scale.shape)) / self.scale).max(axis=0)

    def per_action_step(self, values: np.ndarray) -> np.ndarray:
        """The split update of each action's own values (A, S): repeating the action forever."""
        spread = np.bincount(self.rows, self.data * values.ravel()[self.gather], values.size)
        return (self.rewards + self.gamma * spread.reshape(values.shape)) / self.scale

    def iterate(self, step, start: np.ndarray, keep, iterations: int = MAX_BOUND_ITERATIONS) -> np.ndarray:
        """Apply ``step`` until the change certifies the tolerance (or the iterations end), combining
        each iterate with the last by ``keep`` (np.minimum from above, np.maximum from below)."""
        value = start
        scale = max(1.0, float(np.abs(self.rewards).max()) / (1.0 - self.gamma))
        for _ in range(iterations):
            new = keep(step(value), value)
            change = float(np.max(np.abs(new - value)))
            value = new
            if change * self.gamma / (1.0 - self.gamma) <= BOUND_TOLERANCE * scale:
                break
        return value


def qmdp_corners(model: MixedObservabilityPOMDP, splitting: _Splitting | None = None) -> np.ndarray:
    """Upper bounds on V*(x, y), (X, Y): the MDP over (x, y), iterated from R_max / (1 - gamma) (above V*),
    then tightened by policy iteration with the certificate V* <= V_pi + max(H V_pi - V_pi)^+ / (1 - gamma)
    (Puterman 1994, section 6.3: it closes the slow zero-reward cycles value iteration crawls along)."""
    splitting = splitting or _Splitting(model)
    gamma, n_s = model.discount, splitting.n_states
    start = np.full(n_s, max(0.0, float(model.rewards.max())) / (1.0 - gamma))
    upper = splitting.iterate(splitting.optimal_step, start, np.minimum, QMDP_VALUE_ITERATIONS)
    expectation, rewards = model.expectation, splitting.rewards
    identity = sp.identity(n_s, format="csc")
    value = upper
    policy = np.full(n_s, -1)
    for _ in range(MAX_POLICY_ITERATIONS):
        q = rewards + gamma * (expectation @ value).reshape(rewards.shape)
        greedy = np.argmax(q, axis=0)
        if np.array_equal(greedy, policy):
            break
        policy = greedy
        chosen = expectation[policy * n_s + np.arange(n_s)]
        value = splu(sp.csc_matrix(identity - gamma * chosen)).solve(rewards[policy, np.arange(n_s)])
        residual = float(np.max((rewards + gamma * (expectation @ value).reshape(rewards.shape)).max(axis=0) - value))
        upper = np.minimum(upper, value + max(0.0, residual) / (1.0 - gamma))
    return upper.reshape(model.n_observed, model.n_hidden)


def blind_vectors(model: MixedObservabilityPOMDP, splitting: _Splitting | None = None) -> np.ndarray:
    """Lower bounds alpha_a <= R_a + gamma E_a alpha_a over the (x, y) product for every action: (A, X, Y),
    iterated from min_s R_a(s) / (1 - gamma) (the value of repeating a forever is at least each iterate)."""
    splitting = splitting or _Splitting(model)
    rewards = splitting.rewards
    start = np.repeat(rewards.min(axis=1, keepdims=True) / (1.0 - model.discount), rewards.shape[1], axis=1)
    values = splitting.iterate(splitting.per_action_step, start, np.maximum)
    return values.reshape(model.n_actions, model.n_observed, model.n_hidden)


class _LowerBound:
    """Gamma: vectors over Y (K, Y), their observed value (K,), action (K,) and links (K, W).

    ``links[k, j]``, slot j = (branch of the action, counted from its first) * Z + z, is the vector the
    plan of k continues with after that branch and z (-1: no such slot)."""

    def __init__(self, alphas: np.ndarray, observed: np.ndarray, actions: np.ndarray, links: np.ndarray) -> None:
        self.values, self.observed, self.actions, self.links = alphas, observed, actions, links
        self.size = alphas.shape[0]
        self.version = 0
        #: per recent version v, the map from its indices to those of v + 1 (-1: removed) and the kept ones
        self.renumbering: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def add(self, alpha: np.ndarray, x: int | np.ndarray, action: int, links: np.ndarray) -> None:
        """Add one vector, or (``alpha`` (n, Y), ``x`` (n,)) n vectors of one action and the same links."""
        alphas = np.atleast_2d(alpha)
        end = self.size + alphas.shape[0]
        if end > self.values.shape[0]:
            capacity = max(2 * self.size, end)
            self.values = np.resize(self.values, (capacity, self.values.shape[1]))
            self.observed = np.resize(self.observed, capacity)
            self.actions = np.resize(self.actions, capacity)
            self.links = np.resize(self.links, (capacity, self.links.shape[1]))
        k = self.size
        self.values[k:end], self.observed[k:end], self.actions[k:end], self.links[k:end] = alphas, x, action, links
        self.size = end

    def of(self, x: int) -> np.ndarray:
        return np.flatnonzero(self.observed[: self.size] == x)

    def keep_closure(self, winners: np.ndarray) -> None:
        """Keep ``winners`` and every vector they continue with, directly or through others."""
        kept = np.zeros(self.size, dtype=bool)
        kept[winners] = True
        frontier = kept.copy()
        links = self.links[: self.size]
        while frontier.any():
            following = np.zeros_like(kept)
            targets = links[frontier].ravel()
            following[targets[targets >= 0]] = True
            frontier = following & ~kept
            kept |= following
        if kept.all():
            return
        indices = np.flatnonzero(kept)
        mapping = np.full(self.size, -1, dtype=np.int64)
        mapping[indices] = np.arange(indices.size)
        m = indices.size
        self.values[:m], self.observed[:m], self.actions[:m] = (self.values[indices], self.observed[indices],
                                                                self.actions[indices])
        old = self.links[indices]
        self.links[:m] = np.where(old >= 0, mapping[np.maximum(old, 0)], -1)
        self.size = m
        self.renumbering[self.version] = (mapping, indices)
        self.renumbering.pop(self.version - RENUMBER_DEPTH, None)
        self.version += 1

    def policy(self, n_observed: int) -> MixedPolicy:
        k = self.size
        return MixedPolicy(self.values[:k].copy(), self.observed[:k].copy(), self.actions[:k].copy(), n_observed)


@dataclass(eq=False, slots=True)
class _Node:
    """A belief (x, b) of the sampled tree with its successor pairs and cached bounds."""

    x: int
    belief: np.ndarray
    rewards: np.ndarray  # R((x, b), a), (A,)
    pairs: np.ndarray  # r * Z + z of the possible successors, increasing (P,)
    pair_actions: np.ndarray
    pair_next: np.ndarray  # x' of each pair
    pair_probs: np.ndarray  # P(x', z | x, b, a)
    starts: np.ndarray  # pairs of action a: starts[a]:starts[a + 1]
    children: np.ndarray
    weighted_lower: np.ndarray  # max over Gamma_{x'} of P(x', z | x, b, a) alpha . tau
    best: np.ndarray  # its argmax (a vector index)
    child_upper: np.ndarray
    pair_stamp: np.ndarray  # the stamp and version of U_{x'} when child_upper was refreshed
    pair_version: np.ndarray
    own_lower: float = -math.inf
    own_best: int = -1
    own_upper: float = math.inf
    own_stamp: int = 0
    own_version: int = -1
    lower_version: int = -1
    lower_size: int = 0
    q_lower: np.ndarray = field(default_factory=lambda: np.empty(0))
    q_upper: np.ndarray = field(default_factory=lambda: np.empty(0))


def _belief_key(x: int, belief: np.ndarray) -> bytes:
    support = belief > 0.0
    return (np.int64(x).tobytes() + support.tobytes()
            + (np.round(np.log(belief[support]), BELIEF_LOG_DECIMALS) + 0.0).tobytes())


def initial_lower_bound(model: MixedObservabilityPOMDP, splitting: _Splitting | None = None) -> _LowerBound:
    """The blind-policy vectors of every action at every x, each continuing with the same action's vector at
    the next x; kept are those best at some corner (x, y) or at (x0, b0), and the ones they continue with."""
    n_a, n_x, n_y, n_z = model.n_actions, model.n_observed, model.n_hidden, model.n_observations
    blind = blind_vectors(model, splitting).reshape(n_a * n_x, n_y)  # vector a * X + x
    keys = model.branch_keys
    group = keys // n_x  # a * X + x
    rank = np.arange(keys.size) - np.searchsorted(group, group)  # branch of the action, from its first
    width = model.max_branches * n_z
    links = np.full((n_a * n_x, width), -1, dtype=np.int64)
    for z in range(n_z):
        links[group, rank * n_z + z] = (group // n_x) * n_x + keys % n_x
    observed = np.tile(np.arange(n_x), n_a)
    actions = np.repeat(np.arange(n_a), n_x)
    lower = _LowerBound(blind, observed, actions, links)
    by_x = blind.reshape(n_a, n_x, n_y)
    best_at_corner = np.argmax(by_x, axis=0)  # (X, Y): the best action at each deterministic (x, y)
    best_at_b0 = np.argmax(by_x[:, model.initial_observed] @ model.initial_hidden)
    winners = [(best_at_corner * n_x + np.arange(n_x)[:, None]).ravel(), [best_at_b0 * n_x + model.initial_observed]]
    lower.keep_closure(np.concatenate(winners))
    lower.version, lower.renumbering = 0, {}
    return lower


@dataclass
class MOMDPSARSOPSolver:
    """SARSOP on (x, b_Y) with HSVI2 trial heuristics; the precision comes from the budget.

    factors: the state factors of a flat model given to :meth:`solve` (not needed for a MOMDP).
    kappa: each trial aims to shrink the gap at the root to ``kappa`` times its current value.
    max_depth: the deepest a trial goes.
    prune_fraction: spend about this fraction of the time pruning.
    report_interval: seconds between progress reports.
    policy_fraction: the share of the time for lower-bound (policy) trials while they raise L (0: none).
    seed: seeds the observations drawn in policy trials.
    share_plans: give each new vector's plan to every pose with the same dynamics under its action.
    """

    factors: StateFactors | None = None
    kappa: float = 0.5
    max_depth: int = 250
    prune_fraction: float = 0.1
    report_interval: float = 0.1
    policy_fraction: float = 0.5
    seed: int = 0
    share_plans: bool = True
    name: str = field(default="momdp-sarsop", init=False)

    def __post_init__(self) -> None:
        check_trial_options("momdp-sarsop", self.kappa, self.max_depth, self.prune_fraction, self.policy_fraction)

    def solve(self, model: MixedObservabilityPOMDP | TabularPOMDP, budget: Budget = Budget(),
              progress: ProgressCallback | None = None) -> MixedSolverResult:
        """Run trials until the gap at (x0, b0) is below ``budget.precision`` or the budget ends."""
        if isinstance(model, TabularPOMDP):
            if self.factors is None:
                raise SolverModelOptionError("momdp-sarsop solves a flat model only with its state factors: "
                                             "give factors=StateFactors(...), or pass a MixedObservabilityPOMDP")
            momdp = MixedObservabilityPOMDP.from_tabular(model, self.factors)
        else:
            momdp = model
        if momdp.discount >= 1.0:
            raise ModelError("momdp-sarsop solves discounted problems; give the model a discount below 1")
        with single_threaded_blas():
            result = self._solve(momdp, budget, progress, None if momdp is model else self.factors)
        return result

    def _solve(self, model: MixedObservabilityPOMDP, budget: Budget, progress: ProgressCallback | None,
               factors: StateFactors | None) -> MixedSolverResult:
        clock = AnytimeClock(budget)
        run = _Run(self, model, clock)
        lower, upper = run.root_bounds()
        last_report = -math.inf
        try:
            clock.report(lower, upper, run.lower.size, progress)
            last_report = clock.elapsed
            for _ in clock.iterations():
                if clock.converged(lower, upper):
                    break
                started = time.perf_counter()
                for node in reversed(run.sample(lower, upper)):
                    run.backup(node)
                run.policy_trials(lower, upper, time.perf_counter() - started)
                run.maybe_prune()
                new_lower, new_upper = run.root_bounds()
                lower, upper = max(lower, new_lower), min(upper, new_upper)
                if clock.elapsed - last_report >= self.report_interval:
                    clock.report(lower, upper, run.lower.size, progress)
                    last_report = clock.elapsed
        except KeyboardInterrupt:
            clock.interrupted = True
        return run.result(upper, progress, factors)


class _Run:
    """The state of one solve: Gamma, one sawtooth per x, the sampled tree and its bookkeeping."""

    def __init__(self, config: MOMDPSARSOPSolver, model: MixedObservabilityPOMDP, clock: AnytimeClock) -> None:
        self.config, self.model, self.clock = config, model, clock
        self.gamma, self.n_z = model.discount, model.n_observations
        splitting = _Splitting(model)
        self.lower = initial_lower_bound(model, splitting)
        self.corners = qmdp_corners(model, splitting)
        self.uppers = [SawtoothUpperBound(self.corners[x]) for x in range(model.n_observed)]
        self.upper_stamp = np.zeros(model.n_observed, dtype=np.int64)
        self.upper_version = np.zeros(model.n_observed, dtype=np.int64)
        self.nodes: list[_Node] = []
        self._index: dict[bytes, int] = {}
        self._beliefs = np.zeros((256, model.n_hidden))
        self._tree_bytes = 0
        b0 = model.initial_hidden
        self.root = self._add(self._new_node(model.initial_observed, b0), _belief_key(model.initial_observed, b0))
        self.backups = self.prunes = self.shared = 0
        self.max_trial_depth = 0
        self.prune_seconds = self._last_prune_cost = 0.0
        self._last_prune_end = time.perf_counter()
        self._size_after_prune = self.lower.size
        self.rng = np.random.default_rng(config.seed)
        self.policy_share, self._policy_credit, self.policy_count = config.policy_fraction, 0.0, 0

    # ------------------------------------------------------------------ the tree
    def _new_node(self, x: int, belief: np.ndarray) -> _Node:
        branches = self.model.branches(x)
        joint = branches.joint(belief).reshape(-1, belief.size)  # rows r * Z + z
        probs = joint.sum(axis=1)
        pairs = np.flatnonzero(probs > IMPOSSIBLE_BELOW)
        branch = pairs // self.n_z
        actions, following = branches.actions[branch], branches.next_observed[branch]
        n = pairs.size
        return _Node(x=x, belief=np.array(belief, dtype=float), rewards=branches.rewards @ belief, pairs=pairs,
                     pair_actions=actions, pair_next=following, pair_probs=probs[pairs],
                     starts=np.searchsorted(actions, np.arange(self.model.n_actions + 1)),
                     children=np.full(n, -1, dtype=np.int64), weighted_lower=np.full(n, -np.inf),
                     best=np.full(n, -1, dtype=np.int64),
                     child_upper=np.einsum("py,py->p", joint[pairs], self.corners[following]) / probs[pairs],
                     pair_stamp=np.zeros(n, dtype=np.int64), pair_version=np.full(n, -1, dtype=np.int64))

    def _add(self, node: _Node, key: bytes) -> int:
        if len(self.nodes) == self._beliefs.shape[0]:
            self._beliefs = np.concatenate([self._beliefs, np.zeros_like(self._beliefs)])
        self._beliefs[len(self.nodes)] = node.belief
        self.nodes.append(node)
        self._index[key] = len(self.nodes) - 1
        self._tree_bytes += 8 * (2 * node.belief.size + 10 * node.pairs.size) + 1500
        return len(self.nodes) - 1

    def joint(self, node: _Node) -> np.ndarray:
        """P(x', y', z | x, b, a) of the node's pairs: (P, Y)."""
        return self.model.branches(node.x).joint(node.belief).reshape(-1, node.belief.size)[node.pairs]

    def child(self, node: _Node, pair: int) -> _Node:
        """The node of successor ``pair`` (a row of ``node.pairs``), added to the tree if new."""
        index = node.children[pair]
        if index < 0:
            joint = self.joint(node)[pair]
            belief = joint / joint.sum()
            x = int(node.pair_next[pair])
            key = _belief_key(x, belief)
            index = self._index.get(key, -1)
            if index < 0:
                fresh = self._new_node(x, belief)
                if self._tree_bytes >= MAX_TREE_BYTES:
                    return fresh
                index = self._add(fresh, key)
            node.children[pair] = index
        return self.nodes[index]

    def root_bounds(self) -> tuple[float, float]:
        root = self.nodes[self.root]
        self.evaluate(root)
        return root.own_lower, min(root.own_upper, float(root.q_upper.max()))

    def _sync(self, x: int) -> None:
        self.upper_stamp[x], self.upper_version[x] = self.uppers[x].stamp, self.uppers[x].version

    # ------------------------------------------------------------------ bounds at a node
    def evaluate(self, node: _Node, with_upper: bool = True) -> None:
        """Q_L((x, b), .), V_Gamma(x, b) and the lower bound at every successor against the current Gamma
        (only the vectors added since the node's last evaluation, unless a prune intervened), and
        (``with_upper``) U(x, b) and Q_U((x, b), .), lazily: exact for the maximizing actions."""
        joint = self._evaluate_lower(node)
        node.q_lower = node.rewards + self.gamma * np.bincount(node.pair_actions, node.weighted_lower,
                                                               self.model.n_actions)
        if with_upper:
            self._evaluate_upper(node, joint)

    def _evaluate_lower(self, node: _Node) -> np.ndarray | None:
        lower = self.lower
        if node.lower_version != lower.version:
            self._renumber(node)
        current = node.lower_version == lower.version
        first = node.lower_size if current else 0
        if first >= lower.size:
            return None
        new = np.arange(first, lower.size)
        owners = lower.observed[first:lower.size]
        mine = new[owners == node.x]
        if mine.size:
            scores = lower.values[mine] @ node.belief
            k = int(np.argmax(scores))
            if not current or scores[k] > node.own_lower:
                node.own_lower, node.own_best = float(scores[k]), int(mine[k])
        if not current:
            node.weighted_lower.fill(-np.inf)
        joint = self.joint(node)
        vectors = new[np.isin(owners, node.pair_next)]
        if vectors.size * node.pairs.size <= DENSE_SCORES:  # one masked product
            scores = joint @ lower.values[vectors].T
            scores[node.pair_next[:, None] != lower.observed[vectors][None, :]] = -np.inf
            self._improve(node, np.arange(node.pairs.size), vectors, scores)
        else:
            self._score_by_target(node, joint, vectors)
        node.lower_version, node.lower_size = lower.version, lower.size
        return joint

    def _score_by_target(self, node: _Node, joint: np.ndarray, vectors: np.ndarray) -> None:
        """The successors' lower bounds against ``vectors``, one product per next x (its pairs, its vectors)."""
        lower = self.lower
        vectors = vectors[np.argsort(lower.observed[vectors], kind="stable")]
        owners = lower.observed[vectors]
        by_pair = np.argsort(node.pair_next, kind="stable")
        targets, pair_first = np.unique(node.pair_next[by_pair], return_index=True)
        vector_first = np.searchsorted(owners, targets)
        vector_last = np.searchsorted(owners, targets, side="right")
        pair_last = np.append(pair_first[1:], by_pair.size)
        values, weighted, best = lower.values, node.weighted_lower, node.best
        for i in np.flatnonzero(vector_last > vector_first):
            rows, mine = by_pair[pair_first[i]:pair_last[i]], vectors[vector_first[i]:vector_last[i]]
            scores = joint[rows] @ values[mine].T
            k = scores.argmax(axis=1)
            value = scores[np.arange(rows.size), k]
            better = value > weighted[rows]
            weighted[rows[better]], best[rows[better]] = value[better], mine[k[better]]

    @staticmethod
    def _improve(node: _Node, rows: np.ndarray, vectors: np.ndarray, scores: np.ndarray) -> None:
        """Take the best of ``vectors`` at the successors ``rows`` where it beats the cached one;
        ``scores`` (rows, vectors) holds P(x', z | b, a) alpha . tau (-inf for a vector of another x')."""
        if vectors.size == 0:
            return
        best = np.argmax(scores, axis=1)
        value = scores[np.arange(rows.size), best]
        better = value > node.weighted_lower[rows]
        node.weighted_lower[rows[better]] = value[better]
        node.best[rows[better]] = vectors[best[better]]

    def _renumber(self, node: _Node) -> None:
        """Carry the node's caches across the prunes since its last evaluation if every vector they point
        at survived (otherwise they stay stale and a full evaluation follows)."""
        lower = self.lower
        best, own, size = node.best, node.own_best, node.lower_size
        if own < 0 or np.any(best < 0):
            return
        for version in range(node.lower_version, lower.version):
            if version not in lower.renumbering:
                return
            mapping, kept = lower.renumbering[version]
            best, own = mapping[best], int(mapping[own])
            if own < 0 or np.any(best < 0):
                return
            size = int(np.searchsorted(kept, size))
        node.best, node.own_best, node.lower_size, node.lower_version = best, own, size, lower.version

    def _evaluate_upper(self, node: _Node, joint: np.ndarray | None) -> None:
        n_a, x = self.model.n_actions, node.x
        fresh_pair = ((node.pair_version == self.upper_version[node.pair_next])
                      & (node.pair_stamp == self.upper_stamp[node.pair_next]))
        fresh = np.bincount(node.pair_actions, ~fresh_pair, n_a) == 0
        own_fresh = node.own_version == self.upper_version[x] and node.own_stamp == self.upper_stamp[x]
        batch = 1
        while True:
            q_upper = node.rewards + self.gamma * np.bincount(node.pair_actions, node.pair_probs * node.child_upper,
                                                              n_a)
            stale_top = np.count_nonzero(_tied(q_upper) & ~fresh)
            if not stale_top and own_fresh:
                break
            stale = np.flatnonzero(~fresh)
            count = max(batch, stale_top) if stale_top else 0
            actions = stale[np.argsort(-q_upper[stale], kind="stable")[:count]]
            if joint is None:
                joint = self.joint(node)
            self._refresh_upper(node, actions, joint)
            if not own_fresh:
                self.own_upper(node)
            fresh[actions] = True
            own_fresh = True
            batch *= 2
        node.q_upper = q_upper

    def _refresh_upper(self, node: _Node, actions: np.ndarray, joint: np.ndarray) -> None:
        """Bring U at the successors of ``actions`` up to date, one sawtooth U_{x'} at a time."""
        rows = np.flatnonzero(np.isin(node.pair_actions, actions))
        for target in np.unique(node.pair_next[rows]):
            chosen = rows[node.pair_next[rows] == target]
            version, stamp = self.upper_version[target], self.upper_stamp[target]
            since = int(np.where(node.pair_version[chosen] == version, node.pair_stamp[chosen], 0).min())
            queries = joint[chosen] / node.pair_probs[chosen, None]
            node.child_upper[chosen] = self.uppers[target].values_since(queries, since, node.child_upper[chosen])
            node.pair_stamp[chosen], node.pair_version[chosen] = stamp, version

    def own_upper(self, node: _Node) -> float:
        """U_x(b) at the node, brought up to date."""
        x = node.x
        if node.own_version != self.upper_version[x] or node.own_stamp != self.upper_stamp[x]:
            since = node.own_stamp if node.own_version == self.upper_version[x] else 0
            known = np.array([node.own_upper]) if math.isfinite(node.own_upper) else None
            node.own_upper = float(self.uppers[x].values_since(node.belief[None, :], since, known)[0])
            node.own_stamp, node.own_version = int(self.upper_stamp[x]), int(self.upper_version[x])
        return node.own_upper

    # ------------------------------------------------------------------ SAMPLE
    def sample(self, root_lower: float, root_upper: float) -> list[_Node]:
        """One trial from (x0, b0), SARSOP's targets and HSVI2's choice; returns the path, root first."""
        config, gamma = self.config, self.gamma
        epsilon = max(self.clock.budget.precision, config.kappa * (root_upper - root_lower))
        target_lower, target_upper = root_lower, root_lower + epsilon
        node = self.nodes[self.root]
        path: list[_Node] = []
        for t in range(config.max_depth + 1):
            self.evaluate(node)
            path.append(node)
            lower = max(node.own_lower, float(node.q_lower.max()))
            upper = min(node.own_upper, float(node.q_upper.max()))
            threshold = epsilon * gamma ** (-t)
            if upper - lower <= threshold:
                break  # HSVI2: the excess uncertainty is closed
            if t > 0 and lower <= target_lower and upper <= target_upper:
                break  # SARSOP: both targets met
            if t == config.max_depth or self.clock.out_of_time():
                break
            a = int(np.argmax(np.where(_tied(node.q_upper), node.q_lower, -np.inf)))
            rows = slice(node.starts[a], node.starts[a + 1])
            probs = node.pair_probs[rows]
            child_lower = node.weighted_lower[rows] / probs
            child_upper = node.child_upper[rows]
            pick = int(np.argmax(probs * (child_upper - child_lower - threshold / gamma)))
            p = probs[pick]
            q_lower_a = float(node.q_lower[a])
            lower_goal, upper_goal = max(target_lower, q_lower_a), max(target_upper, q_lower_a)
            others = np.ones(probs.size, dtype=bool)
            others[pick] = False
            target_lower = ((lower_goal - node.rewards[a]) / gamma - probs[others] @ child_lower[others]) / p
            target_upper = ((upper_goal - node.rewards[a]) / gamma - probs[others] @ child_upper[others]) / p
            node = self.child(node, node.starts[a] + pick)
        self.max_trial_depth = max(self.max_trial_depth, len(path) - 1)
        return path

    def policy_trials(self, root_lower: float, root_upper: float, trial_seconds: float) -> None:
        """Lower-bound trials (as :mod:`armsearch.solvers.sarsop`'s POLICY-TRIALS, after Shani, Brafman and
        Shimony 2007, FSVI) for ``share / (1 - share)`` times the last trial's seconds: follow the greedy
        action of Gamma, draw (x', z), back Gamma up along the path. The share is ``policy_fraction``
        while they raise L(x0, b0) and decays towards MIN_POLICY_SHARE while they do not."""
        share = self.policy_share
        if share <= 0.0:
            return
        self._policy_credit += trial_seconds * share / (1.0 - share)
        root = self.nodes[self.root]
        before = root.own_lower
        while self._policy_credit > 0.0 and not self.clock.out_of_time():
            started = time.perf_counter()
            for node in reversed(self.lower_trial(root_lower, root_upper)):
                self.backup(node, with_upper=False)
            self._policy_credit -= time.perf_counter() - started
            self.policy_count += 1
        if root.own_lower > before + LOWER_IMPROVEMENT * max(1.0, abs(before)):
            self.policy_share = self.config.policy_fraction
        else:
            self.policy_share = max(min(MIN_POLICY_SHARE, self.config.policy_fraction), POLICY_SHARE_DECAY * share)

    def lower_trial(self, root_lower: float, root_upper: float) -> list[_Node]:
        """Follow Gamma's greedy action, (x', z) drawn from their probabilities, to a closed belief."""
        gamma = self.gamma
        epsilon = max(self.clock.budget.precision, self.config.kappa * (root_upper - root_lower))
        node = self.nodes[self.root]
        path: list[_Node] = []
        for t in range(self.config.max_depth + 1):
            self.evaluate(node, with_upper=False)
            path.append(node)
            lower = max(node.own_lower, float(node.q_lower.max()))
            if self.own_upper(node) - lower <= epsilon * gamma ** (-t) or t == self.config.max_depth:
                break
            a = int(np.argmax(node.q_lower))
            probs = node.pair_probs[node.starts[a]:node.starts[a + 1]]
            node = self.child(node, node.starts[a] + int(self.rng.choice(probs.size, p=probs / probs.sum())))
        return path

    # ------------------------------------------------------------------ BACKUP
    def backup(self, node: _Node, with_upper: bool = True) -> None:
        """Point backup of Gamma_x at (x, b) and (``with_upper``) one-step lookahead of U_x there."""
        self.evaluate(node, with_upper)
        a = int(np.argmax(node.q_lower))
        current, q_lower = node.own_lower, float(node.q_lower[a])
        if q_lower > current + LOWER_IMPROVEMENT * max(1.0, abs(current)):
            self._add_vector(node, a)
            node.own_lower, node.own_best = q_lower, self.lower.size - 1
            if self.config.share_plans:
                self._share_plan(node, a, self.lower.size - 1)
        self.backups += 1
        if not with_upper:
            return
        q_upper = float(node.q_upper.max())
        if q_upper < node.own_upper:
            if self.uppers[node.x].update(node.belief, q_upper, current=node.own_upper):
                self._sync(node.x)
            node.own_upper = q_upper

    def _add_vector(self, node: _Node, action: int) -> None:
        """alpha = R_a + gamma sum over (branch, z) of the back-projected best vector there (any vector of
        x' where (x', z) cannot follow b), and its links."""
        lower, n_z = self.lower, self.n_z
        branches = self.model.branches(node.x)
        first, last = int(branches.starts[action]), int(branches.starts[action + 1])
        following = branches.next_observed[first:last]
        defaults = np.array([lower.of(int(x))[0] for x in following], dtype=np.int64)
        chosen = np.repeat(defaults, n_z)  # slot (r - first) * Z + z
        rows = slice(node.starts[action], node.starts[action + 1])
        chosen[node.pairs[rows] - first * n_z] = node.best[rows]
        continuation = lower.values[chosen].reshape(last - first, n_z, -1)
        alpha = branches.rewards[action] + self.gamma * branches.backproject(action, continuation)
        links = np.full(lower.links.shape[1], -1, dtype=np.int64)
        links[:chosen.size] = chosen
        lower.add(alpha, node.x, action, links)

    def _share_plan(self, node: _Node, action: int, k: int) -> None:
        """The plan of vector k (``action``, then its links) from each pose x2 with x's dynamics under
        ``action``: its successors and their probabilities are those from x, so its value is
        alpha_k + R(x2, ., a) - R(x, ., a); it joins Gamma_{x2}, with k's links, where it raises V_Gamma(x2, b)."""
        lower, model = self.lower, self.model
        classes = model.same_dynamics[action]
        others = np.flatnonzero(classes == classes[node.x])
        others = others[others != node.x]
        if others.size == 0:
            return
        shifted = lower.values[k] + (model.rewards[action, others] - model.rewards[action, node.x])  # (n, Y)
        gain = shifted @ node.belief
        current = np.full(model.n_observed, -np.inf)
        np.maximum.at(current, lower.observed[:lower.size], lower.values[:lower.size] @ node.belief)
        current = current[others]
        better = gain > current + LOWER_IMPROVEMENT * np.maximum(1.0, np.abs(current))
        lower.add(shifted[better], others[better], action, lower.links[k].copy())
        self.shared += int(np.count_nonzero(better))

    # ------------------------------------------------------------------ PRUNE
    def maybe_prune(self) -> None:
        """Prune when the time since the last prune is large against the cost of the last one."""
        now = time.perf_counter()
        if (now - self._last_prune_end) * self.config.prune_fraction < self._last_prune_cost:
            return
        if self.clock.budget.time_s - self.clock.elapsed < self._last_prune_cost:
            return
        added = sum(upper.added_since_prune for upper in self.uppers)
        if self.lower.size < (1.0 + PRUNE_GROWTH) * self._size_after_prune and added < PRUNE_GROWTH * len(self.nodes):
            return
        self.prune()
        self._size_after_prune = self.lower.size
        end = time.perf_counter()
        self._last_prune_cost, self._last_prune_end = end - now, end
        self.prune_seconds += end - now

    def prune(self) -> None:
        """Keep per x the vectors best at some sampled belief with that x (every vector of an x with no
        sampled belief) and every vector those continue with; then the sawtooth points others imply."""
        lower = self.lower
        observed = np.array([node.x for node in self.nodes])
        beliefs = self._beliefs[: len(self.nodes)]
        owners = lower.observed[: lower.size]
        visited = np.unique(observed)
        winners = [np.flatnonzero(~np.isin(owners, visited))]
        for x in visited:
            mine = np.flatnonzero(owners == x)
            scores = beliefs[observed == x] @ lower.values[mine].T
            winners.append(mine[np.unique(np.argmax(scores, axis=1))])
        lower.keep_closure(np.concatenate(winners))
        for upper in self.uppers:
            if upper.added_since_prune:
                upper.prune()
        self.prunes += 1

    def result(self, upper: float, progress: ProgressCallback | None,
               factors: StateFactors | None) -> MixedSolverResult:
        """The policy of Gamma and the final bounds (U at the root never rises: every value was a bound);
        ``policy`` is placed on the states of ``factors``, or on the x-major product without them."""
        clock, model = self.clock, self.model
        policy = self.lower.policy(model.n_observed)
        x0, b0 = model.initial_observed, model.initial_hidden
        lower = policy.value(x0, b0)
        upper = min(upper, self.uppers[x0].value(b0))
        if not clock.history or clock.history[-1].lower != lower or clock.history[-1].upper != upper:
            try:
                clock.report(lower, upper, policy.alphas.shape[0], progress)
            except KeyboardInterrupt:
                clock.interrupted = True
        stats = {"alphas": float(policy.alphas.shape[0]), "backups": float(self.backups),
                 "tree_beliefs": float(len(self.nodes)), "trials": float(clock.iteration),
                 "upper_points": float(sum(u.n_points for u in self.uppers)), "prunes": float(self.prunes),
                 "policy_trials": float(self.policy_count), "shared_vectors": float(self.shared),
                 "prune_seconds": self.prune_seconds, "max_trial_depth": float(self.max_trial_depth)}
        flat = policy.product() if factors is None else policy.flat(factors.observed, factors.hidden)
        return MixedSolverResult(self.config.name, flat, lower, upper,
                                 clock.elapsed, clock.iteration, clock.converged(lower, upper),
                                 interrupted=clock.interrupted, history=clock.history, stats=stats, mixed=policy)
