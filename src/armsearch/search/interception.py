"""Meeting the object after the search: where the arm puts its fingertips and when it touches the object.

Silaghi and Zheng's railway application ("a robotic arm can locate the pin ... and hit/push it ...
[on] a train carriage which is being slowly pushed by its engine") needs the reach to intercept: the
object keeps drifting while the arm comes down. The arm does what a person would: it puts its
fingertips on the object's line of travel at a point ``a`` a little ahead, arriving at ``t_a``, and
lets the object come (a static object is simply touched where it was seen).

A declared block ``c`` seen in the picture at ``t_c`` is covered by the object. Under a hypothesis h
(at ``t_a``, after the belief restricted to the hypotheses covering ``c`` has drifted there, one step
of :mod:`armsearch.search.motion`) the object's footprint spans ``[rear_h, front_h]`` along the axis
(block coordinates, block centres at integers) and moves on at its speed ``v_h``. The push touches it

* at ``t_a`` if ``rear_h <= a <= front_h``,
* at ``t_a + (a - front_h) / v_h`` if ``front_h < a`` (it arrives; ``a`` lies on the lattice, so it
  arrives before it leaves), and never if ``rear_h > a`` (it passed) or ``v_h = 0``,

provided the footprint also spans the fingertips across the axis (the centre of ``c`` there). The
aim is the candidate ``a`` (from the centre of ``c``, in steps of half a tracked position, up to
:data:`AHEAD_BLOCKS` ahead) that minimizes the expected price: the time cost of the seconds until
contact plus the scenario's price of a failure times P(no contact). For a static object that is the
centre of ``c``, touched exactly when ``c`` is right.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from armsearch.search.structured import SearchModel

#: How far ahead of the declared block, in blocks, the fingertips may wait for the object.
AHEAD_BLOCKS = 3.0


@dataclass(frozen=True)
class ReachPlan:
    """The push: fingertips at ``target_m`` (table frame, metres) at robot time ``arrive_s``, waiting for
    the object; ``contact_s`` the expected contact time (``arrive_s`` for a static object), ``seconds``
    the arm's travel, ``speed_m_s`` the object's expected speed, ``probability`` P(contact)."""

    block: int
    target_m: tuple[float, float]
    arrive_s: float
    contact_s: float
    seconds: float
    speed_m_s: float
    probability: float

    def as_json(self) -> dict[str, float | list[float]]:
        return {"target_m": [round(v, 6) for v in self.target_m], "arrive_s": round(self.arrive_s, 6),
                "contact_s": round(self.contact_s, 6), "reach_s": round(self.seconds, 6),
                "speed_m_s": round(self.speed_m_s, 6), "probability": round(self.probability, 6)}


class Contact(NamedTuple):
    """What a push did: whether it touched the object, and the robot clock then (or when it gave up)."""

    touched: bool
    at_s: float


def _extents(search: SearchModel) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per live hypothesis: rear and front along the axis, low and high across it (block coordinates), speed."""
    pl, motion = search.placements, search.motion
    live = np.flatnonzero(motion.placement >= 0)
    p = motion.placement[live]
    along = motion.along_blocks(live)
    if motion.axis == "cols":
        length, cross, width = pl.width[p], pl.top[p], pl.height[p]
    else:
        length, cross, width = pl.height[p], pl.left[p], pl.width[p]
    return (along - 0.5, along + length - 0.5, cross - 0.5, cross + width - 0.5,
            motion.speeds_of(live) / search.lattice.block_m)


def _block_coordinates(search: SearchModel, point_m: tuple[float, float]) -> tuple[float, float]:
    """(along, across) of a table point in block coordinates of the motion axis."""
    col = point_m[0] / search.lattice.block_m - 0.5
    row = point_m[1] / search.lattice.block_m - 0.5
    return (col, row) if search.motion.axis == "cols" else (row, col)


def contact_delays(search: SearchModel, target_m: tuple[float, float]) -> np.ndarray:
    """Seconds after the fingertips arrive at ``target_m`` until each hypothesis (at that moment) touches
    them: 0 when it covers the point, inf when it never will (passed, beside the line, absent, gone)."""
    out = np.full(search.n_hypotheses, np.inf)
    live = np.flatnonzero(search.motion.placement >= 0)
    rear, front, low, high, speed = _extents(search)
    a, across = _block_coordinates(search, target_m)
    beside = (across < low) | (across > high) | (rear > a)
    with np.errstate(divide="ignore", invalid="ignore"):
        wait = np.where(front >= a, 0.0, (a - front) / speed)
    out[live] = np.where(beside | ~np.isfinite(wait), np.inf, wait)
    return out


