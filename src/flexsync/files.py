"""Scenario files: TOML in (validated with pydantic v2), resolved scenarios out.

A scenario file describes one experiment: the robots, the network, the delays, the
controller, the initial state, the simulation settings and what to save. See
``docs/scenario-files.md`` for the format; :func:`json_schema` gives its JSON Schema.

Reading happens in two phases, both reporting problems by the *path* of the field
(``network.edges[3]``), with the file's line where one can be found:

1. the TOML document is checked by pydantic models (types, ranges, unknown keys);
2. it is *resolved*: per-agent sizes are reconciled, random parts are drawn from
   their seeds and flexsync's own constructors build the :class:`~flexsync.Scenario`;
   any ``ValueError`` they raise is mapped back to the field it came from.

Every problem ends in one exception, :class:`ScenarioFileError`.

Dotted-path overrides (``controller.lam1=2.0``, ``network.edges[3]=[1, 2]``) act on
the plain document (:func:`apply_overrides`), so a sweep can derive many scenarios
from one file with :func:`derive`.

:func:`dumps` writes any :class:`~flexsync.Scenario` as a *resolved* file: every value
explicit (per-agent tables, edge list, per-channel delays), so that reading it back
gives the same scenario and bit-identical results.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import inspect
import json
import math
import os
import re
import tomllib
import zlib
from collections.abc import Callable, Iterable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal, Union, get_args, get_origin

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    StrictInt,
    Tag,
    ValidationError,
    create_model,
    field_validator,
)

from flexsync.arms import PlanarArms, two_link_arm
from flexsync.channels import Sampled, SineDelay, SwitchingDelay
from flexsync.controllers.baselines import MotorPD, RigidConsensus
from flexsync.controllers.paper import PaperController
from flexsync.network import Graph, resolve_delays
from flexsync.robots import Robots, paper_robots
from flexsync.scenario import Scenario
from flexsync.simulate import SOLVERS, default_discontinuity_order
from flexsync.solvers.grid import check_output_times

__all__ = [
    "FORMAT_VERSION",
    "Issue",
    "ScenarioFileError",
    "ScenarioRun",
    "ScenarioSpec",
    "apply_overrides",
    "channel_seed",
    "derive",
    "dump",
    "dumps",
    "from_document",
    "json_schema",
    "load",
    "load_document",
    "loads",
    "parse_assignment",
    "parse_path",
    "parse_value",
    "result_dataset",
    "robot_type",
    "scenario_document",
    "set_path",
]

#: Version of the file format this module reads and writes (``format_version``).
FORMAT_VERSION = 1
#: Limits that keep a valid file from asking for more than a machine has.
MAX_AGENTS = 10_000
MAX_JOINTS = 64
MAX_STEPS = 100_000_000
MAX_RECORD_BYTES = 8 * 2**30
MAX_BREAKPOINT_WORK = 20_000_000
#: ``dt * sqrt(K / J)`` above this lies outside RK4's stability region (radius 2.96).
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
# Errors


@dataclass(frozen=True)
class Issue:
    """One problem in a scenario document.

    Attributes
    ----------
    path : str
        Dotted path of the field (``"network.edges[3]"``); ``""`` for the whole file.
    message : str
        What is wrong: the rule, the value received and what was expected.
    line, column : int or None
        Where in the file, when known (1-based).
    origin : str or None
        The ``--set`` override that supplied the value, when one did.
    """

    path: str
    message: str
    line: int | None = None
    column: int | None = None
    origin: str | None = None

    def format(self, source: str | None = None) -> str:
        """``source:line: path: message``, as compilers print it."""
        if self.origin:
            where = f"--set {self.origin}"
        else:
            where = source or "<scenario>"
            if self.line is not None:
                where += f":{self.line}"
                if self.column is not None:
                    where += f":{self.column}"
        path = f"{self.path}: " if self.path else ""
        return f"{where}: {path}{self.message}"

    def to_dict(self) -> dict:
        return {
            "path": self.path,
            "message": self.message,
            "line": self.line,
            "column": self.column,
            "origin": self.origin,
        }


class ScenarioFileError(ValueError):
    """A scenario document that cannot be used; ``issues`` lists every problem found."""

    def __init__(self, issues: Iterable[Issue], source: str | None = None):
        self.issues = list(issues)
        self.source = source
        super().__init__(self.report())

    #: What the heading calls the invalid input.
    kind = "scenario"

    def report(self) -> str:
        """All issues, one per line, after a heading."""
        n = len(self.issues)
        head = f"invalid {self.kind}{f' {self.source}' if self.source else ''}"
        head += f" ({n} problem{'s' if n != 1 else ''}):"
        return "\n".join([head] + [f"  {i.format(self.source)}" for i in self.issues])


class _Stop(Exception):
    """Internal: stop resolving, problems already recorded."""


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
class _RobotKind:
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
    "decoupled": _RobotKind(Robots, RobotsSpec, RobotTable, ModelTable, RelativeErrors),
    "arm": _RobotKind(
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
    (flexsync.RigidConsensus) or "pd" (flexsync.MotorPD)."""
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
            raise ValueError(f"expected the integer 1 or 2, got {_show(value)}")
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


_CONTROLLER_MODELS = {"paper": ControllerSpec, "rigid": RigidSpec, "pd": MotorPDSpec}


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
    history: Literal["rest"] = "rest"
    """Before t = 0 every robot rested at its initial link angle (the only history)."""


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
    order), the method's order for bs32 and dp54 (as flexsync.simulate)."""
    blowup: Positive = 1e6
    """A state entry beyond this magnitude stops the run as diverged."""
    rtol: NonNegative = 1e-6
    """Relative tolerance of bs32 and dp54 (RK4 ignores it)."""
    atol: Positive = 1e-6
    """Absolute tolerance of bs32 and dp54 [rad, rad/s] (RK4 ignores it)."""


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
    """Angles in degrees in figures."""
    settling_tol: Annotated[float, Field(gt=0, lt=1)] = 0.02
    """Settling tolerance of the summary, a fraction of the initial disagreement."""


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
    """The control law: the paper's (default), or a baseline with type = "rigid" or "pd"."""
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
_TAGGED = (
    {f"<{k}>": cls for k, cls in DISTRIBUTIONS.items()}
    | {"<delays>": DelaysSpec}
    | {f"<controller:{k}>": cls for k, cls in _CONTROLLER_MODELS.items()}
    | {f"<robots:{k}>": cls for k, cls in _ROBOT_MODELS.items()}
    | {f"<channels:{k}>": cls for k, cls in _CHANNEL_MODELS.items()}
)
_TAGS = set(_TAGGED) | {"<number>", "<per-agent>", "<per-agent-joint>", "<integer>", "<float>"}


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


# ---------------------------------------------------------------------------
# The resolved result of reading a file


@dataclass(frozen=True, eq=False)
class ScenarioRun:
    """A validated scenario file: the :class:`~flexsync.Scenario` and how to run it.

    Attributes
    ----------
    scenario : Scenario
        The experiment, validated by flexsync's constructors.
    simulation : dict
        Keyword arguments of :func:`flexsync.simulate` (``t_end``, ``dt``, ...).
    output : OutputSpec
        What ``flexsync run`` writes.
    seed : int
        The top-level seed.
    description : str
        The file's description.
    document : dict
        The plain document (after overrides) it was read from; derive variants with
        :func:`derive`.
    spec : ScenarioSpec
        The validated document.
    source : str or None
        The file it came from.
    """

    scenario: Scenario
    simulation: dict
    output: OutputSpec
    seed: int
    description: str
    document: dict = field(repr=False)
    spec: ScenarioSpec = field(repr=False)
    source: str | None = None

    def simulate(self, **changes):
        """Run :func:`flexsync.simulate` with the file's settings (``changes`` win)."""
        from flexsync.simulate import simulate

        return simulate(self.scenario, **{**self.simulation, **changes})

    def to_toml(self, *, header: str | None = None) -> str:
        """The resolved file: every value explicit (see :func:`dumps`)."""
        return dumps(
            self.scenario,
            simulation=self.simulation,
            output=self.output.model_dump(),
            seed=self.seed,
            description=self.description,
            header=header,
            channels=self._channel_table(),
        )

    def to_document(self) -> dict:
        """The resolved file as a plain dict."""
        return scenario_document(
            self.scenario,
            simulation=self.simulation,
            output=self.output.model_dump(),
            seed=self.seed,
            description=self.description,
            channels=self._channel_table(),
        )

    def _channel_table(self) -> dict | None:
        return None if self.spec.channels is None else _channel_table(self.spec)


# ---------------------------------------------------------------------------
# Reading


def load_document(path: str | os.PathLike) -> dict:
    """The plain TOML document of ``path`` (raises :class:`ScenarioFileError`)."""
    text = _read_text(path)
    return _parse(text, str(path))


