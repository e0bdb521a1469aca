"""Meeting the object after the search: where and when the arm's push lands on a (possibly moving) object.

Silaghi and Zheng's railway application ("a robotic arm can locate the pin ... and hit/push it ...
[on] a train carriage which is being slowly pushed by its engine") needs the reach to intercept: the
object keeps drifting while the arm comes down. A declared block ``c`` seen in the picture at time
``t_c`` is covered by the object, and a rigid object that covered the centre of ``c`` carries that
point with it (the continuous footprint of every hypothesis covers the centres of all blocks of its
placement, see :mod:`armsearch.search.motion`). The aim is that point at the contact time:

    aim(t) = centre(c) + E[speed | b, the object covers c] (t - t_c)   along the motion axis
    t_contact = t_now + reach_seconds(camera -> aim(t_contact))        (solved by fixed-point iteration)

with ``reach_seconds = distance / camera speed + settle`` (the fingertips come down to the table).
That fixes the contact time. The aim itself is then the point, on the line through ``aim`` along
the motion axis (offsets of up to one block, in steps of half a tracked position), that the belief
moved on to ``t_contact`` (restricted to the hypotheses covering ``c``) most probably touches: an
object one block wide along the axis leaves little margin around the drifted centre of ``c``.
The push succeeds when the true footprint at ``t_contact`` contains the aim; an object gone by then
was not caught. A static object gives aim = centre(c), so a push succeeds exactly when ``c`` is
right.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from armsearch.search.structured import SearchModel

#: Fixed-point iterations of the contact time (the object is much slower than the arm).
ITERATIONS = 6


@dataclass(frozen=True)
class ReachPlan:
    """Where (table frame, metres) and when (robot clock) the push meets the object."""

    block: int
    target_m: tuple[float, float]
    contact_s: float
    seconds: float
    speed_m_s: float

    def as_json(self) -> dict[str, float | list[float]]:
        return {"target_m": [round(v, 6) for v in self.target_m], "contact_s": round(self.contact_s, 6),
                "reach_s": round(self.seconds, 6), "speed_m_s": round(self.speed_m_s, 6)}


def expected_speed(search: SearchModel, belief: np.ndarray, block: int) -> float:
    """E[speed | belief, the object covers ``block``] in m/s (0 for a static object or no such mass)."""
    if search.is_static:
        return 0.0
    covers = search.hypothesis_blocks[:, [block]].toarray().ravel() > 0
    mass = belief[covers]
    if not mass.sum() > 0:
        return float(np.dot(search.motion.speeds_m_s, search.motion.speed_probabilities))
    return float(np.dot(mass, search.motion.speeds_of(np.flatnonzero(covers))) / mass.sum())


def plan_reach(search: SearchModel, belief: np.ndarray, block: int, camera_m: np.ndarray, picture_s: float,
               now_s: float) -> ReachPlan:
    """The push on ``block`` (seen in the picture taken at ``picture_s``; ``belief`` is the belief then),
    starting at ``now_s`` with the camera at ``camera_m`` (x, y, z)."""
    centre = np.array(search.lattice.centre_m(block), dtype=float)
    speed = expected_speed(search, belief, block)
    axis = np.array([1.0, 0.0]) if search.motion.axis == "cols" else np.array([0.0, 1.0])
    timing = search.timing
    seconds = 0.0
    aim = centre
    for _ in range(ITERATIONS):
        aim = centre + axis * speed * (now_s + seconds - picture_s)
        distance = float(np.linalg.norm(np.array([*aim, 0.0]) - np.asarray(camera_m, dtype=float)))
        seconds = distance / timing.camera_speed_m_s + timing.settle_s
    contact = now_s + seconds
    if not search.is_static:
        aim = _likeliest_touch(search, belief, block, aim, axis, contact - picture_s)
    return ReachPlan(block, (float(aim[0]), float(aim[1])), contact, seconds, speed)


def _likeliest_touch(search: SearchModel, belief: np.ndarray, block: int, aim: np.ndarray, axis: np.ndarray,
                     drift_s: float) -> np.ndarray:
    """The point near ``aim`` along ``axis`` most likely inside the object after ``drift_s`` seconds."""
    covers = search.hypothesis_blocks[:, [block]].toarray().ravel() > 0
    moved = search.predict(np.where(covers, belief, 0.0), drift_s)
    step = search.lattice.block_m / (2 * search.motion.resolution)
    offsets = np.arange(-2 * search.motion.resolution, 2 * search.motion.resolution + 1) * step
    offsets = offsets[np.argsort(np.abs(offsets), kind="stable")]  # ties: the nearest to the drifted centre
    points = aim[None, :] + offsets[:, None] * axis[None, :]
    touched = np.array([moved[touching(search, (float(x), float(y)))].sum() for x, y in points])
    return points[int(np.argmax(touched))]


def touching(search: SearchModel, target_m: tuple[float, float]) -> np.ndarray:
    """(H,) mask of the hypotheses whose continuous footprint contains the point ``target_m``."""
    pl, lattice, motion = search.placements, search.lattice, search.motion
    out = np.zeros(search.n_hypotheses, dtype=bool)
    live = np.flatnonzero(motion.placement >= 0)
    p = motion.placement[live]
    col = target_m[0] / lattice.block_m - 0.5  # block centres at integer coordinates
    row = target_m[1] / lattice.block_m - 0.5
    top, left = pl.top[p].astype(float), pl.left[p].astype(float)
    if motion.axis == "cols":
        left = motion.along_blocks(live)
    else:
        top = motion.along_blocks(live)
    out[live] = ((top - 0.5 <= row) & (row <= top + pl.height[p] - 0.5)
                 & (left - 0.5 <= col) & (col <= left + pl.width[p] - 0.5))
    return out


def touches(search: SearchModel, hypothesis: int, target_m: tuple[float, float]) -> bool:
    """Whether the object under ``hypothesis`` (its continuous footprint) contains the point ``target_m``."""
    return bool(touching(search, target_m)[hypothesis])


def success_probability(search: SearchModel, belief: np.ndarray, declaration: int | str, plan: ReachPlan | None,
                        picture_s: float) -> float:
    """P(success | the belief at the last picture): the declared block is covered then and the push of
    ``plan`` touches the object (the belief moved on to the contact time); a declared "absent" or "gone"
    (nothing to push) is right when the object is absent."""
    if isinstance(declaration, str):
        return float(belief[search.absent_index])
    covers = search.hypothesis_blocks[:, [declaration]].toarray().ravel() > 0
    assert plan is not None
    moved = search.predict(np.where(covers, belief, 0.0), max(plan.contact_s - picture_s, 0.0))
    return float(moved[touching(search, plan.target_m)].sum())
