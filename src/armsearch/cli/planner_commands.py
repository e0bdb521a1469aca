"""``armsearch planners``: the planner registry, one line per planner with its options and measured standing."""

from __future__ import annotations

from rich.markup import escape

from armsearch.cli.common import JsonOption, app, out, print_json, user_errors
from armsearch.planners.registry import REGISTRY, PlannerEntry

#: How ``armsearch planners`` shows an entry's use of the offline policy.
POLICY_NOTES = {"needs": "needs the offline policy", "uses": "uses the offline policy when given", "no": ""}


def _options(entry: PlannerEntry) -> str:
    return ", ".join(f"{o.name}: {o.type_name} = {o.default!r}" for o in entry.options) or "none"


@app.command()
@user_errors
def planners(as_json: JsonOption = False) -> None:
    """The planners, one line each with their options and their measured standing against greedy."""
    for entry in REGISTRY.values():
        notes = "; ".join(n for n in (POLICY_NOTES[entry.offline_policy],
                                      f"needs pip install armsearch[{entry.requires}]" if entry.requires else "")
                          if n)
        style = "red" if entry.loses_to_greedy else "green" if entry.verdict == "beats greedy" else "dim"
        out.print(f"[bold]{entry.name:<15}[/] {escape(entry.summary)}{f' ({escape(notes)})' if notes else ''}",
                  soft_wrap=True)
        out.print(f"{'':<16}[{style}]{escape(entry.verdict)}[/]: {escape(entry.standing)}", soft_wrap=True)
        out.print(f"{'':<16}[dim]options: {escape(_options(entry))}[/]", soft_wrap=True)
    out.print("[dim]give options after the name, e.g. armsearch.evaluate(search, "
              "['rollout@wrong_penalty=10', 'greedy'])[/]")
    if as_json:
        print_json({"planners": [entry.to_json() for entry in REGISTRY.values()]})
