"""Rewards R(s, a, s', z) in .pomdp files: the sparse accumulation of R(s, a) against a dense reference."""

from __future__ import annotations

import tracemalloc
import warnings
from pathlib import Path
from unittest.mock import patch

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from armsearch.pomdp import cassandra
from armsearch.pomdp.cassandra import FormatWarning, format_pomdp, parse_pomdp, read_pomdp
from armsearch.pomdp.errors import FormatError
from armsearch.pomdp.model import TabularPOMDP

BENCHMARKS = Path(__file__).resolve().parents[1].parent / "shared" / "benchmarks" / "pomdp"
MISSING = f"../shared/benchmarks not present: {BENCHMARKS} (the classic .pomdp files) is absent"
ONLY_EXPECTED = "keeps only the expected reward"

#: One R: entry: (form, a, s, s', z, value), None for '*'. Forms: "single" ('R: a : s : s2 : z v'),
#: "row" ('R: a : s : s2' and a row over z; z is None) and "matrix" ('R: a : s' and an S' x Z matrix).
Entry = tuple[str, int | None, int | None, int | None, int | None, float | np.ndarray]


def _ref(x: int | None) -> str:
    return "*" if x is None else str(x)


def render(entry: Entry) -> str:
    """The entry as .pomdp text."""
    form, a, s, t, z, value = entry
    if form == "single":
        return f"R: {_ref(a)} : {_ref(s)} : {_ref(t)} : {_ref(z)} {value!r}"
    rows = np.atleast_2d(np.asarray(value, dtype=float))
    numbers = "\n".join(" ".join(repr(float(v)) for v in row) for row in rows)
    head = f"R: {_ref(a)} : {_ref(s)} : {_ref(t)}" if form == "row" else f"R: {_ref(a)} : {_ref(s)}"
    return f"{head}\n{numbers}"


def reference_slab(entries: list[Entry], a: int, s: int, n_s: int, n_z: int) -> np.ndarray:
    """Dense reference R(s, a, ., .) (S', Z): every entry covering (a, s) written in file order."""
    slab = np.zeros((n_s, n_z))
    for _, ea, es, t, z, value in entries:
        if ea in (None, a) and es in (None, s):
            slab[slice(None) if t is None else t, slice(None) if z is None else z] = value
    return slab


def reference_table(entries: list[Entry], n_a: int, n_s: int, n_z: int) -> np.ndarray:
    """Dense reference R(s, a, s', z) as an (A, S, S, Z) array."""
    return np.array([[reference_slab(entries, a, s, n_s, n_z) for s in range(n_s)] for a in range(n_a)])


def expected_at(model: TabularPOMDP, entries: list[Entry], a: int, s: int) -> float:
    """Reference R(s, a) = sum_{s', z} T(s'|s,a) O(z|s',a) R(s, a, s', z) for one (a, s)."""
    slab = reference_slab(entries, a, s, model.n_states, model.n_observations)
    row = model.transitions[a][[s]].toarray()[0]
    return float(row @ np.sum(model.observation_probs[a] * slab, axis=1))


def parse_sparse(text: str, chunk: int = cassandra.REWARD_CHUNK_OUTCOMES) -> tuple[TabularPOMDP, list[str]]:
    """Parse with the dense table switched off (and outcomes resolved ``chunk`` at a time); the warnings."""
    with (patch.object(cassandra, "MAX_OUTCOME_REWARD_ENTRIES", 0),
          patch.object(cassandra, "REWARD_CHUNK_OUTCOMES", chunk), warnings.catch_warnings(record=True) as caught):
        warnings.simplefilter("always")
        model = parse_pomdp(text, "random.pomdp")
    return model, [str(w.message) for w in caught if issubclass(w.category, FormatWarning)]


# ---------------------------------------------------------------------- small random files

def _selector(n: int) -> st.SearchStrategy[int | None]:
    return st.none() | st.integers(0, n - 1)


def _entries(n_a: int, n_s: int, n_z: int) -> st.SearchStrategy[Entry]:
    value = st.integers(-4, 4).map(float)
    single = st.tuples(st.just("single"), _selector(n_a), _selector(n_s), _selector(n_s), _selector(n_z), value)
    row = st.tuples(st.just("row"), _selector(n_a), _selector(n_s), _selector(n_s), st.none(),
                    st.lists(value, min_size=n_z, max_size=n_z).map(np.array))
    matrix = st.tuples(st.just("matrix"), _selector(n_a), _selector(n_s), st.none(), st.none(),
                       st.lists(value, min_size=n_s * n_z, max_size=n_s * n_z).map(
                           lambda v: np.array(v).reshape(n_s, n_z)))
    return st.one_of(single, row, matrix)


