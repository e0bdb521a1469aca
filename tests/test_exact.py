"""Exact value iteration (incremental pruning): exact finite-horizon values, Tiger's optimum, certified
brackets, Lark's filter, and the anytime contract."""

from __future__ import annotations

import csv
import itertools
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

from armsearch.pomdp.errors import ArmsearchError, ModelError
from armsearch.pomdp.model import TabularPOMDP
from armsearch.pomdp.problems import tiger
from armsearch.solvers import make_solver
from armsearch.solvers.base import Budget, Progress
from armsearch.solvers.exact import ExactValueIteration, cross_sum, dominate, purge, reachable_beliefs
from armsearch.solvers.qmdp_fib_blind import fib_values

# APPL SARSOP's converged bracket of V*(b0) for Tiger at discount 0.95 (REFERENCE.tsv).
TIGER_LB, TIGER_UB = 19.3711, 19.3721


# ---------------------------------------------------------------------- test-only references
def brute_force_values(model: TabularPOMDP, beliefs: np.ndarray, horizon: int) -> np.ndarray:
    """V_h(b) = max_a [r(b, a) + gamma sum_z P(z|b,a) V_{h-1}(b'_{a,z})], V_0 = 0, by enumerating the
    whole belief tree (one recursion level per step, every belief of a level at once). r(b, a) is
    R_a . b, plus max_v B_{a,v} . b for a rho-POMDP (``model.immediate_rewards``)."""
    beliefs = np.atleast_2d(beliefs)
    n, n_s = beliefs.shape
    if horizon == 0:
        return np.zeros(n)
    n_a, n_z = model.n_actions, model.n_observations
    joint = np.einsum("ns,azst->aznt", beliefs, model.successor_dense)  # P(z, s' | b, a)
    probability = joint.sum(axis=3)  # (A, Z, n)
    safe = np.where(probability > 0, probability, 1.0)[..., None]
    children = np.where(probability[..., None] > 0, joint / safe, 1.0 / n_s)
    future = brute_force_values(model, children.reshape(-1, n_s), horizon - 1).reshape(n_a, n_z, n)
    q = model.immediate_rewards(beliefs) + model.discount * (probability * future).sum(axis=1).T  # (n, A)
    return q.max(axis=1)


def dual_dominance(phi: np.ndarray, others: np.ndarray) -> float:
    """min over lambda in the simplex of max_s (phi - lambda @ others)(s): the other side of Lark's LP,
    solved independently of the solver (variables lambda (K,) and t)."""
    k, n_s = others.shape
    objective = np.append(np.zeros(k), 1.0)
    a_ub = np.hstack([-others.T, -np.ones((n_s, 1))])  # phi - lambda @ others <= t
    result = linprog(objective, A_ub=a_ub, b_ub=-phi, A_eq=np.append(np.ones(k), 0.0)[None, :], b_eq=[1.0],
                     bounds=[(0, None)] * k + [(None, None)], method="highs")
    assert result.status == 0
    return float(result.fun)


def simplex_grid(n_states: int, steps: int) -> np.ndarray:
    points = [c for c in itertools.product(range(steps + 1), repeat=n_states) if sum(c) == steps]
    return np.array(points, dtype=float) / steps


