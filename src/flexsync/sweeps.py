"""Sweeps and Monte Carlo studies of scenario files, run on Dask.

A *sweep* is a base scenario (a scenario file, or a document inline) and a list of
*axes*; every axis sets one or more scenario fields by their dotted path
(``controller.lam1``, ``delays``, ``network``). The runs are the Cartesian product of
the axes:

* a **grid** axis gives one field a list of values (``values``, ``linspace`` or
  ``geomspace``);
* a **zip** axis gives several fields lists of the same length, varied together;
* a **samples** axis draws ``samples`` random members; each member sets any number of
  fields from seeded distributions (uniform, log-uniform, normal, integers, choice,
  seeds), random strongly connected digraphs and random per-channel delays.

Randomness comes from :class:`numpy.random.SeedSequence`: field ``f`` of sample ``s``
of axis ``a`` draws from ``SeedSequence(seed).spawn(n_axes)[a].spawn(samples)[s]
.spawn(n_fields)[f]``, so what a run simulates depends only on the sweep's definition
and the run's place in it, never on which worker ran it or when. A samples axis
crossed with a grid axis repeats the same draws at every grid point (common random
numbers).

Runs are batched into Dask tasks (:mod:`dask.distributed`: a ``LocalCluster`` with one
single-threaded process per core by default, or any cluster by its scheduler address).
The driver writes each finished batch as one Parquet *part* (temporary file, then
rename), so the output folder holds complete batches only; re-running the same sweep on
it skips the runs it holds. See ``docs/sweeps.md``.

The front door is :func:`sweep`; :func:`load_sweep` reads a sweep file, :func:`run`
executes a :class:`Sweep` into a folder, :func:`read_rows`, :func:`read_trajectories`
and :func:`to_dataset` read the folder back.
"""

from __future__ import annotations

import contextlib
import difflib
import hashlib
import json
import math
import os
import sys
import time
import tomllib
import uuid
import warnings
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, StrictInt, StrictStr, ValidationError

from flexsync import files
from flexsync.files.schema_errors import models_in

__all__ = [
    "FORMAT_VERSION",
    "METRICS",
    "ProgressBar",
    "STATUSES",
    "Sweep",
    "SweepError",
    "SweepExecutionError",
    "SweepFileError",
    "SweepStats",
    "from_document",
    "load_sweep",
    "local_cluster",
    "read_manifest",
    "read_rows",
    "read_trajectories",
    "run",
    "sweep",
    "to_dataset",
]

#: Version of the sweep file format and of the output folder's layout.
FORMAT_VERSION = 1
#: Metrics stored for every run (``flexsync.metrics.summary``), NaN for a failed run.
METRICS = (
    "settling_time_s",
    "initial_disagreement_rad",
    "final_disagreement_rad",
    "consensus_value_rad",
    "peak_effort_Nm",
    "final_eps_norm",
    "final_link_speed_rad_s",
)
#: What the resolved scenario of a run says about it (null for an invalid run).
SCENARIO_COLUMNS = (
    ("n_agents", "int64"),
    ("n_joints", "int64"),
    ("n_channels", "int64"),
    ("max_delay_s", "float64"),
    ("mean_delay_s", "float64"),
)
#: Status of a run: reached t_end; left the blow-up bound; rejected by the scenario
#: checks (the message names the field); raised an unexpected exception.
STATUSES = ("success", "diverged", "invalid", "error")
#: Signals that can be kept as decimated trajectories.
TRAJECTORY_SIGNALS = ("q1", "dq1", "q2", "dq2", "q2d", "u", "e1")
#: Target duration of one task when the batch size is chosen automatically [s].
TARGET_TASK_SECONDS = 2.0
#: Rough cost of one RK4 step of one agent-joint in the compiled kernel [s].
STEP_COST_S = 1e-6
_MANIFEST = "manifest.json"
_PARTS = "parts"
_TRAJ = "trajectories"
_SESSIONS = "sessions.jsonl"
_EXECUTION_ONLY = ("batch_size",)


# ---------------------------------------------------------------------------
# Errors


class SweepFileError(files.ScenarioFileError):
    """A sweep definition that cannot be used; ``issues`` lists every problem."""

    kind = "sweep"


class SweepError(RuntimeError):
    """A sweep that cannot run: a folder that holds another sweep, a lock held, a
    cluster that cannot be reached."""


class SweepExecutionError(SweepError):
    """A task that failed outside the runs (for instance flexsync missing on a worker);
    the finished batches are kept."""


# ---------------------------------------------------------------------------
# The definition: pydantic models of the file


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)


Finite = float
Path_ = Annotated[StrictStr, Field(min_length=1)]
Size = Annotated[StrictInt, Field(ge=1, le=files.MAX_AGENTS)] | Path_


class _Grid(_Strict):
    values: Annotated[list[Any], Field(min_length=1)] | None = None
    """Explicit values (any TOML value: numbers, lists, tables, strings)."""
    linspace: Annotated[list[Finite], Field(min_length=3, max_length=3)] | None = None
    """``[start, stop, num]``: ``num`` evenly spaced values, ends included."""
    geomspace: Annotated[list[Finite], Field(min_length=3, max_length=3)] | None = None
    """``[start, stop, num]``: ``num`` values evenly spaced on a log scale."""


class GridAxis(_Grid):
    """One field, a list of values."""

    path: Path_
    name: Path_ | None = None


class ZipMember(_Grid):
    path: Path_


class ZipAxis(_Strict):
    """Several fields varied together: lists of one length."""

    zip: Annotated[list[ZipMember], Field(min_length=1)]
    name: Path_ | None = None


class _Draw(_Strict):
    path: Path_


class _Scalar(_Draw):
    size: Size | None = None
    """Draw a list of this many values (an integer, or the dotted path of one, such as
    ``robots.n_agents``) instead of one value."""


class UniformDraw(_Scalar):
    distribution: Literal["uniform"]
    low: Finite
    high: Finite


class LogUniformDraw(_Scalar):
    distribution: Literal["loguniform"]
    low: Annotated[float, Field(gt=0)]
    high: Annotated[float, Field(gt=0)]


class NormalDraw(_Scalar):
    distribution: Literal["normal"]
    mean: Finite
    std: Annotated[float, Field(ge=0)]


class IntegersDraw(_Scalar):
    distribution: Literal["integers"]
    low: StrictInt
    high: StrictInt
    """Inclusive."""


class ChoiceDraw(_Scalar):
    distribution: Literal["choice"]
    values: Annotated[list[Any], Field(min_length=1)]
    weights: list[Annotated[float, Field(ge=0)]] | None = None


class SeedDraw(_Draw):
    distribution: Literal["seed"]


class DigraphDraw(_Draw):
    distribution: Literal["strongly_connected_digraph"]
    nodes: Size
    """Number of robots: an integer or the dotted path of one (``robots.n_agents``)."""
    p: Annotated[float, Field(ge=0, le=1)]
    """Probability of each channel beyond a random spanning cycle."""


