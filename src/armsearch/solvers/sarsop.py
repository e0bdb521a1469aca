"""A SARSOP/HSVI2-style bounded point-based solver: alpha-vector lower bound, sawtooth upper bound.

Kurniawati, Hsu and Lee (2008), "SARSOP: Efficient point-based POMDP planning by approximating optimally
reachable belief spaces" (RSS), Algorithms 1-2; Smith and Simmons (2005), "Point-based POMDP
algorithms: improved analysis and implementation" (UAI, HSVI2) for the trial's action and observation
choice and the excess-uncertainty stopping rule.

Algorithm 1 (SARSOP), as implemented by :meth:`SARSOPSolver.solve`::

    Gamma <- blind-policy alpha vectors (a lower bound);  U <- sawtooth over FIB corners (an upper bound)
    T_R <- {b0}
    repeat
        path <- SAMPLE(T_R, Gamma)                  # one trial from b0, BACKUP at each belief on the way down
        for b in reversed(path): BACKUP(T_R, Gamma, b)   # lower: point backup; upper: one-step lookahead
        POLICY-TRIALS(T_R, Gamma)                    # not in the paper: see below
        every so often: PRUNE(T_R, Gamma)
        every so often: U(e_s) <- max_a [R(s,a) + gamma sum_z P(z|s,a) U(tau(e_s,a,z))] for every s
    until U(b0) - L(b0) <= precision, or the time budget ends, or Ctrl-C
    PRUNE(T_R, Gamma)                               # the returned policy keeps what T_R's beliefs use

Algorithm 2 (SAMPLE), iteratively: with trial gap epsilon, L <- V_Gamma(b0), U <- L + epsilon, t <- 0 ::

    loop at b:
        BACKUP(T_R, Gamma, b)                       # as APPL does: b's action choice sees the newest bounds
        closed <- U(b) - L(b) <= epsilon gamma^-t   (HSVI2)
        if Vhat(b) <= L and (closed or U(b) <= U)  (SARSOP), or U(b) - L(b) <= epsilon gamma^-t / 2: stop
        a' <- argmax_a Q_U(b, a)                    (ties, as where U is still flat, broken by Q_L)
        z' <- argmax_z p(z | b, a') (U(tau(b,a',z)) - L(tau(b,a',z)) - epsilon gamma^-(t+1))   (HSVI2)
        L' <- max(L, Q_L(b, a')),  U' <- max(U, Q_L(b, a'))
        L  <- ((L' - R(b,a')) / gamma - sum_{z != z'} p(z|b,a') L(tau(b,a',z))) / p(z'|b,a')
        U  <- ((U' - R(b,a')) / gamma - sum_{z != z'} p(z|b,a') U(tau(b,a',z))) / p(z'|b,a')
        b  <- tau(b, a', z'),  t <- t + 1

Vhat is SARSOP's learnt prediction of V*(b) (selective deepening): beliefs are binned by their initial
upper bound and their entropy, and a bin predicts the mean lower bound reached at the beliefs backed up
in it; a bin with no data predicts nothing (the belief is not deepened for it). A predicted improvement
deepens a trial past closed beliefs down to half the HSVI2 threshold (APPL's limit).

BACKUP keeps a new alpha vector only when it raises V_Gamma(b) by more than ``LOWER_STEP`` (1 - gamma)
times the precision, which costs V_Gamma(b0) at most that fraction of the precision, or when the rise
closes b for its trial (trials stop on the kept bound, so such a rise must be kept). The upper bound
keeps one sawtooth point per belief of T_R: a belief backed up again retires its earlier point. The
corner values (FIB's at first) get HSVI2's corner update, a one-step lookahead on U at every corner
belief at once, for about ``CORNER_FRACTION`` of the work while it lowers corners (less while it does
not): corners are rarely reached by trials, yet the sawtooth interpolates every belief towards them.

The trial gap epsilon is ``kappa`` times the current gap at b0 (never below the target precision), so the
first trials are shallow and later ones deepen as the bounds close. Both bounds stay valid throughout:
every alpha vector is the value of a conditional plan, and every upper-bound value is a Bellman backup
of an upper bound.

POLICY-TRIALS (our addition, in the spirit of forward search value iteration, Shani, Brafman and
Shimony 2007, "Forward search value iteration for POMDPs", IJCAI): trials that follow the lower bound's
own greedy action argmax_a Q_L(b, a) with observations drawn from p(z | b, a), until the HSVI2 rule
closes them, followed by lower-bound point backups along the path in reverse. SAMPLE follows the upper
bound, and where that is loose (a rho-POMDP's FIB corners, or a flat FIB) its beliefs say little about
what the current policy meets; these trials back up exactly where the policy goes. They get
``policy_fraction`` of the time while they close the gap at b0 at least as fast per second as SAMPLE's
trials do, less while they do not.

Implementation. T_R is kept between trials (as in the paper): a node holds its belief, P(z | b, a) and
R(b, a), and caches, for each possible successor tau(b, a, z), the best p(z|b,a) alpha . tau over Gamma
and an upper bound on V*(tau). Gamma only grows between prunes and every value U ever took stays an
upper bound, so a revisited node is brought up to date against the alpha vectors and sawtooth points
added since its last visit alone (the joint P(s', z | b, a) of the successors is kept where it has at
most ``CACHED_JOINT`` entries, and recomputed otherwise); Q_U is refreshed lazily, action by action,
until the maximizing (and any tied) action's value is current. The per-action bookkeeping is plain
Python: the actions are few, and numpy calls on arrays that small cost more than the arithmetic. Beliefs
equal to about 1e-9 relative share one node; past ``MAX_TREE_BYTES`` new beliefs are not kept.

PRUNE keeps the alpha vectors that are best at some belief of T_R and every vector those continue with
(each vector records, per observation, the vector its backup chose), so the returned greedy policy
earns at least the reported lower bound; sawtooth points that the others imply are dropped. Before a
continuation that is no longer best anywhere is kept for a kept vector k (backed up at b_k with action
a), k is relinked: after each such z it continues with the kept vector best at tau(b_k, a, z), if the
plan "a, then the new continuations" is worth at least alpha_k at every state (then V_Gamma <= T_pi
V_Gamma still holds). Otherwise the chain of superseded vectors grows with every backup on a cycle of
beliefs (tiger's listen-open-listen), and every backup pays for it.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from armsearch.pomdp.belief import IMPOSSIBLE_BELOW
from armsearch.pomdp.model import TabularPOMDP
from armsearch.pomdp.policy import AlphaVectorPolicy
from armsearch.solvers.base import (
    AnytimeClock,
    Budget,
    ProgressCallback,
    SolverResult,
    check_trial_options,
    require_discounted,
)
from armsearch.solvers.qmdp_fib_blind import blind_policy
from armsearch.solvers.sawtooth import SawtoothUpperBound

#: An alpha vector is only added when it raises the lower bound at its belief by more than this times
#: (1 - gamma) times the target precision: the improvements skipped then cost V_Gamma(b0) at most this
#: fraction of the precision, while the vectors (and their link closure) stop growing once L converges.
LOWER_STEP = 0.1
#: ... and never by less than this (relative), where the budget sets no precision.
LOWER_IMPROVEMENT = 1e-12
#: Nodes evaluated at most this many prunes ago are renumbered rather than evaluated afresh.
RENUMBER_DEPTH = 8
#: Corner updates get about this fraction of the work while they lower corners.
CORNER_FRACTION = 0.1
#: A corner update handles about this many (state, action, observation, state) entries at once.
CORNER_CHUNK = 2_000_000
#: Models with at most this many entries A * S^2 keep T dense (small products cost less dense).
DENSE_DYNAMICS = 250_000
#: A node keeps P(s', z | b, a) for its successors when that has at most this many entries.
CACHED_JOINT = 4096
#: T_R stops growing at about this many bytes (new beliefs then get nodes that are not kept).
MAX_TREE_BYTES = 512 * 2**20
NODE_OVERHEAD = 1500  # bytes of Python objects per node, roughly
#: Actions whose Q_U is this close (relative) to the largest count as tied for a trial's action choice.
TIE_TOLERANCE = 1e-9
#: The smallest share of the time for policy trials, and its decay while they close the gap at b0 more
#: slowly than SAMPLE's trials (then the upper bound is the one that needs the work).
MIN_POLICY_SHARE = 0.05
#: Deterministic mode: a prune comparing k (alpha vector, belief) pairs costs this many backups per pair.
PRUNE_WORK_PER_PAIR = 2e-5
POLICY_SHARE_DECAY = 0.8
#: Selective deepening goes on past a closed belief (a better value predicted) until its gap is this
#: fraction of the trial threshold (APPL's limit).
DEEPEN_FLOOR = 0.5
#: Beliefs with the same support whose logarithms agree to this many decimals share one tree node (a
#: relative rounding: an absolute one would merge b(s) = 1e-14 with 1e-15, and a trial towards a face of
#: the simplex would then loop on one node).
BELIEF_LOG_DECIMALS = 9


def single_threaded_blas() -> contextlib.AbstractContextManager[object]:
    """Limit BLAS to one thread while solving: the trial's products are small, and a multithreaded BLAS
    spins on them (hundreds of times slower on a loaded machine). A no-op without ``threadpoolctl``."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - threadpoolctl is a declared dependency
        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


