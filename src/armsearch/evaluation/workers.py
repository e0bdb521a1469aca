"""The workers of an evaluation: the work unit (:class:`Chunk`), what every worker gets once (:class:`Payload`),
and :func:`run_chunk`, the entry point a process pool or a Dask cluster calls.

Workers rebuild the :class:`SearchModel` from the scenario's TOML and the planners from picklable
specs (:class:`~armsearch.evaluation.specs.PlannerSpec`, :class:`~armsearch.evaluation.specs.PolicySpec`),
once per process (per thread on Dask) and evaluation.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Iterator
from dataclasses import dataclass

from armsearch.evaluation.crn import run_episodes
from armsearch.evaluation.errors import EvaluationError
from armsearch.evaluation.metrics import EpisodeRecord
from armsearch.evaluation.specs import PlannerSpecLike
from armsearch.planners.base import Planner
from armsearch.search.scenario import parse_scenario
from armsearch.search.structured import SearchModel


@dataclass(frozen=True, eq=False)
class Payload:
    """What every worker needs once per evaluation: the scenario and the planner specs (sent once per
    worker process, not with every chunk, since a policy spec may carry many alpha vectors)."""

    token: str
    scenario_toml: str
    specs: tuple[PlannerSpecLike, ...]


@dataclass(frozen=True)
class Chunk:
    """The work unit: episodes ``start .. stop - 1`` for every planner."""

    token: str
    seed: int
    start: int
    stop: int
    max_snapshots: int | None


#: The payload a process-pool worker got from its initializer.
_POOL_PAYLOAD: list[Payload] = []
#: Per worker thread: the search and planners of the current evaluation (keyed by its token). Thread-local
#: because a Dask worker may run several chunks at once in threads, and a planner is not thread-safe.
_WORKER_CACHE = threading.local()


def _worker_setup(payload: Payload) -> tuple[SearchModel, list[tuple[str, Planner]]]:
    if getattr(_WORKER_CACHE, "token", None) != payload.token:
        scenario = parse_scenario(payload.scenario_toml, source="<evaluation scenario>")
        search = SearchModel.from_scenario(scenario)
        _WORKER_CACHE.value = (search, [(spec.name, spec.build(search)) for spec in payload.specs])
        _WORKER_CACHE.token = payload.token
    return _WORKER_CACHE.value


def run_chunk(chunk: Chunk, payload: Payload | None = None) -> list[EpisodeRecord]:
    """Worker entry point (process pool or Dask): rebuild the model and planners once, run the episodes.

    Without ``payload``, the one the process-pool initializer stored is used.
    """
    if payload is None:
        if not _POOL_PAYLOAD:
            raise EvaluationError("run_chunk without a payload outside an evaluation worker")
        payload = _POOL_PAYLOAD[0]
    if payload.token != chunk.token:
        raise EvaluationError("a chunk of another evaluation reached this worker")
    search, planners = _worker_setup(payload)
    return run_episodes(search, planners, chunk.seed, range(chunk.start, chunk.stop), chunk.max_snapshots)


def init_pool_worker(payload: Payload) -> None:
    """Pool initializer: keep the payload, and one BLAS thread per worker process (they share the cores)."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)
    _POOL_PAYLOAD[:] = [payload]


def chunk_ranges(episodes: int, chunk_size: int) -> Iterator[tuple[int, int]]:
    """``(start, stop)`` of each chunk of ``chunk_size`` episodes (the last may be shorter) of ``0 .. episodes - 1``."""
    for start in range(0, episodes, chunk_size):
        yield start, min(episodes, start + chunk_size)


def default_chunk_size(episodes: int, workers: int) -> int:
    """About four chunks per worker, of 1 to 50 episodes."""
    return max(1, min(50, math.ceil(episodes / (4 * max(1, workers)))))


__all__ = ["Chunk", "Payload", "chunk_ranges", "default_chunk_size", "init_pool_worker", "run_chunk"]
