"""The eye-in-hand arm of Silaghi and Zheng, "POMDPs for Robotic Arm Search and Reach to Known Objects".

* :mod:`~armsearch.robot.interfaces`: the ``Arm``, ``Camera`` and ``Detector`` protocols a real arm
  plugs into, and their data (poses, intrinsics, pictures, detections, faults);
* :mod:`~armsearch.robot.geometry`: where the lattice lies in the world, what a picture sees of it;
* :mod:`~armsearch.robot.world`: the pybullet world (Franka Panda, hand camera, table, box, distractors);
* :mod:`~armsearch.robot.detector` and :mod:`~armsearch.robot.bayesnet`: the colour/size/shape
  detector and the Bayesian network that turns its cues into a confidence;
* :mod:`~armsearch.robot.calibration`: measurements to SQLite, the detection model fitted from them;
* :mod:`~armsearch.robot.executive` and :mod:`~armsearch.robot.runlog`: search, log, faults, reach.

Only the protocols are imported here; the pybullet and OpenCV modules load when used.
"""

from armsearch.robot.interfaces import (
    Arm,
    ArmFault,
    Camera,
    CameraFault,
    CameraImage,
    CameraPose,
    Detection,
    Detector,
    DetectorFault,
    Intrinsics,
    ReachResult,
    RobotError,
    UnreachablePose,
)

__all__ = ["Arm", "ArmFault", "Camera", "CameraFault", "CameraImage", "CameraPose", "Detection", "Detector",
           "DetectorFault", "Intrinsics", "ReachResult", "RobotError", "UnreachablePose"]
