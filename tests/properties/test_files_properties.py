"""Property tests of the scenario-file loader: random valid scenarios (one-joint robots
and planar arms, the paper's controller and the baselines, constant delays and
[channels]) load and round-trip, and random mutations of them either load or raise
the loader's own ScenarioFileError, never anything else."""

from __future__ import annotations

import copy

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flexsync import files

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def per_agent(draw, n, joints, lo, hi):
    value = st.floats(lo, hi, allow_nan=False, allow_infinity=False)
    kind = draw(st.sampled_from(["number", "list", "joints", "row"]))
    if kind == "number":
        return draw(value)
    if kind == "list" or joints == 1 and draw(st.booleans()):
        return draw(st.lists(value, min_size=n, max_size=n))
    rows = 1 if kind == "row" else n  # [[a, b]]: the same joints for every agent
    return draw(
        st.lists(st.lists(value, min_size=joints, max_size=joints), min_size=rows, max_size=rows)
    )


@st.composite
def tables(draw, n, joints, **ranges):
    """A parameter table: each key per agent and joint in its ``(low, high)``."""
    return {k: draw(per_agent(n, joints, lo, hi)) for k, (lo, hi) in ranges.items()}


@st.composite
def per_arm(draw, n, lo, hi):
    """A value of a whole arm: a number or one per agent."""
    value = st.floats(lo, hi, allow_nan=False, allow_infinity=False)
    return draw(st.one_of(value, st.lists(value, min_size=n, max_size=n)))


@st.composite
def distributions(draw, lo, hi):
    kind = draw(st.sampled_from(["uniform", "normal", "lognormal", "exponential", "choice"]))
    spec = {"distribution": kind}
    if kind == "uniform":
        a, b = sorted(draw(st.lists(st.floats(lo, hi), min_size=2, max_size=2)))
        spec |= {"low": a, "high": b}
    elif kind == "normal":
        spec |= {"mean": draw(st.floats(lo, hi)), "std": draw(st.floats(0, (hi - lo) / 10))}
    elif kind == "lognormal":
        spec |= {"median": draw(st.floats(max(lo, 0.01), max(hi, 0.02))), "sigma": 0.2}
    elif kind == "exponential":
        spec |= {"mean": draw(st.floats(0.01, max(hi, 0.02))), "offset": max(lo, 0.0)}
    else:
        spec |= {"values": draw(st.lists(st.floats(max(lo, 0.0), hi), min_size=1, max_size=3))}
    if draw(st.booleans()):
        spec["seed"] = draw(st.integers(0, 2**32))
    return spec


@st.composite
def arm_robots(draw):
    """``(n_agents, [robots] table)`` of planar arms: the preset or full tables."""
    n = draw(st.integers(2, 5))
    robots = {"type": "arm", "n_agents": n}
    if draw(st.booleans()):
        robots["preset"] = "two_link_arm"
        joints, plant = 2, {}
        if draw(st.booleans()):
            plant["mass"] = draw(per_agent(n, joints, 0.5, 1.5))
    else:
        joints = draw(st.sampled_from([1, 2, 3]))
        robots["n_joints"] = joints
        plant = draw(
            tables(
                n,
                joints,
                mass=(0.0, 1.5),
                length=(0.1, 0.5),
                com=(0.0, 0.3),
                link_inertia=(0.001, 0.02),
                motor_inertia=(0.003, 0.01),
                stiffness=(20.0, 120.0),
            )
        )
        if draw(st.booleans()):
            plant["link_damping"] = draw(per_agent(n, joints, 0.0, 0.02))
        if draw(st.booleans()):
            plant["gravity"] = draw(per_arm(n, 0.0, 10.0))
    if draw(st.booleans()):
        plant["zero_angle"] = draw(per_arm(n, -2.0, 2.0))
    if plant:
        robots["plant"] = plant
    model = draw(st.sampled_from(["none", "errors", "table"]))
    if model == "errors":
        robots["model"] = {
            "relative_error": {
                "link_inertia": draw(per_agent(n, joints, -0.2, 0.2)),
                "gravity": draw(per_arm(n, -0.1, 0.1)),
            }
        }
    elif model == "table":
        robots["model"] = {"motor_inertia": draw(per_agent(n, joints, 0.003, 0.01))}
    return n, robots


