"""The ``armsearch`` command line: thin commands that parse, call the library and print.

Every command with ``--json`` prints one JSON object as its last line of standard output; progress
and warnings go to standard error. Errors a user can fix are printed as one line, exit code 2.
"""

from __future__ import annotations

from armsearch.cli import (  # noqa: F401  (they register the commands)
    evaluate_commands,
    planner_commands,
    pomdp_commands,
    robot_commands,
    search_commands,
)
from armsearch.cli.common import app

app.add_typer(robot_commands.calibrate_app, name="calibrate")

__all__ = ["app", "main"]


def main() -> None:  # pragma: no cover - console entry point
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
