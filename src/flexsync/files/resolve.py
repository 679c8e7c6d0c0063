"""Resolution of a validated document into a :class:`~flexsync.Scenario`: sizes
reconciled, random parts drawn from their seeds, constructors' errors mapped back to fields."""

from __future__ import annotations

import importlib
import importlib.util
import json
import math
import re
import sys
import zlib
from collections.abc import Iterable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from types import ModuleType

import numpy as np
from pydantic import BaseModel

from flexsync.channels import Sampled, SineDelay, SwitchingDelay
from flexsync.controllers.baselines import MotorPD, RigidConsensus
from flexsync.controllers.custom import CustomController
from flexsync.controllers.paper import PaperController
from flexsync.files.errors import Issue, StopResolving, show_value
from flexsync.files.schema import (
    BASELINE_GAINS,
    GAINS,
    INITIAL_FIELDS,
    MAX_AGENTS,
    MAX_BREAKPOINT_WORK,
    MAX_JOINTS,
    MAX_RECORD_BYTES,
    PRESETS,
    RK4_LIMIT,
    ROBOT_KINDS,
    SIMULATION_FIELDS,
    DelaysSpec,
    InitialSpec,
    NetworkSpec,
    RobotKind,
    ScenarioSpec,
    SimulationSpec,
)
from flexsync.history import PastState
from flexsync.network import Graph, resolve_delays
from flexsync.result import check_record
from flexsync.scenario import Scenario
from flexsync.simulate import default_discontinuity_order
from flexsync.solvers.grid import MAX_STEPS, channel_breaks, check_output_times


class Problems:
    def __init__(self):
        self.issues: list[Issue] = []
        self.agents_from = "robots.n_agents"  # where the sizes came from, for messages
        self.joints_from = "robots.n_joints"

    def add(self, path: str, message: str, related: tuple[str, ...] = ()) -> None:
        self.issues.append(Issue(path, message, related=related))

    def stop_if_any(self) -> None:
        if self.issues:
            raise StopResolving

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


def resolve(
    spec: ScenarioSpec, problems: Problems, default_name: str, folder: Path | None = None
) -> tuple[Scenario, dict]:
    """The scenario of a validated file and the keyword arguments of its simulation;
    ``folder``: where a user's law (``controller.type = "custom"``) is looked for first
    (default: the working directory)."""
    n_agents, n_joints = _sizes(spec, problems)
    if spec.robots.type == "arm" and spec.controller.type == "custom":
        problems.add(
            "controller.type",
            'arms (robots.type = "arm") run the paper\'s controller and the baselines '
            '(flexsync.armloop); got controller.type = "custom"; use "paper", "rigid" or "pd"',
        )
    _check_output(spec.output, problems)
    problems.stop_if_any()
    shape = (n_agents, n_joints)
    plant, model = _robots(spec.robots, shape, problems)
    graph = _network(spec.network, n_agents, spec.seed, problems)
    controller, gains = _controller(spec.controller, shape, problems, folder or Path.cwd())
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
            raise StopResolving
        problems.add(
            "controller.proposition",
            "Proposition 1 assumes no delays (A.1), but the delays go up to "
            f"{delays.max():g} s; use proposition = 2 for delayed channels",
        )
        raise StopResolving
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
    with problems.at("simulation", SIMULATION_FIELDS):  # the channels' events up to t_end
        sim = resolved_simulation(spec.simulation, scenario)
    problems.stop_if_any()
    _check_simulation(sim, scenario, spec.output, problems)
    return scenario, sim


