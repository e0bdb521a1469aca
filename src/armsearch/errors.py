"""The base errors of armsearch: every error a user can fix is an :class:`ArmsearchError`."""

from __future__ import annotations


class ArmsearchError(Exception):
    """Base class of every error armsearch reports to a user (the CLI prints these without a traceback)."""


class ConfigurationError(ArmsearchError, ValueError):
    """A planner or solver option is unknown, of the wrong type or out of range; the message names the
    option and the fix."""


__all__ = ["ArmsearchError", "ConfigurationError"]
