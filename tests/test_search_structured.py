"""The structured SearchModel and its two tabular forms: equal posteriors, costs, rewards, sizes."""

from __future__ import annotations

import tomllib
from importlib import resources
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from armsearch.pomdp import belief as tabular_belief
from armsearch.pomdp.errors import ImpossibleObservation, ModelError
from armsearch.search.detection import NOT_SEEN, SEEN
from armsearch.search.scenario import default_scenario, scenario_from_dict
from armsearch.search.structured import HOME, SearchModel
from armsearch.search.tabular import DONE, camera_in_action, camera_in_state, mode_reward_vectors

_SEED_MODEL = SearchModel.from_scenario(default_scenario())
SEED_TEXT = (resources.files("armsearch") / "data" / "seed-box.toml").read_text(encoding="utf-8")


def scenario(**changes: dict[str, Any]) -> SearchModel:
    data = tomllib.loads(SEED_TEXT)
    for table, values in changes.items():
        data.setdefault(table, {}).update(values)
    return SearchModel.from_scenario(scenario_from_dict(data))


@pytest.fixture(scope="module")
def seed() -> SearchModel:
    return SearchModel.from_scenario(default_scenario())


@pytest.fixture(scope="module")
def seed_declare() -> SearchModel:
    return scenario(reward={"kind": "declare"}, costs={"motion_per_m": 2.0}, object={"absent_probability": 0.1})


def _run(search: SearchModel, rng: np.random.Generator, steps: int) -> list[tuple[int, int]]:
    """A random snapshot sequence with observations sampled from the true (random) hypothesis."""
    truth = rng.choice(search.n_hypotheses, p=search.prior)
    seq = []
    for _ in range(steps):
        v = int(rng.integers(search.n_viewpoints))
        o = SEEN if rng.random() < search.likelihood(v, SEEN)[truth] else NOT_SEEN
        seq.append((v, o))
    return seq


def test_seed_model_arrays(seed: SearchModel) -> None:
    assert seed.n_hypotheses == 83 and seed.n_viewpoints == 120
    assert seed.prior.sum() == pytest.approx(1.0)
    assert seed.hypothesis_names[-1] == "absent"
    np.testing.assert_allclose(seed.home_m, (0.2, 0.15, 0.40))
    assert seed.pose_positions_m.shape == (121, 3)
    assert any("kept 24 of 48" in n for n in seed.notes)


def test_structured_update_equals_camera_in_action_update(seed_declare: SearchModel) -> None:
    for kind in ("mode", "declare"):
        search = scenario(reward={"kind": kind}) if kind == "mode" else seed_declare
        tab = camera_in_action(search, ignore_motion_cost=True)
        rng = np.random.default_rng(1)
        b, s = search.prior, tab.pomdp.initial_belief
        np.testing.assert_allclose(tab.project(s), b)
        for v, o in _run(search, rng, 15):
            a = tab.snapshot_action(v)
            np.testing.assert_allclose(tabular_belief.observation_distribution(tab.pomdp, s, a),
                                       search.observation_probabilities(b, v), atol=1e-12)
            b = search.update(b, v, o)
            s = tabular_belief.update(tab.pomdp, s, a, o)
            np.testing.assert_allclose(tab.project(s), b, atol=1e-12)


def test_structured_update_equals_camera_in_state_update(seed: SearchModel, seed_declare: SearchModel) -> None:
    for search in (seed, seed_declare):
        tab = camera_in_state(search)
        rng = np.random.default_rng(2)
        b, s = search.prior, tab.pomdp.initial_belief
        np.testing.assert_allclose(s, tab.lift(b, HOME))
        for v, o in _run(search, rng, 15):
            a = tab.snapshot_action(v)
            b = search.update(b, v, o)
            s = tabular_belief.update(tab.pomdp, s, a, o)
            np.testing.assert_allclose(tab.project(s), b, atol=1e-12)
            assert set(tab.pose_of_state[s > 0]) == {v}  # the camera is where the action sent it