class PerEdgeDraw(_Draw):
    distribution: Literal["per_edge"]
    law: Literal["uniform", "loguniform"] = "uniform"
    low: Annotated[float, Field(ge=0)]
    high: Annotated[float, Field(ge=0)]
    edges: Path_ = "network.edges"
    """Where the channels are read from: a list of [sender, receiver] pairs."""


DRAWS = {
    "uniform": UniformDraw,
    "loguniform": LogUniformDraw,
    "normal": NormalDraw,
    "integers": IntegersDraw,
    "choice": ChoiceDraw,
    "seed": SeedDraw,
    "strongly_connected_digraph": DigraphDraw,
    "per_edge": PerEdgeDraw,
}


class SamplesAxis(_Strict):
    """``samples`` random members, each drawing every field of ``draw``."""

    samples: Annotated[StrictInt, Field(ge=1, le=10_000_000)]
    draw: Annotated[list[Any], Field(min_length=1)]
    name: Path_ = "sample"


class Trajectories(_Strict):
    every: Annotated[float, Field(gt=0)]
    """Keep one sample every ``every`` seconds (at least the recorded spacing)."""
    signals: Annotated[list[Literal[TRAJECTORY_SIGNALS]], Field(min_length=1)] = ["q1"]


class Options(_Strict):
    settling_tol: Annotated[float, Field(gt=0, lt=1)] = 0.02
    """Settling tolerance, a fraction of the initial disagreement."""
    trajectories: Trajectories | None = None
    """Keep decimated trajectories of every run (Parquet, long format)."""
    batch_size: Annotated[StrictInt, Field(ge=1)] | None = None
    """Runs per Dask task (default: about two seconds of work per task)."""


class SweepSpec(_Strict):
    format_version: Literal[1] = FORMAT_VERSION
    name: StrictStr | None = None
    description: StrictStr = ""
    seed: Annotated[StrictInt, Field(ge=0, lt=2**63)] = 0
    base: Path_ | dict
    overrides: dict[str, Any] = {}
    axes: list[Any] = []
    options: Options = Options()


# ---------------------------------------------------------------------------
# The normalised sweep


@dataclass(frozen=True)
class _Axis:
    kind: str  # "grid", "zip", "samples"
    name: str
    size: int
    paths: tuple[str, ...]
    values: tuple[tuple, ...] = ()  # grid/zip: one tuple per path
    draws: tuple = ()  # samples: validated draw models


@dataclass(frozen=True, eq=False)
class Sweep:
    """A validated sweep: the base document, the axes and the options.

    Attributes
    ----------
    name, description : str
    seed : int
        Root of every random draw (``numpy.random.SeedSequence(seed)``).
    base : dict
        The base scenario document (a file's document, read once).
    overrides : dict
        Dotted-path changes applied to the base for every run.
    axes : tuple
        The axes in order; the last varies fastest.
    options : Options
    definition : dict
        Everything the results depend on, as plain JSON; ``hash`` is its SHA-256.
    source : str or None
        The sweep file.
    """

    name: str
    description: str
    seed: int
    base: dict = field(repr=False)
    overrides: dict = field(repr=False)
    axes: tuple
    options: Options
    definition: dict = field(repr=False)
    hash: str = ""
    source: str | None = None

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(a.size for a in self.axes)

    @property
    def n_runs(self) -> int:
        return math.prod(self.shape)

    @property
    def dims(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.axes)

    @property
    def parameters(self) -> tuple[str, ...]:
        """The swept paths, in order (one column each)."""
        return tuple(p for a in self.axes for p in a.paths)

    def index(self, run: int) -> tuple[int, ...]:
        """The position of ``run`` on every axis."""
        if not 0 <= run < self.n_runs:
            raise IndexError(f"run must be in 0..{self.n_runs - 1}, got {run}")
        return tuple(int(i) for i in np.unravel_index(run, self.shape)) if self.axes else ()

    def assignments(self, run: int) -> tuple[dict, list[tuple[str, Any]]]:
        """The document of ``run`` and the ``(path, value)`` pairs its axes set."""
        doc = files.apply_overrides(self.base, self.overrides)
        pairs: list[tuple[str, Any]] = []
        for a, (axis, i) in enumerate(zip(self.axes, self.index(run), strict=True)):
            if axis.kind in ("grid", "zip"):
                for path, values in zip(axis.paths, axis.values, strict=True):
                    files.set_path(doc, path, _copy(values[i]))
                    pairs.append((path, values[i]))
                continue
            for f, draw in enumerate(axis.draws):
                rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(a, i, f)))
                value = _draw(draw, rng, doc)
                files.set_path(doc, draw.path, _copy(value))
                pairs.append((draw.path, value))
        return doc, pairs

    def derive(self, run: int) -> files.ScenarioRun:
        """The scenario of ``run`` (raises :class:`~flexsync.files.ScenarioFileError`)."""
        doc, _ = self.assignments(run)
        return files.from_document(doc, source=self.source, default_name=self.name)

    def column_types(self) -> dict[str, str]:
        """Arrow type of every parameter column: float64, int64, bool, string or json."""
        out = {}
        for axis in self.axes:
            if axis.kind in ("grid", "zip"):
                for path, values in zip(axis.paths, axis.values, strict=True):
                    out[path] = _infer_type(values)
            else:
                for d in axis.draws:
                    out[d.path] = _draw_type(d)
        return out


def _copy(value):
    return json.loads(json.dumps(value)) if isinstance(value, list | dict) else value


def _infer_type(values) -> str:
    if all(type(v) is bool for v in values):
        return "bool"
    if all(type(v) is int for v in values):
        return "int64"
    if all(type(v) in (int, float) for v in values):
        return "float64"
    if all(isinstance(v, str) for v in values):
        return "string"
    return "json"


def _draw_type(d) -> str:
    if getattr(d, "size", None) is not None:
        return "json"
    if isinstance(d, UniformDraw | LogUniformDraw | NormalDraw):
        return "float64"
    if isinstance(d, IntegersDraw | SeedDraw):
        return "int64"
    if isinstance(d, ChoiceDraw):
        return _infer_type(d.values)
    return "json"


def _get_path(doc, path: str):
    node = doc
    for part in files.parse_path(path):
        try:
            node = node[part]
        except (KeyError, IndexError, TypeError):
            raise ValueError(f"{path!r} is not set in the scenario of this run") from None
    return node


def _count(value, what: str, doc) -> int:
    n = _get_path(doc, value) if isinstance(value, str) else value
    if type(n) is not int or n < 1:
        raise ValueError(f"{what}: expected a positive integer, got {n!r}")
    return n


