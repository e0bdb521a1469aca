"""The two tabular formulations of Silaghi and Zheng, "POMDPs for Robotic Arm Search and Reach to Known
Objects", section 4.1, as generic :class:`armsearch.pomdp.TabularPOMDP` models.

(a) Camera pose in the action (equations 1-2): S = hypotheses (placements + absent), A = snapshot
    viewpoints, O = {O1, O2}. Transitions are the identity (the object is static). The pose is not
    in the state, so a motion cost cannot be charged: :func:`camera_in_action` refuses a scenario with
    ``motion_per_m > 0`` unless told to drop it. Nor can the drift of a moving object be timed (it
    depends on the camera's travel): given ``interval_s``, every snapshot is taken to last that long,
    T = the drift of ``interval_s`` for every snapshot (and its time cost is charged alike).
(b) Camera pose in the state (equations 3-4): S = [hypothesis, pose] for every pose in
    {home} + viewpoints, index ``s = pose * H + h`` with pose 0 = home and pose 1 + v = viewpoint v;
    snapshot v moves the camera to v, so T((h, p) -> (h, v)) = 1 for a static object, and
    T((h, p) -> (h', v)) = T_drift(interval(p, v))[h, h'] for a drifting one (the object moves over
    the interval between the pictures, :meth:`SearchModel.interval_s`). O(o | (h, v)) = L[v][o](h): the
    observation depends on the end state only, as in the paper's P(O | [B_i, C_j, Z_k]). At the home
    pose (never an end state) O2 is emitted deterministically. The initial belief is the prior at the
    home pose ("the initial belief distributes the probability weight ... among the states with C and
    Z corresponding to the current position of the camera"). The home pose is ``viewpoints.home_m`` or
    the table centre at the highest zoom height; motion cost is ``motion_per_m`` times the 3-D
    straight-line distance between camera positions; the time cost is ``time_per_s`` times the interval.

Rewards and stopping. Every snapshot pays ``-snapshot`` (and ``-motion_per_m`` per metre in (b)).
A search ends with a final action that moves to an absorbing, zero-reward, terminal state ``done``
(it emits O2):
* ``reward.kind = "mode"``: the paper's belief reward rho(b) = correct * max_h b(h) (``correct`` is
  what a certain localisation is worth per step) is paid after every snapshot, and one final
  action ``stop`` keeps the current belief for good: it is paid rho(b) / (1 - gamma), what the same
  belief would earn at every later step, with no more snapshot or motion costs. rho is the maximum
  of H linear functions (rows of :func:`mode_reward_vectors`), so it is convex and piecewise-linear
  and the point-based solvers handle it exactly (a rho-POMDP, Araya-Lopez et al. 2010): the model
  carries it as ``TabularPOMDP.belief_rewards``. A standard-POMDP file cannot hold it.
* ``reward.kind = "declare"`` (POMDP-IR style, Spaan et al. 2015): one declare action per block (or
  per placement, with ``reward.target = "placement"``) plus declare-absent, rewarding ``correct`` or
  ``wrong``: a standard POMDP any solver or file format takes.
Declaring or stopping costs no snapshot or motion.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.sparse as sp

from armsearch.pomdp.errors import ModelError
from armsearch.pomdp.model import TabularPOMDP
from armsearch.search.detection import OBSERVATIONS
from armsearch.search.structured import SearchModel

#: Largest A x S a conversion builds by default (rewards are dense (A, S), O is (A, S, 2)).
MAX_TABULAR_ENTRIES = 20_000_000
DONE = "done"
#: ``pose_of_state`` values that are not viewpoints.
HOME_POSE, NO_POSE = -1, -2

Formulation = Literal["camera-in-action", "camera-in-state"]


@dataclass(frozen=True, eq=False)
class TabularSearch:
    """A tabular form of a :class:`SearchModel` with explicit maps between its indices and the search's."""

    pomdp: TabularPOMDP
    search: SearchModel
    formulation: Formulation
    #: hypothesis index of each state, -1 for ``done``
    hypothesis_of_state: np.ndarray
    #: viewpoint index of each state's camera pose: v >= 0, HOME_POSE, or NO_POSE (formulation (a), done)
    pose_of_state: np.ndarray
    #: viewpoint of each action, -1 for a declaration
    viewpoint_of_action: np.ndarray
    #: declaration index (column of ``SearchModel.declaration_correct``) of each action, -1 for a snapshot;
    #: with the mode reward the one ``stop`` action has index 0
    declaration_of_action: np.ndarray
    done_state: int

    @property
    def final_actions(self) -> np.ndarray:
        """Indices of the actions that end the search (declarations or ``stop``)."""
        return np.flatnonzero(self.viewpoint_of_action < 0)

    def project(self, beliefs: np.ndarray) -> np.ndarray:
        """Marginal over hypotheses of a state belief (or rows of them), shape (..., H).

        Mass on ``done`` is dropped, so the result sums to 1 - b(done).
        """
        b = np.asarray(beliefs, dtype=float)
        keep = self.hypothesis_of_state >= 0
        out = np.zeros((*b.shape[:-1], self.search.n_hypotheses))
        np.add.at(out, (..., self.hypothesis_of_state[keep]), b[..., keep])
        return out

    def lift(self, hypothesis_belief: np.ndarray, viewpoint: int = HOME_POSE) -> np.ndarray:
        """A state belief with the given hypothesis marginal and the camera at ``viewpoint``."""
        h = np.asarray(hypothesis_belief, dtype=float)
        if h.shape != (self.search.n_hypotheses,):
            raise ModelError(f"a hypothesis belief needs {self.search.n_hypotheses} entries, got shape {h.shape}")
        pose = NO_POSE if self.formulation == "camera-in-action" else viewpoint
        states = np.flatnonzero((self.pose_of_state == pose) & (self.hypothesis_of_state >= 0))
        out = np.zeros(self.pomdp.n_states)
        out[states] = h[self.hypothesis_of_state[states]]
        return out

    def snapshot_action(self, viewpoint: int) -> int:
        """Action index of snapshot ``viewpoint``."""
        return int(np.flatnonzero(self.viewpoint_of_action == viewpoint)[0])


