"""Calibration of the detection model f(O, d, k) from measurements.

Silaghi and Zheng, "POMDPs for Robotic Arm Search and Reach to Known Objects", section "Observations":
P(O | B_i, [C_j, Z_k]) = f(O, Dist(i, j), k) is "trained from measurements as a function of zoom and
distance". Here the measurements are snapshots of a world (the pybullet one, or a real arm) with a known
placement: :func:`collect_measurements` stores each snapshot's truth, viewpoint, zoom and the detector's
output in an append-only SQLite file (:class:`MeasurementStore`); :func:`fit_detection` learns the
detector's cue network from them, re-derives every verdict with it, and fits per zoom and distance a
Beta posterior of P(O1) (mean and 95 % equal-tailed interval) plus the false-alarm rate; the result
writes as a ``detection.model`` file a scenario loads (``[detection] model = "detection.toml"``).

"distance" follows :mod:`armsearch.search.detection`: block units from the view centre to the nearest
in-view block of the placement; a placement with no block in the view square, and the absent
hypothesis, are "not in view" and feed the false-alarm rate.

Sampling (sample ``i`` draws from ``np.random.default_rng([seed, i])``, so a resumed run stores exactly
what an uninterrupted one would): even samples pick a viewpoint uniformly and then a placement in its
view (weighted by the prior; uniformly among them if the prior gives them no weight), odd samples draw
the truth from the prior (absent included when it has mass) and a viewpoint uniformly.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import math
import sqlite3
import tomllib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from scipy import stats

from armsearch.pomdp.errors import ArmsearchError
from armsearch.robot.geometry import view_square
from armsearch.robot.interfaces import RobotError
from armsearch.search.detection import DetectionModel
from armsearch.search.scenario import ScenarioError, nested_toml_tables, scenario_from_dict
from armsearch.search.structured import SearchModel

#: Two-sided coverage of the Beta intervals.
CONFIDENCE = 0.95
#: Expected samples per (zoom, distance) cell the "collect more" advice aims at.
ADVISED_PER_CELL = 10
#: ``PRAGMA application_id`` of a measurements file ("ARMC").
APPLICATION_ID = 0x41524D43
SCHEMA_VERSION = 1
_DISTANCE_DECIMALS = 9

_SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    run_key TEXT PRIMARY KEY,
    scenario_name TEXT NOT NULL,
    scenario_toml TEXT NOT NULL,
    backend TEXT NOT NULL,
    seed INTEGER NOT NULL,
    samples_requested INTEGER NOT NULL,
    created TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS measurements (
    run_key TEXT NOT NULL REFERENCES runs(run_key),
    sample INTEGER NOT NULL,
    hypothesis INTEGER NOT NULL,
    viewpoint INTEGER NOT NULL,
    viewpoint_name TEXT NOT NULL,
    zoom INTEGER NOT NULL,
    in_view INTEGER NOT NULL,
    distance REAL,
    seen INTEGER,
    confidence REAL,
    cues TEXT,
    lighting TEXT,
    detected_blocks TEXT,
    fault TEXT,
    PRIMARY KEY (run_key, sample)
);
"""
_COLUMNS = ("run_key", "sample", "hypothesis", "viewpoint", "viewpoint_name", "zoom", "in_view", "distance",
            "seen", "confidence", "cues", "lighting", "detected_blocks", "fault")


class CalibrationError(ArmsearchError, ValueError):
    """A measurements file or a fit cannot be used as asked; the message names the file or run and the fix."""


# ---------------------------------------------------------------------------- distances