def load(path: str | os.PathLike, overrides=None) -> ScenarioRun:
    """Read, validate and resolve the scenario file ``path``.

    Parameters
    ----------
    path : path
        A TOML scenario file.
    overrides : mapping or iterable, optional
        Dotted-path changes applied before validation (see :func:`apply_overrides`).

    Raises
    ------
    ScenarioFileError
        Naming every problem by its field path and line.
    """
    text = _read_text(path)
    return loads(text, overrides=overrides, source=str(path), default_name=Path(path).stem)


def loads(
    text: str,
    *,
    overrides=None,
    source: str | None = None,
    default_name: str = "scenario",
) -> ScenarioRun:
    """Read, validate and resolve a scenario from TOML ``text``."""
    doc = _parse(text, source)
    return from_document(
        doc, overrides=overrides, source=source, text=text, default_name=default_name
    )


def from_document(
    document: Mapping,
    *,
    overrides=None,
    source: str | None = None,
    text: str | None = None,
    default_name: str = "scenario",
) -> ScenarioRun:
    """Validate and resolve a plain document (the dict ``tomllib`` gives).

    ``text`` (the TOML it came from) lets problems carry line numbers.
    """
    origins = []
    if overrides:
        document, origins = _apply(document, overrides, source)
    else:
        document = _plain(document, "")
    lines = _LineIndex(text) if text is not None else None

    def locate(issue: Issue) -> Issue:
        origin = next(
            (
                o
                for p, o in reversed(origins)
                if issue.path == p or issue.path.startswith((p + ".", p + "["))
            ),
            None,
        )
        if origin is not None:
            return Issue(issue.path, issue.message, origin=origin)
        if lines is not None and issue.line is None:
            return Issue(issue.path, issue.message, line=lines.find(issue.path))
        return issue

    try:
        spec = ScenarioSpec.model_validate(document)
    except ValidationError as exc:
        issues = [_from_pydantic(e) for e in exc.errors(include_url=False)]
        raise ScenarioFileError([locate(i) for i in _dedupe(issues)], source) from None
    problems = _Problems()
    try:
        run = _resolve(spec, document, problems, source, default_name)
    except _Stop:
        run = None
    if problems.issues:
        raise ScenarioFileError([locate(i) for i in problems.issues], source) from None
    return run


def derive(base, overrides, **kwargs) -> ScenarioRun:
    """A scenario derived from ``base`` by dotted-path ``overrides``.

    ``base`` is a file path, a plain document or a :class:`ScenarioRun` (whose
    ``document`` is used). This is what a sweep calls once per member::

        base = files.load_document("ring.toml")
        runs = [files.derive(base, {"delays": d}) for d in (0.1, 0.5, 1.0)]
    """
    if isinstance(base, ScenarioRun):
        kwargs.setdefault("source", base.source)
        base = base.document
    elif isinstance(base, str | os.PathLike):
        kwargs.setdefault("source", str(base))
        kwargs.setdefault("default_name", Path(base).stem)
        base = load_document(base)
    return from_document(base, overrides=overrides, **kwargs)


def _read_text(path) -> str:
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise ScenarioFileError(
            [Issue("", f"cannot read the file: {exc.strerror or exc}")], str(path)
        ) from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioFileError(
            [Issue("", f"not UTF-8 text (byte {exc.start}); TOML files are UTF-8")], str(path)
        ) from None


_TOML_POSITION = re.compile(r"\(at line (\d+), column (\d+)\)")


def _parse(text: str, source: str | None) -> dict:
    try:
        return tomllib.loads(text)
    except RecursionError:
        raise ScenarioFileError([Issue("", "TOML nested too deeply")], source) from None
    except ValueError as exc:
        message = str(exc)
        m = _TOML_POSITION.search(message)
        line = column = None
        if m:
            line, column = int(m.group(1)), int(m.group(2))
            message = message[: m.start()].rstrip()
        path = _LineIndex(text).path_at(line) if line else ""
        raise ScenarioFileError(
            [Issue(path, f"TOML syntax error: {message}", line=line, column=column)], source
        ) from None


# ---------------------------------------------------------------------------
# pydantic errors -> issues


def _from_pydantic(err: dict) -> Issue:
    raw = tuple(err["loc"])
    kind = err["type"]
    loc = [p for p in raw if p not in _TAGS]
    if kind == "extra_forbidden":  # the last entry is the user's key, even if it looks like a tag
        loc = [p for p in raw[:-1] if p not in _TAGS] + [raw[-1]]
    value = err.get("input")
    ctx = err.get("ctx") or {}
    if kind == "extra_forbidden":
        known = _keys_at(raw[:-1])
        key = str(loc[-1])
        message = f"unknown key {key!r}"
        close = difflib.get_close_matches(key, known, n=1, cutoff=0.6)
        if close:
            message += f"; did you mean {close[0]!r}?"
        if known:
            message += f" (allowed here: {', '.join(known)})"
        if len(loc) > 2 and loc[:2] in (["robots", "plant"], ["robots", "model"]):
            others = [
                k
                for k, other in ROBOT_KINDS.items()
                if f"<robots:{k}>" not in raw and key in other.fields
            ]
            if others:
                message += f"; {key!r} is a parameter of robots.type = {json.dumps(others[0])}"
        if len(loc) > 1 and key in ScenarioSpec.model_fields:
            message += (
                f"; {key!r} is a top-level key: in TOML it must come before the first "
                "[table] header, or every key after a header belongs to that table"
            )
        return Issue(_format_path(loc), message)
    if kind == "missing":
        return Issue(_format_path(loc), "required, but missing")
    tag = raw[-1] if raw and raw[-1] in _TAGS else None
    got = f", got {_show(value)}"
    if kind in ("float_type", "float_parsing"):
        if "<robots:arm>" in raw and any(p in ARM_AGENT_FIELDS for p in loc[-2:]):
            what = "a number, or a list with one number per arm (this is per arm, not per link)"
        elif tag == "<number>" and len(raw) >= 2 and raw[-2] not in ("value", "delays"):
            what = "a number, a list with one number per agent, or a list of per-joint lists"
        else:
            what = "a number"
        message = f"expected {what}{got}"
    elif kind == "finite_number":
        message = f"expected a finite number{got}"
    elif kind in ("int_type", "int_parsing", "int_from_float"):
        message = f"expected an integer{got}"
    elif kind == "bool_type":
        message = f"expected true or false{got}"
    elif kind == "string_type":
        message = f"expected a string{got}"
    elif kind == "list_type":
        message = f"expected a list{got}"
    elif kind in ("model_type", "model_attributes_type", "dict_type"):
        message = f"expected a table{got}"
    elif kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        op = {
            "greater_than": ">",
            "greater_than_equal": ">=",
            "less_than": "<",
            "less_than_equal": "<=",
        }[kind]
        bound = next(iter(ctx.values()))
        if isinstance(bound, int):
            message = f"expected an integer {op} {bound}{got}"
        else:
            message = f"expected a number {op} {bound:g}{got}"
    elif kind in ("too_short", "too_long"):
        lo = ctx.get("min_length")
        n = ctx.get("actual_length")
        message = f"expected {'at least' if kind == 'too_short' else 'at most'} "
        if kind == "too_short":
            message += f"{lo} item{'s' if lo != 1 else ''}, got {n}"
        else:
            message += f"{ctx.get('max_length')} items, got {n}"
        if len(loc) >= 2 and loc[-2] == "edges":
            message += " (an edge is [sender, receiver])"
        if len(loc) >= 2 and loc[-2] == "per_edge":
            message += " (a channel is [sender, receiver, delay])"
    elif kind == "literal_error":
        expected = str(ctx.get("expected", ""))
        options = re.findall(r"'([^']*)'", expected)
        expected = re.sub(r"'([^']*)'", lambda m: json.dumps(m.group(1)), expected)
        message = f"expected {expected}{got}"
        if isinstance(value, str):
            close = difflib.get_close_matches(value, options, n=1, cutoff=0.6)
            if close:
                message += f"; did you mean {json.dumps(close[0])}?"
        if loc == ["robots", "preset"] and isinstance(value, str) and value in PRESETS:
            owner = json.dumps(PRESETS[value].kind)
            message += f"; {json.dumps(value)} is a preset of robots.type = {owner}"
    elif kind == "union_tag_invalid":
        tag_value = str(ctx.get("tag", "")).strip("<>")
        what, key, names = "distribution", "distribution", list(DISTRIBUTIONS)
        for prefix, label, field_key, options in (
            ("controller:", "controller type", "type", CONTROLLER_TYPES),
            ("robots:", "robot type", "type", ROBOT_TYPES),
            ("channels:", "channel kind", "kind", CHANNEL_KINDS),
        ):
            if tag_value.startswith(prefix):
                tag_value = tag_value.removeprefix(prefix)
                what, key, names = label, field_key, list(options)
        message = f"unknown {what} {json.dumps(tag_value)}; expected one of " + ", ".join(
            json.dumps(n) for n in names
        )
        close = difflib.get_close_matches(tag_value, names, n=1, cutoff=0.6)
        if close:
            message += f"; did you mean {json.dumps(close[0])}?"
        loc = loc + [key]
    elif kind == "union_tag_not_found" and loc and loc[-1] == "channels":
        names = ", ".join(json.dumps(n) for n in CHANNEL_KINDS)
        if isinstance(value, dict):
            message = f"the channels table needs the key 'kind' (one of {names})"
            if "kind" in value:
                message += f", got {_show(value['kind'])}"
                loc = loc + ["kind"]
        else:
            message = f"expected a table with the key 'kind' (one of {names}){got}"
    elif kind == "union_tag_not_found":
        names = ", ".join(json.dumps(n) for n in DISTRIBUTIONS)
        if isinstance(value, dict):
            message = f"a distribution table needs the key 'distribution' (one of {names})"
            if "distribution" in value:
                message += f", got {_show(value['distribution'])}"
        else:
            message = f"expected a table with the key 'distribution' (one of {names}){got}"
    elif kind == "value_error":
        message = str(err.get("msg", "")).removeprefix("Value error, ")
    else:
        message = f"{err.get('msg', kind)}{got}"
    return Issue(_format_path(loc), message)


