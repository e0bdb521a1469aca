"""What a batch of simulated searches measured, per planner, with 95% intervals.

One :class:`EpisodeRecord` per (planner, episode). Definitions:

* ``snapshots``: snapshots taken before the search ended; ``travel_m``: camera travel in metres.
* ``robot_seconds``: the robot clock at the end of the run (the push included, when there was one):
  decisions, camera travel, settling, capture and detection (:mod:`armsearch.search.timing`).
* ``success``: the declaration is right (a declared block is covered by the true placement at the
  last picture, a declared "absent" is right iff the object is absent; see
  ``search.stopping.is_correct``), whatever ended the search, the snapshot budget included (there
  the best declaration is made), *and* the push on a declared block met the object before it left
  the workspace (a static object is met exactly when the block is right; a drifting object's block
  declared at the budget is not pushed). Declaring "absent" or "gone" leaves nothing to push: it
  succeeds when the object is absent. A drifting object that left first (``gone``) is a failure.
* ``wrong``: the search was ended by the stop rule or the planner *and* its declaration is wrong: a
  confident mistake. A search cut off by the budget is never counted as wrong, it counts in
  ``hit_budget`` (whether its forced declaration happens to be right or not).
* decision times: every call of ``Planner.plan`` in the episode (the snapshots and the final
  decision that ended the search, if any), in milliseconds; the median and 95th percentile are over
  all decisions of all episodes of the planner, pooled.

Means get two-sided 95% Student-t intervals, ``mean +- t_{n-1, 0.975} s / sqrt(n)`` (for the 0/1
metrics this is the Wald interval on a proportion). Planners evaluated with common random numbers
(:mod:`armsearch.evaluation.montecarlo`) are compared on the same episodes: the paired difference
of a metric is the mean of its per-episode differences with that mean's t interval, much narrower
than the difference of two independent intervals when the planners see the same truths and noise.

Two metrics also get *controlled* estimates, of the same expectation with less noise:

* ``snapshots`` (:mod:`armsearch.evaluation.controlvariates`): the episode's luck (its martingale
  control variates) regressed out, cross-fitted so that it stays unbiased. They need the records'
  ``luck``, which the common-random-numbers evaluation records; records without it (stored by an older
  version) get none.
* ``robot_seconds``: the same luck regression as ``snapshots``.
* ``success``: the probability, under the final belief, that the search succeeds
  (``success_probability``: the declaration is right and, for a drifting object, the belief moved on
  to the push touches it) instead of whether it did (Rao-Blackwellization: the truth given
  everything observed is distributed as that belief, so the two have the same expectation, and the
  probability varies far less than a 0/1 outcome).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np

from armsearch.evaluation.controlvariates import FEATURES, controlled_values
from armsearch.pomdp.errors import ArmsearchError

StopReason = Literal["rule", "planner", "budget"]
#: The per-episode metrics that get means, intervals and paired differences.
METRICS: tuple[str, ...] = ("snapshots", "travel_m", "success", "wrong", "hit_budget", "robot_seconds", "gone")
#: The metrics that also get controlled estimates (luck removed).
CONTROLLED_METRICS: tuple[str, ...] = ("snapshots", "success", "robot_seconds")
#: The metrics whose controlled estimates regress out the luck.
LUCK_METRICS: tuple[str, ...] = ("snapshots", "robot_seconds")
CONFIDENCE = 0.95


class MetricsError(ArmsearchError, ValueError):
    """Records cannot be summarized or compared as asked."""


@dataclass(frozen=True)
class EpisodeRecord:
    """The outcome of one planner on one episode (truth and detector noise shared by all planners)."""

    planner: str
    episode: int
    truth: int
    truth_name: str
    #: ``"r{row}c{col}"`` of the declared block, or ``"absent"``
    declared: str
    declared_probability: float
    correct: bool
    stopped_by: StopReason
    snapshots: int
    travel_m: float
    #: milliseconds of every ``plan`` call, in order
    decision_ms: tuple[float, ...]
    seconds: float
    #: the episode's luck, one sum of martingale differences per control-variate feature
    #: (:data:`armsearch.evaluation.controlvariates.FEATURES`); empty when not recorded
    luck: tuple[float, ...] = ()
    #: robot clock at the end of the run and at the declaration (nan: not recorded)
    robot_seconds: float = math.nan
    localize_seconds: float = math.nan
    #: the object left the workspace first; the push touched it (None: no push)
    gone: bool = False
    intercepted: bool | None = None
    #: P(success | everything observed); None: not recorded (then the declaration's probability)
    success_probability: float | None = None
    #: the search succeeded (:class:`~armsearch.evaluation.episode.Episode`); None: not recorded (then correct)
    succeeded: bool | None = None

    @property
    def wrong(self) -> bool:
        """Stopped by the rule or the planner with a wrong declaration (budget hits excluded)."""
        return self.stopped_by != "budget" and not self.correct

    @property
    def hit_budget(self) -> bool:
        return self.stopped_by == "budget"

    @property
    def success(self) -> bool:
        return self.correct if self.succeeded is None else self.succeeded

    @property
    def success_estimate(self) -> float:
        """The Rao-Blackwellized success: :attr:`success_probability`, or the declaration's probability."""
        return self.declared_probability if self.success_probability is None else self.success_probability

    @property
    def decisions(self) -> int:
        return len(self.decision_ms)

    @property
    def decision_ms_median(self) -> float:
        return float(np.median(self.decision_ms)) if self.decision_ms else math.nan

    @property
    def decision_ms_p95(self) -> float:
        return float(np.percentile(self.decision_ms, 95)) if self.decision_ms else math.nan

    def value(self, metric: str) -> float:
        """One of :data:`METRICS` as a float (booleans as 0/1)."""
        if metric not in METRICS:
            raise MetricsError(f"unknown metric {metric!r}; metrics are: {', '.join(METRICS)}")
        return float(getattr(self, metric))

    def outcome(self) -> tuple[Any, ...]:
        """Everything but the wall-clock timings (and the robot clock, which charges measured decision
        times): equal for equal seeds, whatever ran the episode."""
        return (self.planner, self.episode, self.truth, self.truth_name, self.declared,
                self.declared_probability, self.correct, self.stopped_by, self.snapshots, self.travel_m,
                self.decisions, self.luck, self.gone, self.intercepted, self.success_probability, self.succeeded)


