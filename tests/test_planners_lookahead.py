"""The online lookahead planner: exact against the finite-horizon values, bounds that hold, local
updates equal to full ones, and searches that end, repeat and beat a naive close-up scan."""

from __future__ import annotations

import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from armsearch.evaluation.episode import ModelSensor, run_episode, sample_truth
from armsearch.planners.base import Decision
from armsearch.planners.leaves import EndLeaf, MaxLeaf, ModeUpperBound, PolicyLeaf, ZeroLeaf
from armsearch.planners.lookahead import LookaheadPlanner
from armsearch.pomdp.errors import ModelError
from armsearch.search import SearchModel, default_scenario, scenario_from_dict
from armsearch.search.offline import solve_scenario
from armsearch.search.onestep import EndValues
from armsearch.search.structured import HOME
from armsearch.search.values import final_rewards, horizon_value
from armsearch.solvers.base import Budget

KINDS = [("mode", "block"), ("declare", "block"), ("declare", "placement")]


def scenario(kind: str = "mode", target: str = "block", *, motion: float = 0.0, absent: float = 0.1,
             rows: int = 2, cols: int = 3, zooms: tuple[int, ...] = (1, 2), false_alarm: float | None = None
             ) -> SearchModel:
    data = default_scenario().model_dump(exclude_none=True)
    data["lattice"] = {**data["lattice"], "rows": rows, "cols": cols}
    data["object"] = {**data["object"], "absent_probability": absent}
    data["zoom"] = [z for z in data["zoom"] if z["level"] in zooms]
    data["detection"]["curve"] = {k: v for k, v in data["detection"]["curve"].items() if int(k) in zooms}
    if false_alarm is not None:
        data["detection"]["false_alarm"] = false_alarm
    data["reward"] = {**data["reward"], "kind": kind, "target": target}
    data["costs"] = {**data["costs"], "motion_per_m": motion}
    return SearchModel.from_scenario(scenario_from_dict(data))


TINY = {(kind, target, motion): scenario(kind, target, motion=motion) for kind, target in KINDS
        for motion in (0.0, 5.0)}
MEDIUM = {(kind, target): scenario(kind, target, rows=7, cols=8, zooms=(1, 2, 3)) for kind, target in KINDS}
BUILT_IN = SearchModel.from_scenario(default_scenario())


def random_belief(search: SearchModel, rng: np.random.Generator, kind: int) -> np.ndarray:
    """Spread out (0), peaked (1), or concentrated on a few neighbouring placements (2)."""
    n_h = search.n_hypotheses
    if kind == 0:
        return rng.dirichlet(np.ones(n_h))
    if kind == 1:
        return rng.dirichlet(np.full(n_h, 0.05))
    b = np.zeros(n_h)
    b[: min(10, n_h - 1)] = rng.random(min(10, n_h - 1)) + 0.01
    b[-1] = 0.01
    return b / b.sum()


# ---------------------------------------------------------------------------- exactness


@pytest.mark.parametrize("key", list(TINY), ids=lambda k: "-".join(map(str, k)))
@pytest.mark.parametrize("depth", [1, 2, 3])
@pytest.mark.parametrize("stop_rule", [False, True], ids=["free", "stop-rule"])
def test_full_tree_with_zero_leaves_is_the_exact_horizon_value(key: tuple, depth: int, stop_rule: bool) -> None:
    search = TINY[key]
    rng = np.random.default_rng(depth)
    for trial in range(3):
        belief = search.prior if trial == 0 else random_belief(search, rng, trial)
        pose = HOME if trial < 2 else int(rng.integers(0, search.n_viewpoints))
        planner = LookaheadPlanner(search, depth=depth, width=None, expansions=None, floor_rollouts=0, leaf=ZeroLeaf(),
                                   stop_rule=stop_rule)
        decision = planner.plan(belief, pose)
        stats = planner.last
        assert stats is not None and stats.depth == depth
        exact = horizon_value(search, belief, depth, pose, stop_rule=stop_rule)
        assert stats.value == pytest.approx(exact, abs=1e-9)
        # the decision is an argmax of the root's Q over {end, every viewpoint}
        assert sorted(stats.viewpoints.tolist()) == list(range(search.n_viewpoints))
        if decision.is_final:
            assert stats.end_value == pytest.approx(stats.value, abs=1e-9)
        else:
            chosen = stats.q_values[list(stats.viewpoints).index(decision.viewpoint)]
            assert chosen == pytest.approx(stats.value, abs=1e-9)


