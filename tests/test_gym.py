"""The Gymnasium environment ``armsearch/Search-v0`` (:mod:`armsearch.gym`)."""

from __future__ import annotations

import warnings
from dataclasses import replace
from functools import cache
from importlib import resources

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

gymnasium = pytest.importorskip("gymnasium", reason="the Gymnasium environment needs the gym extra: "
                                "pip install armsearch[gym]")

from gymnasium.utils.env_checker import check_env  # noqa: E402

from armsearch.evaluation.episode import ModelSensor, run_episode  # noqa: E402
from armsearch.gym import ENV_ID, SearchEnv  # noqa: E402
from armsearch.planners.base import Decision  # noqa: E402
from armsearch.search.detection import NOT_SEEN, SEEN  # noqa: E402
from armsearch.search.scenario import builtin_scenario  # noqa: E402
from armsearch.search.structured import HOME, SearchModel  # noqa: E402

SCENARIOS = ("seed-box", "production-line")


@cache
def model(name: str) -> SearchModel:
    return SearchModel.from_scenario(builtin_scenario(name))


def play(env: SearchEnv, actions: list[int], seed: int) -> list[tuple]:
    """(obs, reward, terminated, truncated, info) of every step, the reset first, until the episode ends."""
    obs, info = env.reset(seed=seed)
    out = [(obs, 0.0, False, False, info)]
    for action in actions:
        out.append(env.step(action))
        if out[-1][2] or out[-1][3]:
            break
    return out


@pytest.mark.parametrize("name", SCENARIOS)
def test_check_env_passes_without_warnings(name: str) -> None:
    env = gymnasium.make(ENV_ID, scenario=name)
    assert env.spec is not None and env.spec.id == ENV_ID
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
    env.close()


def test_spaces_and_scenario_arguments() -> None:
    search = model("seed-box")
    env = SearchEnv(search)
    assert env.action_space == gymnasium.spaces.Discrete(search.n_viewpoints)
    assert env.observation_space["pose"] == gymnasium.spaces.Discrete(search.n_viewpoints + 1)
    assert env.observation_space["belief"].shape == (search.n_hypotheses,)
    assert env.observation_space["belief"].dtype == np.float64
    obs, info = env.reset(seed=0)
    assert obs["pose"] == 0 and np.array_equal(obs["belief"], search.prior) and 0 <= info["truth"] < search.n_hypotheses
    path = resources.files("armsearch") / "data" / "seed-box.toml"
    with resources.as_file(path) as p:
        assert SearchEnv(str(p)).search.n_hypotheses == search.n_hypotheses
    assert SearchEnv("seed-box", max_snapshots=3).max_snapshots == 3


@settings(max_examples=25, deadline=None)
@given(name=st.sampled_from(SCENARIOS), seed=st.integers(0, 2**31 - 1),
       raw=st.lists(st.integers(0, 10**6), min_size=1, max_size=40))
def test_belief_is_a_distribution_over_random_actions(name: str, seed: int, raw: list[int]) -> None:
    env = SearchEnv(model(name))
    actions = [a % env.search.n_viewpoints for a in raw]
    trajectory = play(env, actions, seed)
    for (obs, *_), pose in zip(trajectory, [HOME, *actions], strict=False):
        assert obs in env.observation_space
        assert obs["belief"].sum() == pytest.approx(1.0, abs=1e-12)
        assert obs["pose"] == pose + 1


@pytest.mark.parametrize("name", SCENARIOS)
def test_a_fixed_seed_gives_the_same_trajectory(name: str) -> None:
    env, other = SearchEnv(model(name)), SearchEnv(model(name))
    actions = [int(a) for a in np.random.default_rng(5).integers(0, env.search.n_viewpoints, 40)]
    first, second = play(env, actions, seed=11), play(other, actions, seed=11)
    assert len(first) == len(second)
    for (o1, r1, te1, tr1, i1), (o2, r2, te2, tr2, i2) in zip(first, second, strict=True):
        assert np.array_equal(o1["belief"], o2["belief"]) and o1["pose"] == o2["pose"]
        assert (r1, te1, tr1, i1) == (r2, te2, tr2, i2)
    truths = {play(env, actions, seed=s)[0][4]["truth"] for s in range(20)}
    assert len(truths) > 1  # different seeds draw different truths


class ScriptedPlanner:
    """Plays a fixed list of viewpoints, then stops."""

    name = "scripted"

    def __init__(self, actions: list[int]) -> None:
        self.actions = actions
        self.i = 0

    def reset(self) -> None:
        self.i = 0

    def plan(self, belief: np.ndarray, pose: int) -> Decision:
        self.i += 1
        return Decision(self.actions[self.i - 1]) if self.i <= len(self.actions) else Decision()


class ReplaySensor(ModelSensor):
    """A ModelSensor (same timing and motion) whose verdicts replay a recorded list of observations."""

    def __init__(self, search: SearchModel, truth: int, observations: list[int]) -> None:
        super().__init__(search, truth, np.random.default_rng(0))
        self.observations = list(observations)

    def _seen_uniform(self, viewpoint: int) -> float:
        return 0.0 if self.observations.pop(0) == SEEN else 1.0  # 0 < P(seen) < 1 for every hypothesis


