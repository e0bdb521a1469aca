"""The baseline planners: greedy information gain, Blackwell's index rule, raster, coarse-to-fine."""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from armsearch.evaluation.episode import Episode, ModelSensor, Reading, run_episode, sample_truth
from armsearch.planners.heuristics import (
    PLANNERS,
    CoarseToFinePlanner,
    GreedyPlanner,
    IndexPlanner,
    RasterPlanner,
    boustrophedon_order,
    make_heuristic_planner,
    tile_centres,
)
from armsearch.pomdp.belief import entropy
from armsearch.pomdp.errors import ArmsearchError
from armsearch.search import HOME, NOT_SEEN, SEEN, SearchModel, default_scenario, scenario_from_dict
from armsearch.search.onestep import binary_entropy, snapshot_costs
from armsearch.search.stopping import block_marginals


def build(**changes: Any) -> SearchModel:
    """The seed-box scenario with top-level tables replaced or updated by ``changes``."""
    data = default_scenario().model_dump(exclude_none=True)
    for key, value in changes.items():
        if isinstance(value, dict) and isinstance(data.get(key), dict):
            data[key] = {**data[key], **value}
        else:
            data[key] = value
    return SearchModel.from_scenario(scenario_from_dict(data))


def small() -> SearchModel:
    """A 3 x 4 table with two zoom levels (1x1 and 3x3 views)."""
    base = default_scenario()
    return build(name="small", lattice={"rows": 3, "cols": 4},
                 zoom=[z.model_dump() for z in base.zoom[:2]],
                 detection={"curve": {k: v for k, v in base.detection.curve.items() if k in ("1", "2")}})


def line(q: float, weights: list[float] | None = None, false_alarm: float = 0.0) -> SearchModel:
    """A 1 x n table, a 1x1 object, 1x1 views only, detection ``q``; Blackwell's setting when no false alarm."""
    n = 3 if weights is None else len(weights)
    changes: dict[str, Any] = dict(
        name="line", lattice={"rows": 1, "cols": n}, object={"size_blocks": [1, 1], "orientations": [0]},
        zoom=[{"level": 1, "view_blocks": 1, "height_m": 0.1}],
        detection={"false_alarm": false_alarm, "curve": {"1": [[0.0, q]]}},
        stop={"max_snapshots": 400})
    if weights is not None:
        changes["prior"] = {"weights": [weights]}
    return build(**changes)


@pytest.fixture(scope="module")
def seed_box() -> SearchModel:
    return SearchModel.from_scenario(default_scenario())


class NeverSeen:
    """A sensor that never sees the object (each snapshot takes a second)."""

    def observe(self, viewpoint: int, now_s: float = 0.0) -> Reading:
        return Reading(NOT_SEEN, now_s + 1.0, now_s + 1.0)

    def reach(self, plan: object) -> bool:
        return False


def episodes(search: SearchModel, name: str, seeds: range) -> list[Episode]:
    planner = make_heuristic_planner(name, search)
    out = []
    for seed in seeds:
        rng = np.random.default_rng(seed)
        truth = sample_truth(search, rng)
        out.append(run_episode(search, planner, ModelSensor(search, truth, rng), truth))
    return out


def random_belief(search: SearchModel, seed: int, sparsity: float) -> np.ndarray:
    rng = np.random.default_rng(seed)
    b = rng.dirichlet(np.full(search.n_hypotheses, 0.5))
    b[rng.random(b.size) < sparsity] = 0.0
    if b.sum() == 0:
        b[rng.integers(b.size)] = 1.0
    return b / b.sum()


# ---------------------------------------------------------------------------- every planner