def in_view_distance(search: SearchModel, hypothesis: int, viewpoint: int) -> float | None:
    """Block-unit distance from the view centre to the nearest in-view block of ``hypothesis``.

    None when the hypothesis is absent or none of its blocks lies in the view square of ``viewpoint``.
    """
    if not 0 <= hypothesis < search.n_hypotheses:
        raise CalibrationError(f"hypothesis {hypothesis} is out of range 0..{search.n_hypotheses - 1}")
    if not 0 <= viewpoint < search.n_viewpoints:
        raise CalibrationError(f"viewpoint {viewpoint} is out of range 0..{search.n_viewpoints - 1}")
    if hypothesis in (search.absent_index, search.gone_index):
        return None
    square = set(view_square(search, viewpoint).tolist())
    placement = int(search.motion.placement[hypothesis])
    blocks = [b for b in search.placements.blocks_of(placement).tolist() if b in square]
    if not blocks:
        return None
    cols = search.lattice.cols
    r0, c0 = divmod(int(search.viewpoints.centre[viewpoint]), cols)
    return min(math.hypot(b // cols - r0, b % cols - c0) for b in blocks)


def view_distances(search: SearchModel) -> np.ndarray:
    """:func:`in_view_distance` for every (viewpoint, hypothesis): shape (V, H), NaN where not in view.

    A rectangle's nearest block to the centre is the centre clamped onto it, which lies in the view
    whenever the rectangle meets the view (see :mod:`armsearch.search.detection`).
    """
    pl, vp = search.placements, search.viewpoints
    r0, c0 = np.divmod(vp.centre, search.lattice.cols)
    top, left = pl.top[None, :], pl.left[None, :]
    dr = np.maximum(np.maximum(top - r0[:, None], 0), r0[:, None] - (top + pl.height[None, :] - 1))
    dc = np.maximum(np.maximum(left - c0[:, None], 0), c0[:, None] - (left + pl.width[None, :] - 1))
    in_view = (vp.coverage @ pl.membership.T).toarray() > 0
    by_placement = np.where(in_view, np.hypot(dr, dc), np.nan)  # (V, P)
    out = np.full((search.n_viewpoints, search.n_hypotheses), np.nan)
    live = np.flatnonzero(search.motion.placement >= 0)
    out[:, live] = by_placement[:, search.motion.placement[live]]
    return out


# ---------------------------------------------------------------------------- the store


@dataclass(frozen=True)
class Measurement:
    """One row of ``measurements``: a snapshot, its truth and the detector's output (None on a fault)."""

    run_key: str
    sample: int
    hypothesis: int
    viewpoint: int
    viewpoint_name: str
    zoom: int
    in_view: bool
    distance: float | None
    seen: bool | None
    confidence: float | None
    cues: dict[str, int] | None
    lighting: str | None
    detected_blocks: tuple[int, ...] | None
    fault: str | None = None

    def _row(self) -> tuple[Any, ...]:
        return (self.run_key, self.sample, self.hypothesis, self.viewpoint, self.viewpoint_name, self.zoom,
                int(self.in_view), self.distance, None if self.seen is None else int(self.seen), self.confidence,
                None if self.cues is None else json.dumps(self.cues, sort_keys=True), self.lighting,
                None if self.detected_blocks is None else json.dumps(list(self.detected_blocks)), self.fault)

    @classmethod
    def _from_row(cls, row: Sequence[Any]) -> Measurement:
        (run_key, sample, h, v, name, zoom, in_view, distance, seen, confidence, cues, lighting, blocks,
         fault) = row
        return cls(run_key, int(sample), int(h), int(v), name, int(zoom), bool(in_view),
                   None if distance is None else float(distance), None if seen is None else bool(seen),
                   None if confidence is None else float(confidence),
                   None if cues is None else json.loads(cues), lighting,
                   None if blocks is None else tuple(json.loads(blocks)), fault)


@dataclass(frozen=True)
class RunRecord:
    """One row of ``runs`` plus the number of measurement rows (and fault rows) stored for it."""

    run_key: str
    scenario_name: str
    scenario_toml: str
    backend: str
    seed: int
    samples_requested: int
    created: str
    stored: int
    faults: int


class MeasurementStore:
    """An append-only SQLite file of calibration snapshots; usable as a context manager.

    Every :meth:`add` commits (WAL journal), so an interrupted collection keeps what it wrote; rows are never deleted
    or changed (a resumed run only raises ``runs.samples_requested``). ``create=False`` refuses a
    missing file instead of starting an empty one.
    """

    def __init__(self, path: str | Path, *, create: bool = True) -> None:
        self.path = Path(path)
        if not create and not self.path.is_file():
            raise CalibrationError(f"{self.path}: no such measurements file; collect one first "
                                   "(armsearch calibrate collect ... --out FILE)")
        try:
            self._db = sqlite3.connect(self.path)
        except sqlite3.Error as exc:
            raise CalibrationError(f"{self.path}: cannot open the measurements file ({exc}); check the "
                                   "directory exists and is writable") from exc
        try:
            app_id = self._db.execute("PRAGMA application_id").fetchone()[0]
            version = self._db.execute("PRAGMA user_version").fetchone()[0]
            tables = {r[0] for r in self._db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        except sqlite3.DatabaseError as exc:
            self._db.close()
            raise CalibrationError(f"{self.path}: not an SQLite measurements file ({exc}); give the file written "
                                   "by armsearch calibrate collect") from exc
        if tables and (app_id != APPLICATION_ID or version != SCHEMA_VERSION or tables != {"runs", "measurements"}):
            self._db.close()
            raise CalibrationError(f"{self.path}: an SQLite file that is not an armsearch measurements file "
                                   f"(application id {app_id:#x}, schema version {version}, tables "
                                   f"{sorted(tables)}); give another file name")
        try:
            with self._db:
                self._db.executescript(_SCHEMA)
                self._db.execute(f"PRAGMA application_id = {APPLICATION_ID}")
                self._db.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
            # WAL with synchronous=NORMAL: a commit survives a crash or Ctrl-C of the process (only a power
            # cut may lose the last ones) without an fsync per snapshot
            self._db.execute("PRAGMA journal_mode = WAL")
            self._db.execute("PRAGMA synchronous = NORMAL")
        except sqlite3.Error as exc:
            self._db.close()
            raise CalibrationError(f"{self.path}: cannot write the measurements file ({exc})") from exc

    def close(self) -> None:
        self._db.close()

    def __enter__(self) -> MeasurementStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ writing
    def ensure_run(self, run_key: str, *, scenario_name: str, scenario_toml: str, backend: str, seed: int,
                   samples_requested: int, created: str | None = None) -> RunRecord:
        """Record run ``run_key`` if new; an existing run keeps its rows (``samples_requested`` only grows)."""
        stamp = created or datetime.now(UTC).isoformat(timespec="seconds")
        try:
            with self._db:
                existing = self._db.execute("SELECT scenario_toml, backend, seed FROM runs WHERE run_key = ?",
                                            (run_key,)).fetchone()
                if existing is None:
                    self._db.execute("INSERT INTO runs VALUES (?, ?, ?, ?, ?, ?, ?)",
                                     (run_key, scenario_name, scenario_toml, backend, int(seed),
                                      int(samples_requested), stamp))
                elif existing != (scenario_toml, backend, int(seed)):
                    raise CalibrationError(f"{self.path}: run {run_key!r} is stored with another scenario, backend "
                                           "or seed; use another measurements file")
                else:
                    self._db.execute("UPDATE runs SET samples_requested = MAX(samples_requested, ?) "
                                     "WHERE run_key = ?", (int(samples_requested), run_key))
        except OverflowError as exc:
            raise CalibrationError(f"seed {seed} does not fit in SQLite's 64-bit integers") from exc
        return self.run(run_key)

    def add(self, measurement: Measurement) -> None:
        """Append one measurement row and commit."""
        placeholders = ", ".join("?" * len(_COLUMNS))
        try:
            with self._db:
                self._db.execute(f"INSERT INTO measurements ({', '.join(_COLUMNS)}) VALUES ({placeholders})",
                                 measurement._row())
        except sqlite3.IntegrityError as exc:
            raise CalibrationError(f"{self.path}: sample {measurement.sample} of run {measurement.run_key!r} is "
                                   f"already stored or the run is unknown ({exc})") from exc

    # ------------------------------------------------------------------ reading
    def runs(self) -> list[RunRecord]:
        """Every run, oldest first."""
        rows = self._db.execute(
            "SELECT r.run_key, r.scenario_name, r.scenario_toml, r.backend, r.seed, r.samples_requested, "
            "r.created, (SELECT COUNT(*) FROM measurements m WHERE m.run_key = r.run_key), "
            "(SELECT COUNT(*) FROM measurements m WHERE m.run_key = r.run_key AND m.fault IS NOT NULL) "
            "FROM runs r ORDER BY r.created, r.rowid").fetchall()
        return [RunRecord(a, b, c, d, int(e), int(f), g, int(h), int(i)) for a, b, c, d, e, f, g, h, i in rows]

    def run(self, run_key: str) -> RunRecord:
        for record in self.runs():
            if record.run_key == run_key:
                return record
        known = ", ".join(repr(r.run_key) for r in self.runs()) or "none"
        raise CalibrationError(f"{self.path}: no run {run_key!r} (runs: {known})")

    def stored_samples(self, run_key: str) -> set[int]:
        """Sample indices of ``run_key`` already stored."""
        return {int(r[0]) for r in self._db.execute("SELECT sample FROM measurements WHERE run_key = ?",
                                                    (run_key,))}

    def measurements(self, run_key: str) -> list[Measurement]:
        """The rows of ``run_key`` by sample index."""
        self.run(run_key)
        rows = self._db.execute(f"SELECT {', '.join(_COLUMNS)} FROM measurements WHERE run_key = ? ORDER BY sample",
                                (run_key,)).fetchall()
        return [Measurement._from_row(r) for r in rows]


# ---------------------------------------------------------------------------- collection


def run_key_for(scenario_name: str, scenario_toml: str, backend: str, seed: int) -> str:
    """The key of a collection run: ``name/backend/seed<seed>/<12 hex digits of the TOML's SHA-256>``."""
    digest = hashlib.sha256(scenario_toml.encode("utf-8")).hexdigest()[:12]
    return f"{scenario_name}/{backend}/seed{seed}/{digest}"


@dataclass(frozen=True)
class CollectResult:
    """What one :func:`collect_measurements` call did: rows stored (faults included), samples already there."""

    run_key: str
    stored: int
    skipped_existing: int
    faults: int


class _World(Protocol):  # duck type of armsearch.robot.world.PybulletWorld
    lighting: Any
    arm: Any
    camera: Any

    def place(self, hypothesis: int, rng: np.random.Generator) -> Any: ...
    def set_zoom(self, viewpoint: int) -> Any: ...
    def viewpoint_pose(self, viewpoint: int) -> Any: ...


class _Detector(Protocol):
    def detect(self, image: Any, view_blocks: np.ndarray) -> Any: ...


@dataclass(frozen=True)
class _Sampler:
    """The two sampling schemes over (hypothesis, viewpoint) of the module docstring."""

    prior: np.ndarray
    in_view: np.ndarray  # (V, H) bool

    @classmethod
    def of(cls, search: SearchModel) -> _Sampler:
        return cls(np.asarray(search.prior, dtype=float), ~np.isnan(view_distances(search)))

    def in_view_weights(self, viewpoint: int) -> np.ndarray:
        w = np.where(self.in_view[viewpoint], self.prior, 0.0)
        if w.sum() <= 0:
            w = self.in_view[viewpoint].astype(float)
        return w / w.sum()

    def draw(self, sample: int, rng: np.random.Generator) -> tuple[int, int]:
        n_v, n_h = self.in_view.shape
        if sample % 2 == 0:
            v = int(rng.integers(n_v))
            return int(rng.choice(n_h, p=self.in_view_weights(v))), v
        h = int(rng.choice(n_h, p=self.prior / self.prior.sum()))
        return h, int(rng.integers(n_v))

    def pair_probabilities(self) -> np.ndarray:
        """P(h, v) of one sample under the half-and-half scheme, shape (V, H)."""
        n_v = self.in_view.shape[0]
        first = np.vstack([self.in_view_weights(v) for v in range(n_v)]) / n_v
        second = np.broadcast_to(self.prior / self.prior.sum(), first.shape) / n_v
        return 0.5 * (first + second)


def _plain_cues(cues: Mapping[str, Any]) -> dict[str, int]:
    out = {}
    for key, value in cues.items():
        if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer):
            raise CalibrationError(f"detector cue {key!r} = {value!r} is not an integer state; a detector's "
                                   "Detection.cues must map cue names to discrete (int) states")
        out[str(key)] = int(value)
    return out


def collect_measurements(search: SearchModel, world: _World, detector: _Detector, samples: int,
                         store: MeasurementStore, *, seed: int = 0, backend: str = "pybullet",
                         scenario_toml: str = "", on_sample: Callable[[Measurement], None] | None = None
                         ) -> CollectResult:
    """Take snapshots 0..``samples``-1 of run (scenario, TOML, backend, seed) not yet in ``store``.

    Each snapshot: ``world.place(h, rng)`` (for a moving object, when the world takes it,
    ``within_cell=True``: anywhere among the positions rounded to ``h``), ``world.set_zoom(v)``,
    ``world.arm.move_camera(world.viewpoint_pose(v))``, ``world.camera.capture()``,
    ``detector.detect(image, view_square(v))``; a :class:`~armsearch.robot.interfaces.RobotError` is
    stored as a fault row (no detection) and the run goes on. Each row commits before ``on_sample(row)``
    is called, so an interrupt (Ctrl-C, or an exception from ``on_sample``) keeps every row stored so far;
    calling again resumes. An empty ``scenario_toml`` stores ``search.scenario.to_toml()`` when the model
    has its scenario.
    """
    if isinstance(samples, bool) or not isinstance(samples, int | np.integer) or samples < 0:
        raise CalibrationError(f"samples must be a non-negative integer, got {samples!r}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise CalibrationError(f"seed must be a non-negative integer, got {seed!r}")
    if not scenario_toml and search.scenario is not None:
        scenario_toml = search.scenario.to_toml()
    run_key = run_key_for(search.name, scenario_toml, backend, int(seed))
    store.ensure_run(run_key, scenario_name=search.name, scenario_toml=scenario_toml, backend=backend,
                     seed=int(seed), samples_requested=int(samples))
    done = store.stored_samples(run_key)
    within_cell = not search.is_static and "within_cell" in inspect.signature(world.place).parameters
    sampler = _Sampler.of(search)
    distances = view_distances(search)
    vp = search.viewpoints
    stored = skipped = faults = 0
    for i in range(int(samples)):
        if i in done:
            skipped += 1
            continue
        rng = np.random.default_rng([int(seed), i])
        h, v = sampler.draw(i, rng)
        d = distances[v, h]
        base: dict[str, Any] = {"run_key": run_key, "sample": i, "hypothesis": h, "viewpoint": v,
                                "viewpoint_name": vp.names[v], "zoom": int(vp.level[v]),
                                "in_view": not math.isnan(d), "distance": None if math.isnan(d) else float(d)}
        try:
            if within_cell:
                world.place(h, rng, within_cell=True)
            else:
                world.place(h, rng)
            world.set_zoom(v)
            world.arm.move_camera(world.viewpoint_pose(v))
            image = world.camera.capture()
            detection = detector.detect(image, view_square(search, v))
        except RobotError as exc:
            lighting = getattr(world, "lighting", None)
            row = Measurement(**base, seen=None, confidence=None, cues=None,
                              lighting=None if lighting is None else str(lighting), detected_blocks=None,
                              fault=f"{type(exc).__name__}: {exc}")
            faults += 1
        else:
            row = Measurement(**base, seen=bool(detection.seen), confidence=float(detection.confidence),
                              cues=_plain_cues(detection.cues), lighting=str(world.lighting),
                              detected_blocks=tuple(int(b) for b in detection.blocks))
        store.add(row)
        stored += 1
        if on_sample is not None:
            on_sample(row)
    return CollectResult(run_key, stored, skipped, faults)


# ---------------------------------------------------------------------------- fitting


def beta_interval(successes: np.ndarray | float, trials: np.ndarray | float, prior: tuple[float, float] = (1.0, 1.0),
                  confidence: float = CONFIDENCE) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Posterior mean and equal-tailed ``confidence`` interval of Beta(prior + successes, prior + failures)."""
    a0, b0 = (float(x) for x in prior)
    if not (a0 > 0 and b0 > 0 and math.isfinite(a0) and math.isfinite(b0)):
        raise CalibrationError(f"the Beta prior must be two positive numbers, got {prior!r}")
    if not 0 < confidence < 1:
        raise CalibrationError(f"the interval confidence must lie in (0, 1), got {confidence!r}")
    s, n = np.asarray(successes, dtype=float), np.asarray(trials, dtype=float)
    if np.any(s < 0) or np.any(s > n):
        raise CalibrationError("Beta interval: successes must lie in 0..trials")
    a, b = a0 + s, b0 + n - s
    tail = (1.0 - confidence) / 2.0
    return a / (a + b), stats.beta.ppf(tail, a, b), stats.beta.ppf(1.0 - tail, a, b)


CurveStep = tuple[float, float, float, float, int]


@dataclass(frozen=True)
class DetectionFit:
    """A fitted detection model: per zoom ``(distance, mean, low, high, n)`` steps, the false-alarm
    ``(mean, low, high, n)``, the learned cue network (``CueNetwork.to_dict()``), and the fit's record."""

    curves: dict[int, list[CurveStep]]
    false_alarm: tuple[float, float, float, int]
    network: dict[str, Any]
    run_key: str
    threshold: float
    prior: tuple[float, float]
    samples: int
    faults: int
    seen_counts: dict[int, list[int]] = field(default_factory=dict)
    false_alarm_seen: int = 0
    confidence: float = CONFIDENCE
    description: str = ""

    def detection_model(self) -> DetectionModel:
        """The :class:`armsearch.search.detection.DetectionModel` of the posterior means."""
        return DetectionModel(self.false_alarm[0], {k: tuple((d, m) for d, m, *_ in c) for k, c in self.curves.items()})

    def to_toml(self) -> str:
        """The ``detection.model`` file: description, false_alarm, [curve], [network] (if any), [intervals]."""
        lines = [f"description = {_toml_str(self.description)}", f"false_alarm = {self.false_alarm[0]!r}", "",
                 "[curve]"]
        for level in sorted(self.curves):
            steps = ", ".join(f"[{d!r}, {m!r}]" for d, m, *_ in self.curves[level])
            lines.append(f'"{level}" = [{steps}]')
        lines.append("")
        if self.network:
            lines += nested_toml_tables("network", _plain(self.network, "network"))
        lines += nested_toml_tables("intervals", self.intervals())
        return "\n".join(lines)

    def intervals(self) -> dict[str, Any]:
        """The ``[intervals]`` record: settings, false-alarm and per-zoom lows, highs, counts, O1 counts."""
        _, low, high, n = self.false_alarm
        return {
            "confidence": self.confidence, "beta_prior": [float(p) for p in self.prior],
            "threshold": self.threshold, "run_key": self.run_key, "samples": self.samples, "faults": self.faults,
            "false_alarm": {"low": low, "high": high, "n": n, "seen": self.false_alarm_seen},
            "curve": {str(level): {"distance": [s[0] for s in steps], "low": [s[2] for s in steps],
                                   "high": [s[3] for s in steps], "n": [s[4] for s in steps],
                                   "seen": list(self.seen_counts.get(level, []))}
                      for level, steps in sorted(self.curves.items())},
        }

    def write(self, path: str | Path) -> Path:
        """Write :meth:`to_toml` to ``path`` (replacing an existing file: the caller asks first)."""
        p = Path(path)
        try:
            p.write_text(self.to_toml(), encoding="utf-8")
        except OSError as exc:
            raise CalibrationError(f"{p}: cannot write the detection model ({exc.strerror or exc})") from None
        return p

    def plot(self, path: str | Path) -> Path:
        """P(O1) vs distance per zoom with the interval bars, and the false-alarm band (matplotlib, Agg)."""
        from matplotlib.figure import Figure  # no pyplot: the Agg canvas, no global state

        levels = sorted(self.curves)
        fig = Figure(figsize=(4.0 * len(levels), 3.6))
        axes = fig.subplots(1, len(levels), sharey=True, squeeze=False)
        fa, fa_low, fa_high, fa_n = self.false_alarm
        for ax, level in zip(axes[0], levels, strict=True):
            steps = np.array([s[:4] for s in self.curves[level]], dtype=float)
            d, m, lo, hi = steps.T
            ax.axhspan(fa_low, fa_high, color="tab:red", alpha=0.2, label=f"false alarm (n={fa_n})")
            ax.axhline(fa, color="tab:red", lw=1)
            ax.step(d, m, where="pre", color="tab:blue", lw=1, alpha=0.6)
            ax.errorbar(d, m, yerr=[m - lo, hi - m], fmt="o", color="tab:blue", capsize=3,
                        label=f"P(O1), {self.confidence:.0%} interval")
            for x, y, n in zip(d, m, (s[4] for s in self.curves[level]), strict=True):
                ax.annotate(f"n={n}", (x, y), textcoords="offset points", xytext=(4, -12), fontsize=7)
            ax.set_xlim(-0.2, max(float(d.max()), 0.5) + 0.3)
            ax.set_title(f"zoom {level}")
            ax.set_xlabel("distance to nearest in-view block (blocks)")
            ax.set_ylim(0.0, 1.05)
            ax.grid(alpha=0.3)
        axes[0][0].set_ylabel("P(O1 | zoom, distance)")
        axes[0][0].legend(loc="lower left", fontsize=7)
        fig.suptitle(f"detection fit of {self.run_key}", fontsize=9)
        fig.tight_layout()
        p = Path(path)
        try:
            fig.savefig(p, dpi=100)
        except OSError as exc:
            raise CalibrationError(f"{p}: cannot write the plot ({exc.strerror or exc})") from None
        return p


def _toml_str(text: str) -> str:
    return json.dumps(text, ensure_ascii=False)  # a JSON string is a valid TOML basic string


def _plain(value: Any, where: str) -> Any:
    """``value`` with numpy scalars/arrays turned into Python ones; None (not TOML) is an error."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v, f"{where}.{k}") for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return _plain(value.tolist(), where)
    if isinstance(value, list | tuple):
        return [_plain(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, np.generic):
        return value.item()
    if value is None or not isinstance(value, bool | int | float | str):
        raise CalibrationError(f"{where}: {value!r} cannot be written to TOML (the network's to_dict() must hold "
                               "only tables, lists, numbers, booleans and strings)")
    return value


class _NetworkType(Protocol):
    def fit(self, records: Iterable[tuple[dict[str, int], bool]], prior_count: float = 1.0) -> Any: ...


def _default_network_type() -> Any:
    try:
        from armsearch.robot.bayesnet import CueNetwork
    except ImportError as exc:  # pragma: no cover - the module ships with armsearch
        raise CalibrationError(f"the cue network (armsearch.robot.bayesnet.CueNetwork) cannot be imported: {exc}"
                               ) from exc
    return CueNetwork


def _select_run(store: MeasurementStore, run_key: str | None) -> RunRecord:
    runs = store.runs()
    if run_key is not None:
        return store.run(run_key)
    if len(runs) == 1:
        return runs[0]
    if not runs:
        raise CalibrationError(f"{store.path}: the measurements file holds no run; collect one first")
    listing = "\n".join(f"  {r.run_key} ({r.stored} samples, backend {r.backend}, seed {r.seed})" for r in runs)
    raise CalibrationError(f"{store.path}: {len(runs)} runs are stored; choose one by its key:\n{listing}")


def _geometry(run: RunRecord) -> SearchModel | None:
    """The run's scenario with its detection replaced (only its geometry is used), or None without one."""
    if not run.scenario_toml.strip():
        return None
    try:
        data = tomllib.loads(run.scenario_toml)
        levels = [int(z["level"]) for z in data["zoom"]]
        data["detection"] = {"false_alarm": 0.0, "curve": {str(k): [[0.0, 0.0]] for k in levels}}
        return SearchModel.from_scenario(scenario_from_dict(data, f"scenario of run {run.run_key}"))
    except (tomllib.TOMLDecodeError, KeyError, TypeError, ValueError, ScenarioError) as exc:
        raise CalibrationError(f"run {run.run_key!r}: its stored scenario cannot be read ({exc})") from exc


def _cell_rates(search: SearchModel) -> tuple[dict[tuple[int, float], float], float]:
    """P(a sample is in view at (zoom, distance)) per reachable cell, and P(not in view), under the sampler."""
    p = _Sampler.of(search).pair_probabilities()
    d = view_distances(search)
    rates: dict[tuple[int, float], float] = {}
    levels = search.viewpoints.level
    for level in np.unique(levels):
        rows = levels == level
        dl, pl = d[rows], p[rows]
        ok = ~np.isnan(dl)
        keys = np.round(dl[ok], _DISTANCE_DECIMALS)
        for key in np.unique(keys):
            rates[(int(level), float(key))] = float(pl[ok][keys == key].sum())
    return rates, float(p[np.isnan(d)].sum())


def samples_needed(search: SearchModel, per_cell: int = ADVISED_PER_CELL) -> int:
    """Samples for about ``per_cell`` expected snapshots in every sampled (zoom, distance) cell and out of
    view under the collection scheme (the advice of :func:`fit_detection`'s errors)."""
    rates, out_rate = _cell_rates(search)
    positive = [r for r in (*rates.values(), out_rate) if r > 0]
    return math.ceil(per_cell / min(positive)) if positive else per_cell


def _more_samples(rate: float, total: int) -> str:
    if rate <= 0:
        return "this cell is never sampled by the collection scheme"
    need = math.ceil(ADVISED_PER_CELL / rate)
    return (f"about {rate:.2%} of the samples land there, so collect about {max(need - total, 1)} more samples "
            f"(run the collection again with {need} samples: it resumes) for ~{ADVISED_PER_CELL} there")


def fit_detection(store: MeasurementStore, *, run_key: str | None = None, threshold: float = 0.5,
                  prior: tuple[float, float] = (1.0, 1.0), network_type: Any = None) -> DetectionFit:
    """Fit the detection model from run ``run_key`` (None: the only run of ``store``).

    The cue network (``network_type``, default :class:`armsearch.robot.bayesnet.CueNetwork`) is fitted
    with present = in view; each row's verdict is ``network.posterior(cues) >= threshold``. If no row
    has cues, the stored detector verdicts are used and the network is empty. Per zoom level of the run's
    scenario and per distinct in-view distance: Beta(prior + O1, prior + O2) mean and interval; the
    false-alarm rate from the rows not in view (absent included). Fault rows are skipped. A zoom level,
    a reachable distance or the out-of-view case without data is an error saying how many samples to add.
    """
    if not (isinstance(threshold, int | float) and 0.0 < threshold <= 1.0):
        raise CalibrationError(f"threshold must lie in (0, 1], got {threshold!r}")
    beta_interval(0, 0, prior)  # validates the prior
    run = _select_run(store, run_key)
    rows = store.measurements(run.run_key)
    valid = [m for m in rows if m.fault is None]
    faults = len(rows) - len(valid)
    if not valid:
        raise CalibrationError(f"{store.path}: run {run.run_key!r} holds no snapshot without a fault "
                               f"({len(rows)} rows, {faults} faults); collect samples first")
    verdicts, network, how = _verdicts(valid, threshold, network_type)
    in_view = np.array([m.in_view for m in valid])
    zoom = np.array([m.zoom for m in valid])
    dist = np.array([np.nan if m.distance is None else m.distance for m in valid], dtype=float)
    key = np.round(dist, _DISTANCE_DECIMALS)
    geometry = _geometry(run)
    problems: list[str] = []
    if geometry is not None:
        levels = sorted(int(z.level) for z in geometry.viewpoints.zooms)
        rates, out_rate = _cell_rates(geometry)
    else:
        levels = sorted({int(z) for z in zoom})
        rates, out_rate = {}, float("nan")
    unknown = sorted(set(zoom.tolist()) - set(levels))
    if unknown:
        raise CalibrationError(f"run {run.run_key!r}: rows at zoom level(s) {unknown} that its scenario does not "
                               f"define (levels {levels}); the measurements do not belong to this scenario")
    curves: dict[int, list[CurveStep]] = {}
    seen_counts: dict[int, list[int]] = {}
    for level in levels:
        rows_here = in_view & (zoom == level)
        if not rows_here.any():
            rate = sum(r for (k, _), r in rates.items() if k == level)
            advice = _more_samples(rate, len(rows)) if geometry is not None else "collect more samples"
            problems.append(f"zoom {level}: no in-view snapshot; {advice}")
            continue
        observed = np.unique(key[rows_here])
        reachable = [(d, rate) for (k, d), rate in sorted(rates.items()) if k == level]
        problems += [f"zoom {level}, distance {d:.3g}: no in-view snapshot; {_more_samples(rate, len(rows))}"
                     for d, rate in reachable if d not in observed]
        if geometry is not None and not set(observed.tolist()) <= {d for d, _ in reachable}:
            extra = sorted(set(observed.tolist()) - {d for d, _ in reachable})
            raise CalibrationError(f"run {run.run_key!r}: zoom {level} rows at distance(s) {extra} that no "
                                   "placement of its scenario gives; the measurements do not belong to it")
        cells = [rows_here & (key == d) for d in observed]
        n = np.array([c.sum() for c in cells])
        s = np.array([(c & verdicts).sum() for c in cells])
        mean, low, high = beta_interval(s, n, prior)
        # the step's distance: the largest raw distance of its cell (the curve lookup is inclusive)
        curves[level] = [(float(dist[c].max()), float(a), float(b), float(h), int(k))
                         for c, a, b, h, k in zip(cells, mean, low, high, n, strict=True)]
        seen_counts[level] = [int(x) for x in s]
    out = ~in_view
    if not out.any():
        advice = _more_samples(out_rate, len(rows)) if geometry is not None else "collect more samples"
        problems.append(f"false alarm: no snapshot with the object out of view; {advice}")
    if problems:
        raise CalibrationError(f"{store.path}: run {run.run_key!r} cannot be fitted:\n" +
                               "\n".join(f"  {p}" for p in problems))
    fa_seen = int(np.sum(verdicts[out]))
    fa_mean, fa_low, fa_high = beta_interval(fa_seen, int(out.sum()), prior)
    a, b = (float(x) for x in prior)
    description = (f"Fitted by armsearch calibrate fit from run {run.run_key} ({len(valid)} snapshots, {faults} "
                   f"fault rows skipped): Beta({a:g}, {b:g}) posterior means of P(O1) per zoom and distance, "
                   f"{CONFIDENCE:.0%} intervals in [intervals]; verdicts {how}.")
    return DetectionFit(curves=curves, false_alarm=(float(fa_mean), float(fa_low), float(fa_high), int(out.sum())),
                        network=network, run_key=run.run_key, threshold=float(threshold), prior=(a, b),
                        samples=len(valid), faults=faults, seen_counts=seen_counts, false_alarm_seen=fa_seen,
                        description=description)


def _verdicts(rows: list[Measurement], threshold: float, network_type: Any) -> tuple[np.ndarray, dict[str, Any], str]:
    if not any(m.cues for m in rows):
        return (np.array([bool(m.seen) for m in rows]), {},
                "as stored (the detector reported no cues, so no network was learned)")
    kind = network_type if network_type is not None else _default_network_type()
    network = kind.fit([(dict(m.cues or {}), bool(m.in_view)) for m in rows])
    cache: dict[str, float] = {}
    verdicts = np.empty(len(rows), dtype=bool)
    for i, m in enumerate(rows):
        key = json.dumps(m.cues, sort_keys=True)
        if key not in cache:
            cache[key] = float(network.posterior(dict(m.cues or {})))
        verdicts[i] = cache[key] >= threshold
    return verdicts, dict(network.to_dict()), f"re-derived as network posterior >= {threshold:g}"
