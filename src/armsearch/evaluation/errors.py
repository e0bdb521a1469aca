"""The error of the evaluation layer: raise or catch :class:`EvaluationError`."""

from __future__ import annotations

from armsearch.pomdp.errors import ArmsearchError


class EvaluationError(ArmsearchError, RuntimeError):
    """An evaluation cannot run as asked, or a planner failed during one."""


__all__ = ["EvaluationError"]