_EDGES = {"cycle": lambda n: n, "complete": lambda n: n * (n - 1), "star": lambda n: 2 * (n - 1)}


@st.composite
def channel_tables(draw, n, network_form):
    """A valid ``[channels]`` table (every delay at least dt = 1 ms)."""
    kind = draw(st.sampled_from(["sine", "switching", "jitter", "random_walk", "sampled"]))
    table = {"kind": kind}
    if kind == "sine":
        mean = draw(st.floats(0.01, 0.5))
        amplitude = mean * draw(st.floats(0.0, 0.9))
        top = 5.0 if amplitude == 0 else min(5.0, 0.9 / (2 * np.pi * amplitude))
        table |= {"mean": mean, "amplitude": amplitude, "frequency": draw(st.floats(0.0, top))}
        if draw(st.booleans()):
            table["phase"] = draw(st.floats(-3.0, 3.0))
    elif kind == "switching":
        gaps = draw(st.lists(st.floats(0.05, 2.0), max_size=3))
        times = [0.0] + np.cumsum(gaps).tolist()
        values = draw(st.lists(st.floats(0.001, 0.5), min_size=len(times), max_size=len(times)))
        table |= {"times": times, "values": values, "in_order": draw(st.booleans())}
    elif kind in ("jitter", "random_walk"):
        if kind == "jitter":
            table |= {"minimum": draw(st.floats(0.001, 0.2)), "spread": draw(st.floats(0.0, 0.2))}
        else:
            lower, upper = sorted(draw(st.lists(st.floats(0.001, 0.4), min_size=2, max_size=2)))
            start = draw(st.floats(lower, upper))
            # step <= upper - lower: SwitchingDelay.random_walk reflects once per step
            step = draw(st.floats(0.0, min(0.05, upper - lower)))
            table |= {"start": start, "step": step, "lower": lower, "upper": upper}
        table["period"] = draw(st.floats(0.05, 1.0))
        if draw(st.booleans()):
            table["seed"] = draw(st.integers(0, 2**32))
        if draw(st.booleans()):
            table["t_end"] = draw(st.floats(0.1, 20.0))
    else:
        rate = draw(st.floats(1.0, 100.0))
        delay = draw(st.one_of(st.just(0.0), st.floats(1e-3, 0.2)))  # 0 or >= dt
        table |= {"rate": rate, "delay": delay, "loss": draw(st.floats(0, 1))}
        if draw(st.booleans()):
            table["burst"] = draw(st.lists(st.floats(0.0, 1.0), min_size=2, max_size=2))
        if network_form in _EDGES and draw(st.booleans()):
            count = _EDGES[network_form](n)
            table["seeds"] = draw(st.lists(st.integers(0, 2**32), min_size=count, max_size=count))
        elif draw(st.booleans()):
            table["seed"] = draw(st.integers(0, 2**32))
        table["offset"] = draw(st.floats(0.0, 0.99)) / rate
    return table


