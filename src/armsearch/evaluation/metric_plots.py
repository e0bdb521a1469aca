"""Plots of an evaluation (matplotlib, Agg backend), from a list of :class:`EpisodeRecord`.

* ``snapshots_cdf.png``: the empirical CDF of the snapshots per episode, one step curve per planner;
* ``success_by_budget.png``: for every snapshot budget k, the fraction of episodes a planner ended
  with a right declaration after at most k snapshots (its curve ends at its success rate);
* ``travel.png``: the camera travel per episode, one box per planner (whiskers at 1.5 IQR, mean as a dot).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from armsearch.evaluation.metrics import EpisodeRecord, MetricsError, planner_names

PLOT_FILES: tuple[str, ...] = ("snapshots_cdf.png", "success_by_budget.png", "travel.png")


def _groups(records: Sequence[EpisodeRecord]) -> dict[str, list[EpisodeRecord]]:
    if not records:
        raise MetricsError("no episode records to plot")
    groups: dict[str, list[EpisodeRecord]] = {name: [] for name in planner_names(records)}
    for record in records:
        groups[record.planner].append(record)
    return groups


def _save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def empirical_cdf(values: Sequence[float] | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sorted distinct values x and P(X <= x) at each."""
    x = np.asarray(values, dtype=float)
    distinct, counts = np.unique(x, return_counts=True)
    return distinct, np.cumsum(counts) / x.size


def success_by_budget(records: Sequence[EpisodeRecord], budgets: np.ndarray) -> np.ndarray:
    """For each budget k, the fraction of ``records`` that are correct with ``snapshots <= k``."""
    snapshots = np.array([r.snapshots for r in records], dtype=float)
    correct = np.array([r.correct for r in records], dtype=bool)
    if snapshots.size == 0:
        raise MetricsError("no episode records to count")
    right = np.sort(snapshots[correct])
    return np.searchsorted(right, np.asarray(budgets, dtype=float), side="right") / snapshots.size


def _label_fractions(ax: Axes, xlabel: str, ylabel: str, title: str) -> None:
    """Labels, a [0, 1] fraction axis, grid and legend of a per-planner step plot."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_ylim(0.0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title(title)


def plot_snapshots_cdf(records: Sequence[EpisodeRecord], path: str | Path) -> Path:
    """The empirical CDF of snapshots per episode, per planner."""
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for name, group in _groups(records).items():
        x, p = empirical_cdf([r.snapshots for r in group])
        ax.step(np.concatenate([[0.0], x]), np.concatenate([[0.0], p]), where="post", label=name)
    _label_fractions(ax, "snapshots per episode", "fraction of episodes with at most that many",
                     "snapshots: empirical CDF")
    return _save(fig, path)


def plot_success_by_budget(records: Sequence[EpisodeRecord], path: str | Path) -> Path:
    """Success rate as a function of the snapshot budget k, per planner."""
    groups = _groups(records)
    top = max(r.snapshots for r in records)
    budgets = np.arange(0, top + 1)
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for name, group in groups.items():
        ax.step(budgets, success_by_budget(group, budgets), where="post", label=name)
    _label_fractions(ax, "snapshot budget k", "fraction right with at most k snapshots",
                     "success rate by snapshot budget")
    return _save(fig, path)


def plot_travel(records: Sequence[EpisodeRecord], path: str | Path) -> Path:
    """The camera travel per episode: one box per planner, the mean as a dot."""
    groups = _groups(records)
    data = [np.array([r.travel_m for r in group], dtype=float) for group in groups.values()]
    fig, ax = plt.subplots(figsize=(max(4.0, 1.3 * len(data) + 2.0), 4.2))
    positions = np.arange(1, len(data) + 1)
    ax.boxplot(data, positions=positions, widths=0.6)
    ax.plot(positions, [d.mean() for d in data], "o", color="tab:red", label="mean")
    ax.set_xticks(positions, list(groups))
    ax.set_ylabel("camera travel per episode (m)")
    ax.grid(alpha=0.3, axis="y")
    ax.legend()
    ax.set_title("camera travel")
    return _save(fig, path)


def save_evaluation_plots(records: Sequence[EpisodeRecord], directory: str | Path) -> list[Path]:
    """Write the three plots of :data:`PLOT_FILES` into ``directory`` (created if needed)."""
    directory = Path(directory)
    cdf, success, travel = (directory / name for name in PLOT_FILES)
    return [plot_snapshots_cdf(records, cdf), plot_success_by_budget(records, success), plot_travel(records, travel)]


__all__ = ["PLOT_FILES", "empirical_cdf", "plot_snapshots_cdf", "plot_success_by_budget", "plot_travel",
           "save_evaluation_plots", "success_by_budget"]