def _tie_cut(best: float) -> float:
    """Values at least this count as tied with the largest, ``best`` (TIE_TOLERANCE, relative)."""
    return best - TIE_TOLERANCE * max(1.0, abs(best))


def _upper_choice(q_upper: list[float], q_lower: list[float]) -> int:
    """argmax_a Q_U(b, a), ties (as where U is still flat) broken by Q_L (the first of equals)."""
    cut = _tie_cut(max(q_upper))
    return max((a for a, value in enumerate(q_upper) if value >= cut), key=q_lower.__getitem__)


def _belief_key(belief: np.ndarray) -> bytes:
    support = belief > 0.0
    return support.tobytes() + (np.round(np.log(belief[support]), BELIEF_LOG_DECIMALS) + 0.0).tobytes()


class _Dynamics:
    """The pieces of T, O and R that the trial and the backups need, laid out for vectorized use.

    Successors are indexed by the flat pair index ``a * Z + z``.
    """

    def __init__(self, model: TabularPOMDP) -> None:
        self.n_actions, self.n_states, self.n_obs = model.n_actions, model.n_states, model.n_observations
        self.discount = model.discount
        self.rewards = model.rewards  # (A, S)
        self.obs = model.observation_probs  # (A, S', Z)
        self.obs_t = np.ascontiguousarray(np.transpose(model.observation_probs, (0, 2, 1)))  # (A, Z, S')
        # rows a * S + s', columns s: T(s' | s, a), so that one product predicts every action
        predictor = sp.csr_array(sp.vstack([sp.csr_array(t.T) for t in model.transitions], format="csr"))
        self.transitions: list[sp.csr_array] | np.ndarray = list(model.transitions)
        self.predictor: sp.csr_array | np.ndarray = predictor
        if self.n_actions * self.n_states**2 <= DENSE_DYNAMICS:  # dense products cost less when small
            self.transitions = np.stack([np.asarray(t.todense()) for t in model.transitions])
            self.predictor = np.asarray(predictor.todense())
        #: T_a^T for each action: ``transitions_t[a] @ b`` is P(s' | b, a)
        self.transitions_t = [sp.csr_array(t.T) if sp.issparse(t) else np.ascontiguousarray(t.T)
                              for t in self.transitions]
        # rho-POMDP reward vectors, each distinct set once with the actions that use it
        self.reward_sets: list[tuple[np.ndarray, np.ndarray]] = []
        self.set_of_action = np.full(self.n_actions, -1, dtype=np.int64)
        if model.has_belief_rewards:
            groups: dict[bytes, list[int]] = {}
            for a, extra in enumerate(model.belief_rewards or ()):
                if len(extra):
                    groups.setdefault(np.ascontiguousarray(extra).tobytes(), []).append(a)
            for actions in groups.values():
                self.set_of_action[actions] = len(self.reward_sets)
                self.reward_sets.append((np.ascontiguousarray(model.belief_rewards[actions[0]]), np.array(actions)))

    def immediate_rewards(self, belief: np.ndarray) -> np.ndarray:
        """R(b, a) for every action: ``model.immediate_rewards`` for one belief."""
        values = self.rewards @ belief
        for vectors, actions in self.reward_sets:
            values[actions] += np.max(vectors @ belief)
        return values

    def reward_vector(self, belief: np.ndarray, action: int) -> np.ndarray:
        """The linear reward of ``action`` in force at b: ``model.reward_vectors(b)[0, action]``."""
        index = self.set_of_action[action]
        if index < 0:
            return self.rewards[action]
        vectors = self.reward_sets[index][0]
        return self.rewards[action] + vectors[int(np.argmax(vectors @ belief))]

    def joint(self, belief: np.ndarray) -> np.ndarray:
        """P(s', z | b, a) for every pair (a, z) and s': shape (A * Z, S)."""
        predicted = (self.predictor @ belief).reshape(self.n_actions, 1, self.n_states)
        return (predicted * self.obs_t).reshape(self.n_actions * self.n_obs, self.n_states)

    def backproject(self, action: int, alphas: np.ndarray) -> np.ndarray:
        """sum_z sum_s' T(s'|s,a) O(z|s',a) alpha_z(s') for one alpha vector per observation (Z, S)."""
        weighted = np.einsum("tz,zt->t", self.obs[action], alphas)
        return self.transitions[action] @ weighted


