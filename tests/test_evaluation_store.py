"""The SQLite results store: round trips, append-only behaviour, chunks as transactions."""

from __future__ import annotations

import math
import sqlite3
import tempfile
from dataclasses import replace
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from armsearch.evaluation.metrics import EpisodeRecord, summarize
from armsearch.evaluation.store import ResultStore, StoreError

text = st.text(st.characters(blacklist_categories=("Cs",)), min_size=1, max_size=12)
finite = st.floats(0.0, 1e9, allow_nan=False, allow_infinity=False)


@st.composite
def records(draw: st.DrawFn) -> list[EpisodeRecord]:
    planners = draw(st.lists(text, min_size=1, max_size=3, unique=True))
    episodes = draw(st.lists(st.integers(0, 10_000), min_size=1, max_size=6, unique=True))
    out = []
    for planner in planners:
        for episode in episodes:
            out.append(EpisodeRecord(
                planner=planner, episode=episode, truth=draw(st.integers(0, 10**6)), truth_name=draw(text),
                declared=draw(text), declared_probability=draw(st.floats(0.0, 1.0)),
                correct=draw(st.booleans()), stopped_by=draw(st.sampled_from(["rule", "planner", "budget"])),
                snapshots=draw(st.integers(0, 500)), travel_m=draw(finite),
                decision_ms=tuple(draw(st.lists(finite, max_size=5))), seconds=draw(finite),
                luck=draw(st.just(()) | st.tuples(*[st.floats(-1e6, 1e6)] * 3))))
    return out


def _key(r: EpisodeRecord) -> tuple[str, int]:
    return r.planner, r.episode


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(first=records(), second=records(), seed=st.integers(0, 2**63 - 1),
       bound=st.none() | st.floats(0.0, 100.0) | st.just(math.inf))
def test_round_trip_and_append(first: list[EpisodeRecord], second: list[EpisodeRecord], seed: int,
                               bound: float | None) -> None:
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "results.sqlite"
        planners = [{"name": name, "kind": "factory", "options": {"x": 1}} for name in dict.fromkeys(
            r.planner for r in first)]
        with ResultStore(path) as store:
            run_a = store.begin_run(scenario_name="s", scenario_toml="name = 's'\n", seed=seed, episodes=7,
                                    planners=planners, lower_bound=bound, bound_confidence=0.95,
                                    max_snapshots=12)
            store.add_episodes(run_a, first)
        with ResultStore(path) as store:  # a later session appends to the same file
            run_b = store.begin_run(scenario_name="t", scenario_toml="", seed=0, episodes=1, planners=[],
                                    lower_bound=None)
            store.add_episodes(run_b, second)
            runs = store.runs()
            assert [r.run_id for r in runs] == [run_a, run_b]
            info = store.run(run_a)
            assert (info.scenario_name, info.seed, info.episodes, info.planners) == ("s", seed, 7, planners)
            assert info.lower_bound == bound
            assert (info.bound_confidence, info.max_snapshots) == (0.95, 12)
            assert (runs[1].bound_confidence, runs[1].max_snapshots) == (None, None)
            assert info.stored == len(first)
            assert sorted(store.episodes(run_a), key=_key) == sorted(first, key=_key)
            assert sorted(store.episodes(run_b), key=_key) == sorted(second, key=_key)
            one = first[0].planner
            assert sorted(store.episodes(run_a, one), key=_key) == sorted(
                [r for r in first if r.planner == one], key=_key)


def _records(planner: str, episodes: range, snapshots: int = 3) -> list[EpisodeRecord]:
    return [EpisodeRecord(planner, e, 1, "r0c1o0", "r0c1", 0.97, e % 3 != 0, "rule", snapshots + e, 0.1 * e,
                          (0.5, 0.25 * e), 0.002, robot_seconds=2.0 + e) for e in episodes]


def test_episode_rows_hold_the_requested_columns(tmp_path: Path) -> None:
    path = tmp_path / "r.sqlite"
    with ResultStore(path) as store:
        run = store.begin_run(scenario_name="seed-box", scenario_toml="x", seed=3, episodes=2,
                              planners=[{"name": "a"}], lower_bound=4.5)
        store.add_episodes(run, [EpisodeRecord("a", 0, 5, "r0c1o0", "absent", 0.6, False, "budget", 40, 1.5,
                                               (1.0, 3.0, 2.0), 0.1)])
    db = sqlite3.connect(path)
    row = db.execute("SELECT truth, declared, correct, wrong, snapshots, travel_m, hit_budget, stopped_by, "
                     "decisions, decision_ms_median, decision_ms_p95 FROM episodes").fetchone()
    assert row == (5, "absent", 0, 0, 40, 1.5, 1, "budget", 3, 2.0, pytest.approx(2.9))
    assert db.execute("SELECT scenario_name, seed, episodes, lower_bound FROM runs").fetchone() == (
        "seed-box", 3, 2, 4.5)
    db.close()


def test_no_decisions_store_null_statistics(tmp_path: Path) -> None:
    with ResultStore(tmp_path / "r.sqlite") as store:
        run = store.begin_run(scenario_name="s", scenario_toml="", seed=0, episodes=1,
                              planners=[{"name": "a"}], lower_bound=None)
        empty = EpisodeRecord("a", 0, 0, "h", "absent", 1.0, True, "budget", 0, 0.0, (), 0.0)
        store.add_episodes(run, [empty])
        (back,) = store.episodes(run)
        assert back.decision_ms == () and math.isnan(back.decision_ms_median)


