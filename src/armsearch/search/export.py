"""Standard-POMDP files of a scenario, for external solvers (APPL SARSOP, pomdp-solve).

Only the declare reward (POMDP-IR) is a standard POMDP: the paper's mode reward depends on the
belief, which no ``.pomdp`` or POMDPX file can hold.

* ``.pomdp``: the camera-in-action form when motion is free, else the camera-in-state form.
* POMDPX: the camera-in-state form with the camera pose as a fully observed variable ``camera`` and
  the hypothesis as the hidden variable ``target`` (mixed observability, as APPL SARSOP exploits):
  :func:`armsearch.search.factored.factored_camera_in_state`.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Literal

from armsearch.pomdp.cassandra import write_pomdp
from armsearch.pomdp.errors import ModelError
from armsearch.pomdp.model import TabularPOMDP
from armsearch.pomdp.pomdpx import write_pomdpx
from armsearch.search.factored import factored_camera_in_state, require_declare
from armsearch.search.offline import build_tabular
from armsearch.search.structured import SearchModel

ExportFormat = Literal["pomdp", "pomdpx"]


def export_scenario(search: SearchModel, path: str | Path, file_format: ExportFormat) -> TabularPOMDP:
    """Write the scenario's standard-POMDP form; returns the model written."""
    require_declare(search)
    if file_format == "pomdp":
        # ``done`` is absorbing with zero reward: the files need no terminal mask (which they cannot hold)
        model = dataclasses.replace(build_tabular(search).pomdp, terminal=None)
        write_pomdp(model, path)
    elif file_format == "pomdpx":
        model, factors = factored_camera_in_state(search)
        write_pomdpx(model, path, factors=factors)
    else:
        raise ModelError(f"unknown export format {file_format!r}; use pomdp or pomdpx")
    return model


__all__ = ["ExportFormat", "export_scenario"]
