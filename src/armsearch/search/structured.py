"""The structured (fast-path) search model of Silaghi and Zheng, "POMDPs for Robotic Arm Search and Reach to
Known Objects", section 4: the target is static and the camera pose is known, so the belief lives on
the hypotheses only (placements + absent) and an update after snapshot ``v`` and observation ``o`` is

    b'(h) = L[v][o](h) b(h) / sum_h' L[v][o](h') b(h'),   L[v][O1] = false_alarm + D[v], L[v][O2] = 1 - L[v][O1]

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
from armsearch.search.scenario import Scenario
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
    notes: tuple[str, ...] = ()
    scenario: Scenario | None = field(default=None, repr=False)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_scenario(cls, scenario: Scenario) -> SearchModel:
        """Build every array of the model from a validated scenario."""
        lattice = Lattice(scenario.lattice.rows, scenario.lattice.cols, scenario.lattice.block_m)
        placements = build_placements(lattice, scenario.object.size_blocks, scenario.object.orientations)
        weights = None if scenario.prior.weights is None else np.asarray(scenario.prior.weights, dtype=float)
        prior = placement_prior(placements, scenario.object.absent_probability, weights)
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
            detection=detection, prior=prior, seen_excess=seen_excess(placements, viewpoints, detection),
            discount=scenario.discount, snapshot_cost=scenario.costs.snapshot,
            motion_cost_per_m=scenario.costs.motion_per_m, home_m=home, reward_kind=scenario.reward.kind,
            declare_correct=scenario.reward.correct, declare_wrong=scenario.reward.wrong,
            declare_target=scenario.reward.target,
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
        return self.placements.n_hypotheses

    @property
    def absent_index(self) -> int:
        return self.placements.absent_index

    @property
    def n_viewpoints(self) -> int:
        return self.viewpoints.n_viewpoints

    @property
    def hypothesis_names(self) -> tuple[str, ...]:
        return self.placements.names

    @property
    def viewpoint_names(self) -> tuple[str, ...]:
        return self.viewpoints.names

    @property
    def observation_names(self) -> tuple[str, ...]:
        return OBSERVATIONS

    def summary(self) -> str:
        return (f"{self.name}: {self.lattice.rows}x{self.lattice.cols} lattice, {self.placements.n_placements} "
                f"placements + absent, {self.n_viewpoints} viewpoints, {self.seen_excess.nnz} in-view pairs")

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
            raise ModelError(f"{self.name}: a belief over hypotheses needs {self.n_hypotheses} entries "
                             f"({self.placements.n_placements} placements + absent), got shape {b.shape}")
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
        """R(pose, v) = -snapshot_cost - motion_cost_per_m * travel, shape (V + 1, V); row 0 is home."""
        p = self.pose_positions_m
        travel = np.linalg.norm(p[:, None, :] - self.viewpoints.positions_m[None, :, :], axis=-1)
        return -self.snapshot_cost - self.motion_cost_per_m * travel

    @cached_property
    def declaration_names(self) -> tuple[str, ...]:
        """Names of the declare actions: ``declare-<block or placement>`` and ``declare-absent``."""
        if self.declare_target == "block":
            targets = [self.lattice.block_name(i) for i in range(self.lattice.n_blocks)]
        else:
            targets = list(self.hypothesis_names[:-1])
        return (*(f"declare-{t}" for t in targets), "declare-absent")

    @cached_property
    def declaration_correct(self) -> np.ndarray:
        """C[h, d] = True if declaration ``d`` is correct when hypothesis ``h`` holds; shape (H, D).

        Declaring a block is correct iff the true placement covers it; declaring a placement iff it is
        the true one; declaring absent iff the object is absent.
        """
        n_h = self.n_hypotheses
        if self.declare_target == "block":
            member = self.placements.membership.toarray() > 0
        else:
            member = np.eye(self.placements.n_placements, dtype=bool)
        correct = np.zeros((n_h, member.shape[1] + 1), dtype=bool)
        correct[:-1, :-1] = member
        correct[-1, -1] = True
        return correct

    def declaration_rewards(self) -> np.ndarray:
        """R(h, d): ``correct`` or ``wrong`` reward of each declaration, shape (H, D)."""
        return np.where(self.declaration_correct, self.declare_correct, self.declare_wrong)

    @staticmethod
    def mode_reward(beliefs: np.ndarray) -> float | np.ndarray:
        """The paper's belief reward rho(b) = max_h b(h) (the mode of the belief)."""
        m = np.max(np.asarray(beliefs), axis=-1)
        return float(m) if np.ndim(m) == 0 else m
