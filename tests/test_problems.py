"""The problem generators: RockSample, the 4x3 grid, Tag and the large maze (some checked against reference files)."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from armsearch.pomdp.cassandra import parse_pomdp
from armsearch.pomdp.errors import ModelError
from armsearch.pomdp.problems import (
    ROCK_SAMPLE_4_4_ROCKS,
    ROCK_SAMPLE_7_8_ROCKS,
    TAG_CELLS,
    ZMDP_HALF_EFFICIENCY_DISTANCE,
    Maze,
    grid_navigation,
    maze_navigation,
    rock_sample,
    tag,
)

ROCK_ACTIONS_ZMDP = ("amn", "ame", "ams", "amw", "ac0", "ac1", "ac2", "ac3", "as")


def _successor(model, state: str, action: str) -> tuple[str, float]:
    row = model.transitions[model.action_index(action)][[model.state_index(state)]].toarray().ravel()
    (target,) = np.flatnonzero(row)
    return model.states[target], float(row[target])


def _reward(model, state: str, action: str) -> float:
    return float(model.rewards[model.action_index(action), model.state_index(state)])


# ---------------------------------------------------------------------------------------------- RockSample
def test_rock_sample_4_4_has_the_standard_size_and_layout() -> None:
    m = rock_sample()
    assert (m.n_states, m.n_actions, m.n_observations) == (257, 9, 2)
    assert m.actions == ("north", "east", "south", "west", "check_0", "check_1", "check_2", "check_3", "sample")
    assert m.observations == ("good", "bad")
    assert m.states[0] == "x0_y0_BBBB" and m.states[1] == "x0_y0_BBBG" and m.states[-1] == "terminal"
    assert m.terminal is not None and np.flatnonzero(m.terminal).tolist() == [256]
    start = np.flatnonzero(m.initial_belief)
    assert [m.states[s][:6] for s in start] == ["x0_y2_"] * 16
    np.testing.assert_allclose(m.initial_belief[start], 1 / 16)
    assert m.discount == 0.95


def test_rock_sample_moves_exit_and_illegal_actions() -> None:
    m = rock_sample()
    assert _successor(m, "x1_y1_GBGB", "north") == ("x1_y2_GBGB", 1.0)
    assert _successor(m, "x1_y1_GBGB", "east") == ("x2_y1_GBGB", 1.0)
    assert _successor(m, "x1_y1_GBGB", "south") == ("x1_y0_GBGB", 1.0)
    assert _successor(m, "x1_y1_GBGB", "west") == ("x0_y1_GBGB", 1.0)
    assert _reward(m, "x1_y1_GBGB", "north") == 0.0
    assert _successor(m, "x3_y2_GGGG", "east") == ("terminal", 1.0)
    assert _reward(m, "x3_y2_GGGG", "east") == 10.0
    for state, action in (("x0_y2_GGGG", "west"), ("x2_y0_BBBB", "south"), ("x2_y3_BBBB", "north"),
                          ("x0_y0_GGGG", "sample")):
        assert _successor(m, state, action) == ("terminal", 1.0)
        assert _reward(m, state, action) == -100.0
    for action in m.actions:
        assert _successor(m, "terminal", action) == ("terminal", 1.0)
        assert _reward(m, "terminal", action) == 0.0


def test_rock_sample_no_op_variant_keeps_illegal_actions_in_place() -> None:
    m = rock_sample(illegal_actions="no-op")
    assert _successor(m, "x0_y2_GGGG", "west") == ("x0_y2_GGGG", 1.0)
    assert _reward(m, "x0_y2_GGGG", "west") == 0.0
    assert _successor(m, "x0_y0_GGGG", "sample") == ("x0_y0_GGGG", 1.0)
    assert _reward(m, "x0_y0_GGGG", "sample") == -10.0
    assert _successor(m, "x3_y2_GGGG", "east") == ("terminal", 1.0)  # the exit stays an exit


def test_rock_sample_sampling_clears_a_good_rock() -> None:
    m = rock_sample()
    # rock 0 at (3, 1), rock 3 at (1, 0)
    assert _successor(m, "x3_y1_GBBB", "sample") == ("x3_y1_BBBB", 1.0)
    assert _reward(m, "x3_y1_GBBB", "sample") == 10.0
    assert _successor(m, "x3_y1_BGGG", "sample") == ("x3_y1_BGGG", 1.0)
    assert _reward(m, "x3_y1_BGGG", "sample") == -10.0
    assert _successor(m, "x1_y0_GGGG", "sample") == ("x1_y0_GGGB", 1.0)


def test_rock_sample_check_accuracy_follows_the_half_efficiency_distance() -> None:
    d0 = 1.5
    m = rock_sample(half_efficiency_distance=d0)
    check_2 = m.action_index("check_2")  # rock 2 at (1, 3)
    for state, distance in (("x1_y3_BBGB", 0.0), ("x0_y0_BBGB", math.hypot(1, 3)), ("x3_y3_BBGB", 2.0)):
        accuracy = 0.5 * (1 + 2 ** (-distance / d0))
        np.testing.assert_allclose(m.observation_probs[check_2, m.state_index(state)], [accuracy, 1 - accuracy])
        bad = state[:-2] + "BB"
        np.testing.assert_allclose(m.observation_probs[check_2, m.state_index(bad)], [1 - accuracy, accuracy])
    # zmdp's default d0 = ln 2 is exp(-d)
    zmdp = rock_sample()
    assert math.log(2) == pytest.approx(ZMDP_HALF_EFFICIENCY_DISTANCE)
    good = zmdp.observation_probs[zmdp.action_index("check_3"), zmdp.state_index("x0_y0_BBBG"), 0]
    assert good == pytest.approx(0.5 * (1 + math.exp(-1.0)))


def test_rock_sample_none_observation_variant() -> None:
    m = rock_sample(none_observation=True)
    assert m.observations == ("good", "bad", "none")
    for action in ("north", "sample"):
        np.testing.assert_array_equal(m.observation_probs[m.action_index(action)][:, 2], 1.0)
    check = m.observation_probs[m.action_index("check_1")]
    assert np.all(check[:-1, 2] == 0) and check[-1, 2] == 1.0


def test_rock_sample_random_layouts_are_reproducible_and_distinct() -> None:
    a, b = rock_sample(5, 6, seed=7), rock_sample(5, 6, seed=7)
    for ta, tb in zip(a.transitions, b.transitions, strict=True):
        assert (ta != tb).nnz == 0
    assert (a.n_states, a.n_actions) == (5 * 5 * 64 + 1, 4 + 6 + 1)
    default = rock_sample(5, 6)
    seed0 = rock_sample(5, 6, seed=0)
    np.testing.assert_array_equal(default.rewards, seed0.rewards)
    rocks = rock_sample(3, 2, rock_positions=[(0, 0), (2, 2)])
    assert _reward(rocks, "x2_y2_BG", "sample") == 10.0
    assert _reward(rocks, "x1_y1_GG", "sample") == -100.0


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"n": 2, "k": 5}, "do not fit"),
    ({"n": 3, "k": 2, "rock_positions": [(0, 0)]}, "1 rock positions"),
    ({"n": 3, "k": 2, "rock_positions": [(0, 0), (3, 0)]}, "outside"),
    ({"n": 3, "k": 2, "rock_positions": [(1, 1), (1, 1)]}, "share a cell"),
    ({"half_efficiency_distance": 0.0}, "positive"),
    ({"illegal_actions": "ignore"}, "illegal_actions"),
])
def test_rock_sample_rejects_bad_parameters(kwargs: dict, message: str) -> None:
    with pytest.raises(ModelError, match=message):
        rock_sample(**kwargs)


@settings(max_examples=25, deadline=None)
@given(n=st.integers(1, 4), k=st.integers(0, 3), seed=st.integers(0, 100),
       illegal=st.sampled_from(["terminate", "no-op"]), none_obs=st.booleans())
def test_rock_sample_invariants(n: int, k: int, seed: int, illegal: str, none_obs: bool) -> None:
    if k > n * n:
        return
    m = rock_sample(n, k, seed=seed, illegal_actions=illegal, none_observation=none_obs)  # validates rows
    assert m.n_states == n * n * 2**k + 1
    sample = m.action_index("sample")
    for a, t in enumerate(m.transitions):
        assert t.nnz == m.n_states  # deterministic
        target = t.indices
        for s in np.flatnonzero(target != m.n_states - 1):
            here, there = m.states[s], m.states[target[s]]
            if a != sample:
                assert here.split("_")[2] == there.split("_")[2]  # only sampling changes the rocks
            else:
                assert here[:5] == there[:5]  # sampling does not move
                assert there.count("G") >= here.count("G") - 1
    # a check is symmetric: P(good | rock i good) = P(bad | rock i bad), other things equal
    grid = np.arange(m.n_states - 1)
    for i in range(k):
        o = m.observation_probs[m.action_index(f"check_{i}")]
        bit = 1 << (k - 1 - i)
        good = grid[(grid % 2**k) & bit != 0]
        np.testing.assert_allclose(o[good, 0], o[good - bit, 1])
        assert np.all(o[good, 0] >= 0.5)


def _parse_zmdp_lines(path: Path) -> tuple[tuple[str, ...], np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A parser of the line-per-entry layout of zmdp's generated file only (T:/O:/R: a : s : ...)."""
    text = path.read_text()
    states = tuple(re.search(r"^states:(.*)$", text, re.M).group(1).split())
    index = {s: i for i, s in enumerate(states)}
    actions, observations = ROCK_ACTIONS_ZMDP, ("ogood", "obad")
    T = np.zeros((len(actions), len(states), len(states)))
    O = np.zeros((len(actions), len(states), 2))
    R = np.zeros((len(actions), len(states)))
    for kind, a, s, rest in re.findall(r"^([TOR]): (\S+)\s*: (\S+)\s*: (.*)$", text, re.M):
        words = rest.replace(":", " ").split()
        if kind == "T":
            T[actions.index(a), index[s], index[words[0]]] = float(words[1])
        elif kind == "O":
            O[actions.index(a), index[s], observations.index(words[0])] = float(words[1])
        else:
            R[actions.index(a), index[s]] = float(words[-1])
    start = np.array(re.search(r"^start:(.*)$", text, re.M).group(1).split(), dtype=float)
    return states, T, O, R, start