@dataclass(frozen=True)
class Interval:
    """A mean with its two-sided confidence interval over ``n`` values (``nan`` bounds when n < 2)."""

    mean: float
    low: float
    high: float
    n: int
    std: float
    confidence: float = CONFIDENCE

    @property
    def half_width(self) -> float:
        return (self.high - self.low) / 2.0

    def as_dict(self) -> dict[str, float | int]:
        return {"mean": self.mean, "low": self.low, "high": self.high, "n": self.n, "std": self.std}


def t_interval(values: Iterable[float], confidence: float = CONFIDENCE) -> Interval:
    """Mean and Student-t interval ``mean +- t_{n-1,(1+c)/2} s/sqrt(n)`` (s the sample standard deviation)."""
    # imported here: scipy.stats takes most of a second to import and the workers never need it
    from scipy import stats

    if not 0.0 < confidence < 1.0:
        raise MetricsError(f"confidence must lie in (0, 1), got {confidence}")
    x = np.asarray(list(values), dtype=float)
    n = int(x.size)
    if n == 0:
        raise MetricsError("no values to average (no episodes for this planner)")
    mean = float(x.mean())
    if n < 2:
        return Interval(mean, math.nan, math.nan, n, math.nan, confidence)
    std = float(x.std(ddof=1))
    half = float(stats.t.ppf(0.5 + confidence / 2.0, n - 1)) * std / math.sqrt(n)
    return Interval(mean, mean - half, mean + half, n, std, confidence)


@dataclass(frozen=True)
class PlannerMetrics:
    """The summary of one planner's episodes."""

    planner: str
    episodes: int
    snapshots: Interval
    travel_m: Interval
    success: Interval
    wrong: Interval
    hit_budget: Interval
    robot_seconds: Interval
    gone: Interval
    budget_hits: int
    wrong_declarations: int
    decisions: int
    decision_ms_median: float
    decision_ms_p95: float
    #: paired differences (this planner minus the reference) per metric; empty for the reference itself
    versus: dict[str, Interval] = field(default_factory=dict)
    reference: str | None = None
    #: controlled estimates of :data:`CONTROLLED_METRICS` (module docstring), and of their paired
    #: differences; snapshots only when the records carry luck and are enough to fit
    controlled: dict[str, Interval] = field(default_factory=dict)
    versus_controlled: dict[str, Interval] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"planner": self.planner, "episodes": self.episodes}
        for metric in METRICS:
            out[metric] = getattr(self, metric).as_dict()
        out |= {"budget_hits": self.budget_hits, "wrong_declarations": self.wrong_declarations,
                "decisions": self.decisions, "decision_ms_median": self.decision_ms_median,
                "decision_ms_p95": self.decision_ms_p95}
        if self.reference is not None and self.versus:
            out["versus"] = {"reference": self.reference} | {m: iv.as_dict() for m, iv in self.versus.items()}
        if self.controlled:
            out["controlled"] = {m: iv.as_dict() for m, iv in self.controlled.items()}
        if self.reference is not None and self.versus_controlled:
            out["versus_controlled"] = {"reference": self.reference} | {
                m: iv.as_dict() for m, iv in self.versus_controlled.items()}
        return out


def planner_names(records: Iterable[EpisodeRecord]) -> list[str]:
    """Planner names in order of first appearance."""
    return list(dict.fromkeys(r.planner for r in records))


def _by_planner(records: Sequence[EpisodeRecord]) -> dict[str, list[EpisodeRecord]]:
    groups: dict[str, list[EpisodeRecord]] = {}
    for r in records:
        groups.setdefault(r.planner, []).append(r)
    return groups


