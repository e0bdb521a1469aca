"""The SQLite log of robot searches: one row per run, per snapshot and per fault, committed as they happen.

The executive of Silaghi and Zheng, "POMDPs for Robotic Arm Search and Reach to Known Objects"
(section 2: move, capture, detect, update, until the object is localized, then reach) leaves a record
a user can read after the fact, or after Ctrl-C: every write is its own transaction, so an interrupted
run keeps every step it logged and is marked ``interrupted`` (``failed`` after an error, ``running``
only while it runs or when the process was killed). Camera images are PNG files in an image folder
next to the database (``<db stem>-images/run-<id>/step-<n>.png``); the ``steps`` table holds their
paths relative to the database's folder.

Tables:

* ``runs``: run_id, scenario, planner, seed, backend, started, finished, status (running / done /
  interrupted / failed), declared, correct, reached, snapshots, detail;
* ``steps``: run_id, step, attempt, viewpoint, name, zoom, pose_x/y/z (the pose reached), image_file,
  observation, confidence, detected_blocks (JSON list of block names), max_belief, entropy_bits,
  mode_block, travel_m, plan_seconds;
* ``faults``: run_id, attempt, viewpoint, kind (arm / camera / detector / reach), outcome (retried /
  skipped / failed), message.
"""

from __future__ import annotations

import json
import sqlite3
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Literal

import numpy as np

from armsearch.robot.interfaces import RobotError

