"""A scenario: robots, network, delays, controller and initial state, validated once."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from flexsync._equality import same
from flexsync._validation import as_agent_joint_array, int_at_least
from flexsync.arms import PlanarArms
from flexsync.channels import Channel
from flexsync.controllers.baselines import MotorPD, RigidConsensus
from flexsync.controllers.custom import CustomController, check_law
from flexsync.controllers.paper import PaperController
from flexsync.history import PastFunction, PastState, check_history
from flexsync.network import Graph, resolve_delays
from flexsync.robots import Robots

__all__ = ["Scenario"]

#: Controller types the simulator runs.
CONTROLLERS = (PaperController, RigidConsensus, MotorPD, CustomController)


@dataclass(frozen=True, eq=False)
class Scenario:
    """Everything that defines one closed-loop experiment.

    Parameters
    ----------
    plant : Robots or PlanarArms
        The true robots that are simulated: one-joint-model robots, or n-joint planar
        flexible arms (:mod:`flexsync.arms`; under the paper's controller or a
        baseline, see :mod:`flexsync.armloop`).
    graph : Graph
        Who hears whom; ``graph.n_agents`` must equal ``plant.n_agents``.
    controller : PaperController, RigidConsensus or MotorPD
        The control law and its gains.
    q1_0 : array
        Initial link angles [rad], scalar, ``(N,)`` or ``(N, n)``.
    delays : float, mapping or array
        Channel delays [s], in any form :func:`~flexsync.network.resolve_delays`
        accepts; stored per channel. Unknown to the controller.
    model : Robots or PlanarArms, optional
        The controller's nominal model, of the plant's type; defaults to the plant
        (no uncertainty).
    q2_0 : array, optional
        Initial motor angles [rad]; default: the link angles (springs relaxed).
    dq1_0, dq2_0 : array, optional
        Initial link and motor velocities [rad/s]; default 0.
    channels : Channel, mapping or sequence, optional
        Channels other than a constant delay (:mod:`flexsync.channels`): one for every
        channel, a mapping ``{(sender, receiver): Channel}`` for some, or one per
        channel (``None`` entries keep the constant delay). Stored per channel.
    history : {"rest", "model"}, PastState or PastFunction
        What the robots sent before ``t = 0`` (:mod:`flexsync.history`): by default
        they rested at their initial link angles and sent ``(q1(0), 0, 0, 0)``;
        ``"model"`` takes the jet's last two entries from the nominal model at that
        resting state; a :class:`~flexsync.history.PastState` gives a constant past
        state per robot, a :class:`~flexsync.history.PastFunction` one that varies in
        time.
    name : str
        A label carried into results.
    """

    plant: Robots | PlanarArms
    graph: Graph
    controller: PaperController | RigidConsensus | MotorPD
    q1_0: np.ndarray
    delays: np.ndarray = 0.0
    model: Robots | PlanarArms | None = None
    q2_0: np.ndarray | None = None
    dq1_0: np.ndarray | None = None
    dq2_0: np.ndarray | None = None
    channels: tuple | None = None
    history: str | PastState | PastFunction = "rest"
    name: str = "scenario"
    gains: dict[str, np.ndarray] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not isinstance(self.plant, Robots | PlanarArms):
            raise TypeError(
                f"plant must be a Robots or a PlanarArms, got {type(self.plant).__name__}"
            )
        if not isinstance(self.graph, Graph):
            raise TypeError(f"graph must be a Graph, got {type(self.graph).__name__}")
        if not isinstance(self.controller, CONTROLLERS):
            names = ", ".join(c.__name__ for c in CONTROLLERS)
            raise TypeError(
                f"controller must be one of {names}, got {type(self.controller).__name__}"
            )
        model = self.nominal
        kind = type(self.plant)
        if not isinstance(model, kind):
            raise TypeError(f"model must be a {kind.__name__}, got {type(model).__name__}")
        if kind is PlanarArms and isinstance(self.controller, CustomController):
            raise TypeError(
                "arm scenarios (PlanarArms plant) run the paper's controller and the "
                "baselines RigidConsensus and MotorPD, got a CustomController"
            )
        shape = (self.plant.n_agents, self.plant.n_joints)
        if (model.n_agents, model.n_joints) != shape:
            raise ValueError(
                f"model has {model.n_agents} agents x {model.n_joints} joints, the plant "
                f"{shape[0]} x {shape[1]}"
            )
        if self.graph.n_agents != shape[0]:
            raise ValueError(
                f"graph has {self.graph.n_agents} nodes but the plant has {shape[0]} robots"
            )
        if isinstance(self.controller, CustomController):
            _check_custom(self.controller)
        self.graph.require(self.controller.connectivity)
        delays = resolve_delays(self.delays, self.graph)
        if getattr(self.controller, "proposition", None) == 1 and np.any(delays > 0):
            raise ValueError(
                "Proposition 1 assumes no delays (A.1), got delays up to "
                f"{delays.max():g} s; use proposition2 for delayed channels"
            )
        q1_0 = as_agent_joint_array(self.q1_0, "q1_0", shape=shape)
        start = {
            "q1_0": q1_0,
            "q2_0": q1_0 if self.q2_0 is None else self.q2_0,
            "dq1_0": 0.0 if self.dq1_0 is None else self.dq1_0,
            "dq2_0": 0.0 if self.dq2_0 is None else self.dq2_0,
        }
        for key, value in start.items():
            arr = as_agent_joint_array(value, key, shape=shape)
            arr.setflags(write=False)
            object.__setattr__(self, key, arr)
        delays.setflags(write=False)
        object.__setattr__(self, "delays", delays)
        object.__setattr__(self, "channels", resolve_channels(self.channels, self.graph))
        history = check_history(self.history)
        if isinstance(history, PastState):
            history.rows(shape)  # its shapes, now
        elif isinstance(history, PastFunction):
            history.rows(0.0, shape)
        object.__setattr__(self, "gains", self.controller.resolve(*shape))
        if isinstance(self.controller, CustomController) and self.controller.law is not None:
            check_law(self.controller, self.gains)

    @property
    def n_agents(self) -> int:
        """Number of robots ``N``."""
        return self.plant.n_agents

    @property
    def n_joints(self) -> int:
        """Joints per robot ``n``."""
        return self.plant.n_joints

    @property
    def nominal(self) -> Robots | PlanarArms:
        """The controller's model: ``model``, or the plant when none was given."""
        return self.plant if self.model is None else self.model

    @property
    def max_delay(self) -> float:
        """Largest constant channel delay [s]."""
        return float(self.delays.max(initial=0.0))

    def replace(self, **changes) -> Scenario:
        """A copy with some fields replaced, validated again."""
        return replace(self, **changes)

    def __eq__(self, other) -> bool:
        """The same experiment: equal robots (the nominal model compared whether given or
        defaulted to the plant), graph, controller, delays, channels, initial state,
        history and name."""
        if not isinstance(other, Scenario):
            return NotImplemented
        fields = ("plant", "nominal", "graph", "delays", "q1_0", "q2_0", "dq1_0", "dq2_0",
                  "channels", "history", "name", "gains")  # fmt: skip
        return same(_settings(self), _settings(other)) and all(
            same(getattr(self, f), getattr(other, f)) for f in fields
        )

    __hash__ = None  # equal by value (arrays inside), so not hashable

    def __repr__(self) -> str:
        return (
            f"Scenario(name={self.name!r}, n_agents={self.n_agents}, n_joints={self.n_joints}, "
            f"n_edges={self.graph.n_edges}, max_delay={self.max_delay:g}, "
            f"controller={self.controller!r})"
        )


