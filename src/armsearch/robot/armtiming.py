"""The planning model's robot time, calibrated to the arm: a ``[timing]`` table fitted to the arm's moves.

The model charges a move ``travel / camera_speed_m_s + settle_s`` (:mod:`armsearch.search.timing`: a
straight line at a Cartesian speed); the simulated Panda takes the joint-space time of its move
(:func:`armsearch.robot.arm.joint_move_seconds`), which is not linear in the distance: short moves pay
the acceleration, and two nearby viewpoints may need quite different joints. :func:`move_seconds_table`
measures the arm's seconds from every pose (home and each viewpoint) to every viewpoint;
:func:`fit_timing` fits ``seconds ~ overhead + distance / speed`` by least squares over the moves a
search makes (given as (pose, viewpoint) pairs, or all of them within ``max_distance_m``) and returns
the scenario's :class:`~armsearch.search.timing.Timing` with ``camera_speed_m_s = speed`` and
``settle_s`` raised by the overhead, so that the model's intervals match the arm's on average.

    table = move_seconds_table(world)                     # (V + 1, V) seconds, row 0: home
    fit = fit_timing(search, table, max_distance_m=0.2)
    print(fit.toml())                                     # the [timing] table for the scenario file
    fit = calibrate_timing(world, planner, episodes=50)   # over the moves the planner makes
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from armsearch.robot.arm import joint_move_seconds
from armsearch.robot.interfaces import RobotError
from armsearch.search.structured import HOME, SearchModel
from armsearch.search.timing import Timing


def move_seconds_table(world: Any) -> np.ndarray:
    """The arm's joint-space seconds from each pose to each viewpoint of ``world.search``, shape (V + 1, V):
    row 0 from the home pose, row 1 + v from viewpoint v (NaN where IK misses a pose). The joints are left
    as they were."""
    search, arm = world.search, world.arm
    before = arm.joint_positions
    try:
        joints = []
        for pose in [world.home_pose(), *(world.viewpoint_pose(v) for v in range(search.n_viewpoints))]:
            joints.append(arm.joint_positions if arm.put_camera(pose) else np.full(before.shape, np.nan))
    finally:
        arm.set_joints(before)
    q = np.array(joints)
    return joint_move_seconds(q[:, None, :], q[None, 1:, :], arm.velocity, arm.acceleration)


@dataclass(frozen=True)
class TimingFit:
    """A fitted ``[timing]``: the model's timing, the overhead (s) and speed (m/s) of the fit, its moves,
    the arm's and the model's mean seconds per move on them, and the residual standard deviation (s)."""

    timing: Timing
    overhead_s: float
    speed_m_s: float
    moves: int
    arm_mean_s: float
    model_mean_s: float
    residual_sd_s: float

    def toml(self) -> str:
        """The scenario's ``[timing]`` table with the fitted values."""
        t = self.timing
        decision = '"measured"' if t.decision_s is None else repr(t.decision_s)
        return "\n".join(["[timing]", f"camera_speed_m_s = {t.camera_speed_m_s:.4f}", f"settle_s = {t.settle_s:.4f}",
                          f"capture_s = {t.capture_s!r}", f"detect_s = {t.detect_s!r}", f"decision_s = {decision}"])

    def as_json(self) -> dict[str, float | int]:
        t = self.timing
        return {"camera_speed_m_s": round(t.camera_speed_m_s, 6), "settle_s": round(t.settle_s, 6),
                "overhead_s": round(self.overhead_s, 6), "moves": self.moves, "arm_mean_s": round(self.arm_mean_s, 6),
                "model_mean_s": round(self.model_mean_s, 6), "residual_sd_s": round(self.residual_sd_s, 6)}


