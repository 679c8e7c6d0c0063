import numpy as np
import pytest

from flexsync import Robots, paper_robots


def test_table_one():
    plant, model = paper_robots()
    assert np.array_equal(plant.inertia[:, 0], [0.05, 0.031, 0.062])
    assert np.array_equal(model.inertia[:, 0], [0.046, 0.031, 0.062])  # Table I's D
    assert np.array_equal(plant.link_damping[:, 0], [0.0105, 0.007, 0.014])
    assert np.all(model.link_damping == 0)
    for name in ("gravity", "motor_inertia", "stiffness", "motor_damping"):
        assert np.array_equal(getattr(plant, name), getattr(model, name))
    assert plant != model and plant == paper_robots()[0]


def test_model_matrices_are_n_general():
    robots = Robots.from_values(
        n_agents=4, n_joints=3, inertia=0.1, gravity=[1, 2, 3, 4], motor_inertia=0.01,
        stiffness=np.full((4, 3), 20.0),
    )  # fmt: skip
    q = np.full((4, 3), 0.3)
    D = robots.inertia_matrix(q)
    assert D.shape == (4, 3, 3) and np.allclose(D, 0.1 * np.eye(3))
    assert np.all(robots.coriolis_matrix(q, q) == 0)
    assert np.allclose(robots.gravity_torque(q)[:, 0], np.array([1, 2, 3, 4]) * np.sin(0.3))
    assert np.allclose(robots.stiffness_matrix(), 20 * np.eye(3))


def test_gravity_jet_is_the_time_derivative_of_gravity():
    robots, _ = paper_robots()
    t, h = np.linspace(0, 2, 9)[:, None, None], 1e-5

    def g(t):
        return robots.gravity_torque(np.sin(t))

    _, dg, ddg = robots.gravity_jet(np.sin(t), np.cos(t), -np.sin(t))
    # Central differences: measured errors 5.3e-11 (first, h = 1e-5) and 3.2e-8 (second,
    # h = 1e-4, where its truncation h^2/12 |g^(4)| and rounding 4 eps |g| / h^2 balance).
    assert np.allclose((g(t + h) - g(t - h)) / (2 * h), dg, rtol=0, atol=1e-9)
    h = 1e-4
    assert np.allclose((g(t + h) - 2 * g(t) + g(t - h)) / h**2, ddg, rtol=0, atol=1e-7)


def test_robots_are_immutable_and_validated():
    robots, _ = paper_robots()
    with pytest.raises(ValueError, match="read-only"):
        robots.inertia[0, 0] = 1.0
    with pytest.raises(ValueError, match=r"Robots.stiffness\[agent 2, joint 0\] must be > 0"):
        robots.replace(stiffness=np.array([[1.0], [1.0], [0.0]]))
    with pytest.raises(ValueError, match=r"Robots.link_damping must be finite"):
        robots.replace(link_damping=np.array([[1.0], [np.nan], [0.0]]))
    with pytest.raises(TypeError, match="Robots.gravity must be numeric"):
        Robots.from_values(n_agents=2, inertia=1, gravity="heavy", motor_inertia=1, stiffness=1)


@pytest.mark.parametrize(
    "sizes, error, message",
    [
        (dict(n_agents=3, n_joints=0), ValueError, "n_joints must be an integer >= 1, got 0"),
        (dict(n_agents=-1), ValueError, "n_agents must be an integer >= 1, got -1"),
        (dict(n_agents=2.5), TypeError, "n_agents must be an integer >= 1, got 2.5"),
        (dict(n_agents=True), TypeError, "n_agents must be an integer >= 1, got True"),
    ],
)
def test_robot_counts_must_be_positive_integers(sizes, error, message):
    with pytest.raises(error, match=message):
        Robots.from_values(inertia=1.0, gravity=1.0, motor_inertia=1.0, stiffness=1.0, **sizes)


@pytest.mark.parametrize("value", ["0.05", True, None])
def test_parameters_that_are_not_numbers_are_refused(value):
    with pytest.raises(TypeError, match="Robots.inertia must be numeric"):
        Robots.from_values(n_agents=2, inertia=value, gravity=1.0, motor_inertia=1.0, stiffness=1.0)


def test_robots_need_at_least_one_agent_and_joint():
    with pytest.raises(ValueError, match="at least one agent and one joint, got shape"):
        Robots(*(np.ones((3, 0)),) * 6)


def test_spring_rate_is_the_nonzero_frequency_of_link_spring_motor():
    # independent value: eigenvalues of M^-1 K for the free two-mass spring
    plant, _ = paper_robots()
    for i in range(plant.n_agents):
        inertia, motor, k = plant.inertia[i, 0], plant.motor_inertia[i, 0], plant.stiffness[i, 0]
        m_inv_k = np.diag([1 / inertia, 1 / motor]) @ np.array([[k, -k], [-k, k]])
        omega = np.sqrt(np.linalg.eigvals(m_inv_k).real.max())
        assert plant.spring_rate()[i, 0] == pytest.approx(omega, rel=1e-12)
