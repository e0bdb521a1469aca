"""Monte Carlo evaluation of planners with common random numbers, on a local process pool or Dask.

Common random numbers make the comparison of planners paired: episode ``i`` has one true
hypothesis, drawn from the prior with ``default_rng([seed, i, 0])``, for every planner, and one
detector-noise stream: the k-th snapshot (k = 0, 1, ...) at viewpoint ``v`` in episode ``i`` sees
the object iff ``default_rng([seed, i, 1, v, k]).random() < P(O1 | v, truth)`` (:class:`CRNSensor`).
Two planners that look at the same viewpoint for the k-th time see the same outcome, so their
per-episode differences carry no noise of their own. A drifting object's j-th move (between
pictures j - 1 and j, and to the push) uses ``default_rng([seed, i, 3, j]).random()``.

Every record also carries the episode's luck (:func:`~armsearch.evaluation.controlvariates.episode_luck`),
from which the metrics make controlled estimates: the same expectations with far narrower intervals.

Every number an episode produces except its wall-clock timings is a function of (seed, episode,
planner) only, so the results are identical whatever runs them: one process (``workers=1``), a
``ProcessPoolExecutor`` over chunks of episodes, or a Dask cluster (``scheduler="tcp://HOST:PORT"``).
Workers rebuild the :class:`SearchModel` from the scenario's TOML and the planners from picklable
specs (:class:`PlannerSpec`, :class:`PolicySpec`), once per process and evaluation.

A planner that draws random numbers of its own can be made reproducible too: if it has a method
``reseed(rng: numpy.random.Generator)``, it is called before every episode with
``default_rng([seed, i, 2])`` (``run_episode`` then calls ``reset()``, which must keep that rng).
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing
import signal
import threading
import time
import uuid
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from importlib import import_module
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from armsearch.evaluation.bounds import information_lower_bound
from armsearch.evaluation.controlvariates import episode_luck
from armsearch.evaluation.episode import ModelSensor, Reading, run_episode, sample_truth
from armsearch.evaluation.metrics import CONFIDENCE, EpisodeRecord, PlannerMetrics, summarize
from armsearch.evaluation.sink import ResultSink
from armsearch.planners.base import Decision, Planner
from armsearch.pomdp.errors import ArmsearchError
from armsearch.search.detection import OBSERVATIONS
from armsearch.search.scenario import parse_scenario
from armsearch.search.structured import SearchModel

if TYPE_CHECKING:
    from armsearch.search.planning import ScenarioPolicy

#: Stream tags of the common random numbers: [seed, episode, TAG, ...].
TRUTH_STREAM, SENSOR_STREAM, PLANNER_STREAM, MOTION_STREAM = 0, 1, 2, 3
ProgressCallback = Callable[[int, int], None]


class EvaluationError(ArmsearchError, RuntimeError):
    """An evaluation cannot run as asked, or a planner failed during one."""


# ---------------------------------------------------------------------------- common random numbers


def episode_truth(search: SearchModel, seed: int, episode: int) -> int:
    """The true hypothesis of ``episode``: drawn from the prior with ``default_rng([seed, episode, 0])``."""
    return sample_truth(search, np.random.default_rng([seed, episode, TRUTH_STREAM]))


def crn_uniform(seed: int, episode: int, viewpoint: int, look: int) -> float:
    """The uniform of the ``look``-th (0-based) snapshot at ``viewpoint`` in ``episode``."""
    return float(np.random.default_rng([seed, episode, SENSOR_STREAM, viewpoint, look]).random())


class CRNSensor(ModelSensor):
    """The :class:`~armsearch.evaluation.episode.ModelSensor` of common random numbers: the k-th look at
    viewpoint v sees the object iff ``default_rng([seed, episode, 1, v, k]).random() < P(O1 | v, truth)``;
    the j-th move of a drifting truth uses ``default_rng([seed, episode, 3, j])`` (each draw is one
    seeded generator, about 20 microseconds)."""

    def __init__(self, search: SearchModel, truth: int, seed: int, episode: int) -> None:
        if not 0 <= truth < search.n_hypotheses:
            raise EvaluationError(f"truth {truth} is not a hypothesis index (0..{search.n_hypotheses - 1})")
        super().__init__(search, int(truth), np.random.default_rng([seed, episode, SENSOR_STREAM]))
        self.seed = int(seed)
        self.episode = int(episode)
        self.looks = np.zeros(search.n_viewpoints, dtype=np.int64)
        self.moves = 0

    def _motion_uniform(self) -> float:
        j = self.moves
        self.moves += 1
        return float(np.random.default_rng([self.seed, self.episode, MOTION_STREAM, j]).random())

    def _seen_uniform(self, viewpoint: int) -> float:
        k = int(self.looks[viewpoint])
        self.looks[viewpoint] = k + 1
        return crn_uniform(self.seed, self.episode, viewpoint, k)

    def observe(self, viewpoint: int, now_s: float = 0.0) -> Reading:
        v = int(viewpoint)
        if not 0 <= v < self.search.n_viewpoints:
            raise EvaluationError(f"viewpoint index {v} is out of range 0..{self.search.n_viewpoints - 1}")
        return super().observe(v, now_s)


# ---------------------------------------------------------------------------- planner specs


class PlannerSpecLike(Protocol):
    """A picklable description of a planner, built into a :class:`Planner` inside the worker."""

    @property
    def name(self) -> str:
        """The label of the planner's results (unique within an evaluation)."""
        ...

    def build(self, search: SearchModel) -> Planner: ...

    def describe(self) -> dict[str, Any]: ...


