"""Where an evaluation writes its results as they arrive: the :class:`ResultSink` protocol.

:func:`armsearch.evaluation.montecarlo.evaluate_planners` records the run first, then appends each
finished chunk of episodes; :class:`armsearch.evaluation.store.ResultStore` (an SQLite file) implements
it, and so can anything else with these two methods (a list in memory, a database of one's own).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

from armsearch.evaluation.metrics import EpisodeRecord


@runtime_checkable
class ResultSink(Protocol):
    """Receives an evaluation run: ``begin_run`` once (returns the run's id), then ``add_episodes`` per chunk."""

    def begin_run(self, *, scenario_name: str, scenario_toml: str, seed: int, episodes: int,
                  planners: Sequence[dict[str, Any]], lower_bound: float | None,
                  bound_confidence: float | None = None, max_snapshots: int | None = None) -> int:
        """Record a new run (before its episodes arrive) and return its id."""
        ...

    def add_episodes(self, run_id: int, records: Sequence[EpisodeRecord]) -> None:
        """Append the records of one finished chunk of run ``run_id``."""
        ...


__all__ = ["ResultSink"]
