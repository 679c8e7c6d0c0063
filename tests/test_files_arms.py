"""Scenario files of planar arms (robots.type = "arm"): the forms, the errors, exact
round trips and the bundled example."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import numpy as np
import pytest

import flexsync
import flexsync as fs
from flexsync import cli, files
from flexsync.presets import arm_scenario
from flexsync.result import VARIABLES
from flexsync.simulate import SOLVERS, solver_problem

EXAMPLES = Path(flexsync.__file__).parent / "examples"
DOCS = Path(__file__).resolve().parents[1] / "docs" / "scenario-files.md"
SHORT = {"t_end": 0.1, "dt": 1e-3, "solver": "rk4-reference"}

ARM_BASE = """
[robots]
type = "arm"
n_agents = 3

[robots.plant]
mass = [[1.0, 0.5]]
length = [[0.4, 0.3]]
com = [[0.2, 0.15]]
link_inertia = [[0.013, 0.004]]
motor_inertia = [[0.01, 0.005]]
stiffness = [[100.0, 60.0]]

[network]
generator = "cycle"

[initial]
q1_0 = [[0.3, -0.1], [0.0, 0.2], [-0.2, 0.1]]

[simulation]
solver = "rk4-reference"
t_end = 0.1
"""


def base_doc():
    return tomllib.loads(ARM_BASE)


def same_arrays(a, b) -> bool:
    return np.array_equal(a.t, b.t) and all(
        np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True) for name, *_ in VARIABLES
    )


# ---------------------------------------------------------------------------
# The bundled example


def test_arms_example_is_the_demo_scenario_bit_for_bit():
    run = files.load(EXAMPLES / "arms.toml")
    ref = arm_scenario(model_error=0.2, lam1=1.5)  # what examples/arms_demo.py runs
    assert files.scenario_document(run.scenario, simulation=SHORT) == files.scenario_document(
        ref, simulation=SHORT
    )
    assert run.scenario.plant == ref.plant and run.scenario.nominal == ref.nominal
    assert run.simulation == {
        "t_end": 12.0,
        "dt": 1e-3,
        "save_every": 20,
        "solver": "rk4",
        "discontinuity_order": 3,
        "blowup": 1e6,
        "rtol": 1e-6,
        "atol": 1e-6,
    }
    a = run.simulate(t_end=0.2)
    b = fs.simulate(ref, t_end=0.2, dt=1e-3, save_every=20)  # as the demo runs it
    assert same_arrays(a, b)


# ---------------------------------------------------------------------------
# Round trip: Python -> TOML -> Python


def _arm_scenarios():
    yield "demo-3", arm_scenario(n_agents=3, p=0.5, seed=2, model_error=0.1)
    yield "two-state", arm_scenario(n_agents=3, seed=5, realisation="two_state", b2=0.2)
    arms = fs.PlanarArms.from_values(
        n_agents=3,
        n_joints=3,
        mass=[[1.0, 0.7, 0.4], [1.1, 0.6, 0.5], [0.9, 0.8, 0.3]],
        length=[[0.4, 0.3, 0.2]],
        com=[[0.2, 0.15, 0.1]],
        link_inertia=[[0.013, 0.005, 0.0013]],
        motor_inertia=[[0.01, 0.006, 0.004]],
        stiffness=[120.0, 90.0, 100.0],
        link_damping=[[0.01, 0.0, 0.02], [0.0, 0.0, 0.0], [0.01, 0.01, 0.01]],
        motor_damping=0.001,
        gravity=[9.81, 9.0, 0.0],
        zero_angle=[-np.pi / 2, 0.0, -0.0],
    )
    graph = fs.Graph.from_edges(3, [(0, 1), (1, 2), (2, 0), (0, 2)], [1.0, 2.0, 0.5, 1.5])
    yield (
        "three-joint",
        fs.Scenario(
            plant=arms,
            model=arms.replace(mass=arms.mass * 1.05, gravity=np.array([9.8, 9.8, 0.1])),
            graph=graph,
            controller=fs.proposition2(
                lam1=[[1.0, 1.5, 2.0]],
                lam2=3.0,
                b1=0.5,
                c_hat=[0.01, 0.0, -0.02],
                motor_damping="velocity",
            ),  # fmt: skip
            q1_0=[[0.1, -0.2, 0.3], [0.3, 0.0, -0.1], [0.5, 0.1, 0.0]],
            q2_0=[[0.1, -0.2, 0.31], [0.3, 0.0, -0.1], [0.5, 0.12, 0.0]],
            dq1_0=0.05,
            delays={(0, 1): 0.1, (1, 2): 0.2, (2, 0): 0.05, (0, 2): 0.15},
            name="three joints, weighted, per-edge delays",
        ),
    )
    sc = arm_scenario(n_agents=3, p=0.5, seed=2)
    sampled = [fs.Sampled(50.0, 0.01, 0.3, (0.1, 0.5), seed=k) for k in range(sc.graph.n_edges)]
    yield "sampled-channels", sc.replace(delays=0.0, channels=sampled)


@pytest.mark.parametrize("label, scenario", list(_arm_scenarios()))
def test_arm_round_trip_gives_the_same_scenario_and_bit_identical_results(label, scenario):
    text = files.dumps(scenario, simulation=SHORT, seed=3)
    assert tomllib.loads(text)["robots"]["type"] == "arm"
    run = files.loads(text)
    assert isinstance(run.scenario.plant, fs.PlanarArms)
    assert run.scenario.plant == scenario.plant and run.scenario.nominal == scenario.nominal
    assert (run.scenario.model is None) == (scenario.model is None)
    assert run.scenario.graph == scenario.graph
    for name in ("q1_0", "q2_0", "dq1_0", "dq2_0", "delays"):
        assert np.array_equal(getattr(run.scenario, name), getattr(scenario, name))
    for k, v in scenario.gains.items():
        assert np.array_equal(run.scenario.gains[k], v)
    signs = [np.signbit(s.plant.zero_angle) for s in (run.scenario, scenario)]
    assert np.array_equal(*signs)  # -0.0 survives
    assert same_arrays(fs.simulate(scenario, **SHORT), run.simulate())
    assert run.to_toml() == text  # the resolved text is a fixed point


# ---------------------------------------------------------------------------
# Forms


def test_arm_defaults_and_sizes_from_single_rows():
    sc = files.loads(ARM_BASE).scenario
    assert isinstance(sc.plant, fs.PlanarArms) and (sc.n_agents, sc.n_joints) == (3, 2)
    assert sc.model is None
    assert np.array_equal(sc.plant.mass, np.array([[1.0, 0.5]] * 3))
    # the defaults of PlanarArms.from_values
    assert np.all(sc.plant.gravity == 9.81) and np.all(sc.plant.zero_angle == 0.0)
    assert np.all(sc.plant.link_damping == 0) and np.all(sc.plant.motor_damping == 0)
    full = base_doc()
    full["robots"]["plant"]["mass"] = [[1.0, 0.5]] * 3
    assert files.from_document(full).scenario.plant == sc.plant


def test_arm_preset_its_overrides_and_model_base():
    doc = base_doc()
    doc["robots"] = {"type": "arm", "preset": "two_link_arm", "n_agents": 3}
    sc = files.from_document(doc).scenario
    assert sc.plant == fs.two_link_arm(3) and sc.model is None
    doc["robots"]["plant"] = {"mass": [[1.3, 0.8], [1.2, 0.9], [1.2, 0.8]], "zero_angle": -1.5}
    doc["robots"]["model"] = {"base": "preset"}
    sc = files.from_document(doc).scenario
    assert sc.plant.mass[1, 1] == 0.9 and np.all(sc.plant.zero_angle == -1.5)
    assert np.array_equal(sc.plant.length, fs.two_link_arm(3).length)
    assert sc.nominal == fs.two_link_arm(3)  # the preset's own parameters


def test_arm_model_as_a_table_and_as_relative_errors():
    doc = base_doc()
    doc["robots"]["model"] = {
        "motor_inertia": [[0.011, 0.0045]],
        "relative_error": {"link_inertia": 0.2, "gravity": [0.0, 0.1, -0.1]},
    }
    sc = files.from_document(doc).scenario
    p, m = sc.plant, sc.nominal
    assert np.array_equal(m.link_inertia, p.link_inertia * 1.2)
    assert np.array_equal(m.gravity, p.gravity * np.array([1.0, 1.1, 0.9]))
    assert np.array_equal(m.motor_inertia, np.array([[0.011, 0.0045]] * 3))
    assert np.array_equal(m.mass, p.mass) and np.array_equal(m.zero_angle, p.zero_angle)


def test_arm_gains_and_initial_state_per_agent_and_joint():
    doc = base_doc()
    doc["controller"] = {"lam2": [[2.0, 4.0]], "kd1": [0.5, 0.6, 0.7], "b1": 0.5}
    doc["initial"]["dq1_0"] = {"distribution": "uniform", "low": -0.1, "high": 0.1, "seed": 1}
    sc = files.from_document(doc).scenario
    assert np.array_equal(sc.gains["lam2"], [[2.0, 4.0]] * 3)
    assert np.array_equal(sc.gains["kd1"], [[0.5, 0.5], [0.6, 0.6], [0.7, 0.7]])
    assert sc.dq1_0.shape == (3, 2) and np.array_equal(sc.q2_0, sc.q1_0)


def test_single_row_lists_also_serve_decoupled_robots():
    doc = tomllib.loads(ARM_BASE)
    doc["robots"] = {
        "n_agents": 3,
        "plant": {"inertia": [[0.05, 0.04]], "gravity": 1.0, "motor_inertia": 0.005,
                  "stiffness": 40.0},
    }  # fmt: skip
    sc = files.from_document(doc).scenario
    assert isinstance(sc.plant, fs.Robots) and sc.n_joints == 2
    assert np.array_equal(sc.plant.inertia, [[0.05, 0.04]] * 3)


def test_docs_arm_example_loads():
    block = DOCS.read_text().split('### Arms: `type = "arm"`')[1].split("```toml")[1]
    sc = files.loads(block.split("```")[0]).scenario
    assert isinstance(sc.plant, fs.PlanarArms) and (sc.n_agents, sc.n_joints) == (4, 2)
    assert np.array_equal(sc.nominal.link_inertia, sc.plant.link_inertia * 1.2)


def test_arm_tables_have_the_fields_of_planar_arms():
    for kind in files.ROBOT_KINDS.values():
        names = [f.name for f in dataclasses.fields(kind.cls)]
        for table in (kind.plant, kind.errors):
            assert list(table.model_fields) == names
        assert set(kind.model.model_fields) == set(names) | {"base", "relative_error"}
    schema = files.json_schema()["$defs"]["ArmTable"]["properties"]
    for name in files.ARM_AGENT_FIELDS:  # one number per arm: no per-joint lists
        assert "array" not in str(schema[name]["oneOf"][1]["items"])


# ---------------------------------------------------------------------------
# Errors


@pytest.mark.parametrize(
    "changes, path, words",
    [
        ({"robots.plant.mass": [[1.0, -0.5]]}, "robots.plant.mass[0][1]", ">= 0, got -0.5"),
        ({"robots.plant.length": -0.3}, "robots.plant.length", "> 0, got -0.3"),
        ({"robots.plant.link_inertia": [[0.01, 0.02, 0.03]]}, "robots.plant.link_inertia[0]",
         "expected a list of 2 values (one per joint, from robots.plant.mass), got 3"),
        ({"robots.plant.mass": [[1.0, 0.5], [1.0, 0.5, 0.2], [1.0, 0.5]]},
         "robots.plant.mass[1]", "expected a list of 2 values"),
        ({"robots.plant.motor_inertia": [0.01, 0.005]}, "robots.plant.motor_inertia",
         "2 values, but there are 3 robots"),
        ({"robots.preset": "two_link_arm", "robots.n_joints": 3}, "robots.n_joints",
         "the 'two_link_arm' preset has 2 joints, got n_joints = 3"),
        ({"robots.preset": "paper"}, "robots.preset", 'expected "two_link_arm", got "paper"'),
        ({"robots.plant.inertia": 0.05}, "robots.plant.inertia", "did you mean 'link_inertia'?"),
        ({"robots.model.relative_error.stifness": 0.1}, "robots.model.relative_error.stifness",
         "did you mean 'stiffness'?"),
        ({"robots.type": "arms"}, "robots.type", 'did you mean "arm"?'),
        ({"robots.type": "decoupled"}, "robots.plant.mass",
         "'mass' is a parameter of robots.type = \"arm\""),
        ({"robots.plant.gravity": [[9.81, 9.81]]}, "robots.plant.gravity[0]", "per arm"),
        ({"robots.plant.zero_angle": [0.0, 0.1]}, "robots.plant.zero_angle",
         "2 values, but there are 3 robots"),
        ({"robots.plant.link_inertia": [[0.0, 0.004]], "robots.plant.com": [[0.0, 0.15]]},
         "robots.plant", "[agent 0, joint 0] must be > 0 (the link needs inertia"),
        ({"robots.model.link_inertia": 0.01, "robots.model.relative_error.link_inertia": 0.1},
         "robots.model.relative_error.link_inertia", "robots.model.link_inertia is also given"),
        ({"robots.model.base": "preset"}, "robots.model.base", "needs robots.preset"),
        ({"initial.q1_0[1]": [0.1]}, "initial.q1_0[1]", "expected a list of 2 values"),
        ({"controller.lam2": [[3.0, 3.0, 3.0]]}, "controller.lam2[0]", "got 3"),
        ({"controller": {"type": "custom", "module": "x", "name": "Y"}}, "controller.type",
         'the baselines (flexsync.armloop); got controller.type = "custom"'),
    ],
)  # fmt: skip
def test_arm_errors_name_the_field_value_and_rule(changes, path, words):
    with pytest.raises(files.ScenarioFileError) as info:
        files.from_document(base_doc(), overrides=changes)
    assert any(i.path == path and words in i.message for i in info.value.issues), info.value


@pytest.mark.parametrize("solver", SOLVERS)
def test_arm_solver_check_is_solver_problems(solver):
    doc = base_doc()
    sc = files.from_document(doc).scenario
    doc["simulation"]["solver"] = solver
    problem = solver_problem(sc, solver)
    if problem is None:
        assert files.from_document(doc).simulation["solver"] == solver
    else:
        with pytest.raises(files.ScenarioFileError) as info:
            files.from_document(doc)
        assert [(i.path, i.message) for i in info.value.issues] == [("simulation.solver", problem)]


ARM_MALFORMED = [
    ("negative-mass", ("mass = [[1.0, 0.5]]", "mass = [[1.0, -0.5]]"), "robots.plant.mass[0][1]",
     "expected a number >= 0, got -0.5"),
    ("short-inertia-row", ("link_inertia = [[0.013, 0.004]]", "link_inertia = [[0.013]]"),
     "robots.plant.link_inertia[0]", "expected a list of 2 values"),
    ("one-joint-key", ("com = [[0.2, 0.15]]", "inertia = 0.05"), "robots.plant.inertia",
     "unknown key 'inertia'"),
    ("ragged-initial", ("[0.0, 0.2]", "[0.0, 0.2, 0.1]"), "initial.q1_0[1]",
     "expected a list of 2 values"),
    ("custom-law", ('t_end = 0.1', 't_end = 0.1\n[controller]\ntype = "custom"\nmodule = "x"\n'
                    'name = "Y"'), "controller.type", 'got controller.type = "custom"'),
]  # fmt: skip


@pytest.mark.parametrize(
    "label, edit, path, words", ARM_MALFORMED, ids=[c[0] for c in ARM_MALFORMED]
)
def test_malformed_arm_file_exits_2_with_file_line_and_writes_nothing(
    label, edit, path, words, tmp_path, capsys
):
    old, new = edit
    assert old in ARM_BASE
    text = ARM_BASE.replace(old, new, 1)
    src = tmp_path / "bad.toml"
    src.write_text(text)
    key = path.split(".")[-1].split("[")[0]
    line = next(i for i, s in enumerate(text.splitlines(), 1) if s.startswith(f"{key} ="))
    if key == "type":  # the controller's, not the robots'
        line = text.splitlines().index('type = "custom"') + 1
    out = tmp_path / "out"
    assert cli.main(["run", str(src), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"{src}:{line}: {path}: " in err and words in err, err
    assert "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml"]
    assert cli.main(["validate", str(src)]) == 2
