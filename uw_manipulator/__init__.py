"""uw_manipulator: two-link underwater arm, SMC/FSMC control, ROS 2 nodes, bags and reports.

The names below import without ROS (no rclpy); the ROS nodes live in ``uw_manipulator.nodes``.
"""

from uw_manipulator.controllers import (CONTROLLERS, FSMC, SMC, BoundaryLayerSMC,
                                        ComputedTorquePD, Controller)
from uw_manipulator.fuzzy import FuzzyEngine, FuzzySpec
from uw_manipulator.metrics import summarize
from uw_manipulator.model import ArmModel
from uw_manipulator.params import ArmParams, in_air
from uw_manipulator.simulator import PlantStepper, SimResult, simulate
from uw_manipulator.trajectories import (SECTION41, SECTION42, ConstantTrajectory,
                                         QuinticTrajectory, SinusoidTrajectory, Trajectory)

__version__ = "0.1.0"

__all__ = [
    "ArmModel", "ArmParams", "in_air", "Trajectory", "SinusoidTrajectory", "ConstantTrajectory",
    "QuinticTrajectory", "SECTION41", "SECTION42", "Controller", "SMC", "BoundaryLayerSMC",
    "FSMC", "ComputedTorquePD", "CONTROLLERS", "FuzzyEngine", "FuzzySpec", "PlantStepper",
    "SimResult", "simulate", "summarize", "__version__",
]