# Correct-declaration rates measured over 200 seeded episodes: seed-box greedy 0.97, coarse-to-fine 0.94,
# raster 0.78, index 0.75 (the index rule and the raster take many zoom-1 looks, and every look risks a
# 2 % false alarm that the zoom1-positive rule takes for the object), flow-sweep 0.92; the small table
# 0.95-0.97.
MINIMUM_CORRECT = {"seed-box": {"greedy": 0.85, "coarse-to-fine": 0.8, "raster": 0.6, "index": 0.55,
                                "flow-sweep": 0.8},
                   "small": {"greedy": 0.8, "coarse-to-fine": 0.8, "raster": 0.8, "index": 0.8, "flow-sweep": 0.8}}


@pytest.mark.parametrize("scenario", ["seed-box", "small"])
@pytest.mark.parametrize("name", list(PLANNERS))
def test_planners_run_full_episodes_correctly_and_deterministically(seed_box: SearchModel, scenario: str,
                                                                    name: str) -> None:
    search = seed_box if scenario == "seed-box" else small()
    budget = search.scenario.stop.max_snapshots
    runs = episodes(search, name, range(40))
    for episode in runs:
        assert 1 <= episode.snapshots <= budget
        assert episode.stopped_by in ("rule", "planner", "budget")
    assert sum(e.stopped_by == "rule" for e in runs) >= 36  # the searches end by localizing, not the budget
    assert np.mean([e.correct for e in runs]) >= MINIMUM_CORRECT[scenario][name]
    again = episodes(search, name, range(5))
    for first, second in zip(runs[:5], again, strict=True):
        assert [s.viewpoint for s in first.steps] == [s.viewpoint for s in second.steps]
        assert first.declaration == second.declaration


@pytest.mark.parametrize("name", list(PLANNERS))
def test_planners_give_valid_snapshots_on_a_larger_table(name: str) -> None:
    search = build(lattice={"rows": 20, "cols": 20}, costs={"motion_per_m": 5.0})
    planner = make_heuristic_planner(name, search)
    belief, pose = search.prior, HOME
    rng = np.random.default_rng(1)
    for _ in range(6):
        decision = planner.plan(belief, pose)
        assert decision.viewpoint is not None and 0 <= decision.viewpoint < search.n_viewpoints
        belief = search.update(belief, decision.viewpoint, int(rng.integers(2)))
        pose = decision.viewpoint


def test_registry_names_and_errors(seed_box: SearchModel) -> None:
    for name in PLANNERS:
        assert make_heuristic_planner(name, seed_box).name == name
    with pytest.raises(ArmsearchError, match="greedy, index, raster, coarse-to-fine"):
        make_heuristic_planner("sarsop", seed_box)
    with pytest.raises(ArmsearchError, match=r"unknown option.*min_gain.*options: min_gain_bits, min_cost"):
        make_heuristic_planner("greedy", seed_box, min_gain=0.1)
    assert make_heuristic_planner("raster", seed_box, passes=2).passes == 2


# ---------------------------------------------------------------------------- greedy


def brute_force_gain(search: SearchModel, belief: np.ndarray) -> np.ndarray:
    gains = []
    for v in range(search.n_viewpoints):
        p = search.observation_probabilities(belief, v)
        after = sum(p[o] * entropy(search.update(belief, v, o)) for o in (SEEN, NOT_SEEN) if p[o] > 0)
        gains.append(entropy(belief) - after)
    return np.array(gains)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), sparsity=st.sampled_from([0.0, 0.5, 0.95]), which=st.booleans())
def test_greedy_gain_equals_brute_force(seed_box: SearchModel, seed: int, sparsity: float, which: bool) -> None:
    search = seed_box if which else small()
    belief = random_belief(search, seed, sparsity)
    gain = GreedyPlanner(search).information_gain(belief)
    np.testing.assert_allclose(gain, brute_force_gain(search, belief), atol=1e-10)


def test_greedy_gain_at_the_prior_and_with_certain_detection() -> None:
    search = line(1.0)  # a perfect 1x1 detector: each look at one of 3 equally likely cells
    gain = GreedyPlanner(search).information_gain(search.prior)
    np.testing.assert_allclose(gain, binary_entropy(1 / 3))  # learning exactly "here or not"
    np.testing.assert_allclose(gain, brute_force_gain(search, search.prior), atol=1e-12)