def _keys_at(loc: tuple) -> list[str]:
    """Field names of the model at ``loc`` (with union tags), for "did you mean"."""
    cls: type[BaseModel] | None = ScenarioSpec
    for part in loc:
        if part in _TAGGED:
            cls = _TAGGED[part]
        elif isinstance(part, int) or part in _TAGS:
            continue
        elif cls is not None and part in cls.model_fields:
            models = _models_in(cls.model_fields[part].annotation)
            cls = models[0] if len(models) == 1 else None
        else:
            return []
    return list(cls.model_fields) if cls is not None else []


def _models_in(annotation) -> list[type[BaseModel]]:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    out: list[type[BaseModel]] = []
    for arg in get_args(annotation) if get_origin(annotation) is not None else ():
        for m in _models_in(arg):
            if m not in out:
                out.append(m)
    return out


def _dedupe(issues: list[Issue]) -> list[Issue]:
    seen, out = set(), []
    for i in issues:
        if (i.path, i.message) not in seen:
            seen.add((i.path, i.message))
            out.append(i)
    return out


def _format_path(parts) -> str:
    out = ""
    for p in parts:
        if isinstance(p, int):
            out += f"[{p}]"
        else:
            out += f".{p}" if out else str(p)
    return out


def _show(value, limit: int = 60) -> str:
    """A value as a TOML user would write it, shortened."""
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, str):
        text = json.dumps(value, ensure_ascii=False)
    elif isinstance(value, float):
        text = repr(value)
    elif isinstance(value, dict):
        text = "{" + ", ".join(f"{k} = {_show(v, limit)}" for k, v in value.items()) + "}"
        text = f"a table {text}"
    elif isinstance(value, list | tuple):
        text = "[" + ", ".join(_show(v, limit) for v in value) + "]"
    else:
        text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


# ---------------------------------------------------------------------------
# Resolution: document -> Scenario


class _Problems:
    def __init__(self):
        self.issues: list[Issue] = []
        self.agents_from = "robots.n_agents"  # where the sizes came from, for messages
        self.joints_from = "robots.n_joints"

    def add(self, path: str, message: str) -> None:
        self.issues.append(Issue(path, message))

    def stop_if_any(self) -> None:
        if self.issues:
            raise _Stop

    @contextmanager
    def at(self, path: str, fields: Iterable[str] = (), n_joints: int = 1) -> Iterator[None]:
        """Map a ValueError/TypeError of a flexsync constructor to a field path."""
        try:
            yield
        except (ValueError, TypeError) as exc:
            self.add(*_map_message(path, str(exc), tuple(fields), n_joints))


_LEADING = re.compile(
    r"^(?P<name>[A-Za-z_][\w.]*)(?P<index>(\[[^\]]*\])*)(?P<sep>:\s*|\s+)(?P<rest>.*)$", re.S
)


def _map_message(section: str, message: str, fields: tuple, n_joints: int) -> tuple[str, str]:
    """``("network", "weights[2] must be > 0")`` -> ``("network.weights[2]", "must be > 0")``."""
    m = _LEADING.match(message)
    if m:
        name = m.group("name").split(".")[-1]
        if name in fields:
            index = ""
            for inner in re.findall(r"\[([^\]]*)\]", m.group("index")):
                numbers = [int(x) for x in re.findall(r"-?\d+", inner)]
                if "agent" in inner and n_joints == 1:
                    numbers = numbers[:1]
                index += "".join(f"[{k}]" for k in numbers)
            path = f"{section}.{name}{index}" if section else f"{name}{index}"
            return path, m.group("rest")
    return section, message


def _resolve(spec: ScenarioSpec, document: dict, problems: _Problems, source, default_name):
    n_agents, n_joints = _sizes(spec, problems)
    if spec.robots.type == "arm" and spec.controller.type != "paper":
        problems.add(
            "controller.type",
            'arms (robots.type = "arm") run the paper\'s controller only (flexsync.armloop); '
            f'got controller.type = {json.dumps(spec.controller.type)}; use type = "paper"',
        )
    problems.stop_if_any()
    shape = (n_agents, n_joints)
    plant, model = _robots(spec.robots, shape, problems)
    graph = _network(spec.network, n_agents, spec.seed, problems)
    controller, gains = _controller(spec.controller, shape, problems)
    initial = _initial(spec.initial, shape, spec.seed, problems)
    problems.stop_if_any()
    try:
        graph.require(controller.connectivity)
    except ValueError as exc:
        needs = {"strong": "a strongly connected", "spanning_tree": "a spanning tree in the"}
        law = (
            f"controller.proposition = {controller.proposition}"
            if isinstance(controller, PaperController)
            else f"controller.type = {json.dumps(spec.controller.type)}"
        )
        problems.add("network", f"{exc}; {law} needs {needs[controller.connectivity]} network")
    delays = _delays(spec.delays, spec.network, graph, spec.seed, problems)
    problems.stop_if_any()
    channels = None
    if spec.channels is not None:
        channels = _channels(spec, graph, delays, problems)
        problems.stop_if_any()
    if getattr(controller, "proposition", None) == 1 and (
        np.any(delays > 0) or channels is not None
    ):
        if channels is not None:
            problems.add(
                "controller.proposition",
                "Proposition 1 assumes no delays (A.1), but [channels] delays every channel; "
                "use proposition = 2",
            )
            raise _Stop
        problems.add(
            "controller.proposition",
            "Proposition 1 assumes no delays (A.1), but the delays go up to "
            f"{delays.max():g} s; use proposition = 2 for delayed channels",
        )
        raise _Stop
    name = spec.name if spec.name is not None else default_name
    with problems.at(""):
        scenario = Scenario(
            plant=plant,
            model=model,
            graph=graph,
            controller=controller,
            delays=delays,
            channels=channels,
            name=name,
            **initial,
        )
    problems.stop_if_any()
    sim = _resolved_simulation(spec.simulation)
    _check_simulation(sim, scenario, problems)
    return ScenarioRun(
        scenario=scenario,
        simulation=sim,
        output=spec.output,
        seed=spec.seed,
        description=spec.description,
        document=document,
        spec=spec,
        source=source,
    )


def _shape(value) -> tuple[int | None, int | None]:
    """``(agents, joints)`` that a value gives (``None`` where it says nothing); a
    single per-joint list in a list, ``[[a, b]]``, is for every agent."""
    if isinstance(value, list):
        if any(isinstance(x, list) for x in value):
            joints = len(value[0]) if isinstance(value[0], list) else 0
            return (None if len(value) == 1 else len(value)), joints
        return len(value), None
    return None, None


