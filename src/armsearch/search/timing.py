"""Robot time of a search: how long each snapshot takes (the scenario's ``[timing]`` table).

Silaghi and Zheng, "POMDPs for Robotic Arm Search and Reach to Known Objects", ask to optimize "the
number of movements, speed of localization, and certainty of result". A snapshot costs robot time:

    decision (the planner's own thinking) -> travel (camera speed) -> settle -> capture -> detect

The object is seen where it is when the picture is taken, at the start of ``capture``. The time
between two consecutive pictures (the *interval* the object drifts over) is therefore

    interval(p, v) = lag(p) + decision + travel(p, v) / camera_speed + settle,
    lag(p) = capture + detect after a snapshot at p, 0 at the home pose (the start of the search).

``decision_s`` is either a fixed number of seconds charged per decision (reproducible runs) or
``"measured"``: the search charges the processor time of each ``plan`` call (what it would take on
a computer of its own; a busy machine does not inflate it), and the planners' own model of the
future assumes none.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from armsearch.pomdp.errors import ModelError

MEASURED = "measured"


@dataclass(frozen=True)
class Timing:
    """Seconds of each stage of a snapshot; ``given`` says whether the scenario set them."""

    camera_speed_m_s: float = 0.25
    settle_s: float = 0.2
    capture_s: float = 0.1
    detect_s: float = 0.05
    #: Seconds charged per decision; None: the measured processor time (the model assumes 0).
    decision_s: float | None = None
    given: bool = False

    def __post_init__(self) -> None:
        if not (np.isfinite(self.camera_speed_m_s) and self.camera_speed_m_s > 0):
            raise ModelError(f"timing.camera_speed_m_s must be a positive number, got {self.camera_speed_m_s}")
        for name in ("settle_s", "capture_s", "detect_s"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ModelError(f"timing.{name} must be a number of seconds >= 0, got {value}")
        if self.decision_s is not None and not (np.isfinite(self.decision_s) and self.decision_s >= 0):
            raise ModelError(f"timing.decision_s must be {MEASURED!r} or seconds >= 0, got {self.decision_s}")

    @property
    def lag_s(self) -> float:
        """Seconds from a picture to the end of its detection (capture + detect)."""
        return self.capture_s + self.detect_s

    @property
    def model_decision_s(self) -> float:
        """Seconds per decision the planning model assumes (0 when measured)."""
        return 0.0 if self.decision_s is None else self.decision_s

    def travel_s(self, distance_m: float | np.ndarray) -> float | np.ndarray:
        """Seconds to move the camera ``distance_m`` metres."""
        return np.asarray(distance_m) / self.camera_speed_m_s if np.ndim(distance_m) else \
            float(distance_m) / self.camera_speed_m_s

    def decision_charge(self, measured_s: float) -> float:
        """Seconds a decision that took ``measured_s`` of processor time costs the robot."""
        return float(measured_s) if self.decision_s is None else self.decision_s
