"""The scenario-file format: pydantic models of every section, limits, JSON Schema."""

from __future__ import annotations

import dataclasses
import inspect
from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated, Literal, Union

from pydantic import (
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    StrictInt,
    Tag,
    create_model,
    field_validator,
)

from flexsync.arms import PlanarArms, two_link_arm
from flexsync.controllers.baselines import RigidConsensus
from flexsync.controllers.paper import PaperController
from flexsync.files.errors import show_value
from flexsync.result import PRECISIONS, RECORDABLE
from flexsync.robots import Robots, paper_robots
from flexsync.simulate import SOLVERS

#: Version of the file format this module reads and writes (``format_version``).
FORMAT_VERSION = 1
#: Limits that keep a valid file from asking for more than a machine has.
MAX_AGENTS = 10_000
MAX_JOINTS = 64
MAX_RECORD_BYTES = 8 * 2**30
MAX_BREAKPOINT_WORK = 20_000_000
#: ``dt * sqrt(K (1/I + 1/J))`` (the joint's spring mode) above this lies outside RK4's
#: stability region (radius 2.96).
RK4_LIMIT = 3.0
#: Signals that can be plotted (``flexsync.plots.SIGNALS``), and figure formats.
SIGNAL_NAMES = ("q1", "q2", "e1", "tracking", "eps1", "eps2", "u")
FIGURE_FORMATS = ("png", "pdf", "svg")
FigureName = Literal[("standard",) + SIGNAL_NAMES]
FigureFormat = Literal[FIGURE_FORMATS]
GAINS = ("lam1", "lam2", "kd1", "kd2", "b1", "b2", "c_hat")
#: Gains of the baseline controllers (controller.type = "rigid" or "pd").
BASELINE_GAINS = ("kp", "kd")
CONTROLLER_TYPES = ("paper", "rigid", "pd")
CHANNEL_KINDS = ("sine", "switching", "jitter", "random_walk", "sampled")
INITIAL_FIELDS = ("q1_0", "q2_0", "dq1_0", "dq2_0")
SIMULATION_FIELDS = (
    "t_end",
    "dt",
    "save_every",
    "times",
    "solver",
    "discontinuity_order",
    "blowup",
    "rtol",
    "atol",
)


# ---------------------------------------------------------------------------
# Value types


def _values_tag(value):
    if isinstance(value, list):
        return "<per-agent-joint>" if any(isinstance(x, list) for x in value) else "<per-agent>"
    return "<number>"


def _distribution_tag(value):
    if isinstance(value, dict):
        kind = value.get("distribution")
        return f"<{kind}>" if isinstance(kind, str) else None
    return None


def _random_tag(value):
    return _distribution_tag(value) if isinstance(value, dict) else _values_tag(value)


def _number(**rule):
    return Annotated[float, Field(**rule)]


def _values(number):
    return Annotated[
        Union[  # noqa: UP007 (tagged union members need Annotated tags)
            Annotated[number, Tag("<number>")],
            Annotated[list[number], Tag("<per-agent>")],
            Annotated[list[list[number]], Tag("<per-agent-joint>")],
        ],
        Discriminator(_values_tag),
    ]


Finite = _number()
Positive = _number(gt=0)
NonNegative = _number(ge=0)
Seed = Annotated[StrictInt, Field(ge=0, lt=2**63)]
PositiveValues = _values(Positive)
NonNegativeValues = _values(NonNegative)
Values = _values(Finite)
Relative = _number(gt=-1)
RelativeValues = _values(Relative)


def _agent_values(number):
    """A number or one per agent (no per-joint lists: fields of a whole arm)."""
    return Annotated[
        Union[  # noqa: UP007
            Annotated[number, Tag("<number>")],
            Annotated[list[number], Tag("<per-agent>")],
        ],
        Discriminator(lambda v: "<per-agent>" if isinstance(v, list) else "<number>"),
    ]


AgentNonNegative = _agent_values(NonNegative)
AgentFinite = _agent_values(Finite)
AgentRelative = _agent_values(Relative)


class _Section(BaseModel):
    model_config = ConfigDict(
        extra="forbid", strict=True, allow_inf_nan=False, use_attribute_docstrings=True
    )


class Uniform(_Section):
    """Independent draws, uniform on ``[low, high]``."""

    distribution: Literal["uniform"]
    low: Finite
    high: Finite
    seed: Seed | None = None
    """Seed of this draw; default: derived from the top-level ``seed`` and the field's path."""