def _draw(d, rng: np.random.Generator, doc):
    """One draw of ``d`` (plain Python values)."""
    if isinstance(d, SeedDraw):
        return int(rng.integers(0, 2**63 - 1))
    if isinstance(d, DigraphDraw):
        from flexsync.network import Graph

        n = _count(d.nodes, f"{d.path}: nodes", doc)
        g = Graph.random_strongly_connected(n, d.p, seed=rng)
        return {"edges": [[int(s), int(r)] for s, r in zip(g.senders, g.receivers, strict=True)]}
    if isinstance(d, PerEdgeDraw):
        edges = _get_path(doc, d.edges)
        if not isinstance(edges, list) or not all(isinstance(e, list) for e in edges):
            raise ValueError(f"{d.path}: {d.edges} is not a list of [sender, receiver] pairs")
        values = _uniform(d.law, d.low, d.high, rng, len(edges))
        return {"per_edge": [[e[0], e[1], float(v)] for e, v in zip(edges, values, strict=True)]}
    size = None if d.size is None else _count(d.size, f"{d.path}: size", doc)
    shape = () if size is None else (size,)
    if isinstance(d, UniformDraw | LogUniformDraw):
        law = "uniform" if isinstance(d, UniformDraw) else "loguniform"
        out = _uniform(law, d.low, d.high, rng, shape)
    elif isinstance(d, NormalDraw):
        out = d.mean + d.std * rng.standard_normal(shape)
    elif isinstance(d, IntegersDraw):
        out = rng.integers(d.low, d.high, size=shape, endpoint=True)
    else:
        p = None
        if d.weights is not None:
            w = np.asarray(d.weights, float)
            p = w / w.sum()
        picks = rng.choice(len(d.values), size=shape, p=p)
        if size is None:
            return _copy(d.values[int(picks)])
        return [_copy(d.values[int(k)]) for k in picks]
    return np.asarray(out).tolist()


def _uniform(law, low, high, rng, shape):
    if law == "uniform":
        return rng.uniform(low, high, shape)
    return np.exp(rng.uniform(math.log(low), math.log(high), shape))


# ---------------------------------------------------------------------------
# Reading a definition