def _sizes(spec: ScenarioSpec, problems: _Problems) -> tuple[int, int]:
    """Number of agents and joints, from n_agents, the preset and the robot lists."""
    robots = spec.robots
    n_agents = n_joints = None
    agents_from = joints_from = None
    if robots.n_agents is not None:
        n_agents, agents_from = robots.n_agents, "robots.n_agents"
    if robots.n_joints is not None:
        n_joints, joints_from = robots.n_joints, "robots.n_joints"
    if robots.preset is not None:
        preset = PRESETS[robots.preset]
        sample, where = preset.sample(), f"robots.preset = {robots.preset!r}"
        fixed = {}
        if preset.fixed_agents:
            fixed["n_agents"] = (sample.n_agents, "robots")
        if sample.n_joints > 1:  # a preset of one joint broadcasts to any number
            fixed["n_joints"] = (sample.n_joints, "joints")
        for key, (value, what) in fixed.items():
            given = getattr(robots, key)
            if given is not None and given != value:
                problems.add(
                    f"robots.{key}",
                    f"the {robots.preset!r} preset has {value} {what}, got {key} = {given}",
                )
                return 0, 0
        if "n_agents" in fixed:
            n_agents, agents_from = sample.n_agents, where
        if "n_joints" in fixed:
            n_joints, joints_from = sample.n_joints, where
    tables = [("robots.plant", robots.plant), ("robots.model", robots.model)]
    if robots.model is not None and robots.model.relative_error is not None:
        tables.append(("robots.model.relative_error", robots.model.relative_error))
    candidates = [
        (f"{prefix}.{name}", getattr(table, name))
        for prefix, table in tables
        if table is not None
        for name in ROBOT_KINDS[robots.type].fields
    ]
    candidates += [(f"initial.{k}", getattr(spec.initial, k)) for k in INITIAL_FIELDS]
    candidates += [
        (f"controller.{k}", getattr(spec.controller, k))
        for k in GAINS + BASELINE_GAINS
        if hasattr(spec.controller, k)
    ]
    for path, value in candidates:
        n, k = _shape(value)
        if n is not None and n_agents is None:
            n_agents, agents_from = n, path
        if k is not None and n_joints is None:
            n_joints, joints_from = k, path
    if n_agents is None and spec.network.adjacency is not None:
        n_agents, agents_from = len(spec.network.adjacency), "network.adjacency"
    if n_agents is None:
        problems.add(
            "robots.n_agents",
            "required: no preset, per-agent list or adjacency matrix says how many robots "
            "there are",
        )
        return 0, 0
    if not 2 <= n_agents <= MAX_AGENTS:
        problems.add(agents_from, f"expected 2 to {MAX_AGENTS} robots, got {n_agents}")
        return 0, 0
    if n_joints is None:
        n_joints, joints_from = 1, "default"
    if not 1 <= n_joints <= MAX_JOINTS:
        problems.add(joints_from, f"expected 1 to {MAX_JOINTS} joints per robot, got {n_joints}")
        return 0, 0
    problems.agents_from, problems.joints_from = agents_from, joints_from
    return n_agents, n_joints


def _array(value, shape: tuple[int, int], path: str, problems: _Problems) -> np.ndarray | None:
    """A number, per-agent list, per-joint lists or one per-joint list for every agent
    (``[[a, b]]``) as an ``(N, n)`` array."""
    n_agents, n_joints = shape
    if isinstance(value, list):
        nested = any(isinstance(x, list) for x in value)
        if nested and len(value) == 1:
            value = value * n_agents
        if len(value) != n_agents:
            hint = ""
            if not nested and n_joints > 1 and len(value) == n_joints:
                hint = f" (one value per joint for every robot is [{_show(value)}])"
            problems.add(
                path,
                f"{len(value)} values, but there are {n_agents} robots (from "
                f"{problems.agents_from}); give one value per robot or a single number" + hint,
            )
            return None
        if nested:
            for i, row in enumerate(value):
                if not isinstance(row, list) or len(row) != n_joints:
                    got = len(row) if isinstance(row, list) else "not a list"
                    problems.add(
                        f"{path}[{i}]",
                        f"expected a list of {n_joints} value{'s' if n_joints != 1 else ''} "
                        f"(one per joint, from "
                        f"{problems.joints_from}), got {got}",
                    )
                    return None
            return np.array(value, dtype=float)
        return np.repeat(np.array(value, dtype=float)[:, None], n_joints, axis=1)
    return np.full(shape, float(value))


def _parameter(kind: _RobotKind, name: str, value, shape, path: str, problems: _Problems):
    """A parameter as a table gives it, as an ``(N, n)`` array (``(N,)`` per agent)."""
    if name not in kind.per_agent:
        return _array(value, shape, path, problems)
    out = _array(value, (shape[0], 1), path, problems)
    return None if out is None else out[:, 0]


def _robots(spec, shape, problems: _Problems):
    """The plant and the nominal model (``None``: the plant) of ``[robots]``."""
    kind = ROBOT_KINDS[spec.type]
    preset_plant = preset_model = None
    if spec.preset is not None:
        preset_plant, preset_model = PRESETS[spec.preset].build(shape[0])

    def broadcast(robots, name):
        return np.array(np.broadcast_to(getattr(robots, name), kind.array_shape(name, shape)))

    plant_table = spec.plant or kind.plant()
    plant_values = {}
    for name in kind.fields:
        given = getattr(plant_table, name)
        path = f"robots.plant.{name}"
        if given is not None:
            plant_values[name] = _parameter(kind, name, given, shape, path, problems)
        elif preset_plant is not None:
            plant_values[name] = broadcast(preset_plant, name)
        elif name in kind.defaults:
            plant_values[name] = np.full(kind.array_shape(name, shape), kind.defaults[name])
        else:
            problems.add(path, "required, but missing (no robots.preset gives it)")
    if any(v is None for v in plant_values.values()) or len(plant_values) < len(kind.fields):
        return None, None
    with problems.at("robots.plant", kind.fields, shape[1]):
        plant = kind.cls(**plant_values)
    if problems.issues:
        return None, None
    table = spec.model
    if table is None:
        if preset_model is None:
            return plant, None
        table = kind.model()
    base = table.base or ("preset" if preset_model is not None else "plant")
    if base == "preset" and preset_plant is None:
        problems.add("robots.model.base", "'preset' needs robots.preset; use 'plant'")
        return plant, None
    # A preset without a nominal model of its own is its own model.
    if base == "plant":
        base_robots = plant
    else:
        base_robots = preset_plant if preset_model is None else preset_model
    rel = table.relative_error or kind.errors()
    model_values = {}
    for name in kind.fields:
        given, err = getattr(table, name), getattr(rel, name)
        if given is not None and err is not None:
            problems.add(
                f"robots.model.relative_error.{name}",
                f"robots.model.{name} is also given; give the value or its relative error",
            )
            continue
        if given is not None:
            value = _parameter(kind, name, given, shape, f"robots.model.{name}", problems)
        elif err is not None:
            path = f"robots.model.relative_error.{name}"
            e = _parameter(kind, name, err, shape, path, problems)
            value = None if e is None else getattr(plant, name) * (1.0 + e)
        else:
            value = broadcast(base_robots, name)
        model_values[name] = value
    if len(model_values) < len(kind.fields) or any(v is None for v in model_values.values()):
        return plant, None
    model = None
    with problems.at("robots.model", kind.fields, shape[1]):
        model = kind.cls(**model_values)
    return plant, model


def _derived_rng(seed: int, path: str) -> np.random.Generator:
    """The generator of a random part without its own seed: the top-level seed and a
    stream named by the field's path (stable across versions)."""
    return np.random.default_rng(
        np.random.SeedSequence(seed, spawn_key=(zlib.crc32(path.encode()),))
    )


def _network(spec: NetworkSpec, n_agents: int, seed: int, problems: _Problems) -> Graph | None:
    forms = [k for k in ("generator", "edges", "adjacency") if getattr(spec, k) is not None]
    if len(forms) != 1:
        given = f"got {', '.join(forms)}" if forms else "got none"
        problems.add("network", f"give exactly one of generator, edges or adjacency; {given}")
        return None
    form = forms[0]
    ok = True
    only = {
        "weights": ("edges", form == "edges"),
        "directed": ("generator = 'path'", spec.generator == "path"),
        "p": ("generator = 'random_strongly_connected'", spec.generator == _RANDOM_GRAPH),
        "seed": ("generator = 'random_strongly_connected'", spec.generator == _RANDOM_GRAPH),
    }
    for key, (needs, allowed) in only.items():
        if getattr(spec, key) is not None and not allowed:
            problems.add(f"network.{key}", f"only used with network.{needs}")
            ok = False
    if spec.generator == _RANDOM_GRAPH and spec.p is None:
        problems.add("network.p", "required with generator = 'random_strongly_connected'")
        ok = False
    if not ok:
        return None
    fields = ("edges", "weights", "adjacency", "p", "n_agents")
    graph = None
    if form == "generator":
        with problems.at("network", fields):
            if spec.generator == "path":
                graph = Graph.path(
                    n_agents, directed=True if spec.directed is None else spec.directed
                )
            elif spec.generator == _RANDOM_GRAPH:
                rng = spec.seed if spec.seed is not None else _derived_rng(seed, "network")
                graph = Graph.random_strongly_connected(n_agents, spec.p, seed=rng)
            else:
                graph = getattr(Graph, spec.generator)(n_agents)
        return graph
    if form == "edges":
        edges = spec.edges
        seen: dict[tuple[int, int], int] = {}
        for k, (s, r) in enumerate(edges):
            for node in (s, r):
                if node >= n_agents:
                    problems.add(
                        f"network.edges[{k}]",
                        f"node {node} does not exist; agents are 0..{n_agents - 1}",
                    )
                    break
            else:
                if s == r:
                    problems.add(f"network.edges[{k}]", f"self-loop at node {s} is not allowed")
                elif (s, r) in seen:
                    problems.add(
                        f"network.edges[{k}]",
                        f"edge [{s}, {r}] is given twice (also network.edges[{seen[(s, r)]}])",
                    )
                else:
                    seen[(s, r)] = k
        if spec.weights is not None and len(spec.weights) != len(edges):
            problems.add("network.weights", f"{len(spec.weights)} weights for {len(edges)} edges")
        if problems.issues:
            return None
        with problems.at("network", fields):
            graph = Graph.from_edges(n_agents, [tuple(e) for e in edges], spec.weights)
        return graph
    a = spec.adjacency
    if len(a) != n_agents or any(len(row) != n_agents for row in a):
        rows = {len(row) for row in a}
        cols = rows.pop() if len(rows) == 1 else "ragged"
        problems.add(
            "network.adjacency",
            f"expected a {n_agents}x{n_agents} matrix (one row and column per robot), got "
            f"{len(a)}x{cols}",
        )
        return None
    with problems.at("network", fields):
        graph = Graph.from_adjacency(a)
    return graph


