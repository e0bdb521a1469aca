"""When a search stops and what it declares (the scenario's ``[stop]`` table).

* ``zoom1-positive`` (the paper's rule): a positive view at zoom 1 localizes the object; the
  declaration is that view's block. When the scenario gives the object a chance to be absent, the
  search also ends, declaring "absent", once P(absent) >= ``confidence`` (no zoom-1 view can ever
  confirm an absence, so without this an empty table would always run to the budget). For a drifting
  object, "absent" and "gone" (it left the workspace) both leave nothing to push: the search ends once
  P(absent) + P(gone) >= ``confidence``, declaring the likelier of the two.
* ``confidence``: stop once the best declaration is right with probability >= ``confidence``.
* Always: the planner may end the search itself (``stop`` or a declare action), and the search
  ends after ``max_snapshots`` snapshots.

Without a named declaration the search declares the block most likely covered by the object,
P(block covered) = sum of the beliefs of the hypotheses covering it, or "absent" (or "gone") when
that is likelier. The confidence of a declaration is exactly that probability.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from armsearch.search.detection import SEEN
from armsearch.search.footprints import ABSENT
from armsearch.search.motion import GONE
from armsearch.search.structured import SearchModel


@dataclass(frozen=True)
class Declaration:
    """A declared block ``(row, col)``, ``"absent"`` or ``"gone"``, with the probability it is right."""

    target: tuple[int, int] | str
    probability: float

    def as_json(self) -> list[int] | str:
        return list(self.target) if isinstance(self.target, tuple) else self.target


def block_marginals(search: SearchModel, belief: np.ndarray) -> np.ndarray:
    """P(block is covered by the object) for every block, shape (N,)."""
    return search.hypothesis_blocks.T @ belief


def best_declaration(search: SearchModel, belief: np.ndarray) -> Declaration:
    """The block most likely covered, or absent (or gone) when that is likelier."""
    marginals = block_marginals(search, belief)
    block = int(np.argmax(marginals))
    absent = float(belief[search.absent_index])
    gone = 0.0 if search.gone_index is None else float(belief[search.gone_index])
    if gone > max(absent, marginals[block]):
        return Declaration(GONE, gone)
    if absent > marginals[block]:
        return Declaration(ABSENT, absent)
    return Declaration(search.lattice.row_col(block), float(marginals[block]))


def named_declaration(search: SearchModel, belief: np.ndarray, declaration: int) -> Declaration:
    """A declare action's target, with the probability (under ``belief``) that it is right."""
    correct = search.declaration_correct[:, declaration]  # (H,)
    probability = float(belief[correct].sum())
    name = search.declaration_names[declaration].removeprefix("declare-")
    if name in (ABSENT, GONE):
        return Declaration(name, probability)
    if search.declare_target == "block":
        block = search.lattice.index(*_parse_block(name))
        return Declaration(search.lattice.row_col(block), probability)
    placement = search.placements.names.index(name)
    blocks = search.placements.blocks_of(placement)
    return Declaration(search.lattice.row_col(int(blocks[0])), probability)


def _parse_block(name: str) -> tuple[int, int]:
    row, col = name.removeprefix("r").split("c")
    return int(row), int(col)


def truth_json(search: SearchModel, hypothesis: int) -> list[list[int]] | str:
    """The true placement as its list of blocks ``[[row, col], ...]``, or ``"absent"`` / ``"gone"``."""
    if hypothesis == search.absent_index:
        return ABSENT
    if hypothesis == search.gone_index:
        return GONE
    placement = int(search.motion.placement[hypothesis])
    return [list(map(int, search.lattice.row_col(int(b)))) for b in search.placements.blocks_of(placement)]


def is_correct(search: SearchModel, declaration: Declaration, hypothesis: int) -> bool:
    """A block declaration is right when the true placement covers it; absent (gone) when it is absent (gone)."""
    if declaration.target == ABSENT:
        return hypothesis == search.absent_index
    if declaration.target == GONE:
        return hypothesis == search.gone_index
    if hypothesis in (search.absent_index, search.gone_index):
        return False
    block = search.lattice.index(*declaration.target)
    placement = int(search.motion.placement[hypothesis])
    return bool(block in set(search.placements.blocks_of(placement).tolist()))


def rule_stop(search: SearchModel, belief: np.ndarray, viewpoint: int, observation: int) -> Declaration | None:
    """The declaration the scenario's stop rule makes after this snapshot, or None to go on."""
    scenario = search.scenario
    rule = scenario.stop.rule if scenario is not None else "zoom1-positive"
    confidence = scenario.stop.confidence if scenario is not None else 0.95
    if rule == "zoom1-positive":
        lowest = int(np.min(search.viewpoints.level))
        if observation == SEEN and int(search.viewpoints.level[viewpoint]) == lowest:
            block = int(search.viewpoints.centre[viewpoint])
            probability = float(block_marginals(search, belief)[block])
            return Declaration(search.lattice.row_col(block), probability)
        absent = float(belief[search.absent_index])
        gone = 0.0 if search.gone_index is None else float(belief[search.gone_index])
        if absent + gone < confidence:
            return None
        return Declaration(ABSENT, absent) if absent >= gone else Declaration(GONE, gone)
    declaration = best_declaration(search, belief)
    return declaration if declaration.probability >= confidence else None
