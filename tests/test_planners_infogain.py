"""The two-step information lookahead: its scores against a brute-force expansion, greedy at weight 0."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from armsearch.planners import make_planner
from armsearch.planners.heuristics import GreedyPlanner
from armsearch.planners.infogain import InformationLookaheadPlanner
from armsearch.pomdp.belief import entropy
from armsearch.pomdp.errors import ModelError
from armsearch.search import SEEN, SearchModel, default_scenario, scenario_from_dict
from armsearch.search.detection import NOT_SEEN
from armsearch.search.onestep import entropies
from armsearch.search.stopping import block_marginals
from armsearch.search.structured import HOME

BUILT_IN = SearchModel.from_scenario(default_scenario())


def small(rule: str = "zoom1-positive", motion: float = 0.0) -> SearchModel:
    data: dict[str, Any] = default_scenario().model_dump(exclude_none=True)
    data["lattice"] = {**data["lattice"], "rows": 3, "cols": 4}
    data["object"] = {**data["object"], "absent_probability": 0.1}
    data["stop"] = {**data["stop"], "rule": rule}
    data["costs"] = {**data["costs"], "motion_per_m": motion}
    return SearchModel.from_scenario(scenario_from_dict(data, source="<small>"))


def brute_force_scores(search: SearchModel, belief: np.ndarray, pose: int, weight: float) -> np.ndarray:
    """The module docstring's formula, one viewpoint and observation at a time with SearchModel.update."""
    greedy = GreedyPlanner(search)
    ends_by_rule = search.scenario is None or search.scenario.stop.rule == "zoom1-positive"
    lowest = search.viewpoints.level.min()
    gain = greedy.information_gain(belief)
    out = np.full(search.n_viewpoints, -np.inf)
    for v in range(search.n_viewpoints):
        if gain[v] < greedy.min_gain_bits:
            continue
        p_seen = float(belief @ search.likelihood(v, SEEN))
        future = 0.0
        for observation, p in ((SEEN, p_seen), (NOT_SEEN, 1.0 - p_seen)):
            if p <= 0:
                continue
            posterior = search.update(belief, v, observation)
            if observation == SEEN and ends_by_rule and search.viewpoints.level[v] == lowest:
                right = float(block_marginals(search, posterior)[search.viewpoints.centre[v]])
                value = right * entropy(posterior) - (1 - right) * entropy(belief)
            else:
                value = float(greedy.information_gain(posterior).max())
            future += p * value
        cost = search.snapshot_cost + search.motion_cost_per_m * float(search.travel_m(pose, v))
        out[v] = (gain[v] + weight * future) / cost
    return out


@pytest.mark.parametrize(("rule", "motion"), [("zoom1-positive", 0.0), ("confidence", 0.0), ("zoom1-positive", 4.0)])
def test_scores_equal_the_brute_force_expansion(rule: str, motion: float) -> None:
    search = small(rule, motion)
    planner = InformationLookaheadPlanner(search, weight=0.7, candidates=None)
    rng = np.random.default_rng(3)
    for belief in (search.prior, rng.dirichlet(np.ones(search.n_hypotheses) * 0.3)):
        for pose in (HOME, 2):
            np.testing.assert_allclose(planner.scores(belief, pose), brute_force_scores(search, belief, pose, 0.7),
                                       rtol=1e-9, atol=1e-12)


def test_the_end_credit_applies_only_under_the_zoom1_positive_rule() -> None:
    ends, goes_on = small("zoom1-positive"), small("confidence")
    belief = ends.prior
    close_ups = np.flatnonzero(ends.viewpoints.level == 1)
    lookahead_ends = InformationLookaheadPlanner(ends, candidates=None).scores(belief, HOME)
    lookahead_on = InformationLookaheadPlanner(goes_on, candidates=None).scores(belief, HOME)
    wider = ends.viewpoints.level > 1
    np.testing.assert_allclose(lookahead_ends[wider], lookahead_on[wider])
    assert not np.allclose(lookahead_ends[close_ups], lookahead_on[close_ups])


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.05, 2.0))
def test_weight_zero_is_greedy(seed: int, concentration: float) -> None:
    belief = np.random.default_rng(seed).dirichlet(np.full(BUILT_IN.n_hypotheses, concentration))
    pose = int(np.random.default_rng(seed + 1).integers(-1, BUILT_IN.n_viewpoints))
    assert (InformationLookaheadPlanner(BUILT_IN, weight=0.0).plan(belief, pose)
            == GreedyPlanner(BUILT_IN).plan(belief, pose))


def test_candidates_per_zoom_keep_the_best_and_bound_the_work() -> None:
    full = InformationLookaheadPlanner(BUILT_IN, candidates=None).scores(BUILT_IN.prior, HOME)
    pruned = InformationLookaheadPlanner(BUILT_IN, candidates=4).scores(BUILT_IN.prior, HOME)
    kept = np.isfinite(pruned)
    assert kept.sum() <= 4 * len(np.unique(BUILT_IN.viewpoints.level))
    np.testing.assert_allclose(pruned[kept], full[kept])
    assert int(np.argmax(pruned)) == int(np.argmax(full))


def test_ends_when_nothing_is_worth_a_snapshot() -> None:
    certain = np.zeros(BUILT_IN.n_hypotheses)
    certain[5] = 1.0
    assert InformationLookaheadPlanner(BUILT_IN).plan(certain, HOME).is_final
    assert entropies(certain[None, :])[0] == 0.0


def test_bad_options_are_refused() -> None:
    with pytest.raises(ModelError, match="weight"):
        InformationLookaheadPlanner(BUILT_IN, weight=-1.0)
    with pytest.raises(ModelError, match="candidates"):
        InformationLookaheadPlanner(BUILT_IN, candidates=0)
    assert isinstance(make_planner("infogain", BUILT_IN, weight=0.5), InformationLookaheadPlanner)
