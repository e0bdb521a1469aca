"""The executors of an evaluation's chunks: a local process pool (:func:`run_pool`) or a Dask cluster
(:func:`run_dask`). Both call ``finished(start, records)`` in this process as each chunk arrives."""

from __future__ import annotations

import contextlib
import multiprocessing
import signal
import threading
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any

from armsearch.evaluation.errors import EvaluationError
from armsearch.evaluation.metrics import EpisodeRecord
from armsearch.evaluation.workers import Chunk, Payload, chunk_ranges, default_chunk_size, init_pool_worker, run_chunk

#: Called with the first episode of a chunk and its records.
Finished = Callable[[int, list[EpisodeRecord]], None]


def run_pool(workers: int, payload: Payload, tasks: list[Chunk], finished: Finished) -> None:
    """Chunks on a local process pool. Ctrl-C reaches this process only: the workers start with SIGINT
    ignored (a terminal sends it to the whole process group, and a worker interrupted while it imports
    prints a traceback), and on any error the workers are terminated instead of finishing their chunks."""
    # spawn, not fork: the caller may run threads (a progress bar, a Dask client) that fork copies mid-lock
    context = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=min(workers, max(1, len(tasks))), mp_context=context,
                               initializer=init_pool_worker, initargs=(payload,))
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


def run_dask(scheduler: str | Any, payload: Payload, seed: int, episodes: int, max_snapshots: int | None,
             chunk_size: int | None, finished: Finished) -> None:
    """Chunks on a Dask cluster: ``scheduler`` is an address (a client is opened and closed here) or a
    ``distributed.Client``; the payload is scattered once to every worker. On any error the futures are cancelled."""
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
        size = chunk_size or default_chunk_size(episodes, n_workers)
        tasks = [Chunk(payload.token, seed, a, b, max_snapshots) for a, b in chunk_ranges(episodes, size)]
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


__all__ = ["Finished", "run_dask", "run_pool"]