_RANDOM_GRAPH = "random_strongly_connected"


def _draw(spec, shape, rng: np.random.Generator, path: str, problems: _Problems):
    kind = spec.distribution
    if kind == "uniform":
        if spec.high < spec.low:
            problems.add(f"{path}.high", f"must be >= low = {spec.low!r}, got {spec.high!r}")
            return None
        return rng.uniform(spec.low, spec.high, size=shape)
    if kind == "normal":
        return spec.mean + spec.std * rng.standard_normal(size=shape)
    if kind == "lognormal":
        return rng.lognormal(math.log(spec.median), spec.sigma, size=shape)
    if kind == "exponential":
        return spec.offset + rng.exponential(spec.mean, size=shape)
    values = np.array(spec.values, dtype=float)
    p = None
    if spec.weights is not None:
        w = np.array(spec.weights, dtype=float)
        if w.shape != values.shape:
            problems.add(
                f"{path}.weights", f"{w.size} weights for {values.size} values; give one each"
            )
            return None
        if w.sum() <= 0:
            problems.add(f"{path}.weights", "must not all be 0")
            return None
        p = w / w.sum()
    return rng.choice(values, size=shape, p=p)


def _random(spec, shape, seed: int, path: str, problems: _Problems):
    rng = np.random.default_rng(spec.seed) if spec.seed is not None else _derived_rng(seed, path)
    try:
        with np.errstate(all="ignore"):
            out = _draw(spec, shape, rng, path, problems)
    except (ValueError, OverflowError) as exc:
        problems.add(path, f"cannot draw from this distribution: {exc}")
        return None
    if out is not None and not np.all(np.isfinite(out)):
        problems.add(path, "the distribution gave non-finite values; narrow its parameters")
        return None
    return out


def _baseline(spec, shape, problems: _Problems):
    gains = {}
    for name in BASELINE_GAINS:
        value = getattr(spec, name)
        gains[name] = (
            _array(value, shape, f"controller.{name}", problems)
            if isinstance(value, list)
            else float(value)
        )
    if any(v is None for v in gains.values()):
        return None, None
    controller = resolved = None
    with problems.at("controller", BASELINE_GAINS + ("measure",)):
        if spec.type == "rigid":
            controller = RigidConsensus(measure=spec.measure, **gains)
        else:
            controller = MotorPD(**gains)
        resolved = controller.resolve(*shape)
    return controller, resolved


def _controller(spec, shape, problems: _Problems):
    if spec.type != "paper":
        return _baseline(spec, shape, problems)
    gains = {}
    for name in GAINS:
        value = getattr(spec, name)
        gains[name] = (
            _array(value, shape, f"controller.{name}", problems)
            if isinstance(value, list)
            else float(value)
        )
    if any(v is None for v in gains.values()):
        return None, None
    if spec.proposition == 1:
        for name in ("b1", "b2"):
            if np.any(np.asarray(gains[name]) != 0):
                problems.add(
                    f"controller.{name}",
                    f"must be 0 for Proposition 1 (law (8) has no b terms), got "
                    f"{_show(getattr(spec, name))}; use proposition = 2",
                )
        if problems.issues:
            return None, None
    controller = resolved = None
    with problems.at("controller", GAINS + ("proposition", "realisation", "motor_damping")):
        controller = PaperController(
            proposition=spec.proposition,
            realisation=spec.realisation,
            motor_damping=spec.motor_damping,
            **gains,
        )
        resolved = controller.resolve(*shape)
    return controller, resolved


def _initial(spec: InitialSpec, shape, seed: int, problems: _Problems) -> dict:
    out = {}
    for name in INITIAL_FIELDS:
        value = getattr(spec, name)
        path = f"initial.{name}"
        if value is None:
            continue
        if isinstance(value, BaseModel):
            out[name] = _random(value, shape, seed, path, problems)
        else:
            out[name] = _array(value, shape, path, problems)
    if "q2_0" not in out and out.get("q1_0") is not None:
        out["q2_0"] = out["q1_0"]
    return out


def _delays(delays, network: NetworkSpec, graph: Graph, seed: int, problems: _Problems):
    if not isinstance(delays, DelaysSpec):
        return _channel_delays(float(delays), graph, "delays", problems)
    forms = [k for k in ("value", "per_edge", "matrix", "random") if getattr(delays, k) is not None]
    if len(forms) != 1:
        given = f"got {', '.join(forms)}" if forms else "got none"
        problems.add("delays", f"give exactly one of value, per_edge, matrix or random; {given}")
        return None
    form = forms[0]
    n = graph.n_agents
    if form == "value":
        return _channel_delays(delays.value, graph, "delays.value", problems)
    if form == "matrix":
        m = delays.matrix
        if len(m) != n or any(len(row) != n for row in m):
            problems.add(
                "delays.matrix", f"expected a {n}x{n} matrix (one row and column per robot)"
            )
            return None
        return _channel_delays(np.array(m, dtype=float), graph, "delays.matrix", problems)
    if form == "random":
        values = _random(delays.random, (graph.n_edges,), seed, "delays.random", problems)
        if values is None:
            return None
        if np.any(values < 0):
            e = int(np.argmax(values < 0))
            problems.add(
                "delays.random",
                f"drew a negative delay {float(values[e])!r} for channel {graph.senders[e]} -> "
                f"{graph.receivers[e]}; use a distribution bounded below by 0",
            )
            return None
        return _channel_delays(values, graph, "delays.random", problems)
    items = delays.per_edge
    known = set(zip(graph.senders.tolist(), graph.receivers.tolist(), strict=True))
    lookup: dict[tuple[int, int], float] = {}
    if items and not isinstance(items[0], list):
        if network.edges is None:
            problems.add(
                "delays.per_edge",
                "plain numbers follow the order of network.edges, but the network is "
                "given by a generator or adjacency; give [sender, receiver, delay] triples",
            )
            return None
        if len(items) != len(network.edges):
            problems.add(
                "delays.per_edge",
                f"{len(items)} delays for {len(network.edges)} edges in network.edges",
            )
            return None
        lookup = {(s, r): float(v) for (s, r), v in zip(network.edges, items, strict=True)}
    else:
        for k, item in enumerate(items):
            s, r, value = item
            bad = [j for j in (0, 1) if type(item[j]) is not int]
            if bad:
                problems.add(
                    f"delays.per_edge[{k}][{bad[0]}]",
                    f"expected an integer node index, got {_show(item[bad[0]])}",
                )
                continue
            if (s, r) not in known:
                problems.add(
                    f"delays.per_edge[{k}]",
                    f"channel {s} -> {r} is not in the network",
                )
            elif (s, r) in lookup:
                problems.add(f"delays.per_edge[{k}]", f"channel {s} -> {r} is given twice")
            else:
                lookup[(s, r)] = float(value)
        missing = sorted(known - set(lookup))
        if missing and not problems.issues:
            shown = ", ".join(f"[{s}, {r}]" for s, r in missing[:8])
            more = f" and {len(missing) - 8} more" if len(missing) > 8 else ""
            problems.add(
                "delays.per_edge", f"no delay for the channels (sender, receiver) {shown}{more}"
            )
        if problems.issues:
            return None
    return _channel_delays(lookup, graph, "delays.per_edge", problems)


def _channel_delays(value, graph: Graph, path: str, problems: _Problems):
    out = None
    with problems.at(path):
        out = resolve_delays(value, graph)
    return out