@dataclass(eq=False, slots=True)
class _Node:
    """A belief of the sampled tree T_R with the possible successors tau(b, a, z) and cached bounds."""

    belief: np.ndarray
    rewards: np.ndarray  # R(b, a), (A,)
    pairs: np.ndarray  # flat indices a * Z + z of the possible successors, increasing (P,)
    pair_actions: np.ndarray  # a of each pair (P,)
    pair_probs: np.ndarray  # P(z | b, a) of each pair (P,)
    starts: np.ndarray  # the pairs of action a are starts[a]:starts[a + 1], (A + 1,)
    children: np.ndarray  # node index of each successor, -1 while it is not in the tree (P,)
    # caches, brought up to date by _Run.evaluate
    weighted_lower: np.ndarray  # max_k P(s', z | b, a) . alpha_k (P,)
    best: np.ndarray  # its argmax k (P,)
    child_upper: np.ndarray  # an upper bound on V*(tau(b, a, z)), U when last refreshed (P,)
    own_lower: float = -math.inf  # V_Gamma(b)
    own_best: int = 0  # its argmax
    own_upper: float = math.inf  # U(b)
    lower_version: int = -1
    lower_size: int = 0
    action_version: list[int] = field(default_factory=list)  # (A,)
    action_stamp: list[int] = field(default_factory=list)  # (A,)
    own_version: int = -1
    own_stamp: int = 0
    point: int = -1  # the stamp of the sawtooth point stored at b (-1: none)
    cell: tuple[int, int] = (0, 0)  # its bin for selective deepening
    q_lower: np.ndarray = field(default_factory=lambda: np.empty(0))
    q_upper: np.ndarray = field(default_factory=lambda: np.empty(0))
    joint: np.ndarray | None = None  # P(s', z | b, a) of each pair (P, S), kept for small models


#: ``relink(rows, kept)``: new links (len(rows), Z) for vectors ``rows`` (see :meth:`_LowerBound.keep_closure`).
Relink = Callable[[np.ndarray, np.ndarray], np.ndarray]
#: Relinking compares about this many (vector, observation, candidate) scores at once.
RELINK_CHUNK = 2_000_000


class _LowerBound:
    """Gamma: alpha vectors (K, S) with their actions (K,) and links (K, Z).

    Vector k is built as alpha_k = r_k + gamma sum_z M_{a,z} alpha_{links[k, z]} (a = actions[k], r_k a
    linear reward of a no larger than the true one, M_{a,z} = T_a diag(O_{a,z})): the value of the plan
    "do a, then after z continue as links[k, z]". Pruning keeps every vector a kept one links to, so
    V_Gamma <= T_pi V_Gamma for the greedy policy pi of Gamma, which therefore earns at least V_Gamma
    (Hansen 1998's policy-graph argument; pruning by winners alone can drop the vectors that promised
    the value, and the greedy policy then earns far less than V_Gamma(b0)).
    """

    def __init__(self, alphas: np.ndarray, actions: np.ndarray, n_obs: int) -> None:
        self._alphas = np.array(alphas, dtype=float)
        self._actions = np.array(actions, dtype=np.int64)
        k = self._alphas.shape[0]
        self._links = np.tile(np.arange(k)[:, None], (1, n_obs))  # blind policies continue as themselves
        self._witness = np.full_like(self._alphas, np.nan)  # the belief each was backed up at (NaN: blind)
        self.size = k
        self.version = 0  # changes when vectors are removed; appending keeps it
        #: for each recent version v, the map from its indices to those of v + 1 (-1: removed) and the
        #: kept old indices (increasing)
        self.renumbering: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    @property
    def alphas(self) -> np.ndarray:
        return self._alphas[: self.size]

    @property
    def actions(self) -> np.ndarray:
        return self._actions[: self.size]

    @property
    def links(self) -> np.ndarray:
        return self._links[: self.size]

    @property
    def witness(self) -> np.ndarray:
        return self._witness[: self.size]

    def value(self, belief: np.ndarray) -> float:
        return float(np.max(self.alphas @ belief))

    def add(self, alpha: np.ndarray, action: int, links: np.ndarray, belief: np.ndarray) -> None:
        if self.size == self._alphas.shape[0]:
            capacity = 2 * self.size
            self._alphas = np.resize(self._alphas, (capacity, self._alphas.shape[1]))
            self._actions = np.resize(self._actions, capacity)
            self._links = np.resize(self._links, (capacity, self._links.shape[1]))
            self._witness = np.resize(self._witness, (capacity, self._witness.shape[1]))
        self._alphas[self.size] = alpha
        self._actions[self.size] = action
        self._links[self.size] = links
        self._witness[self.size] = belief
        self.size += 1

    def keep_closure(self, winners: np.ndarray, relink: Relink | None = None) -> None:
        """Keep ``winners`` and every vector they link to, directly or through others.

        ``relink(rows, kept)`` may first give vectors ``rows`` new links into ``kept`` (the vectors kept
        so far, a mask) wherever the plan through the new links is worth at least the vector at every
        state; only the links it leaves outside ``kept`` are then kept as well.
        """
        kept = np.zeros(self.size, dtype=bool)
        kept[winners] = True
        frontier = kept.copy()
        links = self._links[: self.size]  # a view: relinking writes through
        while frontier.any():
            if relink is not None:
                rows = np.flatnonzero(frontier & ~np.all(kept[links], axis=1))
                if rows.size:
                    links[rows] = relink(rows, kept)
            following = np.zeros_like(kept)
            following[links[frontier].ravel()] = True
            frontier = following & ~kept
            kept |= following
        if kept.all():
            return
        indices = np.flatnonzero(kept)
        mapping = np.full(self.size, -1, dtype=np.int64)
        mapping[indices] = np.arange(indices.size)
        m = indices.size
        self._alphas[:m] = self._alphas[indices]
        self._actions[:m] = self._actions[indices]
        self._links[:m] = mapping[self._links[indices]]
        self._witness[:m] = self._witness[indices]
        self.size = m
        self.renumbering[self.version] = (mapping, indices)
        self.renumbering.pop(self.version - RENUMBER_DEPTH, None)
        self.version += 1

    def policy(self) -> AlphaVectorPolicy:
        return AlphaVectorPolicy(self.alphas.copy(), self.actions.copy())


