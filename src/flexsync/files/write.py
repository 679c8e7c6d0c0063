"""Writing: a :class:`~flexsync.Scenario` -> resolved document -> TOML."""

from __future__ import annotations

import json
import math
import os
import re
import sys
from collections.abc import Mapping
from importlib.machinery import PathFinder
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from flexsync.channels import Sampled, SineDelay, SwitchingDelay
from flexsync.controllers.baselines import MotorPD, RigidConsensus
from flexsync.controllers.custom import CustomController
from flexsync.controllers.paper import PaperController
from flexsync.files.errors import ScenarioFileError
from flexsync.files.overrides import as_plain
from flexsync.files.resolve import build_channels, resolved_simulation
from flexsync.files.schema import (
    BASELINE_GAINS,
    FORMAT_VERSION,
    GAINS,
    INITIAL_FIELDS,
    ROBOT_KINDS,
    SIMULATION_FIELDS,
    OutputSpec,
    SimulationSpec,
)
from flexsync.files.schema_errors import issue_from_pydantic
from flexsync.history import PastFunction
from flexsync.scenario import Scenario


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
        For a controller, channels or a history (a function of time) that files
        cannot describe.
    """
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be a Scenario, got {type(scenario).__name__}")
    sim = dict(simulation or {})
    unknown = sorted(set(sim) - set(SIMULATION_FIELDS))
    if unknown:
        raise ValueError(f"simulation has unknown keys {unknown}; allowed: {SIMULATION_FIELDS}")
    if "t_end" not in sim:
        raise ValueError("simulation must give t_end, the final time [s]")
    sim = resolved_simulation(_validated(SimulationSpec, sim, "simulation"), scenario)
    out = _validated(OutputSpec, output or {}, "output").model_dump(exclude_none=True)
    sc = scenario
    if not isinstance(sc.controller, PaperController | RigidConsensus | MotorPD):
        custom = _custom_document(sc)  # raises for a class no file can name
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
    elif isinstance(ctrl, RigidConsensus | MotorPD):
        controller = {"type": ctrl.name} | {k: _compact(sc.gains[k]) for k in BASELINE_GAINS}
        if isinstance(ctrl, RigidConsensus):
            controller["measure"] = ctrl.measure
    else:
        controller = custom
    initial = {k: _compact(getattr(sc, k)) for k in INITIAL_FIELDS} | {"history": _history(sc)}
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


def _validated(model, value, section: str):
    """``model`` validated from ``value``; problems as a :class:`ScenarioFileError` that
    names the fields (``simulation.t_end``), not pydantic's report."""
    try:
        return model.model_validate(as_plain(value, section))
    except ValidationError as exc:
        errors = exc.errors(include_url=False)
        issues = [issue_from_pydantic({**e, "loc": (section, *e["loc"])}) for e in errors]
        raise ScenarioFileError(issues, None) from None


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
        table = as_plain(table, "channels")
        try:
            if build_channels(table, len(chans)) == tuple(chans):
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


def result_dataset(result, *, overrides=()):
    """``result.to_xarray()`` (whose attributes keep its provenance: the resolved
    scenario file, versions, seed, source file; see :mod:`flexsync.provenance`) with the
    command line's ``overrides`` (JSON list) added."""
    ds = result.to_xarray()
    ds.attrs["overrides"] = json.dumps(list(overrides))
    return ds


def recorded_output(output: Mapping, recorded) -> dict:
    """The ``[output]`` table ``output`` of a run that recorded ``recorded`` (variable
    names): its ``record`` set to them where some were left out, and the figures that
    need one left out dropped."""
    from flexsync.plots import NEEDS
    from flexsync.result import RECORDABLE

    out = dict(output)
    out.pop("record", None)
    if len(recorded) < len(RECORDABLE):
        out["record"] = list(recorded)
        figures = out.get("figures", OutputSpec().figures)
        out["figures"] = [f for f in figures if all(v in recorded for v in NEEDS[f])]
    return out


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to a temporary file beside ``path``, then rename it over ``path``."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.part")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _history(sc) -> str | dict:
    """``initial.history`` of ``sc``: a reading, or the table of its past state."""
    if isinstance(sc.history, str):
        return sc.history
    if isinstance(sc.history, PastFunction):
        raise TypeError(
            "scenario files describe a constant past (initial.history), not a PastFunction of time"
        )
    rows = sc.history.rows((sc.n_agents, sc.n_joints))
    return {k: _compact(rows[:, j]) for j, k in enumerate(("q1", "dq1", "q2", "dq2"))}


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


def _custom_document(sc: Scenario) -> dict:
    """The ``[controller]`` table of a user's law: its module (a dotted name where it is
    importable as such, else the absolute path of its file), its class and its gains
    (the keyword arguments the class is built with when the file is read)."""
    ctrl = sc.controller
    cls = type(ctrl)
    module = sys.modules.get(cls.__module__)
    file = getattr(module, "__file__", None)
    if not isinstance(ctrl, CustomController) or file is None or "<" in cls.__qualname__:
        raise TypeError(
            "scenario files describe the paper's controller, RigidConsensus, MotorPD and "
            "CustomController subclasses defined at the top level of a module file, got a "
            f"{cls.__name__} (from {cls.__module__})"
        )
    # a module of a package imports by its dotted name; a lone file only from its folder
    found = None if "." in cls.__module__ else PathFinder.find_spec(cls.__module__)
    lone = found is None or not found.origin or Path(found.origin).resolve() != Path(file).resolve()
    name = str(Path(file).resolve()) if "." not in cls.__module__ and lone else cls.__module__
    return {"type": "custom", "module": name, "name": cls.__qualname__} | {
        k: _compact(v) for k, v in sc.gains.items()
    }