@pytest.mark.benchmark_files
def test_rock_sample_4_4_equals_the_zmdp_reference_file(benchmarks_dir: Path) -> None:
    states, T, O, R, start = _parse_zmdp_lines(benchmarks_dir / "valid" / "RockSample_4_4.pomdp")
    m = rock_sample()
    # zmdp names s<x><y><rock bits> and 'st': the same order as ours, renamed
    renamed = tuple("st" if s == "terminal" else "s" + s[1] + s[4] + s[6:].replace("G", "1").replace("B", "0")
                    for s in m.states)
    assert renamed == states
    np.testing.assert_array_equal(m.transition_dense, T)
    np.testing.assert_allclose(m.observation_probs, O, atol=1e-6)  # the file keeps 6 decimals
    np.testing.assert_array_equal(m.rewards, R)
    np.testing.assert_array_equal(m.initial_belief, start)


@pytest.mark.benchmark_files
def test_rock_sample_equals_the_file_read_by_the_cassandra_reader(benchmarks_dir: Path) -> None:
    cassandra = pytest.importorskip("armsearch.pomdp.cassandra")
    f = cassandra.read_pomdp(benchmarks_dir / "valid" / "RockSample_4_4.pomdp")
    m = rock_sample()
    assert f.actions == ROCK_ACTIONS_ZMDP and m.n_states == f.n_states
    np.testing.assert_array_equal(m.transition_dense, f.transition_dense)
    np.testing.assert_allclose(m.observation_probs, f.observation_probs, atol=1e-6)
    np.testing.assert_array_equal(m.rewards, f.rewards)
    np.testing.assert_array_equal(m.initial_belief, f.initial_belief)
    assert m.discount == f.discount


