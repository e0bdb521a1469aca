"""The eye-in-hand arm of Silaghi and Zheng, "POMDPs for Robotic Arm Search and Reach to Known Objects".

* :mod:`~armsearch.robot.interfaces`: the ``Arm``, ``Camera`` and ``Detector`` protocols a real arm
  plugs into, and their data (poses, intrinsics, pictures, detections, faults);
* :mod:`~armsearch.robot.geometry`: where the lattice lies in the world, what a picture sees of it;
* :mod:`~armsearch.robot.world`: the pybullet world with its clock (a moving object drifts in simulated
  time), built from :mod:`~armsearch.robot.arm` (the Franka Panda: IK moves charged their joint-space
  time, the push), :mod:`~armsearch.robot.camera` (the hand camera, a third-person view),
  :mod:`~armsearch.robot.scene` (a table, a conveyor, a railway gap) and :mod:`~armsearch.robot.bodies`;
* :mod:`~armsearch.robot.armtiming`: the scenario's ``[timing]`` fitted to the arm's moves;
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
