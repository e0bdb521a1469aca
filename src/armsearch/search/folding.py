"""Viewpoint tables folded over the drift: what a snapshot will see, in terms of the belief now.

A planner scores every viewpoint v from the belief b at the last picture, but for a drifting object
(:mod:`armsearch.search.motion`) the picture at v is taken after the interval tau(p, v) from the
camera pose p (:meth:`SearchModel.interval_s`). For any table X[v, h'] over the hypotheses at the
picture (the likelihood excess D, its entropy excess, the in-view indicator), the expectation at the
picture is linear in b:

    sum_h' predict(b, tau(p, v))[h'] X[v, h'] = sum_h b[h] X_p[v, h],
    X_p[v, h] = sum_h' T_{tau(p, v)}[h, h'] X[v, h']                     (the view pulled back)

so one dense (V, H) table per pose turns every per-viewpoint score into a matrix product, as for a
static object (where X_p = X). :class:`FoldedTable` keeps the table of every pose it was asked for
(at most V + 1 of them); :func:`shared` gives the planners of one search model the same ones.
"""

from __future__ import annotations

import weakref
from collections.abc import Callable

import numpy as np
import scipy.sparse as sp

from armsearch.search.structured import SearchModel

_SHARED: weakref.WeakKeyDictionary[SearchModel, dict[str, FoldedTable]] = weakref.WeakKeyDictionary()


def shared(search: SearchModel, name: str, table: Callable[[], sp.sparray | np.ndarray]) -> FoldedTable:
    """The :class:`FoldedTable` called ``name`` of ``search`` (built from ``table()`` the first time), shared
    by every planner of that model so that each pose's table is folded once per process."""
    tables = _SHARED.setdefault(search, {})
    if name not in tables:
        tables[name] = FoldedTable(search, table())
    return tables[name]


class FoldedTable:
    """A table X[v, h] (sparse or dense, rows = ``viewpoints``, default all, or several such tables stacked)
    folded over each pose's drift.

    ``at(pose)`` gives X_p of the module docstring as a dense (rows, H) array (for a static object the
    table itself, unchanged); ``dot(beliefs, poses)`` the scores sum_h b[h] X_p[v, h] of rows of
    beliefs, (n, rows).
    """

    def __init__(self, search: SearchModel, table: sp.sparray | np.ndarray,
                 viewpoints: np.ndarray | None = None) -> None:
        self.search = search
        self.table = table
        self.viewpoints = None if viewpoints is None else np.asarray(viewpoints, dtype=np.int64)
        self._dense: np.ndarray | None = None
        self._cache: dict[int, np.ndarray] = {}

    def at(self, pose: int) -> np.ndarray | sp.sparray:
        if self.search.is_static:
            return self.table
        found = self._cache.get(pose)
        if found is not None:
            return found
        if self._dense is None:
            self._dense = self.table.toarray() if sp.issparse(self.table) else np.asarray(self.table, dtype=float)
        seconds = self.search.interval_s(pose, self.viewpoints)
        if seconds.size != self._dense.shape[0]:  # stacked tables: rows repeat the viewpoints
            seconds = np.tile(seconds, self._dense.shape[0] // seconds.size)
        folded = self.search.motion.pull_back(self._dense, seconds)
        self._cache[pose] = folded
        return folded

    def dot(self, beliefs: np.ndarray, poses: np.ndarray) -> np.ndarray:
        """sum_h b_i[h] X_{poses[i]}[v, h] for rows of beliefs (n, H), shape (n, rows)."""
        b = np.atleast_2d(np.asarray(beliefs, dtype=float))
        poses = np.broadcast_to(np.asarray(poses), (b.shape[0],))
        if self.search.is_static:
            return np.asarray(self.table @ b.T).T
        out = np.empty((b.shape[0], self.table.shape[0]))
        for pose in np.unique(poses):
            rows = np.flatnonzero(poses == pose)
            out[rows] = b[rows] @ self.at(int(pose)).T
        return out