@st.composite
def small_models(draw: st.DrawFn, discounts: tuple[float, ...] = (0.5, 0.9, 1.0)) -> TabularPOMDP:
    """Random models with 3 states, 2 actions and 2 observations, some probabilities zero."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))

    def stochastic(shape: tuple[int, ...]) -> np.ndarray:
        values = rng.random(shape) * (rng.random(shape) > 0.3)
        values[..., 0] += values.sum(axis=-1) == 0
        return values / values.sum(axis=-1, keepdims=True)

    return TabularPOMDP.from_arrays(3, 2, 2, stochastic((2, 3, 3)), stochastic((2, 3, 2)),
                                    rng.normal(0, 5, (2, 3)).round(2), draw(st.sampled_from(discounts)),
                                    stochastic((3,)), name="random-3x2x2")


def listen_only_model(discount: float = 1.0) -> TabularPOMDP:
    """Tiger with discount 1 (a finite-horizon problem), written out with from_arrays."""
    hear = np.array([[0.85, 0.15], [0.15, 0.85]])
    uniform = np.full((2, 2), 0.5)
    return TabularPOMDP.from_arrays(
        ["left", "right"], ["listen", "open-left", "open-right"], ["hear-left", "hear-right"],
        np.stack([np.eye(2), uniform, uniform]), np.stack([hear, uniform, uniform]),
        np.array([[-1.0, -1.0], [-100.0, 10.0], [10.0, -100.0]]), discount, name="tiger-undiscounted")


# ---------------------------------------------------------------------- finite horizon: exact values
@pytest.mark.parametrize("horizon", [1, 2, 3, 4, 5])
def test_tiger_finite_horizon_equals_the_belief_tree(horizon: int) -> None:
    model = tiger()
    beliefs = np.array([[0.5, 0.5], [1.0, 0.0], [0.0, 1.0], [0.85, 0.15], [0.3, 0.7], [0.97, 0.03],
                        [0.6, 0.4]])
    result = ExactValueIteration(horizon=horizon).solve(model, Budget(time_s=30))
    expected = brute_force_values(model, beliefs, horizon)
    assert result.converged and not result.interrupted and result.iterations == horizon
    np.testing.assert_allclose(result.policy.values(beliefs), expected, atol=1e-9)
    assert result.lower == pytest.approx(expected[0], abs=1e-9)
    assert result.lower <= expected[0] + 1e-9 <= result.upper + 2e-9
    assert result.gap <= 1e-6
    # The tagged action is optimal for the first step: its Q-value attains V_h at b.
    for b in beliefs:
        a = result.policy.action(b)
        nxt = np.einsum("s,zst->zt", b, model.successor_dense[a])
        p = nxt.sum(axis=1)
        children = np.where(p[:, None] > 0, nxt / np.where(p > 0, p, 1)[:, None], 0.5)
        q = b @ model.rewards[a] + model.discount * p @ brute_force_values(model, children, horizon - 1)
        assert q == pytest.approx(brute_force_values(model, b, horizon)[0], abs=1e-9)


def exhaustive_backup(model: TabularPOMDP, alphas: np.ndarray) -> np.ndarray:
    """Every vector R_a + gamma sum_z g_{a,z}^{k_z} for every action and every choice (k_z), unpruned."""
    g = np.einsum("azst,kt->azks", model.successor_dense, alphas)
    out = []
    for a in range(model.n_actions):
        for choice in itertools.product(range(alphas.shape[0]), repeat=model.n_observations):
            out.append(model.rewards[a] + model.discount * sum(g[a, z, k] for z, k in enumerate(choice)))
    return np.array(out)


def parsimonious(vectors: np.ndarray) -> np.ndarray:
    """The vectors that the others do not dominate (dual LP), duplicates merged, rows sorted."""
    vectors = np.unique(vectors.round(10), axis=0)
    keep = [i for i in range(len(vectors))
            if len(vectors) == 1 or dual_dominance(vectors[i], np.delete(vectors, i, axis=0)) > 1e-9]
    return vectors[keep]


def test_incremental_pruning_equals_exhaustive_enumeration_then_pruning() -> None:
    model = tiger()
    alphas = np.zeros((1, 2))
    for horizon in (1, 2, 3, 4):
        alphas = parsimonious(exhaustive_backup(model, alphas))
        result = ExactValueIteration(horizon=horizon).solve(model)
        ours = result.policy.alphas[np.lexsort(result.policy.alphas.T[::-1])]
        assert ours.shape == alphas.shape, horizon
        np.testing.assert_allclose(ours, alphas, atol=1e-8)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(model=small_models(), horizon=st.integers(1, 4), seed=st.integers(0, 10_000))
def test_random_models_finite_horizon_equal_the_belief_tree(model: TabularPOMDP, horizon: int,
                                                            seed: int) -> None:
    rng = np.random.default_rng(seed)
    beliefs = np.vstack([model.initial_belief, np.eye(3), rng.dirichlet(np.ones(3), size=6)])
    result = ExactValueIteration(horizon=horizon).solve(model, Budget(time_s=60))
    assert result.converged
    np.testing.assert_allclose(result.policy.values(beliefs), brute_force_values(model, beliefs, horizon),
                               atol=1e-8)
    assert result.lower <= brute_force_values(model, model.initial_belief, horizon)[0] + 1e-8
    assert result.gap <= 1e-6


def test_discount_one_needs_a_horizon() -> None:
    model = listen_only_model(discount=1.0)
    with pytest.raises(ModelError, match="horizon"):
        ExactValueIteration().solve(model)
    result = ExactValueIteration(horizon=5).solve(model, Budget(time_s=30))
    assert result.converged and result.iterations == 5
    beliefs = np.array([[0.5, 0.5], [0.9, 0.1], [0.2, 0.8]])
    expected = brute_force_values(model, beliefs, 5)
    np.testing.assert_allclose(result.policy.values(beliefs), expected, atol=1e-9)


def test_interrupted_finite_horizon_still_brackets_the_horizon_value() -> None:
    model = tiger()
    exact = brute_force_values(model, model.initial_belief, 6)[0]
    for epochs in (0, 1, 3):
        result = ExactValueIteration(horizon=6).solve(model, Budget(max_iterations=epochs))
        assert not result.converged and result.iterations == epochs
        assert result.lower - 1e-9 <= exact <= result.upper + 1e-9


def mode_reward_tiger(discount: float) -> TabularPOMDP:
    """Tiger where listening also pays 3 max_s b(s) (a rho-POMDP reward: convex in the belief)."""
    m = tiger(discount=discount)
    return TabularPOMDP.from_arrays(m.states, m.actions, m.observations, m.transitions, m.observation_probs,
                                    m.rewards, discount, m.initial_belief, name="mode-tiger",
                                    belief_rewards=[3.0 * np.eye(2), np.empty((0, 2)), np.empty((0, 2))])


@pytest.mark.parametrize("horizon", [1, 2, 3, 4])
def test_rho_pomdp_finite_horizon_equals_the_belief_tree(horizon: int) -> None:
    model = mode_reward_tiger(0.95)
    beliefs = np.array([[0.5, 0.5], [1.0, 0.0], [0.85, 0.15], [0.3, 0.7], [0.6, 0.4]])
    result = ExactValueIteration(horizon=horizon).solve(model)
    assert result.converged
    np.testing.assert_allclose(result.policy.values(beliefs), brute_force_values(model, beliefs, horizon),
                               atol=1e-9)


def test_rho_pomdp_infinite_horizon_agrees_with_a_long_finite_horizon() -> None:
    """V*_h + gamma^h [r_min, r_max] / (1 - gamma) brackets V*; with h = 30 and gamma = 0.5 it is tight, and
    the finite-horizon mode is checked against the belief tree above."""
    model, horizon = mode_reward_tiger(0.5), 30
    r_min, r_max = -100.0, 10.0  # listen pays -1 + 3 max_s b(s) in [0.5, 2]; the doors -100 or 10
    finite = ExactValueIteration(horizon=horizon).solve(model, Budget(time_s=30))
    assert finite.converged
    low = finite.lower + 0.5**horizon * r_min / 0.5
    high = finite.upper + 0.5**horizon * r_max / 0.5
    result = ExactValueIteration(epsilon=1e-6).solve(model, Budget(time_s=30, precision=0.0))
    assert result.converged and result.gap <= 1e-6
    assert result.lower <= high + 1e-9 and result.upper >= low - 1e-9
    assert abs(result.lower - finite.lower) <= 1e-6


# ---------------------------------------------------------------------- infinite horizon: certified brackets
def test_tiger_converges_to_the_reference_optimum() -> None:
    start = time.perf_counter()
    result = ExactValueIteration().solve(tiger(), Budget(time_s=60, precision=1e-4))
    assert result.converged and not result.interrupted
    assert time.perf_counter() - start < 30
    # The certified bracket is tight and overlaps APPL SARSOP's converged one.
    assert result.gap <= 1e-4
    assert result.lower <= TIGER_UB and result.upper >= TIGER_LB
    assert abs(result.lower - TIGER_LB) <= 1e-3
    assert result.policy.value(tiger().initial_belief) == pytest.approx(result.lower)
    # Listening is optimal at the uniform belief; opening the far door when sure.
    assert result.policy.action(np.array([0.5, 0.5])) == 0
    assert result.policy.action(np.array([0.01, 0.99])) == 1
    # Each reported upper bound is valid and they never rise.
    uppers = [p.upper for p in result.history]
    assert all(u >= TIGER_LB - 1e-9 for u in uppers)
    assert all(b <= a + 1e-12 for a, b in itertools.pairwise(uppers))


def test_tiger_epsilon_criterion_bounds_the_whole_value_function() -> None:
    model = tiger()
    result = ExactValueIteration(epsilon=1e-4).solve(model, Budget(time_s=60, precision=0.0))
    assert result.converged
    error = result.stats["global_error"]
    assert error <= 0.5e-4
    beliefs = simplex_grid(2, 200)
    values = result.policy.values(beliefs)
    # V_n <= V* <= FIB everywhere ...
    assert np.all(values <= (beliefs @ fib_values(model).T).max(axis=1) + 1e-9)
    # ... and V* <= V_n + error everywhere: any other lower bound (here an unfinished cold start) stays below
    cold = ExactValueIteration(warm_start=False).solve(model, Budget(time_s=0.5))
    assert np.all(cold.policy.values(beliefs) <= values + error + 1e-9)
    assert cold.lower <= result.upper + 1e-9 and result.lower <= cold.upper + 1e-9


def test_cold_start_iterates_are_monotone_lower_bounds() -> None:
    model = tiger(discount=0.5)
    cold = ExactValueIteration(warm_start=False).solve(model, Budget(time_s=60, precision=1e-4))
    warm = ExactValueIteration().solve(model, Budget(time_s=60, precision=1e-4))
    assert cold.converged and warm.converged
    lowers = [p.lower for p in cold.history]
    assert all(b >= a - 1e-9 for a, b in itertools.pairwise(lowers))
    assert cold.history[0].lower == pytest.approx(-1.0 / 0.5, abs=1e-6)  # listen forever
    assert cold.lower <= warm.upper + 1e-12 and warm.lower <= cold.upper + 1e-12
    beliefs = simplex_grid(2, 100)
    # both are lower bounds within their certified global errors of V*, hence of each other
    errors = cold.stats["global_error"] + warm.stats["global_error"]
    assert errors < 1e-2
    np.testing.assert_allclose(cold.policy.values(beliefs), warm.policy.values(beliefs), atol=errors + 1e-9)


def test_every_reported_bracket_contains_the_optimum() -> None:
    """Each epoch's certified bracket, far from convergence too, contains V*(b0) computed tightly."""
    model = tiger(discount=0.5)
    tight = ExactValueIteration(epsilon=1e-8).solve(model, Budget(time_s=60, precision=0.0))
    assert tight.converged and tight.gap <= 1e-7
    v_star = tight.lower
    cold = ExactValueIteration(warm_start=False).solve(model, Budget(time_s=60, precision=1e-3))
    fib = float((fib_values(model) @ model.initial_belief).max())
    for p in cold.history:
        assert p.lower - 1e-9 <= v_star <= p.upper + 1e-9, p
    # the residual bound, not only FIB, is in force for most of the run
    assert sum(p.upper < fib - 1e-6 for p in cold.history) > len(cold.history) // 2
    assert cold.history[-1].gap <= 1e-3


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(model=small_models(discounts=(0.5,)), seed=st.integers(0, 10_000))
def test_random_models_bracket_contains_the_long_horizon_bracket(model: TabularPOMDP, seed: int) -> None:
    """V*_h + gamma^h [r_min, r_max] / (1 - gamma) brackets V*; the exact solver's bounds must agree,
    and its vectors must lie below that upper bound and within its global error of the lower one."""
    horizon, gamma = 8, model.discount
    rng = np.random.default_rng(seed)
    beliefs = np.vstack([model.initial_belief, np.eye(3), rng.dirichlet(np.ones(3), size=5)])
    v_h = brute_force_values(model, beliefs, horizon)
    low = v_h + gamma**horizon * model.rewards.min() / (1 - gamma)
    high = v_h + gamma**horizon * model.rewards.max() / (1 - gamma)
    # valid after any number of epochs: converged or not (some random models need many vectors)
    result = ExactValueIteration(epsilon=1e-5).solve(model, Budget(time_s=3, precision=0.0))
    assert result.iterations >= 1
    assert result.lower <= high[0] + 1e-9 and result.upper >= low[0] - 1e-9
    values = result.policy.values(beliefs)
    assert np.all(values <= high + 1e-9)
    assert np.all(values + result.stats["global_error"] >= low - 1e-9)


