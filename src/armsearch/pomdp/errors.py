"""Errors raised by the generic POMDP core.

Every error carries enough context (file, line, action, state) for a user to find and fix the
cause; none of them is ever "corrected" silently.
"""

from __future__ import annotations

from armsearch.errors import ArmsearchError, ConfigurationError


class ModelError(ArmsearchError, ValueError):
    """A POMDP model is inconsistent: bad shapes, probabilities, names."""


class PlannerOptionError(ConfigurationError, ModelError):
    """A bad planner option where a ModelError was raised before: both ``except`` clauses still catch it."""


class ImpossibleObservation(ArmsearchError, ValueError):  # noqa: N818 (the name users look for)
    """An observation has probability zero under the current belief and action."""

    def __init__(self, action: str, observation: str, detail: str = "") -> None:
        self.action = action
        self.observation = observation
        message = (
            f"observation {observation!r} after action {action!r} has probability 0 under the "
            "current belief: the model says it cannot happen"
        )
        if detail:
            message += f" ({detail})"
        super().__init__(message)


class FormatError(ArmsearchError, ValueError):
    """A model or policy file could not be parsed; names the file and line."""

    def __init__(self, message: str, *, source: str | None = None, line: int | None = None) -> None:
        self.source = source
        self.line = line
        where = ""
        if source is not None:
            where = source
            if line is not None:
                where += f":{line}"
            where += ": "
        elif line is not None:
            where = f"line {line}: "
        super().__init__(where + message)


__all__ = ["ArmsearchError", "ConfigurationError", "FormatError", "ImpossibleObservation", "ModelError",
           "PlannerOptionError"]
