"""Monte Carlo evaluation of planners with common random numbers, on a local process pool or Dask:
:func:`evaluate_planners` is the entry point.

Episode ``i`` draws its truth, its detector noise and its object's moves from generators seeded
``[seed, i, ...]`` (:mod:`armsearch.evaluation.crn`), the same for every planner, so the comparison is paired.
Every record also carries the episode's luck (:func:`~armsearch.evaluation.controlvariates.episode_luck`),
from which the metrics make controlled estimates: the same expectations with far narrower intervals.

Every number an episode produces except its wall-clock timings is a function of (seed, episode,
planner) only, so the results are identical whatever runs them: one process (``workers=1``), a
``ProcessPoolExecutor`` over chunks of episodes, or a Dask cluster (``scheduler="tcp://HOST:PORT"``)
(:mod:`armsearch.evaluation.executors`). Workers (:mod:`armsearch.evaluation.workers`) rebuild the
:class:`SearchModel` from the scenario's TOML and the planners from picklable specs
(:mod:`armsearch.evaluation.specs`), once per process and evaluation.

This module also re-exports the names of those modules that callers import from here.
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Callable, Sequence
from typing import Any

from armsearch.evaluation.crn import (
    MOTION_STREAM,
    PLANNER_STREAM,
    SENSOR_STREAM,
    TRUTH_STREAM,
    CRNSensor,
    crn_uniform,
    episode_truth,
    run_crn_episode,
    run_episodes,
)
from armsearch.evaluation.errors import EvaluationError
from armsearch.evaluation.executors import run_dask, run_pool
from armsearch.evaluation.information_bound import information_lower_bound
from armsearch.evaluation.metrics import CONFIDENCE, EpisodeRecord
from armsearch.evaluation.results import EvaluationResult
from armsearch.evaluation.sink import ResultSink
from armsearch.evaluation.specs import PlannerSpec, PlannerSpecLike, PolicySpec
from armsearch.evaluation.workers import Chunk, Payload, chunk_ranges, default_chunk_size, run_chunk
from armsearch.search.structured import SearchModel

#: ``progress(done, total)``, counted in planner-episodes.
ProgressCallback = Callable[[int, int], None]


def check_run_counts(episodes: int, workers: int, seed: int, *, flag: str = "", min_episodes: int = 0) -> None:
    """An EvaluationError unless ``episodes >= min_episodes``, ``workers >= 1`` and ``seed >= 0``; ``flag``
    prefixes the names (``"--"`` for the command line's options)."""
    if episodes < min_episodes:
        raise EvaluationError(f"{flag}episodes must be >= {min_episodes}, got {episodes}")
    if workers < 1:
        raise EvaluationError(f"{flag}workers must be >= 1, got {workers}")
    if seed < 0:
        raise EvaluationError(f"{flag}seed must be >= 0 (numpy seeds are non-negative), got {seed}")


def evaluate_planners(search: SearchModel, planner_specs: Sequence[PlannerSpecLike], episodes: int, seed: int,
                      workers: int = 1, scheduler: str | Any | None = None,
                      progress: ProgressCallback | None = None, *, max_snapshots: int | None = None,
                      chunk_size: int | None = None, store: ResultSink | None = None,
                      bound_confidence: float | None = None) -> EvaluationResult:
    """Run every planner on episodes ``0 .. episodes - 1`` with common random numbers.

    ``workers=1`` runs here; ``workers > 1`` uses a process pool; ``scheduler`` (an address
    ``"tcp://HOST:PORT"`` or a ``distributed.Client``) runs the chunks on Dask instead. ``progress(done,
    total)`` is called as chunks finish, counted in planner-episodes. With ``store`` (a :class:`ResultSink`,
    e.g. a :class:`~armsearch.evaluation.store.ResultStore`), the run is recorded first and each chunk is
    appended as it arrives (the SQLite store: in its own transaction), so an interrupted evaluation
    keeps every finished chunk. The lower bound is :func:`information_lower_bound` at
    ``bound_confidence`` (default: the scenario's ``stop.confidence``); None for a drifting object, which
    the bound's argument (a fixed true hypothesis) does not cover.
    """
    check_run_counts(episodes, workers, seed)
    specs = tuple(planner_specs)
    if not specs:
        raise EvaluationError("no planners to evaluate")
    names = [spec.name for spec in specs]
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise EvaluationError(f"planner names must be unique, repeated: {', '.join(duplicates)}")
    scenario = search.scenario
    remote = workers > 1 or scheduler is not None
    if remote and scenario is None:
        raise EvaluationError(f"{search.name}: the search model has no scenario to send to the workers; "
                              "build it with SearchModel.from_scenario or use workers=1")
    toml = scenario.to_toml() if scenario is not None else None
    confidence = bound_confidence if bound_confidence is not None else (
        scenario.stop.confidence if scenario is not None else CONFIDENCE)
    lower_bound = information_lower_bound(search, confidence) if search.is_static else None
    described = [spec.describe() for spec in specs]
    started = time.perf_counter()
    run_id = None
    if store is not None:
        run_id = store.begin_run(scenario_name=search.name, scenario_toml=toml or "", seed=seed,
                                 episodes=episodes, planners=described, lower_bound=lower_bound,
                                 bound_confidence=confidence, max_snapshots=max_snapshots)
    total = episodes * len(specs)
    done = 0
    results: dict[int, list[EpisodeRecord]] = {}

    def finished(start: int, records: list[EpisodeRecord]) -> None:
        nonlocal done
        results[start] = records
        if store is not None and run_id is not None:
            store.add_episodes(run_id, records)
        done += len(records)
        if progress is not None:
            progress(done, total)

    if progress is not None:
        progress(0, total)
    if not remote:
        planners = [(spec.name, spec.build(search)) for spec in specs]
        size = chunk_size or default_chunk_size(episodes, 1)
        for start, stop in chunk_ranges(episodes, size):
            finished(start, run_episodes(search, planners, seed, range(start, stop), max_snapshots))
    else:
        assert toml is not None
        payload = Payload(uuid.uuid4().hex, toml, specs)
        if scheduler is not None:
            run_dask(scheduler, payload, seed, episodes, max_snapshots, chunk_size, finished)
        else:
            size = chunk_size or default_chunk_size(episodes, workers)
            tasks = [Chunk(payload.token, seed, a, b, max_snapshots) for a, b in chunk_ranges(episodes, size)]
            run_pool(workers, payload, tasks, finished)
    order = {name: i for i, name in enumerate(names)}
    records = sorted((r for chunk in results.values() for r in chunk),
                     key=lambda r: (order[r.planner], r.episode))
    return EvaluationResult(search.name, toml, int(seed), int(episodes), tuple(names), described, records,
                            lower_bound, confidence, max_snapshots, time.perf_counter() - started, run_id)


__all__ = ["MOTION_STREAM", "PLANNER_STREAM", "SENSOR_STREAM", "TRUTH_STREAM", "CRNSensor", "Chunk", "EvaluationError",
           "EvaluationResult", "Payload", "PlannerSpec", "PlannerSpecLike", "PolicySpec", "ProgressCallback",
           "check_run_counts", "crn_uniform", "episode_truth", "evaluate_planners", "run_chunk", "run_crn_episode",
           "run_episodes"]
