"""The mixed observability model (armsearch.pomdp.momdp) and its SARSOP solver (armsearch.solvers.momdp_sarsop)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from armsearch.errors import ConfigurationError
from armsearch.evaluation.episode import ModelSensor, run_episode, sample_truth
from armsearch.planners.policy import PolicyPlanner
from armsearch.pomdp.belief import update_all
from armsearch.pomdp.errors import ModelError
from armsearch.pomdp.model import TabularPOMDP
from armsearch.pomdp.momdp import MixedObservabilityPOMDP
from armsearch.pomdp.policy import AlphaVectorPolicy
from armsearch.pomdp.pomdpx_factors import StateFactors
from armsearch.search import SearchModel, default_scenario
from armsearch.search.factored import factored_camera_in_state
from armsearch.search.offline import solve_scenario
from armsearch.search.tabular import TabularSearch, camera_in_state
from armsearch.solvers import make_solver
from armsearch.solvers.base import Budget
from armsearch.solvers.momdp_sarsop import (
    MixedPolicy,
    MixedSolverResult,
    MOMDPSARSOPSolver,
    blind_vectors,
    qmdp_corners,
)
from armsearch.solvers.policy_value import ExactValue, PolicyEvaluationError, exact_policy_value
from armsearch.solvers.sarsop import SARSOPSolver
from test_pomdpx import camera_model, factored_models

SLOW = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def small_search(rows: int = 2, cols: int = 3, motion_per_m: float = 2.0) -> SearchModel:
    """The seed scenario on a small lattice with the declare reward and a motion cost."""
    scenario = default_scenario()
    return SearchModel.from_scenario(scenario.model_copy(update={
        "lattice": scenario.lattice.model_copy(update={"rows": rows, "cols": cols}),
        "reward": scenario.reward.model_copy(update={"kind": "declare"}),
        "costs": scenario.costs.model_copy(update={"motion_per_m": motion_per_m})}))


def flat_of_camera_in_state(tabular: TabularSearch) -> tuple[np.ndarray, np.ndarray]:
    """(x, y) of each flat camera-in-state state: x = pose + 1, y = hypothesis (done: y = H, every x)."""
    n_h = tabular.search.n_hypotheses
    live = tabular.hypothesis_of_state >= 0
    return (np.where(live, tabular.pose_of_state + 1, -1),
            np.where(live, tabular.hypothesis_of_state, n_h))


def assert_same_flat_model(momdp: MixedObservabilityPOMDP, model: TabularPOMDP, factors: StateFactors) -> None:
    """The MOMDP's flat product is ``model`` with its states in x-major order."""
    order = factors.joint().ravel()
    flat = momdp.to_tabular()
    for a in range(model.n_actions):
        np.testing.assert_allclose(flat.transitions[a].toarray(), model.transitions[a].toarray()[np.ix_(order, order)],
                                   atol=1e-12)
    np.testing.assert_allclose(flat.observation_probs, model.observation_probs[:, order])
    np.testing.assert_allclose(flat.rewards, model.rewards[:, order])
    np.testing.assert_allclose(flat.initial_belief, model.initial_belief[order])


# ---------------------------------------------------------------------------------------------- the model
def test_camera_model_factors_exactly() -> None:
    model, factors = camera_model()  # joint states target-major
    momdp = MixedObservabilityPOMDP.from_tabular(model, factors)
    assert (momdp.n_observed, momdp.n_hidden, momdp.max_branches) == (3, 3, 1)
    assert momdp.initial_observed == 0
    np.testing.assert_allclose(momdp.initial_hidden, np.full(3, 1 / 3))
    assert_same_flat_model(momdp, model, factors)


@SLOW
@given(case=factored_models(), seed=st.integers(0, 2**31 - 1))
def test_factored_belief_updates_and_rewards_equal_the_flat_ones(case: tuple[TabularPOMDP, StateFactors],
                                                                 seed: int) -> None:
    model, factors = case
    momdp = MixedObservabilityPOMDP.from_tabular(model, factors)
    assert_same_flat_model(momdp, model, factors)
    rng = np.random.default_rng(seed)
    x = int(rng.integers(momdp.n_observed))
    belief = rng.dirichlet(np.ones(momdp.n_hidden))
    flat_belief = np.zeros(model.n_states)
    flat_belief[factors.joint()[x]] = belief
    for a in range(model.n_actions):
        np.testing.assert_allclose(momdp.rewards[a, x] @ belief, model.rewards[a] @ flat_belief, atol=1e-12)
        probabilities, posteriors = update_all(model, flat_belief, a)
        for z in range(model.n_observations):
            for next_x in range(momdp.n_observed):
                on_x = factors.joint()[next_x]
                p, following = momdp.update(x, belief, a, next_x, z)
                assert p == pytest.approx(probabilities[z] * posteriors[z, on_x].sum(), abs=1e-12)
                if p > 1e-12:
                    assert following.sum() == pytest.approx(1.0)
                    np.testing.assert_allclose(following * p, probabilities[z] * posteriors[z, on_x], atol=1e-12)