def _check_size(search: SearchModel, n_actions: int, n_states: int, max_entries: int, what: str) -> None:
    if n_actions * n_states > max_entries:
        raise ModelError(f"{search.name}: the {what} model would have {n_states:,} states x {n_actions:,} actions "
                         f"= {n_actions * n_states:,} entries (limit {max_entries:,}); use the structured "
                         "SearchModel, a smaller lattice, or raise max_entries")


STOP = "stop"


def _final_names(search: SearchModel) -> tuple[str, ...]:
    """The actions that end a search: the declarations, or ``stop`` for the mode reward."""
    return search.declaration_names if search.reward_kind == "declare" else (STOP,)


def _actions(search: SearchModel) -> tuple[tuple[str, ...], np.ndarray, np.ndarray]:
    finals = _final_names(search)
    n_v, n_d = search.n_viewpoints, len(finals)
    names = search.viewpoint_names + finals
    viewpoint = np.concatenate([np.arange(n_v), np.full(n_d, -1)]).astype(np.int64)
    declaration = np.concatenate([np.full(n_v, -1), np.arange(n_d)]).astype(np.int64)
    return names, viewpoint, declaration


def _map_matrix(targets: np.ndarray) -> sp.csr_array:
    """The deterministic transition matrix sending state ``s`` to ``targets[s]``."""
    n = targets.size
    return sp.csr_array((np.ones(n), targets.astype(np.int64), np.arange(n + 1)), shape=(n, n))