def _resolve(factory: str | Callable[..., Planner]) -> Callable[..., Planner]:
    if callable(factory):
        return factory
    module_name, _, attribute = factory.partition(":")
    if not module_name or not attribute:
        raise EvaluationError(f"planner factory {factory!r} must be 'package.module:callable'")
    try:
        return getattr(import_module(module_name), attribute)
    except (ImportError, AttributeError) as exc:
        raise EvaluationError(f"cannot import planner factory {factory!r}: {exc}") from exc


def _factory_name(factory: str | Callable[..., Planner]) -> str:
    if isinstance(factory, str):
        return factory
    return f"{getattr(factory, '__module__', '?')}:{getattr(factory, '__qualname__', repr(factory))}"


@dataclass(frozen=True)
class PlannerSpec:
    """``factory(search, **options)`` makes the planner; ``factory`` is a ``"module:callable"`` path or a
    callable picklable by reference (a module-level function or class, e.g. a planner class whose
    constructor takes the SearchModel first). ``name`` labels its results."""

    name: str
    factory: str | Callable[..., Planner]
    options: Mapping[str, Any] = field(default_factory=dict)

    def build(self, search: SearchModel) -> Planner:
        return _resolve(self.factory)(search, **dict(self.options))

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "kind": "factory", "factory": _factory_name(self.factory),
                "options": {k: _jsonable(v) for k, v in self.options.items()}}


@dataclass(frozen=True, eq=False)
class PolicySpec:
    """An offline policy (alpha vectors and actions, already solved) for the registry's ``policy`` planner: the
    worker rebuilds the tabular form of the scenario and wraps the vectors, without solving again."""

    name: str
    alphas: np.ndarray
    actions: np.ndarray
    formulation: str
    solver: str = ""
    lower: float = math.nan
    upper: float = math.nan
    seconds: float = math.nan
    lookahead: bool = True

    @classmethod
    def from_policy(cls, policy: Any, name: str = "policy", lookahead: bool = True) -> PolicySpec:
        """From a :class:`armsearch.search.planning.ScenarioPolicy`."""
        return cls(name, np.asarray(policy.policy.alphas), np.asarray(policy.policy.actions),
                   policy.tabular.formulation, policy.solver, float(policy.lower), float(policy.upper),
                   float(policy.seconds), lookahead)

    def scenario_policy(self, search: SearchModel) -> ScenarioPolicy:
        """The :class:`~armsearch.search.planning.ScenarioPolicy` of these vectors over ``search``'s tabular form."""
        from armsearch.pomdp.policy import AlphaVectorPolicy
        from armsearch.search.planning import ScenarioPolicy, build_tabular

        tabular = build_tabular(search, self.formulation)  # type: ignore[arg-type]
        vectors = AlphaVectorPolicy(self.alphas, self.actions)
        if vectors.n_states != tabular.pomdp.n_states:
            raise EvaluationError(f"policy spec {self.name!r}: its vectors cover {vectors.n_states} states "
                                  f"but the scenario's {self.formulation} model has "
                                  f"{tabular.pomdp.n_states}; solve it again for this scenario")
        return ScenarioPolicy(tabular, vectors, self.solver, self.lower, self.upper, self.seconds)

    def build(self, search: SearchModel) -> Planner:
        from armsearch.planners import make_planner

        return make_planner("policy", search, self.scenario_policy(search), lookahead=self.lookahead)

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "kind": "policy", "solver": self.solver, "formulation": self.formulation,
                "alpha_vectors": len(self.alphas), "lower": _jsonable(self.lower),
                "upper": _jsonable(self.upper), "lookahead": self.lookahead}


