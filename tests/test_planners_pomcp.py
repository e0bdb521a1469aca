"""POMCP (with rho-POMCP bags) on the generic tabular POMDP, its search planner, and pomdp_py's POUCT adapter."""

from __future__ import annotations

import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from armsearch.evaluation.episode import ModelSensor, run_episode
from armsearch.planners import PLANNER_NAMES, make_planner
from armsearch.planners.pomcp import POMCP, BeliefRewards, PomcpError, PomcpPlanner, default_max_depth, reward_range
from armsearch.pomdp.errors import ArmsearchError
from armsearch.pomdp.model import TabularPOMDP
from armsearch.pomdp.problems import tiger
from armsearch.search import HOME, SearchModel, default_scenario, scenario_from_dict
from armsearch.search.offline import build_tabular
from armsearch.solvers import make_solver
from armsearch.solvers.base import Budget
from strategies import random_models


@pytest.fixture(scope="module")
def search() -> SearchModel:
    return SearchModel.from_scenario(default_scenario())


def listen_rollout(state: int, rng: np.random.Generator) -> int:
    """Tiger domain knowledge for rollouts: keep listening (a uniform random rollout opens doors at random)."""
    return 0


def exit_or_stay(discount: float = 0.95) -> TabularPOMDP:
    """``exit`` pays 1 and ends the episode; ``stay`` pays 0.5 forever. The end state would pay 5 per step
    if the episode went on, so only a planner that stops at the terminal state prefers ``stay``."""
    transitions = np.array([[[0.0, 1.0], [0.0, 1.0]], [[1.0, 0.0], [0.0, 1.0]]])
    observations = np.ones((2, 2, 1))
    rewards = np.array([[1.0, 5.0], [0.5, 5.0]])
    return TabularPOMDP.from_arrays(("live", "end"), ("exit", "stay"), ("nothing",), transitions, observations,
                                    rewards, discount, np.array([1.0, 0.0]), terminal=[False, True], name="exit")


# ---------------------------------------------------------------------------- tiger


def test_tiger_listens_at_the_uniform_belief_and_opens_after_two_agreeing_listens() -> None:
    # The standard tiger's margin after two agreeing listens is 0.7 (Q 25.08 vs 24.38) for a reward range
    # of 110: POMCP picks either at practical budgets. With a sharper ear (0.95) the margin is 3.5.
    model = tiger(listen_accuracy=0.95)
    listen, open_left, open_right = (model.action_index(a) for a in ("listen", "open-left", "open-right"))
    heard_left_twice = np.array([0.95**2, 0.05**2]) / (0.95**2 + 0.05**2)

    def actions(belief: np.ndarray) -> list[int]:
        return [POMCP(model, simulations=3000, max_depth=10, rollout_policy=listen_rollout, seed=seed).search(belief)
                for seed in range(6)]

    assert actions(np.array([0.5, 0.5])) == [listen] * 6
    assert actions(heard_left_twice).count(open_right) >= 5  # the tiger is behind the left door
    assert actions(heard_left_twice[::-1]).count(open_left) >= 5


def test_tiger_actions_agree_with_the_exact_solver() -> None:
    model = tiger(listen_accuracy=0.95)
    exact = make_solver("exact").solve(model, Budget(time_s=20.0)).policy
    pomcp = POMCP(model, simulations=3000, max_depth=10, rollout_policy=listen_rollout, seed=3)
    chosen = set()
    for left in (0.5, 0.3, 0.7, 0.9999, 0.0001):
        belief = np.array([left, 1.0 - left])
        action = pomcp.search(belief)
        assert action == exact.action(belief), left
        chosen.add(action)
    assert chosen == {0, 1, 2}


def test_depth_one_values_are_the_expected_immediate_rewards() -> None:
    model = tiger()
    belief = np.array([0.8, 0.2])
    pomcp = POMCP(model, simulations=6000, max_depth=1, exploration=1e4, seed=5)
    pomcp.search(belief)
    stats = pomcp.stats
    assert stats is not None and stats.max_depth_reached == 1 and stats.tree_nodes == 1
    expected = model.immediate_rewards(belief)[0]
    # a door pays 10 or -100: the standard error of a mean over n visits is at most 55 / sqrt(n)
    assert np.all(np.abs(stats.root_values - expected) <= 4 * 55 / np.sqrt(stats.root_visits))
    assert stats.root_values[0] == -1.0  # listening always costs exactly 1