def camera_in_action(search: SearchModel, *, ignore_motion_cost: bool = False, interval_s: float | None = None,
                     max_entries: int = MAX_TABULAR_ENTRIES) -> TabularSearch:
    """Formulation (a): states are hypotheses (+ ``done``), actions are snapshots (+ declarations).

    A drifting object needs ``interval_s``: the seconds every snapshot is taken to last (there is no camera
    pose to time the travel from)."""
    if search.motion_cost_per_m > 0 and not ignore_motion_cost:
        raise ModelError(f"{search.name}: costs.motion_per_m = {search.motion_cost_per_m:g}, but the camera-in-"
                         "action formulation has no camera pose in the state to charge motion from; use "
                         "camera_in_state, set motion_per_m = 0, or pass ignore_motion_cost=True")
    if search.time_cost_per_s > 0 and interval_s is None:
        raise ModelError(f"{search.name}: costs.time_per_s = {search.time_cost_per_s:g} prices the seconds of each "
                         "snapshot, which depend on the camera's travel, which the camera-in-action formulation cannot "
                         "see; use camera_in_state, or pass interval_s to time every snapshot alike")
    if not search.is_static and interval_s is None:
        raise ModelError(f"{search.name}: the object drifts, and how far depends on the camera's travel, which the "
                         "camera-in-action formulation cannot see; use camera_in_state (formulation auto picks it), "
                         "or pass interval_s to time every snapshot alike")
    n_h, n_v = search.n_hypotheses, search.n_viewpoints
    n_s = n_h + 1
    names, viewpoint_of_action, declaration_of_action = _actions(search)
    n_a = len(names)
    _check_size(search, n_a, n_s, max_entries, "camera-in-action")
    done = n_h

    obs = np.zeros((n_a, n_s, 2))
    obs[:, :, 1] = 1.0  # done (and every end state of a declaration) emits O2
    seen = search.seen_excess.toarray()[:, :n_h] + search.detection.false_alarm  # (V, H)
    obs[:n_v, :n_h, 0] = seen
    obs[:n_v, :n_h, 1] = 1.0 - seen

    rewards = np.zeros((n_a, n_s))
    rewards[:n_v, :n_h] = -search.snapshot_cost
    if interval_s is None:
        snapshot_transition = sp.csr_array(sp.identity(n_s, format="csr"))
    else:
        rewards[:n_v, :n_h] -= search.time_cost_per_s * float(interval_s)
        drift = search.motion.transition_matrix(float(interval_s))
        snapshot_transition = sp.csr_array(sp.block_diag([drift, sp.identity(1)], format="csr"))
    transitions = [snapshot_transition] * n_v + [_map_matrix(np.full(n_s, done))] * (n_a - n_v)
    hypothesis = np.concatenate([np.arange(n_h), [-1]]).astype(np.int64)
    belief_rewards = _final_rewards(search, rewards, hypothesis, n_v)
    initial = np.zeros(n_s)
    initial[:n_h] = search.prior
    terminal = np.zeros(n_s, dtype=bool)
    terminal[done] = True
    pomdp = TabularPOMDP.from_arrays((*search.hypothesis_names, DONE), names, OBSERVATIONS, transitions, obs,
                                     rewards, search.discount, initial, terminal=terminal,
                                     name=f"{search.name} (camera in action)", belief_rewards=belief_rewards)
    return TabularSearch(pomdp, search, "camera-in-action", hypothesis, np.full(n_s, NO_POSE, dtype=np.int64),
                         viewpoint_of_action, declaration_of_action, done)


#: Most nonzeros the drift transitions of a camera-in-state model may hold (V actions x (V + 1) poses).
MAX_TRANSITION_ENTRIES = 20_000_000


def _drift_transitions(search: SearchModel, hypothesis: np.ndarray, done: int) -> list[sp.csr_array]:
    """T of each snapshot action over [hypothesis, pose] states: the drift over the interval from each pose."""
    n_h, n_v = search.n_hypotheses, search.n_viewpoints
    n_s = hypothesis.size
    intervals = search.interval_s(np.arange(-1, n_v))  # (V + 1 poses, V)
    moves = 6 if search.motion.slip > 0 else 2
    if n_v * (n_v + 1) * search.motion.n_live * moves > MAX_TRANSITION_ENTRIES:
        raise ModelError(f"{search.name}: the camera-in-state model's drift would hold about "
                         f"{n_v * (n_v + 1) * search.motion.n_live * moves:,} transition entries (limit "
                         f"{MAX_TRANSITION_ENTRIES:,}); use the structured SearchModel (the online planners), a "
                         "smaller lattice or fewer speeds")
    out = []
    for v in range(n_v):  # one sparse matrix per action, its V + 1 pose blocks built at once
        pose, row, col, value = search.motion.transition_entries(intervals[:, v])
        rows = np.concatenate([pose * n_h + row, [done]])
        cols = np.concatenate([(v + 1) * n_h + col, [done]])
        out.append(sp.csr_array((np.concatenate([value, [1.0]]), (rows, cols)), shape=(n_s, n_s)))
    return out