class Normal(_Section):
    """Independent normal draws ``mean + std * N(0, 1)``."""

    distribution: Literal["normal"]
    mean: Finite
    std: NonNegative
    seed: Seed | None = None


class LogNormal(_Section):
    """Independent draws ``median * exp(sigma * N(0, 1))``."""

    distribution: Literal["lognormal"]
    median: Positive
    sigma: NonNegative
    seed: Seed | None = None


class Exponential(_Section):
    """Independent draws ``offset + Exp(mean)``."""

    distribution: Literal["exponential"]
    mean: Positive
    offset: Finite = 0.0
    seed: Seed | None = None


class Choice(_Section):
    """Independent draws from ``values``, with optional ``weights``."""

    distribution: Literal["choice"]
    values: Annotated[list[Finite], Field(min_length=1)]
    weights: list[NonNegative] | None = None
    seed: Seed | None = None


DISTRIBUTIONS = {
    "uniform": Uniform,
    "normal": Normal,
    "lognormal": LogNormal,
    "exponential": Exponential,
    "choice": Choice,
}
Distribution = Annotated[
    Union[tuple(Annotated[cls, Tag(f"<{k}>")] for k, cls in DISTRIBUTIONS.items())],  # noqa: UP007
    Discriminator(_distribution_tag),
]
RandomValues = Annotated[
    Union[  # noqa: UP007
        Annotated[Finite, Tag("<number>")],
        Annotated[list[Finite], Tag("<per-agent>")],
        Annotated[list[list[Finite]], Tag("<per-agent-joint>")],
        *(Annotated[cls, Tag(f"<{k}>")] for k, cls in DISTRIBUTIONS.items()),
    ],
    Discriminator(_random_tag),
]


# ---------------------------------------------------------------------------
# The sections of a file


@dataclass(frozen=True)
class _Preset:
    """A named set of robots: ``build(n_agents) -> (plant, model or None)``."""

    kind: str
    """The robot model it belongs to (``robots.type``)."""
    build: Callable[[int], tuple]
    fixed_agents: bool
    """Whether it has a fixed number of robots (else any ``n_agents``)."""

    def sample(self):
        """Its plant for two robots (the fixed number where it has one)."""
        return self.build(2)[0]


#: The presets of ``robots.preset``.
PRESETS = {
    "paper": _Preset("decoupled", lambda n: paper_robots(), fixed_agents=True),
    "two_link_arm": _Preset("arm", lambda n: (two_link_arm(n), None), fixed_agents=False),
}


def _presets(kind: str) -> tuple[str, ...]:
    return tuple(k for k, p in PRESETS.items() if p.kind == kind)


class RobotTable(_Section):
    """Robot parameters: a number (all agents), a list (one per agent) or a list of
    per-joint lists. Fields left out come from the preset (or default to 0 for the
    dampings)."""

    inertia: PositiveValues | None = None
    """Link inertia I [kg m^2], > 0."""
    link_damping: NonNegativeValues | None = None
    """Viscous link damping B [N m s/rad], >= 0 (default 0)."""
    gravity: NonNegativeValues | None = None
    """Gravity torque amplitude Mgl [N m], >= 0."""
    motor_inertia: PositiveValues | None = None
    """Motor inertia J [kg m^2], > 0."""
    stiffness: PositiveValues | None = None
    """Joint stiffness K [N m/rad], > 0."""
    motor_damping: NonNegativeValues | None = None
    """Viscous motor damping B2 [N m s/rad], >= 0 (default 0)."""


