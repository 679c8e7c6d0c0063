"""flexsync: consensus of networked flexible-joint robots over delayed channels."""

from flexsync.arms import PlanarArms, two_link_arm
from flexsync.channels import ConstantDelay, Sampled, SineDelay, SwitchingDelay
from flexsync.citations import cite
from flexsync.controllers import (
    MotorPD,
    PaperController,
    RigidConsensus,
    proposition1,
    proposition2,
)
from flexsync.history import PastFunction, PastState
from flexsync.network import Graph
from flexsync.presets import PAPER_DELAYS, arm_scenario, paper_scenario, ring_scenario
from flexsync.result import Result, SimulationError, load_result
from flexsync.robots import Robots, paper_robots
from flexsync.scenario import Scenario
from flexsync.simulate import simulate

__version__ = "0.2.0"


def sweep(*args, **kwargs):
    """Run a sweep or Monte Carlo study; see :func:`flexsync.sweeps.sweep`.

    (Imported on first use: Dask and pandas are not needed to simulate.)
    """
    from flexsync.sweeps import sweep as run_sweep

    return run_sweep(*args, **kwargs)


def tune(*args, **kwargs):
    """Design gains that maximise the worst certified rate over delays; see
    :func:`flexsync.stability.tune`.

    (Imported on first use, with :mod:`flexsync.stability`.)
    """
    from flexsync.stability import tune as design

    return design(*args, **kwargs)


__all__ = [
    "ConstantDelay",
    "MotorPD",
    "RigidConsensus",
    "Sampled",
    "SineDelay",
    "SwitchingDelay",
    "sweep",
    "tune",
    "Graph",
    "PastState",
    "PastFunction",
    "PlanarArms",
    "arm_scenario",
    "cite",
    "two_link_arm",
    "PAPER_DELAYS",
    "PaperController",
    "Result",
    "Robots",
    "Scenario",
    "SimulationError",
    "load_result",
    "paper_robots",
    "paper_scenario",
    "proposition1",
    "proposition2",
    "ring_scenario",
    "simulate",
]