def test_the_camera_in_state_export_is_an_exact_momdp() -> None:
    model, factors = factored_camera_in_state(small_search())
    momdp = MixedObservabilityPOMDP.from_tabular(model, factors)
    assert_same_flat_model(momdp, model, factors)
    assert momdp.max_branches == 1  # every action sets the pose


def test_an_unseen_observed_factor_and_belief_rewards_are_refused() -> None:
    model, factors = camera_model("jitter")
    with pytest.raises(ModelError, match="not known to the agent"):
        MixedObservabilityPOMDP.from_tabular(model, factors)
    model, factors = camera_model()
    mode = dataclasses.replace(model, belief_rewards=tuple(np.eye(9)[:3] for _ in model.actions))
    with pytest.raises(ModelError, match="belief-dependent"):
        MixedObservabilityPOMDP.from_tabular(mode, factors)


def test_initial_bounds_bracket_the_mdp() -> None:
    model, factors = camera_model()
    momdp = MixedObservabilityPOMDP.from_tabular(model, factors)
    corners, blind = qmdp_corners(momdp), blind_vectors(momdp)
    assert np.all(blind.max(axis=0) <= corners + 1e-9)
    np.testing.assert_allclose(corners, 100.0)  # knowing y, declare it for ever: 10 / (1 - 0.9)


# ---------------------------------------------------------------------------------------------- the solver
def test_bracket_contains_the_flat_sarsop_value_of_the_camera_model() -> None:
    model, factors = camera_model()
    ours = MOMDPSARSOPSolver(factors=factors).solve(model, Budget(time_s=3))
    flat = SARSOPSolver().solve(model, Budget(time_s=3))
    assert ours.gap < 20.0 and flat.gap < 20.0  # about a third of the value
    assert ours.lower <= flat.upper + 1e-6 and flat.lower <= ours.upper + 1e-6
    assert all(event.upper >= event.lower - 1e-9 for event in ours.history)
    assert exact_policy_value(model, ours.policy, tolerance=1e-3).value >= ours.lower - 2e-3


def test_small_scenario_value_equals_the_flat_one_and_the_policy_earns_its_bound() -> None:
    search = small_search()
    model, factors = factored_camera_in_state(search)
    tabular = camera_in_state(search)
    ours = make_solver("momdp-sarsop", factors=factors).solve(model, Budget(time_s=30))
    flat = SARSOPSolver().solve(tabular.pomdp, Budget(time_s=30))
    assert ours.converged and flat.converged
    assert ours.lower == pytest.approx(flat.lower, abs=2e-3)
    assert all(event.upper >= event.lower - 1e-9 for event in ours.history)
    assert ours.mixed is not None
    placed = ours.mixed.flat(*flat_of_camera_in_state(tabular))  # the planner's camera-in-state states
    assert placed.value(tabular.pomdp.initial_belief) == pytest.approx(ours.lower, abs=1e-9)
    assert exact_policy_value(tabular.pomdp, placed).value >= ours.lower - 1e-6
    assert exact_policy_value(model, ours.policy).value >= ours.lower - 1e-6


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=factored_models(), iterations=st.integers(1, 30))
def test_bounds_stay_ordered_on_random_momdps(case: tuple[TabularPOMDP, StateFactors], iterations: int) -> None:
    model, factors = case
    result = MOMDPSARSOPSolver(factors=factors).solve(model, Budget(time_s=1, max_iterations=iterations))
    assert all(event.upper >= event.lower - 1e-9 for event in result.history)
    assert result.upper >= result.lower - 1e-9
    assert result.policy.value(model.initial_belief) == pytest.approx(result.lower, abs=1e-9)
    exact = _bounded_policy_value(model, result.policy)
    assert exact.value >= result.lower - 1e-4 - exact.error_bound


def _bounded_policy_value(model: TabularPOMDP, policy: AlphaVectorPolicy) -> ExactValue:
    """exact_policy_value at tolerance 1e-4, or, where the belief graph outgrows 20,000 beliefs (models
    whose beliefs never repeat), at the smallest coarser tolerance that fits (its error_bound says how much)."""
    scale = float(np.abs(model.rewards).max()) / (1.0 - model.discount) + 1.0
    for tolerance in (1e-4, 1e-2, 1e-1 * scale, 0.5 * scale):
        try:
            return exact_policy_value(model, policy, tolerance=tolerance, max_beliefs=20_000)
        except PolicyEvaluationError:
            continue
    return exact_policy_value(model, policy, tolerance=0.9 * scale, max_beliefs=20_000)


def test_same_dynamics_classes_have_equal_kernels() -> None:
    model, factors = factored_camera_in_state(small_search())
    momdp = MixedObservabilityPOMDP.from_tabular(model, factors)
    classes = momdp.same_dynamics
    n_x, n_y, n_v = momdp.n_observed, momdp.n_hidden, momdp.n_observed - 1
    assert np.all(classes[:n_v] == 0)  # a static snapshot's next pose and target ignore the pose it leaves
    assert np.all(classes[n_v:] == np.arange(n_x))  # a declaration stays at its pose
    dense = momdp.expectation.toarray().reshape(momdp.n_actions, n_x, n_y, -1)
    for a in range(momdp.n_actions):
        for x in range(n_x):
            same = classes[a] == classes[a, x]
            assert np.array_equal(dense[a, same], np.broadcast_to(dense[a, x], dense[a, same].shape))