class ArmTable(_Section):
    """Planar arm parameters (flexsync.PlanarArms): per link a number (all arms and
    links), a list (one per arm), a list of per-link lists, or one per-link list for
    every arm ([[1.2, 0.8]]); gravity and zero_angle per arm. Fields left out come
    from the preset (or their defaults)."""

    mass: NonNegativeValues | None = None
    """Link masses m [kg], >= 0."""
    length: PositiveValues | None = None
    """Link lengths l, joint to next joint [m], > 0."""
    com: NonNegativeValues | None = None
    """Distance lc from a link's joint to its centre of mass [m], >= 0."""
    link_inertia: NonNegativeValues | None = None
    """Link inertia I about the centre of mass [kg m^2], >= 0, with I + m lc^2 > 0."""
    motor_inertia: PositiveValues | None = None
    """Motor inertia J [kg m^2], > 0."""
    stiffness: PositiveValues | None = None
    """Joint stiffness K [N m/rad], > 0."""
    link_damping: NonNegativeValues | None = None
    """Viscous link damping B1 [N m s/rad], >= 0 (default 0)."""
    motor_damping: NonNegativeValues | None = None
    """Viscous motor damping B2 [N m s/rad], >= 0 (default 0)."""
    gravity: AgentNonNegative | None = None
    """Gravitational acceleration g along -y [m/s^2], >= 0, per arm (default 9.81)."""
    zero_angle: AgentFinite | None = None
    """Direction of the stretched arm at q1 = 0 [rad], counter-clockwise from +x, per
    arm (default 0, horizontal; -pi/2 hangs down)."""


#: Fields of :class:`~flexsync.PlanarArms` (and ``ArmTable``) given per arm, not per link.
ARM_AGENT_FIELDS = tuple(
    f.name for f in dataclasses.fields(PlanarArms) if getattr(two_link_arm(1), f.name).ndim == 1
)


def _nominal_tables(table: type[_Section], names: tuple[str, str], per_agent=()):
    """The relative-error table and the nominal-model table that go with ``table``."""
    errors = create_model(
        names[0],
        __base__=_Section,
        __doc__="Nominal model as relative errors against the plant: "
        "``model = plant * (1 + e)``, e > -1.",
        **{
            k: ((AgentRelative if k in per_agent else RelativeValues) | None, None)
            for k in table.model_fields
        },
    )
    model = create_model(
        names[1],
        __base__=table,
        __doc__="The controller's nominal model. Fields left out are those of ``base``.",
        base=(
            Literal["preset", "plant"] | None,
            Field(
                None,
                description="Where unspecified fields come from: the preset's model "
                "(default with a preset that has one) or the plant (default otherwise).",
            ),
        ),
        relative_error=(
            errors | None,
            Field(
                None,
                description="Fields given as relative errors against the plant (not "
                "also given directly).",
            ),
        ),
    )
    return errors, model


RelativeErrors, ModelTable = _nominal_tables(RobotTable, ("RelativeErrors", "ModelTable"))
ArmRelativeErrors, ArmModelTable = _nominal_tables(
    ArmTable, ("ArmRelativeErrors", "ArmModelTable"), ARM_AGENT_FIELDS
)


class _RobotsSection(_Section):
    n_agents: Annotated[StrictInt, Field(ge=2, le=MAX_AGENTS)] | None = None
    """Number of robots; needed when no preset (with a fixed number) or per-agent list
    gives it."""
    n_joints: Annotated[StrictInt, Field(ge=1, le=MAX_JOINTS)] | None = None
    """Joints per robot (default: the preset's, 1, or the length of the per-joint
    lists)."""


class RobotsSpec(_RobotsSection):
    """The robots: the true plant and the controller's nominal model (every joint a
    one-link flexible joint on its own, flexsync.Robots)."""

    type: Literal["decoupled"] = "decoupled"
    """The robot model: "decoupled" (flexsync.Robots, the default) or "arm"
    (flexsync.PlanarArms, n-link planar arms)."""
    preset: Literal[_presets("decoupled")] | None = None
    """'paper': the three robots of Table I (plant and nominal model)."""
    plant: RobotTable | None = None
    """The true robots that are simulated."""
    model: ModelTable | None = None
    """The controller's nominal model (default: the preset's model, else the plant)."""


class ArmsSpec(_RobotsSection):
    """Planar serial arms with elastic joints (flexsync.PlanarArms): the true plant
    and the controller's nominal model."""

    type: Literal["arm"]
    """"arm": n-link planar arms, coupled through D(q1), C(q1, q1') and G(q1)."""
    preset: Literal[_presets("arm")] | None = None
    """'two_link_arm': flexsync.two_link_arm, for every robot (no nominal model of
    its own: the model defaults to the plant)."""
    plant: ArmTable | None = None
    """The true arms that are simulated."""
    model: ArmModelTable | None = None
    """The controller's nominal model (default: the plant)."""


