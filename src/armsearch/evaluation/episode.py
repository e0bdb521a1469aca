"""One search episode: plan, snapshot, observe, predict and update the belief, stop, declare, reach.

The loop is the same whatever produces the observations: :class:`ModelSensor` samples them from
the scenario's own detection model (the ``model`` backend), moving its true hypothesis with the
scenario's motion between pictures; the robot layer plugs in a rendered camera and a detector
through the same :class:`Sensor` protocol.

Robot time. The loop keeps the robot clock: each decision is charged its measured processor time
(all of its threads; other work on the machine does not inflate it) or the scenario's fixed
``decision_s``, then the sensor reports when it took the picture and when the detection was done
(:class:`Reading`). The belief is the belief at the time of the last picture; before the
next correction it is predicted over the interval between the two pictures
(:meth:`SearchModel.predict`, the identity for a static object). After a block is declared the
loop asks the sensor to push it (:func:`armsearch.search.interception.plan_reach`): a moving object
must be met where it will be.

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
from armsearch.search.detection import NOT_SEEN, OBSERVATIONS, SEEN
from armsearch.search.interception import Contact, ReachPlan, contact_delays, plan_reach, success_probability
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
    (e.g. ``arm``, ``camera``, ``detector``), ``reached`` whether the camera is at the viewpoint anyway,
    ``at_s`` the robot clock when it gave up (None: no time passed)."""

    def __init__(self, reason: str, *, kind: str = "sensor", reached: bool = False, at_s: float | None = None
                 ) -> None:
        super().__init__(reason)
        self.reason = reason
        self.kind = kind
        self.reached = reached
        self.at_s = at_s


class Fault(NamedTuple):
    """A skipped snapshot attempt: its 1-based attempt number (snapshots and skips), viewpoint, reason."""

    attempt: int
    viewpoint: int
    reason: str
    kind: str = "sensor"


class Reading(NamedTuple):
    """A snapshot's verdict (:data:`SEEN` = O1 or ``NOT_SEEN`` = O2), the robot clock when the picture was
    taken and when its detection was done."""

    observation: int
    picture_s: float
    done_s: float


class Sensor(Protocol):
    """Takes snapshots and pushes the object: the model's sampler, or a robot."""

    def observe(self, viewpoint: int, now_s: float) -> Reading:
        """Move to ``viewpoint`` starting at robot time ``now_s``, take the picture and detect."""
        ...

    def reach(self, plan: ReachPlan) -> Contact | bool:
        """Put the fingertips at ``plan.target_m`` by ``plan.arrive_s`` and wait for the object: whether it
        was touched and when (a plain bool: touched at ``plan.contact_s``)."""
        ...