@pytest.mark.parametrize("name", SCENARIOS)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_belief_matches_run_episode(name: str, seed: int) -> None:
    search = model(name)
    # a fixed decision charge: the episode loop would otherwise charge the scripted planner's processor time
    search = replace(search, timing=replace(search.timing, decision_s=0.0))
    env = SearchEnv(search)
    rng = np.random.default_rng(100 + seed)
    # coarse looks first, then zoom-1 close-ups, so that some episodes end by the rule
    levels = search.viewpoints.level
    actions = [int(a) for a in rng.permutation(np.flatnonzero(levels > levels.min()))[:10]]
    actions += [int(a) for a in rng.permutation(np.flatnonzero(levels == levels.min()))[:30]]
    trajectory = play(env, actions, seed)
    truth = trajectory[0][4]["truth"]
    played = actions[:len(trajectory) - 1]
    observations = [step[4]["observation"] for step in trajectory[1:]]
    episode = run_episode(search, ScriptedPlanner(played), ReplaySensor(search, truth, observations), truth,
                          max_snapshots=env.max_snapshots)
    assert [s.viewpoint for s in episode.steps] == played
    assert [s.observation for s in episode.steps] == [("O1", "O2")[o] for o in observations]
    for step, (obs, *_) in zip(episode.steps, trajectory[1:], strict=True):
        np.testing.assert_allclose(obs["belief"], step.belief, rtol=0, atol=1e-12)
        assert step.interval_s == pytest.approx(search.interval_s(HOME if step.index == 1 else played[step.index - 2],
                                                                  np.array([step.viewpoint]))[0])
    last = trajectory[-1]
    assert last[2] == (episode.stopped_by == "rule") and last[3] == (episode.stopped_by == "budget")
    assert last[4]["declared"] == episode.declaration.as_json()
    assert last[4]["stopped_by"] == episode.stopped_by
    if search.is_static:
        assert (last[4]["correct"], last[4]["success"]) == (episode.correct, episode.success)


@pytest.mark.parametrize("name", SCENARIOS)
def test_reward_is_minus_the_model_cost_of_the_step(name: str) -> None:
    search = model(name)
    env = SearchEnv(search)
    actions = [int(a) for a in np.random.default_rng(3).integers(0, search.n_viewpoints, 40)]
    trajectory = play(env, actions, seed=4)
    table = search.snapshot_rewards()  # R(pose, v), row 0 = home
    poses = [HOME, *actions]
    for i, (_, reward, *_, info) in enumerate(trajectory[1:]):
        expected = -float(search.action_costs(poses[i])[actions[i]])
        assert reward == pytest.approx(expected, rel=1e-12)
        assert reward == pytest.approx(table[poses[i] + 1, actions[i]], rel=1e-12)
        assert info["cost"] == pytest.approx(-reward)
    if name == "production-line":  # time is priced: moving further costs more
        assert len({round(r, 9) for _, r, *_ in trajectory[1:]}) > 1


def test_terminates_at_a_zoom1_positive_on_the_truth() -> None:
    search = model("seed-box")
    env = SearchEnv(search)
    truth = 0  # the first placement
    covered = set(search.hypothesis_blocks[[truth], :].indices.tolist())
    zoom1 = np.flatnonzero(search.viewpoints.level == search.viewpoints.level.min())
    on_truth = int(next(v for v in zoom1 if int(search.viewpoints.centre[v]) in covered))
    block = [int(x) for x in search.lattice.row_col(int(search.viewpoints.centre[on_truth]))]
    seen_once = False
    for seed in range(10):
        env.reset(seed=seed, options={"truth": truth})
        while True:
            _, _, terminated, truncated, info = env.step(on_truth)
            assert info["truth"] == truth
            assert terminated == (info["observation"] == SEEN)
            if terminated or truncated:
                break
        if terminated:
            seen_once = True
            assert info["stopped_by"] == "rule" and info["declared"] == block
            assert info["correct"] and info["success"]
            with pytest.raises(RuntimeError, match="reset"):
                env.step(on_truth)
    assert seen_once


def test_a_positive_away_from_zoom1_goes_on_and_the_budget_truncates() -> None:
    search = model("seed-box")
    env = SearchEnv(search, max_snapshots=3)
    coarse = int(np.flatnonzero(search.viewpoints.level == search.viewpoints.level.max())[0])
    env.reset(seed=0)
    results = [env.step(coarse) for _ in range(3)]
    assert not any(r[2] for r in results)
    assert [r[3] for r in results] == [False, False, True]
    assert {"declared", "correct", "success"} <= set(results[-1][4]) and "declared" not in results[0][4]
    assert all(r[4]["observation"] in (SEEN, NOT_SEEN) for r in results)


def test_bad_actions_are_refused() -> None:
    env = SearchEnv(model("seed-box"))
    with pytest.raises(RuntimeError, match="reset"):
        env.step(0)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="viewpoint index"):
        env.step(env.search.n_viewpoints)
    with pytest.raises(ValueError, match="max_snapshots"):
        SearchEnv(model("seed-box"), max_snapshots=0)


def test_ansi_render() -> None:
    env = gymnasium.make(ENV_ID, scenario="seed-box", render_mode="ansi")
    env.reset(seed=0)
    text = env.render()
    assert isinstance(text, str) and "seed-box" in text and "home" in text
    assert len(text.strip().splitlines()) == 1 + env.unwrapped.search.lattice.rows