def test_anytime_time_budget_keeps_a_valid_bracket() -> None:
    result = ExactValueIteration(warm_start=False).solve(tiger(), Budget(time_s=0.3))
    assert not result.converged and not result.interrupted
    assert result.lower <= TIGER_UB and result.upper >= TIGER_LB
    assert result.lower == pytest.approx(result.policy.value(tiger().initial_belief))
    assert result.seconds < 5


def test_ctrl_c_stops_cleanly_with_the_last_epoch() -> None:
    def interrupt(progress: Progress) -> None:
        if progress.iteration == 3:
            raise KeyboardInterrupt

    result = ExactValueIteration(warm_start=False).solve(tiger(), Budget(time_s=30), progress=interrupt)
    assert result.interrupted and not result.converged and result.iterations == 3
    assert result.lower <= TIGER_UB and result.upper >= TIGER_LB


def test_vector_cap_stops_with_the_last_completed_epoch() -> None:
    result = ExactValueIteration(horizon=8, max_vectors=6).solve(tiger(), Budget(time_s=30))
    assert result.interrupted and not result.converged
    assert result.stats["vector_limit_exceeded"] == 1.0
    assert len(result.policy) <= 6 and result.iterations == 2  # horizons 1 and 2 have 3 and 5 vectors
    exact = brute_force_values(tiger(), tiger().initial_belief, 8)[0]
    assert result.lower - 1e-9 <= exact <= result.upper + 1e-9