class ModelSensor:
    """Observations sampled from the scenario's detection model, the truth moved by its motion model.

    The camera moves at the scenario's timing; between two pictures the true hypothesis takes one
    step of :meth:`Motion.sample <armsearch.search.motion.Motion.sample>` (the planner's own model).
    A static truth draws one uniform per snapshot from ``rng``; a drifting one draws its motion first.
    """

    def __init__(self, search: SearchModel, truth: int, rng: np.random.Generator) -> None:
        self.search = search
        self.truth = truth
        self.rng = rng
        self.pose = HOME
        self.picture_s = 0.0

    def _motion_uniform(self) -> float:
        return float(self.rng.random())

    def _seen_uniform(self, viewpoint: int) -> float:
        return float(self.rng.random())

    def drift(self, until_s: float) -> None:
        """Move the truth from the last picture to ``until_s`` (one step of the motion model)."""
        if not self.search.is_static:
            self.truth = self.search.motion.sample(self.truth, max(until_s - self.picture_s, 0.0),
                                                   self._motion_uniform())
        self.picture_s = until_s

    def observe(self, viewpoint: int, now_s: float) -> Reading:
        search, timing = self.search, self.search.timing
        picture = now_s + timing.travel_s(search.travel_m(self.pose, viewpoint)) + timing.settle_s
        self.drift(picture)
        self.pose = viewpoint
        p_seen = float(search.likelihood(viewpoint, SEEN)[self.truth])
        observation = SEEN if self._seen_uniform(viewpoint) < p_seen else NOT_SEEN
        return Reading(observation, picture, picture + timing.lag_s)

    def reach(self, plan: ReachPlan) -> Contact:
        self.drift(plan.arrive_s)
        delay = float(contact_delays(self.search, plan.target_m)[self.truth])
        return Contact(True, plan.arrive_s + delay) if np.isfinite(delay) else Contact(False, plan.arrive_s)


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
    picture_s: float = 0.0  # robot clock at the picture
    interval_s: float = 0.0  # seconds since the previous picture (the start): what the belief drifted over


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
    #: robot clock when the search ended (the declaration) and at the end of the run (the push, if any)
    localize_seconds: float = 0.0
    robot_seconds: float = 0.0
    #: the true hypothesis at the last picture, or at the push when there was one
    final_truth: int | None = None
    #: whether the push touched the object (None: no push, e.g. absent declared, or a static object's
    #: budget hit; a moving object's block declared at the budget was not pushed, so not caught: False)
    intercepted: bool | None = None
    reach: ReachPlan | None = None
    gone_index: int | None = None
    #: P(success | everything observed), the Rao-Blackwellized success (see ``evaluation.metrics``)
    success_probability: float = 0.0
    #: a declared block was right and its push met the object; or nothing was there to push (absent)
    success: bool = False

    @property
    def gone(self) -> bool:
        """The object left the workspace before the search ended or before the push met it."""
        return self.gone_index is not None and self.final_truth == self.gone_index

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
        final = self.truth if self.final_truth is None else self.final_truth
        return {"localized": self.localized, "declared": self.declaration.as_json(),
                "truth": truth_json(search, self.truth), "correct": self.correct, "snapshots": self.snapshots,
                "travel_m": round(self.travel_m, 6), "seconds": round(self.seconds, 6),
                "stopped_by": self.stopped_by, "faults": len(self.faults),
                "robot_seconds": round(self.robot_seconds, 6), "localize_seconds": round(self.localize_seconds, 6),
                "gone": self.gone, "intercepted": self.intercepted, "success": self.success,
                "final_truth": truth_json(search, final),
                "reach": None if self.reach is None else self.reach.as_json()}


def sample_truth(search: SearchModel, rng: np.random.Generator) -> int:
    """A true hypothesis drawn from the scenario's prior."""
    return int(rng.choice(search.n_hypotheses, p=search.prior))


def snapshot_budget(search: SearchModel, max_snapshots: int | None = None) -> int:
    """The attempts a search may make: ``max_snapshots``, else the scenario's ``stop.max_snapshots`` (40 for a
    model built without a scenario)."""
    if max_snapshots is not None:
        return int(max_snapshots)
    return search.scenario.stop.max_snapshots if search.scenario is not None else 40


