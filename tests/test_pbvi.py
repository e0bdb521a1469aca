"""PBVI and Perseus: near-optimal on Tiger, valid and monotone bounds, invariants of their steps."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from armsearch.pomdp.cassandra import read_pomdp
from armsearch.pomdp.errors import ModelError
from armsearch.pomdp.model import TabularPOMDP
from armsearch.pomdp.problems import tiger
from armsearch.solvers import make_solver
from armsearch.solvers.backup import Backprojection, point_backup, point_backup_links
from armsearch.solvers.base import Budget, Progress
from armsearch.solvers.pbvi import (
    MIN_NEW_DISTANCE,
    PBVISolver,
    PerseusSolver,
    PolicyGraph,
    backup_all,
    collect_beliefs,
    expand_beliefs,
    perseus_stage,
)
from armsearch.solvers.policy_value import ModelSampler, exact_policy_value
from armsearch.solvers.qmdp_fib_blind import blind_policy, fib_values
from strategies import random_models

TIGER_LOWER, TIGER_UPPER = 19.3711, 19.3721  # APPL SARSOP's bracket on V*(b0)
SOLVERS = [PBVISolver, PerseusSolver]


def _assert_monotone(history: list[Progress]) -> None:
    lowers = np.array([p.lower for p in history])
    scale = max(1.0, float(np.max(np.abs(lowers))))
    assert np.all(np.diff(lowers) >= -1e-12 * scale), "the lower bound decreased"


@pytest.mark.parametrize("solver_class", SOLVERS)
def test_tiger_is_solved_within_seconds(solver_class: type) -> None:
    model = tiger()
    result = solver_class().solve(model, Budget(time_s=5.0))
    assert result.solver == solver_class.name
    assert 19.0 <= result.lower <= TIGER_UPPER
    assert result.upper >= TIGER_LOWER
    assert all(p.lower <= TIGER_UPPER for p in result.history)
    assert any(p.lower >= 19.0 for p in result.history)
    _assert_monotone(result.history)
    assert result.history[0].lower == pytest.approx(blind_policy(model).value(model.initial_belief))
    assert result.lower == result.policy.value(model.initial_belief) == result.history[-1].lower
    # The policy really earns what it claims (5 beliefs: listen until sure, open, back to b0).
    assert exact_policy_value(model, result.policy).value >= result.lower - 1e-9
    assert result.stats["stalled"] == 1.0 and not result.interrupted  # converged on B, well before 5 s


@pytest.mark.parametrize("name", ["pbvi", "perseus"])
def test_registered_under_their_names(name: str) -> None:
    solver = make_solver(name, seed=3)
    assert solver.name == name and solver.seed == 3


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(random_models(max_states=4, max_actions=3, max_observations=3), st.sampled_from(SOLVERS),
       st.integers(0, 1000))
def test_bounds_are_valid_on_random_models(model: TabularPOMDP, solver_class: type, seed: int) -> None:
    solver = solver_class(seed=seed)
    result = solver.solve(model, Budget(time_s=5.0, max_iterations=15))
    b0 = model.initial_belief
    upper = float(np.max(fib_values(model) @ b0))
    assert result.upper == pytest.approx(upper)
    assert result.lower <= upper + 1e-9 * max(1.0, abs(upper))
    assert result.lower == result.policy.value(b0)
    assert result.lower >= blind_policy(model).value(b0) - 1e-12 * max(1.0, abs(result.lower))
    assert result.iterations <= 15
    _assert_monotone(result.history)


@settings(max_examples=25, deadline=None)
@given(random_models(max_states=4, max_actions=3, max_observations=3), st.integers(0, 1000),
       st.sampled_from(["blind", "fib"]))
def test_stages_never_lower_the_value_on_the_belief_set(model: TabularPOMDP, seed: int, start: str) -> None:
    """Also from an upper bound (FIB), where backups would lower values: the old vectors must be kept."""
    rng = np.random.default_rng(seed)
    beliefs = collect_beliefs(model, ModelSampler(model), 30, 8, rng)
    graph = PolicyGraph.blind(model) if start == "blind" else _fib_graph(model)
    for _ in range(3):
        before = graph.policy.values(beliefs)
        staged, gain, backups = perseus_stage(model, beliefs, graph, rng)
        after = staged.policy.values(beliefs)
        assert np.all(after >= before - 1e-9 * max(1.0, float(np.max(np.abs(before)))))
        assert 1 <= backups <= len(beliefs)
        assert gain == pytest.approx(float(np.max(after - before)), abs=1e-9)
        full, _ = backup_all(model, beliefs, staged)
        assert np.all(full.policy.values(beliefs) >= after - 1e-9 * max(1.0, float(np.max(np.abs(after)))))
        graph = full


def _fib_graph(model: TabularPOMDP) -> PolicyGraph:
    """FIB's vectors (an upper bound: backups lower them), linked to themselves (the links are not valid)."""
    links = np.tile(np.arange(model.n_actions)[:, None], (1, model.n_observations))
    return PolicyGraph(fib_values(model), np.arange(model.n_actions), links)