def summarize_planner(records: Sequence[EpisodeRecord], confidence: float = CONFIDENCE) -> PlannerMetrics:
    """Means, intervals and pooled decision times of one planner's records."""
    names = planner_names(records)
    if len(names) != 1:
        raise MetricsError(f"summarize_planner takes the records of one planner, got {names or 'none'}")
    times = np.concatenate([np.asarray(r.decision_ms, dtype=float) for r in records])
    intervals = {m: t_interval((r.value(m) for r in records), confidence) for m in METRICS}
    controlled = {}
    if _has_luck(records):
        for metric in LUCK_METRICS:
            values = np.array([r.value(metric) for r in records])
            if not np.all(np.isfinite(values)):
                continue
            adjusted = controlled_values(values, np.array([r.luck for r in records]),
                                         np.array([r.episode for r in records]))
            if adjusted is not None:
                controlled[metric] = t_interval(adjusted, confidence)
    controlled["success"] = t_interval((r.success_estimate for r in records), confidence)
    return PlannerMetrics(
        planner=names[0], episodes=len(records), **intervals,
        budget_hits=sum(r.hit_budget for r in records), wrong_declarations=sum(r.wrong for r in records),
        decisions=int(times.size),
        decision_ms_median=float(np.median(times)) if times.size else math.nan,
        decision_ms_p95=float(np.percentile(times, 95)) if times.size else math.nan,
        controlled=controlled,
    )


def _has_luck(records: Iterable[EpisodeRecord]) -> bool:
    return all(len(r.luck) == len(FEATURES) for r in records)


def paired_difference(records: Sequence[EpisodeRecord], planner: str, reference: str, metric: str,
                      confidence: float = CONFIDENCE) -> Interval:
    """Mean over episodes of ``metric(planner) - metric(reference)``, with its t interval.

    Both planners must have run exactly the same episodes (the common random numbers pair them).
    """
    a, b = _paired(records, planner, reference)
    return t_interval((a[e].value(metric) - b[e].value(metric) for e in sorted(a)), confidence)


def controlled_difference(records: Sequence[EpisodeRecord], planner: str, reference: str, metric: str,
                          confidence: float = CONFIDENCE) -> Interval | None:
    """:func:`paired_difference` of a controlled estimate (module docstring): snapshots and robot seconds
    with both planners' luck regressed out (cross-fitted, unbiased; None when a planner's records carry no
    luck, or no robot times, or there are too few episodes to fit), success by its probabilities."""
    if metric not in CONTROLLED_METRICS:
        raise MetricsError(f"no controlled estimate of {metric!r}; there are: {', '.join(CONTROLLED_METRICS)}")
    a, b = _paired(records, planner, reference)
    episodes = sorted(a)
    if metric == "success":
        return t_interval((a[e].success_estimate - b[e].success_estimate for e in episodes), confidence)
    if not (_has_luck(a.values()) and _has_luck(b.values())):
        return None
    differences = np.array([a[e].value(metric) - b[e].value(metric) for e in episodes])
    if not np.all(np.isfinite(differences)):
        return None
    luck = np.array([a[e].luck + b[e].luck for e in episodes])
    adjusted = controlled_values(differences, luck, np.array(episodes))
    return None if adjusted is None else t_interval(adjusted, confidence)


def _paired(records: Sequence[EpisodeRecord], planner: str, reference: str
            ) -> tuple[dict[int, EpisodeRecord], dict[int, EpisodeRecord]]:
    groups = _by_planner(records)
    for name in (planner, reference):
        if name not in groups:
            raise MetricsError(f"no records of planner {name!r}; planners: {', '.join(groups) or 'none'}")
    a = {r.episode: r for r in groups[planner]}
    b = {r.episode: r for r in groups[reference]}
    if a.keys() != b.keys():
        only_a, only_b = sorted(a.keys() - b.keys()), sorted(b.keys() - a.keys())
        raise MetricsError(f"planners {planner!r} and {reference!r} ran different episodes (only {planner}: "
                           f"{only_a[:5]}, only {reference}: {only_b[:5]}); paired differences need the "
                           "same ones")
    return a, b


def summarize(records: Sequence[EpisodeRecord], reference: str | None = None,
              confidence: float = CONFIDENCE) -> list[PlannerMetrics]:
    """One :class:`PlannerMetrics` per planner (in order of appearance); with ``reference``, each other
    planner also gets its paired differences against it (``versus``)."""
    groups = _by_planner(records)
    if reference is not None and reference not in groups:
        raise MetricsError(f"reference planner {reference!r} has no records; planners: {', '.join(groups)}")
    out = []
    for name, group in groups.items():
        summary = summarize_planner(group, confidence)
        if reference is not None and name != reference:
            versus = {m: paired_difference(records, name, reference, m, confidence) for m in METRICS}
            controlled = {m: iv for m in CONTROLLED_METRICS
                          if (iv := controlled_difference(records, name, reference, m, confidence)) is not None}
            summary = replace(summary, versus=versus, reference=reference, versus_controlled=controlled)
        out.append(summary)
    return out
