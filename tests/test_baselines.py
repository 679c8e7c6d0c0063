"""Baseline controllers: equations by hand, consensus where theory says, kernel = reference."""

import numpy as np
import pytest

import flexsync as fs
from flexsync import metrics
from flexsync.controllers import CustomController, MotorPD, RigidConsensus


def stiff(delay, factor=100.0):
    """The paper's robots with joints ``factor`` times stiffer (nearly rigid)."""
    sc = fs.paper_scenario(delay)
    return sc.replace(
        plant=sc.plant.replace(stiffness=sc.plant.stiffness * factor),
        model=sc.nominal.replace(stiffness=sc.nominal.stiffness * factor),
    )


@pytest.mark.parametrize(
    "controller",
    [
        MotorPD(kp=1.0, kd=0.5),
        RigidConsensus(kp=1.0, kd=0.5, measure="motor"),
        RigidConsensus(kp=0.3, kd=0.2, measure="link"),
    ],  # fmt: skip
)
def test_first_step_against_a_hand_computed_rk4_step(controller):
    """With a 0.5 s delay each robot sees its neighbour's constant past during the first
    step: a 4-state ODE per robot, stepped by hand with classical RK4."""
    sc = fs.paper_scenario(0.5).replace(controller=controller)
    dt = 1e-3
    res = fs.simulate(sc, t_end=dt, dt=dt, solver="rk4-reference")
    p = sc.plant
    names = ("inertia", "link_damping", "gravity", "motor_inertia", "stiffness")
    Il, B, Mgl, J, K = (getattr(p, k)[:, 0] for k in names)
    q0 = sc.q1_0[:, 0]
    heard = q0[[2, 0, 1]]  # robot i hears i - 1 (cycle), whose past is at rest at q0
    motor = isinstance(controller, MotorPD) or controller.measure == "motor"

    def f(x):
        q1, v1, q2, v2 = x
        if isinstance(controller, MotorPD):
            u = Mgl * np.sin(q1) - controller.kp * (q2 - heard) - controller.kd * v2
        elif motor:
            u = Mgl * np.sin(q2) - controller.kp * (q2 - heard) - controller.kd * v2
        else:
            u = Mgl * np.sin(q1) - controller.kp * (q1 - heard) - controller.kd * v1
        a1 = (-B * v1 - Mgl * np.sin(q1) - K * (q1 - q2)) / Il
        a2 = (u + K * (q1 - q2)) / J
        return np.array([v1, a1, v2, a2]), u

    x = np.array([q0, 0 * q0, q0, 0 * q0])
    k1, u0 = f(x)
    k2, _ = f(x + dt / 2 * k1)
    k3, _ = f(x + dt / 2 * k2)
    k4, _ = f(x + dt * k3)
    x1 = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    assert np.allclose(res.u[0, :, 0], u0, rtol=0, atol=1e-15)
    got = np.stack([res.q1[1, :, 0], res.dq1[1, :, 0], res.q2[1, :, 0], res.dq2[1, :, 0]])
    assert np.allclose(got, x1, rtol=0, atol=1e-15)


@pytest.mark.parametrize(
    "controller", [MotorPD(), RigidConsensus(), RigidConsensus(measure="link")]
)
def test_kernel_and_reference_agree_on_baselines(controller):
    sc = fs.paper_scenario(0.5).replace(controller=controller)
    a = fs.simulate(sc, t_end=1.5, throw=False)
    b = fs.simulate(sc, t_end=1.5, solver="rk4-reference", throw=False)
    assert a.status == b.status and np.array_equal(a.q1, b.q1) and np.array_equal(a.u, b.u)
    assert np.all(np.isnan(a.eps)) and np.all(np.isnan(a.identity))  # not defined here


def test_motor_pd_reaches_consensus_without_delay():
    res = fs.simulate(fs.paper_scenario(0.0).replace(controller=MotorPD()), t_end=40.0,
                      save_every=100)  # fmt: skip
    assert metrics.disagreement(res)[-1] < 1e-12
    # Table I's robots share K / Mgl = 38.75, so equal motor angles mean equal links.
    assert np.ptp(res.q2[-1]) < 1e-12


