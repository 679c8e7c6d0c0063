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