def _jsonable(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if value is None or isinstance(value, bool | int | float | str):
        return value
    return repr(value)


# ---------------------------------------------------------------------------- running episodes


class _TimedPlanner:
    """Times every ``plan`` call (the snapshots and the final decision)."""

    def __init__(self, planner: Planner) -> None:
        self.planner = planner
        self.name = planner.name
        self.seconds: list[float] = []

    def reset(self) -> None:
        self.planner.reset()

    def plan(self, belief: np.ndarray, pose: int) -> Decision:
        started = time.perf_counter()
        decision = self.planner.plan(belief, pose)
        self.seconds.append(time.perf_counter() - started)
        return decision


def run_crn_episode(search: SearchModel, name: str, planner: Planner, seed: int, episode: int,
                    truth: int | None = None, max_snapshots: int | None = None) -> EpisodeRecord:
    """One planner on one common-random-numbers episode, as an :class:`EpisodeRecord`."""
    truth = episode_truth(search, seed, episode) if truth is None else truth
    reseed = getattr(planner, "reseed", None)
    if callable(reseed):
        reseed(np.random.default_rng([seed, episode, PLANNER_STREAM]))
    timed = _TimedPlanner(planner)
    try:
        result = run_episode(search, timed, CRNSensor(search, truth, seed, episode), truth,
                             max_snapshots=max_snapshots)
    except Exception as exc:
        raise EvaluationError(f"planner {name!r} failed in episode {episode} (seed {seed}): "
                              f"{type(exc).__name__}: {exc}") from exc
    target = result.declaration.target
    declared = target if isinstance(target, str) else search.lattice.block_name(search.lattice.index(*target))
    return EpisodeRecord(
        planner=name, episode=int(episode), truth=int(truth), truth_name=search.hypothesis_names[truth],
        declared=declared, declared_probability=float(result.declaration.probability),
        correct=bool(result.correct), stopped_by=result.stopped_by, snapshots=result.snapshots,
        travel_m=result.travel_m, decision_ms=tuple(1000.0 * s for s in timed.seconds),
        seconds=result.seconds,
        luck=episode_luck(search, result.prior, [(s.viewpoint, OBSERVATIONS.index(s.observation), s.interval_s)
                                                 for s in result.steps]),
        robot_seconds=result.robot_seconds, localize_seconds=result.localize_seconds, gone=result.gone,
        intercepted=result.intercepted, success_probability=result.success_probability, succeeded=result.success)


def run_episodes(search: SearchModel, planners: Sequence[tuple[str, Planner]], seed: int,
                 episodes: Sequence[int], max_snapshots: int | None = None) -> list[EpisodeRecord]:
    """Every planner on every episode (episode-major: the planners of one episode share its truth)."""
    records = []
    for episode in episodes:
        truth = episode_truth(search, seed, episode)
        for name, planner in planners:
            records.append(run_crn_episode(search, name, planner, seed, episode, truth, max_snapshots))
    return records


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


def _init_pool_worker(payload: Payload) -> None:
    """Pool initializer: keep the payload, and one BLAS thread per worker process (they share the cores)."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)
    _POOL_PAYLOAD[:] = [payload]


# ---------------------------------------------------------------------------- the result


@dataclass
class EvaluationResult:
    """Every record of an evaluation, sorted by planner (in spec order) then episode."""

    scenario_name: str
    scenario_toml: str | None
    seed: int
    episodes: int
    planners: tuple[str, ...]
    specs: list[dict[str, Any]]
    records: list[EpisodeRecord]
    lower_bound: float | None
    bound_confidence: float | None
    max_snapshots: int | None
    seconds: float
    run_id: int | None = None

    def records_of(self, planner: str) -> list[EpisodeRecord]:
        if planner not in self.planners:
            raise EvaluationError(f"no planner {planner!r} in this evaluation; planners: "
                                  f"{', '.join(self.planners)}")
        return [r for r in self.records if r.planner == planner]

    def metrics(self, reference: str | None = None, confidence: float = CONFIDENCE) -> list[PlannerMetrics]:
        """Per-planner summaries; with ``reference``, paired differences against it."""
        return summarize(self.records, reference, confidence)

    def outcomes(self) -> list[tuple[Any, ...]]:
        """The records without timings: what must not depend on workers or scheduler."""
        return [r.outcome() for r in self.records]


# ---------------------------------------------------------------------------- evaluate


def _chunks(episodes: int, chunk_size: int) -> Iterator[tuple[int, int]]:
    for start in range(0, episodes, chunk_size):
        yield start, min(episodes, start + chunk_size)


def _default_chunk_size(episodes: int, workers: int) -> int:
    return max(1, min(50, math.ceil(episodes / (4 * max(1, workers)))))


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
    if episodes < 0:
        raise EvaluationError(f"episodes must be >= 0, got {episodes}")
    if workers < 1:
        raise EvaluationError(f"workers must be >= 1, got {workers}")
    if seed < 0:
        raise EvaluationError(f"seed must be >= 0 (numpy seeds are non-negative), got {seed}")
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
        size = chunk_size or _default_chunk_size(episodes, 1)
        for start, stop in _chunks(episodes, size):
            finished(start, run_episodes(search, planners, seed, range(start, stop), max_snapshots))
    else:
        assert toml is not None
        payload = Payload(uuid.uuid4().hex, toml, specs)
        if scheduler is not None:
            _run_dask(scheduler, payload, seed, episodes, max_snapshots, chunk_size, finished)
        else:
            size = chunk_size or _default_chunk_size(episodes, workers)
            tasks = [Chunk(payload.token, seed, a, b, max_snapshots) for a, b in _chunks(episodes, size)]
            _run_pool(workers, payload, tasks, finished)
    order = {name: i for i, name in enumerate(names)}
    records = sorted((r for chunk in results.values() for r in chunk),
                     key=lambda r: (order[r.planner], r.episode))
    return EvaluationResult(search.name, toml, int(seed), int(episodes), tuple(names), described, records,
                            lower_bound, confidence, max_snapshots, time.perf_counter() - started, run_id)


def _run_pool(workers: int, payload: Payload, tasks: list[Chunk],
              finished: Callable[[int, list[EpisodeRecord]], None]) -> None:
    """Chunks on a local process pool. Ctrl-C reaches this process only: the workers start with SIGINT
    ignored (a terminal sends it to the whole process group, and a worker interrupted while it imports
    prints a traceback), and on any error the workers are terminated instead of finishing their chunks."""
    # spawn, not fork: the caller may run threads (a progress bar, a Dask client) that fork copies mid-lock
    context = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=min(workers, max(1, len(tasks))), mp_context=context,
                               initializer=_init_pool_worker, initargs=(payload,))
    pending: dict[Any, Chunk] = {}
    try:
        with _sigint_ignored():  # the workers are spawned by these submits and inherit the disposition
            pending = {pool.submit(run_chunk, task): task for task in tasks}
        while pending:
            completed, _ = wait(pending, return_when=FIRST_COMPLETED)
            for future in completed:
                task = pending.pop(future)
                finished(task.start, future.result())
    except BaseException:
        processes = list(getattr(pool, "_processes", {}).values())  # CPython keeps them there
        manager = getattr(pool, "_executor_manager_thread", None)
        pool.shutdown(wait=False, cancel_futures=True)
        for process in processes:
            process.terminate()
        # let the pool's manager thread see its workers gone and close its wake-up pipe now: left running,
        # it races the interpreter's exit hook, which then writes to the closing pipe (Python 3.11 prints
        # "Exception ignored ... OSError: Bad file descriptor")
        if manager is not None:
            manager.join(timeout=30)
        raise
    pool.shutdown()


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    """SIGINT ignored inside the block (main thread only; elsewhere signals cannot be set)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _run_dask(scheduler: str | Any, payload: Payload, seed: int, episodes: int, max_snapshots: int | None,
              chunk_size: int | None, finished: Callable[[int, list[EpisodeRecord]], None]) -> None:
    try:
        import distributed
    except ImportError as exc:
        raise EvaluationError("a Dask scheduler needs the 'distributed' package: pip install "
                              "'armsearch[dask]' (or 'dask[distributed]')") from exc
    own = isinstance(scheduler, str)
    try:
        client = distributed.Client(scheduler) if own else scheduler
    except OSError as exc:
        raise EvaluationError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from exc
    try:
        n_workers = max(1, len(client.scheduler_info().get("workers", {})))
        size = chunk_size or _default_chunk_size(episodes, n_workers)
        tasks = [Chunk(payload.token, seed, a, b, max_snapshots) for a, b in _chunks(episodes, size)]
        shared = client.scatter(payload, broadcast=True)  # once per worker, not once per chunk
        futures = client.map(run_chunk, tasks, payload=shared, pure=False)
        starts = {future.key: task.start for future, task in zip(futures, tasks, strict=True)}
        try:
            for future in distributed.as_completed(futures):
                finished(starts[future.key], future.result())
        except BaseException:
            client.cancel(futures)
            raise
    finally:
        if own:
            client.close()