def test_greedy_ends_when_nothing_is_left_to_learn(seed_box: SearchModel) -> None:
    planner = GreedyPlanner(seed_box)
    certain = np.zeros(seed_box.n_hypotheses)
    certain[7] = 1.0
    assert planner.plan(certain, HOME).is_final
    assert not planner.plan(seed_box.prior, HOME).is_final
    assert GreedyPlanner(seed_box, min_gain_bits=2.0).plan(seed_box.prior, HOME).is_final  # no look gives 2 bits


def test_greedy_divides_the_gain_by_the_cost() -> None:
    free = build(costs={"motion_per_m": 0.0})
    costly = build(costs={"motion_per_m": 200.0})
    corner = free.viewpoints.index((0, 0), 1)
    choice_free = GreedyPlanner(free).plan(free.prior, corner).viewpoint
    choice_costly = GreedyPlanner(costly).plan(costly.prior, corner).viewpoint
    gain = GreedyPlanner(costly).information_gain(costly.prior)
    ratio = gain / snapshot_costs(costly, corner)
    assert gain[choice_free] == pytest.approx(gain.max(), rel=1e-9)
    assert ratio[choice_costly] == pytest.approx(ratio.max(), rel=1e-9)
    assert costly.travel_m(corner, choice_costly) < costly.travel_m(corner, choice_free)


def test_greedy_survives_zero_costs() -> None:
    search = build(costs={"snapshot": 0.0, "motion_per_m": 0.0})
    planner = GreedyPlanner(search)
    gain = planner.information_gain(search.prior)
    decision = planner.plan(search.prior, HOME)
    assert decision.viewpoint is not None and gain[decision.viewpoint] == pytest.approx(gain.max(), rel=1e-9)


# ---------------------------------------------------------------------------- index rule


def failure_path_looks(search: SearchModel, planner: IndexPlanner, horizon: int) -> list[int]:
    """The planner's looks while nothing is seen (the whole policy, without false alarms)."""
    belief, pose, looks = search.prior.copy(), HOME, []
    for _ in range(horizon):
        v = planner.plan(belief, pose).viewpoint
        assert v is not None
        looks.append(v)
        belief, pose = search.update(belief, v, NOT_SEEN), v
    return looks


def expected_looks(prior: np.ndarray, q: float, looks: np.ndarray) -> np.ndarray:
    """sum_t P(no detection in the first t looks), t = 0..T-1, for each row of cell sequences (m, T)."""
    counts = np.zeros((looks.shape[0], prior.size))
    total = np.zeros(looks.shape[0])
    for t in range(looks.shape[1]):
        total += ((1.0 - q) ** counts) @ prior
        np.add.at(counts, (np.arange(looks.shape[0]), looks[:, t]), 1.0)
    return total


def test_index_is_block_mass_times_close_up_detection(seed_box: SearchModel) -> None:
    planner = IndexPlanner(seed_box)
    q = seed_box.detection.p_seen(1, 0.0)
    assert np.all(seed_box.viewpoints.level[planner.viewpoints] == 1)
    for seed in range(5):
        belief = random_belief(seed_box, seed, 0.3)
        marginal = block_marginals(seed_box, belief)[seed_box.viewpoints.centre[planner.viewpoints]]
        np.testing.assert_allclose(planner.detection_probabilities(belief), marginal * q, atol=1e-12)
        decision = planner.plan(belief, HOME)
        assert decision.viewpoint == planner.viewpoints[int(np.argmax(marginal))]