# ---------------------------------------------------------------------------- invariants


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(model=random_models(max_states=4, max_actions=3, max_observations=3), simulations=st.integers(1, 120),
       seed=st.integers(0, 2**16), max_depth=st.integers(1, 6))
def test_root_visit_counts_sum_to_the_simulations(model: TabularPOMDP, simulations: int, seed: int,
                                                  max_depth: int) -> None:
    pomcp = POMCP(model, simulations=simulations, max_depth=max_depth, seed=seed)
    action = pomcp.search(model.initial_belief)
    stats = pomcp.stats
    assert stats is not None
    assert int(stats.root_visits.sum()) == stats.simulations == simulations
    assert stats.root_visits[action] > 0 and np.isfinite(stats.root_values[action])
    assert np.all(np.isnan(stats.root_values[stats.root_visits == 0]))
    assert 1 <= stats.tree_nodes <= simulations + 1 and stats.max_depth_reached <= max_depth


@settings(max_examples=15, deadline=None)
@given(model=random_models(max_states=4, max_actions=3, max_observations=2), seed=st.integers(0, 2**16))
def test_a_fixed_seed_reproduces_the_search(model: TabularPOMDP, seed: int) -> None:
    first, second = (POMCP(model, simulations=150, max_depth=5, seed=seed) for _ in range(2))
    assert first.search(model.initial_belief) == second.search(model.initial_belief)
    assert first.stats is not None and second.stats is not None
    np.testing.assert_array_equal(first.stats.root_visits, second.stats.root_visits)
    np.testing.assert_array_equal(first.stats.root_values, second.stats.root_values)
    first.reseed(np.random.default_rng([seed, 1]))
    second.reseed(np.random.default_rng([seed, 1]))
    first.search(model.initial_belief)
    second.search(model.initial_belief)
    np.testing.assert_array_equal(first.stats.root_values, second.stats.root_values)


def assert_consistent_tree(pomcp: POMCP) -> int:
    """Check the last-value-update bookkeeping of every node; return the number of nodes."""
    gamma, count, stack = pomcp.discount, 0, [pomcp.root]
    while stack:
        node = stack.pop()
        count += 1
        below = np.zeros_like(node.child_total)
        for (a, _), child in node.children.items():
            below[a] += child.total
            assert child.visits <= node.action_visits[a]
            stack.append(child)
        np.testing.assert_allclose(node.child_total, below, rtol=1e-9, atol=1e-9)
        total = node.rollout_value + node.reward_sum.sum() + gamma * node.child_total.sum()
        if node.rho is not None:
            total += node.rho @ node.action_visits
        assert node.total == pytest.approx(total, rel=1e-9, abs=1e-9)
        assert node.visits == node.action_visits.sum() + (node is not pomcp.root)
    return count


@settings(max_examples=20, deadline=None)
@given(model=random_models(max_states=4, max_actions=3, max_observations=2), seed=st.integers(0, 2**16))
def test_every_node_value_is_the_mean_of_its_latest_returns(model: TabularPOMDP, seed: int) -> None:
    pomcp = POMCP(model, simulations=200, max_depth=6, seed=seed)
    pomcp.search(model.initial_belief)
    assert assert_consistent_tree(pomcp) == pomcp.stats.tree_nodes


@pytest.mark.parametrize("exact_depth", [0, 2])
def test_bag_values_follow_the_latest_bags(search: SearchModel, exact_depth: int) -> None:
    tabular = build_tabular(search)
    pomcp = POMCP(tabular.pomdp, simulations=300, max_depth=6, exact_depth=exact_depth, exploration=5.0, seed=2)
    pomcp.search(tabular.lift(search.prior, HOME))
    assert assert_consistent_tree(pomcp) == pomcp.stats.tree_nodes
    bags = [child for child in pomcp.root.children.values() if child.bag is not None]
    assert (len(bags) > 0) == (exact_depth == 0)
    for child in bags:  # rho is the bag's current estimate: exact seed (weight 1) plus one state per revisit
        assert child.bag.weight == pytest.approx(child.visits)
        np.testing.assert_allclose(child.rho, child.bag.rewards())