@dataclass(frozen=True)
class RobotKind:
    """One robot model of the format (``robots.type``): its class and its tables."""

    cls: type
    spec: type[_Section]
    plant: type[_Section]
    model: type[_Section]
    errors: type[_Section]
    per_agent: tuple[str, ...] = ()

    @property
    def fields(self) -> tuple[str, ...]:
        """The parameters, in the order of the class."""
        return tuple(f.name for f in dataclasses.fields(self.cls))

    @property
    def defaults(self) -> dict[str, float]:
        """Parameters with a default (those of ``cls.from_values``)."""
        params = inspect.signature(self.cls.from_values).parameters
        return {
            k: p.default for k, p in params.items() if k in self.fields and p.default is not p.empty
        }

    def array_shape(self, name: str, shape: tuple[int, int]) -> tuple[int, ...]:
        """``(N, n)``, or ``(N,)`` for a per-agent parameter."""
        return shape[:1] if name in self.per_agent else shape


ROBOT_KINDS = {
    "decoupled": RobotKind(Robots, RobotsSpec, RobotTable, ModelTable, RelativeErrors),
    "arm": RobotKind(
        PlanarArms, ArmsSpec, ArmTable, ArmModelTable, ArmRelativeErrors, ARM_AGENT_FIELDS
    ),
}
ROBOT_TYPES = tuple(ROBOT_KINDS)
_ROBOT_MODELS = {k: kind.spec for k, kind in ROBOT_KINDS.items()}


def _robots_tag(value):
    if isinstance(value, dict):
        kind = value.get("type", "decoupled")
        if isinstance(kind, str):
            return f"<robots:{kind}>"
    return "<robots:decoupled>"  # its model reports the wrong table


RobotsField = Annotated[
    Union[tuple(Annotated[cls, Tag(f"<robots:{k}>")] for k, cls in _ROBOT_MODELS.items())],  # noqa: UP007
    Discriminator(_robots_tag),
]


class NetworkSpec(_Section):
    """Who hears whom: exactly one of ``generator``, ``edges`` or ``adjacency``."""

    generator: Literal["cycle", "path", "complete", "star", "random_strongly_connected"] | None = (
        None
    )
    """A standard graph on the robots (see flexsync.Graph)."""
    edges: (
        list[Annotated[list[Annotated[StrictInt, Field(ge=0)]], Field(min_length=2, max_length=2)]]
        | None
    ) = None  # noqa: E501
    """Channels as [sender, receiver] pairs (robot receiver hears robot sender)."""
    weights: list[Positive] | None = None
    """Channel weights a_ij > 0, one per edge (default 1); only with edges."""
    adjacency: list[list[NonNegative]] | None = None
    """Matrix A with A[i][j] = a_ij, the weight with which robot i hears robot j."""
    directed: bool | None = None
    """generator = 'path' only: one direction (default true) or both."""
    p: Annotated[float, Field(ge=0, le=1)] | None = None
    """generator = 'random_strongly_connected' only: probability of each extra channel."""
    seed: Seed | None = None
    """generator = 'random_strongly_connected' only: its seed (as in Python); default:
    derived from the top-level seed."""


_TripleItem = Annotated[
    Union[  # noqa: UP007
        Annotated[Annotated[StrictInt, Field(ge=0)], Tag("<integer>")],
        Annotated[NonNegative, Tag("<float>")],
    ],
    Discriminator(lambda v: "<integer>" if type(v) is int else "<float>"),
]


class DelaysSpec(_Section):
    """Channel delays [s]: exactly one of ``value``, ``per_edge``, ``matrix``, ``random``."""

    value: NonNegative | None = None
    """One delay for every channel."""
    per_edge: (
        Annotated[
            Union[  # noqa: UP007
                Annotated[list[NonNegative], Tag("<per-agent>")],
                Annotated[
                    list[Annotated[list[_TripleItem], Field(min_length=3, max_length=3)]],
                    Tag("<per-agent-joint>"),
                ],
            ],
            Discriminator(_values_tag),
        ]
        | None
    ) = None
    """[sender, receiver, delay] for every channel, or plain numbers in the order of
    network.edges."""
    matrix: list[list[NonNegative]] | None = None
    """T[i][j]: delay of the channel by which robot i hears robot j."""
    random: Distribution | None = None
    """A seeded draw per channel, in the order of the channels sorted by receiver
    then sender."""