@st.composite
def documents(draw):
    """A valid scenario document (a plain dict, as tomllib gives)."""
    doc = {"seed": draw(st.integers(0, 1000))}
    if draw(st.booleans()):
        doc["name"] = draw(st.text(max_size=10))
    robot_form = draw(st.sampled_from(["preset", "tables", "arm"]))
    if robot_form == "preset":
        n, joints = 3, 1
        robots = {"preset": "paper"}
    elif robot_form == "arm":
        n, robots = draw(arm_robots())
        joints = robots.get("n_joints", 2)
    else:
        n, joints = draw(st.integers(2, 5)), draw(st.sampled_from([1, 1, 2]))
        plant = draw(
            tables(
                n,
                joints,
                inertia=(0.02, 0.1),
                gravity=(0.0, 2.0),
                motor_inertia=(0.003, 0.01),
                stiffness=(20.0, 70.0),
            )
        )
        if draw(st.booleans()):
            plant["link_damping"] = draw(per_agent(n, joints, 0.0, 0.02))
        robots = {"n_agents": n, "n_joints": joints, "plant": plant}
        if draw(st.booleans()):
            robots["model"] = {"relative_error": {"inertia": draw(per_agent(n, joints, -0.2, 0.2))}}
    doc["robots"] = robots
    form = draw(
        st.sampled_from(["cycle", "complete", "star", "path", "random", "edges", "adjacency"])
    )
    cycle = [[i, (i + 1) % n] for i in range(n)]
    if form == "path":
        network = {"generator": "path", "directed": False}
    elif form == "random":
        network = {"generator": "random_strongly_connected", "p": draw(st.floats(0, 1))}
        if draw(st.booleans()):
            network["seed"] = draw(st.integers(0, 100))
    elif form == "edges":
        extra = [[i, j] for i in range(n) for j in range(n) if i != j and [i, j] not in cycle]
        edges = cycle + draw(
            st.lists(st.sampled_from(extra), unique_by=tuple, max_size=3) if extra else st.just([])
        )
        network = {"edges": edges}
        if draw(st.booleans()):
            network["weights"] = draw(
                st.lists(st.floats(0.1, 3), min_size=len(edges), max_size=len(edges))
            )
    elif form == "adjacency":
        a = np.zeros((n, n))
        for s, r in cycle:
            a[r, s] = draw(st.floats(0.1, 2.0))
        network = {"adjacency": a.tolist()}
    else:
        network = {"generator": form}
    doc["network"] = network
    channels = draw(st.one_of(st.none(), channel_tables(n, form)))
    delay_forms = ["none"] if channels else ["none", "number", "value", "random", "matrix"]
    delay_form = draw(st.sampled_from(delay_forms))  # [channels] replace the delays
    if delay_form == "number":
        doc["delays"] = draw(st.floats(0.01, 1.0))
    elif delay_form == "value":
        doc["delays"] = {"value": draw(st.floats(0.01, 1.0))}
    elif delay_form == "random":
        doc["delays"] = {"random": {"distribution": "uniform", "low": 0.01, "high": 0.5}}
    elif delay_form == "matrix":
        doc["delays"] = {
            "matrix": draw(
                st.lists(
                    st.lists(st.floats(0.01, 1.0), min_size=n, max_size=n), min_size=n, max_size=n
                )
            )
        }
    law = draw(st.sampled_from(["paper", "paper", "rigid", "pd"]))
    if law == "paper":
        controller = {
            "lam1": draw(per_agent(n, joints, 0.5, 2.0)),
            "lam2": draw(per_agent(n, joints, 0.5, 4.0)),
            "kd1": draw(per_agent(n, joints, 0.0, 1.0)),
        }
        if delay_form != "none" or channels:
            controller |= {"proposition": 2, "b1": draw(per_agent(n, joints, 0.0, 1.0))}
        elif form in ("cycle", "complete", "star") and draw(st.booleans()):
            controller["proposition"] = 1
        if draw(st.booleans()):
            controller["realisation"] = "two_state"
    else:
        controller = {
            "type": law,
            "kp": draw(per_agent(n, joints, 0.1, 3.0)),
            "kd": draw(per_agent(n, joints, 0.0, 1.0)),
        }
        if law == "rigid" and draw(st.booleans()):
            controller["measure"] = draw(st.sampled_from(["motor", "link"]))
    doc["controller"] = controller
    if channels:
        doc["channels"] = channels
    initial = {"q1_0": draw(st.one_of(per_agent(n, joints, -1.0, 1.0), distributions(-1.0, 1.0)))}
    if draw(st.booleans()):
        initial["dq1_0"] = draw(per_agent(n, joints, -0.5, 0.5))
    doc["initial"] = initial
    doc["simulation"] = {"t_end": draw(st.floats(0.01, 10.0 if channels else 30.0)), "dt": 0.001}
    if channels or robot_form == "arm":
        doc["simulation"]["solver"] = "rk4-reference"
    if draw(st.booleans()):
        doc["output"] = {"figures": ["q1"], "formats": ["png", "pdf"]}
    return doc