def test_rock_sample_default_positions_are_zmdps() -> None:
    assert ROCK_SAMPLE_4_4_ROCKS == ((3, 1), (2, 1), (1, 3), (1, 0))
    m = rock_sample()
    sample = m.action_index("sample")
    rewarded = {m.states[s][:5] for s in np.flatnonzero(m.rewards[sample] == 10.0)}
    assert rewarded == {"x3_y1", "x2_y1", "x1_y3", "x1_y0"}


# ---------------------------------------------------------------------------------------------- 4x3 grid
def _parse_matrix_file(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A parser of 4x3.95.POMDP's matrix layout only (T: a / O: * blocks, R: * : s : * : * v)."""
    lines = [line.split("#")[0].strip() for line in path.read_text().splitlines()]
    lines = [line for line in lines if line]

    def block(key: str, rows: int) -> np.ndarray:
        i = lines.index(key)
        return np.array([[float(v) for v in lines[i + 1 + r].split()] for r in range(rows)])

    T = np.stack([block(f"T: {a}", 11) for a in "nsew"])
    O = block("O: *", 11)
    R = np.zeros(11)
    for line in lines:
        if line.startswith("R:"):
            fields = [f.strip() for f in line.split(":")]
            R[int(fields[2])] = float(fields[4].split()[-1])
    start = np.array(lines[lines.index("start:") + 1].split(), dtype=float)
    return T, O, R, start


@pytest.mark.benchmark_files
def test_grid_navigation_equals_cassandras_4x3_file(benchmarks_dir: Path) -> None:
    T, O, R, start = _parse_matrix_file(benchmarks_dir / "valid" / "4x3.95.POMDP")
    m = grid_navigation()
    assert m.n_states == 11 and m.actions == ("north", "south", "east", "west")
    # the file rounds 1/9 to 0.111111 (one 0.111112)
    np.testing.assert_allclose(m.transition_dense, T, atol=1e-6)
    np.testing.assert_array_equal(m.observation_probs, np.broadcast_to(O, m.observation_probs.shape))
    np.testing.assert_array_equal(m.rewards, np.broadcast_to(R, m.rewards.shape))
    np.testing.assert_allclose(m.initial_belief, start, atol=1e-6)
    clean = grid_navigation(cassandra_quirk=False)
    differs = np.argwhere(np.abs(clean.transition_dense - T) > 1e-5)
    assert [(clean.actions[a], clean.states[s], clean.states[t]) for a, s, t in differs] == [
        ("east", "r2_c2", "r2_c1"), ("east", "r2_c2", "r2_c2")]


def test_grid_navigation_dynamics() -> None:
    m = grid_navigation(cassandra_quirk=False)
    north = m.transition_dense[m.action_index("north")]
    row = north[m.state_index("r2_c0")]
    assert row[m.state_index("r1_c0")] == pytest.approx(0.8)
    assert row[m.state_index("r2_c1")] == pytest.approx(0.1)
    assert row[m.state_index("r2_c0")] == pytest.approx(0.1)  # the west edge bounces back
    # the obstacle at (1, 1) bounces too
    assert north[m.state_index("r2_c1"), m.state_index("r2_c1")] == pytest.approx(0.8)
    for exit_state in ("r0_c3", "r1_c3"):
        for a in range(m.n_actions):
            np.testing.assert_allclose(m.transition_dense[a, m.state_index(exit_state)], m.initial_belief)
    assert m.rewards[0, m.state_index("r0_c3")] == 1.0 and m.rewards[0, m.state_index("r1_c3")] == -1.0
    readings = {s: m.observations[int(np.argmax(m.observation_probs[0, i]))] for i, s in enumerate(m.states)}
    assert readings["r0_c0"] == "left" and readings["r1_c0"] == "both" and readings["r1_c2"] == "left"
    assert readings["r2_c3"] == "right" and readings["r0_c1"] == "neither"
    assert readings["r0_c3"] == "good" and readings["r1_c3"] == "bad"


@settings(max_examples=30, deadline=None)
@given(rows=st.integers(2, 5), cols=st.integers(2, 5), noise=st.sampled_from([0.0, 0.1, 0.3]),
       accuracy=st.sampled_from([0.6, 0.8, 1.0]), seed=st.integers(0, 1000))
def test_grid_navigation_invariants(rows: int, cols: int, noise: float, accuracy: float, seed: int) -> None:
    rng = np.random.default_rng(seed)
    cells = [(r, c) for r in range(rows) for c in range(cols)]
    picks = rng.choice(len(cells), size=3, replace=False)
    obstacle, good, bad = (cells[i] for i in picks)
    m = grid_navigation(rows, cols, obstacles=[obstacle], exits={good: 1.0, bad: -1.0}, move_accuracy=accuracy,
                        observation_noise=noise)  # the constructor validates every row
    assert m.n_states == rows * cols - 1
    exit_index = [m.state_index(f"r{r}_c{c}") for r, c in (good, bad)]
    assert np.all(m.initial_belief[exit_index] == 0)
    wall_rows = np.setdiff1d(np.arange(m.n_states), exit_index)
    np.testing.assert_allclose(m.observation_probs[:, wall_rows, :4].max(axis=2), 1 - noise)
    # a move never jumps further than one cell
    for a in range(m.n_actions):
        for s in wall_rows:
            r, c = (int(v) for v in re.findall(r"\d+", m.states[s]))
            for t in np.flatnonzero(m.transition_dense[a, s]):
                r2, c2 = (int(v) for v in re.findall(r"\d+", m.states[t]))
                assert abs(r2 - r) + abs(c2 - c) <= 1


def test_grid_navigation_rejects_bad_layouts() -> None:
    with pytest.raises(ModelError, match="outside"):
        grid_navigation(2, 2, obstacles=[(3, 3)])
    with pytest.raises(ModelError, match="both obstacle and exit"):
        grid_navigation(obstacles=[(0, 3)])
    with pytest.raises(ModelError, match="default 3 x 4 layout"):
        grid_navigation(4, 4, cassandra_quirk=True)
    with pytest.raises(ModelError, match="move_accuracy"):
        grid_navigation(move_accuracy=1.5)


# ---------------------------------------------------------------------------------------------- larger RockSamples
@pytest.mark.parametrize(("n", "k", "name"), [(5, 5, "RockSample_5_5_seed0"), (7, 8, "RockSample_7_8")])
def test_larger_rock_samples_build_sparse_and_deterministic(n: int, k: int, name: str) -> None:
    m = rock_sample(n, k)
    assert (m.n_states, m.n_actions, m.n_observations) == (n * n * 2**k + 1, 4 + k + 1, 2)
    assert m.name == name
    assert all(t.nnz == m.n_states for t in m.transitions)  # one successor per state and action
    assert m.initial_belief.sum() == pytest.approx(1.0) and np.count_nonzero(m.initial_belief) == 2**k


def test_rock_sample_7_8_has_12545_states_and_the_standard_layout() -> None:
    m = rock_sample(7, 8)
    assert m.n_states == 12_545
    sample = m.action_index("sample")
    rewarded = {m.states[s][:5] for s in np.flatnonzero(m.rewards[sample] == 10.0)}
    assert rewarded == {f"x{x}_y{y}" for x, y in ROCK_SAMPLE_7_8_ROCKS}
    assert {m.states[s][:5] for s in np.flatnonzero(m.initial_belief)} == {"x0_y3"}


# ---------------------------------------------------------------------------------------------- Tag
def _tag_state(robot: tuple[int, int], opponent: tuple[int, int] | None) -> str:
    r = TAG_CELLS.index(robot)
    return f"r{r}_tagged" if opponent is None else f"r{r}_o{TAG_CELLS.index(opponent)}"


def _tag_row(m, state: str, action: str) -> dict[str, float]:
    row = m.transitions[m.action_index(action)][[m.state_index(state)]].toarray().ravel()
    return {m.states[t]: float(row[t]) for t in np.flatnonzero(row)}


def test_tag_has_pineaus_sizes() -> None:
    m = tag()
    assert len(TAG_CELLS) == 29 and len(set(TAG_CELLS)) == 29
    assert (m.n_states, m.n_actions, m.n_observations) == (870, 5, 30)
    assert m.actions == ("north", "south", "east", "west", "tag")
    assert m.observations[-1] == "seen" and m.discount == 0.95
    assert np.count_nonzero(m.initial_belief) == 29 * 29
    np.testing.assert_allclose(m.initial_belief[m.initial_belief > 0], 1 / 841)
    assert m.terminal is not None and int(m.terminal.sum()) == 29


def test_tag_opponent_runs_away_and_walls_keep_it() -> None:
    m = tag()
    # robot at (0, 0), opponent in the east corner (9, 0): east is a wall, south the edge, north is open
    assert _tag_row(m, _tag_state((0, 0), (9, 0)), "north") == pytest.approx(
        {_tag_state((0, 1), (9, 0)): 0.8, _tag_state((0, 1), (9, 1)): 0.2})
    # robot below the opponent at (6, 3): north 0.2 + 0.2 (same column: east and west share the x half)
    row = _tag_row(m, _tag_state((6, 1), (6, 3)), "east")
    assert row == pytest.approx({_tag_state((7, 1), (6, 4)): 0.4, _tag_state((7, 1), (5, 3)): 0.2,
                                 _tag_state((7, 1), (7, 3)): 0.2, _tag_state((7, 1), (6, 3)): 0.2})


def test_tag_rewards_and_the_tagged_states() -> None:
    m = tag()
    here, apart = _tag_state((6, 2), (6, 2)), _tag_state((6, 2), (7, 2))
    assert _tag_row(m, here, "tag") == {_tag_state((6, 2), None): 1.0}
    assert m.rewards[m.action_index("tag"), m.state_index(here)] == 10.0
    assert m.rewards[m.action_index("tag"), m.state_index(apart)] == -10.0
    assert m.rewards[m.action_index("west"), m.state_index(apart)] == -1.0
    tagged = _tag_state((3, 1), None)
    for action in m.actions:
        assert _tag_row(m, tagged, action) == {tagged: 1.0}
        assert m.rewards[m.action_index(action), m.state_index(tagged)] == 0.0
    o = m.observation_probs[0]
    assert o[m.state_index(here), m.observation_index("seen")] == 1.0
    assert o[m.state_index(apart), m.observation_index(f"at{TAG_CELLS.index((6, 2))}")] == 1.0


@settings(max_examples=40, deadline=None)
@given(robot=st.integers(0, 28), opponent=st.integers(0, 28), action=st.integers(0, 4),
       move_away=st.sampled_from([0.0, 0.5, 0.8, 1.0]))
def test_tag_opponent_never_comes_closer(robot: int, opponent: int, action: int, move_away: float) -> None:
    m = tag(move_away=move_away)
    state = f"r{robot}_o{opponent}"
    row = _tag_row(m, state, m.actions[action])
    assert sum(row.values()) == pytest.approx(1.0)
    if action == 4 and robot == opponent:
        return
    (rx, ry), (ox, oy) = TAG_CELLS[robot], TAG_CELLS[opponent]
    stay = 0.0
    for name, p in row.items():
        o2 = int(name.split("_o")[1])
        nx, ny = TAG_CELLS[o2]
        assert abs(nx - ox) + abs(ny - oy) <= 1
        assert abs(nx - rx) >= abs(ox - rx) and abs(ny - ry) >= abs(oy - ry)
        stay += p if o2 == opponent else 0.0
    assert stay >= 1.0 - move_away - 1e-12


# ---------------------------------------------------------------------------------------------- maze
def test_maze_default_has_2048_states() -> None:
    m = maze_navigation()
    assert (m.n_states, m.n_actions, m.n_observations) == (2048, 4, 16)
    assert m.actions == ("north", "east", "south", "west") and m.observations[0] == "w0000"
    assert m.name == "maze_48x48" and m.terminal is not None and int(m.terminal.sum()) == 2
    assert "r1_c1" not in m.states and "r47_c47" in m.states
    np.testing.assert_allclose(m.initial_belief[~m.terminal], 1 / 2046)


def test_maze_rewards_are_paid_on_entering_the_goal_or_the_trap() -> None:
    m = maze_navigation()
    east = m.action_index("east")
    # west of the goal (47, 47): east enters it with 0.8; north is a pillar (46, 46) and south the edge
    assert m.rewards[east, m.state_index("r47_c46")] == pytest.approx(0.8)
    # below the trap (0, 47): north enters it with 0.8
    assert m.rewards[m.action_index("north"), m.state_index("r1_c47")] == pytest.approx(-0.8)
    for exit_state in ("r47_c47", "r0_c47"):
        s = m.state_index(exit_state)
        assert all(t[[s]].toarray().ravel()[s] == 1.0 for t in m.transitions)
        assert np.all(m.rewards[:, s] == 0.0)
    assert np.count_nonzero(m.rewards) == 12  # each corner exit: two neighbours, three moves that can slip in


def test_maze_default_text_writes_one_reward_line_per_way_into_an_exit() -> None:
    text = Maze().pomdp_text()
    assert text.count("\nR: ") == 12 and "R: east : r47_c46 : r47_c47 : * 1.0" in text
    assert "R: north : r1_c47 : r0_c47 : * -1.0" in text


def test_maze_observations_read_the_walls() -> None:
    m = Maze(6, 6, wall_noise=0.0).model()
    o = m.observation_probs[0]
    assert m.observations[int(np.argmax(o[m.state_index("r0_c0")]))] == "w1001"  # north and west edges
    assert m.observations[int(np.argmax(o[m.state_index("r0_c1")]))] == "w1010"  # north edge, pillar below
    noisy = Maze(6, 6, wall_noise=0.1).model().observation_probs[0, m.state_index("r0_c0")]
    assert noisy[m.observation_index("w1001")] == pytest.approx(0.9**4)
    assert noisy[m.observation_index("w0110")] == pytest.approx(0.1**4)


def test_maze_text_has_end_state_rewards_that_read_back_as_the_model() -> None:
    maze = Maze(6, 6, step_reward=-0.04)
    text = maze.pomdp_text()
    assert "R: east : r5_c4 : r5_c5 : * 0.96" in text
    f, m = parse_pomdp(text), maze.model()
    assert f.outcome_rewards is not None  # the reader saw rewards that depend on s'
    np.testing.assert_allclose(f.rewards, m.rewards, atol=1e-12)
    np.testing.assert_array_equal(f.transition_dense, m.transition_dense)
    np.testing.assert_array_equal(f.observation_probs, m.observation_probs)
    np.testing.assert_array_equal(f.initial_belief, m.initial_belief)


@settings(max_examples=15, deadline=None)
@given(rows=st.integers(2, 7), cols=st.integers(2, 7), spacing=st.sampled_from([0, 2, 3]),
       accuracy=st.sampled_from([0.6, 0.8, 1.0]), noise=st.sampled_from([0.0, 0.2]),
       step=st.sampled_from([0.0, -0.1]))
def test_maze_invariants(rows: int, cols: int, spacing: int, accuracy: float, noise: float, step: float) -> None:
    try:
        maze = Maze(rows, cols, pillar_spacing=spacing, move_accuracy=accuracy, wall_noise=noise, step_reward=step)
    except ModelError as error:  # a pillar on a default exit corner
        assert "not a free cell" in str(error)
        return
    m = maze.model()  # validates every row
    moving = ~m.terminal
    entering = maze.end_state_rewards()
    for a, t in enumerate(m.transitions):
        np.testing.assert_allclose(m.rewards[a, moving], (t @ entering)[moving] + step)
    f = parse_pomdp(maze.pomdp_text())
    np.testing.assert_allclose(f.rewards, m.rewards, atol=1e-12)


def test_maze_rejects_bad_layouts() -> None:
    with pytest.raises(ModelError, match="not a free cell"):
        Maze(6, 6, goal=(1, 1))
    with pytest.raises(ModelError, match="share the cell"):
        Maze(6, 6, goal=(0, 0), trap=(0, 0))
    with pytest.raises(ModelError, match="wall_noise"):
        Maze(wall_noise=2.0)


# ---------------------------------------------------------------------------------------------- all generators
@pytest.mark.parametrize("build", [lambda: rock_sample(5, 5), lambda: rock_sample(7, 8), tag, maze_navigation,
                                   lambda: Maze(7, 9, step_reward=-0.1).model()],
                         ids=["RockSample_5_5", "RockSample_7_8", "tag", "maze_48x48", "maze_7x9"])
def test_generated_rows_sum_to_one(build) -> None:
    m = build()
    for t in m.transitions:
        np.testing.assert_allclose(t.sum(axis=1), 1.0, atol=1e-12)
        assert t.data.min() > 0.0
    np.testing.assert_allclose(m.observation_probs.sum(axis=2), 1.0, atol=1e-12)
    assert m.initial_belief.sum() == pytest.approx(1.0, abs=1e-12) and m.initial_belief.min() >= 0.0