def test_index_rule_matches_the_closed_form_expected_number_of_looks() -> None:
    # Uniform prior over n cells, detection q, no false alarm: the index rule cycles through the cells,
    # so the object in the j-th cell of the cycle is found at look j + n k with probability q (1 - q)^k:
    # E[looks] = (1/n) sum_j sum_k (j + n k) q (1 - q)^k = (n + 1) / 2 + n (1 - q) / q.
    n, q = 3, 0.5
    search = line(q)
    looks = failure_path_looks(search, IndexPlanner(search), 150)
    assert looks[:6] == [0, 1, 2, 0, 1, 2]
    exact = expected_looks(search.prior[:n], q, np.array([looks]))[0]
    assert exact == pytest.approx((n + 1) / 2 + n * (1 - q) / q, abs=1e-9)
    # ... and the simulated episodes agree (the zoom1-positive rule stops at the first detection)
    runs = episodes(search, "index", range(1500))
    snapshots = np.array([e.snapshots for e in runs], dtype=float)
    assert all(e.correct and e.stopped_by == "rule" for e in runs)
    assert abs(snapshots.mean() - exact) < 4 * snapshots.std() / np.sqrt(snapshots.size)


def test_index_rule_is_optimal_against_every_look_sequence() -> None:
    # Without false alarms a policy is its sequence of looks while nothing is seen. With unit costs the
    # index rule maximizes P(found within t looks) for every t, hence also the truncated expectation.
    q, weights, horizon = 0.6, [1.0, 2.0, 5.0, 3.0], 8
    search = line(q, weights)
    prior = search.prior[:len(weights)]
    looks = failure_path_looks(search, IndexPlanner(search), horizon)
    every = np.array(list(itertools.product(range(len(weights)), repeat=horizon)))
    totals = expected_looks(prior, q, every)
    mine = expected_looks(prior, q, np.array([looks]))[0]
    assert mine == pytest.approx(totals.min(), abs=1e-12)
    assert totals.max() > mine + 1.0  # the comparison has teeth: bad orders cost far more
    assert looks[0] == 2  # the heaviest cell first


def test_index_ends_when_no_close_up_can_detect(seed_box: SearchModel) -> None:
    absent = np.zeros(seed_box.n_hypotheses)
    absent[seed_box.absent_index] = 1.0
    assert IndexPlanner(seed_box).plan(absent, HOME).is_final
    assert not IndexPlanner(seed_box).plan(seed_box.prior, HOME).is_final


# ---------------------------------------------------------------------------- raster


def test_raster_visits_every_close_up_in_boustrophedon_order(seed_box: SearchModel) -> None:
    close_ups = np.flatnonzero(seed_box.viewpoints.level == 1)
    k = close_ups.size
    planner = RasterPlanner(seed_box)
    episode = run_episode(seed_box, planner, NeverSeen(), 0, max_snapshots=2 * k + 1)
    visited = [s.viewpoint for s in episode.steps]
    first = visited[:k]
    assert sorted(first) == sorted(close_ups.tolist())  # each kept zoom-1 view exactly once
    rows, cols = np.divmod(seed_box.viewpoints.centre[first], seed_box.lattice.cols)
    assert np.all(np.diff(rows) >= 0)  # row by row
    for rank, row in enumerate(np.unique(rows)):
        in_row = cols[rows == row]
        step = np.diff(in_row)
        assert np.all(step > 0) if rank % 2 == 0 else np.all(step < 0)  # alternating direction
    assert visited[k:2 * k] == first[::-1]  # the second pass runs the path backwards
    assert visited[2 * k] == first[0]
    assert first == boustrophedon_order(seed_box).tolist()


