"""Policy evaluation: Monte Carlo against exact values, closed forms, seeding, terminal states."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from armsearch.pomdp.model import TabularPOMDP
from armsearch.pomdp.policy import AlphaVectorPolicy
from armsearch.pomdp.problems import tiger
from armsearch.solvers.backup import point_backup
from armsearch.solvers.policy_value import (
    ModelSampler,
    PolicyEvaluationError,
    default_horizon,
    exact_policy_value,
    monte_carlo,
)
from armsearch.solvers.qmdp_fib_blind import blind_values
from strategies import random_models

LISTEN = AlphaVectorPolicy(np.zeros((1, 2)), np.array([0]))


@pytest.fixture(scope="module")
def tiger_policy() -> AlphaVectorPolicy:
    """A near-optimal Tiger policy: 300 point backups of the blind vectors on a grid of 41 beliefs."""
    model = tiger()
    p = np.linspace(0, 1, 41)
    grid = np.stack([p, 1 - p], axis=1)
    alphas = blind_values(model)
    for _ in range(300):
        alphas, actions, _ = point_backup(model, grid, alphas)
    unique, first = np.unique(alphas, axis=0, return_index=True)
    return AlphaVectorPolicy(unique, actions[first])


def test_always_listen_is_exactly_minus_twenty() -> None:
    exact = exact_policy_value(tiger(), LISTEN)
    assert exact.value == pytest.approx(-1 / (1 - 0.95), abs=1e-9)
    assert exact.error_bound == 0.0  # the listen chain's beliefs merge at 1e-9: the graph closes


def test_always_listen_simulates_the_truncated_geometric_sum() -> None:
    model = tiger()
    evaluation = monte_carlo(model, LISTEN, episodes=50, seed=3)
    horizon = evaluation.horizon
    assert horizon == default_horizon(model)
    # tail below 1e-3 of the reward range: 0.95^H * 100 / 0.05 < 0.11
    assert 0.95**horizon * 100 / 0.05 < 1e-3 * 110 <= 0.95 ** (horizon - 1) * 100 / 0.05
    assert evaluation.mean == pytest.approx(-(1 - 0.95**horizon) / 0.05, abs=1e-9)
    assert evaluation.std == 0.0 and evaluation.ci_low == evaluation.ci_high == evaluation.mean
    assert abs(evaluation.mean - -20.0) <= evaluation.truncation_bound


def test_monte_carlo_interval_contains_the_exact_value(tiger_policy: AlphaVectorPolicy) -> None:
    model = tiger()
    exact = exact_policy_value(model, tiger_policy)
    assert exact.error_bound == 0.0  # listen until confident, open, back to b0: a finite graph
    assert exact.value == pytest.approx(19.3713, abs=5e-4)
    inside = 0
    for seed in range(3):
        evaluation = monte_carlo(model, tiger_policy, episodes=20000, seed=seed)
        slack = evaluation.truncation_bound
        # A 4-standard-error miss would be a 6e-5 event: this cannot fail by chance.
        assert abs(evaluation.mean - exact.value) <= 4 * evaluation.standard_error + slack
        inside += evaluation.ci_low - slack <= exact.value <= evaluation.ci_high + slack
        assert evaluation.ci_high - evaluation.ci_low == pytest.approx(2 * 1.96 * evaluation.standard_error,
                                                                      rel=1e-3)
    assert inside >= 2  # the 95% interval: 3 misses in 3 would be a 1e-4 event, 2 a 7e-3 one


def test_same_seed_same_numbers(tiger_policy: AlphaVectorPolicy) -> None:
    model = tiger()
    first = monte_carlo(model, tiger_policy, episodes=500, seed=11)
    assert monte_carlo(model, tiger_policy, episodes=500, seed=11) == first
    assert monte_carlo(model, tiger_policy, episodes=500, seed=12).mean != first.mean


class _ThresholdPolicy:
    """Listen until the belief in one side reaches ``threshold``, then open the other door (one
    belief at a time, no batch method)."""

    def __init__(self, threshold: float) -> None:
        self.threshold = threshold

    def action(self, belief: np.ndarray) -> int:
        if belief[0] >= self.threshold:
            return 2  # tiger left: open right
        if belief[1] >= self.threshold:
            return 1
        return 0


def test_plain_policy_objects_and_alpha_policies_agree() -> None:
    """The one-belief-at-a-time path and the batched alpha-vector path draw the same episodes."""
    model = tiger()

    class Listen:
        def action(self, belief: np.ndarray) -> int:
            return 0

    plain = monte_carlo(model, Listen(), episodes=200, seed=5)
    assert plain == monte_carlo(model, LISTEN, episodes=200, seed=5)
    # Listening twice in agreement gives b = 0.97; opening then is the classic good policy.
    threshold = _ThresholdPolicy(0.9)
    exact = exact_policy_value(model, threshold)
    assert exact.error_bound == 0.0
    evaluation = monte_carlo(model, threshold, episodes=4000, seed=0)
    assert abs(evaluation.mean - exact.value) <= 4 * evaluation.standard_error + evaluation.truncation_bound


def test_bad_actions_and_arguments_are_refused() -> None:
    model = tiger()

    class Wrong:
        def action(self, belief: np.ndarray) -> int:
            return 7

    with pytest.raises(PolicyEvaluationError, match="action index 7"):
        monte_carlo(model, Wrong(), episodes=10)
    with pytest.raises(PolicyEvaluationError, match="at least 2 episodes"):
        monte_carlo(model, LISTEN, episodes=1)
    with pytest.raises(PolicyEvaluationError, match="another model"):
        monte_carlo(model, AlphaVectorPolicy(np.zeros((1, 3)), [0]), episodes=10)


def test_discount_one_needs_a_horizon() -> None:
    model = tiger(discount=1.0)
    with pytest.raises(PolicyEvaluationError, match="horizon=N"):
        monte_carlo(model, LISTEN, episodes=10)
    with pytest.raises(PolicyEvaluationError, match="discount 1"):
        exact_policy_value(model, LISTEN)
    evaluation = monte_carlo(model, LISTEN, episodes=10, horizon=7)
    assert evaluation.mean == -7.0 and evaluation.horizon == 7


def test_blind_policy_value_equals_its_alpha_vector() -> None:
    model = tiger()
    blind = blind_values(model)
    for action in range(model.n_actions):
        policy = AlphaVectorPolicy(blind[action][None, :], [action])  # always this action
        exact = exact_policy_value(model, policy)
        assert exact.value == pytest.approx(blind[action] @ model.initial_belief, abs=1e-6)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(random_models(max_states=4, max_actions=3, max_observations=2, discount=0.5))
def test_consistent_alpha_policy_is_valued_at_its_alpha(model: TabularPOMDP) -> None:
    """A single blind vector is the value of always taking its action: the evaluation must agree."""
    blind = blind_values(model)
    best = int(np.argmax(blind @ model.initial_belief))
    policy = AlphaVectorPolicy(blind[best][None, :], [best])
    exact = exact_policy_value(model, policy, tolerance=1e-2)
    assert abs(exact.value - blind[best] @ model.initial_belief) <= exact.error_bound + 1e-7
    assert exact.error_bound < 1e-2


@settings(max_examples=20, deadline=None)
@given(random_models(max_states=3, max_actions=2, max_observations=2, discount=0.5), st.integers(0, 2))
def test_truncation_error_bound_holds(model: TabularPOMDP, which: int) -> None:
    action = which % model.n_actions
    policy = AlphaVectorPolicy(np.eye(model.n_states), np.full(model.n_states, action))
    loose = exact_policy_value(model, policy, tolerance=1e-1, max_beliefs=20_000)
    tight = exact_policy_value(model, policy, tolerance=1e-2)
    assert abs(loose.value - tight.value) <= loose.error_bound + tight.error_bound + 1e-9
    assert tight.depth >= loose.depth


def test_too_many_beliefs_is_a_clear_error() -> None:
    model = tiger()
    never_stop = _ThresholdPolicy(2.0)  # listens forever; the chain has ~27 distinct beliefs
    with pytest.raises(PolicyEvaluationError, match=r"more than 10 distinct beliefs.*raise max_beliefs"):
        exact_policy_value(model, never_stop, max_beliefs=10)


def _leaky_chain(start: np.ndarray) -> TabularPOMDP:
    """State 0 leaks into the terminal state 1 with probability 0.3. R(s,a,s',z): +5 for the leak;
    staying pays 2 or 0 by a fair coin observation (expected 1). Rewards at the terminal state (100)
    are never earned: an episode ends when it enters it."""
    transitions = np.array([[[0.7, 0.3], [0.0, 1.0]]])
    observations = np.array([[[0.5, 0.5], [0.5, 0.5]]])
    outcome = np.zeros((1, 2, 2, 2))
    outcome[0, 0, 0] = [2.0, 0.0]
    outcome[0, 0, 1] = [5.0, 5.0]
    outcome[0, 1] = 100.0
    expected = np.einsum("ast,atz,astz->as", transitions, observations, outcome)
    return TabularPOMDP.from_arrays(2, 1, 2, transitions, observations, expected, 0.9, start,
                                    terminal=[False, True], outcome_rewards=outcome)


@pytest.mark.parametrize("alive", [1.0, 0.5])
def test_terminal_states_end_episodes_and_outcome_rewards_are_paid(alive: float) -> None:
    model = _leaky_chain(np.array([alive, 1 - alive]))
    closed_form = alive * (0.3 * 5 + 0.7 * 1) / (1 - 0.9 * 0.7)
    policy = AlphaVectorPolicy(np.zeros((1, 2)), [0])
    exact = exact_policy_value(model, policy)
    assert exact.value == pytest.approx(closed_form, abs=1e-9) and exact.error_bound == 0.0
    evaluation = monte_carlo(model, policy, episodes=20000, seed=1)
    assert abs(evaluation.mean - closed_form) <= 4 * evaluation.standard_error + evaluation.truncation_bound
    assert evaluation.std > 0  # the coin-flip rewards are sampled, not their expectation


def test_belief_dependent_reward_is_paid_at_the_agents_belief() -> None:
    """A rho-POMDP: 'stop' pays 10 max_h b(h) and ends in the zero-reward 'done' state."""
    stay, end = np.eye(3), np.tile([0.0, 0.0, 1.0], (3, 1))
    observe = np.tile([1.0], (2, 3, 1))
    rewards = np.zeros((2, 3))
    belief_rewards = [np.zeros((0, 3)), 10.0 * np.eye(3)[:2]]
    model = TabularPOMDP.from_arrays(3, ["wait", "stop"], 1, [stay, end], observe, rewards, 0.9,
                                     np.array([0.7, 0.3, 0.0]), belief_rewards=belief_rewards)
    stop = AlphaVectorPolicy(np.zeros((1, 3)), [1])
    assert exact_policy_value(model, stop).value == pytest.approx(7.0)
    evaluation = monte_carlo(model, stop, episodes=100, seed=0)
    assert evaluation.mean == pytest.approx(7.0) and evaluation.std == pytest.approx(0.0, abs=1e-12)


@settings(max_examples=25, deadline=None)
@given(random_models(max_states=5, max_actions=2, max_observations=3), st.integers(0, 2**16))
def test_sampler_follows_the_model_rows(model: TabularPOMDP, seed: int) -> None:
    """Inverse-CDF draws never pick a zero-probability entry and match the row frequencies."""
    rng = np.random.default_rng(seed)
    sampler = ModelSampler(model)
    draws = 4000
    state = int(rng.integers(model.n_states))
    action = int(rng.integers(model.n_actions))
    states = np.full(draws, state)
    actions = np.full(draws, action)
    successors = sampler.next_states(states, actions, rng)
    observations = sampler.observations(actions, successors, rng)
    t_row = model.transition_dense[action, state]
    o = model.observation_probs[action]
    assert np.all(t_row[successors] > 0)
    assert np.all(o[successors, observations] > 0)
    frequency = np.bincount(successors, minlength=model.n_states) / draws
    assert np.all(np.abs(frequency - t_row) <= 5 * np.sqrt(t_row * (1 - t_row) / draws) + 1e-12)
    belief = model.initial_belief
    initial = sampler.initial_states(belief, draws, rng)
    assert np.all(belief[initial] > 0)
    per_row = sampler.states(np.tile(belief, (draws, 1)), rng)
    assert np.all(belief[per_row] > 0)
    frequency = np.bincount(per_row, minlength=model.n_states) / draws
    assert np.all(np.abs(frequency - belief) <= 5 * np.sqrt(belief * (1 - belief) / draws) + 1e-12)