def test_a_time_budget_runs_at_least_one_simulation() -> None:
    model = tiger()
    pomcp = POMCP(model, simulations=None, time_s=1e-9, max_depth=3, seed=0)
    assert 0 <= pomcp.search(model.initial_belief) < 3
    assert pomcp.stats.simulations == pomcp.stats.root_visits.sum() >= 1


def test_particles_are_a_belief() -> None:
    model = tiger()
    from_particles = POMCP(model, simulations=200, max_depth=4, seed=1)
    from_belief = POMCP(model, simulations=200, max_depth=4, seed=1)
    assert from_particles.search(np.array([0, 0, 0, 1])) == from_belief.search(np.array([0.75, 0.25]))
    np.testing.assert_array_equal(from_particles.stats.root_values, from_belief.stats.root_values)


# ---------------------------------------------------------------------------- terminal states, rewards


def test_the_episode_ends_at_a_terminal_state() -> None:
    model = exit_or_stay()
    pomcp = POMCP(model, simulations=400, max_depth=60, seed=0)
    assert model.actions[pomcp.search(model.initial_belief)] == "stay"
    stats = pomcp.stats
    assert stats is not None and stats.root_values[model.action_index("exit")] == 1.0
    states, _ = pomcp.push(np.array([0]), np.ones(1), model.action_index("exit"), 0)
    assert states.size == 0  # a belief is conditioned on the episode not having ended
    with pytest.raises(PomcpError, match="episode has ended"):
        pomcp.search(np.array([0.0, 1.0]))


def test_outcome_rewards_are_paid_on_the_sampled_outcome() -> None:
    base = tiger()
    outcome = np.zeros((3, 2, 2, 2))
    outcome[0, :, :, :] = -1.0
    outcome[0, :, :, 0] = 3.0  # listening and hearing "tiger-left" pays 3
    model = TabularPOMDP.from_arrays(base.states, base.actions, base.observations, base.transition_dense,
                                     base.observation_probs, np.zeros((3, 2)), 0.95, outcome_rewards=outcome)
    belief = np.array([1.0, 0.0])  # hears "tiger-left" with probability 0.85
    pomcp = POMCP(model, simulations=3000, max_depth=1, exploration=1e4, seed=2)
    pomcp.search(belief)
    listen_value = pomcp.stats.root_values[0]
    assert abs(listen_value - (0.85 * 3.0 - 0.15)) < 4 * 2.0 * np.sqrt(0.85 * 0.15 / pomcp.stats.root_visits[0])
    assert pomcp.stats.root_values[1] == 0.0


def test_exploration_defaults_to_the_one_step_reward_range(search: SearchModel) -> None:
    assert reward_range(tiger()) == pytest.approx(110.0)
    mode = build_tabular(search).pomdp  # snapshot -1 + 10 max b, stop 10 max b / (1 - gamma)
    assert reward_range(mode) == pytest.approx(10.0 / (1 - 0.95) + 1.0)
    assert default_max_depth(0.95) == 90 and default_max_depth(1.0) == 100


def test_bad_options_are_refused() -> None:
    model = tiger()
    for options in ({"simulations": None}, {"simulations": 0}, {"time_s": -1.0}, {"max_depth": 0},
                    {"exploration": -1.0}, {"exact_depth": -1}, {"particles": 0}, {"rollout_belief": "up"}):
        with pytest.raises(PomcpError):
            POMCP(model, **options)  # type: ignore[arg-type]
    with pytest.raises(PomcpError, match="non-negative vector of 2"):
        POMCP(model).search(np.array([0.5, 0.3, 0.2]))


# ---------------------------------------------------------------------------- belief rewards