def test_configuration_is_checked_and_registered() -> None:
    for bad in ({"horizon": 0}, {"horizon": 2.5}, {"epsilon": 0.0}, {"max_vectors": 0}):
        with pytest.raises(ArmsearchError):
            ExactValueIteration(**bad)
    solver = make_solver("exact", horizon=3)
    assert isinstance(solver, ExactValueIteration) and solver.horizon == 3 and solver.name == "exact"


# ---------------------------------------------------------------------- the pruning machinery
vector_sets = st.integers(0, 2**32 - 1).flatmap(lambda seed: st.tuples(
    st.just(seed), st.integers(2, 4), st.integers(1, 30), st.booleans()))


@settings(max_examples=40, deadline=None)
@given(spec=vector_sets)
def test_purge_keeps_exactly_the_useful_vectors(spec: tuple[int, int, int, bool]) -> None:
    seed, n_s, n, coarse = spec
    rng = np.random.default_rng(seed)
    # coarse integer vectors give duplicates, ties and tangencies; fine ones are in general position
    vectors = rng.integers(-3, 4, (n, n_s)).astype(float) if coarse else rng.normal(0, 3, (n, n_s))
    result = purge(vectors, tolerance=1e-9)
    kept = vectors[result.indices]
    assert len(set(result.indices.tolist())) == result.indices.size
    # the value function is unchanged (within the reported loss) ...
    grid = np.vstack([simplex_grid(n_s, 12), rng.dirichlet(np.ones(n_s), size=200)])
    full, pruned = (grid @ vectors.T).max(axis=1), (grid @ kept.T).max(axis=1)
    assert np.all(pruned <= full + 1e-12) and np.all(pruned >= full - result.loss - 1e-9)
    # ... every dropped vector is dominated by the kept ones, and no kept vector is (checked by the dual LP)
    dropped = np.setdiff1d(np.arange(n), result.indices)
    for i in dropped:
        assert dual_dominance(vectors[i], kept) <= 1e-7
    for j in range(kept.shape[0]):
        if kept.shape[0] > 1:
            assert dual_dominance(kept[j], np.delete(kept, j, axis=0)) > 1e-9
    # each kept vector is a maximiser of the input at its witness belief
    at_witness = np.einsum("ks,ks->k", kept, result.witnesses)
    assert np.all(at_witness >= (result.witnesses @ vectors.T).max(axis=1) - 1e-9)