DelaysField = Annotated[
    Union[  # noqa: UP007
        Annotated[NonNegative, Tag("<number>")],
        Annotated[DelaysSpec, Tag("<delays>")],
    ],
    Discriminator(lambda v: "<delays>" if isinstance(v, dict) else "<number>"),
]

_CONTROLLER_DEFAULTS = {name: f.default for name, f in PaperController.__dataclass_fields__.items()}


class ControllerSpec(_Section):
    """The paper's controller (Proposition 1 or 2); gains scalar or per agent."""

    type: Literal["paper"] = "paper"
    """The control law: "paper" (Propositions 1 and 2, the default), "rigid"
    (flexsync.RigidConsensus), "pd" (flexsync.MotorPD) or "custom" (your own)."""
    proposition: Literal[1, 2] = _CONTROLLER_DEFAULTS["proposition"]
    """1: law (8), no delays, b1 = b2 = 0, spanning tree; 2: law (19), delays,
    strongly connected graph."""
    lam1: PositiveValues = _CONTROLLER_DEFAULTS["lam1"]
    """Consensus gain lambda_1 [1/s], > 0."""
    lam2: PositiveValues = _CONTROLLER_DEFAULTS["lam2"]
    """Motor tracking gain Lambda_2 [1/s], > 0."""
    kd1: NonNegativeValues = _CONTROLLER_DEFAULTS["kd1"]
    """Link damping injection K_d1 [N m s/rad], >= 0."""
    kd2: NonNegativeValues = _CONTROLLER_DEFAULTS["kd2"]
    """Motor damping injection K_d2 [N m s/rad], >= 0."""
    b1: NonNegativeValues = _CONTROLLER_DEFAULTS["b1"]
    """Delay-robustifying damping b_1 [N m s/rad], >= 0 (0 for Proposition 1)."""
    b2: NonNegativeValues = _CONTROLLER_DEFAULTS["b2"]
    """Delay-robustifying damping b_2 [N m s/rad], >= 0 (0 for Proposition 1)."""
    c_hat: Values = _CONTROLLER_DEFAULTS["c_hat"]
    """The controller's estimate of q1(0) - q2(0) [rad]."""
    realisation: Literal["sigma", "two_state"] = _CONTROLLER_DEFAULTS["realisation"]
    """Controller state: one bounded sigma per joint, or the paper's (zeta, z)."""
    motor_damping: Literal["tracking", "velocity"] = _CONTROLLER_DEFAULTS["motor_damping"]
    """b2 acts on the tracking error rate (default) or on q2' (the paper's text)."""

    @field_validator("proposition", mode="before")
    @classmethod
    def _integer_proposition(cls, value):
        if type(value) is not int:
            raise ValueError(f"expected the integer 1 or 2, got {show_value(value)}")
        return value


_BASELINE_DEFAULTS = {name: f.default for name, f in RigidConsensus.__dataclass_fields__.items()}


class RigidSpec(_Section):
    """Nuno et al.'s P+d consensus designed for rigid joints (flexsync.RigidConsensus)."""

    type: Literal["rigid"]
    kp: PositiveValues = _BASELINE_DEFAULTS["kp"]
    """Coupling gain [N m/rad], > 0."""
    kd: NonNegativeValues = _BASELINE_DEFAULTS["kd"]
    """Damping [N m s/rad], >= 0."""
    measure: Literal["motor", "link"] = _BASELINE_DEFAULTS["measure"]
    """Which angle plays the rigid body's: the motor's (default) or the link's."""


class MotorPDSpec(_Section):
    """PD consensus of the motor angles with gravity compensation (flexsync.MotorPD)."""

    type: Literal["pd"]
    kp: PositiveValues = _BASELINE_DEFAULTS["kp"]
    """Coupling gain on the motor-angle differences [N m/rad], > 0."""
    kd: NonNegativeValues = _BASELINE_DEFAULTS["kd"]
    """Damping on the motor velocity [N m s/rad], >= 0."""


class CustomSpec(_Section):
    """A law of your own (a flexsync.controllers.CustomController subclass), imported
    from a module. The table's other keys are its gains (numbers, per-agent or per-joint
    lists), passed to the class as keyword arguments. A file that names a module runs
    that module's code: open only files you trust."""

    model_config = ConfigDict(
        extra="allow", strict=True, allow_inf_nan=False, use_attribute_docstrings=True
    )
    __pydantic_extra__: dict[str, Values]

    type: Literal["custom"]
    module: str = Field(min_length=1)
    """The module that defines the class: a file ``NAME.py`` (or a path to a ``.py``
    file) in the scenario file's folder, else an importable module."""
    name: str = Field(min_length=1)
    """The class in that module."""