@settings(max_examples=30, deadline=None)
@given(counts=st.lists(st.integers(0, 5), min_size=83, max_size=83).filter(lambda c: sum(c) > 0))
def test_a_bag_holding_the_exact_belief_pays_the_exact_belief_reward(search: SearchModel, counts: list[int]) -> None:
    model = build_tabular(search).pomdp
    rewards = BeliefRewards(model)
    assert rewards.n_groups == 1  # the snapshots' and stop's mode vectors are multiples of one set
    counts_array = np.array([*counts, 0], dtype=float)  # no mass on ``done``
    belief = counts_array / counts_array.sum()
    exact = model.immediate_rewards(belief)[0] - model.rewards @ belief
    particles = np.repeat(np.arange(84), counts_array.astype(int))
    np.testing.assert_allclose(rewards.rewards_of(particles), exact, rtol=1e-12)
    np.testing.assert_allclose(rewards.rewards_at(belief), exact, rtol=1e-12)
    bag = rewards.bag()
    for s in np.random.default_rng(0).permutation(particles):
        bag.add(int(s))
    np.testing.assert_allclose(bag.rewards(), exact, rtol=1e-12)
    weighted = rewards.bag()
    weighted.add_many(np.flatnonzero(belief), belief[belief > 0])
    np.testing.assert_allclose(weighted.rewards(), exact, rtol=1e-12)


@settings(max_examples=30, deadline=None)
@given(model=random_models(max_states=5, max_actions=2, max_observations=3), seed=st.integers(0, 2**16))
def test_a_pushed_particle_set_is_the_bayes_update(model: TabularPOMDP, seed: int) -> None:
    rng = np.random.default_rng(seed)
    belief = rng.dirichlet(np.ones(model.n_states))
    pomcp = POMCP(model, simulations=1)
    for a in range(model.n_actions):
        for o in range(model.n_observations):
            states, weights = pomcp.push(np.arange(model.n_states), belief, a, o)
            pushed = np.bincount(states, weights=weights, minlength=model.n_states)
            bayes = (belief @ model.transition_dense[a]) * model.observation_probs[a, :, o]
            np.testing.assert_allclose(pushed, bayes, atol=1e-12)


def test_the_root_pays_the_exact_belief_reward(search: SearchModel) -> None:
    tabular = build_tabular(search)
    rng = np.random.default_rng(4)
    belief = tabular.lift(rng.dirichlet(np.full(search.n_hypotheses, 0.3)), HOME)
    pomcp = POMCP(tabular.pomdp, simulations=400, max_depth=1, seed=0)
    pomcp.search(belief)
    visited = pomcp.stats.root_visits > 0
    # every snapshot costs exactly 1 and stop nothing, so at depth 1 the values are exact
    np.testing.assert_allclose(pomcp.stats.root_values[visited],
                               tabular.pomdp.immediate_rewards(belief)[0][visited], rtol=1e-12)


@pytest.mark.parametrize("options", [{"exact_depth": 0}, {"exact_depth": None}, {"rollout_belief": "frozen"},
                                     {"particles": 4, "exact_depth": 0}])
def test_every_belief_estimator_searches_the_scenario(search: SearchModel, options: dict) -> None:
    tabular = build_tabular(search)
    pomcp = POMCP(tabular.pomdp, simulations=150, max_depth=8, seed=1, **options)
    action = pomcp.search(tabular.lift(search.prior, HOME))
    assert 0 <= action < tabular.pomdp.n_actions and pomcp.stats.root_visits.sum() == 150


# ---------------------------------------------------------------------------- the search planner


def test_the_planner_runs_an_episode_of_the_built_in_scenario(search: SearchModel) -> None:
    planner = make_planner("pomcp", search, simulations=60, max_depth=8, seed=3)
    assert isinstance(planner, PomcpPlanner) and planner.name == "pomcp"
    decisions = []

    class Recording:
        name = "recording"

        def reset(self) -> None:
            planner.reset()

        def plan(self, belief: np.ndarray, pose: int) -> object:
            decision = planner.plan(belief, pose)
            decisions.append(decision)
            return decision

    truth = 17
    episode = run_episode(search, Recording(), ModelSensor(search, truth, np.random.default_rng(0)), truth,
                          max_snapshots=12)  # type: ignore[arg-type]
    assert 1 <= len(decisions) <= 12 and episode.snapshots <= 12
    for decision in decisions:
        assert decision.is_final or 0 <= decision.viewpoint < search.n_viewpoints
        assert decision.declaration is None  # the mode reward's stop declares the most probable block
    assert [step.viewpoint for step in episode.steps] == [d.viewpoint for d in decisions if not d.is_final]