def load_sweep(path: str | os.PathLike) -> Sweep:
    """Read and validate the sweep file ``path`` (TOML; see ``docs/sweeps.md``).

    Raises
    ------
    SweepFileError
        Naming every problem by its path in the file (``axes[1].draw[0].low``).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise SweepFileError([files.Issue("", f"cannot read the file: {exc}")], str(path)) from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SweepFileError([files.Issue("", f"TOML syntax error: {exc}")], str(path)) from None
    return from_document(doc, source=str(path), root=path.parent, default_name=path.stem)


def from_document(
    document: Mapping,
    *,
    source: str | None = None,
    root: str | os.PathLike | None = None,
    default_name: str = "sweep",
) -> Sweep:
    """Validate a plain sweep document (what ``tomllib`` gives for a sweep file).

    ``root`` is the folder a ``base`` path is relative to (default: the working folder).
    """
    document = _plain(document)
    issues: list[files.Issue] = []
    try:
        spec = SweepSpec.model_validate(document)
    except ValidationError as exc:
        raise SweepFileError(_issues(exc, ()), source) from None
    # the base scenario
    if isinstance(spec.base, str):
        base_path = Path(root or ".") / spec.base
        try:
            base = files.load_document(base_path)
        except files.ScenarioFileError as exc:
            raise SweepFileError(
                [files.Issue("base", f"{base_path}: {i.message}") for i in exc.issues], source
            ) from None
    else:
        base = spec.base
    try:
        files.from_document(base, overrides=spec.overrides)
    except files.ScenarioFileError as exc:
        raise SweepFileError(
            [
                files.Issue(
                    "overrides" if i.origin else "base",
                    f"the base scenario{' with its overrides' if spec.overrides else ''} "
                    f"is not valid on its own: {i.path + ': ' if i.path else ''}{i.message}",
                )
                for i in exc.issues
            ],
            source,
        ) from None
    for key in spec.overrides:
        issues += [files.Issue(f"overrides.{key}", m) for m in _path_problems(key)]
    axes, seen_paths, seen_names = [], {}, set()
    for a, raw in enumerate(spec.axes):
        where = f"axes[{a}]"
        axis, found = _axis(raw, where)
        issues += found
        if axis is None:
            continue
        for p in axis.paths:
            issues += [files.Issue(where, f"path {p!r}: {m}") for m in _path_problems(p)]
            if p in seen_paths:
                issues.append(files.Issue(where, f"path {p!r} is already set by {seen_paths[p]}"))
            seen_paths[p] = where
        if axis.name in seen_names:
            issues.append(files.Issue(f"{where}.name", f"axis name {axis.name!r} is used twice"))
        seen_names.add(axis.name)
        axes.append(axis)
    if issues:
        raise SweepFileError(issues, source)
    definition = {
        "format_version": FORMAT_VERSION,
        "seed": spec.seed,
        "base": base,
        "overrides": spec.overrides,
        "axes": [_axis_definition(ax) for ax in axes],
        "options": {k: v for k, v in spec.options.model_dump().items() if k not in _EXECUTION_ONLY},
    }
    digest = hashlib.sha256(_canonical(definition).encode()).hexdigest()
    plan = Sweep(
        name=spec.name or default_name,
        description=spec.description,
        seed=spec.seed,
        base=base,
        overrides=spec.overrides,
        axes=tuple(axes),
        options=spec.options,
        definition=definition,
        hash=digest,
        source=source,
    )
    if plan.n_runs > 100_000_000:
        raise SweepFileError(
            [files.Issue("axes", f"{plan.n_runs} runs; at most 100000000 are allowed")], source
        )
    return plan


def _axis(raw, where) -> tuple[_Axis | None, list[files.Issue]]:
    if not isinstance(raw, dict):
        return None, [files.Issue(where, f"expected a table, got {raw!r}")]
    try:
        if "samples" in raw or "draw" in raw:
            spec = SamplesAxis.model_validate(raw)
        elif "zip" in raw:
            spec = ZipAxis.model_validate(raw)
        else:
            spec = GridAxis.model_validate(raw)
    except ValidationError as exc:
        return None, _issues(exc, (where,))
    if isinstance(spec, SamplesAxis):
        draws, issues = [], []
        for f, d in enumerate(spec.draw):
            at = f"{where}.draw[{f}]"
            kind = d.get("distribution") if isinstance(d, dict) else None
            if kind not in DRAWS:
                msg = "needs 'distribution', one of " + ", ".join(map(repr, DRAWS))
                close = difflib.get_close_matches(str(kind), list(DRAWS), n=1)
                if kind is not None:
                    msg += f"; got {kind!r}" + (f" (did you mean {close[0]!r}?)" if close else "")
                issues.append(files.Issue(f"{at}.distribution", msg))
                continue
            try:
                draw = DRAWS[kind].model_validate(d)
            except ValidationError as exc:
                issues += _issues(exc, (at,))
                continue
            issues += _draw_problems(draw, at)
            draws.append(draw)
        paths = tuple(d.path for d in draws)
        if len(set(paths)) != len(paths):
            issues.append(files.Issue(where, "a path is drawn twice in one axis"))
        axis = _Axis("samples", spec.name, spec.samples, paths, draws=tuple(draws))
        return (None if issues else axis), issues
    members = spec.zip if isinstance(spec, ZipAxis) else [spec]
    values, issues = [], []
    for m, member in enumerate(members):
        at = f"{where}.zip[{m}]" if isinstance(spec, ZipAxis) else where
        vals, found = _grid_values(member, at)
        issues += found
        values.append(vals)
    if issues:
        return None, issues
    sizes = {len(v) for v in values}
    if len(sizes) != 1:
        return None, [
            files.Issue(f"{where}.zip", f"zipped lists must have one length, got {sorted(sizes)}")
        ]
    paths = tuple(m.path for m in members)
    if len(set(paths)) != len(paths):
        return None, [files.Issue(f"{where}.zip", "a path is given twice")]
    kind = "zip" if isinstance(spec, ZipAxis) else "grid"
    name = spec.name or paths[0]
    return _Axis(kind, name, sizes.pop(), paths, values=tuple(tuple(v) for v in values)), []


def _grid_values(member, where) -> tuple[list, list[files.Issue]]:
    forms = [k for k in ("values", "linspace", "geomspace") if getattr(member, k) is not None]
    if len(forms) != 1:
        got = ", ".join(forms) if forms else "none"
        return [], [
            files.Issue(where, f"give exactly one of values, linspace, geomspace; got {got}")
        ]
    form = forms[0]
    if form == "values":
        return list(member.values), []
    start, stop, num = getattr(member, form)
    if num != int(num) or not 1 <= num <= 10_000_000:
        return [], [files.Issue(f"{where}.{form}[2]", f"expected a whole count >= 1, got {num!r}")]
    if form == "geomspace" and (start <= 0 or stop <= 0):
        return [], [files.Issue(f"{where}.geomspace", "start and stop must be > 0")]
    fn = np.linspace if form == "linspace" else np.geomspace
    return [float(v) for v in fn(start, stop, int(num))], []


def _draw_problems(d, at) -> list[files.Issue]:
    out = []
    if isinstance(d, UniformDraw | LogUniformDraw | PerEdgeDraw | IntegersDraw) and d.high < d.low:
        out.append(files.Issue(f"{at}.high", f"must be >= low = {d.low!r}, got {d.high!r}"))
    if isinstance(d, PerEdgeDraw) and d.law == "loguniform" and d.low <= 0:
        out.append(files.Issue(f"{at}.low", "must be > 0 for law = 'loguniform'"))
    if isinstance(d, ChoiceDraw) and d.weights is not None:
        if len(d.weights) != len(d.values):
            out.append(files.Issue(f"{at}.weights", "give one weight per value"))
        elif sum(d.weights) <= 0:
            out.append(files.Issue(f"{at}.weights", "must not all be 0"))
    for key in ("size", "nodes"):
        ref = getattr(d, key, None)
        if isinstance(ref, str):
            out += [files.Issue(f"{at}.{key}", m) for m in _path_problems(ref)]
    if isinstance(d, PerEdgeDraw):
        out += [files.Issue(f"{at}.edges", m) for m in _path_problems(d.edges)]
    return out


def _axis_definition(axis: _Axis) -> dict:
    if axis.kind == "samples":
        return {
            "kind": "samples",
            "name": axis.name,
            "samples": axis.size,
            "draw": [d.model_dump() for d in axis.draws],
        }
    return {
        "kind": axis.kind,
        "name": axis.name,
        "paths": list(axis.paths),
        "values": [list(v) for v in axis.values],
    }


def _path_problems(path: str) -> list[str]:
    """What is wrong with a dotted path against the scenario schema (empty if fine)."""
    try:
        parts = files.parse_path(path)
    except ValueError as exc:
        return [str(exc)]
    models: list[type[BaseModel]] = [files.ScenarioSpec]
    for depth, part in enumerate(parts):
        if isinstance(part, int):
            continue
        known = [m for m in models if part in m.model_fields]
        if not known:
            allowed = sorted({k for m in models for k in m.model_fields})
            msg = f"unknown key {part!r}"
            close = difflib.get_close_matches(part, allowed, n=1, cutoff=0.6)
            if close:
                msg += f"; did you mean {close[0]!r}?"
            where = ".".join(str(p) for p in parts[:depth]) or "the top level"
            return [f"{msg} (allowed at {where}: {', '.join(allowed)})"]
        models = [m for k in known for m in models_in(k.model_fields[part].annotation)]
        if not models:
            return []  # a value, not a table: deeper parts index into it
    return []


def _issues(exc: ValidationError, prefix: tuple) -> list[files.Issue]:
    out = []
    for e in exc.errors(include_url=False):
        loc = list(prefix) + [p for p in e["loc"] if not (isinstance(p, str) and "[" in p)]
        path = ""
        for p in loc:
            path += f"[{p}]" if isinstance(p, int) else (f".{p}" if path else str(p))
        if e["type"] == "extra_forbidden":
            msg = f"unknown key {str(e['loc'][-1])!r}"
        elif e["type"] == "missing":
            msg = "required, but missing"
        else:
            msg = f"{e['msg']}, got {e.get('input')!r}"
        out.append(files.Issue(path, msg))
    return out


def _plain(value):
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def _canonical(obj) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


# ---------------------------------------------------------------------------
# One run, one batch (on a worker)

_WARM: dict[str, float] = {}


def _warm_up() -> float:
    """Load the compiled kernel once per process (the numba cache); seconds it took."""
    if "s" in _WARM:
        return 0.0
    start = time.perf_counter()
    from flexsync.presets import paper_scenario
    from flexsync.simulate import simulate

    simulate(paper_scenario(0.5), t_end=0.01, throw=False)
    _WARM["s"] = time.perf_counter() - start
    return _WARM["s"]


def _run_one(plan: Sweep, k: int) -> tuple[dict, dict | None]:
    """The row of run ``k`` and its decimated trajectory (or None)."""
    from flexsync import metrics

    start = time.perf_counter()
    types = plan.column_types()
    row: dict[str, Any] = {"run": k}
    row.update({c: None for c in types})
    row.update({m: math.nan for m in METRICS})
    row.update({c: None for c, _ in SCENARIO_COLUMNS})
    row.update(status="error", message="", t_reached_s=math.nan, n_steps=None, sim_wall_s=math.nan)
    traj = None
    try:
        doc, pairs = plan.assignments(k)
        for path, value in pairs:
            row[path] = _cell(value, types[path])
        run_ = files.from_document(doc, source=plan.source, default_name=plan.name)
        sc = run_.scenario
        delays = np.asarray(sc.delays, float)
        row.update(
            n_agents=sc.n_agents,
            n_joints=sc.n_joints,
            n_channels=sc.graph.n_edges,
            max_delay_s=float(delays.max(initial=0.0)),
            mean_delay_s=float(delays.mean()) if delays.size else 0.0,
        )
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            result = run_.simulate(throw=False)
            summary = metrics.summary(result, tol=plan.options.settling_tol) if result.ok else {}
        row.update(
            status=result.status,
            message=result.message,
            t_reached_s=float(result.stats["t_end"] if result.ok else result.t[-1]),
            n_steps=int(result.stats.get("n_steps", 0)),
            sim_wall_s=float(result.stats.get("wall_s", math.nan)),
        )
        if caught:
            texts = sorted({str(w.message) for w in caught})
            row["message"] += " (warnings: " + "; ".join(texts) + ")"
        if summary:
            settle = next(v for key, v in summary.items() if key.startswith("settling_time_"))
            row.update(
                settling_time_s=float(settle),
                initial_disagreement_rad=summary["initial_disagreement_rad"],
                final_disagreement_rad=summary["final_disagreement_rad"],
                consensus_value_rad=float(np.mean(summary["consensus_value_rad"])),
                peak_effort_Nm=float(np.max(summary["peak_effort_Nm"])),
                final_eps_norm=summary["final_eps_norm"],
                final_link_speed_rad_s=summary["final_link_speed_rad_s"],
            )
        if plan.options.trajectories is not None:
            traj = _trajectory(result, k, plan.options.trajectories)
    except files.ScenarioFileError as exc:
        row.update(
            status="invalid",
            message="; ".join(f"{i.path + ': ' if i.path else ''}{i.message}" for i in exc.issues),
        )
    except (ValueError, TypeError) as exc:
        row.update(status="invalid", message=str(exc))
    except Exception as exc:  # noqa: BLE001 - any failure of one run is recorded, not raised
        row.update(status="error", message=f"{type(exc).__name__}: {exc}")
    row["wall_s"] = time.perf_counter() - start
    return row, traj


def _cell(value, kind: str):
    if kind == "json":
        return _canonical(value)
    if kind == "float64":
        return float(value)
    return value


def _trajectory(result, k: int, spec: Trajectories) -> dict:
    t = np.asarray(result.t)
    # the first output at or after each multiple of `every` (outputs may be uneven)
    marks = np.arange(t[0], t[-1] + 0.5 * spec.every, spec.every)
    idx = np.unique(np.minimum(np.searchsorted(t, marks - 1e-9 * spec.every), t.size - 1))
    T, N, n = result.q1[idx].shape
    out = {
        "run": np.full(T * N * n, k, np.int64),
        "t": np.repeat(t[idx], N * n),
        "agent": np.tile(np.repeat(np.arange(N), n), T),
        "joint": np.tile(np.arange(n), T * N),
    }
    for s in spec.signals:
        out[s] = np.asarray(getattr(result, s))[idx].reshape(-1)
    return out


def _run_batch(plan: Sweep, runs: list[int], session: str) -> dict:
    """A Dask task: the rows of ``runs`` (and their trajectories)."""
    worker = "local"
    with contextlib.suppress(ImportError, ValueError):
        from distributed import get_worker

        worker = get_worker().address
    start = time.perf_counter()
    warm = _warm_up()
    rows, trajs = [], []
    for k in runs:
        row, traj = _run_one(plan, k)
        row["worker"] = worker
        rows.append(row)
        if traj is not None:
            trajs.append(traj)
    traj = {c: np.concatenate([t[c] for t in trajs]) for c in trajs[0]} if trajs else None
    return {
        "rows": rows,
        "trajectories": traj,
        "worker": worker,
        "warmup_s": warm,
        "wall_s": time.perf_counter() - start,
        "session": session,
    }


# ---------------------------------------------------------------------------
# The output folder


def _arrow_schema(plan: Sweep):
    import pyarrow as pa

    kinds = {
        "float64": pa.float64(),
        "int64": pa.int64(),
        "bool": pa.bool_(),
        "string": pa.string(),
        "json": pa.string(),
    }
    cols = [("run", pa.int64())]
    cols += [(p, kinds[t]) for p, t in plan.column_types().items()]
    cols += [("status", pa.string()), ("message", pa.string())]
    cols += [(m, pa.float64()) for m in METRICS]
    cols += [(c, kinds[t]) for c, t in SCENARIO_COLUMNS]
    cols += [
        ("t_reached_s", pa.float64()),
        ("n_steps", pa.int64()),
        ("sim_wall_s", pa.float64()),
        ("wall_s", pa.float64()),
        ("worker", pa.string()),
    ]
    return pa.schema(cols)


def _manifest(plan: Sweep) -> dict:
    from flexsync import __version__

    return {
        "format": "flexsync-sweep",
        "format_version": FORMAT_VERSION,
        "name": plan.name,
        "description": plan.description,
        "hash": plan.hash,
        "n_runs": plan.n_runs,
        "shape": list(plan.shape),
        "dims": list(plan.dims),
        "parameters": plan.column_types(),
        "metrics": list(METRICS),
        "source": plan.source,
        "flexsync_version": __version__,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "definition": plan.definition,
    }


def read_manifest(out: str | os.PathLike) -> dict:
    """The manifest of the sweep folder ``out``."""
    path = Path(out) / _MANIFEST
    if not path.is_file():
        raise SweepError(f"{out}: not a sweep folder (no {_MANIFEST})")
    return json.loads(path.read_text(encoding="utf-8"))


def _differences(old, new, path="", out=None) -> list[str]:
    out = [] if out is None else out
    if len(out) >= 5:
        return out
    if isinstance(old, dict) and isinstance(new, dict):
        for k in sorted(set(old) | set(new)):
            sub = f"{path}.{k}" if path else k
            if k not in old or k not in new:
                out.append(f"{sub}: {'added' if k not in old else 'removed'}")
            else:
                _differences(old[k], new[k], sub, out)
    elif isinstance(old, list) and isinstance(new, list) and len(old) == len(new):
        for i, (a, b) in enumerate(zip(old, new, strict=True)):
            _differences(a, b, f"{path}[{i}]", out)
    elif _canonical(old) != _canonical(new):
        show = _canonical
        a, b = show(old), show(new)
        if len(a) + len(b) > 80:
            a, b = (a[:37] + "...") if len(a) > 40 else a, (b[:37] + "...") if len(b) > 40 else b
        out.append(f"{path or 'definition'}: {a} -> {b}")
    return out


class _Store:
    """The output folder: manifest, lock, parts written atomically."""

    def __init__(self, out: Path, plan: Sweep):
        self.out = Path(out)
        self.plan = plan
        self.schema = _arrow_schema(plan)
        self._lock = None

    def open(self) -> np.ndarray:
        """Lock the folder, check or write the manifest, clean up; the finished runs."""
        import fcntl

        out = self.out
        if out.exists() and not out.is_dir():
            raise SweepError(f"--out {out}: exists and is not a folder")
        if out.is_dir() and any(out.iterdir()) and not (out / _MANIFEST).exists():
            raise SweepError(
                f"{out}: not empty and holds no sweep ({_MANIFEST} missing); "
                "choose a new or empty folder"
            )
        out.mkdir(parents=True, exist_ok=True)
        self._lock = open(out / ".lock", "a+")  # noqa: SIM115 - held until close()
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._lock.close()
            self._lock = None
            raise SweepError(f"{out}: another flexsync sweep is writing to this folder") from None
        manifest = out / _MANIFEST
        if manifest.exists():
            old = json.loads(manifest.read_text(encoding="utf-8"))
            if old.get("hash") != self.plan.hash:
                diff = _differences(old.get("definition", {}), self.plan.definition)
                self.close()
                raise SweepError(
                    f"{out} holds a different sweep (definition hash {old.get('hash', '?')[:12]}, "
                    f"this one {self.plan.hash[:12]}); what differs: "
                    + ("; ".join(diff) or "the definition")
                    + ". Use another --out, or delete the folder to start again."
                )
        else:
            files.atomic_write_text(manifest, json.dumps(_manifest(self.plan), indent=1) + "\n")
        (out / _PARTS).mkdir(exist_ok=True)
        if self.plan.options.trajectories is not None:
            (out / _TRAJ).mkdir(exist_ok=True)
        return self._clean_and_scan()

    def _clean_and_scan(self) -> np.ndarray:
        import pyarrow.parquet as pq

        parts = self.out / _PARTS
        for folder in (parts, self.out / _TRAJ):
            if folder.is_dir():
                for p in folder.iterdir():
                    if p.name.startswith("."):  # a temporary file of a killed writer
                        p.unlink(missing_ok=True)
        names = set()
        done = []
        for p in sorted(parts.glob("part-*.parquet")):
            try:
                runs = pq.read_table(p, columns=["run"]).column("run").to_numpy()
            except Exception as exc:  # noqa: BLE001
                raise SweepError(
                    f"{p}: unreadable part ({type(exc).__name__}: {exc}); delete it to redo "
                    "its runs"
                ) from exc
            names.add(p.name)
            done.append(runs)
        traj = self.out / _TRAJ
        if traj.is_dir():
            for p in traj.glob("part-*.parquet"):
                if p.name not in names:  # written before its rows: not committed
                    p.unlink()
        runs = np.concatenate(done) if done else np.zeros(0, np.int64)
        if np.unique(runs).size != runs.size:
            raise SweepError(f"{parts}: some runs are stored twice; the folder was edited")
        return runs

    def write(self, rows: list[dict], traj: dict | None) -> Path:
        import pyarrow as pa
        import pyarrow.parquet as pq

        runs = [r["run"] for r in rows]
        name = f"part-{min(runs):08d}-{max(runs):08d}.parquet"
        if traj is not None:
            _atomic(self.out / _TRAJ / name, lambda p: pq.write_table(pa.table(traj), p))
        table = pa.Table.from_pylist(rows, schema=self.schema)
        return _atomic(self.out / _PARTS / name, lambda p: pq.write_table(table, p))

    def log(self, entry: dict) -> None:
        with open(self.out / _SESSIONS, "a", encoding="utf-8") as f:
            f.write(json.dumps(entry, allow_nan=True) + "\n")

    def close(self) -> None:
        if self._lock is not None:
            self._lock.close()
            self._lock = None


def _atomic(path: Path, write) -> Path:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        write(tmp)
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def read_rows(out: str | os.PathLike):
    """One row per finished run, sorted by run: a :class:`pandas.DataFrame`."""
    import pandas as pd
    import pyarrow as pa
    import pyarrow.parquet as pq

    out = Path(out)
    read_manifest(out)
    tables = [pq.read_table(p) for p in sorted((out / _PARTS).glob("part-*.parquet"))]
    if not tables:
        return pd.DataFrame(columns=["run", "status", "message", *METRICS])
    df = pa.concat_tables(tables).to_pandas()
    return df.sort_values("run", kind="stable").reset_index(drop=True)


def read_trajectories(out: str | os.PathLike, runs: Sequence[int] | None = None):
    """The decimated trajectories (long format: run, t, agent, joint, signals)."""
    import pandas as pd
    import pyarrow.parquet as pq

    out = Path(out)
    committed = {p.name for p in (out / _PARTS).glob("part-*.parquet")}
    frames = []
    for p in sorted((out / _TRAJ).glob("part-*.parquet")):
        if p.name in committed:
            filters = [("run", "in", list(runs))] if runs is not None else None
            frames.append(pq.read_table(p, filters=filters).to_pandas())
    if not frames:
        return pd.DataFrame(columns=["run", "t", "agent", "joint"])
    df = pd.concat(frames, ignore_index=True)
    return df.sort_values(["run", "t", "agent", "joint"], kind="stable").reset_index(drop=True)


def to_dataset(rows, manifest: Mapping):
    """The rows as an :class:`xarray.Dataset` with one dimension per axis.

    Grid and zip axes get their values as coordinates (when they are numbers or
    strings), a samples axis the sample number; runs not (yet) done are NaN or None.
    """
    import xarray as xr

    definition = manifest["definition"]
    shape = tuple(manifest["shape"])
    dims = tuple(manifest["dims"])
    n = int(np.prod(shape)) if shape else 1
    runs = rows["run"].to_numpy()
    coords: dict = {}
    as_coords: set[str] = set()
    for axis in definition["axes"]:
        if axis["kind"] == "samples":
            coords[axis["name"]] = np.arange(axis["samples"])
            continue
        for j, (path, values) in enumerate(zip(axis["paths"], axis["values"], strict=True)):
            kind = _infer_type(values)
            data = np.asarray(values) if kind != "json" else np.arange(len(values))
            if kind != "json":
                as_coords.add(path)
            if j == 0 and path == axis["name"]:
                coords[axis["name"]] = data
            else:
                coords.setdefault(axis["name"], np.arange(len(values)))
                coords[path] = (axis["name"], data)
    data_vars = {}
    for col in rows.columns:
        if col == "run" or col in as_coords:
            continue
        values = rows[col].to_numpy()
        if values.dtype.kind in "iub":
            full = np.full(n, np.nan)
        elif values.dtype.kind == "f":
            full = np.full(n, np.nan)
        else:
            full = np.full(n, None, dtype=object)
        full[runs] = values
        data_vars[col] = (dims, full.reshape(shape))
    full_run = np.full(n, -1, np.int64)
    full_run[runs] = runs
    data_vars["run"] = (dims, full_run.reshape(shape))
    ds = xr.Dataset(data_vars, coords=coords)
    ds.attrs.update(
        name=manifest.get("name", ""),
        hash=manifest.get("hash", ""),
        settling_tol=definition["options"]["settling_tol"],
    )
    return ds


# ---------------------------------------------------------------------------
# Execution


@dataclass
class SweepStats:
    """What one execution of a sweep did.

    Attributes
    ----------
    n_runs : int
        Runs of the sweep.
    skipped : int
        Runs already in the folder when it started.
    done : int
        Runs finished by this execution.
    statuses : dict
        Runs in the folder by status, after this execution.
    rescheduled_tasks : int
        Tasks Dask moved to another worker because theirs was lost.
    lost_runs : int
        Runs not finished because the workers running them died repeatedly (run
        again to retry them).
    n_workers : int
        Workers at the start.
    batch_size : int
    elapsed_s : float
        Wall time from the first submission to the last part written [s].
    run_wall_s : float
        Time spent inside the runs themselves, summed over workers [s].
    warmup_s : float
        Time the workers spent loading the compiled kernel [s].
    """

    n_runs: int
    skipped: int = 0
    done: int = 0
    statuses: dict = field(default_factory=dict)
    rescheduled_tasks: int = 0
    lost_runs: int = 0
    n_workers: int = 0
    batch_size: int = 0
    n_tasks: int = 0
    elapsed_s: float = 0.0
    run_wall_s: float = 0.0
    warmup_s: float = 0.0

    @property
    def complete(self) -> bool:
        return self.skipped + self.done == self.n_runs

    @property
    def failed(self) -> int:
        return sum(v for k, v in self.statuses.items() if k != "success")

    @property
    def runs_per_minute(self) -> float:
        return 60.0 * self.done / self.elapsed_s if self.elapsed_s > 0 else math.nan

    @property
    def overhead_per_run_s(self) -> float:
        """Worker time not spent inside runs, per run: scheduling, transfers, writing,
        warm-up and idle workers at the end [s]."""
        if not self.done:
            return math.nan
        return (self.elapsed_s * self.n_workers - self.run_wall_s) / self.done

    @property
    def efficiency(self) -> float:
        """Fraction of the workers' time spent inside runs."""
        busy = self.elapsed_s * self.n_workers
        return self.run_wall_s / busy if busy > 0 else math.nan

    def to_dict(self) -> dict:
        out = {k: getattr(self, k) for k in self.__dataclass_fields__}
        for k in ("complete", "failed", "runs_per_minute", "overhead_per_run_s", "efficiency"):
            out[k] = getattr(self, k)
        return out

    def text(self) -> str:
        st = ", ".join(f"{v} {k}" for k, v in sorted(self.statuses.items()))
        lines = [
            f"{self.skipped + self.done}/{self.n_runs} runs stored ({st or 'none'}); "
            f"{self.done} done now, {self.skipped} were already done",
        ]
        if self.done:
            lines.append(
                f"{self.done} runs in {self.elapsed_s:.1f} s on {self.n_workers} worker(s): "
                f"{self.runs_per_minute:.0f} runs/min, {self.n_tasks} tasks of up to "
                f"{self.batch_size} runs; overhead {1e3 * self.overhead_per_run_s:.1f} ms "
                f"per run ({100 * self.efficiency:.0f} % of worker time inside runs)"
            )
        lines.append(
            f"tasks rescheduled after a lost worker: {self.rescheduled_tasks}"
            + (f"; {self.lost_runs} runs lost (run again to retry them)" if self.lost_runs else "")
        )
        return "\n".join(lines)


