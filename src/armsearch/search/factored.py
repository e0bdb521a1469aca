"""The camera-in-state form over the product (camera pose) x (hypothesis or done), with its state factors.

The camera pose is the fully observed variable ``camera`` and the hypothesis the hidden variable
``target`` (a mixed observability model: Ong, Png, Hsu and Lee, RSS 2009). A factored state space is a
full product, so the terminal value ``done`` of ``target`` exists at every camera pose (all absorbing with
zero reward: the values are those of the flat form). A drifting object's ``target`` moves over the
interval from the previous camera pose (so the next target depends on the camera and the target), as in
the flat form. The POMDPX export (:mod:`armsearch.search.export`) writes it, and the ``momdp-sarsop``
solver (:func:`armsearch.search.offline.solve_scenario`) solves it.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from armsearch.pomdp.errors import ModelError
from armsearch.pomdp.model import TabularPOMDP
from armsearch.pomdp.pomdpx import StateFactors
from armsearch.search.detection import OBSERVATIONS
from armsearch.search.structured import SearchModel
from armsearch.search.tabular import DONE


def require_declare(search: SearchModel) -> None:
    if search.reward_kind != "declare":
        raise ModelError(
            f"{search.name}: reward.kind = {search.reward_kind!r} pays the mode of the belief, max_h b(h), a "
            "belief-dependent reward that .pomdp and POMDPX files cannot hold. Set [reward] kind = \"declare\" "
            "to export the standard-POMDP (POMDP-IR) form, or solve the mode reward here with `armsearch plan`")


def factored_camera_in_state(search: SearchModel) -> tuple[TabularPOMDP, StateFactors]:
    """The camera-in-state model over the product (camera pose) x (hypothesis or done)."""
    require_declare(search)
    n_h, n_v = search.n_hypotheses, search.n_viewpoints
    n_y, n_x = n_h + 1, n_v + 1  # y = hypothesis or done; x = home (0) or viewpoint (1 + v)
    done = n_h
    n_s = n_x * n_y
    x_of = np.repeat(np.arange(n_x), n_y)
    y_of = np.tile(np.arange(n_y), n_x)
    live = y_of != done
    finals = search.declaration_names
    n_a = n_v + len(finals)

    def deterministic(targets: np.ndarray) -> sp.csr_array:
        return sp.csr_array((np.ones(n_s), targets, np.arange(n_s + 1)), shape=(n_s, n_s))

    if search.is_static:
        transitions = [deterministic((v + 1) * n_y + y_of) for v in range(n_v)]
    else:
        transitions = [_drifting(search, v, n_y, n_x) for v in range(n_v)]
    transitions += [deterministic(x_of * n_y + done)] * len(finals)

    seen = search.seen_excess.toarray()[:, :n_h] + search.detection.false_alarm  # (V, H)
    obs_rows = np.zeros((n_s, 2))
    obs_rows[:, 1] = 1.0
    at_view = live & (x_of > 0)
    obs_rows[at_view, 0] = seen[x_of[at_view] - 1, y_of[at_view]]
    obs_rows[at_view, 1] = 1.0 - obs_rows[at_view, 0]
    observation_probs = np.broadcast_to(obs_rows, (n_a, n_s, 2))

    rewards = np.zeros((n_a, n_s))
    rewards[:n_v, live] = search.snapshot_rewards()[x_of[live]].T
    rewards[n_v:, live] = search.declaration_rewards()[y_of[live]].T
    initial = np.zeros(n_s)
    initial[:n_h] = search.prior  # x = home
    pose_names = ("home", *search.viewpoint_names)
    hidden_names = (*search.hypothesis_names, DONE)
    states = tuple(f"{hidden_names[y]}_at_{pose_names[x]}" for x, y in zip(x_of, y_of, strict=True))
    model = TabularPOMDP.from_arrays(states, search.viewpoint_names + finals, OBSERVATIONS, transitions,
                                     observation_probs, rewards, search.discount, initial,
                                     name=f"{search.name} (camera as observed variable)")
    factors = StateFactors("camera", pose_names, "target", hidden_names, np.column_stack([x_of, y_of]))
    return model, factors


def _drifting(search: SearchModel, viewpoint: int, n_y: int, n_x: int) -> sp.csr_array:
    """T of snapshot ``viewpoint`` over (camera x, target y): x' = the viewpoint, y' the drift of y over the
    interval from camera x (``done`` stays ``done``)."""
    n_h, done = search.n_hypotheses, n_y - 1
    camera, row, col, value = search.motion.transition_entries(search.interval_s(np.arange(-1, search.n_viewpoints))
                                                               [:, viewpoint])
    x = np.arange(n_x)
    rows = np.concatenate([camera * n_y + row, x * n_y + done])
    cols = np.concatenate([(viewpoint + 1) * n_y + col, np.full(n_x, (viewpoint + 1) * n_y + done)])
    values = np.concatenate([value, np.ones(n_x)])
    assert n_h == done
    return sp.csr_array((values, (rows, cols)), shape=(n_x * n_y, n_x * n_y))
