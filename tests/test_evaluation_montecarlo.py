"""Monte Carlo evaluation with common random numbers: the sensor streams, pairing, identical results
whatever runs the chunks (one process, a process pool, a Dask cluster), and the store of chunks."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from armsearch.evaluation.montecarlo import (
    Chunk,
    CRNSensor,
    EvaluationError,
    Payload,
    PlannerSpec,
    PolicySpec,
    crn_uniform,
    episode_truth,
    evaluate_planners,
    run_chunk,
)
from armsearch.evaluation.store import ResultStore
from armsearch.search import SEEN, SearchModel
from armsearch.search.detection import NOT_SEEN
from armsearch.search.offline import solve_scenario
from armsearch.solvers.base import Budget
from test_evaluation_helpers import (
    ChoicePlanner,
    FailingPlanner,
    RandomPlanner,
    exact_expectation,
    greedy_choice,
    greedy_planner,
    most_likely_choice,
    tiny_search,
)


@pytest.fixture(scope="module")
def noisy() -> SearchModel:
    return tiny_search(2, 3, q1=0.9, false_alarm=0.05, q2=0.7, absent=0.2, rule="zoom1-positive",
                       max_snapshots=12, name="noisy")


@pytest.fixture(scope="module")
def specs(noisy: SearchModel) -> list:
    policy, _ = solve_scenario(noisy, "qmdp", Budget(time_s=5.0))
    return [PlannerSpec("most-likely", "test_evaluation_helpers:most_likely_planner"),
            PlannerSpec("greedy", greedy_planner),
            PlannerSpec("greedy-class", ChoicePlanner, {"choice": "greedy"}),
            PlannerSpec("random", RandomPlanner),
            PolicySpec.from_policy(policy, name="qmdp")]


# ---------------------------------------------------------------------------- common random numbers


def test_sensor_uses_the_documented_stream(noisy: SearchModel) -> None:
    truth, seed, episode = 2, 11, 5
    sensor = CRNSensor(noisy, truth, seed, episode)
    p_seen = noisy.likelihood_table()[:, 0, truth]
    looks = [3, 3, 0, 3, 7, 0]
    expected, count = [], {}
    for v in looks:
        k = count.get(v, 0)
        count[v] = k + 1
        u = np.random.default_rng([seed, episode, 1, v, k]).random()
        expected.append(SEEN if u < p_seen[v] else NOT_SEEN)
    assert [sensor.observe(v).observation for v in looks] == expected
    assert crn_uniform(seed, episode, 3, 1) == np.random.default_rng([seed, episode, 1, 3, 1]).random()


def test_the_kth_look_at_a_viewpoint_does_not_depend_on_other_looks(noisy: SearchModel) -> None:
    for episode in range(30):
        truth = episode_truth(noisy, 4, episode)
        a, b = CRNSensor(noisy, truth, 4, episode), CRNSensor(noisy, truth, 4, episode)
        first = [a.observe(v).observation for v in (1, 6, 1, 9)]
        second = [b.observe(v).observation for v in (9, 1, 1, 6)]
        assert (first[0], first[2], first[1], first[3]) == (second[1], second[2], second[3], second[0])


def test_sensor_frequencies_follow_the_detection_model(noisy: SearchModel) -> None:
    truth = 0
    view = int(np.argmax(noisy.likelihood_table()[:, 0, truth] < 0.5))  # a view that rarely sees the truth
    p = float(noisy.likelihood_table()[view, 0, truth])
    n = 3000
    seen = sum(CRNSensor(noisy, truth, 0, episode).observe(view).observation == SEEN for episode in range(n))
    assert abs(seen / n - p) < 4.5 * math.sqrt(p * (1 - p) / n) + 1e-9


def test_truths_are_drawn_from_the_prior_with_the_documented_stream(noisy: SearchModel) -> None:
    draws = np.array([episode_truth(noisy, 1, i) for i in range(4000)])
    assert draws[7] == np.random.default_rng([1, 7, 0]).choice(noisy.n_hypotheses, p=noisy.prior)
    frequencies = np.bincount(draws, minlength=noisy.n_hypotheses) / draws.size
    tolerance = 4.5 * np.sqrt(noisy.prior * (1 - noisy.prior) / draws.size)
    assert np.all(np.abs(frequencies - noisy.prior) < tolerance)


def test_bad_sensor_arguments(noisy: SearchModel) -> None:
    with pytest.raises(EvaluationError, match="not a hypothesis"):
        CRNSensor(noisy, noisy.n_hypotheses, 0, 0)
    with pytest.raises(EvaluationError, match="out of range"):
        CRNSensor(noisy, 0, 0, 0).observe(noisy.n_viewpoints)


# ---------------------------------------------------------------------------- evaluation


def test_records_are_paired_and_ordered(noisy: SearchModel, specs: list) -> None:
    calls: list[tuple[int, int]] = []
    result = evaluate_planners(noisy, specs, 24, seed=5, progress=lambda d, t: calls.append((d, t)),
                               chunk_size=5)
    names = [s.name for s in specs]
    assert result.planners == tuple(names)
    assert [(r.planner, r.episode) for r in result.records] == [(n, e) for n in names for e in range(24)]
    assert len(result.records) == 24 * len(specs)
    truths = {n: [r.truth for r in result.records_of(n)] for n in names}
    assert all(t == truths[names[0]] for t in truths.values())
    assert truths[names[0]] == [episode_truth(noisy, 5, e) for e in range(24)]
    total = 24 * len(specs)
    assert calls[0] == (0, total) and calls[-1] == (total, total)
    assert [d for d, _ in calls] == sorted(d for d, _ in calls)
    for r in result.records:
        assert r.decisions == r.snapshots + (r.stopped_by == "planner")  # every plan call is timed
        assert all(ms >= 0 for ms in r.decision_ms)
        assert r.hit_budget == (r.stopped_by == "budget")
    assert result.lower_bound is not None and result.lower_bound > 0
    # a function factory and the class with the same choice are the same planner: identical, difference 0
    greedy = [r.outcome()[2:] for r in result.records_of("greedy")]
    assert greedy == [r.outcome()[2:] for r in result.records_of("greedy-class")]
    by_name = {m.planner: m for m in result.metrics(reference="greedy")}
    versus = by_name["greedy-class"].versus["snapshots"]
    assert versus.mean == 0.0 and versus.low == versus.high == 0.0


def test_common_random_numbers_shrink_the_paired_interval(noisy: SearchModel) -> None:
    specs = [PlannerSpec("greedy", greedy_planner),
             PlannerSpec("most-likely", "test_evaluation_helpers:most_likely_planner")]
    paired = evaluate_planners(noisy, specs, 200, seed=2)
    summaries = {m.planner: m for m in paired.metrics(reference="greedy")}
    difference = summaries["most-likely"].versus["snapshots"]
    independent = math.hypot(summaries["greedy"].snapshots.half_width,
                             summaries["most-likely"].snapshots.half_width)
    assert difference.half_width < independent


@pytest.mark.parametrize("choice", [most_likely_choice, greedy_choice])
def test_monte_carlo_agrees_with_the_exact_expectation(noisy: SearchModel, choice: object) -> None:
    name = "most_likely" if choice is most_likely_choice else "greedy"
    result = evaluate_planners(noisy, [PlannerSpec(name, ChoicePlanner, {"choice": name})], 600, seed=9)
    snapshots, success = exact_expectation(noisy, choice, budget=12)
    (summary,) = result.metrics()
    assert abs(summary.snapshots.mean - snapshots) < 4 * summary.snapshots.std / math.sqrt(600)
    assert abs(summary.success.mean - success) < 4 * math.sqrt(success * (1 - success) / 600) + 1e-9


def test_same_results_for_one_and_two_workers_and_any_chunking(noisy: SearchModel, specs: list) -> None:
    one = evaluate_planners(noisy, specs, 30, seed=17)
    rechunked = evaluate_planners(noisy, specs, 30, seed=17, chunk_size=1)
    two = evaluate_planners(noisy, specs, 30, seed=17, workers=2, chunk_size=4)
    assert one.outcomes() == rechunked.outcomes() == two.outcomes()
    # a worker may get the chunks in any order (and keeps its planners between them): run them backwards
    payload = Payload("backwards", noisy.scenario.to_toml(), tuple(specs))
    chunks = [Chunk("backwards", 17, a, min(a + 4, 30), None) for a in range(0, 30, 4)]
    order = {spec.name: i for i, spec in enumerate(specs)}
    backwards = sorted((r for chunk in reversed(chunks) for r in run_chunk(chunk, payload)),
                       key=lambda r: (order[r.planner], r.episode))
    assert [r.outcome() for r in backwards] == one.outcomes()
    assert len(one.records) == 30 * len(specs)
    other_seed = evaluate_planners(noisy, specs, 30, seed=18)
    assert other_seed.outcomes() != one.outcomes()


def test_budget_override_and_argument_checks(noisy: SearchModel) -> None:
    spec = PlannerSpec("most-likely", "test_evaluation_helpers:most_likely_planner")
    result = evaluate_planners(noisy, [spec], 20, seed=0, max_snapshots=1)
    assert all(r.snapshots <= 1 for r in result.records)
    assert any(r.hit_budget for r in result.records)
    with pytest.raises(EvaluationError, match="unique"):
        evaluate_planners(noisy, [spec, spec], 2, seed=0)
    with pytest.raises(EvaluationError, match="workers"):
        evaluate_planners(noisy, [spec], 2, seed=0, workers=0)
    with pytest.raises(EvaluationError, match="no planners"):
        evaluate_planners(noisy, [], 2, seed=0)
    with pytest.raises(EvaluationError, match="cannot import planner factory"):
        evaluate_planners(noisy, [PlannerSpec("x", "armsearch.nowhere:planner")], 2, seed=0)
    with pytest.raises(EvaluationError, match="module:callable"):
        evaluate_planners(noisy, [PlannerSpec("x", "no_colon")], 2, seed=0)


def test_policy_spec_refuses_another_scenario(noisy: SearchModel, specs: list) -> None:
    other = tiny_search(1, 4, name="other")
    with pytest.raises(EvaluationError, match="solve it again"):
        specs[-1].build(other)


def test_a_failing_planner_names_itself_and_the_store_keeps_finished_chunks(noisy: SearchModel,
                                                                            tmp_path: Path) -> None:
    specs = [PlannerSpec("fine", "test_evaluation_helpers:most_likely_planner"),
             PlannerSpec("flaky", FailingPlanner, {"fail_at": 5})]
    path = tmp_path / "results.sqlite"
    with ResultStore(path) as store, pytest.raises(EvaluationError, match=r"'flaky' failed in episode 5"):
        evaluate_planners(noisy, specs, 10, seed=0, chunk_size=2, store=store)
    with ResultStore(path) as store:
        (run,) = store.runs()
        assert run.planner_names == ["fine", "flaky"] and run.episodes == 10 and not run.complete
        # chunks [0, 2) and [2, 4) were written, [4, 6) failed
        assert sorted({r.episode for r in store.episodes(run.run_id)}) == [0, 1, 2, 3]
        assert run.stored == 8


def test_the_store_gets_the_whole_run(noisy: SearchModel, specs: list, tmp_path: Path) -> None:
    path = tmp_path / "results.sqlite"
    with ResultStore(path) as store:
        first = evaluate_planners(noisy, specs[:2], 12, seed=3, chunk_size=5, store=store)
        second = evaluate_planners(noisy, specs[:2], 12, seed=4, store=store)
        assert first.run_id is not None and second.run_id == first.run_id + 1
        back = store.episodes(first.run_id)
        assert [r.outcome() for r in back] == first.outcomes()
        info = store.run(first.run_id)
        assert info.complete and info.lower_bound == pytest.approx(first.lower_bound)
        assert info.bound_confidence == first.bound_confidence == noisy.scenario.stop.confidence
        assert info.max_snapshots is None
        assert info.scenario_toml == noisy.scenario.to_toml()
        assert [s.as_dict() for s in store.summaries(first.run_id, "greedy")] == [
            s.as_dict() for s in first.metrics("greedy")]


def test_workers_need_a_scenario(noisy: SearchModel) -> None:
    import dataclasses

    bare = dataclasses.replace(noisy, scenario=None)
    spec = PlannerSpec("most-likely", "test_evaluation_helpers:most_likely_planner")
    with pytest.raises(EvaluationError, match="no scenario"):
        evaluate_planners(bare, [spec], 2, seed=0, workers=2)
    assert len(evaluate_planners(bare, [spec], 2, seed=0).records) == 2  # one process uses the model itself


@pytest.mark.slow
def test_dask_local_cluster_gives_the_same_results(noisy: SearchModel, specs: list) -> None:
    distributed = pytest.importorskip(
        "distributed", reason="distributed is not installed: pip install 'dask[distributed]' (extra 'dask')")
    local = evaluate_planners(noisy, specs, 30, seed=17)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        calls: list[tuple[int, int]] = []
        remote = evaluate_planners(noisy, specs, 30, seed=17, scheduler=cluster.scheduler_address,
                                   chunk_size=4, progress=lambda d, t: calls.append((d, t)))
        with distributed.Client(cluster) as client:  # an existing client works too
            again = evaluate_planners(noisy, specs, 30, seed=17, scheduler=client)
    assert remote.outcomes() == local.outcomes() == again.outcomes()
    assert calls[-1] == (30 * len(specs), 30 * len(specs))