def test_the_planner_is_reproducible_after_reseed(search: SearchModel) -> None:
    first, second = (PomcpPlanner(search, simulations=40, max_depth=6, seed=9) for _ in range(2))
    first.reseed(np.random.default_rng([1, 2, 3]))
    first.reset()
    second.reseed(np.random.default_rng([1, 2, 3]))
    belief = search.prior
    assert [first.plan(belief, HOME) for _ in range(3)] == [second.plan(belief, HOME) for _ in range(3)]


def test_the_planner_declares_under_the_declare_reward() -> None:
    data = default_scenario().model_dump(exclude_none=True)
    data["reward"] = {**data["reward"], "kind": "declare"}
    search = SearchModel.from_scenario(scenario_from_dict(data))
    tabular = build_tabular(search)
    certain = np.zeros(search.n_hypotheses)
    certain[5] = 1.0
    decision = PomcpPlanner(search, simulations=400, max_depth=3, seed=0).plan(certain, HOME)
    assert decision.is_final and decision.declaration is not None
    assert search.declaration_correct[5, decision.declaration]
    assert tabular.pomdp.n_actions == search.n_viewpoints + len(search.declaration_names)


def test_the_registry_lists_the_online_planners_after_the_offline_policy() -> None:
    assert PLANNER_NAMES[:6] == ("policy", "lookahead", "rollout", "infogain", "pomcp", "pouct")


# ---------------------------------------------------------------------------- pomdp_py's POUCT


def test_pouct_without_pomdp_py_says_how_to_install_it(search: SearchModel, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "pomdp_py", None)  # makes ``import pomdp_py`` raise ImportError
    with pytest.raises(ArmsearchError, match=r"pip install armsearch\[pomdp-py\]"):
        make_planner("pouct", search)


def test_pouct_listens_on_tiger_at_the_uniform_belief() -> None:
    pytest.importorskip("pomdp_py")
    from armsearch.planners.pouct import POUCTAdapter

    model = tiger()
    adapter = POUCTAdapter(model, simulations=1500, max_depth=6, seed=0)
    assert model.actions[adapter.search(np.array([0.5, 0.5]))] == "listen"
    assert adapter.last_simulations == 1500
    assert adapter.last_values["listen"] > max(adapter.last_values["open-left"], adapter.last_values["open-right"])
    again = POUCTAdapter(model, simulations=1500, max_depth=6, seed=0)
    again.search(np.array([0.5, 0.5]))
    assert again.last_values == adapter.last_values


def test_pouct_splits_stop_into_claims_and_runs_the_scenario(search: SearchModel) -> None:
    pytest.importorskip("pomdp_py")
    from armsearch.planners.pouct import PouctModel

    tabular = build_tabular(search)
    pouct_model = PouctModel(tabular.pomdp, np.random.default_rng(0))
    stop = tabular.pomdp.action_index("stop")
    claims = [p for p in pouct_model.plan if p.base == stop]
    assert len(claims) == search.n_hypotheses and len(pouct_model.plan) == search.n_viewpoints + len(claims)
    belief = tabular.lift(search.prior, HOME)
    pouct_model.set_root_belief(belief)
    best_claim = max(sum(belief[s] * pouct_model.reward(s, i, tabular.done_state) for s in range(len(belief)))
                     for i, p in enumerate(pouct_model.plan) if p.base == stop)
    assert best_claim == pytest.approx(tabular.pomdp.immediate_rewards(belief)[0][stop])
    assert len(pouct_model.rollout_actions) == tabular.pomdp.n_actions  # one per tabular action

    planner = make_planner("pouct", search, simulations=300, max_depth=6, seed=1)
    certain = np.zeros(search.n_hypotheses)
    certain[7] = 1.0
    assert planner.plan(certain, HOME).is_final  # claiming the known placement pays correct / (1 - gamma)
    truth = 40
    episode = run_episode(search, planner, ModelSensor(search, truth, np.random.default_rng(1)), truth,
                          max_snapshots=3)
    assert episode.snapshots <= 3
    assert all(0 <= step.viewpoint < search.n_viewpoints for step in episode.steps)