@pytest.mark.parametrize("delay", [0.0, 0.5])
def test_rigid_design_works_on_nearly_rigid_joints(delay):
    """Nuño et al.'s P+d, motor-measured, on joints 100 times stiffer: the robots agree
    to within the spring deflection of the gravity load (Mgl / K ~ 2.6e-4 rad) and move
    together. (Gravity is compensated at the motor angle, not the link's, so there is no
    exact equilibrium: the group drifts slowly, measured 1.5e-4 rad/s at 40 s.)"""
    sc = stiff(delay).replace(controller=RigidConsensus(kp=1.0, kd=0.5))
    res = fs.simulate(sc, t_end=40.0, dt=2e-4, save_every=500)
    d = metrics.disagreement(res)
    assert d[-1] < 5e-5 and d[-1] < 1e-3 * d[0]  # measured 2.6e-5 rad
    assert np.ptp(res.dq1[-1]) < 1e-5 and np.abs(res.dq1[-1]).max() < 1e-3


@pytest.mark.parametrize("factor", [1.0, 100.0])
def test_link_velocity_feedback_through_a_flexible_joint_diverges(factor):
    """Non-collocated: I J s^3 + K (I + J) s + K kd has no s^2 term (Routh)."""
    sc = stiff(0.0, factor).replace(controller=RigidConsensus(kp=0.3, kd=0.2, measure="link"))
    res = fs.simulate(sc, t_end=40.0, dt=1e-3 if factor == 1 else 2e-4, throw=False)
    assert res.status == "diverged"


def test_baseline_validation():
    with pytest.raises(ValueError, match="controller.kp must be > 0"):
        fs.paper_scenario(0.5).replace(controller=MotorPD(kp=0.0))
    with pytest.raises(ValueError, match="measure must be 'motor' or 'link'"):
        RigidConsensus(measure="both")


def test_a_baseline_written_against_the_custom_interface_equals_the_builtin():
    import runpy
    from pathlib import Path

    example = runpy.run_path(str(Path(__file__).parents[1] / "examples" / "custom_controller.py"))
    sc = fs.paper_scenario(0.5)
    mine = fs.simulate(sc.replace(controller=example["MyMotorPD"]()), t_end=2.0,
                       solver="rk4-reference")  # fmt: skip
    builtin = fs.simulate(sc.replace(controller=MotorPD()), t_end=2.0, solver="rk4-reference")
    assert np.array_equal(mine.q1, builtin.q1) and np.array_equal(mine.u, builtin.u)


class _Zero(CustomController):
    """Zero torque; its declared attributes and outputs are varied by the tests."""

    def torque(self, state, e, model, gains):
        return np.zeros_like(state["q1"]), None


def test_custom_controller_declarations_are_checked():
    sc = fs.paper_scenario(0.5)
    bad = type("BadPacket", (_Zero,), {"packet": "velocity"})
    with pytest.raises(ValueError, match='BadPacket.packet must be "link" or "motor"'):
        sc.replace(controller=bad())
    bad = type("BadStates", (_Zero,), {"n_states": -1})
    with pytest.raises(ValueError, match="BadStates.n_states must be an integer >= 0"):
        sc.replace(controller=bad())


@pytest.mark.parametrize(
    "output, error, message",
    [
        (lambda u: None, TypeError, r"Wrong.torque must return \(u, rates\), got NoneType"),
        (lambda u: (u[:, :0], None), ValueError, r"u must have shape \(agent, joint\) = \(3, 1\)"),
        (lambda u: (u, np.zeros((3, 2, 1))), ValueError, r"rates must have shape .* \(3, 1, 1\)"),
    ],
)
def test_custom_torque_output_is_checked(output, error, message):
    wrong = type(
        "Wrong",
        (_Zero,),
        {"n_states": 1, "torque": lambda self, s, e, m, g: output(np.zeros_like(s["q1"]))},
    )
    sc = fs.paper_scenario(0.5).replace(controller=wrong())
    with pytest.raises(error, match=message):
        fs.simulate(sc, t_end=0.1, solver="rk4-reference")
