"""pybullet, imported without the build-time banner it prints on standard output (from C).

Standard output carries results (the CLI's ``--json`` line), so the banner is sent to the null device
while the module loads.
"""

from __future__ import annotations

import os
import sys
from types import ModuleType


def _quiet_import() -> tuple[ModuleType, ModuleType]:
    """(pybullet, pybullet_data), with file descriptor 1 on the null device during the import."""
    sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:  # no real stdout file descriptor (e.g. captured output): import as is
        import pybullet
        import pybullet_data
        return pybullet, pybullet_data
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 1)
            import pybullet
            import pybullet_data
    finally:
        os.dup2(saved, 1)
        os.close(saved)
    return pybullet, pybullet_data


p, pybullet_data = _quiet_import()
