"""The one planner interface: a belief over hypotheses and the camera pose in, the next decision out."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from armsearch.pomdp.errors import ModelError
from armsearch.search.onestep import travel_from
from armsearch.search.structured import SearchModel

#: Relative tolerance under which two scores count as tied (ties go to the shorter camera travel).
TIE_TOLERANCE = 1e-9


@dataclass(frozen=True)
class Decision:
    """Take snapshot ``viewpoint``, or end the search (``viewpoint is None``).

    An ending may name a declaration (an index into ``SearchModel.declaration_names``); without one
    the executive declares the most probable block or "absent" (see ``search.stopping``).
    """

    viewpoint: int | None = None
    declaration: int | None = None

    @property
    def is_final(self) -> bool:
        return self.viewpoint is None


class Planner(Protocol):
    """Anything that chooses the next snapshot (or the end of the search)."""

    name: str

    def reset(self) -> None:
        """Forget everything about the previous episode."""

    def plan(self, belief: np.ndarray, pose: int) -> Decision:
        """The decision at ``belief`` (over hypotheses, shape (H,)) with the camera at ``pose``
        (``search.HOME`` or a viewpoint index)."""
        ...


def normalized_belief(search: SearchModel, belief: np.ndarray) -> np.ndarray:
    """``belief`` (H,) divided by its sum; a ModelError unless it is finite, >= 0 and not all zero."""
    b = np.asarray(belief, dtype=float)
    if b.shape != (search.n_hypotheses,):
        raise ModelError(f"{search.name}: a belief over hypotheses needs {search.n_hypotheses} entries, "
                         f"got shape {b.shape}")
    total = b.sum()
    if not total > 0 or np.any(b < 0) or not np.all(np.isfinite(b)):
        raise ModelError(f"{search.name}: a belief must be finite, >= 0 and not all zero")
    return b / total


def best_viewpoint(scores: np.ndarray, search: SearchModel, pose: int, viewpoints: np.ndarray | None = None) -> int:
    """Position of the highest score; among (near) ties (:data:`TIE_TOLERANCE`), the shortest travel from
    ``pose`` to ``viewpoints[position]`` (default: position = viewpoint), then the first."""
    top = scores.max()
    tied = np.flatnonzero(scores >= top - TIE_TOLERANCE * max(abs(top), 1e-300))
    if tied.size == 1:
        return int(tied[0])
    ids = tied if viewpoints is None else viewpoints[tied]
    return int(tied[np.argmin(travel_from(search, pose, ids))])
