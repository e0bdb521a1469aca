"""QMDP >= FIB >= V* >= blind, and the shared point-based backup equals its definition."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from armsearch.pomdp.errors import ModelError
from armsearch.pomdp.model import TabularPOMDP
from armsearch.pomdp.problems import tiger
from armsearch.solvers.backup import point_backup, prune_pointwise_dominated
from armsearch.solvers.qmdp_fib_blind import BlindSolver, FIBSolver, QMDPSolver, blind_values, fib_values, qmdp_values
from strategies import beliefs_for, random_models

TIGER_OPTIMUM = 19.3711


def test_tiger_bounds_bracket_the_optimum() -> None:
    m = tiger()
    qmdp = QMDPSolver().solve(m).upper
    fib = FIBSolver().solve(m).upper
    blind = BlindSolver().solve(m).lower
    assert qmdp >= fib >= TIGER_OPTIMUM >= blind
    # Always listening forever is the best blind policy: -1 / (1 - 0.95).
    assert blind == pytest.approx(-20.0, abs=1e-6)
    # QMDP: once the state is known a door pays 10 per step, V_MDP = 10 / (1 - 0.95) = 200 in each
    # state; at b0 listening first is best: -1 + 0.95 * 200 = 189.
    assert qmdp == pytest.approx(189.0, abs=1e-6)


@settings(max_examples=40, deadline=None)
@given(model=random_models(), seed=st.integers(0, 1000))
def test_bounds_are_ordered_pointwise(model: TabularPOMDP, seed: int) -> None:
    beliefs = beliefs_for(model, seed)
    q, f, b = (v.max(axis=0) for v in (qmdp_values(model), fib_values(model), blind_values(model)))
    assert np.all(q >= f - 1e-7)
    # A backup of a valid lower bound is no lower than it (backups keep lower bounds).
    alphas, _, values = point_backup(model, beliefs, blind_values(model))
    assert np.all(values >= (beliefs @ blind_values(model).T).max(axis=1) - 1e-7)
    assert np.all(beliefs @ f >= (beliefs @ blind_values(model).T).max(axis=1) - 1e-7)
    del b, alphas


@settings(max_examples=30, deadline=None)
@given(model=random_models(max_states=4, max_actions=2, max_observations=2), seed=st.integers(0, 1000))
def test_point_backup_equals_its_definition(model: TabularPOMDP, seed: int) -> None:
    rng = np.random.default_rng(seed)
    alphas = rng.normal(0, 3, (4, model.n_states))
    beliefs = beliefs_for(model, seed, count=5)
    new_alphas, _, values = point_backup(model, beliefs, alphas)
    T, O = model.transition_dense, model.observation_probs
    for i, b in enumerate(beliefs):
        best = -np.inf
        for a in range(model.n_actions):
            # g_{a,z}^k(s) = sum_s' T(s'|s,a) O(z|s',a) alpha_k(s')
            g = np.einsum("st,tz,kt->zks", T[a], O[a], alphas)
            for choice in itertools.product(range(len(alphas)), repeat=model.n_observations):
                vector = model.rewards[a] + model.discount * sum(g[z, k] for z, k in enumerate(choice))
                best = max(best, float(b @ vector))
        assert values[i] == pytest.approx(best, abs=1e-9)
        assert float(b @ new_alphas[i]) == pytest.approx(values[i], abs=1e-9)


def test_pointwise_pruning_keeps_the_upper_surface() -> None:
    alphas = np.array([[1.0, 0.0], [0.0, 1.0], [0.5, 0.5], [0.4, 0.4], [1.0, 0.0]])
    kept, actions = prune_pointwise_dominated(alphas, np.arange(5))
    assert {tuple(v) for v in kept} == {(1.0, 0.0), (0.0, 1.0), (0.5, 0.5)}
    assert len(kept) == 3 and len(actions) == 3


def test_discount_one_is_refused_with_advice() -> None:
    m = TabularPOMDP.from_arrays(1, 1, 1, [np.eye(1)], [np.ones((1, 1))], np.ones((1, 1)), 1.0)
    with pytest.raises(ModelError, match=r"discount 1.*--horizon"):
        qmdp_values(m)


def _static_search(belief_reward: bool) -> TabularPOMDP:
    """Three cells, a look per cell (cost 1, sees the object with 0.8, false alarm 0.1), then stop.

    With ``belief_reward`` the stop action is paid 10 max_h b(h) (a rho-POMDP); without, there is one
    declare action per cell paid 10 when right and 0 when wrong: the same problem as a standard POMDP.
    """
    n = 3
    states = ["c0", "c1", "c2", "done"]
    looks = [f"look{i}" for i in range(n)]
    finals = ["stop"] if belief_reward else [f"declare{i}" for i in range(n)]
    stay = np.eye(n + 1)
    end = np.zeros((n + 1, n + 1))
    end[:, n] = 1.0
    transitions = [stay] * n + [end] * len(finals)
    observe = []
    for i in range(n):
        o = np.array([[0.8, 0.2] if s == i else [0.1, 0.9] for s in range(n)] + [[0.0, 1.0]])
        observe.append(o)
    observe += [np.tile([0.0, 1.0], (n + 1, 1))] * len(finals)
    rewards = np.zeros((n + len(finals), n + 1))
    rewards[:n, :n] = -1.0
    belief_rewards = None
    if belief_reward:
        belief_rewards = [np.zeros((0, n + 1))] * n + [10.0 * np.eye(n + 1)[:n]]
    else:
        rewards[n:, :n] = 10.0 * np.eye(n)
    return TabularPOMDP.from_arrays(states, looks + finals, ["seen", "unseen"], transitions, observe, rewards,
                                    0.95, np.array([0.5, 0.3, 0.2, 0.0]), belief_rewards=belief_rewards)


def test_mode_reward_is_exact_and_equals_its_declare_form() -> None:
    rho, declare = _static_search(True), _static_search(False)
    beliefs = np.array([[0.5, 0.3, 0.2, 0.0], [1 / 3, 1 / 3, 1 / 3, 0.0], [0.9, 0.05, 0.05, 0.0],
                        [0.0, 0.0, 0.0, 1.0]])
    assert rho.immediate_rewards(beliefs)[0, 3] == pytest.approx(5.0)  # 10 * max b
    values = {}
    for name, model in (("rho", rho), ("declare", declare)):
        alphas = blind_values(model)
        for _ in range(200):
            alphas, _, v = point_backup(model, beliefs, alphas)
        values[name] = v
    np.testing.assert_allclose(values["rho"], values["declare"], atol=1e-9)
    assert values["rho"][2] > 9.0 - 1e-9  # confident enough: stop at once
    # Upper bounds stay upper bounds with the belief-dependent reward.
    upper = fib_values(rho).max(axis=0)
    assert np.all(beliefs @ upper >= values["rho"] - 1e-9)
