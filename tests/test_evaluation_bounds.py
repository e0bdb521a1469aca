"""The information-theoretic lower bound on expected snapshots: channel capacities with known answers,
the Fano residual, and the bound against exact expectations of real searches (it must never exceed them)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize_scalar

from armsearch.evaluation.information_bound import (
    binary_channel_capacity,
    binary_entropy,
    information_bound,
    information_lower_bound,
    max_correct_hypotheses,
    residual_entropy,
    view_capacities,
)
from armsearch.pomdp.errors import ModelError
from armsearch.search import SearchModel, default_scenario
from test_evaluation_helpers import exact_expectation, greedy_choice, most_likely_choice, tiny_search


def numeric_capacity(low: float, high: float) -> float:
    """max over the input probability of the mutual information, by bounded scalar optimization."""

    def negative_information(p: float) -> float:
        mixed = binary_entropy(p * high + (1 - p) * low)
        return -(mixed - p * binary_entropy(high) - (1 - p) * binary_entropy(low))

    result = minimize_scalar(negative_information, bounds=(0.0, 1.0), method="bounded",
                             options={"xatol": 1e-12})
    return -float(result.fun)


def test_binary_entropy_values() -> None:
    assert binary_entropy(0.0) == 0.0 and binary_entropy(1.0) == 0.0
    assert binary_entropy(0.5) == pytest.approx(1.0)
    assert binary_entropy(0.11) == pytest.approx(-(0.11 * math.log2(0.11) + 0.89 * math.log2(0.89)))


def test_capacities_with_known_closed_forms() -> None:
    assert binary_channel_capacity(0.0, 1.0) == pytest.approx(1.0)  # noiseless look
    assert binary_channel_capacity(0.0, 0.5) == pytest.approx(math.log2(5 / 4))  # Z-channel, p = 1/2
    for p in (0.01, 0.1, 0.3):  # binary symmetric channel: 1 - h(p)
        assert binary_channel_capacity(p, 1 - p) == pytest.approx(1 - binary_entropy(p))
    assert binary_channel_capacity(0.3, 0.3) == 0.0
    assert binary_channel_capacity(0.9, 0.2) == pytest.approx(binary_channel_capacity(0.2, 0.9))


@settings(max_examples=60, deadline=None)
@given(st.floats(0.0, 1.0), st.floats(0.0, 1.0))
def test_capacity_closed_form_is_the_maximum_mutual_information(a: float, b: float) -> None:
    assert binary_channel_capacity(a, b) == pytest.approx(numeric_capacity(min(a, b), max(a, b)), abs=1e-8)


def test_view_capacity_is_the_channel_between_false_alarm_and_best_detection() -> None:
    search = SearchModel.from_scenario(default_scenario())
    capacities = view_capacities(search)
    zoom1 = np.flatnonzero(search.viewpoints.level == 1)
    # a zoom-1 view: 0.95 at distance 0, 0.30 at distance 1, 0.02 out of view -> the extremes 0.02 and 0.95
    assert capacities[zoom1] == pytest.approx(binary_channel_capacity(0.02, 0.95))
    assert capacities.max() == pytest.approx(binary_channel_capacity(0.02, 0.95))
    bound = information_bound(search, 0.95)
    assert bound.capacity_bits == pytest.approx(binary_channel_capacity(0.02, 0.95))
    assert bound.hypotheses == 82 and bound.max_correct == 4  # an interior block is covered by 4 placements


def test_view_capacity_ignores_hypotheses_without_prior() -> None:
    # absent has prior 0: a view that covers every block never sees a false-alarm-rate hypothesis
    search = tiny_search(1, 3, q1=0.9, false_alarm=0.1, q2=0.8)
    view = search.viewpoints.index(1, 2)  # zoom 2 centred on the middle block sees the whole 1x3 table
    assert view_capacities(search)[view] == 0.0
    with_absent = tiny_search(1, 3, q1=0.9, false_alarm=0.1, q2=0.8, absent=0.2)
    assert view_capacities(with_absent)[view] == pytest.approx(binary_channel_capacity(0.1, 0.8))


def test_residual_entropy_is_fano() -> None:
    n = 10
    assert residual_entropy(n, 1, 0.0) == 0.0
    for e in (0.01, 0.1, 0.5):
        assert residual_entropy(n, 1, e) == pytest.approx(binary_entropy(e) + e * math.log2(n - 1))
    assert residual_entropy(n, 4, 0.0) == pytest.approx(2.0)  # a right block still leaves 4 placements open
    values = [residual_entropy(n, 3, e) for e in np.linspace(0, 1, 41)]
    assert np.all(np.diff(values) >= -1e-12)  # no more certain for a larger allowed error
    assert values[-1] == pytest.approx(math.log2(n - 1 + 3))  # saturates at P_e* = (N-1)/(N-1+M)
    assert residual_entropy(1, 1, 0.3) == 0.0


@pytest.mark.parametrize("n", [2, 4, 8])
def test_noiseless_single_cell_looks_need_log2_n_snapshots(n: int) -> None:
    search = tiny_search(1, n)
    bound = information_bound(search, 1.0)
    assert bound.capacity_bits == pytest.approx(1.0)
    assert bound.snapshots == pytest.approx(math.log2(n))
    # the index rule (most probable cell first, Blackwell's rule here) does no better than the bound
    snapshots, success = exact_expectation(search, most_likely_choice, budget=40)
    assert success == pytest.approx(1.0)
    assert snapshots >= bound.snapshots - 1e-12
    if n == 2:  # one perfect look answers a 1-bit question: the bound is attained
        assert snapshots == pytest.approx(bound.snapshots)


def test_the_bound_falls_with_the_required_confidence() -> None:
    search = SearchModel.from_scenario(default_scenario())
    bounds = [information_lower_bound(search, c) for c in (0.0, 0.5, 0.9, 0.99, 1.0)]
    assert np.all(np.diff(bounds) >= 0)
    assert bounds[0] == 0.0  # a blind guess needs no snapshot
    assert bounds[-1] == pytest.approx((math.log2(82) - 2.0) / binary_channel_capacity(0.02, 0.95))


def test_uninformative_views_give_an_infinite_bound() -> None:
    search = tiny_search(1, 3, q1=0.2, false_alarm=0.2)  # P(O1) never depends on where the object is
    assert information_lower_bound(search, 1.0) == math.inf
    assert information_lower_bound(search, 1 / 3) == 0.0  # a guess is right 1/3 of the time anyway


def test_bad_confidence_is_refused() -> None:
    with pytest.raises(ModelError, match="confidence"):
        information_lower_bound(tiny_search(), 1.5)


def test_max_correct_counts_placements_of_positive_prior() -> None:
    assert max_correct_hypotheses(tiny_search(1, 4)) == 1
    assert max_correct_hypotheses(tiny_search(1, 4, size=(2, 1))) == 2  # a middle block: two horizontal pairs
    assert max_correct_hypotheses(tiny_search(3, 3, size=(2, 1), orientations=(0, 90))) == 4


@settings(max_examples=30, deadline=None)
@given(
    shape=st.sampled_from([(1, 2), (1, 3), (2, 2), (1, 4)]),
    size=st.sampled_from([(1, 1), (2, 1)]),
    false_alarm=st.floats(0.0, 0.3),
    gap=st.floats(0.05, 1.0),
    q2=st.none() | st.floats(0.3, 1.0),
    absent=st.sampled_from([0.0, 0.25]),
    confidence=st.floats(0.5, 1.0),
    budget=st.integers(1, 6),
    choice=st.sampled_from([most_likely_choice, greedy_choice]),
)
def test_no_search_beats_the_bound(shape: tuple[int, int], size: tuple[int, int], false_alarm: float,
                                   gap: float, q2: float | None, absent: float, confidence: float,
                                   budget: int, choice: object) -> None:
    """Exact E[snapshots] of real searches (every observation sequence enumerated) is never below the
    bound at the success probability they actually achieve, budget cut-offs included."""
    if size == (2, 1) and shape == (1, 2):
        size = (1, 1)
    q1 = min(1.0, false_alarm + gap)
    search = tiny_search(*shape, q1=q1, false_alarm=false_alarm, q2=q2, absent=absent, size=size,
                         orientations=(0, 90), confidence=confidence, max_snapshots=budget)
    snapshots, success = exact_expectation(search, choice, budget)
    bound = information_lower_bound(search, min(1.0, success))
    assert snapshots >= bound - 1e-9