def paths(node, prefix=()):
    """Every (path, parent, key) in a document."""
    items = node.items() if isinstance(node, dict) else enumerate(node)
    for key, value in items:
        yield prefix + (key,), node, key
        if isinstance(value, dict | list):
            yield from paths(value, prefix + (key,))


JUNK = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-3, 12),
    st.sampled_from([10**12, 2**63, 2**70, -(2**70)]),
    st.floats(),
    st.text(max_size=6),
    st.sampled_from(["cycle", "uniform", "paper", "rk4", "standard", "sigma"]),
    st.lists(st.floats(), max_size=4),
    st.lists(st.lists(st.integers(-2, 8), max_size=3), max_size=4),
    st.dictionaries(
        st.sampled_from(["distribution", "low", "high", "value", "x"]),
        st.one_of(st.floats(), st.text(max_size=4), st.just("uniform")),
        max_size=3,
    ),
)


@st.composite
def mutated(draw):
    doc = draw(documents())
    for _ in range(draw(st.integers(1, 3))):
        where = list(paths(doc))
        path, parent, key = draw(st.sampled_from(where)) if where else ((), doc, None)
        op = draw(st.sampled_from(["delete", "replace", "unknown", "grow", "shrink"]))
        if op == "delete" and isinstance(parent, dict):
            del parent[key]
        elif op == "unknown" and isinstance(parent, dict):
            name = st.one_of(st.text(min_size=1, max_size=8), st.sampled_from(["<number>", "<"]))
            parent[draw(name)] = draw(JUNK)
        elif op == "grow" and isinstance(parent[key], list):
            parent[key].append(copy.deepcopy(parent[key][0]) if parent[key] else draw(JUNK))
        elif op == "shrink" and isinstance(parent[key], list) and parent[key]:
            parent[key].pop()
        else:
            parent[key] = draw(JUNK)
    return doc


@SETTINGS
@given(documents())
def test_valid_documents_load_and_round_trip(doc):
    run = files.from_document(doc)
    again = files.loads(run.to_toml())
    assert again.to_document() == run.to_document()


@SETTINGS
@given(mutated())
def test_mutations_raise_only_the_loaders_error(doc):
    try:
        run = files.from_document(doc)
    except files.ScenarioFileError as exc:
        assert exc.issues
        for issue in exc.issues:
            assert isinstance(issue.path, str) and issue.message
        assert str(exc)
    else:
        assert run.scenario.n_agents >= 2


@SETTINGS
@given(documents(), st.data())
def test_text_mutations_raise_only_the_loaders_error(doc, data):
    text = files.to_toml(doc)
    if data.draw(st.booleans()):
        lines = text.splitlines()
        k = data.draw(st.integers(0, len(lines) - 1))
        lines[k] = data.draw(
            st.sampled_from(["", "[", "x = ", lines[k] * 2, lines[k][:-1], "[robots]"])
        )
        text = "\n".join(lines)
    else:
        k = data.draw(st.integers(0, len(text) - 1))
        text = text[:k] + data.draw(st.text(max_size=3)) + text[k + 1 :]
    try:
        files.loads(text)
    except files.ScenarioFileError as exc:
        assert exc.issues and all(i.message for i in exc.issues)


@SETTINGS
@given(
    documents(),
    st.lists(
        st.tuples(
            st.sampled_from(
                [
                    "controller.lam1",
                    "delays",
                    "simulation.t_end",
                    "network.edges[0]",
                    "initial.q1_0[1]",
                    "robots.plant.inertia",
                    "robots.plant.mass",
                    "robots.type",
                    "controller.type",
                    "channels.kind",
                    "seed",
                    "a.b[2].c",
                ]
            ),
            JUNK,
        ),
        max_size=3,
    ),
)
def test_overrides_raise_only_the_loaders_error(doc, overrides):
    try:
        files.from_document(doc, overrides=overrides)
    except files.ScenarioFileError as exc:
        assert exc.issues