def channel_seed(seed: int, k: int) -> int:
    """The seed of channel ``k`` (in channel order) of a ``[channels]`` table whose
    ``seed`` is ``seed``: ``SeedSequence(seed, spawn_key=(k,))``'s first 63-bit word."""
    state = np.random.SeedSequence(seed, spawn_key=(k,)).generate_state(1, np.uint64)[0]
    return int(state >> np.uint64(1))


def _channel_table(spec: ScenarioSpec) -> dict:
    """The ``[channels]`` table with its defaults made explicit (``t_end``, ``seed``)."""
    table = spec.channels.model_dump(exclude_none=True)
    if "t_end" in type(spec.channels).model_fields and "t_end" not in table:
        table["t_end"] = spec.simulation.t_end
    if "seed" in type(spec.channels).model_fields and "seeds" not in table:
        table.setdefault("seed", spec.seed)
    if "burst" in table:
        table["burst"] = list(table["burst"])
    return {k: table[k] for k in type(spec.channels).model_fields if k in table}


def _build_channels(table: Mapping, n_edges: int) -> tuple:
    """One channel per edge from a ``[channels]`` table (defaults explicit)."""
    kind = table["kind"]
    params = {k: v for k, v in table.items() if k not in ("kind", "seed", "seeds")}
    if kind == "sine":
        return (SineDelay(**params),) * n_edges
    if kind == "switching":
        return (SwitchingDelay(tuple(params["times"]), tuple(params["values"]),
                               params.get("in_order", True)),) * n_edges  # fmt: skip
    if kind == "sampled":
        if params.get("burst") is not None:
            params["burst"] = tuple(params["burst"])
        seeds = table.get("seeds")
        if seeds is None:
            seeds = [channel_seed(table.get("seed", 0), k) for k in range(n_edges)]
        return tuple(Sampled(seed=int(sd), **params) for sd in seeds)
    make = SwitchingDelay.jitter if kind == "jitter" else SwitchingDelay.random_walk
    return tuple(make(seed=channel_seed(table["seed"], k), **params) for k in range(n_edges))


def _channels(spec: ScenarioSpec, graph: Graph, delays, problems: _Problems):
    ch = spec.channels
    if np.any(np.asarray(delays) != 0):
        problems.add("delays", "[channels] replaces the delays of every channel; leave delays out")
    if ch.kind == "switching" and len(ch.times) != len(ch.values):
        problems.add(
            "channels.values", f"{len(ch.values)} values for {len(ch.times)} times; give one each"
        )
    if ch.kind == "sampled":
        if ch.seeds is not None and ch.seed is not None:
            problems.add("channels.seeds", "give seed or seeds, not both")
        elif ch.seeds is not None and len(ch.seeds) != graph.n_edges:
            problems.add(
                "channels.seeds",
                f"{len(ch.seeds)} seeds for {graph.n_edges} channels; give one per channel",
            )
        if ch.offset * ch.rate >= 1:
            problems.add(
                "channels.offset", f"must be < 1 / rate = {1 / ch.rate:g} s, got {ch.offset!r}"
            )
    if ch.kind in ("jitter", "random_walk"):
        t_end = ch.t_end if ch.t_end is not None else spec.simulation.t_end
        if t_end / ch.period > MAX_STEPS:
            problems.add(
                "channels.period",
                f"t_end / period = {t_end / ch.period:.3g} switches; at most {MAX_STEPS:.0e}",
            )
    if problems.issues:
        return None
    fields = tuple(type(ch).model_fields)
    out = None
    with problems.at("channels", fields):
        out = _build_channels(_channel_table(spec), graph.n_edges)
    return out


def _resolved_simulation(spec: SimulationSpec) -> dict:
    """The arguments of flexsync.simulate, every default made explicit."""
    sim = spec.model_dump()
    if sim["discontinuity_order"] is None:
        sim["discontinuity_order"] = default_discontinuity_order(sim["solver"])
    return {key: value for key, value in sim.items() if value is not None}


def _check_simulation(sim: dict, scenario: Scenario, problems: _Problems) -> None:
    """The checks of flexsync.solvers.grid.make_grid, and the size of the run, without
    building the grid."""
    t_end, dt, times = sim["t_end"], sim["dt"], sim.get("times")
    if dt > t_end:
        problems.add("simulation.dt", f"must be <= simulation.t_end = {t_end:g} s, got {dt:g} s")
    if times is not None:
        with problems.at("simulation", SIMULATION_FIELDS):
            check_output_times(times, t_end, sim["save_every"])
    from flexsync.simulate import solver_problem

    problem = solver_problem(scenario, sim["solver"])
    if problem is not None:
        problems.add("simulation.solver", problem)
        return
    if not sim["solver"].startswith("rk4"):
        return  # the fixed-step checks below are RK4's
    delays = scenario.delays
    positive = delays[delays > 0]
    if positive.size and dt > positive.min() * (1 + 1e-12):
        problems.add(
            "simulation.dt",
            f"must be <= the smallest nonzero delay ({positive.min():g} s), got {dt:g} s",
        )
    omega = float(np.sqrt(scenario.plant.stiffness / scenario.plant.motor_inertia).max())
    if dt * omega > RK4_LIMIT:
        problems.add(
            "simulation.dt",
            f"{dt:g} s is too large for the stiffest joint: sqrt(K/J) = {omega:.3g} rad/s "
            f"puts dt * sqrt(K/J) = {dt * omega:.3g} outside RK4's stability region; "
            f"use dt <= {RK4_LIMIT / omega:.3g} s",
        )
    problems.stop_if_any()
    steps = t_end / dt
    if steps > MAX_STEPS:
        problems.add(
            "simulation.dt",
            f"t_end / dt = {steps:.3g} steps; at most {MAX_STEPS:.0e} (raise dt or lower t_end)",
        )
        raise _Stop
    records = steps / sim["save_every"] + 1 if times is None else len(times)
    rows = 30  # floats kept per output time, agent and joint (states, signals, copies)
    size = records * scenario.n_agents * scenario.n_joints * rows * 8
    if size > MAX_RECORD_BYTES:
        problems.add(
            "simulation.save_every",
            f"the run would record about {size / 2**30:.1f} GiB (at most "
            f"{MAX_RECORD_BYTES / 2**30:.0f} GiB); raise save_every or lower t_end",
        )
    order = sim["discontinuity_order"]
    distinct = np.unique(positive)
    if distinct.size and order:
        reach = int(min(order, t_end / distinct[0] + 1))
        work = max(
            math.comb(distinct.size + k - 2, k - 1) * distinct.size for k in range(1, reach + 1)
        )
        if work > MAX_BREAKPOINT_WORK:
            problems.add(
                "simulation.discontinuity_order",
                f"{distinct.size} distinct delays give too many breakpoints of order "
                f"{order} (~{work:.2g}); lower discontinuity_order (1 lands on the delays "
                "themselves) or use fewer distinct delays",
            )
    problems.stop_if_any()
    if scenario.channels is not None:
        if steps <= 2_000_000:
            from flexsync.simulate import _grid

            with problems.at("simulation", SIMULATION_FIELDS):
                _grid(scenario, t_end, dt, order, sim["save_every"], sim["solver"], times)
        return
    if steps <= 2_000_000:
        from flexsync.solvers.grid import make_grid

        with problems.at("simulation", SIMULATION_FIELDS):
            make_grid(t_end, dt, delays, order=order, save_every=sim["save_every"], outputs=times)


# ---------------------------------------------------------------------------
# Dotted-path overrides


_SEGMENT = re.compile(r"^([A-Za-z0-9_\-]+)((?:\[\d+\])*)$")


def parse_path(path: str) -> tuple[str | int, ...]:
    """``"network.edges[3]"`` -> ``("network", "edges", 3)``."""
    if not isinstance(path, str) or not path:
        raise ValueError(f"a path must be a non-empty string like 'controller.lam1', got {path!r}")
    parts: list[str | int] = []
    for segment in path.split("."):
        m = _SEGMENT.match(segment.strip())
        if not m:
            raise ValueError(
                f"bad path {path!r}: segment {segment!r} is not a key (letters, digits, _ or -) "
                "optionally followed by [index]"
            )
        parts.append(m.group(1))
        parts.extend(int(i) for i in re.findall(r"\[(\d+)\]", m.group(2)))
    return tuple(parts)


def set_path(document: dict, path: str | tuple, value) -> None:
    """Set ``document[path] = value`` in place, creating tables on the way.

    A list index may equal the list's length to append.
    """
    parts = parse_path(path) if isinstance(path, str) else tuple(path)
    text = path if isinstance(path, str) else _format_path(parts)
    node: Any = document
    for depth, part in enumerate(parts):
        last = depth == len(parts) - 1
        where = _format_path(parts[:depth]) or "the document"
        if isinstance(part, int):
            if not isinstance(node, list):
                raise ValueError(f"{text}: {where} is not a list, so [{part}] does not apply")
            if part > len(node):
                raise ValueError(
                    f"{text}: index {part} is out of range ({where} has {len(node)} entries)"
                )
            if last:
                if part == len(node):
                    node.append(value)
                else:
                    node[part] = value
                return
            if part == len(node):
                node.append({} if isinstance(parts[depth + 1], str) else [])
            node = node[part]
        else:
            if not isinstance(node, dict):
                raise ValueError(
                    f"{text}: {where} is {_show(node)}, not a table, so it has no key {part!r}"
                )
            if last:
                node[part] = value
                return
            if part not in node:
                node[part] = {} if isinstance(parts[depth + 1], str) else []
            node = node[part]


