"""flexsync: consensus of networked flexible-joint robots over delayed channels."""

from flexsync.controllers import PaperController, proposition1, proposition2
from flexsync.network import Graph
from flexsync.presets import PAPER_DELAYS, paper_scenario, ring_scenario
from flexsync.result import Result, SimulationError, load_result
from flexsync.robots import Robots, paper_robots
from flexsync.scenario import Scenario
from flexsync.simulate import simulate

__version__ = "0.1.0"

__all__ = [
    "Graph",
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