def fit_timing(search: SearchModel, table: np.ndarray, *, pairs: np.ndarray | None = None,
               max_distance_m: float | None = None, settle_s: float | None = None) -> TimingFit:
    """Fit the arm's move seconds ``table`` (:func:`move_seconds_table`) as overhead + distance / speed.

    ``pairs`` (n, 2) are the (pose, viewpoint) moves to fit (pose -1 = home; repeats weigh more), e.g. the
    moves of model-backend episodes; without them every move, or every one no longer than
    ``max_distance_m``; a repeated viewpoint is a move of 0 m and 0 s (least squares with an overhead makes
    the model's mean seconds over the moves the arm's). IK misses are left out. ``settle_s`` is the arm's
    own settling (default: the scenario's); the fitted ``settle_s`` is it plus the overhead."""
    table = np.asarray(table, dtype=float)
    if table.shape != (search.n_viewpoints + 1, search.n_viewpoints):
        raise RobotError(f"fit_timing: the table has shape {table.shape}, the scenario {search.name} needs "
                         f"({search.n_viewpoints + 1}, {search.n_viewpoints}) (move_seconds_table of its world)")
    if pairs is None:
        poses, views = np.meshgrid(np.arange(-1, search.n_viewpoints), np.arange(search.n_viewpoints), indexing="ij")
        poses, views = poses.ravel(), views.ravel()
    else:
        pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        poses, views = pairs[:, 0], pairs[:, 1]
    distance = np.linalg.norm(search.viewpoints.positions_m[views] - search.pose_positions_m[poses + 1], axis=-1)
    seconds = table[poses + 1, views]
    keep = np.isfinite(seconds)
    if max_distance_m is not None:
        keep &= distance <= max_distance_m
    if keep.sum() < 2:
        raise RobotError(f"fit_timing: {int(keep.sum())} usable moves for {search.name}; give more pairs or a "
                         "larger max_distance_m")
    d, s = distance[keep], seconds[keep]
    design = np.vstack([np.ones_like(d), d]).T
    (overhead, slope), *_ = np.linalg.lstsq(design, s, rcond=None)
    if slope <= 0:  # all moves alike: a constant; keep the scenario's speed, fold the rest into the overhead
        slope = 1.0 / search.timing.camera_speed_m_s
        overhead = float(np.mean(s - d * slope))
    settle = search.timing.settle_s if settle_s is None else float(settle_s)
    overhead = max(float(overhead), -settle)
    timing = replace(search.timing, camera_speed_m_s=float(1.0 / slope), settle_s=settle + overhead, given=True)
    residual = s - (overhead + d * slope)
    model = d / search.timing.camera_speed_m_s
    return TimingFit(timing, overhead, float(1.0 / slope), int(d.size), float(s.mean()), float(model.mean()),
                     float(residual.std(ddof=1)) if d.size > 2 else 0.0)


def planner_moves(search: SearchModel, planner: Any, episodes: int, seed: int = 0) -> np.ndarray:
    """The (pose, viewpoint) moves of ``episodes`` model-backend episodes of ``planner`` (episode i draws its
    truth and observations from ``default_rng([seed, i])``)."""
    from armsearch.evaluation.episode import ModelSensor, run_episode, sample_truth

    sequences = []
    for i in range(int(episodes)):
        rng = np.random.default_rng([int(seed), i])
        truth = sample_truth(search, rng)
        episode = run_episode(search, planner, ModelSensor(search, truth, rng), truth)
        sequences.append([step.viewpoint for step in episode.steps])
    return episode_moves(sequences)


def calibrate_timing(world: Any, planner: Any, episodes: int = 50, seed: int = 0,
                     search: SearchModel | None = None) -> TimingFit:
    """The ``[timing]`` fitted to ``world``'s arm (its joint-space moves and its own settling) over the moves
    of ``planner``'s model-backend episodes (:func:`planner_moves`) on ``search``, the planner's model
    (default ``world.search``; the same lattice and viewpoints)."""
    search = world.search if search is None else search
    settle = getattr(world, "timing", world.search.timing).settle_s
    return fit_timing(search, move_seconds_table(world), pairs=planner_moves(search, planner, episodes, seed),
                      settle_s=settle)


def episode_moves(steps_per_episode: list[list[int]]) -> np.ndarray:
    """The (pose, viewpoint) moves of episodes given as their viewpoint sequences (each starts at home)."""
    moves = [(pose, view) for views in steps_per_episode for pose, view in zip([HOME, *views[:-1]], views,
                                                                             strict=True)]
    return np.array(moves, dtype=np.int64).reshape(-1, 2)
