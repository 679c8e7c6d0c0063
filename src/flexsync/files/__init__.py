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

The package, one module a concept: :mod:`~flexsync.files.schema` (the format as pydantic
models, limits, JSON Schema), :mod:`~flexsync.files.errors` and
:mod:`~flexsync.files.schema_errors` (problems, named by field path),
:mod:`~flexsync.files.read` (text -> :class:`ScenarioRun`),
:mod:`~flexsync.files.resolve` (document -> Scenario), :mod:`~flexsync.files.overrides`,
:mod:`~flexsync.files.lines` (line numbers of keys) and :mod:`~flexsync.files.write`.
"""

from flexsync.files.errors import Issue, ScenarioFileError
from flexsync.files.overrides import (
    apply_overrides,
    parse_assignment,
    parse_path,
    parse_value,
    set_path,
)
from flexsync.files.read import ScenarioRun, derive, from_document, load, load_document, loads
from flexsync.files.resolve import channel_seed
from flexsync.files.schema import (
    ARM_AGENT_FIELDS,
    FIGURE_FORMATS,
    FORMAT_VERSION,
    MAX_AGENTS,
    ROBOT_KINDS,
    SIGNAL_NAMES,
    ScenarioSpec,
    json_schema,
)
from flexsync.files.write import (
    atomic_write_text,
    dump,
    dumps,
    recorded_output,
    result_dataset,
    robot_type,
    scenario_document,
    to_toml,
)

__all__ = [
    "ARM_AGENT_FIELDS",
    "FIGURE_FORMATS",
    "FORMAT_VERSION",
    "Issue",
    "MAX_AGENTS",
    "ROBOT_KINDS",
    "SIGNAL_NAMES",
    "ScenarioFileError",
    "ScenarioRun",
    "ScenarioSpec",
    "apply_overrides",
    "atomic_write_text",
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
    "recorded_output",
    "result_dataset",
    "robot_type",
    "scenario_document",
    "set_path",
    "to_toml",
]