def test_summaries_read_back_match_the_records(tmp_path: Path) -> None:
    rows = _records("a", range(10)) + _records("b", range(10), snapshots=5)
    with ResultStore(tmp_path / "r.sqlite") as store:
        run = store.begin_run(scenario_name="s", scenario_toml="", seed=0, episodes=10,
                              planners=[{"name": "b"}, {"name": "a"}], lower_bound=1.0)
        store.add_episodes(run, rows)
        assert store.run(run).complete
        summaries = store.summaries(run, reference="b")
        assert [s.planner for s in summaries] == ["b", "a"]  # the run's planner order
        assert summaries == summarize(store.episodes(run), reference="b")
        assert summaries[1].versus["snapshots"].mean == pytest.approx(-2.0)


def test_a_failed_chunk_writes_nothing_and_earlier_chunks_stay(tmp_path: Path) -> None:
    path = tmp_path / "r.sqlite"
    with ResultStore(path) as store:
        run = store.begin_run(scenario_name="s", scenario_toml="", seed=0, episodes=6,
                              planners=[{"name": "a"}], lower_bound=None)
        store.add_episodes(run, _records("a", range(3)))
        with pytest.raises(StoreError, match="already stored"):
            # episode 2 is already there: the whole chunk is refused, episodes 3 and 4 included
            store.add_episodes(run, _records("a", range(3, 5)) + _records("a", range(2, 3)))
        with pytest.raises(StoreError, match="does not exist"):
            store.add_episodes(run + 1, _records("a", range(1)))
    with ResultStore(path) as store:
        info = store.run(run)
        assert info.stored == 3 and not info.complete
        assert [r.episode for r in store.episodes(run)] == [0, 1, 2]


def test_a_version_1_file_gets_the_luck_column_and_keeps_its_rows(tmp_path: Path) -> None:
    path = tmp_path / "old.sqlite"
    with ResultStore(path) as store:
        run = store.begin_run(scenario_name="s", scenario_toml="", seed=1, episodes=2, planners=[{"name": "a"}],
                              lower_bound=2.0)
        store.add_episodes(run, _records("a", [3, 4]))
    db = sqlite3.connect(path)  # make it the file an older armsearch wrote: no luck column, version 1
    for column in ("luck", "robot_seconds", "localize_seconds", "gone", "intercepted", "success_probability",
                   "success"):
        db.execute(f"ALTER TABLE episodes DROP COLUMN {column}")
    db.execute("PRAGMA user_version = 1")
    db.commit()
    db.close()
    with ResultStore(path) as store:
        old = store.episodes(run)
        assert [r.snapshots for r in old] == [6, 7] and all(r.luck == () for r in old)
        later = store.begin_run(scenario_name="s", scenario_toml="", seed=2, episodes=1, planners=[{"name": "a"}],
                                lower_bound=None)
        store.add_episodes(later, [replace(_records("a", [7])[0], luck=(0.5, -1.0, 2.0))])
    with ResultStore(path) as store:
        assert store.episodes(later)[0].luck == (0.5, -1.0, 2.0)
        assert [r.snapshots for r in store.episodes(run)] == [6, 7]


def test_a_version_2_file_gets_the_robot_clock_columns_and_keeps_its_rows(tmp_path: Path) -> None:
    path = tmp_path / "v2.sqlite"
    with ResultStore(path) as store:
        run = store.begin_run(scenario_name="s", scenario_toml="", seed=1, episodes=2, planners=[{"name": "a"}],
                              lower_bound=2.0)
        store.add_episodes(run, [replace(r, luck=(1.0, 2.0, 3.0)) for r in _records("a", [3, 4])])
    db = sqlite3.connect(path)  # the file armsearch wrote before the robot clock: version 2
    for column in ("robot_seconds", "localize_seconds", "gone", "intercepted", "success_probability", "success"):
        db.execute(f"ALTER TABLE episodes DROP COLUMN {column}")
    db.execute("PRAGMA user_version = 2")
    db.commit()
    db.close()
    with ResultStore(path) as store:
        old = store.episodes(run)
        assert [r.luck for r in old] == [(1.0, 2.0, 3.0)] * 2
        assert all(math.isnan(r.robot_seconds) and r.intercepted is None and r.success_probability is None
                   for r in old)
        assert [r.success_estimate for r in old] == [0.97, 0.97]  # the declaration's probability stands in
        later = store.begin_run(scenario_name="s", scenario_toml="", seed=2, episodes=1, planners=[{"name": "a"}],
                                lower_bound=None)
        store.add_episodes(later, [replace(_records("a", [7])[0], gone=True, intercepted=False,
                                           success_probability=0.25, localize_seconds=4.0, succeeded=False)])
    with ResultStore(path) as store:
        (record,) = store.episodes(later)
        assert (record.gone, record.intercepted, record.success_probability, record.robot_seconds,
                record.localize_seconds, record.success, record.correct) == (True, False, 0.25, 9.0, 4.0, False, True)
        assert all(r.success == r.correct for r in store.episodes(run))  # no success column: as before
        assert sqlite3.connect(path).execute("PRAGMA user_version").fetchone()[0] == 3


def test_foreign_files_are_refused(tmp_path: Path) -> None:
    other = tmp_path / "other.sqlite"
    db = sqlite3.connect(other)
    db.execute("CREATE TABLE things (x)")
    db.commit()
    db.close()
    with pytest.raises(StoreError, match="not an armsearch results store"):
        ResultStore(other)
    garbage = tmp_path / "garbage.sqlite"
    garbage.write_bytes(b"this is not a database at all, not even close" * 20)
    with pytest.raises(StoreError, match="not an SQLite results file"):
        ResultStore(garbage)
    with ResultStore(tmp_path / "fresh.sqlite") as store, pytest.raises(StoreError, match="no run 3"):
        store.run(3)
