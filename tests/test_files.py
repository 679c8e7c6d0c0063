"""Scenario files: round trips, examples, overrides, schema, and malformed files."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest

import flexsync
import flexsync as fs
from flexsync import cli, files
from flexsync.files.resolve import _map_message
from flexsync.result import VARIABLES

EXAMPLES = Path(flexsync.__file__).parent / "examples"


def scenario_examples():
    """The bundled scenario files (sweep files, which have a ``base``, left out)."""
    return [p for p in EXAMPLES.glob("*.toml") if "base" not in tomllib.loads(p.read_text())]


DOCS = Path(__file__).resolve().parents[1] / "docs" / "scenario-files.md"
SHORT = {"t_end": 0.6, "dt": 1e-3}


def same_arrays(a, b) -> bool:
    return np.array_equal(a.t, b.t) and all(
        np.array_equal(getattr(a, name), getattr(b, name)) for name, *_ in VARIABLES
    )


# ---------------------------------------------------------------------------
# Round trip: Python -> TOML -> Python


def _custom_scenarios():
    plant, model = fs.paper_robots()
    two_joint = fs.Robots.from_values(
        n_agents=4,
        n_joints=2,
        inertia=[[0.05, 0.04], [0.031, 0.03], [0.062, 0.05], [0.04, 0.045]],
        gravity=0.8,
        motor_inertia=0.005,
        stiffness=[40.0, 31.0, 62.0, 50.0],
        link_damping=0.01,
        motor_damping=[0.0, 0.001, 0.0, 0.002],
    )
    ring = fs.Graph.from_edges(
        4, [(0, 1), (1, 2), (2, 3), (3, 0), (0, 2)], weights=[1.0, 2.0, 0.5, 1.5, 0.25]
    )
    delays = {(0, 1): 0.1, (1, 2): 0.2, (2, 3): 0.05, (3, 0): 0.3, (0, 2): 0.15}
    yield "paper-0.5", fs.paper_scenario(0.5)
    yield "paper-0", fs.paper_scenario(0.0)
    yield (
        "paper-two-state",
        fs.paper_scenario(0.05, proposition=2, c_hat=[0.01, -0.0, 0.02], b2=0.1).replace(
            controller=fs.proposition2(realisation="two_state", motor_damping="velocity")
        ),
    )
    yield (
        "two-joint",
        fs.Scenario(
            plant=two_joint,
            model=two_joint.replace(inertia=two_joint.inertia * 1.1),
            graph=ring,
            controller=fs.proposition2(lam1=[1.0, 1.5, 2.0, 1.2], lam2=3.0, b1=0.5),
            q1_0=[[0.1, -0.2], [0.3, 0.0], [0.5, 0.1], [-0.1, 0.2]],
            dq1_0=0.05,
            q2_0=[[0.1, -0.2], [0.31, 0.0], [0.5, 0.12], [-0.1, 0.2]],
            delays=delays,
            name="two joints, weighted, per-edge delays",
        ),
    )
    yield "ring", fs.ring_scenario(6, delay=0.2, seed=3)
    del plant, model


@pytest.mark.parametrize("label, scenario", list(_custom_scenarios()))
def test_round_trip_gives_the_same_scenario_and_bit_identical_results(label, scenario):
    text = files.dumps(scenario, simulation=SHORT, seed=5)
    tomllib.loads(text)  # valid TOML
    run = files.loads(text)
    assert run.seed == 5
    assert run.scenario.name == scenario.name
    assert files.scenario_document(run.scenario, simulation=SHORT) == files.scenario_document(
        scenario, simulation=SHORT
    )
    for name in ("q1_0", "q2_0", "dq1_0", "dq2_0", "delays"):
        assert np.array_equal(getattr(run.scenario, name), getattr(scenario, name))
    assert run.scenario.plant == scenario.plant and run.scenario.nominal == scenario.nominal
    assert run.scenario.graph == scenario.graph
    for k, v in scenario.gains.items():
        assert np.array_equal(run.scenario.gains[k], v)
    a = fs.simulate(scenario, **SHORT)
    b = run.simulate()
    assert same_arrays(a, b)
    # and the resolved text is a fixed point
    assert run.to_toml() == files.loads(run.to_toml()).to_toml()


def test_negative_zero_survives_the_round_trip():
    sc = fs.paper_scenario(0.5, c_hat=[-0.0, -0.0, -0.0])
    run = files.loads(files.dumps(sc, simulation=SHORT))
    assert np.all(np.signbit(run.scenario.gains["c_hat"]))


def test_dump_is_atomic_and_refuses_to_overwrite(tmp_path):
    path = tmp_path / "sc.toml"
    files.dump(fs.paper_scenario(0.5), path, simulation=SHORT)
    with pytest.raises(FileExistsError):
        files.dump(fs.paper_scenario(0.5), path, simulation=SHORT)
    files.dump(fs.paper_scenario(0.05), path, simulation=SHORT, overwrite=True)
    assert files.load(path).scenario.max_delay == 0.05
    assert [p.name for p in tmp_path.iterdir()] == ["sc.toml"]


# ---------------------------------------------------------------------------
# The bundled examples


def test_examples_are_bundled_and_linked_from_the_top_level_folder():
    names = sorted(p.stem for p in EXAMPLES.glob("*.toml"))
    assert sorted(p.stem for p in scenario_examples()) == [
        "arms",
        "lossy",
        "paper",
        "random_network",
        "ring100",
        "stiff_joints",
    ]
    assert sorted(set(names) - {p.stem for p in scenario_examples()}) == [
        "delay-sweep",
        "monte-carlo",
    ]
    assert sorted(cli.bundled_examples()) == names
    top = Path(__file__).resolve().parents[1] / "examples"
    for name in names:
        # The top-level files link to the package's (the same text also when the
        # package is installed, not editable).
        link = top / f"{name}.toml"
        assert link.is_symlink()
        assert link.resolve() == (top.parent / "src/flexsync/examples" / link.name).resolve()
        assert link.read_text() == (EXAMPLES / f"{name}.toml").read_text()


def test_paper_example_is_paper_scenario():
    run = files.load(EXAMPLES / "paper.toml")
    assert files.scenario_document(run.scenario, simulation=SHORT) == files.scenario_document(
        fs.paper_scenario(0.5), simulation=SHORT
    )
    assert run.simulation["t_end"] == 40.0


def test_paper_preset_equals_the_explicit_tables():
    run = files.load(EXAMPLES / "paper.toml", overrides={"robots": {"preset": "paper"}})
    assert run.scenario.plant == fs.paper_scenario(0.5).plant
    assert run.scenario.nominal == fs.paper_scenario(0.5).nominal


def test_overrides_of_the_experiment_are_added_to_its_name():
    run = files.load(EXAMPLES / "paper.toml", overrides=["delays=2.5", "simulation.t_end=5"])
    assert run.scenario.name == "paper, delay 0.5 s (delays=2.5)"  # not the run's length
    assert run.document["name"] == run.scenario.name  # what a resolved file says
    derived = files.derive(run, {"controller.lam1": 2.0})
    assert derived.scenario.name == "paper, delay 0.5 s (delays=2.5) (controller.lam1=2.0)"
    named = files.load(EXAMPLES / "paper.toml", overrides=["delays=2.5", 'name="slow"'])
    assert named.scenario.name == "slow"
    unchanged = files.load(EXAMPLES / "paper.toml", overrides=["output.figures=[]"])
    assert unchanged.scenario.name == "paper, delay 0.5 s"


def test_ring_example_is_ring_scenario():
    run = files.load(EXAMPLES / "ring100.toml")
    ref = fs.ring_scenario(100, delay=0.5, seed=0)
    assert files.scenario_document(run.scenario, simulation=SHORT) == files.scenario_document(
        ref, simulation=SHORT
    )


def test_random_network_example_is_reproducible_and_uses_its_seeds():
    a = files.load(EXAMPLES / "random_network.toml")
    b = files.load(EXAMPLES / "random_network.toml")
    assert np.array_equal(a.scenario.delays, b.scenario.delays)
    assert np.unique(a.scenario.delays).size == a.scenario.graph.n_edges
    assert a.scenario.graph == fs.Graph.random_strongly_connected(12, 0.15, seed=7)
    c = files.load(EXAMPLES / "random_network.toml", overrides=["seed=1"])
    assert not np.array_equal(a.scenario.delays, c.scenario.delays)
    assert not np.array_equal(a.scenario.q1_0, c.scenario.q1_0)
    assert c.scenario.graph == a.scenario.graph  # the graph has its own seed
    rel = np.array([-0.08, 0.0, 0.05, 0.1, -0.05, 0.02, -0.1, 0.0, 0.08, -0.03, 0.04, -0.06])
    assert np.array_equal(
        a.scenario.nominal.inertia[:, 0], a.scenario.plant.inertia[:, 0] * (1 + rel)
    )


# ---------------------------------------------------------------------------
# Forms the file offers


BASE = """
[robots]
n_agents = 3
[robots.plant]
inertia = 0.05
gravity = 1.0
motor_inertia = 0.005
stiffness = 40.0
[network]
generator = "cycle"
[initial]
q1_0 = [0.3, 0.1, -0.2]
[simulation]
t_end = 0.5
"""


def base_doc():
    return tomllib.loads(BASE)


def test_defaults_of_a_minimal_file():
    run = files.loads(BASE)
    sc = run.scenario
    assert sc.name == "scenario" and run.seed == 0
    assert sc.model is None and sc.max_delay == 0.0
    assert sc.controller.proposition == 2
    assert np.array_equal(sc.q2_0, sc.q1_0)
    assert run.simulation == {
        "t_end": 0.5,
        "dt": 1e-3,
        "save_every": 1,
        "solver": "rk4",
        "discontinuity_order": 3,
        "blowup": 1e6,
        "rtol": 1e-6,
        "atol": 1e-6,
    }


def test_the_resolved_discontinuity_order_is_the_one_simulate_lands_on():
    """dp54 lands on sums of up to 5 delays of one delay, of up to 2 of 20 distinct
    delays (5 would be 53,129 points over 4 s); the file states the order used."""
    one = files.load(EXAMPLES / "paper.toml", overrides=["simulation.solver='dp54'"])
    assert one.simulation["discontinuity_order"] == 5
    delays = np.random.default_rng(3).uniform(0.1, 0.3, 20).round(6).tolist()
    many = files.from_document(
        files.scenario_document(fs.ring_scenario(20, seed=0).replace(delays=delays),
                                simulation={"t_end": 4.0, "dt": 0.1, "solver": "dp54"})
    )  # fmt: skip
    assert many.simulation["discontinuity_order"] == 2
    res = many.simulate()
    assert res.stats["discontinuity_order"] == 2
    again = fs.simulate(many.scenario, t_end=4.0, dt=0.1, solver="dp54")
    assert np.array_equal(res.q1, again.q1)


def test_delays_too_close_for_the_adaptive_solvers_are_refused_by_validation():
    sc = fs.paper_scenario(0.5).replace(delays=[0.5, 0.5 + 2e-11, 0.7])
    doc = files.scenario_document(sc, simulation={"t_end": 40.0, "solver": "dp54"})
    with pytest.raises(files.ScenarioFileError, match=r"delays: delays 0\.5 s and 0\.50000000002"):
        files.from_document(doc)
    doc["simulation"]["solver"] = "rk4"
    kept = files.from_document(doc).scenario  # RK4 takes the 2e-11 s step
    assert np.array_equal(np.unique(kept.delays), [0.5, 0.5 + 2e-11, 0.7])


@pytest.mark.parametrize(
    "network, expected",
    [
        ({"generator": "cycle"}, fs.Graph.cycle(3)),
        ({"generator": "complete"}, fs.Graph.complete(3)),
        ({"generator": "star"}, fs.Graph.star(3)),
        ({"generator": "path", "directed": False}, fs.Graph.path(3, directed=False)),
        (
            {"generator": "random_strongly_connected", "p": 0.5, "seed": 4},
            fs.Graph.random_strongly_connected(3, 0.5, seed=4),
        ),
        ({"edges": [[0, 1], [1, 2], [2, 0]], "weights": [1, 2, 3]}, None),
        ({"adjacency": [[0, 0, 3], [1, 0, 0], [0, 2, 0]]}, None),
    ],
)
def test_network_forms(network, expected):
    doc = base_doc() | {"network": network}
    graph = files.from_document(doc).scenario.graph
    if expected is None:
        expected = fs.Graph.from_edges(3, [(0, 1), (1, 2), (2, 0)], [1.0, 2.0, 3.0])
    assert graph == expected


@pytest.mark.parametrize(
    "delays, expected",
    [
        (0.2, [0.2, 0.2, 0.2]),
        ({"value": 0.2}, [0.2, 0.2, 0.2]),
        (
            {"per_edge": [[0, 1, 0.1], [1, 2, 0.2], [2, 0, 0.3]]},
            {(0, 1): 0.1, (1, 2): 0.2, (2, 0): 0.3},
        ),
        (
            {"matrix": [[0, 0, 0.3], [0.1, 0, 0], [0, 0.2, 0]]},
            {(0, 1): 0.1, (1, 2): 0.2, (2, 0): 0.3},
        ),
    ],
)
def test_delay_forms(delays, expected):
    doc = base_doc() | {"delays": delays}
    run = files.from_document(doc)
    assert np.array_equal(
        run.scenario.delays, fs.network.resolve_delays(expected, run.scenario.graph)
    )


def test_per_edge_numbers_follow_the_edge_list():
    doc = base_doc()
    doc["network"] = {"edges": [[1, 2], [2, 0], [0, 1]]}
    doc["delays"] = {"per_edge": [0.2, 0.3, 0.1]}
    sc = files.from_document(doc).scenario
    pairs = zip(sc.graph.senders.tolist(), sc.graph.receivers.tolist(), strict=True)
    got = dict(zip(pairs, sc.delays, strict=True))
    assert got == {(1, 2): 0.2, (2, 0): 0.3, (0, 1): 0.1}


@pytest.mark.parametrize(
    "spec, check",
    [
        (
            {"distribution": "uniform", "low": 0.1, "high": 0.2},
            lambda d: np.all((d >= 0.1) & (d <= 0.2)),
        ),
        ({"distribution": "exponential", "mean": 0.1, "offset": 0.05}, lambda d: np.all(d >= 0.05)),
        ({"distribution": "lognormal", "median": 0.2, "sigma": 0.1}, lambda d: np.all(d > 0)),
        (
            {"distribution": "choice", "values": [0.1, 0.4], "weights": [1, 3]},
            lambda d: set(d) <= {0.1, 0.4},
        ),
    ],
)
def test_random_delays(spec, check):
    doc = base_doc() | {"delays": {"random": spec}}
    a = files.from_document(doc).scenario.delays
    assert check(a)
    assert np.array_equal(a, files.from_document(doc).scenario.delays)
    doc["seed"] = 9
    b = files.from_document(doc).scenario.delays
    assert spec["distribution"] == "choice" or not np.array_equal(a, b)
    doc["delays"]["random"]["seed"] = 3
    c = files.from_document(doc).scenario.delays
    assert c.shape == (3,) and check(c)
    doc["seed"] = 11  # the table's own seed, not the file's, draws its delays
    assert np.array_equal(c, files.from_document(doc).scenario.delays)
    doc["delays"]["random"]["seed"] = 4
    d = files.from_document(doc).scenario.delays
    assert spec["distribution"] == "choice" or not np.array_equal(c, d)


def test_model_table_relative_error_and_base():
    doc = base_doc()
    doc["robots"]["model"] = {"link_damping": 0.0, "relative_error": {"inertia": [0.1, -0.1, 0.0]}}
    sc = files.from_document(doc).scenario
    assert np.array_equal(sc.nominal.inertia[:, 0], 0.05 * np.array([1.1, 0.9, 1.0]))
    assert np.array_equal(sc.nominal.stiffness, sc.plant.stiffness)
    doc["robots"] = {"preset": "paper", "model": {"base": "plant"}}
    sc = files.from_document(doc).scenario
    assert sc.nominal == sc.plant


def test_per_joint_tables_and_n_joints():
    doc = base_doc()
    doc["robots"]["n_joints"] = 2
    doc["initial"]["q1_0"] = [[0.1, 0.2], [0.3, 0.4], [0.5, 0.6]]
    doc["controller"] = {"lam1": [[1.0, 2.0], [1.0, 2.0], [1.0, 2.0]]}
    sc = files.from_document(doc).scenario
    assert sc.n_joints == 2 and sc.gains["lam1"][0, 1] == 2.0


# ---------------------------------------------------------------------------
# Overrides


def test_parse_path_and_value():
    assert files.parse_path("network.edges[3]") == ("network", "edges", 3)
    assert files.parse_path("a.b[1][2].c") == ("a", "b", 1, 2, "c")
    for bad in ("", "a..b", "a[x]", "a b"):
        with pytest.raises(ValueError):
            files.parse_path(bad)
    assert files.parse_value("2") == 2
    assert files.parse_value("0.5") == 0.5
    assert files.parse_value(".5") == 0.5
    assert files.parse_value("[1, 2]") == [1, 2]
    assert files.parse_value("true") is True
    assert files.parse_value("cycle") == "cycle"
    assert files.parse_value('"x y"') == "x y"
    assert files.parse_value("{low = 0, high = 1}") == {"low": 0, "high": 1}
    assert files.parse_assignment("controller.lam1 = 2") == ("controller.lam1", 2)
    with pytest.raises(ValueError):
        files.parse_assignment("controller.lam1")


def test_apply_overrides_copies_and_sets_by_path():
    doc = base_doc()
    new = files.apply_overrides(
        doc,
        {
            "controller.lam1": np.float64(2.0),
            "initial.q1_0[1]": 0.5,
            "network": {"edges": [[0, 1], [1, 2]]},
            "network.edges[2]": [2, 0],
            "delays": np.array(0.3),
        },
    )
    assert "controller" not in doc and doc["initial"]["q1_0"][1] == 0.1
    assert new["controller"]["lam1"] == 2.0 and type(new["controller"]["lam1"]) is float
    assert new["initial"]["q1_0"] == [0.3, 0.5, -0.2]
    assert new["network"] == {"edges": [[0, 1], [1, 2], [2, 0]]}
    assert files.from_document(new).scenario.max_delay == 0.3
    for bad in (["initial.q1_0[7]=1"], ["simulation.t_end.x=1"], ["nonsense"]):
        with pytest.raises(files.ScenarioFileError):
            files.apply_overrides(doc, bad)


def test_derive_for_sweeps():
    base = files.load(EXAMPLES / "paper.toml")
    runs = [files.derive(base, {"delays": d, "simulation.t_end": 0.5}) for d in (0.05, 0.5)]
    assert [r.scenario.max_delay for r in runs] == [0.05, 0.5]
    assert (
        files.derive(EXAMPLES / "paper.toml", ["controller.lam1=2"]).scenario.gains["lam1"][0, 0]
        == 2
    )
    with pytest.raises(files.ScenarioFileError) as info:
        files.derive(base, {"controller.lam1": -1})
    assert info.value.issues[0].path == "controller.lam1"
    assert info.value.issues[0].origin == "controller.lam1=-1"


# ---------------------------------------------------------------------------
# Schema, docs, result attributes


def test_json_schema_is_valid_and_accepts_the_examples():
    import jsonschema  # declared in the [test] extra

    schema = files.json_schema()
    jsonschema.Draft202012Validator.check_schema(schema)
    validator = jsonschema.Draft202012Validator(schema)
    for path in scenario_examples():
        validator.validate(tomllib.loads(path.read_text()))
    assert list(validator.iter_errors({"robots": {}, "netwrk": {}}))


def test_docs_describe_every_schema_key():
    schema = files.json_schema()
    text = DOCS.read_text()
    keys = set()

    def walk(node):
        if isinstance(node, dict):
            keys.update(node.get("properties", {}))
            for v in node.values():
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)

    walk(schema)
    missing = sorted(k for k in keys if f"`{k}`" not in text and f"`[{k}]`" not in text)
    assert not missing, f"docs/scenario-files.md does not describe {missing}"


def test_signal_names_match_plots():
    from flexsync import plots

    assert set(files.SIGNAL_NAMES) == set(plots.SIGNALS)


def test_result_dataset_keeps_the_resolved_scenario():
    run = files.load(EXAMPLES / "paper.toml", overrides=["simulation.t_end=0.3"])
    ds = files.result_dataset(run.simulate(), overrides=["simulation.t_end=0.3"])
    assert ds.attrs["flexsync_version"] == fs.__version__
    assert ds.attrs["seed"] == 0
    assert json.loads(ds.attrs["overrides"]) == ["simulation.t_end=0.3"]
    again = files.loads(ds.attrs["scenario"])
    assert again.to_toml() == run.to_toml()


# ---------------------------------------------------------------------------
# Error messages


def test_error_names_path_line_value_and_expectation():
    text = BASE.replace("stiffness = 40.0", "stiffness = -4.0")
    with pytest.raises(files.ScenarioFileError) as info:
        files.loads(text, source="x.toml")
    (issue,) = info.value.issues
    assert issue.path == "robots.plant.stiffness"
    assert issue.line == text.splitlines().index("stiffness = -4.0") + 1
    assert "-4.0" in issue.message and "> 0" in issue.message
    assert issue.format("x.toml").startswith(f"x.toml:{issue.line}: robots.plant.stiffness: ")


def test_brief_example_message():
    doc = base_doc()
    doc["robots"]["n_agents"] = 6
    doc["initial"]["q1_0"] = 0.1
    doc["network"] = {"edges": [[0, 1], [1, 2], [2, 3], [3, 7], [4, 5], [5, 0]]}
    with pytest.raises(files.ScenarioFileError) as info:
        files.from_document(doc)
    assert str(info.value.issues[0].format()).endswith(
        "network.edges[3]: node 7 does not exist; agents are 0..5"
    )


def test_unknown_keys_get_did_you_mean():
    text = BASE + "\n[controller]\nlamda1 = 2\n"
    with pytest.raises(files.ScenarioFileError) as info:
        files.loads(text)
    (issue,) = info.value.issues
    assert issue.path == "controller.lamda1"
    assert "did you mean 'lam1'" in issue.message
    assert issue.line == len(text.splitlines())


def test_toml_syntax_error_has_line_and_column():
    text = BASE.replace("gravity = 1.0", "gravity = 1.0.0")
    with pytest.raises(files.ScenarioFileError) as info:
        files.loads(text)
    (issue,) = info.value.issues
    assert issue.line == text.splitlines().index("gravity = 1.0.0") + 1
    assert issue.column is not None and "TOML syntax error" in issue.message
    assert issue.path == "robots.plant.gravity"


def test_constructor_errors_are_mapped_to_fields():
    doc = base_doc()
    doc["network"] = {"adjacency": [[0, 1, 0], [0, 0, 1], [1, 0, 0]]}
    doc["controller"] = {"proposition": 1}
    doc["delays"] = 0.0
    files.from_document(doc)  # fine: a cycle has a spanning tree
    doc["network"] = {"edges": [[1, 0], [2, 0]]}
    with pytest.raises(files.ScenarioFileError) as info:
        files.from_document(doc)
    assert (
        info.value.issues[0].path == "network" and "spanning tree" in info.value.issues[0].message
    )
    assert _map_message("network", "weights[2] must be > 0, got -1.0", ("weights",), 1) == (
        "network.weights[2]",
        "must be > 0, got -1.0",
    )
    assert _map_message(
        "robots.plant", "Robots.inertia[agent 2, joint 0] must be > 0", ("inertia",), 1
    ) == ("robots.plant.inertia[2]", "must be > 0")
    assert _map_message("network", "something else", ("weights",), 1) == (
        "network",
        "something else",
    )


# ---------------------------------------------------------------------------
# Malformed files through the command line (in-process): exit 2, names the field,
# writes nothing. Each case: (id, TOML text, the path the message must name).


def _edit(old, new, text=BASE):
    assert old in text, old
    return text.replace(old, new)


MALFORMED = [
    ("syntax-error", _edit("gravity = 1.0", "gravity = = 1.0"), "robots.plant.gravity"),
    ("syntax-unclosed-list", _edit("q1_0 = [0.3, 0.1, -0.2]", "q1_0 = [0.3, 0.1"), "initial.q1_0"),
    (
        "syntax-duplicate-key",
        _edit("gravity = 1.0", "gravity = 1.0\ngravity = 2.0"),
        "robots.plant",
    ),
    ("empty-file", "", "robots"),
    ("missing-simulation", BASE.split("[simulation]")[0], "simulation"),
    ("missing-t_end", _edit("t_end = 0.5", "dt = 0.001"), "simulation.t_end"),
    ("missing-q1_0", _edit("q1_0 = [0.3, 0.1, -0.2]", ""), "initial.q1_0"),
    ("missing-inertia", _edit("inertia = 0.05\n", ""), "robots.plant.inertia"),
    (
        "missing-n_agents",
        _edit("n_agents = 3\n", "").replace("[0.3, 0.1, -0.2]", "0.1"),
        "robots.n_agents",
    ),
    ("unknown-top-key", "seeed = 3\n" + BASE, "seeed"),
    ("top-key-inside-a-table", BASE + "\nseed = 3\n", "simulation.seed"),
    ("unknown-section", BASE + "\n[controler]\nlam1 = 2\n", "controler"),
    (
        "unknown-nested-key",
        _edit('generator = "cycle"', 'generator = "cycle"\ndirection = true'),
        "network.direction",
    ),
    ("wrong-type-string", _edit("t_end = 0.5", 't_end = "long"'), "simulation.t_end"),
    ("wrong-type-bool", _edit("gravity = 1.0", "gravity = true"), "robots.plant.gravity"),
    (
        "wrong-type-table",
        _edit("stiffness = 40.0", "stiffness = {k = 1}"),
        "robots.plant.stiffness",
    ),
    ("wrong-type-int", BASE + "\n[output]\nsummary = 1\n", "output.summary"),
    (
        "float-save_every",
        _edit("t_end = 0.5", "t_end = 0.5\nsave_every = 2.5"),
        "simulation.save_every",
    ),
    ("nan-value", _edit("gravity = 1.0", "gravity = nan"), "robots.plant.gravity"),
    ("inf-in-list", _edit("[0.3, 0.1, -0.2]", "[0.3, inf, -0.2]"), "initial.q1_0[1]"),
    ("negative-delay", "delays = -0.5\n" + BASE, "delays"),
    (
        "negative-per-edge-delay",
        BASE + "\n[delays]\nper_edge = [[0, 1, 0.1], [1, 2, -0.2], [2, 0, 0.1]]\n",
        "delays.per_edge[1][2]",
    ),
    (
        "delay-for-missing-channel",
        BASE + "\n[delays]\nper_edge = [[0, 1, 0.1], [1, 0, 0.2], [2, 0, 0.1]]\n",
        "delays.per_edge[1]",
    ),
    (
        "negative-random-delay",
        BASE + '\n[delays.random]\ndistribution = "normal"\nmean = 0.0\nstd = 1.0\n',
        "delays.random",
    ),
    (
        "unknown-distribution",
        BASE + '\n[delays.random]\ndistribution = "gauss"\n',
        "delays.random.distribution",
    ),
    ("two-delay-forms", BASE + "\n[delays]\nvalue = 0.1\nmatrix = [[0]]\n", "delays"),
    (
        "disconnected-graph",
        _edit('generator = "cycle"', "edges = [[0, 1], [1, 0], [2, 1]]"),
        "network",
    ),
    (
        "node-out-of-range",
        _edit('generator = "cycle"', "edges = [[0, 1], [1, 2], [2, 5]]"),
        "network.edges[2]",
    ),
    (
        "self-loop",
        _edit('generator = "cycle"', "edges = [[0, 1], [1, 1], [2, 0]]"),
        "network.edges[1]",
    ),
    (
        "edge-triple",
        _edit('generator = "cycle"', "edges = [[0, 1, 2], [1, 2], [2, 0]]"),
        "network.edges[0]",
    ),
    (
        "two-network-forms",
        _edit('generator = "cycle"', 'generator = "cycle"\nedges = [[0, 1]]'),
        "network",
    ),
    (
        "weights-length",
        _edit('generator = "cycle"', "edges = [[0, 1], [1, 2], [2, 0]]\nweights = [1.0, 2.0]"),
        "network.weights",
    ),
    (
        "adjacency-shape",
        _edit('generator = "cycle"', "adjacency = [[0, 1], [1, 0]]"),
        "network.adjacency",
    ),
    ("unknown-generator", _edit('generator = "cycle"', 'generator = "ring"'), "network.generator"),
    ("p-without-random", _edit('generator = "cycle"', 'generator = "cycle"\np = 0.5'), "network.p"),
    ("mismatched-per-agent", _edit("[0.3, 0.1, -0.2]", "[0.3, 0.1]"), "initial.q1_0"),
    (
        "mismatched-robot-list",
        _edit("inertia = 0.05", "inertia = [0.05, 0.04, 0.03, 0.02]"),
        "robots.plant.inertia",
    ),
    ("mismatched-gain-list", BASE + "\n[controller]\nlam2 = [3.0, 3.0]\n", "controller.lam2"),
    (
        "ragged-per-joint",
        BASE + "\n[controller]\nkd1 = [[1.0], [1.0, 2.0], [1.0]]\n",
        "controller.kd1[1]",
    ),
    ("negative-gain", BASE + "\n[controller]\nkd2 = -0.5\n", "controller.kd2"),
    ("zero-lam1", BASE + "\n[controller]\nlam1 = [1.0, 0.0, 1.0]\n", "controller.lam1[1]"),
    ("proposition-3", BASE + "\n[controller]\nproposition = 3\n", "controller.proposition"),
    (
        "proposition-1-with-b1",
        BASE + "\n[controller]\nproposition = 1\nb1 = 0.5\n",
        "controller.b1",
    ),
    (
        "proposition-1-with-delays",
        "delays = 0.5\n" + BASE + "\n[controller]\nproposition = 1\n",
        "controller.proposition",
    ),
    ("zero-inertia", _edit("inertia = 0.05", "inertia = 0.0"), "robots.plant.inertia"),
    (
        "relative-error-below-minus-one",
        BASE + "\n[robots.model.relative_error]\ninertia = -1.5\n",
        "robots.model.relative_error.inertia",
    ),
    ("zero-dt", _edit("t_end = 0.5", "t_end = 0.5\ndt = 0.0"), "simulation.dt"),
    ("huge-dt", _edit("t_end = 0.5", "t_end = 0.5\ndt = 0.1"), "simulation.dt"),
    ("dt-above-t_end", _edit("t_end = 0.5", "t_end = 0.5\ndt = 2.0"), "simulation.dt"),
    (
        "dt-above-delay",
        "delays = 0.005\n" + BASE.replace("t_end = 0.5", "t_end = 0.5\ndt = 0.01"),
        "simulation.dt",
    ),
    ("tiny-dt", _edit("t_end = 0.5", "t_end = 1e6\ndt = 1e-9"), "simulation.dt"),
    ("zero-t_end", _edit("t_end = 0.5", "t_end = 0.0"), "simulation.t_end"),
    (
        "times-beyond-t_end",
        _edit("t_end = 0.5", "t_end = 0.5\ntimes = [0.1, 0.9]"),
        "simulation.times[1]",
    ),  # fmt: skip
    (
        "zero-atol",
        _edit("t_end = 0.5", 't_end = 0.5\nsolver = "dp54"\natol = 0.0'),
        "simulation.atol",
    ),
    (
        "times-backwards",
        _edit("t_end = 0.5", "t_end = 0.5\ntimes = [0.3, 0.2]"),
        "simulation.times",
    ),  # fmt: skip
    (
        "times-and-save_every",
        _edit("t_end = 0.5", "t_end = 0.5\ntimes = [0.3]\nsave_every = 2"),
        "simulation.times",
    ),  # fmt: skip
    ("negative-t_end", _edit("t_end = 0.5", "t_end = -3"), "simulation.t_end"),
    ("unknown-solver", _edit("t_end = 0.5", 't_end = 0.5\nsolver = "rk45"'), "simulation.solver"),
    ("unknown-figure", BASE + '\n[output]\nfigures = ["q1", "speed"]\n', "output.figures[1]"),
    ("unknown-preset", _edit("n_agents = 3", 'preset = "papers"'), "robots.preset"),
    ("preset-n_agents", _edit("n_agents = 3", 'n_agents = 4\npreset = "paper"'), "robots.n_agents"),
    ("format-version", "format_version = 2\n" + BASE, "format_version"),
]


def test_malformed_cases_have_distinct_names():
    assert len({case[0] for case in MALFORMED}) == len(MALFORMED)


@pytest.mark.parametrize("label, text, path", MALFORMED, ids=[c[0] for c in MALFORMED])
def test_malformed_file_exits_2_names_the_field_and_writes_nothing(
    label, text, path, tmp_path, capsys
):
    src = tmp_path / "bad.toml"
    src.write_text(text)
    out = tmp_path / "out"
    status = cli.main(["run", str(src), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert status == 2, err
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml"]
    assert "Traceback" not in err
    assert f": {path}" in err, err
    assert cli.main(["validate", str(src)]) == 2


# ---------------------------------------------------------------------------
# Baseline controllers and [channels]


def _three(**kwargs):
    plant, model = fs.paper_robots()
    return fs.Scenario(
        plant=plant, model=model, graph=fs.Graph.cycle(3), q1_0=[0.1, 0.2, -0.3], **kwargs
    )


REF = {"t_end": 0.3, "dt": 1e-3, "solver": "rk4-reference"}


@pytest.mark.parametrize(
    "scenario, sim",
    [
        (_three(controller=fs.RigidConsensus(kp=[1.0, 2.0, 1.5], kd=0.3), delays=0.1), SHORT),
        (_three(controller=fs.RigidConsensus(measure="link")), SHORT),
        (_three(controller=fs.MotorPD(kp=2.0, kd=[[0.1], [0.2], [0.3]])), SHORT),
        (_three(controller=fs.proposition2(), channels=fs.SineDelay(0.1, 0.02, 1.0, 0.3)), REF),
        (
            _three(
                controller=fs.proposition2(), channels=fs.SwitchingDelay((0.0, 0.1), (0.05, 0.1))
            ),
            REF,
        ),
        (
            _three(
                controller=fs.proposition2(),
                channels=[fs.Sampled(50.0, 0.01, 0.3, (0.1, 0.5), seed=k) for k in range(3)],
            ),
            REF,
        ),
    ],
)
def test_round_trip_baselines_and_channels(scenario, sim):
    text = files.dumps(scenario, simulation=sim)
    run = files.loads(text)
    assert run.to_toml() == text
    a, b = fs.simulate(scenario, **sim), run.simulate()
    assert np.array_equal(a.t, b.t) and all(
        np.array_equal(getattr(a, n), getattr(b, n), equal_nan=True) for n, *_ in VARIABLES
    )


@pytest.mark.parametrize("solver", ["rk4", "dp54"])
def test_output_times_round_trip(solver):
    sim = {"t_end": 3.0, "times": [0.0, 0.77, 1.5, 2.9], "solver": solver}
    text = files.dumps(fs.paper_scenario(0.5), simulation=sim)
    assert "times = [0.0, 0.77, 1.5, 2.9]" in text
    run = files.loads(text)
    assert run.to_toml() == text
    a, b = fs.simulate(fs.paper_scenario(0.5), **sim), run.simulate()
    assert np.array_equal(a.t, sim["times"]) and np.array_equal(a.q1, b.q1)


@pytest.mark.parametrize(
    "table",
    [
        {"kind": "jitter", "minimum": 0.05, "spread": 0.1, "period": 0.1},
        {"kind": "random_walk", "start": 0.1, "step": 0.02, "lower": 0.05, "upper": 0.3,
         "period": 0.1, "seed": 5},
        {"kind": "sampled", "rate": 20.0, "loss": 0.1, "burst": [0.2, 0.5]},
    ],
)  # fmt: skip
def test_seeded_channels_from_files_round_trip(table):
    base = files.load_document(EXAMPLES / "paper.toml")
    changes = {"channels": table, "delays": 0.0, "simulation.solver": "rk4-reference"}
    run = files.derive(base, changes | {"simulation.t_end": 0.3})
    seeds = {getattr(c, "seed", None) for c in run.scenario.channels}
    if table["kind"] == "sampled":
        assert len(seeds) == 3  # each channel its own seed
        assert run.scenario.channels[1].seed == files.channel_seed(0, 1)
    else:
        assert run.scenario.channels[0] != run.scenario.channels[1]
        assert run.scenario.channels[0].times[-1] >= 0.3  # t_end from the simulation
    text = run.to_toml()
    again = files.loads(text)
    assert again.to_toml() == text
    assert np.array_equal(run.simulate().q1, again.simulate().q1)


@pytest.mark.parametrize("solver", ["bs32", "ros34pw2"])
def test_channels_from_files_run_on_the_adaptive_solvers(solver):
    base = files.load_document(EXAMPLES / "lossy.toml")
    run = files.derive(base, {"simulation.solver": solver, "simulation.t_end": 1.0})
    res = run.simulate()
    again = fs.simulate(run.scenario, **res.settings)
    assert res.ok and res.stats["solver"] == solver and res.stats["n_steps"] > 50
    assert np.array_equal(res.q1, again.q1)


def test_channels_that_differ_are_refused_by_scenario_document():
    chans = [
        fs.SwitchingDelay.jitter(minimum=0.05, spread=0.1, period=0.1, t_end=1, seed=k)
        for k in range(3)
    ]
    with pytest.raises(TypeError, match="channels"):
        files.scenario_document(
            _three(controller=fs.proposition2(), channels=chans), simulation=REF
        )


@pytest.mark.parametrize(
    "changes, path, words",
    [
        ({"controller": {"type": "pd", "measure": "link"}}, "controller.measure", "unknown key"),
        ({"controller": {"type": "rigid", "kpp": 1.0}}, "controller.kpp", "did you mean 'kp'"),
        ({"controller": {"type": "rigd"}}, "controller.type", 'did you mean "rigid"'),
        ({"controller": {"type": "rigid", "lam1": 1.0}}, "controller.lam1", "unknown key"),
        ({"controller": {"type": "pd", "kp": 0.0}}, "controller.kp", "> 0"),
        ({"channels": {"kind": "jiter"}}, "channels.kind", 'did you mean "jitter"'),
        ({"channels": {"mean": 0.1}}, "channels", "'kind'"),
        (
            {"channels": {"kind": "sine", "mean": 0.1, "amplitude": 0.2, "frequency": 0.1},
             "simulation.solver": "rk4-reference", "delays": 0.0},
            "channels.amplitude",
            "mean",
        ),
        (
            {"channels": {"kind": "sampled", "rate": 10.0, "seeds": [1, 2]},
             "simulation.solver": "rk4-reference", "delays": 0.0},
            "channels.seeds",
            "one per channel",
        ),
    ],
)  # fmt: skip
def test_controller_and_channel_errors(changes, path, words):
    base = files.load_document(EXAMPLES / "paper.toml")
    with pytest.raises(files.ScenarioFileError) as info:
        files.derive(base, changes)
    assert any(i.path == path and words in i.message for i in info.value.issues), info.value


def test_an_empty_override_and_a_byte_order_mark_are_named(tmp_path):
    """--set '' is blamed on the override (not the file); a BOM on itself, not as an
    'Invalid statement'."""
    with pytest.raises(files.ScenarioFileError) as info:
        files.load(EXAMPLES / "paper.toml", overrides=[""])
    assert info.value.report().splitlines()[-1].strip().startswith("--set '': expected KEY=VALUE")
    bom = tmp_path / "bom.toml"
    bom.write_bytes(b"\xef\xbb\xbf" + (EXAMPLES / "paper.toml").read_bytes())
    with pytest.raises(files.ScenarioFileError, match="byte-order mark"):
        files.load(bom)


def test_a_step_count_from_an_override_names_the_override():
    """t_end = 1e12 from --set: the step count is reported at simulation.dt (where the
    remedy is) but blamed on the override, not on a line of the file."""
    with pytest.raises(files.ScenarioFileError) as info:
        files.load(EXAMPLES / "paper.toml", overrides=["simulation.t_end=1e12"])
    (issue,) = info.value.issues
    assert issue.path == "simulation.dt" and issue.origin == "simulation.t_end=1e12"
    assert issue.line is None and "1e+15 steps" in issue.message


def test_a_channel_with_too_many_packets_for_t_end_is_a_file_error():
    """Found by the override property test: the default discontinuity order counts the
    packets up to t_end, whose limit raised past the loader."""
    with pytest.raises(files.ScenarioFileError, match=r"simulation: rate \* t_end = 50 Hz"):
        files.load(EXAMPLES / "lossy.toml", overrides=["simulation.t_end=1e12"])


def test_the_adaptive_solvers_records_are_sized_before_the_run():
    """Their outputs every dt are checked as RK4's are (they were not)."""
    with pytest.raises(files.ScenarioFileError, match="simulation.save_every: the run would"):
        files.load(EXAMPLES / "paper.toml",
                   overrides=["simulation.solver='dp54'", "simulation.t_end=4e4"])  # fmt: skip
