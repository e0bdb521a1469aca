"""The ``armsearch`` command line: thin commands that parse, call the library and print.

Every command with ``--json`` prints one JSON object as its last line of standard output; progress
and warnings go to standard error. Errors a user can fix are printed as one line, exit code 2.
"""

from __future__ import annotations

from armsearch.cli import evaluate_commands, pomdp_commands, search_commands  # noqa: F401  (they register the commands)
from armsearch.cli.common import app

__all__ = ["app", "main"]


def main() -> None:  # pragma: no cover - console entry point
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