def test_purge_breaks_ties_at_a_corner_lexicographically() -> None:
    # All three tie at the corner e_0; the first is the midpoint of the other two, so it is useful nowhere.
    # Only the lexicographic tie-break keeps it out of W (an arbitrary maximiser would let it in).
    vectors = np.array([[1.0, 0.0, 0.0], [1.0, 1.0, -1.0], [1.0, -1.0, 1.0]])
    result = purge(vectors, tolerance=1e-9)
    assert sorted(result.indices.tolist()) == [1, 2]
    assert result.loss <= 1e-9


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), k=st.integers(1, 8), m=st.integers(1, 6))
def test_dominate_brackets_the_true_rise_on_a_line(seed: int, k: int, m: int) -> None:
    """With two states the rise max_x [x.phi - max_w x.w] has a closed form (check every breakpoint):
    the LP's verified margin lies below it and the dual certificate above it, both close."""
    rng = np.random.default_rng(seed)
    others, phis = rng.normal(0, 2, (k, 2)), rng.normal(0, 2, (m, 2))
    # breakpoints of the upper surface of ``others`` over x = b(s0) in [0, 1]
    slopes, offsets = others[:, 0] - others[:, 1], others[:, 1]
    points = [0.0, 1.0]
    for i, j in itertools.combinations(range(k), 2):
        if slopes[i] != slopes[j]:
            x = (offsets[j] - offsets[i]) / (slopes[i] - slopes[j])
            if 0 <= x <= 1:
                points.append(x)
    beliefs = np.array([[x, 1 - x] for x in points])
    true_rise = (beliefs @ phis.T - (beliefs @ others.T).max(axis=1, keepdims=True)).max(axis=0)
    result = dominate(phis, others)
    assert np.all(result.margin <= true_rise + 1e-12)
    assert np.all(result.certified >= true_rise - 1e-12)
    assert np.all(result.certified - result.margin <= 1e-6)
    np.testing.assert_allclose(result.witness.sum(axis=1), 1.0)


