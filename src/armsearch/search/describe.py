"""What a scenario amounts to: sizes per formulation, distance classes, Num(i, d), the detection table."""

from __future__ import annotations

from typing import Any

import numpy as np

from armsearch.search.lattice import checkerboard, distance_classes, num_at_distance
from armsearch.search.structured import SearchModel
from armsearch.search.tabular import _final_names

#: Number of named distance classes (d1..d4; everything farther is d5, "far").
NAMED_CLASSES = 4


def formulation_sizes(search: SearchModel) -> dict[str, dict[str, int]]:
    """States, actions and observations of both tabular formulations (computed, not built)."""
    n_h, n_v = search.n_hypotheses, search.n_viewpoints
    n_actions = n_v + len(_final_names(search))
    return {
        "camera-in-action": {"states": n_h + 1, "actions": n_actions, "observations": 2},
        "camera-in-state": {"states": n_h * (n_v + 1) + 1, "actions": n_actions, "observations": 2},
    }


def in_view_distances(search: SearchModel) -> tuple[float, ...]:
    """Every distance between a view centre and a block inside the largest view, nearest first."""
    radius = (int(np.max(search.viewpoints.view_blocks)) - 1) // 2
    offsets = np.arange(radius + 1)
    squared = np.unique(offsets[:, None] ** 2 + offsets[None, :] ** 2)
    return tuple(float(np.sqrt(q)) for q in squared)


def describe(search: SearchModel) -> dict[str, Any]:
    """A JSON-ready description of the scenario's model."""
    lattice = search.lattice
    row = lattice.rows // 2
    col = lattice.cols // 2 - ((lattice.rows // 2 + lattice.cols // 2) % 2 if lattice.cols > 1 else 0)
    centre = (row, col)  # a central block on the checkerboard colour 0
    classes = distance_classes(lattice, NAMED_CLASSES)
    paper_classes = distance_classes(lattice, NAMED_CLASSES, blocks=checkerboard(lattice))
    black = checkerboard(lattice)
    by_level: dict[int, dict[str, Any]] = {}
    levels = np.asarray(search.viewpoints.level)
    for zoom in sorted(set(levels.tolist())):
        view = int(np.asarray(search.viewpoints.view_blocks)[levels == zoom][0])
        height = float(np.asarray(search.viewpoints.height_m)[levels == zoom][0])
        distances = in_view_distances(search)
        p_seen = [float(search.detection.p_seen(zoom, d)) for d in distances]
        by_level[zoom] = {
            "view_blocks": view, "height_m": height, "viewpoints": int(np.count_nonzero(levels == zoom)),
            "p_seen_by_distance": {f"{d:.4g}": p for d, p in zip(distances, p_seen, strict=True)},
            "curve": [list(step) for step in search.detection.curve(zoom)],
        }
    return {
        "name": search.name,
        "lattice": {"rows": lattice.rows, "cols": lattice.cols, "block_m": lattice.block_m},
        "placements": search.placements.n_placements,
        "hypotheses": search.n_hypotheses,
        "viewpoints": search.n_viewpoints,
        "formulations": formulation_sizes(search),
        "reward": search.reward_kind,
        "distance_classes": {f"d{k + 1}": d for k, d in enumerate(classes)} | {"d5": "far"},
        "distance_classes_checkerboard": {f"d{k + 1}": d for k, d in enumerate(paper_classes)} | {"d5": "far"},
        "num_at_distance": {
            "block": list(centre),
            "all_blocks": {f"d{k + 1}": num_at_distance(lattice, centre, d) for k, d in enumerate(classes)},
            "checkerboard": {f"d{k + 1}": num_at_distance(lattice, centre, d, blocks=black)
                             for k, d in enumerate(paper_classes)},
        },
        "false_alarm": search.detection.false_alarm,
        "detection": by_level,
        "motion": search.motion.describe(),
        "timing": timing_summary(search),
        "notes": list(search.notes),
    }


def timing_summary(search: SearchModel) -> dict[str, Any]:
    """The seconds of a snapshot, and the shortest and longest interval between two pictures."""
    t = search.timing
    intervals = search.interval_s(np.arange(search.n_viewpoints))
    return {"camera_speed_m_s": t.camera_speed_m_s, "settle_s": t.settle_s, "capture_s": t.capture_s,
            "detect_s": t.detect_s, "decision_s": "measured" if t.decision_s is None else t.decision_s,
            "given": t.given, "interval_s_min": float(intervals.min()), "interval_s_max": float(intervals.max())}
