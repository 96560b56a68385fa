"""uw_manipulator: two-link underwater arm, SMC/FSMC control, ROS 2 nodes, bags and reports.

The names below import without ROS (no rclpy); the ROS nodes live in ``uw_manipulator.nodes``.
They are loaded on first use (PEP 562), so importing a submodule, such as a node's entry
point, does not pull in scipy, scikit-fuzzy and numba first.
"""

from uw_manipulator import _lazy

__version__ = "0.1.0"

#: Public name -> the submodule that defines it.
_EXPORTS = {
    "ArmModel": "model", "ArmParams": "params", "in_air": "params",
    "Trajectory": "trajectories", "SinusoidTrajectory": "trajectories",
    "ConstantTrajectory": "trajectories", "QuinticTrajectory": "trajectories",
    "SECTION41": "trajectories", "SECTION42": "trajectories",
    "Controller": "controllers", "SMC": "controllers", "BoundaryLayerSMC": "controllers",
    "FSMC": "controllers", "ComputedTorquePD": "controllers", "CONTROLLERS": "controllers",
    "FuzzyEngine": "fuzzy", "FuzzySpec": "fuzzy", "PlantStepper": "simulator",
    "SimResult": "simulator", "simulate": "simulator", "summarize": "metrics",
}

__all__ = [*_EXPORTS, "__version__"]


__getattr__, __dir__ = _lazy.exports(__name__, _EXPORTS, globals())