def _settings(scenario: Scenario) -> tuple:
    """The controller's class and its fields but the gains (which a scenario compares
    resolved per agent and joint, however they were given)."""
    ctrl = scenario.controller
    return type(ctrl), {k: v for k, v in vars(ctrl).items() if k not in scenario.gains}


def _check_custom(ctrl: CustomController) -> None:
    """The class attributes a :class:`CustomController` declares."""
    name = type(ctrl).__name__
    if ctrl.packet not in ("link", "motor"):
        raise ValueError(f'{name}.packet must be "link" or "motor", got {ctrl.packet!r}')
    if ctrl.connectivity not in ("strong", "spanning_tree", "none"):
        raise ValueError(
            f'{name}.connectivity must be "strong", "spanning_tree" or "none", '
            f"got {ctrl.connectivity!r}"
        )
    int_at_least(ctrl.n_states, f"{name}.n_states", minimum=0)


def resolve_channels(channels, graph: Graph) -> tuple | None:
    """One :class:`~flexsync.channels.Channel` or ``None`` per edge of ``graph``, or
    ``None`` when every channel is a constant delay."""
    if channels is None:
        return None
    if isinstance(channels, Channel):
        out = (channels,) * graph.n_edges
    elif isinstance(channels, dict):
        pairs = list(zip(graph.senders.tolist(), graph.receivers.tolist(), strict=True))
        unknown = sorted(set(channels) - set(pairs))
        if unknown:
            raise ValueError(f"channels given for channels that do not exist: {unknown}")
        out = tuple(channels.get(pair) for pair in pairs)
    elif isinstance(channels, list | tuple):
        out = tuple(channels)
        if len(out) != graph.n_edges:
            raise ValueError(
                f"channels must have one entry per channel ({graph.n_edges}), got {len(out)}"
            )
    else:
        raise TypeError(
            "channels must be a Channel, a list with one Channel or None per channel, or a "
            f"mapping {{(sender, receiver): Channel}}, got {channels!r}"
        )
    for k, ch in enumerate(out):
        if ch is not None and not isinstance(ch, Channel):
            raise TypeError(f"channels[{k}] must be a Channel or None, got {type(ch).__name__}")
    return None if all(ch is None for ch in out) else out