def _rows(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Random probability rows with zeros (each row keeps a positive entry)."""
    weights = rng.integers(0, 3, shape).astype(float)
    weights[..., 0] += weights.sum(axis=-1) == 0
    return weights / weights.sum(axis=-1, keepdims=True)


@st.composite
def reward_files(draw: st.DrawFn) -> tuple[str, list[Entry], bool]:
    """(text, R: entries, values: cost) of a small file whose R: entries mix all three forms."""
    n_s, n_a, n_z = draw(st.integers(1, 4)), draw(st.integers(1, 3)), draw(st.integers(1, 3))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    entries = draw(st.lists(_entries(n_a, n_s, n_z), min_size=1, max_size=8))
    cost = draw(st.booleans())
    lines = ["discount: 0.9", f"values: {'cost' if cost else 'reward'}", f"states: {n_s}", f"actions: {n_a}",
             f"observations: {n_z}"]
    for kind, probs in (("T", _rows(rng, (n_a, n_s, n_s))), ("O", _rows(rng, (n_a, n_s, n_z)))):
        lines += [f"{kind}: {a} : {s} " + " ".join(repr(float(p)) for p in probs[a, s])
                  for a in range(n_a) for s in range(n_s)]
    lines += [render(e) for e in entries]
    return "\n".join(lines) + "\n", entries, cost


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(reward_files(), st.sampled_from([1, 8, 1 << 20]))
def test_sparse_rewards_match_the_dense_table(case: tuple[str, list[Entry], bool], chunk: int) -> None:
    text, entries, cost = case
    with warnings.catch_warnings():
        warnings.simplefilter("error", FormatWarning)
        dense = parse_pomdp(text, "random.pomdp")
    n_a, n_s, n_z = dense.observation_probs.shape
    table = (-1.0 if cost else 1.0) * reference_table(entries, n_a, n_s, n_z) + 0.0
    t, o = dense.transition_dense, dense.observation_probs
    possible = (t[:, :, :, None] * o[:, None, :, :]) > 0
    expected = np.einsum("ast,atz,astz->as", t, o, table)
    high = np.where(possible, table, -np.inf).max(axis=(2, 3))
    depends = bool(np.any(high != np.where(possible, table, np.inf).min(axis=(2, 3))))
    np.testing.assert_allclose(dense.rewards, expected, rtol=1e-12, atol=1e-12)
    if depends:
        assert dense.outcome_rewards is not None
        np.testing.assert_array_equal(np.where(possible, dense.outcome_rewards, 0), np.where(possible, table, 0))
    else:
        assert dense.outcome_rewards is None
        np.testing.assert_array_equal(dense.rewards, high)
    sparse, notes = parse_sparse(text, chunk)
    assert sparse.outcome_rewards is None
    np.testing.assert_allclose(sparse.rewards, dense.rewards, rtol=1e-12, atol=1e-12)
    assert any(ONLY_EXPECTED in n for n in notes) == depends
    if not depends:
        np.testing.assert_array_equal(sparse.rewards, dense.rewards)


def test_a_model_that_keeps_only_r_s_a_round_trips() -> None:
    text = "\n".join(["discount: 0.9", "values: reward", "states: 3", "actions: 2", "observations: 2",
                      "T: * uniform", "O: * uniform", "R: * : * : * : * -1", "R: 1 : * : 2 : * 6",
                      "R: 0 : 1 : 0\n4 8"]) + "\n"
    model, notes = parse_sparse(text)
    assert model.outcome_rewards is None and any(ONLY_EXPECTED in n for n in notes)
    np.testing.assert_allclose(model.rewards, [[-1, (4 + 8) / 6 - 2 / 3, -1], [4 / 3] * 3])
    again = parse_pomdp(format_pomdp(model))
    np.testing.assert_array_equal(again.rewards, model.rewards)


# ---------------------------------------------------------------------- a file with thousands of states

ACTIONS = ("stay", "step", "jump")


def ring_file(n_states: int) -> tuple[str, list[Entry]]:
    """A ring of ``n_states`` states, 3 actions, 4 observations, end-state and observation dependent R:.

    stay keeps the state, step moves to s+1 (0.8) or stays (0.2), jump moves to s+7 or s+1 (0.5 each);
    the observation is s' mod 4 with probability 0.7, each other one 0.1. Returns (text, R: entries).
    """
    n = n_states
    entries: list[Entry] = [
        ("single", None, None, None, None, -1.0),
        ("single", 1, None, 100, None, 10.0),             # step into state 100
        ("single", 2, None, None, 2, 3.0),                # jump observing 2
        ("single", 2, 5, 12, 2, -4.0),                    # one outcome overwritten
        ("row", 1, 99, 100, None, np.array([1.0, 2.0, 3.0, 4.0])),
        ("matrix", 0, 42, None, None, np.add.outer(np.arange(n) % 3, np.arange(4)).astype(float)),
        ("single", 1, None, 0, None, 6.0),                # a later wildcard: step into state 0
        ("row", None, 7, None, None, np.array([5.0, 6.0, 7.0, 8.0])),
    ]
    lines = [f"discount: 0.95\nvalues: reward\nstates: {n}\nactions: {' '.join(ACTIONS)}\nobservations: 4",
             "T: stay identity"]
    for s in range(n):
        lines += [f"T: step : {s} : {(s + 1) % n} 0.8", f"T: step : {s} : {s} 0.2",
                  f"T: jump : {s} : {(s + 7) % n} 0.5", f"T: jump : {s} : {(s + 1) % n} 0.5"]
        lines.append(f"O: * : {s} " + " ".join("0.7" if z == s % 4 else "0.1" for z in range(4)))
    lines += [render(e) for e in entries]
    return "\n".join(lines) + "\n", entries


def test_a_few_thousand_states_load_within_a_memory_budget(tmp_path: Path) -> None:
    n_s = 2700
    text, entries = ring_file(n_s)
    path = tmp_path / "ring.pomdp"
    path.write_text(text, encoding="utf-8")
    dense_bytes = len(ACTIONS) * n_s * n_s * 4 * 8
    tracemalloc.start()
    try:
        with pytest.warns(FormatWarning, match=ONLY_EXPECTED):
            model = read_pomdp(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < dense_bytes / 10, f"reading took {peak} bytes at peak; a dense R(s,a,s',z) is {dense_bytes}"
    assert model.outcome_rewards is None
    assert model.transitions[1][[n_s - 1]].toarray()[0, [0, n_s - 1]].tolist() == [0.8, 0.2]
    for s in (0, 5, 7, 42, 99, 100, 1000, n_s - 1):
        for a in range(len(ACTIONS)):
            assert model.rewards[a, s] == pytest.approx(expected_at(model, entries, a, s), rel=1e-12, abs=1e-12)
    assert model.rewards[1, 99] == pytest.approx(0.8 * (0.7 * 1 + 0.1 * (2 + 3 + 4)) + 0.2 * -1)
    assert model.rewards[0, 1000] == pytest.approx(-1.0)


def test_a_bad_reward_row_in_a_large_file_names_its_line() -> None:
    text, _ = ring_file(2700)
    line = text.count("\n") + 1
    with pytest.raises(FormatError, match=r"'R: step : 3 : 4' needs 4 numbers") as caught:
        parse_pomdp(text + "R: step : 3 : 4\n1 2 3\n", "ring.pomdp")
    assert caught.value.line == line


# ---------------------------------------------------------------------- the classic files

def valid_files() -> list:
    folder = BENCHMARKS / "valid"
    if not folder.is_dir():
        return [pytest.param(None, marks=pytest.mark.skip(reason=MISSING), id="valid-absent")]
    return [pytest.param(path, id=path.name) for path in sorted(folder.iterdir())]


@pytest.mark.parametrize("path", valid_files())
def test_classic_files_give_the_same_r_s_a_without_the_dense_table(path: Path) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FormatWarning)
        dense = read_pomdp(path)
    sparse, _ = parse_sparse(path.read_text(encoding="utf-8"))
    assert sparse.outcome_rewards is None
    np.testing.assert_allclose(sparse.rewards, dense.rewards, rtol=1e-12, atol=1e-12)