_CONTROLLER_MODELS = {
    "paper": ControllerSpec, "rigid": RigidSpec, "pd": MotorPDSpec, "custom": CustomSpec,
}  # fmt: skip


def _controller_tag(value):
    if isinstance(value, dict):
        kind = value.get("type", "paper")
        if isinstance(kind, str):
            return f"<controller:{kind}>"
    return "<controller:paper>"  # the paper model reports the wrong type or table


ControllerField = Annotated[
    Union[  # noqa: UP007
        tuple(Annotated[cls, Tag(f"<controller:{k}>")] for k, cls in _CONTROLLER_MODELS.items())
    ],
    Discriminator(_controller_tag),
]


Probability = Annotated[float, Field(ge=0, le=1)]


class SineChannels(_Section):
    """Every channel's delay T(t) = mean + amplitude sin(2 pi frequency t + phase)
    (flexsync.SineDelay)."""

    kind: Literal["sine"]
    mean: Positive
    """Mean delay [s], > 0."""
    amplitude: NonNegative
    """Amplitude [s], <= mean, with 2 pi frequency amplitude < 1."""
    frequency: NonNegative
    """Frequency [Hz], >= 0."""
    phase: Finite = 0.0
    """Phase [rad]."""


class SwitchingChannels(_Section):
    """A piecewise-constant delay values[k] on [times[k], times[k+1]) on every channel
    (flexsync.SwitchingDelay)."""

    kind: Literal["switching"]
    times: Annotated[list[NonNegative], Field(min_length=1)]
    """Switching times [s]: start at 0, increase strictly."""
    values: Annotated[list[NonNegative], Field(min_length=1)]
    """The delay [s] from each switching time on, one per time."""
    in_order: bool = True
    """The receiver never goes back to a packet older than the newest it has seen."""


class JitterChannels(_Section):
    """I.i.d. delays minimum + Uniform(0, spread) redrawn every period s, seeded per
    channel (flexsync.SwitchingDelay.jitter)."""

    kind: Literal["jitter"]
    minimum: NonNegative
    """Smallest delay [s], >= 0."""
    spread: NonNegative
    """Width of the uniform jitter [s], >= 0."""
    period: Positive
    """How often the delay is redrawn [s], > 0."""
    t_end: Positive | None = None
    """Draw delays up to this time [s] (default: simulation.t_end)."""
    seed: Seed | None = None
    """Seed from which every channel's own seed is derived (default: the top-level seed)."""
    in_order: bool = True
    """The receiver never goes back to a packet older than the newest it has seen."""


class RandomWalkChannels(_Section):
    """A random walk of the delay (steps +-step every period s) reflected into
    [lower, upper], seeded per channel (flexsync.SwitchingDelay.random_walk)."""

    kind: Literal["random_walk"]
    start: NonNegative
    """Delay at t = 0 [s], in [lower, upper]."""
    step: NonNegative
    """Size of each step [s], >= 0."""
    lower: NonNegative
    """Smallest delay [s]."""
    upper: NonNegative
    """Largest delay [s]."""
    period: Positive
    """Time between steps [s], > 0."""
    t_end: Positive | None = None
    """Walk up to this time [s] (default: simulation.t_end)."""
    seed: Seed | None = None
    """Seed from which every channel's own seed is derived (default: the top-level seed)."""
    in_order: bool = True
    """The receiver never goes back to a packet older than the newest it has seen."""


class SampledChannels(_Section):
    """Packets every 1 / rate s, each delivered delay s later unless lost (seeded per
    channel); the receiver holds the newest packet (flexsync.Sampled)."""

    kind: Literal["sampled"]
    rate: Positive
    """Transmissions per second [Hz], > 0."""
    delay: NonNegative = 0.0
    """Transport delay of every packet [s], >= 0."""
    loss: Probability = 0.0
    """Loss probability (with burst: in the Gilbert-Elliott bad state), in [0, 1]."""
    burst: Annotated[list[Probability], Field(min_length=2, max_length=2)] | None = None
    """Gilbert-Elliott transition probabilities per packet [p_good_to_bad, p_bad_to_good]."""
    seed: Seed | None = None
    """Seed from which every channel's own seed is derived (default: the top-level seed)."""
    seeds: list[Seed] | None = None
    """The loss seed of each channel, in channel order (instead of seed)."""
    offset: NonNegative = 0.0
    """Time of the first transmission [s], in [0, 1 / rate)."""