def test_cross_sum_is_every_pairwise_sum() -> None:
    a, b = np.array([[1.0, 2.0], [3.0, 4.0]]), np.array([[10.0, 0.0], [0.0, 10.0], [5.0, 5.0]])
    expected = np.array([x + y for x in a for y in b])
    np.testing.assert_array_equal(cross_sum(a, b), expected)


def test_reachable_beliefs_are_distinct_posteriors() -> None:
    model = tiger()
    beliefs = reachable_beliefs(model, depth=3)
    assert np.allclose(beliefs.sum(axis=1), 1.0)
    assert len(np.unique(beliefs.round(9), axis=0)) == len(beliefs)
    # listening three times from 0.5 reaches P(left) = 0.85^3 / (0.85^3 + 0.15^3)
    top = 0.85**3 / (0.85**3 + 0.15**3)
    assert np.isclose(beliefs[:, 0], top).any()


# ---------------------------------------------------------------------- the classic files, when present
REFERENCE_CASES = ["tiger.95.POMDP", "1d.pomdp", "1d.noisy.POMDP", "paint.95.POMDP", "parr95.95.pomdp",
                   "mcc-example2.POMDP", "web-mall.POMDP"]


@pytest.mark.benchmark_files
@pytest.mark.parametrize("name", REFERENCE_CASES)
def test_reference_files_bracket_overlaps_appl_sarsop(name: str, benchmarks_dir: Path) -> None:
    try:
        from armsearch.pomdp.cassandra import read_pomdp
    except ImportError as exc:
        pytest.skip(f"armsearch.pomdp.cassandra.read_pomdp is not available yet: {exc}")
    with (benchmarks_dir / "REFERENCE.tsv").open() as handle:
        rows = {r["file"]: r for r in csv.DictReader((line for line in handle if not line.startswith("#")),
                                                     delimiter="\t")}
    lb, ub = float(rows[name]["LB"]), float(rows[name]["UB"])
    model = read_pomdp(benchmarks_dir / "valid" / name)
    result = ExactValueIteration().solve(model, Budget(time_s=8, precision=1e-3))
    slack = 1e-3 * max(1.0, abs(lb))
    assert result.lower <= ub + slack and result.upper >= lb - slack, (result.lower, result.upper, lb, ub)
    if result.converged:
        assert result.gap <= 1e-3 + 1e-12
