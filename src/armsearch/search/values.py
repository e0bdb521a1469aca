"""Exact finite-horizon values on the structured model (belief over hypotheses, known camera pose).

The fast path's own Bellman recursion, written with the likelihood vectors L[v][o], the drift and the
costs of :class:`SearchModel` only (no tabular model): the tabular forms of
:mod:`armsearch.search.tabular` must give the same values (the tests check both formulations).

    V_0 = 0,  V_h(b, p) = max( max_final R_final(b),
                               max_v [ R(b, p, v) + gamma sum_o P(o | b_v, v) V_{h-1}(b_v^{v,o}, v) ] )
    b_v = predict(b, interval(p, v))        (b itself for a static object)

``interval_s`` replaces every interval (and the time cost) by one number, as the camera-in-action
form of a drifting object does.
"""

from __future__ import annotations

import numpy as np

from armsearch.pomdp.belief import IMPOSSIBLE_BELOW
from armsearch.pomdp.errors import ModelError
from armsearch.search.detection import SEEN
from armsearch.search.structured import HOME, SearchModel

MAX_FRONTIER = 5_000_000


def final_rewards(search: SearchModel, beliefs: np.ndarray) -> np.ndarray:
    """Rewards of the actions that end the search, (n, F): ``stop`` (mode) or each declaration."""
    if search.reward_kind == "mode":
        return (search.declare_correct * beliefs.max(axis=1) / (1.0 - search.discount))[:, None]
    return beliefs @ search.declaration_rewards()


def snapshot_rewards(search: SearchModel, beliefs: np.ndarray, poses: np.ndarray,
                     interval_s: float | None = None) -> np.ndarray:
    """R(b, p, v) for every viewpoint v, (n, V): costs, plus correct * max_h b(h) for the mode reward; with
    ``interval_s``, every snapshot costs its snapshot cost and that many seconds (no motion cost)."""
    if interval_s is None:
        costs = search.snapshot_rewards()[poses + 1]  # (n, V); row 0 is home
    else:
        costs = np.full((poses.size, search.n_viewpoints),
                        -search.snapshot_cost - search.time_cost_per_s * float(interval_s))
    if search.reward_kind == "mode":
        costs = costs + search.declare_correct * beliefs.max(axis=1)[:, None]
    return costs


def stop_rule_viewpoints(search: SearchModel) -> np.ndarray:
    """(V,) mask of the viewpoints whose positive ends the search under the scenario's stop rule: the
    lowest zoom level for ``zoom1-positive``, none for ``confidence`` (that rule depends on the belief)."""
    rule = search.scenario.stop.rule if search.scenario is not None else "zoom1-positive"
    levels = search.viewpoints.level
    return levels == levels.min() if rule == "zoom1-positive" else np.zeros(levels.shape, dtype=bool)


def horizon_value(search: SearchModel, belief: np.ndarray, horizon: int, pose: int = HOME, *,
                  stop_rule: bool = False, interval_s: float | None = None) -> float:
    """V_horizon(belief, pose), exactly, by expanding every snapshot and observation.

    With ``stop_rule``, a positive at a viewpoint of :func:`stop_rule_viewpoints` ends the search: that
    posterior is worth its best final reward, whatever the horizon left (the episode loop stops there).
    ``interval_s`` times every snapshot alike (module docstring).
    """
    if (2 * search.n_viewpoints) ** max(horizon - 1, 0) > MAX_FRONTIER:
        raise ModelError(f"a tree of depth {horizon} over {search.n_viewpoints} viewpoints is too large")
    beliefs = np.atleast_2d(np.asarray(belief, dtype=float))
    stops = stop_rule_viewpoints(search) if stop_rule else np.zeros(search.n_viewpoints, dtype=bool)
    return float(_values(search, beliefs, np.array([pose]), horizon, stops, interval_s)[0])


def _at_pictures(search: SearchModel, beliefs: np.ndarray, poses: np.ndarray, interval_s: float | None
                 ) -> np.ndarray:
    """Each belief at the picture of each viewpoint, (n, V, H) (a broadcast when nothing moves)."""
    n, n_v = beliefs.shape[0], search.n_viewpoints
    if search.is_static:
        return np.broadcast_to(beliefs[:, None, :], (n, n_v, beliefs.shape[1]))
    seconds = np.full((n, n_v), float(interval_s)) if interval_s is not None else search.interval_s(poses)
    repeated = np.repeat(beliefs, n_v, axis=0)
    return search.predict(repeated, seconds.reshape(-1)).reshape(n, n_v, -1)


def _values(search: SearchModel, beliefs: np.ndarray, poses: np.ndarray, horizon: int, stops: np.ndarray,
            interval_s: float | None = None) -> np.ndarray:
    n = beliefs.shape[0]
    if horizon == 0:
        return np.zeros(n)
    q_final = final_rewards(search, beliefs).max(axis=1)
    q_snap = snapshot_rewards(search, beliefs, poses, interval_s)  # (n, V)
    if horizon > 1 or stops.any():
        n_v = search.n_viewpoints
        seen = search.seen_excess.toarray() + search.detection.false_alarm  # (V, H)
        likelihood = np.stack([seen, 1.0 - seen], axis=1)  # (V, 2, H)
        joint = _at_pictures(search, beliefs, poses, interval_s)[:, :, None, :] * likelihood[None]  # (n, V, 2, H)
        probabilities = joint.sum(axis=3)
        possible = probabilities > IMPOSSIBLE_BELOW
        terminal = np.zeros(possible.shape, dtype=bool)
        terminal[:, stops, SEEN] = True
        future = np.zeros(probabilities.shape)
        ended = possible & terminal
        future[ended] = final_rewards(search, joint[ended] / probabilities[ended][:, None]).max(axis=1)
        going = possible & ~terminal if horizon > 1 else np.zeros(possible.shape, dtype=bool)
        children = joint[going] / probabilities[going][:, None]
        child_poses = np.broadcast_to(np.arange(n_v)[None, :, None], possible.shape)[going]
        future[going] = _values(search, children, child_poses, horizon - 1, stops, interval_s)
        q_snap = q_snap + search.discount * (probabilities * future).sum(axis=2)
    return np.maximum(q_final, q_snap.max(axis=1))
