"""The metrics on a small result whose values are worked out by hand."""

import math

import numpy as np
import pytest

import flexsync as fs
from flexsync import metrics


def small_result() -> fs.Result:
    """Three output times, two robots, one joint."""
    T, N = 3, 2
    zeros = np.zeros((T, N, 1))
    q1 = np.array([[0.1, 0.5], [0.2, 0.4], [0.3, 0.3]])[:, :, None]
    q2 = np.array([[0.0, 0.7], [0.25, 0.4], [0.3, 0.1]])[:, :, None]
    u = np.array([[1.0, -2.0], [3.0, 0.0], [-1.0, 4.0]])[:, :, None]
    eps = np.zeros((T, N, 2, 1))
    eps[0] = [[[3.0], [0.0]], [[0.0], [4.0]]]  # |eps(0)| = 5
    eps[2] = [[[1.0], [2.0]], [[2.0], [4.0]]]  # |eps(2)| = 5
    identity = np.zeros((T, N, 2, 1))
    identity[1, 1, 0, 0] = -7e-9
    state = np.zeros((T, N, 1, 1))
    return fs.Result(t=[0.0, 1.0, 2.0], q1=q1, dq1=zeros, q2=q2, dq2=zeros, q2d=q2, u=u,
                     e1=zeros, eps=eps, controller_state=state, identity=identity)  # fmt: skip


def test_effort_deflection_errors_and_identity_by_hand():
    res = small_result()
    np.testing.assert_array_equal(metrics.peak_effort(res), [3.0, 4.0])
    np.testing.assert_allclose(
        metrics.rms_effort(res), [math.sqrt(11 / 3), math.sqrt(20 / 3)], rtol=1e-15
    )
    # robot 1: |0.1 - 0|, |0.2 - 0.25|, 0 -> 0.1; robot 2: 0.2, 0, 0.2 -> 0.2
    np.testing.assert_allclose(metrics.peak_deflection(res), [0.1, 0.2], rtol=1e-14)
    np.testing.assert_allclose(metrics.control_error_norm(res), [5.0, 0.0, 5.0], rtol=1e-15)
    np.testing.assert_array_equal(metrics.identity_residual(res), [0.0, 7e-9, 0.0])


def test_disagreement_consensus_and_settling_by_hand():
    res = small_result()
    np.testing.assert_allclose(metrics.disagreement(res), [0.4, 0.2, 0.0], atol=1e-15)
    np.testing.assert_allclose(metrics.consensus_value(res), [0.3], rtol=1e-15)
    # 2 % of the initial 0.4 rad is first held from t = 2 s on
    assert metrics.settling_time(res) == 2.0
    summary = metrics.summary(res)
    assert summary["peak_effort_Nm"] == [3.0, 4.0]
    assert summary["final_eps_norm"] == pytest.approx(5.0)


def link_result(t, q1) -> fs.Result:
    """A result with these link angles (T, N, 1), everything else at rest or zero."""
    T, N, _ = q1.shape
    zeros = np.zeros_like(q1)
    return fs.Result(t=t, q1=q1, dq1=zeros, q2=q1, dq2=zeros, q2d=q1, u=zeros, e1=zeros,
                     eps=np.zeros((T, N, 2, 1)), controller_state=np.zeros((T, N, 1, 1)),
                     identity=np.zeros((T, N, 2, 1)))  # fmt: skip


def test_consensus_drift_by_hand_and_on_the_rigid_baseline():
    """The slope of the mean link angle over the last tenth of the run: 0.02 rad/s for
    robots that agree while moving; the rigid-joint baseline on the paper's network
    drifts (measured 0.0146 rad/s at T = 0.5 s), the paper's design does not (2e-18)."""
    t = np.linspace(0.0, 10.0, 101)
    offsets = np.array([0.0, 1e-3])[None, :, None]
    moving = link_result(t, (0.3 + 0.02 * t)[:, None, None] + offsets)
    np.testing.assert_allclose(metrics.consensus_drift(moving), [0.02], rtol=1e-12)
    assert metrics.drifting(moving)
    assert not metrics.drifting(link_result(t, 0.3 + 0 * t[:, None, None] + offsets))
    sc = fs.paper_scenario(0.5)
    rigid = fs.simulate(sc.replace(controller=fs.RigidConsensus(kp=1.0, kd=0.5)), t_end=40.0,
                        save_every=10)  # fmt: skip
    assert metrics.consensus_drift(rigid)[0] == pytest.approx(0.0146, rel=0.02)
    assert metrics.drifting(rigid)
    assert not metrics.drifting(fs.simulate(sc, t_end=40.0, save_every=10))


def test_decay_modes_recover_the_exponents_of_a_sum_of_damped_modes():
    """Three robots whose disagreement is two close damped oscillations and a real decay
    (rates 0.3, 0.35 and 1.2 1/s): the matrix pencil gives each exponent to 1e-9
    (measured 2e-14), where a line through log(disagreement) gives a blend."""
    t = np.arange(600) * 0.05
    exponents = np.array([-0.3 + 2j, -0.35 + 0.5j, -1.2])
    rng = np.random.default_rng(0)
    weights = rng.standard_normal((3, 3)) + 1j * rng.standard_normal((3, 3))
    spread = (np.exp(np.outer(t, exponents)) @ weights).real * 1e-3
    res = link_result(t, 0.2 + (spread - spread.mean(axis=1, keepdims=True))[:, :, None])
    modes = metrics.decay_modes(res, after=0.0)
    want = np.array([-0.3 + 2j, -0.3 - 2j, -0.35 + 0.5j, -0.35 - 0.5j, -1.2])
    assert modes.size == want.size
    np.testing.assert_allclose(np.sort_complex(modes), np.sort_complex(want), atol=1e-9)
    assert abs(metrics.decay_rate(res, after=0.0) - 0.3) > 0.01  # the line blends them
    uneven = link_result(t**1.01, res.q1)
    with pytest.raises(ValueError, match="not evenly spaced"):
        metrics.decay_modes(uneven, after=0.0)
    with pytest.raises(ValueError, match="10 needed"):
        metrics.decay_modes(res, window=(1e-20, 1e-19))