def run_episode(search: SearchModel, planner: Planner, sensor: Sensor, truth: int | None = None, *,
                max_snapshots: int | None = None, on_step: Callable[[Step], None] | None = None,
                on_fault: Callable[[Fault], None] | None = None) -> Episode:
    """Search until the stop rule, the planner or the snapshot budget ends it, then push a declared block.

    ``truth`` is the true hypothesis at the start (default: the sensor's ``truth`` attribute, which a
    :class:`ModelSensor` has). ``max_snapshots`` (default: the scenario's ``stop.max_snapshots``) bounds
    the attempts, snapshots plus skipped ones; ``on_step`` sees every snapshot, ``on_fault`` every
    :class:`SnapshotSkipped`.
    """
    if truth is None:
        if getattr(sensor, "truth", None) is None:
            raise ArmsearchError("run_episode: give the true hypothesis (truth=...) or a sensor with a truth "
                                 "attribute")
        truth = int(sensor.truth)  # type: ignore[attr-defined]
    budget = snapshot_budget(search, max_snapshots)
    started = time.perf_counter()
    planner.reset()
    belief, pose = search.prior.copy(), HOME
    clock = picture_s = 0.0  # robot time now, and of the belief (the last picture)
    steps: list[Step] = []
    faults: list[Fault] = []
    declaration: Declaration | None = None
    stopped_by: StopReason = "budget"
    while len(steps) + len(faults) < budget:
        plan_started, plan_cpu = time.perf_counter(), time.process_time()
        decision = planner.plan(belief, pose)
        plan_seconds = time.perf_counter() - plan_started
        clock += search.timing.decision_charge(time.process_time() - plan_cpu)
        if decision.is_final:
            stopped_by = "planner"
            declaration = (best_declaration(search, belief) if decision.declaration is None
                           else named_declaration(search, belief, decision.declaration))
            break
        viewpoint = int(decision.viewpoint)
        try:
            reading = sensor.observe(viewpoint, clock)
        except SnapshotSkipped as skipped:
            fault = Fault(len(steps) + len(faults) + 1, viewpoint, skipped.reason, skipped.kind)
            faults.append(fault)
            if skipped.at_s is not None:
                clock = max(clock, float(skipped.at_s))
            if skipped.reached:
                pose = viewpoint
            if on_fault is not None:
                on_fault(fault)
            continue
        interval = reading.picture_s - picture_s
        belief = search.update(search.predict(belief, interval), viewpoint, reading.observation)
        picture_s, clock = reading.picture_s, max(clock, reading.done_s)
        step = Step(len(steps) + 1, viewpoint, search.viewpoint_names[viewpoint],
                    search.lattice.row_col(int(search.viewpoints.centre[viewpoint])),
                    int(search.viewpoints.level[viewpoint]), OBSERVATIONS[reading.observation], float(belief.max()),
                    entropy(belief), float(search.travel_m(pose, viewpoint)), plan_seconds, belief,
                    len(steps) + len(faults) + 1, picture_s, interval)
        steps.append(step)
        pose = viewpoint
        if on_step is not None:
            on_step(step)
        declaration = rule_stop(search, belief, viewpoint, reading.observation)
        if declaration is not None:
            stopped_by = "rule"
            break
    if declaration is None:
        declaration = best_declaration(search, belief)
    ending = conclude(search, sensor, belief, declaration, stopped_by, pose, picture_s, clock, truth)
    return Episode(truth, search.prior.copy(), steps, declaration, stopped_by, ending.correct,
                   time.perf_counter() - started, faults, clock, ending.robot_seconds, ending.final_truth,
                   ending.intercepted, ending.reach, search.gone_index, ending.success_probability, ending.success)


@dataclass(frozen=True)
class Ending:
    """How a search ended once declared: the push (if any), the judgement and the robot clock after it."""

    reach: ReachPlan | None
    intercepted: bool | None
    correct: bool
    success: bool
    success_probability: float
    #: the true hypothesis at the last picture (what the declaration is judged against) and at the end
    judged_truth: int
    final_truth: int
    robot_seconds: float


def conclude(search: SearchModel, sensor: Sensor, belief: np.ndarray, declaration: Declaration,
             stopped_by: StopReason, pose: int, picture_s: float, clock: float, truth: int) -> Ending:
    """End a search declared ``declaration`` at robot time ``clock`` (belief of the picture at ``picture_s``,
    camera at ``pose``): push a declared block (not after the budget), judge it against the sensor's truth
    (``sensor.truth``; ``truth``, the one at the start, for a sensor that does not say).

    A static object is pushed where it was seen, so success is the declaration being right; a moving one
    must also be met by the push before it leaves; "absent" or "gone" succeed when nothing is there.
    """
    judged = int(getattr(sensor, "truth", truth))  # the truth at the last picture, which the belief is about
    reach, intercepted, target = None, None, declaration.target
    if isinstance(target, tuple):
        target = search.lattice.index(*target)
        if stopped_by != "budget":  # a search cut off by the budget does not push its best guess
            reach = plan_reach(search, belief, target, search.pose_positions_m[pose + 1], picture_s, clock)
            outcome = sensor.reach(reach)
            intercepted, at = ((bool(outcome), reach.contact_s) if isinstance(outcome, bool)
                               else (bool(outcome.touched), float(outcome.at_s)))
            clock = max(clock, at)
        elif not search.is_static:
            intercepted = False  # a moving object that was not pushed was not caught
    if search.is_static:
        probability = declaration.probability
    elif intercepted is False and reach is None:
        probability = 0.0
    else:
        probability = success_probability(search, belief, target, reach, picture_s)
    correct = is_correct(search, declaration, judged)
    final = int(getattr(sensor, "truth", judged))
    if isinstance(target, str):  # nothing to push: right when there is nothing (absent or gone, same action)
        succeeded = judged == search.absent_index
    else:
        succeeded = correct and intercepted is not False and final != search.gone_index
    return Ending(reach, intercepted, bool(correct), bool(succeeded), float(probability), judged, final, clock)