_CHANNEL_MODELS = {
    "sine": SineChannels,
    "switching": SwitchingChannels,
    "jitter": JitterChannels,
    "random_walk": RandomWalkChannels,
    "sampled": SampledChannels,
}


def _channel_tag(value):
    if isinstance(value, dict):
        kind = value.get("kind")
        return f"<channels:{kind}>" if isinstance(kind, str) else None
    return None


ChannelsField = Annotated[
    Union[  # noqa: UP007
        tuple(Annotated[cls, Tag(f"<channels:{k}>")] for k, cls in _CHANNEL_MODELS.items())
    ],
    Discriminator(_channel_tag),
]


class PastStateSpec(_Section):
    """A constant past state per robot and joint [rad, rad/s] (flexsync.PastState)."""

    q1: RandomValues
    """Link angles before t = 0 [rad]."""
    dq1: RandomValues = 0.0
    """Link velocities before t = 0 [rad/s]."""
    q2: RandomValues | None = None
    """Motor angles before t = 0 [rad] (default: q1)."""
    dq2: RandomValues = 0.0
    """Motor velocities before t = 0 [rad/s]."""


class InitialSpec(_Section):
    """Initial state [rad, rad/s]: numbers, per-agent lists, per-joint lists or a
    seeded distribution."""

    q1_0: RandomValues
    """Initial link angles [rad]."""
    q2_0: RandomValues | None = None
    """Initial motor angles [rad] (default: the link angles, springs relaxed)."""
    dq1_0: RandomValues = 0.0
    """Initial link velocities [rad/s]."""
    dq2_0: RandomValues = 0.0
    """Initial motor velocities [rad/s]."""
    history: Annotated[
        Union[  # noqa: UP007
            Annotated[Literal["rest", "model"], Tag("<reading>")],
            Annotated[PastStateSpec, Tag("<past-state>")],
        ],
        Discriminator(lambda v: "<past-state>" if isinstance(v, dict | BaseModel) else "<reading>"),
    ] = "rest"
    """What the robots sent before t = 0: "rest" (at the initial link angle, jet
    (q1(0), 0, 0, 0)), "model" (at rest, the jet's last two entries from the nominal
    model there), or a table [initial.history] of a constant past state."""


class SimulationSpec(_Section):
    """How to integrate (arguments of flexsync.simulate)."""

    t_end: Positive
    """Final time [s], > 0."""
    dt: Positive = 1e-3
    """RK4 step [s]: <= t_end and <= the smallest nonzero delay."""
    save_every: Annotated[StrictInt, Field(ge=1)] = 1
    """Record every save_every-th step."""
    times: list[Finite] | None = None
    """Output times [s] instead (increasing, within [0, t_end]; save_every then 1): RK4
    lands a step on each, the adaptive solvers interpolate."""
    solver: Literal[SOLVERS] = "rk4"
    """One of flexsync.simulate.SOLVERS: "rk4" (compiled kernel), "rk4-reference"
    (the slow NumPy reference), ..."""
    discontinuity_order: Annotated[StrictInt, Field(ge=0, le=10)] | None = None
    """Steps land on sums of up to this many delays; default 3 for RK4 (keeps its fourth
    order), the method's order for the adaptive solvers (as flexsync.simulate)."""
    blowup: _number(gt=0, le=1e15) = 1e6
    """A state entry beyond this magnitude stops the run as diverged (at most 1e15, as
    flexsync.simulate)."""
    rtol: NonNegative = 1e-6
    """Relative tolerance of the adaptive solvers bs32, dp54, ros34pw2 (RK4 ignores it)."""
    atol: Positive = 1e-6
    """Absolute tolerance of the adaptive solvers [rad, rad/s] (RK4 ignores it)."""


