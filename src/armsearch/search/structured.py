"""The structured (fast-path) search model of Silaghi and Zheng, "POMDPs for Robotic Arm Search and Reach to
Known Objects", section 4: the camera pose is known, so the belief lives on the hypotheses only
(placements + absent; with a drifting object, (speed, placement, phase) + absent + gone, see
:mod:`armsearch.search.motion`). A snapshot ``v`` taken from pose ``p`` first lets the object drift
over the interval between the two pictures (:meth:`SearchModel.interval_s`), then corrects:

    b_pred = predict(b, interval(p, v))                     (the identity for a static object)
    b'(h) = L[v][o](h) b_pred(h) / sum_h' L[v][o](h') b_pred(h'),
    L[v][O1] = false_alarm + D[v],  L[v][O2] = 1 - L[v][O1]

with D the sparse in-view excess of :func:`armsearch.search.detection.seen_excess`. The generic
tabular forms of :mod:`armsearch.search.tabular` give the same posteriors.

Camera poses: pose ``-1`` (:data:`HOME`) is the home pose, ``v >= 0`` is viewpoint ``v``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np
import scipy.sparse as sp

from armsearch.pomdp.belief import IMPOSSIBLE_BELOW
from armsearch.pomdp.errors import ImpossibleObservation, ModelError
from armsearch.search.detection import NOT_SEEN, OBSERVATIONS, SEEN, DetectionModel, seen_excess
from armsearch.search.footprints import Placements, build_placements, placement_prior
from armsearch.search.lattice import Lattice
from armsearch.search.motion import Motion
from armsearch.search.scenario import Scenario
from armsearch.search.timing import MEASURED, Timing
from armsearch.search.viewpoints import Viewpoints, Zoom, build_viewpoints

HOME = -1

#: Largest dense likelihood table (V x 2 x H entries) :meth:`SearchModel.likelihood_table` builds.
MAX_DENSE_ENTRIES = 50_000_000


@dataclass(frozen=True, eq=False)
class SearchModel:
    """Hypotheses, prior, viewpoints, likelihoods and costs of one scenario."""

    name: str
    lattice: Lattice
    placements: Placements
    viewpoints: Viewpoints
    detection: DetectionModel
    prior: np.ndarray
    seen_excess: sp.csr_array
    discount: float
    snapshot_cost: float
    motion_cost_per_m: float
    home_m: np.ndarray
    reward_kind: str
    declare_correct: float
    declare_wrong: float
    declare_target: str
    motion: Motion = field(repr=False)
    timing: Timing = field(default_factory=Timing)
    time_cost_per_s: float = 0.0
    notes: tuple[str, ...] = ()
    scenario: Scenario | None = field(default=None, repr=False)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_scenario(cls, scenario: Scenario) -> SearchModel:
        """Build every array of the model from a validated scenario."""
        lattice = Lattice(scenario.lattice.rows, scenario.lattice.cols, scenario.lattice.block_m)
        placements = build_placements(lattice, scenario.object.size_blocks, scenario.object.orientations)
        motion = _motion(scenario, placements)
        weights = None if scenario.prior.weights is None else np.asarray(scenario.prior.weights, dtype=float)
        prior = motion.prior(placement_prior(placements, scenario.object.absent_probability, weights))
        zooms = [Zoom(z.level, z.view_blocks, z.height_m) for z in scenario.zoom]
        viewpoints = build_viewpoints(lattice, zooms, placements, scenario.viewpoints.reduction)
        detection = DetectionModel(scenario.detection.false_alarm,
                                   {int(k): tuple(map(tuple, c)) for k, c in scenario.detection.curve.items()})
        if scenario.viewpoints.home_m is not None:
            home = np.array(scenario.viewpoints.home_m, dtype=float)
        else:
            home = np.array([*lattice.centre_of_table_m, max(z.height_m for z in zooms)])
        return cls(
            name=scenario.name, lattice=lattice, placements=placements, viewpoints=viewpoints,
            detection=detection, prior=prior,
            seen_excess=motion.expand_placements(seen_excess(placements, viewpoints, detection)),
            discount=scenario.discount, snapshot_cost=scenario.costs.snapshot,
            motion_cost_per_m=scenario.costs.motion_per_m, home_m=home, reward_kind=scenario.reward.kind,
            declare_correct=scenario.reward.correct, declare_wrong=scenario.reward.wrong,
            declare_target=scenario.reward.target, motion=motion, timing=_timing(scenario),
            time_cost_per_s=scenario.costs.time_per_s,
            notes=viewpoints.notes + tuple(detection.check_against(zooms)), scenario=scenario,
        )

    def restricted(self, keep: np.ndarray, reason: str = "") -> SearchModel:
        """The same model with only the viewpoints where ``keep`` is True (e.g. those an arm can reach);
        viewpoint names keep their meaning, indices are renumbered."""
        viewpoints = self.viewpoints.subset(keep, reason)
        keep = np.asarray(keep, dtype=bool)
        return replace(self, viewpoints=viewpoints, seen_excess=sp.csr_array(self.seen_excess[np.flatnonzero(keep)]),
                       notes=self.notes + viewpoints.notes[len(self.viewpoints.notes):])

    # ------------------------------------------------------------------ sizes and names
    @property
    def n_hypotheses(self) -> int:
        return self.motion.n_hypotheses

    @property
    def absent_index(self) -> int:
        return self.motion.absent_index

    @property
    def gone_index(self) -> int | None:
        """Index of "gone" (the object left the workspace); None for a static object."""
        return self.motion.gone_index

    @property
    def is_static(self) -> bool:
        return self.motion.is_static

    @property
    def hypothesis_blocks(self) -> sp.csr_array:
        """B[h, block] = 1 if hypothesis ``h`` covers ``block``; sparse (H, N), empty rows for absent and gone."""
        return self.motion.blocks

    @property
    def n_viewpoints(self) -> int:
        return self.viewpoints.n_viewpoints

    @property
    def hypothesis_names(self) -> tuple[str, ...]:
        return self.motion.names

    @property
    def viewpoint_names(self) -> tuple[str, ...]:
        return self.viewpoints.names

    @property
    def observation_names(self) -> tuple[str, ...]:
        return OBSERVATIONS

    def summary(self) -> str:
        moving = "" if self.is_static else f", {self.n_hypotheses:,} hypotheses ({self.motion.describe()})"
        return (f"{self.name}: {self.lattice.rows}x{self.lattice.cols} lattice, {self.placements.n_placements} "
                f"placements + absent{moving}, {self.n_viewpoints} viewpoints, {self.seen_excess.nnz} in-view pairs")

    # ------------------------------------------------------------------ likelihoods
    def likelihood(self, viewpoint: int, observation: int) -> np.ndarray:
        """L[v][o](h) = P(o | h, snapshot v) for every hypothesis, shape (H,)."""
        self._check(viewpoint, observation)
        d = self.seen_excess
        seen = np.full(self.n_hypotheses, self.detection.false_alarm)
        lo, hi = d.indptr[viewpoint], d.indptr[viewpoint + 1]
        seen[d.indices[lo:hi]] += d.data[lo:hi]
        return seen if observation == SEEN else 1.0 - seen

    def likelihood_table(self, max_entries: int = MAX_DENSE_ENTRIES) -> np.ndarray:
        """The dense table L[v, o, h], shape (V, 2, H); refuses tables over ``max_entries`` entries."""
        entries = self.n_viewpoints * 2 * self.n_hypotheses
        if entries > max_entries:
            raise ModelError(f"{self.name}: a dense likelihood table would hold {entries:,} entries (limit "
                             f"{max_entries:,}); use likelihood(v, o) or the sparse seen_excess")
        seen = self.seen_excess.toarray() + self.detection.false_alarm
        return np.stack([seen, 1.0 - seen], axis=1)

    def seen_probabilities(self, beliefs: np.ndarray) -> np.ndarray:
        """P(O1 | b, v) for every viewpoint: shape (V,) for one belief, (n, V) for rows of beliefs."""
        b = np.asarray(beliefs, dtype=float)
        total = b.sum(axis=-1, keepdims=True)
        return self.detection.false_alarm * total + (self.seen_excess @ b.T).T

    def observation_probabilities(self, beliefs: np.ndarray, viewpoint: int) -> np.ndarray:
        """P(o | b, v) for o in (O1, O2): shape (2,) for one belief, (n, 2) for rows of beliefs."""
        seen = np.asarray(beliefs, dtype=float) @ self.likelihood(viewpoint, SEEN)
        total = np.asarray(beliefs, dtype=float).sum(axis=-1)
        return np.stack([seen, total - seen], axis=-1)

    # ------------------------------------------------------------------ belief updates
    def update(self, belief: np.ndarray, viewpoint: int, observation: int) -> np.ndarray:
        """Posterior after snapshot ``viewpoint`` and ``observation``; raises :class:`ImpossibleObservation`."""
        joint = self._belief(belief) * self.likelihood(viewpoint, observation)
        total = joint.sum()
        if not total > IMPOSSIBLE_BELOW:
            raise ImpossibleObservation(self.viewpoint_names[viewpoint], OBSERVATIONS[observation],
                                        "no hypothesis with positive belief explains it")
        return joint / total

    def update_batch(self, beliefs: np.ndarray, viewpoint: int, observation: int) -> tuple[np.ndarray, np.ndarray]:
        """Update rows of ``beliefs``: ``(P(o | b, v) per row, posteriors)``; impossible rows are zeros."""
        joint = self._belief(beliefs) * self.likelihood(viewpoint, observation)[None, :]
        probabilities = joint.sum(axis=1)
        posteriors = np.zeros_like(joint)
        possible = probabilities > IMPOSSIBLE_BELOW
        posteriors[possible] = joint[possible] / probabilities[possible, None]
        return probabilities, posteriors

    def _belief(self, beliefs: np.ndarray) -> np.ndarray:
        b = np.asarray(beliefs, dtype=float)
        if b.shape[-1:] != (self.n_hypotheses,):
            parts = "placements + absent" if self.is_static else "placements x speeds x positions + absent + gone"
            raise ModelError(f"{self.name}: a belief over hypotheses needs {self.n_hypotheses} entries "
                             f"({self.placements.n_placements} {parts}), got shape {b.shape}")
        return b

    def _check(self, viewpoint: int, observation: int) -> None:
        if not 0 <= viewpoint < self.n_viewpoints:
            raise ModelError(f"viewpoint index {viewpoint} is out of range 0..{self.n_viewpoints - 1}")
        if observation not in (SEEN, NOT_SEEN):
            raise ModelError(f"observation must be {SEEN} (O1, seen) or {NOT_SEEN} (O2, not seen), got {observation}")

    # ------------------------------------------------------------------ poses, costs, rewards
    @cached_property
    def pose_positions_m(self) -> np.ndarray:
        """Camera positions (x, y, z) of the poses: row 0 is home, row 1 + v is viewpoint v; shape (V + 1, 3)."""
        return np.vstack([self.home_m[None, :], self.viewpoints.positions_m])

    def travel_m(self, from_pose: int, to_viewpoint: int | np.ndarray) -> float | np.ndarray:
        """Straight-line (3-D) camera travel in metres from a pose (:data:`HOME` or a viewpoint)."""
        start = self.pose_positions_m[from_pose + 1]
        d = np.linalg.norm(self.viewpoints.positions_m[to_viewpoint] - start, axis=-1)
        return float(d) if np.ndim(d) == 0 else d

    def snapshot_rewards(self) -> np.ndarray:
        """R(pose, v) = -snapshot_cost - motion_cost_per_m * travel - time_cost_per_s * interval(pose, v),
        shape (V + 1, V); row 0 is home."""
        return -self.action_costs(np.arange(-1, self.n_viewpoints))

    # ------------------------------------------------------------------ time and drift
    @cached_property
    def _interval_table(self) -> np.ndarray:
        """:meth:`interval_s` from every pose (row 0: home) to every viewpoint, (V + 1, V)."""
        d = self.viewpoints.positions_m[None, :, :] - self.pose_positions_m[:, None, :]
        travel = np.sqrt(np.einsum("nvk,nvk->nv", d, d))
        t = self.timing
        lag = np.where(np.arange(-1, self.n_viewpoints) == HOME, 0.0, t.lag_s)[:, None]
        return lag + t.model_decision_s + travel / t.camera_speed_m_s + t.settle_s

    @cached_property
    def _cost_table(self) -> np.ndarray:
        """:meth:`action_costs` from every pose (row 0: home) to every viewpoint, (V + 1, V)."""
        d = self.viewpoints.positions_m[None, :, :] - self.pose_positions_m[:, None, :]
        costs = self.snapshot_cost + self.motion_cost_per_m * np.sqrt(np.einsum("nvk,nvk->nv", d, d))
        return costs + self.time_cost_per_s * self._interval_table if self.time_cost_per_s else costs

    def interval_s(self, poses: int | np.ndarray, viewpoints: np.ndarray | None = None) -> np.ndarray:
        """Seconds from the last picture (or the start, at home) to the picture at each viewpoint, as the
        planning model sees it (:mod:`armsearch.search.timing`): shape (V,) for one pose, (n, V) for an
        array of poses; ``viewpoints`` picks the columns."""
        rows = self._interval_table[np.asarray(poses) + 1]
        return rows if viewpoints is None else rows[..., np.asarray(viewpoints)]

    def pair_interval_s(self, poses: np.ndarray, viewpoints: np.ndarray) -> np.ndarray:
        """:meth:`interval_s` of each (pose, viewpoint) pair, shape (n,)."""
        return self._interval_table[np.asarray(poses) + 1, np.asarray(viewpoints)]

    def action_costs(self, poses: int | np.ndarray, viewpoints: np.ndarray | None = None) -> np.ndarray:
        """snapshot + motion_per_m * travel + time_per_s * interval from each pose, shape as :meth:`interval_s`."""
        poses = np.asarray(poses)
        n_v = self.n_viewpoints if viewpoints is None else len(viewpoints)
        if self.motion_cost_per_m == 0 and self.time_cost_per_s == 0:
            shape = (n_v,) if poses.ndim == 0 else (poses.size, n_v)
            return np.full(shape, self.snapshot_cost)
        rows = self._cost_table[poses + 1]
        return rows if viewpoints is None else rows[..., np.asarray(viewpoints)]

    def predict(self, beliefs: np.ndarray, seconds: float | np.ndarray) -> np.ndarray:
        """Beliefs (H,) or rows (n, H) after the object drifts ``seconds`` (one per row, or one for all);
        a static object's beliefs are returned unchanged (the same array)."""
        return self.motion.predict(beliefs, seconds)

    def predicted_at(self, belief: np.ndarray, pose: int, viewpoints: np.ndarray | None = None) -> np.ndarray:
        """The belief at the time of the picture at each viewpoint, shape (V, H) (or (len(viewpoints), H)); a
        read-only broadcast of ``belief`` when the object is static."""
        b = np.asarray(belief, dtype=float)
        n_v = self.n_viewpoints if viewpoints is None else len(viewpoints)
        if self.is_static:
            return np.broadcast_to(b, (n_v, b.size))
        return self.motion.predict(np.broadcast_to(b, (n_v, b.size)), self.interval_s(pose, viewpoints))

    def transition(self, belief: np.ndarray, pose: int, viewpoint: int) -> np.ndarray:
        """The belief at the picture of ``viewpoint`` taken after one at ``pose`` (the prediction step)."""
        return self.predict(belief, float(self.interval_s(pose, np.array([viewpoint]))[0]))

    @cached_property
    def declaration_names(self) -> tuple[str, ...]:
        """Names of the declare actions: ``declare-<block or placement>``, ``declare-absent`` and, for a
        drifting object, ``declare-gone``."""
        if self.declare_target == "block":
            targets = [self.lattice.block_name(i) for i in range(self.lattice.n_blocks)]
        else:
            targets = list(self.placements.names[:-1])
        ends = ("declare-absent",) if self.is_static else ("declare-absent", "declare-gone")
        return (*(f"declare-{t}" for t in targets), *ends)

    @cached_property
    def declaration_correct(self) -> np.ndarray:
        """C[h, d] = True if declaration ``d`` is correct when hypothesis ``h`` holds; shape (H, D).

        Declaring a block is correct iff the true placement covers it; declaring a placement iff it is
        the true one; declaring absent iff the object is absent; gone iff it left the workspace.
        """
        if self.declare_target == "block":
            member = self.hypothesis_blocks.toarray() > 0
        else:
            member = np.zeros((self.n_hypotheses, self.placements.n_placements), dtype=bool)
            live = np.flatnonzero(self.motion.placement >= 0)
            member[live, self.motion.placement[live]] = True
        ends = np.zeros((self.n_hypotheses, 1 if self.is_static else 2), dtype=bool)
        ends[self.absent_index, 0] = True
        if self.gone_index is not None:
            ends[self.gone_index, 1] = True
        return np.concatenate([member, ends], axis=1)

    def declaration_rewards(self) -> np.ndarray:
        """R(h, d): ``correct`` or ``wrong`` reward of each declaration, shape (H, D)."""
        return np.where(self.declaration_correct, self.declare_correct, self.declare_wrong)

    @staticmethod
    def mode_reward(beliefs: np.ndarray) -> float | np.ndarray:
        """The paper's belief reward rho(b) = max_h b(h) (the mode of the belief)."""
        m = np.max(np.asarray(beliefs), axis=-1)
        return float(m) if np.ndim(m) == 0 else m


def _motion(scenario: Scenario, placements: Placements) -> Motion:
    spec = scenario.motion
    if spec.kind == "static":
        return Motion.static(placements)
    return Motion.drift(placements, axis=spec.axis, speeds_m_s=spec.speeds_m_s or (),
                        speed_probabilities=spec.speed_probabilities, slip=spec.slip, resolution=spec.resolution)


def _timing(scenario: Scenario) -> Timing:
    spec = scenario.timing
    if spec is None:
        return Timing()
    decision = None if spec.decision_s == MEASURED else float(spec.decision_s)
    return Timing(spec.camera_speed_m_s, spec.settle_s, spec.capture_s, spec.detect_s, decision, given=True)