@pytest.mark.parametrize("kind,target", KINDS)
def test_end_values_of_every_posterior_match_the_dense_computation(kind: str, target: str) -> None:
    search = MEDIUM[(kind, target)]
    ends = EndValues(search)
    assert ends.top_k < ends.n_groups  # the untouched maximum really comes from the top list
    likelihood = search.likelihood_table()
    rng = np.random.default_rng(0)
    beliefs = np.stack([random_belief(search, rng, i % 3) for i in range(6)])
    got = ends.successors(beliefs, np.full(6, HOME))
    joint = beliefs[:, None, None, :] * likelihood[None]  # (n, V, 2, H)
    expected = final_rewards(search, joint.reshape(-1, search.n_hypotheses)).max(axis=1).reshape(got.ends.shape)
    np.testing.assert_allclose(got.probabilities, joint.sum(axis=3), atol=1e-12)
    np.testing.assert_allclose(got.ends, expected, rtol=1e-10, atol=1e-12)
    values, groups = ends.values(beliefs)
    table = beliefs @ search.declaration_rewards() if kind == "declare" else None
    np.testing.assert_allclose(values, final_rewards(search, beliefs).max(axis=1), atol=1e-12)
    if table is not None:  # the group reaching F is the best declaration
        np.testing.assert_allclose(table[np.arange(6), groups], table.max(axis=1), atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(key=st.sampled_from(KINDS), seed=st.integers(0, 2**32 - 1), spread=st.integers(0, 2),
       steps=st.integers(1, 6))
def test_local_updates_equal_the_full_computation(key: tuple, seed: int, spread: int, steps: int) -> None:
    """A chain of children built by local updates equals the layer computed afresh from the posterior."""
    search = MEDIUM[key]
    ends = EndValues(search)
    rng = np.random.default_rng(seed)
    belief = random_belief(search, rng, spread)
    layers = ends.layer(belief)
    for _ in range(steps):
        successors = ends.layers_successors(layers, np.array([HOME]))
        v = int(rng.integers(search.n_viewpoints))
        o = int(successors.probabilities[0, v].argmax() if rng.random() < 0.7 else rng.integers(2))
        probability, layers = ends.children(layers, np.array([0]), np.array([v]), np.array([o]))
        assert probability[0] == pytest.approx(successors.probabilities[0, v, o], rel=1e-10)
        belief = search.update(belief, v, o)
        fresh = ends.layer(belief)
        for name in ("beliefs", "excess", "masses", "inside"):
            np.testing.assert_allclose(getattr(layers, name), getattr(fresh, name), rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(ends.layers_successors(layers, np.array([v])).ends,
                                   ends.successors(belief[None], np.array([v])).ends, rtol=1e-9, atol=1e-15)


def test_no_false_alarms_and_views_that_see_everything() -> None:
    """false_alarm = 0 and a view touching every group (top list = all groups) still match."""
    search = scenario("mode", rows=2, cols=3, zooms=(1, 3), false_alarm=0.0)
    ends = EndValues(search)
    likelihood = search.likelihood_table()
    rng = np.random.default_rng(1)
    beliefs = np.stack([random_belief(search, rng, i % 3) for i in range(4)])
    got = ends.successors(beliefs, np.full(4, HOME))
    joint = beliefs[:, None, None, :] * likelihood[None]
    expected = final_rewards(search, joint.reshape(-1, search.n_hypotheses)).max(axis=1).reshape(got.ends.shape)
    np.testing.assert_allclose(got.ends, expected, atol=1e-12)


# ---------------------------------------------------------------------------- bounds


@pytest.mark.parametrize("kind,target", KINDS)
def test_lower_and_upper_trees_bracket_and_deepen_monotonically(kind: str, target: str) -> None:
    search = TINY[(kind, target, 0.0)]
    rng = np.random.default_rng(3)
    for trial in range(3):
        belief = random_belief(search, rng, trial)
        values = []
        for depth in (1, 2, 3):
            planner = LookaheadPlanner(search, depth=depth, width=None, expansions=None, floor_rollouts=0)
            planner.plan(belief, HOME)
            stats = planner.last
            assert stats.value <= stats.upper + 1e-9
            assert stats.value >= stats.end_value - 1e-12  # ending is always an option
            values.append(stats.value)
        # lower-bound leaves that include ending now: a deeper tree is worth at least as much
        assert values[0] <= values[1] + 1e-9 <= values[2] + 2e-9
        if kind == "mode":  # leaves F >= 0 = the horizon value's leaves
            assert values[2] >= horizon_value(search, belief, 3) - 1e-9


def test_bounds_agree_with_offline_solvers() -> None:
    """Our lower bound stays below QMDP's upper bound and PBVI's lower bound below ours."""
    search = TINY[("mode", "block", 0.0)]
    qmdp, _ = solve_scenario(search, "qmdp", Budget(time_s=5))
    pbvi, _ = solve_scenario(search, "pbvi", Budget(time_s=5, max_iterations=15))
    upper_bound = ModeUpperBound(EndValues(search))
    rng = np.random.default_rng(4)
    for trial in range(4):
        belief = search.prior if trial == 0 else random_belief(search, rng, trial % 3)
        planner = LookaheadPlanner(search, depth=3, width=None, expansions=None, floor_rollouts=0, stop_rule=False)
        planner.plan(belief, HOME)
        assert planner.last.value <= qmdp.value(belief) + 1e-7
        assert pbvi.value(belief) <= upper_bound.values(belief[None], np.array([HOME]))[0] + 1e-7
        assert pbvi.value(belief) <= planner.last.upper + 1e-7


@pytest.mark.parametrize("motion", [0.0, 5.0])
def test_policy_leaf_is_the_offline_lookahead(motion: float) -> None:
    """Depth 1 with the offline value function at the leaves is ScenarioPolicy.lookahead_values, for
    either formulation (camera in the action without motion cost, in the state with it)."""
    search = TINY[("mode", "block", motion)]
    policy, _ = solve_scenario(search, "pbvi", Budget(time_s=5, max_iterations=10))
    leaf = PolicyLeaf(policy)
    assert leaf.is_lower_bound
    tabular = policy.tabular
    snapshots = [tabular.snapshot_action(v) for v in range(search.n_viewpoints)]
    rng = np.random.default_rng(5)
    for _ in range(3):
        belief = random_belief(search, rng, 0)
        pose = int(rng.integers(HOME, search.n_viewpoints))
        assert leaf.values(belief[None], np.array([pose]))[0] == pytest.approx(policy.value(belief, pose), abs=1e-9)
        planner = LookaheadPlanner(search, depth=1, width=None, expansions=None, floor_rollouts=0, leaf=leaf,
                                   stop_rule=False)
        planner.plan(belief, pose)
        q = policy.lookahead_values(belief, pose)
        ours = np.empty(search.n_viewpoints)
        ours[planner.last.viewpoints] = planner.last.q_values
        np.testing.assert_allclose(ours, q[snapshots], atol=1e-9)
        assert planner.last.end_value == pytest.approx(q[tabular.final_actions].max(), abs=1e-9)
    # combined with the cheap bound and searched deeper, still a lower bound below QMDP
    qmdp, _ = solve_scenario(search, "qmdp", Budget(time_s=5))
    deeper = LookaheadPlanner(search, depth=2, width=None, expansions=None, floor_rollouts=0,
                              leaf=MaxLeaf(leaf, EndLeaf(EndValues(search))), upper=PolicyLeaf(qmdp), stop_rule=False)
    deeper.plan(search.prior, HOME)
    assert not PolicyLeaf(qmdp).is_lower_bound
    assert policy.value(search.prior, HOME) - 1e-9 <= deeper.last.value <= deeper.last.upper + 1e-9


# ---------------------------------------------------------------------------- decisions and budgets


@pytest.mark.parametrize("kind,target", KINDS)
def test_a_certain_belief_ends_the_search(kind: str, target: str) -> None:
    search = MEDIUM[(kind, target)]
    truth = 7
    belief = np.zeros(search.n_hypotheses)
    belief[truth] = 1.0
    decision = LookaheadPlanner(search).plan(belief, HOME)
    assert decision.is_final
    if kind == "declare":
        assert decision.declaration is not None and search.declaration_correct[truth, decision.declaration]
    else:
        assert decision == Decision()


def test_time_budget_gives_a_valid_decision_from_a_complete_tree() -> None:
    planner = LookaheadPlanner(BUILT_IN, depth=12, width=3, expansions=None, time_budget_s=0.02)
    started = time.perf_counter()
    decision = planner.plan(BUILT_IN.prior, HOME)
    elapsed = time.perf_counter() - started
    assert decision.viewpoint is not None and 0 <= decision.viewpoint < BUILT_IN.n_viewpoints
    assert 1 <= planner.last.depth < 12  # deepened, and stopped by the clock, not by the depth
    assert elapsed < 2.0  # generous: the check is that the budget stops the search at all


def test_node_budget_bounds_the_tree() -> None:
    small = LookaheadPlanner(BUILT_IN, expansions=20)
    small.plan(BUILT_IN.prior, HOME)
    assert small.last.expansions <= 20 and small.last.depth == 2  # depth 3 would need 157 nodes
    with pytest.raises(ModelError, match="depth"):
        LookaheadPlanner(BUILT_IN, depth=0)
    with pytest.raises(ModelError, match="width"):
        LookaheadPlanner(BUILT_IN, width=0)
    with pytest.raises(ModelError, match="entries"):
        small.plan(np.ones(3) / 3, HOME)
    with pytest.raises(ModelError, match="pose"):
        small.plan(BUILT_IN.prior, BUILT_IN.n_viewpoints)


# ---------------------------------------------------------------------------- episodes


class HighestMassCloseUp:
    """The naive searcher: always the zoom-1 view holding the most belief mass."""

    name = "naive"

    def __init__(self, search: SearchModel) -> None:
        self.views = np.flatnonzero(search.viewpoints.level == search.viewpoints.level.min())
        self.in_view = (search.seen_excess[self.views] > 0).astype(float)

    def reset(self) -> None:
        pass

    def plan(self, belief: np.ndarray, pose: int) -> Decision:
        return Decision(viewpoint=int(self.views[np.argmax(self.in_view @ belief)]))


def run(search: SearchModel, planner, seed: int):
    rng = np.random.default_rng(seed)
    truth = sample_truth(search, rng)
    return run_episode(search, planner, ModelSensor(search, truth, rng), truth)


def test_episodes_end_and_repeat_for_a_seed() -> None:
    planner = LookaheadPlanner(BUILT_IN)
    for seed in range(4):
        first = run(BUILT_IN, planner, seed)
        again = run(BUILT_IN, planner, seed)
        assert first.stopped_by in ("rule", "planner")
        assert [s.viewpoint for s in first.steps] == [s.viewpoint for s in again.steps]
        assert first.declaration == again.declaration


def test_declare_episodes_end_with_a_declaration() -> None:
    data = default_scenario().model_dump(exclude_none=True)
    data["reward"] = {**data["reward"], "kind": "declare"}
    search = SearchModel.from_scenario(scenario_from_dict(data))
    episodes = [run(search, LookaheadPlanner(search), seed) for seed in range(6)]
    assert all(e.stopped_by in ("rule", "planner") for e in episodes)
    assert sum(e.correct for e in episodes) >= 5


def test_fewer_snapshots_than_the_naive_close_up_scan() -> None:
    """Paired over 30 seeds (same truth, same random stream): looking wide first pays."""
    planner, naive = LookaheadPlanner(BUILT_IN), HighestMassCloseUp(BUILT_IN)
    ours = [run(BUILT_IN, planner, seed) for seed in range(30)]
    theirs = [run(BUILT_IN, naive, seed) for seed in range(30)]
    assert [e.truth for e in ours] == [e.truth for e in theirs]
    snapshots = np.array([e.snapshots for e in ours])
    naive_snapshots = np.array([e.snapshots for e in theirs])
    assert snapshots.mean() < 0.85 * naive_snapshots.mean()
    assert sum(e.correct for e in ours) >= sum(e.correct for e in theirs)  # and no less often right
    assert max(e.steps[0].zoom for e in ours) > 1  # it does look wide first


def test_focused_policy_leaf_is_exact_at_the_root_posteriors_and_a_lower_bound_below() -> None:
    search = TINY[("mode", "block", 0.0)]
    policy, _ = solve_scenario(search, "pbvi", Budget(time_s=5, max_iterations=10))
    full, focused = PolicyLeaf(policy), PolicyLeaf(policy)
    rng = np.random.default_rng(8)
    belief = random_belief(search, rng, 0)
    focused.begin(belief, HOME)
    assert focused.focused and len(focused._alphas) <= len(full._alphas)
    ends = EndValues(search)
    root = ends.successors(belief[None], np.array([HOME]))
    np.testing.assert_allclose(focused.successor_values(root), full.successor_values(root), atol=1e-12)
    # two steps down the maximum over the kept vectors can only be lower (still a lower bound)
    deeper = np.stack([search.update(belief, v, o) for v in range(search.n_viewpoints) for o in (0, 1)
                       if search.seen_probabilities(belief[None])[0, v] > 0.0][:20])
    poses = np.zeros(len(deeper), dtype=np.int64)
    assert np.all(focused.values(deeper, poses) <= full.values(deeper, poses) + 1e-12)
    planner = LookaheadPlanner(search, leaf=MaxLeaf(EndLeaf(ends), focused))
    assert not planner.plan(belief, HOME).is_final or planner.last.end_value >= planner.last.value - 1e-12


def test_the_floor_keeps_a_large_search_from_ending_at_once() -> None:
    """At 20 x 20 and discount 0.95 ending now is worth 0.26, a greedy search about 30 (measured)."""
    data = default_scenario().model_dump(exclude_none=True)
    data["lattice"] = {**data["lattice"], "rows": 20, "cols": 20}
    search = SearchModel.from_scenario(scenario_from_dict(data))
    bare = LookaheadPlanner(search, floor_rollouts=0)
    assert bare.plan(search.prior, HOME).is_final  # the tree alone cannot see the search pay off
    floored = LookaheadPlanner(search, seed=1)
    decision = floored.plan(search.prior, HOME)
    assert not decision.is_final
    assert floored.last.floor > 10 * floored.last.end_value
    again = LookaheadPlanner(search, seed=1)
    assert again.plan(search.prior, HOME) == decision
    with pytest.raises(ModelError, match="floor_rollouts"):
        LookaheadPlanner(search, floor_rollouts=-1)