def _batch_size(plan: Sweep, n_pending: int, n_workers: int) -> int:
    if plan.options.batch_size is not None:
        return plan.options.batch_size
    try:
        first = plan.derive(0)
        sim = first.simulation
        cost = sim["t_end"] / sim["dt"] * first.scenario.n_agents * first.scenario.n_joints
        cost *= STEP_COST_S
    except Exception:  # noqa: BLE001 - an invalid first run: cheap
        cost = 1e-3
    by_time = max(1, int(TARGET_TASK_SECONDS / max(cost, 1e-4)))
    by_balance = max(1, math.ceil(n_pending / (4 * max(n_workers, 1))))
    return max(1, min(by_time, by_balance, 1000))


def local_cluster(n_workers: int | None = None):
    """A Dask ``LocalCluster`` for sweeps: ``n_workers`` single-threaded processes
    (default: one per core) on loopback, no dashboard.

    Unlike Dask's default, the workers keep glibc's adaptive ``malloc``: Dask sets
    ``MALLOC_TRIM_THRESHOLD_``, which freezes the threshold above which ``malloc`` maps
    fresh pages, so every run's output arrays page-fault anew (20 % fewer runs per
    minute on the paper scenario, ``benchmarks/sweep_throughput.py``).
    """
    import logging

    import dask
    from distributed import LocalCluster

    with dask.config.set({"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}):
        return LocalCluster(
            n_workers=n_workers or len(os.sched_getaffinity(0)),
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
            silence_logs=logging.ERROR,
        )


@contextlib.contextmanager
def _connect(client=None, scheduler=None, workers=None):
    if client is not None:
        yield client
        return
    from distributed import Client

    if scheduler is not None:
        try:
            c = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError) as exc:
            raise SweepError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from exc
        try:
            yield c
        finally:
            c.close()
        return
    with warnings.catch_warnings():  # its HTTP server moves off a busy port 8787: fine
        warnings.filterwarnings("ignore", message="Port .* is already in use")
        cluster = local_cluster(workers)
    c = Client(cluster)
    try:
        yield c
    finally:
        c.close()
        cluster.close()


def run(
    plan: Sweep,
    out: str | os.PathLike,
    *,
    client=None,
    scheduler: str | None = None,
    workers: int | None = None,
    batch_size: int | None = None,
    progress=None,
) -> SweepStats:
    """Execute ``plan`` into the folder ``out``, skipping the runs already there.

    Parameters
    ----------
    plan : Sweep
    out : path
        The sweep folder (created; refused if it holds a different sweep).
    client : distributed.Client, optional
        Use this client's cluster.
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://127.0.0.1:8786``).
    workers : int, optional
        Workers of the local cluster started otherwise (default: one per core).
    batch_size : int, optional
        Runs per task (default: the sweep's option, or about two seconds of work).
    progress : callable, optional
        ``progress(done, total, failed)`` after every finished batch.

    Returns
    -------
    SweepStats
    """
    if workers is not None and (type(workers) is not int or workers < 1):
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    store = _Store(Path(out), plan)
    done_before = store.open()
    stats = SweepStats(n_runs=plan.n_runs, skipped=int(done_before.size))
    started = time.time()
    try:
        pending = np.setdiff1d(np.arange(plan.n_runs), done_before)
        if pending.size:
            with _connect(client, scheduler, workers) as c:
                _execute(plan, store, c, pending, stats, batch_size, progress)
    finally:
        try:
            stats.statuses = _status_counts(store.out)
            store.log(
                {
                    "started": started,
                    "ended": time.time(),
                    "argv": sys.argv,
                    **stats.to_dict(),
                }
            )
        finally:
            store.close()
    return stats


def _status_counts(out: Path) -> dict:
    import pyarrow.parquet as pq

    counts: Counter = Counter()
    for p in (out / _PARTS).glob("part-*.parquet"):
        counts.update(pq.read_table(p, columns=["status"]).column("status").to_pylist())
    return dict(counts)


def _execute(plan, store, client, pending, stats, batch_size, progress) -> None:
    from distributed import as_completed
    from distributed.scheduler import KilledWorker

    n_workers = len(client.scheduler_info().get("workers", {})) or 1
    size = batch_size or _batch_size(plan, pending.size, n_workers)
    stats.n_workers, stats.batch_size = n_workers, size
    session = uuid.uuid4().hex[:12]
    prefix = f"flexsync-sweep-{session}-"
    t0 = time.perf_counter()
    since = time.time()

    def submit(runs):
        key = f"{prefix}{runs[0]:08d}-{len(runs)}"
        return client.submit(_run_batch, plan, list(map(int, runs)), session, key=key, pure=False)

    batches = [pending[i : i + size] for i in range(0, pending.size, size)]
    futures = [submit(b) for b in batches]
    stats.n_tasks = len(futures)
    failed_now = 0
    if progress is not None:
        progress(stats.skipped, stats.n_runs, 0)
    todo = as_completed(futures)
    for fut in todo:
        if fut.status == "error":
            exc = fut.exception()
            runs = _runs_of(fut.key)
            if isinstance(exc, KilledWorker):
                if len(runs) > 1:  # isolate the run that kills its workers
                    half = len(runs) // 2
                    for part in (runs[:half], runs[half:]):
                        new = submit(np.asarray(part))
                        todo.add(new)
                        stats.n_tasks += 1
                else:
                    stats.lost_runs += 1
                fut.release()
                continue
            for f in futures:
                f.cancel()
            raise SweepExecutionError(
                f"a task failed outside the runs ({type(exc).__name__}: {exc}); is flexsync "
                "installed on the workers? Finished batches are kept: run again to resume"
            ) from exc
        out = fut.result()
        fut.release()
        store.write(out["rows"], out["trajectories"])
        stats.done += len(out["rows"])
        failed_now += sum(r["status"] != "success" for r in out["rows"])
        stats.run_wall_s += sum(r["wall_s"] for r in out["rows"])
        stats.warmup_s += out["warmup_s"]
        stats.elapsed_s = time.perf_counter() - t0
        if progress is not None:
            progress(stats.skipped + stats.done, stats.n_runs, failed_now)
    stats.elapsed_s = time.perf_counter() - t0
    stats.rescheduled_tasks = _rescheduled(client, prefix, since)


def _runs_of(key: str) -> list[int]:
    first, n = key.rsplit("-", 2)[-2:]
    return list(range(int(first), int(first) + int(n)))


def _rescheduled(client, prefix: str, since: float) -> int:
    """Tasks of this session that were on a worker when it was lost (scheduler events)."""
    try:
        events = client.get_events("all")
    except Exception:  # noqa: BLE001 - counting is best effort on foreign clusters
        return 0
    count = 0
    for stamp, msg in events:
        if stamp < since - 1 or not isinstance(msg, dict) or msg.get("action") != "remove-worker":
            continue
        keys = set(msg.get("processing-tasks", ())) | set(msg.get("lost-computed-tasks", ()))
        count += sum(str(k).startswith(prefix) for k in keys)
    return count


# ---------------------------------------------------------------------------
# The front door


def sweep(
    base,
    axes,
    *,
    out: str | os.PathLike | None = None,
    seed: int = 0,
    overrides: Mapping | None = None,
    simulation: Mapping | None = None,
    settling_tol: float = 0.02,
    trajectories: Mapping | None = None,
    client=None,
    scheduler: str | None = None,
    workers: int | None = None,
    batch_size: int | None = None,
    as_frame: bool = False,
):
    """Run a sweep or Monte Carlo study of a scenario on Dask.

    Parameters
    ----------
    base : path, dict, ScenarioRun or Scenario
        The base scenario: a scenario file, its plain document, a loaded file, or a
        :class:`~flexsync.Scenario` (then ``simulation`` must give ``t_end``).
    axes : mapping or list
        ``{"delays": [0.0, 0.5, 1.0], "controller.b1": [0.5, 1.0]}`` (a grid axis per
        path, the last varying fastest), or a list of axis tables as in a sweep file:
        ``{"path": ..., "values": [...]}``, ``{"zip": [...]}``,
        ``{"samples": 100, "draw": [{"path": ..., "distribution": ...}, ...]}``.
    out : path, optional
        Keep the results in this folder (resumable); default a temporary folder.
    seed : int
        Root of every random draw.
    overrides : mapping, optional
        Dotted-path changes for every run.
    simulation : mapping, optional
        Arguments of :func:`flexsync.simulate` for every run (``t_end`` [s], ``dt`` [s],
        ``save_every``), as ``simulation.*`` overrides.
    settling_tol : float
        Settling tolerance, a fraction of the initial disagreement.
    trajectories : mapping, optional
        ``{"every": 0.1, "signals": ["q1"]}``: keep decimated trajectories in ``out``.
    client, scheduler, workers, batch_size
        Where and how to run (see :func:`run`).
    as_frame : bool
        Return the rows as a :class:`pandas.DataFrame` instead of a Dataset.

    Returns
    -------
    xarray.Dataset
        One dimension per axis; the metrics, ``status``, ``message``, the drawn
        parameters and the wall times as variables; ``attrs["stats"]`` (JSON text of
        :class:`SweepStats`) says how it ran.
    """
    from flexsync.scenario import Scenario

    overrides = dict(overrides or {})
    if isinstance(base, Scenario):
        sim = dict(simulation or {})
        base = files.scenario_document(base, simulation=sim, seed=seed)
        simulation = None
    elif isinstance(base, files.ScenarioRun):
        base = base.document
    elif isinstance(base, str | os.PathLike):
        base = files.load_document(base)
    for k, v in (simulation or {}).items():
        overrides[f"simulation.{k}"] = v
    if isinstance(axes, Mapping):
        axes = [{"path": p, "values": _plain(v)} for p, v in axes.items()]
    document = {
        "seed": seed,
        "base": base,
        "overrides": overrides,
        "axes": _plain(list(axes)),
        "options": {"settling_tol": settling_tol}
        | ({"trajectories": dict(trajectories)} if trajectories else {}),
    }
    plan = from_document(document)
    with contextlib.ExitStack() as stack:
        if out is None:
            import tempfile

            out = stack.enter_context(tempfile.TemporaryDirectory(prefix="flexsync-sweep-"))
        stats = run(
            plan, out, client=client, scheduler=scheduler, workers=workers, batch_size=batch_size
        )
        rows = read_rows(out)
        result = rows if as_frame else to_dataset(rows, read_manifest(out))
    result.attrs["stats"] = json.dumps(stats.to_dict())
    return result


class ProgressBar:
    """``progress(done, total, failed)`` for :func:`run`: a bar with the count, the
    failures and the ETA on a terminal; elsewhere a line on stderr every tenth.

    Use as a context manager.
    """

    def __init__(self, total: int, done: int = 0, *, tty: bool | None = None, stream=None):
        self.total, self.start_done = total, done
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty() if tty is None else tty
        self._bar = self._task = None
        self._t0: float | None = None
        self._tenth = 0

    def __enter__(self) -> ProgressBar:
        if self.tty:
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self._bar = Progress(
                TextColumn("sweep"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[failed]} failed"),
                TimeElapsedColumn(),
                TextColumn("ETA"),
                TimeRemainingColumn(),
                console=Console(file=self.stream),
                transient=True,
            )
            self._task = self._bar.add_task(
                "sweep", total=self.total, completed=self.start_done, failed=0
            )
            self._bar.start()
        return self

    def __call__(self, done: int, total: int, failed: int) -> None:
        if self._t0 is None:  # the first call: the runs were just submitted
            self._t0, self.start_done = time.perf_counter(), done
        if self._bar is not None:
            self._bar.update(self._task, completed=done, failed=failed)
            return
        frac = (done - self.start_done) / max(total - self.start_done, 1)
        tenth = math.floor(10 * frac + 1e-9)
        if frac == 0 or (tenth <= self._tenth and done < total):
            return
        self._tenth = tenth
        elapsed = time.perf_counter() - self._t0
        eta = elapsed * (1 - frac) / frac if frac > 0 else math.nan
        print(
            f"sweep: {done}/{total} runs, {failed} failed, {elapsed:.0f} s elapsed, "
            f"ETA {eta:.0f} s",
            file=self.stream,
            flush=True,
        )

    def __exit__(self, *exc) -> None:
        if self._bar is not None:
            self._bar.stop()
