"""Evaluation results in an SQLite file (stdlib ``sqlite3``): append-only, one transaction per chunk.

Tables::

    runs(run_id, created, scenario_name, scenario_toml, seed, episodes, planners, lower_bound,
         bound_confidence, max_snapshots)
    episodes(run_id, planner, episode, truth, truth_name, declared, declared_probability, correct, wrong,
             snapshots, travel_m, hit_budget, stopped_by, decisions, decision_ms_median, decision_ms_p95,
             decision_ms, seconds, luck, robot_seconds, localize_seconds, gone, intercepted,
             success_probability, success)

``planners`` is the JSON list of the planner specs' descriptions; ``decision_ms`` is the JSON list
of every decision's time (the per-episode median and p95 are kept alongside for SQL queries; the
per-planner pooled statistics need the full lists). ``bound_confidence`` is the success probability
the lower bound was computed at; ``max_snapshots`` the budget override (NULL: the scenario's).
``luck`` is the JSON list of the episode's control-variate sums (NULL: not recorded). The robot
clock (``robot_seconds``, ``localize_seconds``), ``gone``, ``intercepted`` (NULL: no push),
``success_probability`` and ``success`` (NULL: read as ``correct``) came with schema 3. A file of an
older schema (1: before ``luck``; 2: before the robot clock) gets the missing columns when opened; its
old rows keep NULL there.
``wrong`` and ``hit_budget`` follow :mod:`armsearch.evaluation.metrics`. A later run adds rows and
never touches earlier ones; rows of an interrupted run stay (its ``runs.episodes`` is what was
asked, :attr:`RunInfo.stored` what arrived).
"""

from __future__ import annotations

import json
import math
import sqlite3
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

from armsearch.evaluation.metrics import CONFIDENCE, EpisodeRecord, PlannerMetrics, summarize
from armsearch.pomdp.errors import ArmsearchError

if TYPE_CHECKING:
    from armsearch.evaluation.results import EvaluationResult

SCHEMA_VERSION = 3
#: Columns added after schema version 1, by the version that added them.
_ADDED_COLUMNS = {2: (("luck", "TEXT"),),
                  3: (("robot_seconds", "REAL"), ("localize_seconds", "REAL"), ("gone", "INTEGER"),
                      ("intercepted", "INTEGER"), ("success_probability", "REAL"), ("success", "INTEGER"))}
_SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    run_id INTEGER PRIMARY KEY AUTOINCREMENT,
    created TEXT NOT NULL,
    scenario_name TEXT NOT NULL,
    scenario_toml TEXT NOT NULL,
    seed INTEGER NOT NULL,
    episodes INTEGER NOT NULL,
    planners TEXT NOT NULL,
    lower_bound REAL,
    bound_confidence REAL,
    max_snapshots INTEGER
);
CREATE TABLE IF NOT EXISTS episodes (
    run_id INTEGER NOT NULL REFERENCES runs(run_id),
    planner TEXT NOT NULL,
    episode INTEGER NOT NULL,
    truth INTEGER NOT NULL,
    truth_name TEXT NOT NULL,
    declared TEXT NOT NULL,
    declared_probability REAL NOT NULL,
    correct INTEGER NOT NULL,
    wrong INTEGER NOT NULL,
    snapshots INTEGER NOT NULL,
    travel_m REAL NOT NULL,
    hit_budget INTEGER NOT NULL,
    stopped_by TEXT NOT NULL,
    decisions INTEGER NOT NULL,
    decision_ms_median REAL,
    decision_ms_p95 REAL,
    decision_ms TEXT NOT NULL,
    seconds REAL NOT NULL,
    luck TEXT,
    robot_seconds REAL,
    localize_seconds REAL,
    gone INTEGER,
    intercepted INTEGER,
    success_probability REAL,
    success INTEGER,
    PRIMARY KEY (run_id, planner, episode)
);
"""
_EPISODE_COLUMNS = ("run_id", "planner", "episode", "truth", "truth_name", "declared", "declared_probability",
                    "correct", "wrong", "snapshots", "travel_m", "hit_budget", "stopped_by", "decisions",
                    "decision_ms_median", "decision_ms_p95", "decision_ms", "seconds", "luck", "robot_seconds",
                    "localize_seconds", "gone", "intercepted", "success_probability", "success")


class StoreError(ArmsearchError):
    """The results file cannot be used as asked."""


@dataclass(frozen=True)
class RunInfo:
    """One row of ``runs``, plus how many episode rows arrived."""

    run_id: int
    created: str
    scenario_name: str
    scenario_toml: str
    seed: int
    episodes: int
    planners: list[dict[str, Any]]
    lower_bound: float | None
    bound_confidence: float | None
    max_snapshots: int | None
    #: episode rows stored (planners x episodes for a run that finished)
    stored: int

    @property
    def planner_names(self) -> list[str]:
        return [str(p["name"]) for p in self.planners]

    @property
    def complete(self) -> bool:
        return self.stored == self.episodes * len(self.planners)


def _real(value: float) -> float | None:
    return None if math.isnan(value) else float(value)


def _or_nan(value: float | None) -> float:
    return math.nan if value is None else float(value)


class ResultStore:
    """An append-only SQLite file of evaluation runs; usable as a context manager. It is the
    :class:`~armsearch.evaluation.sink.ResultSink` that ``evaluate_planners(..., store=...)`` writes to."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            self._db = sqlite3.connect(self.path)
            version = self._db.execute("PRAGMA user_version").fetchone()[0]
            tables = {row[0] for row in
                      self._db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        except sqlite3.DatabaseError as exc:
            raise StoreError(f"{self.path}: not an SQLite results file ({exc})") from exc
        known = {"runs", "episodes", "sqlite_sequence"}
        if tables and (version not in range(1, SCHEMA_VERSION + 1) or not tables <= known):
            self._db.close()
            raise StoreError(f"{self.path}: an SQLite file that is not an armsearch results store (schema "
                             f"version {version}, tables {sorted(tables)}); use another results file")
        with self._db:
            if "episodes" in tables:
                present = {row[1] for row in self._db.execute("PRAGMA table_info(episodes)")}
                for added in range(version + 1, SCHEMA_VERSION + 1):
                    for column, kind in _ADDED_COLUMNS[added]:
                        if column not in present:
                            self._db.execute(f"ALTER TABLE episodes ADD COLUMN {column} {kind}")
            self._db.executescript(_SCHEMA)
            self._db.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
        self._db.execute("PRAGMA foreign_keys = ON")

    # ------------------------------------------------------------------ writing
    def begin_run(self, *, scenario_name: str, scenario_toml: str, seed: int, episodes: int,
                  planners: Sequence[dict[str, Any]], lower_bound: float | None,
                  bound_confidence: float | None = None, max_snapshots: int | None = None,
                  created: str | None = None) -> int:
        """Record a new run (before its episodes arrive) and return its id."""
        stamp = created or datetime.now(UTC).isoformat(timespec="seconds")
        bound = None if lower_bound is None else _real(lower_bound)
        try:
            with self._db:
                cursor = self._db.execute(
                    "INSERT INTO runs (created, scenario_name, scenario_toml, seed, episodes, planners, "
                    "lower_bound, bound_confidence, max_snapshots) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    (stamp, scenario_name, scenario_toml, int(seed), int(episodes),
                     json.dumps(list(planners), allow_nan=False), bound, bound_confidence,
                     None if max_snapshots is None else int(max_snapshots)))
        except OverflowError as exc:
            raise StoreError(f"seed {seed} does not fit in SQLite's 64-bit integers") from exc
        assert cursor.lastrowid is not None
        return int(cursor.lastrowid)

    def add_episodes(self, run_id: int, records: Sequence[EpisodeRecord]) -> None:
        """Append episode rows of run ``run_id`` in one transaction (all or none)."""
        rows = [(int(run_id), r.planner, r.episode, r.truth, r.truth_name, r.declared, r.declared_probability,
                 int(r.correct), int(r.wrong), r.snapshots, r.travel_m, int(r.hit_budget), r.stopped_by,
                 r.decisions, _real(r.decision_ms_median), _real(r.decision_ms_p95),
                 json.dumps(list(r.decision_ms)), r.seconds,
                 json.dumps(list(r.luck), allow_nan=False) if r.luck else None, _real(r.robot_seconds),
                 _real(r.localize_seconds), int(r.gone), None if r.intercepted is None else int(r.intercepted),
                 r.success_probability, None if r.succeeded is None else int(r.succeeded)) for r in records]
        placeholders = ", ".join("?" * len(_EPISODE_COLUMNS))
        try:
            with self._db:
                self._db.executemany(
                    f"INSERT INTO episodes ({', '.join(_EPISODE_COLUMNS)}) VALUES ({placeholders})", rows)
        except sqlite3.IntegrityError as exc:
            raise StoreError(f"{self.path}: cannot add the episodes to run {run_id} ({exc}): the run does "
                             "not exist or an episode of a planner is already stored") from exc

    def save(self, result: EvaluationResult) -> int:
        """Store a finished :class:`EvaluationResult` as a new run; returns its id."""
        run_id = self.begin_run(scenario_name=result.scenario_name, scenario_toml=result.scenario_toml or "",
                                seed=result.seed, episodes=result.episodes, planners=result.specs,
                                lower_bound=result.lower_bound, bound_confidence=result.bound_confidence,
                                max_snapshots=result.max_snapshots)
        self.add_episodes(run_id, result.records)
        return run_id

    # ------------------------------------------------------------------ reading
    def runs(self) -> list[RunInfo]:
        """Every run, oldest first."""
        rows = self._db.execute(
            "SELECT r.run_id, r.created, r.scenario_name, r.scenario_toml, r.seed, r.episodes, r.planners, "
            "r.lower_bound, r.bound_confidence, r.max_snapshots, "
            "(SELECT COUNT(*) FROM episodes e WHERE e.run_id = r.run_id) FROM runs r "
            "ORDER BY r.run_id").fetchall()
        return [RunInfo(int(a), b, c, d, int(e), int(f), json.loads(g), h, bc, ms, int(i))
                for a, b, c, d, e, f, g, h, bc, ms, i in rows]

    def run(self, run_id: int) -> RunInfo:
        for info in self.runs():
            if info.run_id == run_id:
                return info
        known = ", ".join(str(r.run_id) for r in self.runs()) or "none"
        raise StoreError(f"{self.path}: no run {run_id} (runs: {known})")

    def episodes(self, run_id: int, planner: str | None = None) -> list[EpisodeRecord]:
        """The episode records of a run (optionally of one planner), by planner order then episode."""
        info = self.run(run_id)
        query = ("SELECT planner, episode, truth, truth_name, declared, declared_probability, correct, "
                 "stopped_by, snapshots, travel_m, decision_ms, seconds, luck, robot_seconds, localize_seconds, "
                 "gone, intercepted, success_probability, success FROM episodes WHERE run_id = ?")
        params: tuple[Any, ...] = (run_id,)
        if planner is not None:
            query += " AND planner = ?"
            params += (planner,)
        records = [EpisodeRecord(p, int(e), int(t), tn, d, float(dp), bool(c), s, int(n), float(tm),
                                 tuple(float(x) for x in json.loads(ms)), float(sec),
                                 () if luck is None else tuple(float(x) for x in json.loads(luck)),
                                 _or_nan(rs), _or_nan(ls), bool(g), None if i is None else bool(i),
                                 None if sp is None else float(sp), None if ok is None else bool(ok))
                   for p, e, t, tn, d, dp, c, s, n, tm, ms, sec, luck, rs, ls, g, i, sp, ok
                   in self._db.execute(query, params)]
        order = {name: i for i, name in enumerate(info.planner_names)}
        return sorted(records, key=lambda r: (order.get(r.planner, len(order)), r.planner, r.episode))

    def summaries(self, run_id: int, reference: str | None = None,
                  confidence: float = CONFIDENCE) -> list[PlannerMetrics]:
        """Per-planner metrics of a run (paired differences against ``reference`` if given)."""
        records = self.episodes(run_id)
        if not records:
            raise StoreError(f"{self.path}: run {run_id} has no episodes stored")
        return summarize(records, reference, confidence)

    # ------------------------------------------------------------------ lifetime
    def close(self) -> None:
        self._db.close()

    def __enter__(self) -> ResultStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