def test_camera_in_state_motion_costs(seed_declare: SearchModel) -> None:
    tab = camera_in_state(seed_declare)
    p = tab.pomdp
    v = seed_declare.viewpoints.index((2, 4), 1)
    w = seed_declare.viewpoints.index((4, 4), 3)
    home_state = p.state_index("r0c0o0_at_home")
    at_w = p.state_index(f"r0c0o0_at_{seed_declare.viewpoint_names[w]}")
    travel = np.linalg.norm(seed_declare.viewpoints.positions_m[v] - seed_declare.home_m)
    assert p.rewards[tab.snapshot_action(v), home_state] == pytest.approx(-1.0 - 2.0 * travel)
    hop = np.linalg.norm(seed_declare.viewpoints.positions_m[v] - seed_declare.viewpoints.positions_m[w])
    assert hop == pytest.approx(np.hypot(0.3, 0.10))
    assert p.rewards[tab.snapshot_action(v), at_w] == pytest.approx(-1.0 - 2.0 * hop)
    assert p.rewards[tab.snapshot_action(w), at_w] == pytest.approx(-1.0)  # staying put costs only the snapshot


def test_camera_in_action_refuses_motion_costs(seed_declare: SearchModel) -> None:
    with pytest.raises(ModelError, match="motion_per_m = 2"):
        camera_in_action(seed_declare)
    assert camera_in_action(seed_declare, ignore_motion_cost=True).pomdp.n_states == 84


@pytest.mark.parametrize("formulation", [camera_in_action, camera_in_state])
def test_declare_actions_reward_and_terminate(formulation, seed_declare: SearchModel) -> None:
    tab = formulation(seed_declare, **({"ignore_motion_cost": True} if formulation is camera_in_action else {}))
    p = tab.pomdp
    search = tab.search
    assert p.states[tab.done_state] == DONE and p.terminal[tab.done_state] and p.terminal.sum() == 1
    n_v = search.n_viewpoints
    assert p.n_actions == n_v + 48 + 1
    declare_block = p.action_index("declare-r2c4")
    declare_absent = p.action_index("declare-absent")
    covering = search.placements.index(2, 3, 0)  # covers (2,3),(2,4)
    elsewhere = search.placements.index(0, 0, 0)
    for h, r in ((covering, 10.0), (elsewhere, -20.0), (search.absent_index, -20.0)):
        s = int(np.flatnonzero(tab.hypothesis_of_state == h)[0])
        assert p.rewards[declare_block, s] == r
        assert p.transitions[declare_block][[s], :].toarray()[0, tab.done_state] == 1.0
    absent_state = int(np.flatnonzero(tab.hypothesis_of_state == search.absent_index)[0])
    assert p.rewards[declare_absent, absent_state] == 10.0
    assert np.all(p.rewards[:, tab.done_state] == 0.0)
    for a in (0, declare_block):
        assert p.transitions[a][[tab.done_state], :].toarray()[0, tab.done_state] == 1.0
    # expected value of declaring r2c4 under the prior: P(cover) * 10 + (1 - P(cover)) * -20
    p_cover = search.prior[search.placements.covering(search.lattice.index(2, 4))].sum()
    assert p.initial_belief @ p.rewards[declare_block] == pytest.approx(10 * p_cover - 20 * (1 - p_cover))


def test_declaring_placements() -> None:
    search = scenario(reward={"kind": "declare", "target": "placement"})
    tab = camera_in_action(search)
    assert tab.pomdp.n_actions == search.n_viewpoints + 82 + 1
    a = tab.pomdp.action_index("declare-r2c3o0")
    rewards = tab.pomdp.rewards[a, :search.n_hypotheses]
    assert rewards[search.placements.index(2, 3, 0)] == 10.0
    assert np.count_nonzero(rewards == 10.0) == 1


@pytest.mark.parametrize("formulation", [camera_in_action, camera_in_state])
def test_mode_reward_vectors_give_the_belief_mode(formulation, seed: SearchModel) -> None:
    tab = formulation(seed)
    rows = mode_reward_vectors(tab)
    assert rows.shape == (seed.n_hypotheses, tab.pomdp.n_states)
    rng = np.random.default_rng(3)
    b, s = seed.prior, tab.pomdp.initial_belief
    for v, o in _run(seed, rng, 10):
        b = seed.update(b, v, o)
        s = tabular_belief.update(tab.pomdp, s, tab.snapshot_action(v), o)
        assert np.max(rows @ s) == pytest.approx(seed.mode_reward(b))
    # with the mode reward R holds only the snapshot cost, every snapshot earns 10 max_h b(h) and
    # stopping earns 10 max_h b(h) / (1 - gamma)
    live = tab.hypothesis_of_state >= 0
    assert np.all(tab.pomdp.rewards[tab.viewpoint_of_action >= 0][:, live] == -1.0)
    assert np.all(tab.pomdp.rewards[:, tab.done_state] == 0.0)
    stop = tab.pomdp.action_index("stop")
    assert np.all(tab.pomdp.rewards[stop] == 0.0)
    rewards = tab.pomdp.immediate_rewards(np.vstack([s, tab.pomdp.initial_belief]))
    assert rewards[0, stop] == pytest.approx(10 * seed.mode_reward(b) / (1 - 0.95))
    assert rewards[1, stop] == pytest.approx(10 * seed.prior.max() / (1 - 0.95))
    snapshot = tab.snapshot_action(0)
    assert rewards[0, snapshot] == pytest.approx(10 * seed.mode_reward(b) - 1.0)
    assert tab.pomdp.transitions[stop][0, tab.done_state] == 1.0


