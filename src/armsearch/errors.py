"""The base errors of armsearch: every error a user can fix is an :class:`ArmsearchError`."""

from __future__ import annotations


class ArmsearchError(Exception):
    """Base class of every error armsearch reports to a user (the CLI prints these without a traceback)."""


class ConfigurationError(ArmsearchError, ValueError):
    """A planner or solver option is unknown, of the wrong type or out of range; the message names the
    option and the fix."""


def require_at_least(owner: str, option: str, value: float | None, minimum: float, *,
                     error: type[ConfigurationError] = ConfigurationError, none_means: str | None = None) -> None:
    """Raise ``error`` naming ``owner``'s ``option`` and the fix unless ``value >= minimum``; with
    ``none_means`` (what None stands for, e.g. "no limit") None is accepted too."""
    if value is None and none_means is not None:
        return
    if value is None or not value >= minimum:
        fix = f"give {option} >= {minimum:g}" + (f" or None ({none_means})" if none_means else "")
        raise error(f"{owner}: {option} must be at least {minimum:g}, got {value}; {fix}")


def require_positive(owner: str, option: str, value: float | None, *,
                     error: type[ConfigurationError] = ConfigurationError, none_means: str | None = None) -> None:
    """Raise ``error`` naming ``owner``'s ``option`` and the fix unless ``value > 0`` (None: as in
    :func:`require_at_least`)."""
    if value is None and none_means is not None:
        return
    if value is None or not value > 0:
        fix = f"give {option} > 0" + (f" or None ({none_means})" if none_means else "")
        raise error(f"{owner}: {option} must be positive, got {value}; {fix}")


__all__ = ["ArmsearchError", "ConfigurationError", "require_at_least", "require_positive"]