def touches(search: SearchModel, hypothesis: int, target_m: tuple[float, float]) -> bool:
    """Whether the object under ``hypothesis`` covers the point ``target_m`` now."""
    return bool(contact_delays(search, target_m)[hypothesis] == 0.0)


def expected_speed(search: SearchModel, belief: np.ndarray, block: int) -> float:
    """E[speed | belief, the object covers ``block``] in m/s (0 for a static object)."""
    if search.is_static:
        return 0.0
    covers = search.hypothesis_blocks[:, [block]].toarray().ravel() > 0
    mass = belief[covers]
    if not mass.sum() > 0:
        return float(np.dot(search.motion.speeds_m_s, search.motion.speed_probabilities))
    return float(np.dot(mass, search.motion.speeds_of(np.flatnonzero(covers))) / mass.sum())


def reach_seconds(search: SearchModel, camera_m: np.ndarray, target_m: tuple[float, float]) -> float:
    """The arm's travel from the camera to the table point (at the camera speed), plus the settle time."""
    distance = float(np.linalg.norm(np.array([*target_m, 0.0]) - np.asarray(camera_m, dtype=float)))
    return distance / search.timing.camera_speed_m_s + search.timing.settle_s


def failure_price(search: SearchModel) -> float:
    """What a missed push costs in the units of the scenario's costs (its reward spread)."""
    return max(search.declare_correct - search.declare_wrong, 0.0)


def plan_reach(search: SearchModel, belief: np.ndarray, block: int, camera_m: np.ndarray, picture_s: float,
               now_s: float) -> ReachPlan:
    """The push on ``block`` (seen in the picture taken at ``picture_s``; ``belief`` is the belief then),
    starting at ``now_s`` with the camera at ``camera_m`` (x, y, z)."""
    centre = np.array(search.lattice.centre_m(block), dtype=float)
    speed = expected_speed(search, belief, block)
    covers = search.hypothesis_blocks[:, [block]].toarray().ravel() > 0
    seen = np.where(covers, belief, 0.0)
    if search.is_static or not seen.sum() > 0:
        target = (float(centre[0]), float(centre[1]))
        seconds = reach_seconds(search, camera_m, target)
        probability = float(seen.sum() / belief.sum()) if belief.sum() > 0 else 0.0
        return ReachPlan(block, target, now_s + seconds, now_s + seconds, seconds, speed, probability)
    seen = seen / seen.sum()
    axis = np.array([1.0, 0.0]) if search.motion.axis == "cols" else np.array([0.0, 1.0])
    step = search.lattice.block_m / (2 * search.motion.resolution)
    limit = (search.lattice.cols if search.motion.axis == "cols" else search.lattice.rows) * search.lattice.block_m
    best: tuple[float, ReachPlan] | None = None
    for k in range(int(AHEAD_BLOCKS * 2 * search.motion.resolution) + 1):
        point = centre + axis * k * step
        if float(point @ axis) > limit:
            break
        target = (float(point[0]), float(point[1]))
        seconds = reach_seconds(search, camera_m, target)
        delays = contact_delays(search, target)
        at_arrival = search.predict(seen, now_s + seconds - picture_s)
        met = np.isfinite(delays)
        probability = float(at_arrival[met].sum())
        wait = float(at_arrival[met] @ delays[met]) / probability if probability > 0 else 0.0
        price = (search.time_cost_per_s * (seconds + wait) * probability
                 + failure_price(search) * (1.0 - probability))
        plan = ReachPlan(block, target, now_s + seconds, now_s + seconds + wait, seconds, speed, probability)
        if best is None or price < best[0] - 1e-12:
            best = (price, plan)
    assert best is not None
    return best[1]


def success_probability(search: SearchModel, belief: np.ndarray, declaration: int | str, plan: ReachPlan | None,
                        picture_s: float) -> float:
    """P(success | the belief at the last picture): the declared block is covered then and the push of
    ``plan`` meets the object; a declared "absent" or "gone" (nothing to push) is right when the object
    is absent."""
    if isinstance(declaration, str):
        return float(belief[search.absent_index])
    assert plan is not None
    covers = search.hypothesis_blocks[:, [declaration]].toarray().ravel() > 0
    at_arrival = search.predict(np.where(covers, belief, 0.0), max(plan.arrive_s - picture_s, 0.0))
    return float(at_arrival[np.isfinite(contact_delays(search, plan.target_m))].sum())