@settings(max_examples=25, deadline=None)
@given(random_models(max_states=4, max_actions=3, max_observations=3), st.integers(0, 1000))
def test_backup_links_are_the_backups_argmax(model: TabularPOMDP, seed: int) -> None:
    rng = np.random.default_rng(seed)
    beliefs = collect_beliefs(model, ModelSampler(model), 12, 4, rng)
    alphas = np.vstack([blind_policy(model).alphas, rng.normal(0, 3, (3, model.n_states))])
    projection = Backprojection.of(model, alphas)
    vectors, actions, values, links = point_backup_links(model, beliefs, alphas, projection)
    np.testing.assert_allclose(np.einsum("ns,ns->n", beliefs, vectors), values, atol=1e-9)
    # alpha = R_a + gamma sum_z g_{a,z}^{link z}, and each link maximises b . g_{a,z}^k
    g = projection.vectors
    rows = np.arange(len(beliefs))[:, None]
    z = np.arange(model.n_observations)[None, :]
    rebuilt = model.rewards[actions] + model.discount * g[actions[:, None], z, :, links].sum(axis=1)
    np.testing.assert_allclose(rebuilt, vectors, atol=1e-9)
    scores = np.einsum("ns,nzsk->nzk", beliefs, g[actions])
    np.testing.assert_allclose(scores[rows, z, links], scores.max(axis=2), atol=1e-12)


def _invariant_gap(model: TabularPOMDP, graph: PolicyGraph) -> float:
    """max over vectors and states of alpha_k - (R_a + gamma sum_z M_{a,z} alpha_{links[k, z]}): <= 0 when the
    links keep their promise (what makes the greedy policy earn its value)."""
    m = model.successor_dense[graph.actions]  # (K, Z, S, S)
    promised = model.rewards[graph.actions] + model.discount * np.einsum(
        "kzst,kzt->ks", m, graph.alphas[graph.links])
    return float(np.max(graph.alphas - promised))


@settings(max_examples=25, deadline=None)
@given(random_models(max_states=4, max_actions=3, max_observations=3), st.integers(0, 1000))
def test_every_vector_keeps_its_links_promise(model: TabularPOMDP, seed: int) -> None:
    rng = np.random.default_rng(seed)
    beliefs = collect_beliefs(model, ModelSampler(model), 25, 6, rng)
    graph = PolicyGraph.blind(model)
    scale = 1e-9 * max(1.0, float(np.max(np.abs(model.rewards))) / (1 - model.discount))
    assert _invariant_gap(model, graph) <= scale
    for step in range(6):
        if step % 2:
            graph, _ = backup_all(model, beliefs, graph)
        else:
            graph, _, _ = perseus_stage(model, beliefs, graph, rng)
        assert _invariant_gap(model, graph) <= scale
        assert graph.links.min() >= 0 and graph.links.max() < len(graph)