def test_raster_skips_views_without_mass_and_stops_after_its_passes() -> None:
    weights = [[0.0] * 4 + [1.0] * 4 for _ in range(6)]  # the object lies (partly) in the right half
    search = build(prior={"weights": weights})
    close_ups = np.flatnonzero(search.viewpoints.level == 1)
    marginal = block_marginals(search, search.prior)[search.viewpoints.centre[close_ups]]
    worth = set(close_ups[marginal > 0].tolist())
    assert 0 < len(worth) < close_ups.size
    path = [v for v in boustrophedon_order(search).tolist() if v in worth]
    episode = run_episode(search, RasterPlanner(search, passes=1), NeverSeen(), 0, max_snapshots=100)
    assert [s.viewpoint for s in episode.steps] == path
    assert episode.stopped_by == "planner"
    episode = run_episode(search, RasterPlanner(search, passes=2), NeverSeen(), 0, max_snapshots=100)
    assert [s.viewpoint for s in episode.steps] == path + path[::-1]  # skipping on the way back too
    assert episode.stopped_by == "planner"


def test_raster_restarts_after_reset(seed_box: SearchModel) -> None:
    planner = RasterPlanner(seed_box)
    first = planner.plan(seed_box.prior, HOME).viewpoint
    assert planner.plan(seed_box.prior, HOME).viewpoint != first
    planner.reset()
    assert planner.plan(seed_box.prior, HOME).viewpoint == first


# ---------------------------------------------------------------------------- coarse-to-fine


@given(n=st.integers(1, 40), radius=st.integers(0, 4))
def test_tiles_cover_the_line_with_the_fewest_views(n: int, radius: int) -> None:
    centres = tile_centres(n, radius)
    covered = np.zeros(n, dtype=int)
    for c in centres:
        covered[max(c - radius, 0):c + radius + 1] += 1
    assert np.all(covered >= 1)
    assert centres.size == -(-n // (2 * radius + 1))  # ceil(n / view width): no view is wasted
    assert np.all((centres >= 0) & (centres < n))
    if n % (2 * radius + 1) == 0 or n % (2 * radius + 1) > radius:
        assert np.all(covered == 1)  # an exact tiling whenever the last view fits its own blocks


def test_coarse_to_fine_starts_on_tiles_and_descends_on_positive_views(seed_box: SearchModel) -> None:
    planner = CoarseToFinePlanner(seed_box)
    vp = seed_box.viewpoints
    top = vp.level == 3
    assert np.all(top[planner.tiles])
    assert np.all(vp.coverage[planner.tiles].sum(axis=0) >= 1)  # the tiles cover the table
    assert planner.tiles.size == 2 * 2  # 6 x 8 blocks, 5 x 5 views
    belief, pose, zooms = seed_box.prior, HOME, []
    for _ in range(3):
        v = planner.plan(belief, pose).viewpoint
        zooms.append(int(vp.level[v]))
        belief, pose = seed_box.update(belief, v, SEEN), v
    assert zooms == [3, 2, 1]
    assert planner.plan(seed_box.prior, HOME).viewpoint in planner.tiles


def test_coarse_to_fine_climbs_back_when_negative_looks_drain_a_view(seed_box: SearchModel) -> None:
    planner = CoarseToFinePlanner(seed_box)
    vp = seed_box.viewpoints
    v = planner.plan(seed_box.prior, HOME).viewpoint
    belief = seed_box.update(seed_box.prior, v, SEEN)
    zooms = []
    for _ in range(12):
        v = planner.plan(belief, v).viewpoint
        zooms.append(int(vp.level[v]))
        belief = seed_box.update(belief, v, NOT_SEEN)
    assert zooms[0] == 2 and 3 in zooms
    # the level rule: work at the coarsest level whose best view is below ``confident``
    mass = planner.mass_in_view(belief, HOME)
    k = planner.level_index(mass)
    assert all(mass[vp.level == planner.levels[j]].max() >= planner.confident for j in range(k))
    assert k == len(planner.levels) - 1 or mass[vp.level == planner.levels[k]].max() < planner.confident


def test_coarse_to_fine_ends_without_mass(seed_box: SearchModel) -> None:
    absent = np.zeros(seed_box.n_hypotheses)
    absent[seed_box.absent_index] = 1.0
    assert CoarseToFinePlanner(seed_box).plan(absent, HOME).is_final