RunStatus = Literal["running", "done", "interrupted", "failed"]
STATUSES: tuple[str, ...] = ("running", "done", "interrupted", "failed")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    run_id INTEGER PRIMARY KEY AUTOINCREMENT,
    scenario TEXT NOT NULL,
    planner TEXT NOT NULL,
    seed INTEGER NOT NULL,
    backend TEXT NOT NULL,
    started TEXT NOT NULL,
    finished TEXT,
    status TEXT NOT NULL CHECK (status IN ('running', 'done', 'interrupted', 'failed')),
    declared TEXT,
    correct INTEGER,
    reached INTEGER,
    snapshots INTEGER NOT NULL DEFAULT 0,
    detail TEXT NOT NULL DEFAULT ''
);
CREATE TABLE IF NOT EXISTS steps (
    run_id INTEGER NOT NULL REFERENCES runs(run_id),
    step INTEGER NOT NULL,
    attempt INTEGER NOT NULL,
    viewpoint INTEGER NOT NULL,
    name TEXT NOT NULL,
    zoom INTEGER NOT NULL,
    pose_x REAL, pose_y REAL, pose_z REAL,
    image_file TEXT,
    observation TEXT NOT NULL,
    confidence REAL,
    detected_blocks TEXT NOT NULL DEFAULT '[]',
    max_belief REAL NOT NULL,
    entropy_bits REAL NOT NULL,
    mode_block TEXT NOT NULL,
    travel_m REAL NOT NULL,
    plan_seconds REAL NOT NULL,
    PRIMARY KEY (run_id, step)
);
CREATE TABLE IF NOT EXISTS faults (
    run_id INTEGER NOT NULL REFERENCES runs(run_id),
    attempt INTEGER NOT NULL,
    viewpoint INTEGER,
    kind TEXT NOT NULL,
    outcome TEXT NOT NULL,
    message TEXT NOT NULL
);
"""

_STEP_COLUMNS = ("run_id", "step", "attempt", "viewpoint", "name", "zoom", "pose_x", "pose_y", "pose_z", "image_file",
                 "observation", "confidence", "detected_blocks", "max_belief", "entropy_bits", "mode_block",
                 "travel_m", "plan_seconds")


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S%z")


class RunLog:
    """An SQLite run log at ``path`` (created with its tables when missing); images under ``image_dir``
    (default: ``<path stem>-images`` next to the database)."""

    def __init__(self, path: str | Path, image_dir: str | Path | None = None) -> None:
        self.path = Path(path)
        if self.path.is_dir():
            raise RobotError(f"run log {self.path}: is a folder; give a database file name such as run.db")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.image_dir = Path(image_dir) if image_dir is not None else self.path.with_name(f"{self.path.stem}-images")
        try:
            self._db = sqlite3.connect(self.path)
            self._db.row_factory = sqlite3.Row
            with self._db:
                self._db.executescript(_SCHEMA)
        except sqlite3.DatabaseError as exc:
            raise RobotError(f"run log {self.path}: not a usable SQLite database ({exc}); give a new file name"
                             ) from None

    # ------------------------------------------------------------------ writing
    @contextmanager
    def _write(self) -> Iterator[sqlite3.Connection]:
        with self._db:  # one transaction: committed on success, rolled back on any exception
            yield self._db

    def start_run(self, *, scenario: str, planner: str, seed: int, backend: str) -> int:
        """A new run in status ``running``; returns its id."""
        with self._write() as db:
            cursor = db.execute("INSERT INTO runs (scenario, planner, seed, backend, started, status) "
                                "VALUES (?, ?, ?, ?, ?, 'running')", (scenario, planner, int(seed), backend, _now()))
        return int(cursor.lastrowid or 0)

    def save_image(self, run_id: int, step: int, rgb: np.ndarray) -> Path:
        """Write one camera image as PNG; returns its path."""
        import imageio.v2 as imageio

        folder = self.image_dir / f"run-{run_id}"
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"step-{step:03d}.png"
        imageio.imwrite(path, np.ascontiguousarray(rgb, dtype=np.uint8))
        return path

    def _relative(self, path: Path) -> str:
        try:
            return str(path.resolve().relative_to(self.path.resolve().parent))
        except ValueError:
            return str(path.resolve())

    def log_step(self, run_id: int, *, step: int, attempt: int, viewpoint: int, name: str, zoom: int,
                 pose_m: Sequence[float] | None, observation: str, confidence: float | None,
                 detected_blocks: Sequence[str], max_belief: float, entropy_bits: float, mode_block: str,
                 travel_m: float, plan_seconds: float, image: np.ndarray | None = None) -> Path | None:
        """One snapshot (its image saved first when given); committed at once. Returns the image path."""
        image_path = self.save_image(run_id, step, image) if image is not None else None
        pose = [None, None, None] if pose_m is None else [float(x) for x in pose_m]
        with self._write() as db:
            db.execute(f"INSERT INTO steps ({', '.join(_STEP_COLUMNS)}) VALUES ({', '.join('?' * len(_STEP_COLUMNS))})",
                       (run_id, int(step), int(attempt), int(viewpoint), name, int(zoom), *pose,
                        None if image_path is None else self._relative(image_path), observation,
                        None if confidence is None else float(confidence), json.dumps(list(detected_blocks)),
                        float(max_belief), float(entropy_bits), mode_block, float(travel_m), float(plan_seconds)))
            db.execute("UPDATE runs SET snapshots = (SELECT COUNT(*) FROM steps WHERE run_id = ?) WHERE run_id = ?",
                       (run_id, run_id))
        return image_path

    def log_fault(self, run_id: int, *, attempt: int, viewpoint: int | None, kind: str, outcome: str,
                  message: str) -> None:
        """One fault (a retried try, a skipped attempt, a failed reach); committed at once."""
        with self._write() as db:
            db.execute("INSERT INTO faults (run_id, attempt, viewpoint, kind, outcome, message) "
                       "VALUES (?, ?, ?, ?, ?, ?)",
                       (run_id, int(attempt), None if viewpoint is None else int(viewpoint), kind, outcome, message))

    def finish(self, run_id: int, status: RunStatus, *, declared: str | None = None, correct: bool | None = None,
               reached: bool | None = None, detail: str = "") -> None:
        """Close the run with ``status`` (done / interrupted / failed) and its outcome."""
        if status not in STATUSES:
            raise RobotError(f"run log: status {status!r} is not one of {', '.join(STATUSES)}")
        with self._write() as db:
            db.execute("UPDATE runs SET finished = ?, status = ?, declared = ?, correct = ?, reached = ?, detail = ? "
                       "WHERE run_id = ?", (_now(), status, declared, None if correct is None else int(correct),
                                            None if reached is None else int(reached), detail, run_id))

    # ------------------------------------------------------------------ reading
    def run(self, run_id: int) -> dict[str, Any]:
        row = self._db.execute("SELECT * FROM runs WHERE run_id = ?", (run_id,)).fetchone()
        if row is None:
            raise RobotError(f"run log {self.path}: no run {run_id}; runs: {[r['run_id'] for r in self.runs()]}")
        return _bools(dict(row))

    def runs(self) -> list[dict[str, Any]]:
        return [_bools(dict(r)) for r in self._db.execute("SELECT * FROM runs ORDER BY run_id")]

    def steps(self, run_id: int) -> list[dict[str, Any]]:
        rows = self._db.execute("SELECT * FROM steps WHERE run_id = ? ORDER BY step", (run_id,))
        return [dict(r) | {"detected_blocks": json.loads(r["detected_blocks"])} for r in rows]

    def faults(self, run_id: int) -> list[dict[str, Any]]:
        rows = self._db.execute("SELECT * FROM faults WHERE run_id = ? ORDER BY rowid", (run_id,))
        return [dict(r) for r in rows]

    def summary(self, run_id: int) -> dict[str, Any]:
        """The run row, its step and fault counts, and where the belief ended."""
        run = self.run(run_id)
        steps, faults = self.steps(run_id), self.faults(run_id)
        last = steps[-1] if steps else None
        return run | {
            "steps": len(steps), "faults": len(faults),
            "skipped": sum(f["outcome"] == "skipped" for f in faults),
            "travel_m": round(sum(s["travel_m"] for s in steps), 6),
            "max_belief": None if last is None else last["max_belief"],
            "mode_block": None if last is None else last["mode_block"],
            "last_step": None if last is None else f"{last['name']} -> {last['observation']}",
            "log": str(self.path),
        }

    def format_summary(self, run_id: int) -> str:
        """The summary as a few readable lines."""
        s = self.summary(run_id)
        lines = [f"run {s['run_id']} ({s['status']}): {s['scenario']}, planner {s['planner']}, seed {s['seed']}, "
                 f"backend {s['backend']}",
                 f"  {s['steps']} snapshots, {s['faults']} faults ({s['skipped']} skipped attempts), "
                 f"{s['travel_m']:.3f} m of camera travel"]
        if s["last_step"] is not None:
            lines.append(f"  last step {s['last_step']}; most likely block {s['mode_block']} "
                         f"(max belief {s['max_belief']:.3f})")
        if s["declared"] is not None:
            lines.append(f"  declared {s['declared']} ({'correct' if s['correct'] else 'wrong'}), "
                         f"reached: {s['reached']}")
        lines.append(f"  log: {s['log']}")
        return "\n".join(lines)

    # ------------------------------------------------------------------ lifetime
    def close(self) -> None:
        self._db.close()

    def __enter__(self) -> RunLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _bools(row: dict[str, Any]) -> dict[str, Any]:
    for key in ("correct", "reached"):
        if row.get(key) is not None:
            row[key] = bool(row[key])
    return row
