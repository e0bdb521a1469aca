"""Martingale control variates: the luck of an episode has mean zero under the truth and the detector
noise whatever the planner, and the cross-fitted regression estimator keeps the expectation while it
narrows the interval."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from armsearch.evaluation.controlvariates import FEATURES, FOLDS, MIN_FIT, controlled_values, episode_luck
from armsearch.evaluation.metrics import EpisodeRecord, summarize
from armsearch.evaluation.montecarlo import PlannerSpec, evaluate_planners
from armsearch.search import SEEN, SearchModel
from armsearch.search.detection import NOT_SEEN
from armsearch.search.stopping import rule_stop
from test_evaluation_helpers import (
    ChoicePlanner,
    exact_expectation,
    greedy_choice,
    most_likely_choice,
    tiny_search,
)


@pytest.fixture(scope="module")
def noisy() -> SearchModel:
    return tiny_search(2, 3, q1=0.9, false_alarm=0.05, q2=0.7, absent=0.2, size=(2, 1), orientations=(0, 90),
                       rule="zoom1-positive", max_snapshots=6, name="noisy-box")


def truth_weighted_luck(search: SearchModel, choice: Any, budget: int) -> tuple[np.ndarray, float]:
    """(E[luck], E[snapshots]) with the truth drawn from the prior and every observation from P(o | truth,
    view), by enumerating the episode loop's every path for every truth (not the predictive the luck
    itself uses)."""
    total, snapshots = np.zeros(len(FEATURES)), 0.0

    def rec(truth: int, belief: np.ndarray, steps: list[tuple[int, int]], weight: float) -> None:
        nonlocal total, snapshots
        viewpoint = None if len(steps) == budget else choice(search, belief)
        if viewpoint is None:
            total += weight * np.array(episode_luck(search, search.prior, steps))
            snapshots += weight * len(steps)
            return
        for observation in (SEEN, NOT_SEEN):
            p = float(search.likelihood(viewpoint, observation)[truth])
            if p <= 0:
                continue
            posterior = search.update(belief, viewpoint, observation)
            path = [*steps, (viewpoint, observation)]
            if rule_stop(search, posterior, viewpoint, observation) is not None:
                total += weight * p * np.array(episode_luck(search, search.prior, path))
                snapshots += weight * p * len(path)
            else:
                rec(truth, posterior, path, weight * p)

    for truth, prior in enumerate(search.prior):
        if prior > 0:
            rec(truth, search.prior.copy(), [], float(prior))
    return total, snapshots


@pytest.mark.parametrize("choice", [most_likely_choice, greedy_choice])
def test_luck_has_mean_zero_under_the_truth_and_the_noise(noisy: SearchModel, choice: Any) -> None:
    luck, snapshots = truth_weighted_luck(noisy, choice, budget=6)
    assert np.abs(luck).max() < 1e-12
    assert snapshots == pytest.approx(exact_expectation(noisy, choice, budget=6)[0], abs=1e-12)


def test_luck_of_one_step_is_what_was_seen_minus_what_was_expected(noisy: SearchModel) -> None:
    # one zoom-1 look at block 0: a positive ends the search (features 0), a miss leaves the posterior
    b = noisy.prior
    seen = noisy.likelihood(0, SEEN)
    p = float(b @ seen)
    miss = b * (1 - seen) / (1 - p)
    h = -np.sum(miss[miss > 0] * np.log2(miss[miss > 0]))
    going_on = np.array([1.0, h, h * h])
    assert episode_luck(noisy, b, [(0, SEEN)]) == pytest.approx(tuple(-(1 - p) * going_on))
    assert episode_luck(noisy, b, [(0, NOT_SEEN)]) == pytest.approx(tuple(p * going_on))


def test_an_impossible_observation_is_refused(noisy: SearchModel) -> None:
    certain = tiny_search(1, 3, q1=1.0, false_alarm=0.0, rule="zoom1-positive")
    with pytest.raises(ValueError, match="probability 0"):
        episode_luck(certain, np.array([1.0, 0.0, 0.0, 0.0]), [(1, SEEN)])


@pytest.mark.parametrize("choice", ["most_likely", "greedy"])
def test_controlled_estimate_agrees_with_the_exact_value_and_is_narrower(noisy: SearchModel, choice: str) -> None:
    result = evaluate_planners(noisy, [PlannerSpec(choice, ChoicePlanner, {"choice": choice})], 600, seed=9)
    exact, _ = exact_expectation(noisy, most_likely_choice if choice == "most_likely" else greedy_choice, budget=6)
    (summary,) = result.metrics()
    controlled = summary.controlled["snapshots"]
    assert abs(controlled.mean - exact) < 4 * controlled.std / math.sqrt(600)
    assert controlled.half_width < 0.5 * summary.snapshots.half_width


@pytest.mark.parametrize("choice", ["most_likely", "greedy"])
def test_success_by_the_declarations_probability_agrees_with_the_exact_value(noisy: SearchModel,
                                                                             choice: str) -> None:
    result = evaluate_planners(noisy, [PlannerSpec(choice, ChoicePlanner, {"choice": choice})], 600, seed=5)
    _, exact = exact_expectation(noisy, most_likely_choice if choice == "most_likely" else greedy_choice, budget=6)
    (summary,) = result.metrics()
    controlled = summary.controlled["success"]
    assert abs(controlled.mean - exact) < 4 * controlled.std / math.sqrt(600)
    assert controlled.half_width < summary.success.half_width


def test_paired_controlled_difference_is_narrower_and_agrees() -> None:
    wide = tiny_search(2, 5, q1=0.9, false_alarm=0.05, q2=0.7, absent=0.2, size=(2, 1), orientations=(0, 90),
                       rule="zoom1-positive", max_snapshots=6, name="wide-box")  # paths part: luck unshared
    specs = [PlannerSpec("greedy", ChoicePlanner, {"choice": "greedy"}),
             PlannerSpec("most_likely", ChoicePlanner, {"choice": "most_likely"})]
    result = evaluate_planners(wide, specs, 600, seed=3)
    exact = (exact_expectation(wide, most_likely_choice, budget=6)[0]
             - exact_expectation(wide, greedy_choice, budget=6)[0])
    by_name = {m.planner: m for m in result.metrics(reference="greedy")}
    plain = by_name["most_likely"].versus["snapshots"]
    controlled = by_name["most_likely"].versus_controlled["snapshots"]
    assert abs(controlled.mean - exact) < 4 * controlled.std / math.sqrt(600)
    assert controlled.half_width < 0.25 * plain.half_width
    assert by_name["greedy"].versus_controlled == {}


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(4 * MIN_FIT, 200), k=st.integers(1, 4),
       fold=st.integers(0, FOLDS - 1), delta=st.floats(-100, 100))
def test_a_fold_is_adjusted_independently_of_its_own_values(seed: int, n: int, k: int, fold: int,
                                                            delta: float) -> None:
    rng = np.random.default_rng(seed)
    values, luck, episodes = rng.normal(size=n), rng.normal(size=(n, k)), rng.permutation(n) + 7
    adjusted = controlled_values(values, luck, episodes)
    moved = values.copy()
    inside = episodes % FOLDS == fold
    moved[inside] += delta
    again = controlled_values(moved, luck, episodes)
    assert adjusted is not None and again is not None
    # the fold's own adjustment (value - adjusted) does not move with its values
    np.testing.assert_allclose((moved - again)[inside], (values - adjusted)[inside], atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), intercept=st.floats(-10, 10), n=st.integers(4 * MIN_FIT, 150))
def test_a_value_linear_in_its_luck_is_recovered_exactly(seed: int, intercept: float, n: int) -> None:
    rng = np.random.default_rng(seed)
    luck = rng.normal(size=(n, 3))
    values = intercept + luck @ rng.normal(size=3)
    adjusted = controlled_values(values, luck, np.arange(n))
    assert adjusted is not None
    np.testing.assert_allclose(adjusted, intercept, atol=1e-8)


def test_too_few_episodes_or_no_luck_give_no_controlled_estimate() -> None:
    few = controlled_values(np.zeros(MIN_FIT), np.zeros((MIN_FIT, 3)), np.arange(MIN_FIT))
    assert few is None
    assert controlled_values(np.zeros(200), np.zeros((200, 0)), np.arange(200)) is None

    def record(planner: str, episode: int, luck: tuple[float, ...]) -> EpisodeRecord:
        return EpisodeRecord(planner, episode, 0, "h", "r0c0", 0.9, True, "rule", 3 + episode % 4, 0.0, (1.0,),
                             0.0, luck)

    old = [record(p, e, ()) for p in ("a", "b") for e in range(200)]  # stored before luck was recorded
    for m in summarize(old, reference="a"):  # success needs no luck: only the declarations' probabilities
        assert set(m.controlled) == {"success"}
        assert set(m.versus_controlled) == (set() if m.planner == "a" else {"success"})
    new = [record(p, e, (0.1 * e, 0.0, 0.0)) for p in ("a", "b") for e in range(200)]
    summaries = {m.planner: m for m in summarize(new, reference="a")}
    assert set(summaries["a"].controlled) == {"snapshots", "success"}
    assert summaries["b"].versus_controlled["snapshots"].mean == pytest.approx(0.0)