class OutputSpec(_Section):
    """What ``flexsync run`` writes."""

    result: bool = True
    """result.nc: every signal, the resolved scenario, version and seed."""
    scenario: bool = True
    """scenario.toml: the resolved scenario, every value explicit (rerun it as is)."""
    summary: bool = True
    """summary.json: flexsync.metrics.summary of the run."""
    csv: bool = False
    """result.csv: long-format table of the signals."""
    figures: list[FigureName] = ["standard"]
    """Figures: 'standard' (angles, errors, torques, disagreement) and/or signals."""
    formats: list[FigureFormat] = ["png"]
    """Figure file formats."""
    degrees: bool = True
    """Link and motor angles in degrees in figures (errors stay in radians)."""
    settling_tol: Annotated[float, Field(gt=0, lt=1)] = 0.02
    """Settling tolerance of the summary, a fraction of the initial disagreement."""
    record: list[Literal[RECORDABLE]] | None = None
    """Variables the run records (and result.nc holds), e.g. ["q1", "u"]; default all,
    q1 always. Memory and file size fall with each left out; figures and summary
    entries that need one left out are refused or empty."""
    precision: Literal[PRECISIONS] = "float64"
    """Float type of result.nc's variables: "float32" halves the file (7 digits)."""
    spill: bool = False
    """Keep the records on disk while the run fills them (memory-mapped files in the
    output folder, removed once result.nc is written): for runs larger than memory."""


class ScenarioSpec(_Section):
    """A flexsync scenario file."""

    model_config = ConfigDict(title="flexsync scenario")

    format_version: Literal[1] = FORMAT_VERSION
    """Version of the scenario file format."""
    name: str | None = None
    """A label carried into results (default: the file name)."""
    description: str = ""
    """Free text."""
    seed: Seed = 0
    """Seed of every random part that does not give its own."""
    robots: RobotsField
    """The robots: the true plant and the controller's nominal model."""
    network: NetworkSpec
    delays: DelaysField = 0.0
    """Channel delays [s]: one number, or a table."""
    controller: ControllerField = ControllerSpec()
    """The control law: the paper's (default), a baseline with type = "rigid" or "pd", or
    your own with type = "custom"."""
    channels: ChannelsField | None = None
    """Time-varying, sampled or lossy channels (replace delays; solvers "rk4" and
    "rk4-reference")."""
    initial: InitialSpec
    simulation: SimulationSpec
    output: OutputSpec = OutputSpec()

    @field_validator("name", "description")
    @classmethod
    def _unicode_text(cls, value):
        if isinstance(value, str):
            try:
                value.encode("utf-8")
            except UnicodeEncodeError as exc:
                raise ValueError(
                    f"must be valid Unicode text (character {exc.start} is a lone surrogate)"
                ) from None
        return value


#: Tags of the tagged unions, and the models they select (for "did you mean").
TAGGED = (
    {f"<{k}>": cls for k, cls in DISTRIBUTIONS.items()}
    | {"<delays>": DelaysSpec}
    | {f"<controller:{k}>": cls for k, cls in _CONTROLLER_MODELS.items()}
    | {f"<robots:{k}>": cls for k, cls in _ROBOT_MODELS.items()}
    | {f"<channels:{k}>": cls for k, cls in _CHANNEL_MODELS.items()}
)
TAGS = set(TAGGED) | {
    "<number>", "<per-agent>", "<per-agent-joint>", "<integer>", "<float>", "<reading>",
    "<past-state>",
}  # fmt: skip


def json_schema() -> dict:
    """The JSON Schema (draft 2020-12) of scenario files, for editors and checkers."""
    schema = _drop_null(ScenarioSpec.model_json_schema())
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        **schema,
    }


def _drop_null(node):
    """TOML has no null: optional fields are simply left out, so drop the null branches
    and null defaults pydantic writes for them. An integer is also a number in JSON
    Schema, so a choice of either is ``anyOf``, not ``oneOf``."""
    if isinstance(node, list):
        return [_drop_null(v) for v in node]
    if not isinstance(node, dict):
        return node
    node = {k: _drop_null(v) for k, v in node.items() if not (k == "default" and v is None)}
    for key in ("anyOf", "oneOf"):
        if key in node:
            branches = [b for b in node[key] if b != {"type": "null"}]
            if len(branches) == 1:
                del node[key]
                node = {**branches[0], **node}
            else:
                node[key] = branches
    types = [b.get("type") for b in node.get("oneOf", ())]
    if "integer" in types and "number" in types:
        node["anyOf"] = node.pop("oneOf")
    return node