class _ValuePredictor:
    """SARSOP's binning: predict V*(b) from the initial upper bound and the entropy of b."""

    def __init__(self, low: float, high: float, n_states: int, bins: int) -> None:
        self.low, self.width = low, max(high - low, 1e-12)
        self.max_entropy = max(math.log(n_states), 1e-12)
        self.bins = bins
        self.sums = np.zeros((bins, bins))
        self.counts = np.zeros((bins, bins))

    def cell(self, initial_upper: float, belief: np.ndarray) -> tuple[int, int]:
        """The bin of a belief with this initial upper bound (a node keeps its own)."""
        p = belief[belief > 0]
        entropy = float(-(p * np.log(p)).sum())
        last = self.bins - 1
        i = min(last, max(0, int((initial_upper - self.low) / self.width * self.bins)))
        j = min(last, max(0, int(entropy / self.max_entropy * self.bins)))
        return i, j

    def predict(self, cell: tuple[int, int]) -> float:
        i, j = cell
        return self.sums[i, j] / self.counts[i, j] if self.counts[i, j] else -math.inf

    def learn(self, cell: tuple[int, int], value: float) -> None:
        i, j = cell
        self.sums[i, j] += value
        self.counts[i, j] += 1


@dataclass
class SARSOPSolver:
    """SARSOP with HSVI2 trial heuristics; the precision (target gap on V(b0)) comes from the budget.

    kappa: each trial aims to shrink the gap at b0 to ``kappa`` times its current value.
    max_depth: the deepest a trial goes.
    selective_deepening: use SARSOP's learnt value prediction to deepen beyond the HSVI2 rule.
    prune_fraction: spend about this fraction of the time pruning alpha vectors (and upper points).
    report_interval: seconds between progress reports (one per trial at most).
    policy_fraction: the share of the time for policy trials while they raise L(b0) (0: none).
    seed: seeds the observations drawn in policy trials.
    deterministic: schedule policy trials and pruning by work done (backups, pruning size) instead of
        seconds, so that a run with ``Budget.max_iterations`` gives the same result every time (and
        on every machine); shares are then of backups, not of time.
    """

    kappa: float = 0.5
    max_depth: int = 250
    selective_deepening: bool = True
    bins: int = 8
    prune_fraction: float = 0.1
    report_interval: float = 0.1
    policy_fraction: float = 0.5
    seed: int = 0
    deterministic: bool = False
    name: str = field(default="sarsop", init=False)

    def __post_init__(self) -> None:
        check_trial_options("sarsop", self.kappa, self.max_depth, self.prune_fraction, self.policy_fraction)

    # ------------------------------------------------------------------ Algorithm 1
    def solve(self, model: TabularPOMDP, budget: Budget = Budget(),
              progress: ProgressCallback | None = None) -> SolverResult:
        """Run trials until the gap at b0 is below ``budget.precision`` or the budget ends."""
        require_discounted(model, "SARSOP")
        with single_threaded_blas():
            return self._solve(model, budget, progress)

    def _solve(self, model: TabularPOMDP, budget: Budget, progress: ProgressCallback | None) -> SolverResult:
        clock = AnytimeClock(budget)
        run = _Run(self, model, clock)
        b0 = model.initial_belief
        lower, upper = run.lower_value(b0), run.upper.value(b0)
        converged = False
        last_report = -math.inf
        try:
            clock.report(lower, upper, run.lower.size, progress)
            last_report = clock.elapsed
            for _ in clock.iterations():
                if clock.converged(lower, upper):
                    converged = True
                    break
                started = run.work()
                path = run.sample(lower, upper)
                for node, threshold in reversed(path[:-1]):  # the last node was just backed up
                    run.backup(node, threshold=threshold)
                run.trial_seconds += run.work() - started
                trial_gain = (upper - lower) - (min(upper, run.root_upper()) - run.lower_value(b0))
                run.policy_trials(lower, upper, run.work() - started, trial_gain)
                run.maybe_prune()
                run.maybe_backup_corners()
                lower, upper = run.lower_value(b0), min(upper, run.root_upper())
                if clock.elapsed - last_report >= self.report_interval:
                    clock.report(lower, upper, run.lower.size, progress)
                    last_report = clock.elapsed
            converged = converged or clock.converged(lower, upper)
        except KeyboardInterrupt:
            clock.interrupted = True
        with contextlib.suppress(KeyboardInterrupt):
            run.prune_lower()  # as APPL does at the end: the policy keeps only what T_R's beliefs use
        policy = run.lower.policy()
        # U(b0) can rise a little when sawtooth points are pruned; every value it took was an upper bound
        lower, upper = policy.value(b0), min(upper, run.upper.value(b0))
        converged = clock.converged(lower, upper)
        if not clock.history or clock.history[-1].lower != lower or clock.history[-1].upper != upper:
            try:
                clock.report(lower, upper, len(policy), progress)
            except KeyboardInterrupt:
                clock.interrupted = True
        return SolverResult(
            self.name, policy, lower, upper, clock.elapsed, clock.iteration, converged,
            interrupted=clock.interrupted, history=clock.history,
            stats={"alphas": float(len(policy)), "upper_points": float(run.upper.n_points),
                   "backups": float(run.backups), "tree_beliefs": float(len(run.nodes)),
                   "trials": float(clock.iteration), "trial_seconds": run.trial_seconds,
                   "policy_trials": float(run.policy_count), "policy_seconds": run.policy_seconds,
                   "prune_seconds": run.prune_seconds, "corner_updates": float(run.corner_updates),
                   "corner_seconds": run.corner_seconds, "max_trial_depth": float(run.max_trial_depth)},
        )


