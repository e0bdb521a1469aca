"""Shared helpers of the evaluation tests (tiny scenarios, simple planners, exact expectations),
with tests of the helpers themselves. Imported by the other ``test_evaluation_*`` files."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from armsearch.planners.base import Decision
from armsearch.search import SEEN, SearchModel, default_scenario, scenario_from_dict
from armsearch.search.detection import NOT_SEEN
from armsearch.search.stopping import Declaration, best_declaration, is_correct, rule_stop


def tiny_search(rows: int = 1, cols: int = 4, *, q1: float = 1.0, false_alarm: float = 0.0,
                absent: float = 0.0, size: tuple[int, int] = (1, 1), orientations: tuple[int, ...] = (0,),
                q2: float | None = None,
                rule: str = "confidence", confidence: float = 1.0, max_snapshots: int = 40,
                name: str = "tiny") -> SearchModel:
    """A small scenario: zoom 1 = single-block views with P(O1) = q1 at distance 0 (and the false-alarm
    rate elsewhere); with ``q2``, a zoom 2 of 3x3 views detecting anything in view with q2."""
    data: dict[str, Any] = default_scenario().model_dump(exclude_none=True)
    data["name"] = name
    data["lattice"] = {"rows": rows, "cols": cols, "block_m": 0.05}
    data["object"] = {"size_blocks": list(size), "orientations": list(orientations),
                      "absent_probability": absent}
    zooms = [{"level": 1, "view_blocks": 1, "height_m": 0.1}]
    curve: dict[str, Any] = {"1": [[0.0, q1]]}
    if q2 is not None:
        zooms.append({"level": 2, "view_blocks": 3, "height_m": 0.25})
        curve["2"] = [[1.5, q2]]
    data["zoom"] = zooms
    data["detection"] = {"false_alarm": false_alarm, "curve": curve}
    data["viewpoints"] = {"reduction": "none"}
    data["stop"] = {"rule": rule, "confidence": confidence, "max_snapshots": max_snapshots}
    data["prior"] = {}
    return SearchModel.from_scenario(scenario_from_dict(data, source="<tiny test scenario>"))


# ---------------------------------------------------------------------------- planners (module level)


def zoom1_views(search: SearchModel) -> np.ndarray:
    """Viewpoint index of the zoom-1 view of every block (-1 if none)."""
    out = np.full(search.lattice.n_blocks, -1, dtype=np.int64)
    lowest = int(search.viewpoints.level.min())
    ids = np.flatnonzero(search.viewpoints.level == lowest)
    out[search.viewpoints.centre[ids]] = ids
    return out


def most_likely_choice(search: SearchModel, belief: np.ndarray) -> int | None:
    """The zoom-1 view of the block most likely covered (lowest index on ties); None when nothing is left
    to find (every placement has belief 0)."""
    marginals = search.placements.membership.T @ belief[: search.placements.n_placements]
    if marginals.max() <= 0:
        return None
    return int(zoom1_views(search)[int(np.argmax(marginals))])


def greedy_choice(search: SearchModel, belief: np.ndarray) -> int | None:
    """The snapshot of largest one-step information gain; None when none gains anything."""
    seen = search.likelihood_table()[:, 0, :]  # (V, H)
    p = seen @ belief

    def h(x: np.ndarray) -> np.ndarray:
        x = np.clip(x, 1e-300, 1.0)
        y = np.clip(1.0 - x, 1e-300, 1.0)
        return -(x * np.log2(x) + y * np.log2(y))

    gain = h(p) - h(seen) @ belief
    best = int(np.argmax(gain))
    return best if gain[best] > 1e-12 else None


class ChoicePlanner:
    """A planner from a choice function of the belief."""

    def __init__(self, search: SearchModel, choice: str = "most_likely") -> None:
        self.search = search
        self.name = choice
        self.choose = {"most_likely": most_likely_choice, "greedy": greedy_choice}[choice]

    def reset(self) -> None:
        pass

    def plan(self, belief: np.ndarray, pose: int) -> Decision:
        return Decision(viewpoint=self.choose(self.search, belief))


def most_likely_planner(search: SearchModel) -> ChoicePlanner:
    return ChoicePlanner(search, "most_likely")


def greedy_planner(search: SearchModel) -> ChoicePlanner:
    return ChoicePlanner(search, "greedy")


class RandomPlanner:
    """Snapshots at random viewpoints from its own generator, reseeded by the evaluation every episode."""

    name = "random"

    def __init__(self, search: SearchModel) -> None:
        self.n_viewpoints = search.n_viewpoints
        self.rng = np.random.default_rng(12345)

    def reseed(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def reset(self) -> None:
        pass

    def plan(self, belief: np.ndarray, pose: int) -> Decision:
        return Decision(viewpoint=int(self.rng.integers(self.n_viewpoints)))


class FailingPlanner(ChoicePlanner):
    """Raises in the episode ``fail_at`` (counted by resets: the n-th episode this instance runs)."""

    def __init__(self, search: SearchModel, fail_at: int) -> None:
        super().__init__(search, "most_likely")
        self.fail_at = fail_at
        self.episodes = -1

    def reset(self) -> None:
        self.episodes += 1

    def plan(self, belief: np.ndarray, pose: int) -> Decision:
        if self.episodes == self.fail_at:
            raise RuntimeError("planner broke on purpose")
        return super().plan(belief, pose)


# ---------------------------------------------------------------------------- exact expectations


def success_probability(search: SearchModel, declaration: Declaration, belief: np.ndarray) -> float:
    right = np.array([is_correct(search, declaration, h) for h in range(search.n_hypotheses)])
    return float(belief[right].sum())


def exact_expectation(search: SearchModel, choice: Any, budget: int) -> tuple[float, float]:
    """(E[snapshots], P(right declaration)) of the episode loop with a belief-only choice function,
    by enumerating every observation sequence (the loop of ``evaluation.episode.run_episode``)."""

    def rec(belief: np.ndarray, taken: int) -> tuple[float, float]:
        viewpoint = None if taken == budget else choice(search, belief)
        if viewpoint is None:
            return 0.0, success_probability(search, best_declaration(search, belief), belief)
        p_seen = float(belief @ search.likelihood(viewpoint, SEEN))
        snapshots, success = 1.0, 0.0
        for observation, p in ((SEEN, p_seen), (NOT_SEEN, 1.0 - p_seen)):
            if p <= 1e-15:
                continue
            posterior = search.update(belief, viewpoint, observation)
            declaration = rule_stop(search, posterior, viewpoint, observation)
            if declaration is not None:
                t, s = 0.0, success_probability(search, declaration, posterior)
            else:
                t, s = rec(posterior, taken + 1)
            snapshots += p * t
            success += p * s
        return snapshots, success

    return rec(search.prior.copy(), 0)


# ---------------------------------------------------------------------------- tests of the helpers


@pytest.mark.parametrize("n", [2, 3, 5])
def test_exact_expectation_of_noiseless_cell_by_cell_search(n: int) -> None:
    # uniform prior over n cells, perfect single-cell looks in order: the i-th look (1-based) finds
    # the object in cell i-1; after n-1 misses the last cell is certain (confidence rule at 1.0)
    search = tiny_search(1, n)
    snapshots, success = exact_expectation(search, most_likely_choice, budget=40)
    assert success == pytest.approx(1.0)
    assert snapshots == pytest.approx((sum(range(1, n)) + (n - 1)) / n)


def test_exact_expectation_stops_at_the_budget() -> None:
    search = tiny_search(1, 4)
    snapshots, success = exact_expectation(search, most_likely_choice, budget=1)
    assert snapshots == pytest.approx(1.0)
    # one look at cell 0: found (1/4) or the best of the other three (1/3 of 3/4)
    assert success == pytest.approx(0.25 + 0.75 / 3)


def test_zoom1_positive_rule_also_ends_when_absence_is_confident() -> None:
    search = tiny_search(1, 3, q1=0.9, false_alarm=0.01, absent=0.4, rule="zoom1-positive", confidence=0.9)
    belief = search.prior.copy()
    assert rule_stop(search, belief, 0, NOT_SEEN) is None  # P(absent) = 0.4
    declaration = None
    for step in range(12):
        belief = search.update(belief, step % 3, NOT_SEEN)
        declaration = rule_stop(search, belief, step % 3, NOT_SEEN)
        if declaration is not None:
            break
    assert declaration is not None and declaration.target == "absent"
    assert declaration.probability == pytest.approx(belief[search.absent_index]) and declaration.probability >= 0.9
    assert belief[search.absent_index] >= 0.9 > search.update(belief, 0, SEEN)[search.absent_index]
    # a zoom-1 positive still localizes, whatever the absent mass
    positive = rule_stop(search, search.update(belief, 1, SEEN), 1, SEEN)
    assert positive is not None and positive.target == (0, 1)
    # the rollout planner's simulated searches end under the same rule
    from armsearch.planners.rollout import RolloutPlanner

    planner = RolloutPlanner(search, rollouts=4)
    ended = planner._ended(belief[None, :], np.array([0]), np.array([False]))
    assert ended.tolist() == [True]
    assert planner._ended(search.prior[None, :], np.array([0]), np.array([False])).tolist() == [False]