def parse_value(text: str):
    """A command-line value as TOML (``2``, ``0.5``, ``[1, 2]``, ``true``, ``"x"``);
    anything that is not TOML is taken as a string (``cycle``)."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def parse_assignment(text: str) -> tuple[str, Any]:
    """``"controller.lam1=2"`` -> ``("controller.lam1", 2)``."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise ValueError(f"expected KEY=VALUE (e.g. controller.lam1=2.0), got {text!r}")
    return key.strip(), parse_value(value.strip())


def apply_overrides(document: Mapping, overrides) -> dict:
    """A copy of ``document`` with dotted-path ``overrides`` applied.

    Parameters
    ----------
    document : mapping
        A plain scenario document (as ``tomllib`` gives it).
    overrides : mapping or iterable
        ``{"controller.lam1": 2.0, "network.edges[3]": [1, 2]}``, or
        ``"path=value"`` strings (values parsed as TOML, see :func:`parse_value`),
        or ``(path, value)`` pairs. Applied in order.

    Raises
    ------
    ScenarioFileError
        For a path that cannot be set (the value itself is validated later).
    """
    out, _ = _apply(document, overrides, None)
    return out


def _apply(document, overrides, source) -> tuple[dict, list[tuple[str, str]]]:
    doc = _plain(document, "")
    if isinstance(overrides, Mapping):
        items = list(overrides.items())
    elif isinstance(overrides, str):
        items = [overrides]
    else:
        items = list(overrides)
    origins: list[tuple[str, str]] = []
    issues = []
    for item in items:
        try:
            if isinstance(item, str):
                text = item
                key, value = parse_assignment(item)
            else:
                key, value = item
                text = f"{key}={_show(value)}"
            parts = parse_path(key)
            set_path(doc, parts, _plain(value, key))
            origins.append((_format_path(parts), text))
        except (ValueError, TypeError) as exc:
            issues.append(Issue("", str(exc), origin=str(item) if isinstance(item, str) else None))
    if issues:
        raise ScenarioFileError(issues, source)
    return doc, origins


def _plain(value, path: str):
    """Deep copy into TOML types (dict, list, str, int, float, bool)."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v, path) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return _plain(value.tolist(), path)
    if isinstance(value, list | tuple):
        return [_plain(v, path) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return copy.copy(value)


# ---------------------------------------------------------------------------
# Line numbers of keys in a TOML text


class _LineIndex:
    """Lines of the tables and keys of a TOML text (a light scanner, not a parser)."""

    _HEADER = re.compile(r"^\s*\[\[?\s*([^\[\]]+?)\s*\]\]?\s*(#.*)?$")
    _KEY = re.compile(
        r"^\s*((?:[A-Za-z0-9_\-]+|\"[^\"]*\"|'[^']*')(?:\s*\.\s*(?:[A-Za-z0-9_\-]+|\"[^\"]*\"|'[^']*'))*)\s*="
    )

    def __init__(self, text: str):
        self.lines: dict[tuple[str, ...], int] = {}
        self.owner: dict[int, tuple[str, ...]] = {}
        table: tuple[str, ...] = ()
        depth = 0
        key: tuple[str, ...] = ()
        in_string = None
        for number, line in enumerate(text.splitlines(), start=1):
            if in_string:
                if in_string in line:
                    in_string = None
                self.owner[number] = key
                continue
            if depth == 0:
                m = self._HEADER.match(line)
                if m:
                    table = self._split(m.group(1))
                    self.lines.setdefault(table, number)
                    self.owner[number] = key = table
                    continue
                m = self._KEY.match(line)
                if m:
                    key = table + self._split(m.group(1))
                    self.lines.setdefault(key, number)
                    rest = line[m.end() :]
                else:
                    rest = line
            else:
                rest = line
            self.owner[number] = key
            depth, in_string = self._scan(rest, depth)

    @staticmethod
    def _split(dotted: str) -> tuple[str, ...]:
        parts = re.findall(r"\"([^\"]*)\"|'([^']*)'|([A-Za-z0-9_\-]+)", dotted)
        return tuple(next(p for p in groups if p) if any(groups) else "" for groups in parts)

    @staticmethod
    def _scan(rest: str, depth: int):
        i = 0
        while i < len(rest):
            c = rest[i]
            if rest.startswith('"""', i) or rest.startswith("'''", i):
                quote = rest[i : i + 3]
                end = rest.find(quote, i + 3)
                if end < 0:
                    return depth, quote
                i = end + 3
                continue
            if c in "\"'":
                end = i + 1
                while end < len(rest) and rest[end] != c:
                    end += 2 if c == '"' and rest[end] == "\\" else 1
                i = end + 1
                continue
            if c == "#":
                break
            if c in "[{":
                depth += 1
            elif c in "]}":
                depth = max(0, depth - 1)
            i += 1
        return depth, None

    def find(self, path: str) -> int | None:
        """Line of the longest prefix of ``path`` (indices dropped) that appears."""
        keys = tuple(p for p in re.split(r"\.|\[\d+\]", path) if p)
        for n in range(len(keys), 0, -1):
            if keys[:n] in self.lines:
                return self.lines[keys[:n]]
        return None

    def path_at(self, line: int) -> str:
        return ".".join(self.owner.get(line, ()))


# ---------------------------------------------------------------------------
# Writing: Scenario -> resolved document -> TOML


def scenario_document(
    scenario: Scenario,
    *,
    simulation: Mapping | None = None,
    output: Mapping | None = None,
    seed: int = 0,
    description: str = "",
    channels: Mapping | None = None,
) -> dict:
    """The resolved document of ``scenario``: every value explicit.

    Parameters
    ----------
    scenario : Scenario
        Any scenario, however it was built.
    simulation : mapping, optional
        ``t_end`` (required) and the other arguments of :func:`flexsync.simulate`.
    output : mapping, optional
        The ``[output]`` table (default: the defaults).
    seed : int
        Recorded as the top-level seed.
    channels : mapping, optional
        The ``[channels]`` table to write when it rebuilds the scenario's channels
        exactly (how a file's jitter or random-walk channels are written back); by
        default the table is written from the channels themselves, which works when
        they are all alike (or :class:`~flexsync.Sampled` differing only in seed).

    Raises
    ------
    TypeError
        For a controller or channels that files cannot describe.
    """
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be a Scenario, got {type(scenario).__name__}")
    sim = dict(simulation or {})
    if "t_end" not in sim:
        raise ValueError("simulation must give t_end, the final time [s]")
    unknown = sorted(set(sim) - set(SIMULATION_FIELDS))
    if unknown:
        raise ValueError(f"simulation has unknown keys {unknown}; allowed: {SIMULATION_FIELDS}")
    sim = _resolved_simulation(SimulationSpec.model_validate(_plain(sim, "simulation")))
    out = OutputSpec.model_validate(_plain(output or {}, "output")).model_dump()
    sc = scenario
    if not isinstance(sc.controller, PaperController | RigidConsensus | MotorPD):
        raise TypeError(
            "scenario files describe the paper's controller, RigidConsensus and MotorPD, "
            f"got a {type(sc.controller).__name__}"
        )
    channel_table = _channels_document(sc, channels)
    kind_name = robot_type(sc)
    kind = ROBOT_KINDS[kind_name]
    robots: dict[str, Any] = {"type": kind_name, "n_agents": sc.n_agents, "n_joints": sc.n_joints}
    robots["plant"] = {k: _compact(getattr(sc.plant, k)) for k in kind.fields}
    if sc.model is not None:
        robots["model"] = {"base": "plant"} | {
            k: _compact(getattr(sc.model, k)) for k in kind.fields
        }
    g = sc.graph
    network: dict[str, Any] = {
        "edges": [[int(s), int(r)] for s, r in zip(g.senders, g.receivers, strict=True)]
    }
    if not np.all(g.weights == 1.0):
        network["weights"] = [float(w) for w in g.weights]
    d = np.asarray(sc.delays, dtype=float)
    if d.size and _uniform(d):
        delays: Any = float(d[0])
    elif d.size == 0:
        delays = 0.0
    else:
        delays = {
            "per_edge": [
                [int(s), int(r), float(t)]
                for s, r, t in zip(g.senders, g.receivers, d, strict=True)
            ]
        }
    ctrl = sc.controller
    if isinstance(ctrl, PaperController):
        controller = {"type": "paper", "proposition": int(ctrl.proposition)}
        controller |= {k: _compact(sc.gains[k]) for k in GAINS}
        controller |= {"realisation": ctrl.realisation, "motor_damping": ctrl.motor_damping}
    else:
        controller = {"type": ctrl.name} | {k: _compact(sc.gains[k]) for k in BASELINE_GAINS}
        if isinstance(ctrl, RigidConsensus):
            controller["measure"] = ctrl.measure
    initial = {k: _compact(getattr(sc, k)) for k in INITIAL_FIELDS} | {"history": "rest"}
    doc = {
        "format_version": FORMAT_VERSION,
        "name": sc.name,
        "description": description,
        "seed": int(seed),
        "robots": robots,
        "network": network,
        "delays": delays,
        "controller": controller,
        "initial": initial,
        "simulation": sim,
        "output": out,
    }
    if channel_table is not None:
        doc["channels"] = channel_table
    return doc