def camera_in_state(search: SearchModel, *, max_entries: int = MAX_TABULAR_ENTRIES) -> TabularSearch:
    """Formulation (b): states are [hypothesis, camera pose] (+ ``done``), snapshots move the camera (and the
    object drifts over each interval)."""
    n_h, n_v = search.n_hypotheses, search.n_viewpoints
    n_poses = n_v + 1
    n_s = n_h * n_poses + 1
    names, viewpoint_of_action, declaration_of_action = _actions(search)
    n_a = len(names)
    _check_size(search, n_a, n_s, max_entries, "camera-in-state")
    done = n_s - 1

    hypothesis = np.concatenate([np.tile(np.arange(n_h), n_poses), [-1]]).astype(np.int64)
    pose = np.concatenate([np.repeat(np.arange(-1, n_v), n_h), [NO_POSE]]).astype(np.int64)
    live = hypothesis >= 0

    # one observation matrix for every action: it depends on the end state's pose only
    seen = search.seen_excess.toarray()[:, :n_h] + search.detection.false_alarm  # (V, H)
    obs_rows = np.zeros((n_s, 2))
    obs_rows[:, 1] = 1.0
    obs_rows[n_h:n_h * n_poses, 0] = seen.ravel()
    obs_rows[n_h:n_h * n_poses, 1] = 1.0 - seen.ravel()
    obs = np.broadcast_to(obs_rows, (n_a, n_s, 2))

    rewards = np.zeros((n_a, n_s))
    snapshot = search.snapshot_rewards()  # (V + 1, V), row 0 = home
    rewards[:n_v, live] = snapshot[pose[live] + 1].T
    if search.is_static:
        transitions = []
        for v in range(n_v):  # one deterministic map per action, each built vectorized
            targets = np.where(live, (v + 1) * n_h + hypothesis, done)
            transitions.append(_map_matrix(targets))
    else:
        transitions = _drift_transitions(search, hypothesis, done)
    transitions += [_map_matrix(np.full(n_s, done))] * (n_a - n_v)
    belief_rewards = _final_rewards(search, rewards, hypothesis, n_v)
    hyp_names = search.hypothesis_names
    pose_names = ("home", *search.viewpoint_names)
    states = tuple(f"{hyp_names[h]}_at_{pose_names[p + 1]}" for h, p in zip(hypothesis[live], pose[live], strict=True))
    initial = np.zeros(n_s)
    initial[:n_h] = search.prior  # pose 0 = home
    terminal = np.zeros(n_s, dtype=bool)
    terminal[done] = True
    pomdp = TabularPOMDP.from_arrays((*states, DONE), names, OBSERVATIONS, transitions, obs, rewards,
                                     search.discount, initial, terminal=terminal,
                                     name=f"{search.name} (camera in state)", belief_rewards=belief_rewards)
    return TabularSearch(pomdp, search, "camera-in-state", hypothesis, pose, viewpoint_of_action,
                         declaration_of_action, done)


def _final_rewards(search: SearchModel, rewards: np.ndarray, hypothesis: np.ndarray,
                   n_viewpoints: int) -> list[np.ndarray] | None:
    """Fill the final actions' rows of ``rewards`` (declare) or return the belief rewards (mode)."""
    live = hypothesis >= 0
    if search.reward_kind == "declare":
        rewards[n_viewpoints:, live] = search.declaration_rewards()[hypothesis[live]].T
        return None
    mode = search.declare_correct * _indicator_rows(hypothesis, search.n_hypotheses)
    return [mode] * n_viewpoints + [mode / (1.0 - search.discount)]


def _indicator_rows(hypothesis_of_state: np.ndarray, n_hypotheses: int) -> np.ndarray:
    rows = np.zeros((n_hypotheses, hypothesis_of_state.size))
    live = np.flatnonzero(hypothesis_of_state >= 0)
    rows[hypothesis_of_state[live], live] = 1.0
    return rows


def mode_reward_vectors(model: TabularSearch) -> np.ndarray:
    """Rows r_h (H, S) with rho(b) = max_h r_h . b = max_h P(h | b), the paper's mode reward.

    Row h is the indicator of every state whose hypothesis is h (any camera pose); ``done`` is 0.
    """
    return _indicator_rows(model.hypothesis_of_state, model.search.n_hypotheses)
