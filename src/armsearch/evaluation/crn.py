"""Common random numbers: per-episode generators, the sensor that draws from them, and one planner's episode.

Common random numbers make the comparison of planners paired: episode ``i`` has one true
hypothesis, drawn from the prior with ``default_rng([seed, i, 0])``, for every planner, and one
detector-noise stream: the k-th snapshot (k = 0, 1, ...) at viewpoint ``v`` in episode ``i`` sees
the object iff ``default_rng([seed, i, 1, v, k]).random() < P(O1 | v, truth)`` (:class:`CRNSensor`).
Two planners that look at the same viewpoint for the k-th time see the same outcome, so their
per-episode differences carry no noise of their own. A drifting object's j-th move (between
pictures j - 1 and j, and to the push) uses ``default_rng([seed, i, 3, j]).random()``.

A planner that draws random numbers of its own can be made reproducible too: if it has a method
``reseed(rng: numpy.random.Generator)``, it is called before every episode with
``default_rng([seed, i, 2])`` (``run_episode`` then calls ``reset()``, which must keep that rng).

Call :func:`run_crn_episode` for one planner on one episode, :func:`run_episodes` for several of each.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np

from armsearch.evaluation.controlvariates import episode_luck
from armsearch.evaluation.episode import ModelSensor, Reading, run_episode, sample_truth
from armsearch.evaluation.errors import EvaluationError
from armsearch.evaluation.metrics import EpisodeRecord
from armsearch.planners.base import Decision, Planner
from armsearch.search.detection import OBSERVATIONS
from armsearch.search.structured import SearchModel

#: Stream tags of the common random numbers: [seed, episode, TAG, ...].
TRUTH_STREAM, SENSOR_STREAM, PLANNER_STREAM, MOTION_STREAM = 0, 1, 2, 3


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


__all__ = ["MOTION_STREAM", "PLANNER_STREAM", "SENSOR_STREAM", "TRUTH_STREAM", "CRNSensor", "crn_uniform",
           "episode_truth", "run_crn_episode", "run_episodes"]
