"""The result of an evaluation: :class:`EvaluationResult`, every episode record with how it was produced."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from armsearch.evaluation.errors import EvaluationError
from armsearch.evaluation.metrics import CONFIDENCE, EpisodeRecord, PlannerMetrics, summarize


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


__all__ = ["EvaluationResult"]