def _check_output(output, problems: Problems) -> None:
    """Figures that need a variable ``[output] record`` leaves out are refused."""
    if output.record is None:
        return
    from flexsync.plots import NEEDS

    kept = check_record(output.record)
    for k, figure in enumerate(output.figures):
        missing = [v for v in NEEDS[figure] if v not in kept]
        if missing:
            problems.add(
                f"output.figures[{k}]",
                f"the {figure!r} figure needs {' and '.join(missing)}, which output.record "
                f"leaves out (it records {', '.join(kept)}); record them or drop the figure",
                related=("output.record",),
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


def _sizes(spec: ScenarioSpec, problems: Problems) -> tuple[int, int]:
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
    candidates += [(f"controller.{k}", v) for k, v in (spec.controller.model_extra or {}).items()]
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


def _array(value, shape: tuple[int, int], path: str, problems: Problems) -> np.ndarray | None:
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
                hint = f" (one value per joint for every robot is [{show_value(value)}])"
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


def _parameter(kind: RobotKind, name: str, value, shape, path: str, problems: Problems):
    """A parameter as a table gives it, as an ``(N, n)`` array (``(N,)`` per agent)."""
    if name not in kind.per_agent:
        return _array(value, shape, path, problems)
    out = _array(value, (shape[0], 1), path, problems)
    return None if out is None else out[:, 0]


def _robots(spec, shape, problems: Problems):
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


def _network(spec: NetworkSpec, n_agents: int, seed: int, problems: Problems) -> Graph | None:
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


def _draw(spec, shape, rng: np.random.Generator, path: str, problems: Problems):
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


def _random(spec, shape, seed: int, path: str, problems: Problems):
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


def _gains(spec, names: tuple[str, ...], shape, problems: Problems) -> dict | None:
    """The controller's gains ``names``: numbers, or arrays of per-agent or per-joint lists
    (``None`` when one of them is wrong; the problem is recorded)."""
    gains = {}
    for name in names:
        value = getattr(spec, name)
        gains[name] = (
            _array(value, shape, f"controller.{name}", problems)
            if isinstance(value, list)
            else float(value)
        )
    return None if any(v is None for v in gains.values()) else gains


def _custom(spec, shape, problems: Problems, folder: Path):
    """A user's law: its class imported (:func:`load_law`), built with the table's
    other keys as its gains."""
    try:
        cls = load_law(spec.module, spec.name, folder)
    except (ImportError, AttributeError, TypeError) as exc:
        problems.add("controller.module", str(exc), related=("controller.name",))
        return None, None
    extra = tuple(spec.model_extra or {})
    gains = _gains(spec, extra, shape, problems)
    if gains is None:
        return None, None
    controller = resolved = None
    with problems.at("controller", extra):
        controller = cls(**gains)
        resolved = controller.resolve(*shape)
    return controller, resolved


def load_law(module: str, name: str, folder: Path) -> type:
    """The class ``name`` of ``module``: the file ``folder/module.py`` (or the ``.py``
    file ``module`` names, relative to ``folder``) if there is one, else the importable
    module ``module``. Running the module runs its code."""
    path = Path(folder, module if module.endswith(".py") else f"{module}.py")
    if module.endswith(".py") or path.is_file():
        if not path.is_file():
            raise ImportError(f"no file {path} for controller.module = {module!r}")
        mod = _module_from_file(path)
    else:
        try:
            mod = importlib.import_module(module)
        except ImportError as exc:
            raise ImportError(
                f"cannot import {module!r} ({exc}); put {module}.py next to the scenario file "
                "or install it"
            ) from None
    cls = getattr(mod, name, None)
    if cls is None:
        raise AttributeError(f"module {module!r} has no {name!r}")
    if not (isinstance(cls, type) and issubclass(cls, CustomController)):
        raise TypeError(
            f"{module}.{name} must be a subclass of flexsync.controllers.CustomController, "
            f"got {cls!r}"
        )
    return cls


def _module_from_file(path: Path) -> ModuleType:
    """The module of the file ``path``, executed once per version of the file.

    It is registered in ``sys.modules`` under the file's stem (with a hash of its path
    where another module has that name), so that its classes pickle by reference;
    Dask workers resolve the same scenario file and load it themselves."""
    path = path.resolve()
    stamp = path.stat().st_mtime_ns
    seen = _FROM_FILES.get(path)
    if seen is not None and seen[0] == stamp:
        return seen[1]
    name = path.stem
    taken = sys.modules.get(name)
    if taken is not None and (seen is None or taken is not seen[1]):
        name = f"{path.stem}_{zlib.crc32(str(path).encode()):08x}"
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    try:
        spec.loader.exec_module(mod)
    except BaseException:
        del sys.modules[name]
        raise
    _FROM_FILES[path] = (stamp, mod)
    return mod


_FROM_FILES: dict[Path, tuple[int, ModuleType]] = {}


def _baseline(spec, shape, problems: Problems):
    gains = _gains(spec, BASELINE_GAINS, shape, problems)
    if gains is None:
        return None, None
    controller = resolved = None
    with problems.at("controller", BASELINE_GAINS + ("measure",)):
        if spec.type == "rigid":
            controller = RigidConsensus(measure=spec.measure, **gains)
        else:
            controller = MotorPD(**gains)
        resolved = controller.resolve(*shape)
    return controller, resolved


def _controller(spec, shape, problems: Problems, folder: Path):
    if spec.type == "custom":
        return _custom(spec, shape, problems, folder)
    if spec.type != "paper":
        return _baseline(spec, shape, problems)
    gains = _gains(spec, GAINS, shape, problems)
    if gains is None:
        return None, None
    if spec.proposition == 1:
        for name in ("b1", "b2"):
            if np.any(np.asarray(gains[name]) != 0):
                problems.add(
                    f"controller.{name}",
                    f"must be 0 for Proposition 1 (law (8) has no b terms), got "
                    f"{show_value(getattr(spec, name))}; use proposition = 2",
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


def _initial(spec: InitialSpec, shape, seed: int, problems: Problems) -> dict:
    out = {
        name: _values(getattr(spec, name), shape, seed, f"initial.{name}", problems)
        for name in INITIAL_FIELDS
        if getattr(spec, name) is not None
    }
    if "q2_0" not in out and out.get("q1_0") is not None:
        out["q2_0"] = out["q1_0"]
    out["history"] = spec.history
    if isinstance(spec.history, BaseModel):
        past = {
            name: _values(value, shape, seed, f"initial.history.{name}", problems)
            for name, value in spec.history
            if value is not None
        }
        out["history"] = PastState(**past)
    return out


def _values(value, shape, seed: int, path: str, problems: Problems):
    """Per-agent(-joint) values of a file: given, or drawn from a distribution."""
    if isinstance(value, BaseModel):
        return _random(value, shape, seed, path, problems)
    return _array(value, shape, path, problems)


def _delays(delays, network: NetworkSpec, graph: Graph, seed: int, problems: Problems):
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
                    f"expected an integer node index, got {show_value(item[bad[0]])}",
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


def _channel_delays(value, graph: Graph, path: str, problems: Problems):
    out = None
    with problems.at(path):
        out = resolve_delays(value, graph)
    return out


def channel_seed(seed: int, k: int) -> int:
    """The seed of channel ``k`` (in channel order) of a ``[channels]`` table whose
    ``seed`` is ``seed``: ``SeedSequence(seed, spawn_key=(k,))``'s first 63-bit word."""
    state = np.random.SeedSequence(seed, spawn_key=(k,)).generate_state(1, np.uint64)[0]
    return int(state >> np.uint64(1))


def channel_table(spec: ScenarioSpec) -> dict:
    """The ``[channels]`` table with its defaults made explicit (``t_end``, ``seed``)."""
    table = spec.channels.model_dump(exclude_none=True)
    if "t_end" in type(spec.channels).model_fields and "t_end" not in table:
        table["t_end"] = spec.simulation.t_end
    if "seed" in type(spec.channels).model_fields and "seeds" not in table:
        table.setdefault("seed", spec.seed)
    if "burst" in table:
        table["burst"] = list(table["burst"])
    return {k: table[k] for k in type(spec.channels).model_fields if k in table}


def build_channels(table: Mapping, n_edges: int) -> tuple:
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


def _channels(spec: ScenarioSpec, graph: Graph, delays, problems: Problems):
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
        out = build_channels(channel_table(spec), graph.n_edges)
    return out


def resolved_simulation(spec: SimulationSpec, scenario: Scenario) -> dict:
    """The arguments of flexsync.simulate for ``scenario``, every default made explicit."""
    sim = spec.model_dump()
    if sim["discontinuity_order"] is None:
        sim["discontinuity_order"] = default_discontinuity_order(
            sim["solver"], scenario.delays, sim["t_end"], sim["dt"], scenario.channels
        )
    return {key: value for key, value in sim.items() if value is not None}


def _history_bytes(scenario: Scenario, t_end: float, dt: float, distinct: np.ndarray) -> float:
    """Memory of the kernels' history ring [bytes], estimated without the grid: the
    nodes within the longest delay (steps of ``dt``, ``inf`` for the adaptive solvers,
    and the delays themselves, landed on), rounded up to a power of two, 7 floats per
    agent-joint each, and 3 more per jump node (:func:`flexsync.solvers.flat.ring_size`)."""
    if distinct.size == 0:
        return 0.0
    landed = np.count_nonzero(distinct <= t_end)
    nodes = min(distinct[-1], t_end) / dt + landed + 3
    rows = scenario.n_agents * scenario.n_joints
    return (2.0 ** math.ceil(math.log2(nodes)) * 7 + landed * 3) * rows * 8


def _record_floats(record) -> int:
    """Floats a run keeps per output time, agent and joint for the variables ``record``
    (``None``: all): each recorded and copied once, and the time."""
    wide = ("eps", "controller_state", "identity")  # two rows each
    return 2 * sum(2 if v in wide else 1 for v in check_record(record)) + 4


def _check_size(sim: dict, scenario: Scenario, output, problems: Problems) -> None:
    """The number of steps (RK4) or output times (every solver: ``dt`` is the adaptive
    solvers' output spacing) and the memory the records take."""
    t_end, dt, times = sim["t_end"], sim["dt"], sim.get("times")
    steps = t_end / dt
    if steps > MAX_STEPS:
        problems.add(
            "simulation.dt",
            f"t_end / dt = {steps:.3g} steps; at most {MAX_STEPS:.0e} (raise dt or lower t_end)",
            related=("simulation.t_end",),
        )
        raise StopResolving
    records = steps / sim["save_every"] + 1 if times is None else len(times)
    size = records * scenario.n_agents * scenario.n_joints * _record_floats(output.record) * 8
    if output.spill:
        import shutil

        free = shutil.disk_usage(".").free
        if size > free:
            problems.add(
                "output.spill",
                f"the run would record about {size / 2**30:.1f} GiB on disk, which has "
                f"{free / 2**30:.1f} GiB free; raise save_every, record less or lower t_end",
            )
    elif size > MAX_RECORD_BYTES:
        problems.add(
            "simulation.save_every",
            f"the run would record about {size / 2**30:.1f} GiB (at most "
            f"{MAX_RECORD_BYTES / 2**30:.0f} GiB in memory); raise save_every, record less "
            "(output.record), keep the records on disk (output.spill = true) or lower t_end",
        )


def _check_simulation(sim: dict, scenario: Scenario, output, problems: Problems) -> None:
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
    distinct = np.unique(scenario.delays[scenario.delays > 0])
    fixed = sim["solver"].startswith("rk4")
    history = _history_bytes(scenario, t_end, dt if fixed else np.inf, distinct)
    if history > MAX_RECORD_BYTES:
        problems.add(
            "delays",
            f"{distinct.size:,} distinct delays up to {distinct[-1]:g} s: the delayed history "
            f"the run keeps (every node within the longest delay, each delay a node) would "
            f"take about {history / 2**30:.1f} GiB (at most {MAX_RECORD_BYTES / 2**30:.0f} "
            "GiB); use fewer distinct delays, a larger dt or fewer robots",
            related=("simulation.dt",),
        )
    if not fixed:  # the fixed-step checks below are RK4's
        from flexsync.simulate import _channel_delays
        from flexsync.solvers import adaptive

        with problems.at("simulation", SIMULATION_FIELDS):
            _channel_delays(scenario, t_end)
        plain = channel_breaks(scenario.delays, scenario.channels, t_end)[0]
        problem = adaptive.close_delays(plain, t_end)
        if problem is not None:
            problems.add("delays", problem)
        problems.stop_if_any()
        _check_size(sim, scenario, output, problems)
        return
    delays = scenario.delays
    positive = delays[delays > 0]
    if positive.size and dt > positive.min() * (1 + 1e-12):
        problems.add(
            "simulation.dt",
            f"must be <= the smallest nonzero delay ({positive.min():g} s), got {dt:g} s",
        )
    omega = float(scenario.plant.spring_rate().max())
    if dt * omega > RK4_LIMIT:
        problems.add(
            "simulation.dt",
            f"{dt:g} s is too large for the stiffest joint: its spring mode "
            f"sqrt(K (1/I + 1/J)) = {omega:.3g} rad/s puts dt * omega = {dt * omega:.3g} "
            f"outside RK4's stability region; use dt <= {RK4_LIMIT / omega:.3g} s",
        )
    problems.stop_if_any()
    _check_size(sim, scenario, output, problems)
    steps = t_end / dt
    distinct = np.unique(positive)
    order = sim["discontinuity_order"]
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
