"""One search episode: plan, snapshot, observe, update the belief, stop, declare.

The loop is the same whatever produces the observations: :class:`ModelSensor` samples them from
the scenario's own detection model (the ``model`` backend); the robot layer plugs in a rendered
camera and a detector through the same :class:`Sensor` protocol.

A sensor that cannot take a snapshot (the arm did not get there, no usable picture, the detector
failed) raises :class:`SnapshotSkipped` after its own retries: the loop records a :class:`Fault`,
leaves the belief as it was and asks the planner again. A skipped attempt counts toward the
snapshot budget (``stop.max_snapshots`` bounds the *attempts*: the arm spent the time, and a fault
that never clears cannot loop for ever) but it is not a snapshot (``Episode.snapshots`` counts the
pictures that updated the belief).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal, NamedTuple, Protocol

import numpy as np

from armsearch.planners.base import Planner
from armsearch.pomdp.belief import entropy
from armsearch.pomdp.errors import ArmsearchError
from armsearch.search.detection import OBSERVATIONS, SEEN
from armsearch.search.stopping import (
    Declaration,
    best_declaration,
    is_correct,
    named_declaration,
    rule_stop,
    truth_json,
)
from armsearch.search.structured import HOME, SearchModel

StopReason = Literal["rule", "planner", "budget"]


class SnapshotSkipped(ArmsearchError):  # noqa: N818 (an outcome, not an error of the loop)
    """The sensor gave up on a snapshot (after its own retries); ``reason`` says why, ``kind`` what failed
    (e.g. ``arm``, ``camera``, ``detector``), ``reached`` whether the camera is at the viewpoint anyway."""

    def __init__(self, reason: str, *, kind: str = "sensor", reached: bool = False) -> None:
        super().__init__(reason)
        self.reason = reason
        self.kind = kind
        self.reached = reached


class Fault(NamedTuple):
    """A skipped snapshot attempt: its 1-based attempt number (snapshots and skips), viewpoint, reason."""

    attempt: int
    viewpoint: int
    reason: str
    kind: str = "sensor"


class Sensor(Protocol):
    """Takes the snapshot of a viewpoint and says whether the object was seen (0 = O1) or not (1 = O2)."""

    def observe(self, viewpoint: int) -> int: ...


class ModelSensor:
    """Observations sampled from the scenario's detection model for a fixed true hypothesis."""

    def __init__(self, search: SearchModel, truth: int, rng: np.random.Generator) -> None:
        self.search = search
        self.truth = truth
        self.rng = rng

    def observe(self, viewpoint: int) -> int:
        p_seen = float(self.search.likelihood(viewpoint, SEEN)[self.truth])
        return SEEN if self.rng.random() < p_seen else 1 - SEEN


@dataclass(frozen=True)
class Step:
    """One snapshot and what it did to the belief."""

    index: int
    viewpoint: int
    name: str
    block: tuple[int, int]
    zoom: int
    observation: str
    max_belief: float
    entropy_bits: float
    travel_m: float
    plan_seconds: float
    belief: np.ndarray = field(repr=False)
    attempt: int = 0  # 1-based attempt number (snapshots and skipped attempts); 0 = not recorded


@dataclass
class Episode:
    """The record of one search."""

    truth: int
    prior: np.ndarray
    steps: list[Step]
    declaration: Declaration
    stopped_by: StopReason
    correct: bool
    seconds: float
    faults: list[Fault] = field(default_factory=list)

    @property
    def snapshots(self) -> int:
        return len(self.steps)

    @property
    def attempts(self) -> int:
        """Snapshots plus skipped attempts: what the budget bounds."""
        return len(self.steps) + len(self.faults)

    @property
    def travel_m(self) -> float:
        return float(sum(step.travel_m for step in self.steps))

    @property
    def localized(self) -> bool:
        """The search stopped on its own (not at the budget) with a block declared."""
        return self.stopped_by != "budget" and isinstance(self.declaration.target, tuple)

    def summary(self, search: SearchModel) -> dict[str, Any]:
        """The JSON result of ``armsearch run``."""
        return {"localized": self.localized, "declared": self.declaration.as_json(),
                "truth": truth_json(search, self.truth), "correct": self.correct, "snapshots": self.snapshots,
                "travel_m": round(self.travel_m, 6), "seconds": round(self.seconds, 6),
                "stopped_by": self.stopped_by, "faults": len(self.faults)}


def sample_truth(search: SearchModel, rng: np.random.Generator) -> int:
    """A true hypothesis drawn from the scenario's prior."""
    return int(rng.choice(search.n_hypotheses, p=search.prior))


def run_episode(search: SearchModel, planner: Planner, sensor: Sensor, truth: int, *,
                max_snapshots: int | None = None, on_step: Callable[[Step], None] | None = None,
                on_fault: Callable[[Fault], None] | None = None) -> Episode:
    """Search until the stop rule, the planner or the snapshot budget ends it.

    ``max_snapshots`` (default: the scenario's ``stop.max_snapshots``) bounds the attempts, snapshots
    plus skipped ones; ``on_step`` sees every snapshot, ``on_fault`` every :class:`SnapshotSkipped`.
    """
    scenario = search.scenario
    budget = max_snapshots if max_snapshots is not None else (scenario.stop.max_snapshots if scenario else 40)
    started = time.perf_counter()
    planner.reset()
    belief, pose = search.prior.copy(), HOME
    steps: list[Step] = []
    faults: list[Fault] = []
    declaration: Declaration | None = None
    stopped_by: StopReason = "budget"
    while len(steps) + len(faults) < budget:
        plan_started = time.perf_counter()
        decision = planner.plan(belief, pose)
        plan_seconds = time.perf_counter() - plan_started
        if decision.is_final:
            stopped_by = "planner"
            declaration = (best_declaration(search, belief) if decision.declaration is None
                           else named_declaration(search, belief, decision.declaration))
            break
        viewpoint = int(decision.viewpoint)
        try:
            observation = sensor.observe(viewpoint)
        except SnapshotSkipped as skipped:
            fault = Fault(len(steps) + len(faults) + 1, viewpoint, skipped.reason, skipped.kind)
            faults.append(fault)
            if skipped.reached:
                pose = viewpoint
            if on_fault is not None:
                on_fault(fault)
            continue
        belief = search.update(belief, viewpoint, observation)
        step = Step(len(steps) + 1, viewpoint, search.viewpoint_names[viewpoint],
                    search.lattice.row_col(int(search.viewpoints.centre[viewpoint])),
                    int(search.viewpoints.level[viewpoint]), OBSERVATIONS[observation], float(belief.max()),
                    entropy(belief), float(search.travel_m(pose, viewpoint)), plan_seconds, belief,
                    len(steps) + len(faults) + 1)
        steps.append(step)
        pose = viewpoint
        if on_step is not None:
            on_step(step)
        declaration = rule_stop(search, belief, viewpoint, observation)
        if declaration is not None:
            stopped_by = "rule"
            break
    if declaration is None:
        declaration = best_declaration(search, belief)
    return Episode(truth, search.prior.copy(), steps, declaration, stopped_by,
                   is_correct(search, declaration, truth), time.perf_counter() - started, faults)