def test_shared_vectors_are_lower_bounds_at_every_pose() -> None:
    """A short solve (not converged): the greedy policy from every pose earns at least V_Gamma there."""
    search = small_search()
    model, factors = factored_camera_in_state(search)
    momdp = MixedObservabilityPOMDP.from_tabular(model, factors)
    result = MOMDPSARSOPSolver(factors=factors).solve(model, Budget(time_s=5, max_iterations=4))
    assert result.stats["shared_vectors"] > 0 and not result.converged
    assert all(event.upper >= event.lower - 1e-9 for event in result.history)
    assert result.mixed is not None
    order = factors.joint().ravel()
    rng = np.random.default_rng(0)
    for x in range(momdp.n_observed):
        hidden = np.append(rng.dirichlet(np.ones(search.n_hypotheses)), 0.0)
        start = np.zeros((momdp.n_observed, momdp.n_hidden))
        start[x] = hidden
        flat_start = np.zeros(model.n_states)
        flat_start[order] = start.ravel()
        exact = exact_policy_value(dataclasses.replace(model, initial_belief=flat_start), result.policy, 1e-4)
        assert exact.value >= result.mixed.value(x, hidden) - 1e-4 - exact.error_bound


def test_plan_sharing_raises_the_lower_bound_of_a_short_solve() -> None:
    model, factors = factored_camera_in_state(small_search(rows=3, cols=3))
    budget = Budget(time_s=10, max_iterations=3)
    shared = MOMDPSARSOPSolver(factors=factors).solve(model, budget)
    alone = MOMDPSARSOPSolver(factors=factors, share_plans=False).solve(model, budget)
    assert shared.lower > alone.lower + 1e-3
    assert exact_policy_value(model, shared.policy, tolerance=1e-4).value >= shared.lower - 1e-3


# ---------------------------------------------------------------------------------------------- the policy
@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n_x=st.integers(1, 4), n_y=st.integers(1, 4), k=st.integers(1, 12))
def test_the_flat_placement_picks_the_vectors_of_the_belief_s_x(seed: int, n_x: int, n_y: int, k: int) -> None:
    rng = np.random.default_rng(seed)
    observed = np.concatenate([np.arange(n_x), rng.integers(0, n_x, k)])  # every x has a vector
    policy = MixedPolicy(rng.normal(0, 10, (observed.size, n_y)), observed, rng.integers(0, 3, observed.size), n_x)
    flat = policy.product()
    assert len(flat) <= len(observed)
    for x in range(n_x):
        belief = rng.dirichlet(np.ones(n_y))
        flat_belief = np.zeros(n_x * n_y)
        flat_belief[x * n_y:(x + 1) * n_y] = belief
        assert flat.value(flat_belief) == pytest.approx(policy.value(x, belief), abs=1e-9)
        mine = np.flatnonzero(observed == x)
        scores = policy.alphas[mine] @ belief
        winners = mine[scores >= scores.max() - 1e-9]
        assert flat.action(flat_belief) in set(policy.actions[winners].tolist())


def test_the_policy_planner_runs_the_mixed_policy_on_the_camera_in_state_form() -> None:
    search = small_search()
    policy, result = solve_scenario(search, "momdp-sarsop", Budget(time_s=10))
    assert policy.tabular.formulation == "camera-in-state" and result.converged
    assert isinstance(result, MixedSolverResult) and result.mixed is not None
    assert policy.value(search.prior) == pytest.approx(result.lower, abs=1e-9)
    assert policy.action(search.prior) == result.mixed.action(0, np.append(search.prior, 0.0))
    planner = PolicyPlanner(policy)
    for seed in range(5):
        rng = np.random.default_rng(seed)
        truth = sample_truth(search, rng)
        episode = run_episode(search, planner, ModelSensor(search, truth, rng), truth)
        assert episode.steps


def test_the_mixed_solver_refuses_forms_it_cannot_take() -> None:
    with pytest.raises(ConfigurationError, match="camera-in-state"):
        solve_scenario(small_search(motion_per_m=0.0), "momdp-sarsop", Budget(time_s=1))
    mode = SearchModel.from_scenario(default_scenario().model_copy(update={
        "lattice": default_scenario().lattice.model_copy(update={"rows": 2, "cols": 3}),
        "costs": default_scenario().costs.model_copy(update={"motion_per_m": 1.0})}))
    with pytest.raises(ConfigurationError, match="declare"):
        solve_scenario(mode, "momdp-sarsop", Budget(time_s=1))


def test_a_flat_model_without_factors_is_refused() -> None:
    model, _ = camera_model()
    with pytest.raises(ModelError, match="factors"):
        MOMDPSARSOPSolver().solve(model, Budget(time_s=1))
