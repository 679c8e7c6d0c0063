"""Control laws: the paper's Propositions 1 and 2, and baselines to compare against.

A controller is a small frozen dataclass of gains with ``n_states`` (controller states
per joint), ``connectivity`` (what the graph must satisfy) and ``resolve(N, n)`` (gains
as ``(N, n)`` arrays); its dynamics are elementwise functions of the robot's state and
of the weighted consensus error of the packets it receives
(:func:`flexsync.closedloop.closed_loop_dynamics`), shared by the NumPy reference and
the compiled kernel. User-written controllers subclass
:class:`~flexsync.controllers.custom.CustomController` and are compiled into every solver.
"""

from flexsync.controllers.baselines import MotorPD, RigidConsensus
from flexsync.controllers.custom import CustomController
from flexsync.controllers.paper import PaperController, proposition1, proposition2

__all__ = [
    "CustomController",
    "MotorPD",
    "PaperController",
    "RigidConsensus",
    "proposition1",
    "proposition2",
]