def test_wrong_belief_shape_is_an_error(seed: SearchModel) -> None:
    with pytest.raises(ModelError, match="needs 83 entries"):
        seed.update(np.ones(82) / 82, 0, SEEN)


def test_impossible_observation_is_reported() -> None:
    search = scenario(detection={"false_alarm": 0.0})
    b = np.zeros(search.n_hypotheses)
    b[search.placements.index(0, 0, 0)] = 1.0
    far = search.viewpoints.index((5, 7), 1)
    with pytest.raises(ImpossibleObservation, match="snap-r5c7z1"):
        search.update(b, far, SEEN)
    probabilities, posteriors = search.update_batch(b[None, :], far, SEEN)
    assert probabilities[0] == 0.0 and not posteriors.any()


def test_vectorized_probabilities_and_batch_updates(seed: SearchModel) -> None:
    rng = np.random.default_rng(4)
    beliefs = rng.dirichlet(np.ones(seed.n_hypotheses), size=5)
    seen = seed.seen_probabilities(beliefs)
    assert seen.shape == (5, seed.n_viewpoints)
    for v in (0, 50, 119):
        obs = seed.observation_probabilities(beliefs, v)
        np.testing.assert_allclose(obs[:, 0], seen[:, v])
        np.testing.assert_allclose(obs.sum(axis=1), 1.0)
        for o in (SEEN, NOT_SEEN):
            probabilities, posteriors = seed.update_batch(beliefs, v, o)
            np.testing.assert_allclose(probabilities, obs[:, o])
            for i in range(5):
                np.testing.assert_allclose(posteriors[i], seed.update(beliefs[i], v, o))


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.lists(st.tuples(st.integers(0, 119), st.sampled_from([SEEN, NOT_SEEN])),
                                            min_size=1, max_size=40))
def test_beliefs_stay_normalised(seed_value: int, steps: list[tuple[int, int]]) -> None:
    search = _SEED_MODEL
    rng = np.random.default_rng(seed_value)
    b = rng.dirichlet(np.ones(search.n_hypotheses))
    for v, o in steps:
        b = search.update(b, v, o)
        assert b.sum() == pytest.approx(1.0, abs=1e-9)
        assert np.all(b >= 0)


def test_tabular_size_guard() -> None:
    big = scenario(lattice={"rows": 20, "cols": 20})
    with pytest.raises(ModelError, match="camera-in-state model would have"):
        camera_in_state(big)


@pytest.mark.parametrize("n", [20, 100])
def test_large_lattices_build(n: int) -> None:
    search = scenario(lattice={"rows": n, "cols": n})
    assert search.placements.n_placements == 2 * n * (n - 1)
    assert search.n_viewpoints == n * n // 2 + 2 * n * n


def test_restricted_model_keeps_the_named_viewpoints(seed: SearchModel) -> None:
    keep = np.ones(seed.n_viewpoints, dtype=bool)
    keep[[0, 7, seed.n_viewpoints - 1]] = False
    smaller = seed.restricted(keep, "out of the arm's reach")
    assert smaller.n_viewpoints == seed.n_viewpoints - 3
    assert smaller.viewpoint_names == tuple(n for n, k in zip(seed.viewpoint_names, keep, strict=True) if k)
    assert "3 viewpoint(s) removed: out of the arm's reach" in smaller.notes
    for new, old in enumerate(np.flatnonzero(keep)):
        for o in (SEEN, NOT_SEEN):
            np.testing.assert_array_equal(smaller.likelihood(new, o), seed.likelihood(int(old), o))
    with pytest.raises(ModelError, match="at least one viewpoint"):
        seed.restricted(np.zeros(seed.n_viewpoints, dtype=bool))
    with pytest.raises(ModelError, match="one flag per viewpoint"):
        seed.restricted(keep[:-1])
