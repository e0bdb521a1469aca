"""The rollout planner: the greedy base policy's cost-to-go by its observation tree (default) or simulated
with common random numbers across candidates."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from armsearch.evaluation.episode import ModelSensor, run_episode, sample_truth
from armsearch.planners.heuristics import GreedyPlanner
from armsearch.planners.rollout import RolloutPlanner
from armsearch.pomdp.errors import ModelError
from armsearch.search import SearchModel, default_scenario, scenario_from_dict
from armsearch.search.detection import SEEN
from armsearch.search.onestep import entropies, snapshot_costs
from armsearch.search.structured import HOME

BUILT_IN = SearchModel.from_scenario(default_scenario())


def test_candidates_include_the_base_choice_and_each_zoom() -> None:
    planner = RolloutPlanner(BUILT_IN, candidates=2, rollouts=8)
    candidates = planner._candidates(BUILT_IN.prior, HOME)
    assert candidates[0] == GreedyPlanner(BUILT_IN).plan(BUILT_IN.prior, HOME).viewpoint
    levels = set(BUILT_IN.viewpoints.level[candidates].tolist())
    assert levels == set(np.unique(BUILT_IN.viewpoints.level).tolist())
    assert len(set(candidates.tolist())) == len(candidates)


def test_sampled_choice_minimizes_the_simulated_cost_and_is_reproducible() -> None:
    first = RolloutPlanner(BUILT_IN, estimator="sampled", rollouts=16, margin=None, seed=4)
    again = RolloutPlanner(BUILT_IN, estimator="sampled", rollouts=16, margin=None, seed=4)
    decision = first.plan(BUILT_IN.prior, HOME)
    assert again.plan(BUILT_IN.prior, HOME) == decision
    costs = first.last_costs
    assert decision.viewpoint == min(costs, key=costs.get)
    # every simulated search pays at least one snapshot and at most the horizon
    assert all(BUILT_IN.snapshot_cost <= c <= first.horizon * BUILT_IN.snapshot_cost for c in costs.values())
    # with the default margin it leaves greedy's choice only for a candidate that costs less
    cautious = RolloutPlanner(BUILT_IN, estimator="sampled", rollouts=16, seed=4)
    choice = cautious.plan(BUILT_IN.prior, HOME).viewpoint
    base = GreedyPlanner(BUILT_IN).plan(BUILT_IN.prior, HOME).viewpoint
    assert choice == base or cautious.last_costs[choice] < cautious.last_costs[base]


def test_simulated_cost_matches_greedy_episodes() -> None:
    """One candidate (greedy's first choice) simulated M times = greedy's mean snapshots, within noise."""
    planner = RolloutPlanner(BUILT_IN, estimator="sampled", rollouts=400, seed=1)
    greedy = GreedyPlanner(BUILT_IN)
    first = np.array([greedy.plan(BUILT_IN.prior, HOME).viewpoint])
    simulated = planner.simulate(BUILT_IN.prior, HOME, first)[0]
    rng = np.random.default_rng(2)
    snapshots = []
    for _ in range(400):
        truth = sample_truth(BUILT_IN, rng)
        episode = run_episode(BUILT_IN, greedy, ModelSensor(BUILT_IN, truth, rng), truth, max_snapshots=planner.horizon)
        snapshots.append(episode.snapshots)
    spread = 4.0 * np.std(snapshots) / np.sqrt(len(snapshots)) * np.sqrt(2.0)
    assert abs(simulated - np.mean(snapshots)) < spread


def test_confidence_rule_episodes_end_confident() -> None:
    data = default_scenario().model_dump(exclude_none=True)
    data["stop"] = {**data["stop"], "rule": "confidence", "confidence": 0.9}
    search = SearchModel.from_scenario(scenario_from_dict(data))
    planner = RolloutPlanner(search, rollouts=8, seed=0)
    rng = np.random.default_rng(0)
    for _ in range(3):
        truth = sample_truth(search, rng)
        episode = run_episode(search, planner, ModelSensor(search, truth, rng), truth)
        assert episode.stopped_by in ("rule", "budget")
        if episode.stopped_by == "rule":
            assert episode.declaration.probability >= 0.9


def test_bad_options_are_refused() -> None:
    with pytest.raises(ModelError, match="rollouts"):
        RolloutPlanner(BUILT_IN, rollouts=0)
    with pytest.raises(ModelError, match="horizon"):
        RolloutPlanner(BUILT_IN, horizon=0)
    with pytest.raises(ModelError, match="pose"):
        RolloutPlanner(BUILT_IN).plan(BUILT_IN.prior, BUILT_IN.n_viewpoints)


def test_an_unreachable_margin_is_the_greedy_policy_when_sampled() -> None:
    cautious = RolloutPlanner(BUILT_IN, estimator="sampled", rollouts=8, margin=1e9, seed=3)
    greedy = GreedyPlanner(BUILT_IN)
    rng = np.random.default_rng(5)
    truth = sample_truth(BUILT_IN, rng)
    episode = run_episode(BUILT_IN, cautious, ModelSensor(BUILT_IN, truth, rng), truth)
    for step, belief in zip(episode.steps, [BUILT_IN.prior] + [s.belief for s in episode.steps], strict=False):
        pose = HOME if step.index == 0 else episode.steps[step.index - 1].viewpoint
        assert step.viewpoint == greedy.plan(belief, pose).viewpoint


def test_declarations_are_judged_against_each_row_truth() -> None:
    planner = RolloutPlanner(BUILT_IN, rollouts=4)
    closeups = np.flatnonzero(BUILT_IN.viewpoints.level == BUILT_IN.viewpoints.level.min())
    view = int(closeups[0])
    block = int(BUILT_IN.viewpoints.centre[view])
    covering = np.flatnonzero(BUILT_IN.placements.membership.toarray()[:, block] > 0)
    elsewhere = np.flatnonzero(BUILT_IN.placements.membership.toarray()[:, block] == 0)
    truth = np.array([covering[0], elsewhere[0], BUILT_IN.absent_index])
    beliefs = np.tile(BUILT_IN.prior, (3, 1))
    wrong = planner._wrong(beliefs, truth, np.ones(3, dtype=bool), np.full(3, view))
    assert wrong.tolist() == [False, True, True]


# ---------------------------------------------------------------------------- the tree estimator


def _small(rule: str, motion: float = 0.0, drift: bool = False) -> SearchModel:
    data = default_scenario().model_dump(exclude_none=True)
    data["lattice"] = {**data["lattice"], "rows": 3, "cols": 4}
    data["object"] = {**data["object"], "absent_probability": 0.1}
    data["stop"] = {**data["stop"], "rule": rule, "confidence": 0.9}
    data["costs"] = {**data["costs"], "motion_per_m": motion}
    if drift:
        data["costs"] |= {"time_per_s": 1.0}
        data["timing"] = {"camera_speed_m_s": 0.5, "decision_s": 0.05}
        data["motion"] = {"kind": "drift", "speeds_m_s": [0.01, 0.04], "slip": 0.1, "resolution": 2}
    return SearchModel.from_scenario(scenario_from_dict(data))


def _brute_q(search: SearchModel, planner: RolloutPlanner, belief: np.ndarray, pose: int, view: int,
             left: int) -> float:
    """Q(view) by recursion over both observations, the base policy being GreedyPlanner.plan itself and the
    drift (for a moving object) the model's own prediction before each picture."""
    greedy = GreedyPlanner(search)
    rule = search.scenario.stop.rule
    closeup = search.viewpoints.level == search.viewpoints.level.min()
    member = search.hypothesis_blocks.toarray() > 0  # (H, N)
    penalty, confidence = planner.wrong_penalty, search.scenario.stop.confidence

    def gone(b: np.ndarray) -> float:
        return 0.0 if search.gone_index is None else float(b[search.gone_index])

    def declared_wrong(b: np.ndarray) -> float:
        right = max((member.T.astype(float) @ b).max(), b[search.absent_index])
        return 1.0 if gone(b) > right else 1.0 - right

    def ends(b: np.ndarray) -> bool:
        marginals = member.T.astype(float) @ b
        if rule == "zoom1-positive":
            return b[search.absent_index] + gone(b) >= confidence
        return max(marginals.max(), b[search.absent_index], gone(b)) >= confidence

    def value(b: np.ndarray, p: int, k: int) -> float:
        if k == 0 and not search.is_static and not ends(b):
            return penalty  # a moving object is not pushed after the budget
        if ends(b) or k == 0:
            return penalty * declared_wrong(b)
        decision = greedy.plan(b, p)
        if decision.is_final:
            return penalty * declared_wrong(b)
        return q(b, p, int(decision.viewpoint), k)

    def q(b: np.ndarray, p: int, v: int, k: int) -> float:
        total = float(snapshot_costs(search, p, np.array([v]))[0])
        at_picture = search.transition(b, p, v)
        for o in (SEEN, 1 - SEEN):
            joint = at_picture * search.likelihood(v, o)
            p_o = joint.sum()
            if p_o <= 0:
                continue
            post = joint / p_o
            if o == SEEN and rule == "zoom1-positive" and closeup[v]:
                covered = member[:, search.viewpoints.centre[v]]
                total += p_o * penalty * (1.0 - post[covered].sum())
            else:
                total += p_o * value(post, v, k - 1)
        return total

    return q(belief, pose, view, left)


@settings(max_examples=16, deadline=None)
@given(seed=st.integers(0, 10_000), rule=st.sampled_from(["zoom1-positive", "confidence"]),
       kind=st.sampled_from(["free", "motion cost", "drift"]))
def test_tree_values_equal_a_brute_force_expansion_of_the_base_policy(seed: int, rule: str, kind: str) -> None:
    search = _small(rule, 4.0 if kind == "motion cost" else 0.0, drift=kind == "drift")
    planner = RolloutPlanner(search, min_weight=1e-15, max_nodes=10**6, horizon=5)
    rng = np.random.default_rng(seed)
    belief = rng.dirichlet(np.full(search.n_hypotheses, 0.5)) if seed % 2 else search.prior.copy()
    pose = HOME if seed % 3 == 0 else int(rng.integers(search.n_viewpoints))
    views = planner._candidates(belief, pose)
    tree = planner.tree_values(belief, pose, views, steps_left=3)
    brute = [_brute_q(search, planner, belief, pose, int(v), 4) for v in views]
    np.testing.assert_allclose(tree, brute, rtol=1e-9, atol=1e-9)


def test_pruned_branches_are_charged_their_entropy() -> None:
    """With every child below min_weight, J_base(b) is the base policy's first snapshot plus
    leaf_per_bit snapshots per bit of each posterior's entropy."""
    search = _small("zoom1-positive")
    planner = RolloutPlanner(search, min_weight=0.999, leaf_per_bit=2.0)
    b = search.prior
    view = int(GreedyPlanner(search).plan(b, HOME).viewpoint)
    assert search.viewpoints.level[view] > search.viewpoints.level.min()  # its positive does not end the search
    expected = search.snapshot_cost
    for o in (SEEN, 1 - SEEN):
        joint = b * search.likelihood(view, o)
        expected += joint.sum() * 2.0 * search.snapshot_cost * entropies((joint / joint.sum())[None, :])[0]
    cost = planner.base_costs(b[None, :], np.ones(1), np.array([HOME]), np.zeros(1, dtype=np.int64), 1, 5)
    assert cost[0] == pytest.approx(expected, rel=1e-12)


def test_tree_choice_is_the_cheapest_candidate_and_greedy_on_ties() -> None:
    planner = RolloutPlanner(BUILT_IN)
    decision = planner.plan(BUILT_IN.prior, HOME)
    costs = planner.last_costs
    base = GreedyPlanner(BUILT_IN).plan(BUILT_IN.prior, HOME).viewpoint
    assert decision.viewpoint == min(costs, key=costs.get) or costs[decision.viewpoint] == costs[base]
    assert costs[decision.viewpoint] <= costs[base]
    # the default price of a wrong declaration is the scenario's correct - wrong reward
    assert planner.wrong_penalty == BUILT_IN.declare_correct - BUILT_IN.declare_wrong


def test_tree_options_are_checked() -> None:
    for options, word in (({"estimator": "exact"}, "estimator"), ({"min_weight": 0.0}, "min_weight"),
                          ({"max_nodes": 0}, "max_nodes"), ({"leaf_per_bit": -1.0}, "leaf_per_bit"),
                          ({"wrong_penalty": float("nan")}, "wrong_penalty")):
        with pytest.raises(ModelError, match=word):
            RolloutPlanner(BUILT_IN, **options)