@settings(max_examples=20, deadline=None)
@given(random_models(max_states=3, max_actions=3, max_observations=2, discount=0.5), st.sampled_from(SOLVERS))
def test_the_policy_earns_its_lower_bound(model: TabularPOMDP, solver_class: type) -> None:
    result = solver_class().solve(model, Budget(time_s=5.0, max_iterations=10))
    earned = exact_policy_value(model, result.policy, tolerance=1e-2)
    assert earned.value >= result.lower - earned.error_bound - 1e-9 * max(1.0, abs(result.lower))


@pytest.mark.benchmark_files
@pytest.mark.parametrize(("solver", "stages"), [(PBVISolver(max_beliefs=150, backups_per_expansion=2), 24),
                                               (PerseusSolver(n_beliefs=300), 8)])
def test_rock_sample_policy_earns_its_lower_bound(benchmarks_dir: Path, solver: PBVISolver | PerseusSolver,
                                                  stages: int) -> None:
    """Replacing the vector set outright, the PBVI policy on RockSample[4,4] loops: V(b0) = 16.8,
    it earns 7.7."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the file's rows are renormalized with a warning
        model = read_pomdp(benchmarks_dir / "valid" / "RockSample_4_4.pomdp")
    result = solver.solve(model, Budget(time_s=60.0, max_iterations=stages))
    assert blind_policy(model).value(model.initial_belief) + 2.0 < result.lower <= 17.9245 + 1e-3
    earned = exact_policy_value(model, result.policy, tolerance=1e-4)
    assert earned.value >= result.lower - earned.error_bound - 1e-9


def test_stages_from_an_upper_bound_keep_the_old_vectors() -> None:
    """From FIB on Tiger every backup is below the old value: both stages must keep the old vectors."""
    model = tiger()
    rng = np.random.default_rng(0)
    beliefs = collect_beliefs(model, ModelSampler(model), 30, 8, rng)
    graph = _fib_graph(model)
    before = graph.policy.values(beliefs)
    backed_up = point_backup(model, beliefs, graph.alphas)[2]
    assert np.all(backed_up <= before + 1e-9) and np.any(backed_up < before - 1.0)  # really worse
    staged, gain, _ = perseus_stage(model, beliefs, graph, rng)
    full, full_gain = backup_all(model, beliefs, graph)
    for result in (staged, full):
        np.testing.assert_allclose(result.policy.values(beliefs), before, rtol=1e-12)
    assert abs(gain) <= 1e-9 and abs(full_gain) <= 1e-9


@settings(max_examples=25, deadline=None)
@given(random_models(max_states=5, max_actions=3, max_observations=3), st.integers(0, 1000))
def test_belief_sets_are_distinct_distributions(model: TabularPOMDP, seed: int) -> None:
    rng = np.random.default_rng(seed)
    sampler = ModelSampler(model)
    collected = collect_beliefs(model, sampler, 40, 6, rng)
    np.testing.assert_array_equal(collected[0], model.initial_belief)
    assert len(collected) <= 40
    assert len(np.unique(np.round(collected, 9), axis=0)) == len(collected)
    np.testing.assert_allclose(collected.sum(axis=1), 1.0)
    assert np.all(collected >= 0)
    added = expand_beliefs(model, sampler, collected, rng, room=5)
    assert len(added) <= 5
    if len(added):
        np.testing.assert_allclose(added.sum(axis=1), 1.0)
        gaps = np.abs(added[:, None, :] - collected[None, :, :]).sum(axis=2).min(axis=1)
        assert np.all(gaps >= MIN_NEW_DISTANCE)
    assert len(expand_beliefs(model, sampler, collected, rng, room=0)) == 0


def test_pbvi_grows_its_belief_set_up_to_the_cap() -> None:
    result = PBVISolver(max_beliefs=7, backups_per_expansion=2).solve(tiger(), Budget(time_s=5.0))
    assert result.stats["beliefs"] == 7.0


@pytest.mark.parametrize("solver_class", SOLVERS)
def test_same_seed_same_policy(solver_class: type) -> None:
    budget = Budget(time_s=30.0, max_iterations=20)
    first = solver_class(seed=4).solve(tiger(), budget)
    again = solver_class(seed=4).solve(tiger(), budget)
    np.testing.assert_array_equal(first.policy.alphas, again.policy.alphas)
    assert first.lower == again.lower and first.iterations == again.iterations == 20


@pytest.mark.parametrize("solver_class", SOLVERS)
def test_ctrl_c_returns_the_current_policy(solver_class: type) -> None:
    model = tiger()
    seen: list[Progress] = []

    def interrupt_at_the_thirtieth_report(event: Progress) -> None:
        seen.append(event)
        if len(seen) == 30:
            raise KeyboardInterrupt

    result = solver_class().solve(model, Budget(time_s=30.0), progress=interrupt_at_the_thirtieth_report)
    assert result.interrupted and not result.converged
    assert len(result.history) == 30
    assert result.lower == result.policy.value(model.initial_belief) == seen[-1].lower
    assert result.lower > blind_policy(model).value(model.initial_belief) + 1.0


@pytest.mark.parametrize("solver_class", SOLVERS)
def test_undiscounted_models_are_refused(solver_class: type) -> None:
    with pytest.raises(ModelError, match="discount 1"):
        solver_class().solve(tiger(discount=1.0), Budget(time_s=1.0))


def test_bad_configuration_is_refused() -> None:
    with pytest.raises(ValueError, match="max_beliefs"):
        PBVISolver(max_beliefs=0)
    with pytest.raises(ValueError, match="backups_per_expansion"):
        PBVISolver(backups_per_expansion=0)
    with pytest.raises(ValueError, match="n_beliefs"):
        PerseusSolver(n_beliefs=0)
    with pytest.raises(ValueError, match="horizon"):
        PerseusSolver(horizon=0)


@pytest.mark.parametrize("solver_class", SOLVERS)
def test_belief_dependent_rewards(solver_class: type) -> None:
    """A rho-POMDP (stop pays 10 max_h b(h)) and its declare-a-cell form have the same value."""
    values = {}
    for rho in (True, False):
        model = _search(rho)
        result = solver_class().solve(model, Budget(time_s=10.0, max_iterations=200))
        assert result.lower <= result.upper + 1e-9
        values[rho] = result.lower
    assert values[True] == pytest.approx(values[False], abs=1e-3)
    assert values[True] > 5.0  # better than stopping at once (10 * max b0 = 5)


def _search(belief_reward: bool) -> TabularPOMDP:
    """Two cells and 'done': look at a cell (cost 1; sees the object with 0.8, false alarm 0.1), then
    stop (paid 10 max_h b(h)), or, without ``belief_reward``, declare a cell (paid 10 if right)."""
    stay, end = np.eye(3), np.tile([0.0, 0.0, 1.0], (3, 1))
    looks = [np.array([[0.8, 0.2], [0.1, 0.9], [0.0, 1.0]]), np.array([[0.1, 0.9], [0.8, 0.2], [0.0, 1.0]])]
    finals = 1 if belief_reward else 2
    observe = looks + [np.tile([0.0, 1.0], (3, 1))] * finals
    rewards = np.zeros((2 + finals, 3))
    rewards[:2, :2] = -1.0
    belief_rewards = None
    if belief_reward:
        belief_rewards = [np.zeros((0, 3))] * 2 + [10.0 * np.eye(3)[:2]]
    else:
        rewards[2:, :2] = 10.0 * np.eye(2)
    return TabularPOMDP.from_arrays(3, 2 + finals, 2, [stay, stay] + [end] * finals, observe, rewards, 0.95,
                                    np.array([0.5, 0.5, 0.0]), belief_rewards=belief_rewards)