def robot_type(scenario: Scenario) -> str:
    """The ``robots.type`` of ``scenario``: ``"decoupled"`` (:class:`~flexsync.Robots`)
    or ``"arm"`` (:class:`~flexsync.PlanarArms`)."""
    return next(k for k, kind in ROBOT_KINDS.items() if isinstance(scenario.plant, kind.cls))


def _channels_document(sc: Scenario, table: Mapping | None) -> dict | None:
    """The ``[channels]`` table of ``sc``: ``table`` when it rebuilds the scenario's
    channels exactly, else one written from the channels themselves (all alike)."""
    chans = sc.channels
    if chans is None:
        return None
    if table is not None:
        table = _plain(table, "channels")
        try:
            if _build_channels(table, len(chans)) == tuple(chans):
                return table
        except (ValueError, TypeError, KeyError):
            pass
    first = chans[0]
    if isinstance(first, Sampled) and all(
        isinstance(c, Sampled) and _with_seed(c, first.seed) == first for c in chans
    ):
        out: dict[str, Any] = {"kind": "sampled", "rate": float(first.rate)}
        out |= {"delay": float(first.delay), "loss": float(first.loss)}
        if first.burst is not None:
            out["burst"] = [float(p) for p in first.burst]
        out |= {"seeds": [int(c.seed) for c in chans], "offset": float(first.offset)}
        return out
    if all(c == first for c in chans):
        if type(first) is SineDelay:
            return {
                "kind": "sine",
                "mean": float(first.mean),
                "amplitude": float(first.amplitude),
                "frequency": float(first.frequency),
                "phase": float(first.phase),
            }
        if type(first) is SwitchingDelay:
            return {
                "kind": "switching",
                "times": [float(t) for t in first.times],
                "values": [float(v) for v in first.values],
                "in_order": bool(first.in_order),
            }
    kinds = sorted({type(c).__name__ for c in chans})
    raise TypeError(
        "scenario files describe channels that are all alike (one SineDelay or "
        "SwitchingDelay for every channel, or Sampled channels differing only in seed), "
        "or the [channels] table of a file they were read from; got "
        f"{', '.join(kinds)} channels that differ"
    )


def _with_seed(channel: Sampled, seed: int) -> Sampled:
    """``channel`` with another loss seed."""
    return Sampled(
        rate=channel.rate,
        delay=channel.delay,
        loss=channel.loss,
        burst=channel.burst,
        seed=seed,
        offset=channel.offset,
    )


def dumps(
    scenario: Scenario,
    *,
    simulation: Mapping | None = None,
    output: Mapping | None = None,
    seed: int = 0,
    description: str = "",
    header: str | None = None,
    channels: Mapping | None = None,
) -> str:
    """``scenario`` as a resolved TOML scenario file (see :func:`scenario_document`).

    Reading the text back with :func:`loads` gives the same scenario, and simulating
    it gives bit-identical results (floats are written with ``repr``, exactly).
    """
    doc = scenario_document(
        scenario,
        simulation=simulation,
        output=output,
        seed=seed,
        description=description,
        channels=channels,
    )
    if header is None:
        from flexsync import __version__

        header = (
            f"Resolved flexsync scenario (flexsync {__version__}, format {FORMAT_VERSION}): "
            "every value explicit."
        )
    lines = [f"# {h}".rstrip() for h in header.splitlines()]
    return "\n".join(lines) + "\n\n" + to_toml(doc)


def dump(scenario: Scenario, path: str | os.PathLike, *, overwrite: bool = False, **kwargs) -> Path:
    """Write :func:`dumps` to ``path`` atomically; refuses to overwrite unless told."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; pass overwrite=True to replace it")
    text = dumps(scenario, **kwargs)
    atomic_write_text(path, text)
    return path


def result_dataset(result, run: ScenarioRun | None = None, *, overrides=()):
    """``result.to_xarray()`` with the provenance a result file keeps in its attributes:
    the resolved scenario as TOML (``scenario``), its name, the flexsync version, the
    seed, the source file and the overrides."""
    from flexsync import __version__

    ds = result.to_xarray()
    ds.attrs["flexsync_version"] = __version__
    ds.attrs["format_version"] = FORMAT_VERSION
    if run is not None:
        ds.attrs["scenario"] = run.to_toml()
        ds.attrs["scenario_name"] = run.scenario.name
        ds.attrs["seed"] = int(run.seed)
        ds.attrs["source_file"] = run.source or ""
    ds.attrs["overrides"] = json.dumps(list(overrides))
    return ds


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to a temporary file beside ``path``, then rename it over ``path``."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.part")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _uniform(arr: np.ndarray) -> bool:
    """All entries bit-identical (so -0.0 and 0.0 are told apart)."""
    flat = np.ascontiguousarray(arr, dtype=float).reshape(-1)
    bits = flat.view(np.int64)
    return bool(np.all(bits == bits[0]))


def _compact(arr) -> Any:
    """An ``(N, n)`` or ``(N,)`` array as a number, a per-agent list or per-joint lists."""
    a = np.asarray(arr, dtype=float)
    if _uniform(a):
        return float(a.reshape(-1)[0])
    if a.ndim == 1 or a.shape[1] == 1:
        return [float(x) for x in a.reshape(-1)]
    return [[float(x) for x in row] for row in a]


def to_toml(document: Mapping) -> str:
    """A plain document as TOML: scalars and arrays first, then sub-tables."""
    out: list[str] = []
    _emit_table(document, (), out)
    return "\n".join(out).strip() + "\n"


_BARE = re.compile(r"^[A-Za-z0-9_\-]+$")


_ESCAPES = {
    '"': '\\"',
    "\\": "\\\\",
    "\b": "\\b",
    "\t": "\\t",
    "\n": "\\n",
    "\f": "\\f",
    "\r": "\\r",
}


def _toml_string(text: str) -> str:
    """A TOML basic string: quotes, backslashes and control characters escaped."""
    out = []
    for c in text:
        if c in _ESCAPES:
            out.append(_ESCAPES[c])
        elif ord(c) < 0x20 or ord(c) == 0x7F:
            out.append(f"\\u{ord(c):04x}")
        else:
            out.append(c)
    return '"' + "".join(out) + '"'


def _key(k: str) -> str:
    return k if _BARE.match(k) else _toml_string(k)


def _emit_table(table: Mapping, prefix: tuple, out: list[str]) -> None:
    scalars = {k: v for k, v in table.items() if not isinstance(v, Mapping)}
    tables = {k: v for k, v in table.items() if isinstance(v, Mapping)}
    if prefix and (scalars or not tables):
        out.append("")
        out.append(f"[{'.'.join(_key(p) for p in prefix)}]")
    for k, v in scalars.items():
        out.append(f"{_key(k)} = {_toml_value(v)}")
    for k, v in tables.items():
        _emit_table(v, prefix + (k,), out)


def _toml_value(v, indent: int = 0) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
        return repr(v)
    if isinstance(v, str):
        return _toml_string(v)
    if isinstance(v, Mapping):
        return "{" + ", ".join(f"{_key(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    if isinstance(v, list | tuple):
        items = [_toml_value(x, indent + 4) for x in v]
        flat = "[" + ", ".join(items) + "]"
        if len(flat) <= 88 - indent:
            return flat
        pad = " " * (indent + 4)
        if v and not isinstance(v[0], list | tuple | Mapping):
            # Wrap numbers several to a line.
            rows, row = [], []
            for item in items:
                if row and len(pad) + len(", ".join(row + [item])) > 88:
                    rows.append(", ".join(row))
                    row = []
                row.append(item)
            rows.append(", ".join(row))
            return "[\n" + ",\n".join(pad + r for r in rows) + ",\n" + " " * indent + "]"
        return "[\n" + "".join(f"{pad}{item},\n" for item in items) + " " * indent + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")