class _Run:
    """The state of one solve: Gamma, U, the sampled tree T_R and the bookkeeping of the time shares."""

    def __init__(self, config: SARSOPSolver, model: TabularPOMDP, clock: AnytimeClock) -> None:
        self.config = config
        self.model = model
        self.clock = clock
        self.dyn = _Dynamics(model)
        blind = blind_policy(model)
        self.lower = _LowerBound(blind.alphas, blind.actions, model.n_observations)
        self.upper = SawtoothUpperBound.from_fib(model)
        self.initial_corners = self.upper.corners.copy()
        self.predictor = _ValuePredictor(float(blind.alphas.min()), float(self.initial_corners.max()),
                                         model.n_states, config.bins)
        self.rng = np.random.default_rng(config.seed)
        self.nodes: list[_Node] = []
        self._index: dict[bytes, int] = {}
        self._beliefs = np.zeros((256, model.n_states))  # the beliefs of self.nodes, for pruning
        self._tree_bytes = 0
        self.root = self._add(self._new_node(model.initial_belief), _belief_key(model.initial_belief))
        self.backups = 0
        self.max_trial_depth = 0
        self.trial_seconds = 0.0
        self.policy_seconds = 0.0
        self.policy_count = 0
        self.policy_share = config.policy_fraction
        self._policy_credit = 0.0
        self.prune_seconds = 0.0
        self.corner_seconds = 0.0
        self.corner_updates = 0
        self._corner_wait = 0.0
        self._corner_due = self.work()
        self._corner_rows: sp.csr_array | None = None
        self._last_prune_cost = 0.0
        self._last_prune_end = self.work()

    def work(self) -> float:
        """The clock that schedules trials and pruning: seconds, or backups when deterministic."""
        return float(self.backups) if self.config.deterministic else time.perf_counter()

    # ------------------------------------------------------------------ the tree
    def _new_node(self, belief: np.ndarray) -> _Node:
        joint = self.dyn.joint(belief)
        flat_probs = joint.sum(axis=1)
        pairs = np.flatnonzero(flat_probs > IMPOSSIBLE_BELOW)
        pair_actions = pairs // self.dyn.n_obs
        # R(b, a): linear, or for a rho-POMDP the belief-dependent reward (Araya-Lopez et al. 2010)
        rewards = self.dyn.immediate_rewards(belief)
        n = pairs.size
        return _Node(belief=np.array(belief, dtype=float), rewards=rewards, pairs=pairs, pair_actions=pair_actions,
                     pair_probs=flat_probs[pairs],
                     starts=np.searchsorted(pair_actions, np.arange(self.dyn.n_actions + 1)),
                     children=np.full(n, -1, dtype=np.int64), weighted_lower=np.full(n, -np.inf),
                     best=np.zeros(n, dtype=np.int64),
                     child_upper=joint[pairs] @ self.upper.corners / flat_probs[pairs],  # U <= corners
                     action_version=[-1] * self.dyn.n_actions, action_stamp=[0] * self.dyn.n_actions,
                     joint=joint[pairs] if n * self.dyn.n_states <= CACHED_JOINT else None,
                     cell=self.predictor.cell(float(self.initial_corners @ belief), belief))

    def _add(self, node: _Node, key: bytes) -> int:
        if len(self.nodes) == self._beliefs.shape[0]:
            grown = np.zeros((2 * len(self.nodes), self._beliefs.shape[1]))
            grown[: len(self.nodes)] = self._beliefs
            self._beliefs = grown
        self._beliefs[len(self.nodes)] = node.belief
        self.nodes.append(node)
        self._index[key] = len(self.nodes) - 1
        # the belief twice (the node's and the row here), seven arrays over the pairs, six over the actions
        self._tree_bytes += 8 * (2 * node.belief.size + 7 * node.pairs.size + 6 * self.dyn.n_actions) + NODE_OVERHEAD
        self._tree_bytes += 0 if node.joint is None else node.joint.nbytes
        return len(self.nodes) - 1

    def child(self, node: _Node, pair: int) -> _Node:
        """The node of the successor ``pair`` (a row of ``node.pairs``), added to T_R if new and the tree
        is below ``MAX_TREE_BYTES``; beyond that a new belief gets a node of its own that is not kept."""
        index = node.children[pair]
        if index < 0:
            joint = self.joint(node)[pair]
            belief = joint / joint.sum()
            key = _belief_key(belief)
            index = self._index.get(key, -1)
            if index < 0:
                fresh = self._new_node(belief)
                if self._tree_bytes >= MAX_TREE_BYTES:
                    return fresh
                index = self._add(fresh, key)
            node.children[pair] = index
        return self.nodes[index]

    def joint(self, node: _Node) -> np.ndarray:
        """P(s', z | b, a) for each successor pair of the node (P, S): kept, or recomputed."""
        return self.dyn.joint(node.belief)[node.pairs] if node.joint is None else node.joint

    # ------------------------------------------------------------------ bounds at a belief
    def lower_value(self, belief: np.ndarray) -> float:
        return self.lower.value(belief)

    def root_upper(self) -> float:
        root = self.nodes[self.root]
        return min(root.own_upper, self.upper.value(root.belief))

    def evaluate(self, node: _Node, with_upper: bool = True) -> None:
        """Q_L(b, .), V_Gamma(b) and the lower bound at every successor against the current Gamma, and
        (``with_upper``) U(b) and Q_U(b, .), exact for the maximizing action.

        Only the alpha vectors and sawtooth points added since the node's last evaluation are examined,
        unless pruning (Gamma) or a corner update (U) intervened. Q_U is refreshed lazily: an action's
        successors keep their earlier upper bounds (still valid, only looser) until the action comes
        to the top; the top action is then refreshed, until the top is a refreshed action.
        """
        self._evaluate_lower(node)
        node.q_lower = node.rewards + self.dyn.discount * np.bincount(node.pair_actions, node.weighted_lower,
                                                                      self.dyn.n_actions)
        if with_upper:
            self._evaluate_upper(node)

    def _evaluate_lower(self, node: _Node) -> None:
        """Bring the node's lower-bound caches up to date with the vectors added since its last visit."""
        lower = self.lower
        if node.lower_version != lower.version:
            self._renumber(node)
        lower_current = node.lower_version == lower.version
        first = node.lower_size if lower_current else 0
        if first >= lower.size:
            return
        new = lower.alphas[first:]
        scores = self.joint(node) @ new.T  # (P, K'): P(z|b,a) * (alpha_k . tau(b,a,z))
        new_best = scores.argmax(axis=1)
        new_value = scores.max(axis=1)
        own_scores = new @ node.belief
        own_best = int(own_scores.argmax())
        if lower_current:
            better = new_value > node.weighted_lower
            node.weighted_lower = np.where(better, new_value, node.weighted_lower)
            node.best = np.where(better, new_best + first, node.best)
            if own_scores[own_best] > node.own_lower:
                node.own_lower, node.own_best = float(own_scores[own_best]), own_best + first
        else:
            node.weighted_lower, node.best = new_value, new_best
            node.own_lower, node.own_best = float(own_scores[own_best]), own_best
        node.lower_version, node.lower_size = lower.version, lower.size

    def _evaluate_upper(self, node: _Node) -> None:
        """Q_U(b, .) and U(b), refreshing the top (and tied) stale actions until the top is current.

        The actions are few: their bookkeeping is plain Python (cheaper than numpy calls on tiny arrays).
        """
        upper, gamma, n_a = self.upper, self.dyn.discount, self.dyn.n_actions
        version, stamp = upper.version, upper.stamp
        fresh = [v == version and s == stamp for v, s in zip(node.action_version, node.action_stamp, strict=True)]
        own_fresh = node.own_version == version and node.own_stamp == stamp
        batch = 1
        while True:
            q_upper = node.rewards + gamma * np.bincount(node.pair_actions, node.pair_probs * node.child_upper, n_a)
            values = q_upper.tolist()
            cut = _tie_cut(max(values))
            stale_top = sum(1 for a in range(n_a) if values[a] >= cut and not fresh[a])
            if not stale_top and own_fresh:
                break
            stale = sorted((a for a in range(n_a) if not fresh[a]), key=lambda a: -values[a])  # stable
            actions = stale[: max(batch, stale_top) if stale_top else 0]
            self._refresh_upper(node, actions, own=not own_fresh)
            for a in actions:
                fresh[a] = True
            own_fresh = True
            batch *= 2
        node.q_upper = q_upper

    def _renumber(self, node: _Node) -> None:
        """Carry the node's lower-bound caches across the prunes since its last evaluation, if every
        vector they point at survived; otherwise leave them stale (a full evaluation follows)."""
        best, own, size = node.best, node.own_best, node.lower_size
        for version in range(node.lower_version, self.lower.version):
            if version < 0 or version not in self.lower.renumbering:
                return
            mapping, kept = self.lower.renumbering[version]
            best, own = mapping[best], int(mapping[own])
            if own < 0 or np.any(best < 0):
                return
            size = int(np.searchsorted(kept, size))
        node.best, node.own_best, node.lower_size, node.lower_version = best, own, size, self.lower.version

    def _refresh_upper(self, node: _Node, actions: list[int], own: bool) -> None:
        """Bring U at the successors of ``actions`` (and at b itself if ``own``) up to date."""
        upper = self.upper
        version = upper.version
        stamps = [node.action_stamp[a] if node.action_version[a] == version else 0 for a in actions]
        if own:
            stamps.append(node.own_stamp if node.own_version == version else 0)
        starts = node.starts
        if len(actions) == 1:
            rows: slice | np.ndarray = slice(int(starts[actions[0]]), int(starts[actions[0] + 1]))
        else:
            rows = np.concatenate([np.arange(starts[a], starts[a + 1]) for a in sorted(actions)])
        joint, probs = self.joint(node)[rows], node.pair_probs[rows]
        count = probs.size
        queries = np.empty((count + own, self.dyn.n_states))
        np.divide(joint, probs[:, None], out=queries[:count])
        known = np.empty(count + own)
        known[:count] = node.child_upper[rows]
        if own:
            queries[count] = node.belief
            known[count] = node.own_upper
        values = upper.values_since(queries, min(stamps), known)
        node.child_upper[rows] = values[:count]
        for a in actions:
            node.action_version[a], node.action_stamp[a] = version, upper.stamp
        if own:
            node.own_upper = float(values[count])
            node.own_version, node.own_stamp = version, upper.stamp

    def own_upper(self, node: _Node) -> float:
        """U(b) at the node, brought up to date."""
        upper = self.upper
        if node.own_version != upper.version or node.own_stamp != upper.stamp:
            stamp = node.own_stamp if node.own_version == upper.version else 0
            node.own_upper = float(upper.values_since(node.belief[None, :], stamp, np.array([node.own_upper]))[0])
            node.own_version, node.own_stamp = upper.version, upper.stamp
        return node.own_upper

    # ------------------------------------------------------------------ Algorithm 2: SAMPLE
    def sample(self, root_lower: float, root_upper: float) -> list[tuple[_Node, float]]:
        """One trial from b0, backing up each belief as it is reached; returns the path of nodes, root
        first, each with its trial threshold epsilon gamma^-t."""
        config, gamma = self.config, self.dyn.discount
        precision = self.clock.budget.precision
        epsilon = max(precision, config.kappa * (root_upper - root_lower))
        target_lower = root_lower
        target_upper = root_lower + epsilon
        node = self.nodes[self.root]
        path: list[tuple[_Node, float]] = []
        for t in range(config.max_depth + 1):
            threshold = epsilon * gamma ** (-t)
            self.backup(node, threshold=threshold)  # on the way down too, as APPL does: b's choice is current
            path.append((node, threshold))
            lower = node.own_lower  # V_Gamma(b): a rise too small to keep (lower_step) closes nothing
            q_upper = node.q_upper.tolist()
            upper = min(node.own_upper, max(q_upper))
            closed = upper - lower <= threshold  # HSVI2: the excess uncertainty at b is closed
            if closed and (not config.selective_deepening or upper - lower <= DEEPEN_FLOOR * threshold):
                break
            predicted = self.predictor.predict(node.cell) if config.selective_deepening else lower
            if predicted <= target_lower and (closed or (t > 0 and upper <= target_upper)):
                break  # SARSOP: no better value is predicted, and b is closed or both targets are met
            if t == config.max_depth or self.clock.out_of_time():
                break
            a = _upper_choice(q_upper, node.q_lower.tolist())
            rows = slice(node.starts[a], node.starts[a + 1])
            probs = node.pair_probs[rows]
            child_lower = node.weighted_lower[rows] / probs
            child_upper = node.child_upper[rows]
            excess = probs * (child_upper - child_lower - threshold / gamma)
            z = int(excess.argmax())
            p = probs[z]
            q_lower_a = float(node.q_lower[a])
            lower_goal = max(target_lower, q_lower_a)
            upper_goal = max(target_upper, q_lower_a)
            others = np.ones(probs.size, dtype=bool)
            others[z] = False
            target_lower = ((lower_goal - node.rewards[a]) / gamma - probs[others] @ child_lower[others]) / p
            target_upper = ((upper_goal - node.rewards[a]) / gamma - probs[others] @ child_upper[others]) / p
            node = self.child(node, node.starts[a] + z)
        self.max_trial_depth = max(self.max_trial_depth, len(path) - 1)
        return path

    def policy_trials(self, root_lower: float, root_upper: float, trial_seconds: float, trial_gain: float) -> None:
        """Policy trials for a share of the time: ``share / (1 - share)`` times the last trial's seconds.

        The share is ``policy_fraction`` while these trials close the gap at b0 (raise L(b0)) at least as
        fast per second as the last SAMPLE trial did (it closed ``trial_gain`` in ``trial_seconds``), and
        decays towards ``MIN_POLICY_SHARE`` while they do not (the lower bound is then closed, or the
        upper bound is the one that needs the work).
        """
        share = self.policy_share
        if share <= 0.0:
            return
        self._policy_credit += trial_seconds * share / (1.0 - share)
        root = self.nodes[self.root]
        before, start = root.own_lower, self.work()
        while self._policy_credit > 0.0 and not self.clock.out_of_time():
            started = self.work()
            for node, threshold in reversed(self.lower_trial(root_lower, root_upper)):
                self.backup(node, with_upper=False, threshold=threshold)
            spent = self.work() - started
            self._policy_credit -= spent
            self.policy_seconds += spent
            self.policy_count += 1
        self.evaluate(root, with_upper=False)
        gain, spent = root.own_lower - before, self.work() - start
        if gain > 0.0 and gain * trial_seconds >= trial_gain * spent:
            self.policy_share = self.config.policy_fraction
        else:
            self.policy_share = max(min(MIN_POLICY_SHARE, self.config.policy_fraction), POLICY_SHARE_DECAY * share)

    def lower_trial(self, root_lower: float, root_upper: float) -> list[tuple[_Node, float]]:
        """Follow the lower bound's greedy action, observations drawn at random, to a closed belief; the
        path as :meth:`sample` returns it."""
        gamma = self.dyn.discount
        epsilon = max(self.clock.budget.precision, self.config.kappa * (root_upper - root_lower))
        node = self.nodes[self.root]
        path: list[tuple[_Node, float]] = []
        for t in range(self.config.max_depth + 1):
            self.evaluate(node, with_upper=False)
            threshold = epsilon * gamma ** (-t)
            path.append((node, threshold))
            if self.own_upper(node) - node.own_lower <= threshold or t == self.config.max_depth:
                break
            a = int(np.argmax(node.q_lower))
            rows = slice(node.starts[a], node.starts[a + 1])
            probs = node.pair_probs[rows]
            z = int(self.rng.choice(probs.size, p=probs / probs.sum()))
            node = self.child(node, node.starts[a] + z)
        return path

    # ------------------------------------------------------------------ BACKUP
    def lower_step(self, value: float) -> float:
        """The least rise of the lower bound at a belief that earns a new alpha vector."""
        return max(LOWER_STEP * self.clock.budget.precision * (1.0 - self.dyn.discount),
                   LOWER_IMPROVEMENT * max(1.0, abs(value)))

    def backup(self, node: _Node, with_upper: bool = True, threshold: float = 0.0) -> None:
        """Point backup of Gamma at b (Pineau et al. 2003) and one-step lookahead of U at b.

        The new alpha vector is kept when it raises V_Gamma(b) by more than :meth:`lower_step`, or when
        it closes b for the trial (U(b) - L(b) <= ``threshold``, its trial threshold): trials stop on the
        kept lower bound, so a rise that closes b must be kept, however small.
        """
        self.evaluate(node, with_upper)
        belief = node.belief
        a = int(node.q_lower.argmax())
        current = node.own_lower
        q_lower = float(node.q_lower[a])
        upper = min(node.own_upper, float(node.q_upper.max())) if with_upper else node.own_upper
        closes = upper - q_lower <= threshold < upper - current
        if q_lower > current + self.lower_step(current) or (closes and q_lower > current):
            reward = self.dyn.reward_vector(belief, a)
            # one alpha vector per observation: the best at the successor, any (the first) where impossible
            chosen = np.zeros(self.dyn.n_obs, dtype=np.int64)
            rows = slice(node.starts[a], node.starts[a + 1])
            chosen[node.pairs[rows] - a * self.dyn.n_obs] = node.best[rows]
            alpha = reward + self.dyn.discount * self.dyn.backproject(a, self.lower.alphas[chosen])
            self.lower.add(alpha, a, chosen, belief)
            node.own_lower, node.own_best = q_lower, self.lower.size - 1
        if with_upper:
            q_upper = float(node.q_upper.max())
            if q_upper < node.own_upper:
                stamp = self.upper.stamp
                self.upper.update(belief, q_upper, current=node.own_upper, replaces=node.point)
                if self.upper.stamp > stamp:
                    node.point = stamp
                node.own_upper = q_upper
        if self.config.selective_deepening:
            self.predictor.learn(node.cell, max(current, q_lower))
        self.backups += 1

    # ------------------------------------------------------------------ PRUNE
    def maybe_prune(self) -> None:
        """Prune when the work since the last prune is large against the cost of the last one."""
        now = self.work()
        if (now - self._last_prune_end) * self.config.prune_fraction < self._last_prune_cost:
            return
        if self.lower.size < 2 * self.model.n_actions and self.upper.added_since_prune < 16:
            return
        if not self.config.deterministic and self.clock.budget.time_s - self.clock.elapsed < self._last_prune_cost:
            return  # it would overrun the budget, and the pruned sets would not be used
        start, started_at = now, time.perf_counter()
        size = self.lower.size * len(self.nodes)
        self.prune()
        self.prune_seconds += time.perf_counter() - started_at
        # deterministic work: one unit per backup, and a prune costs in proportion to what it compares
        end = self.work() + (size * PRUNE_WORK_PER_PAIR if self.config.deterministic else 0.0)
        self._last_prune_cost = end - start
        self._last_prune_end = end

    def prune(self) -> None:
        """Drop alpha vectors that are maximal at no belief of T_R (b0 is one) and that no kept vector
        continues with, then sawtooth points that the others imply."""
        self.prune_lower()
        self.upper.prune()

    def maybe_backup_corners(self) -> None:
        """Corner updates for about ``CORNER_FRACTION`` of the work, half as often after each one that
        lowers no corner."""
        if self.work() < self._corner_due:
            return
        version, started = self.upper.version, time.perf_counter()
        self.backup_corners()
        cost = float(self.dyn.n_states) if self.config.deterministic else time.perf_counter() - started
        self.corner_seconds += time.perf_counter() - started
        self.corner_updates += 1
        wait = cost / CORNER_FRACTION
        self._corner_wait = wait if self.upper.version != version else max(wait, 2.0 * self._corner_wait)
        self._corner_due = self.work() + self._corner_wait

    def backup_corners(self) -> None:
        """HSVI2's corner update: U(e_s) <- max_a [R(s, a) + gamma sum_z P(z | s, a) U(tau(e_s, a, z))]
        at every corner belief e_s (the sawtooth then interpolates towards tighter corners).

        Sparse in T: a successor tau(e_s, a, z) with one state is a corner, valued by its corner; only
        successors spread over several states are evaluated on the sawtooth. Stops between chunks when
        the time is up (the corners done so far are lowered; each new value is a Bellman backup of U).
        """
        n_s, n_z = self.dyn.n_states, self.dyn.n_obs
        if self._corner_rows is None:  # rows s, columns a * S + s': T(s' | s, a)
            self._corner_rows = sp.csr_array(sp.hstack([sp.csr_array(t) for t in self.model.transitions]))
        values = np.full(n_s, np.inf)
        step = max(1, CORNER_CHUNK // max(1, n_z * self._corner_rows.nnz // n_s))
        for start in range(0, n_s, step):
            states = np.arange(start, min(n_s, start + step))
            values[states] = self._corner_backups(states)
            if self.clock.out_of_time():
                break
        self.upper.lower_corners(values)

    def _corner_backups(self, states: np.ndarray) -> np.ndarray:
        """max_a Q_U(e_s, a) for each corner s in ``states``, from the sparse T rows of those states."""
        dyn, n_s, n_a, n_z = self.dyn, self.dyn.n_states, self.dyn.n_actions, self.dyn.n_obs
        rows = self._corner_rows[states].tocoo()
        i, a, successor = rows.row, rows.col // n_s, rows.col % n_s
        weight = rows.data[:, None] * dyn.obs[a, successor]  # (entries, Z): P(s', z | s, a)
        entry, z = np.nonzero(weight > 0.0)
        w = weight[entry, z]
        group = (i[entry] * n_a + a[entry]) * n_z + z  # one successor belief per (s, a, z)
        n_groups = states.size * n_a * n_z
        probs = np.bincount(group, w, n_groups)
        support = np.bincount(group, minlength=n_groups)
        future = np.zeros(n_groups)
        single = support == 1
        at_single = single[group]
        future[group[at_single]] = self.upper.corners[successor[entry[at_single]]]
        spread = np.flatnonzero(support > 1)
        position = np.full(n_groups, -1)
        position[spread] = np.arange(spread.size)
        keep = np.flatnonzero(~at_single)  # entries of spread successors, ordered by state s
        batch = max(1, CORNER_CHUNK // n_s)  # dense queries at once
        for first in range(0, spread.size, batch):
            rows_here = spread[first:first + batch]
            mine = keep[(position[group[keep]] >= first) & (position[group[keep]] < first + rows_here.size)]
            queries = np.zeros((rows_here.size, n_s))
            queries[position[group[mine]] - first, successor[entry[mine]]] = w[mine]  # (group, s') pairs are unique
            future[rows_here] = self.upper.values(queries / probs[rows_here, None])
        expected = (probs * future).reshape(states.size, n_a, n_z).sum(axis=2)  # (m, A)
        q = self.model.reward_upper[:, states].T + dyn.discount * expected
        return q.max(axis=1)

    def prune_lower(self) -> None:
        """Keep the alpha vectors maximal at some belief of T_R and their (relinked) link closure."""
        beliefs = self._beliefs[: len(self.nodes)]
        alphas = self.lower.alphas
        winners = np.zeros(self.lower.size, dtype=bool)
        step = max(1, 2_000_000 // max(1, self.lower.size))
        for start in range(0, beliefs.shape[0], step):
            winners[np.argmax(beliefs[start:start + step] @ alphas.T, axis=1)] = True
        self.lower.keep_closure(np.flatnonzero(winners), self.relink)

    def relink(self, rows: np.ndarray, kept: np.ndarray) -> np.ndarray:
        """New links for the vectors ``rows`` (a :data:`Relink`): after each observation z whose vector is
        not ``kept``, the kept vector best at tau(b_k, a_k, z) (b_k the belief vector k was backed up
        at), provided the plan "a_k, then the new links" is worth at least alpha_k at every state:
        alpha_k <= r_k + gamma sum_z M_{a,z} alpha_{new z} keeps V_Gamma <= T_pi V_Gamma. Vectors for
        which that fails keep their links."""
        lower, dyn = self.lower, self.dyn
        links = lower.links[rows].copy()
        candidates = np.flatnonzero(kept)
        candidate_t = np.ascontiguousarray(lower.alphas[candidates].T)  # (S, C)
        actions, witness = lower.actions[rows], lower.witness[rows]
        step = max(1, RELINK_CHUNK // max(1, dyn.n_obs * candidates.size))
        for a in np.unique(actions):
            for start in range(0, rows.size, step):
                chunk = np.flatnonzero(actions[start:start + step] == a) + start
                chunk = chunk[np.isfinite(witness[chunk, 0])]  # blind vectors continue as themselves
                if chunk.size:
                    links[chunk] = self._relinked(int(a), witness[chunk], links[chunk], rows[chunk], kept,
                                                  candidates, candidate_t)
        return links

    def _relinked(self, a: int, beliefs: np.ndarray, links: np.ndarray, rows: np.ndarray, kept: np.ndarray,
                  candidates: np.ndarray, candidate_t: np.ndarray) -> np.ndarray:
        """:meth:`relink` for vectors ``rows`` of one action ``a`` backed up at ``beliefs`` (n, S)."""
        dyn, lower = self.dyn, self.lower
        predicted = (dyn.transitions_t[a] @ beliefs.T).T  # (n, S): P(s' | b, a)
        successors = predicted[:, None, :] * dyn.obs_t[a][None]  # (n, Z, S): P(s', z | b, a)
        best = candidates[np.argmax(successors @ candidate_t, axis=2)]  # (n, Z)
        new = np.where(kept[links], links, best)
        if dyn.set_of_action[a] < 0:
            rewards = np.broadcast_to(dyn.rewards[a], beliefs.shape)
        else:
            rewards = np.stack([dyn.reward_vector(b, a) for b in beliefs])
        weighted = np.einsum("tz,nzt->nt", dyn.obs[a], lower.alphas[new])  # sum_z O(z|s',a) alpha_z(s')
        plan = rewards + dyn.discount * (dyn.transitions[a] @ weighted.T).T
        alphas = lower.alphas[rows]
        tolerance = 1e-12 * np.maximum(1.0, np.abs(alphas).max(axis=1, keepdims=True))
        worth = np.all(plan >= alphas - tolerance, axis=1)
        return np.where(worth[:, None], new, links)
