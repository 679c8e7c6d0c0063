"""Arms against an independent peer: the six-arm demo from jitcdde.

``benchmarks/peers/arm_reference_q1.csv`` holds ``q1`` of ``fs.arm_scenario(
model_error=0.2, lam1=1.5)`` every 0.5 s on [0, 12] s from
``benchmarks/peers/jitcdde_arms.py``: the arm dynamics derived there from the
Lagrangian (SymEngine), the control law written from the design note, integrated by
jitcdde at rtol = atol = 1e-10 (rewrite it with ``python benchmarks/arms_cases.py
--peer-reference``). Against flexsync's dp54 at 1e-11 the peer is 2.9e-11 rad off.
"""

from pathlib import Path

import numpy as np
import pytest

import flexsync as fs

REFERENCE = Path(__file__).parents[1] / "benchmarks" / "peers" / "arm_reference_q1.csv"


@pytest.fixture(scope="module")
def reference():
    data = np.loadtxt(REFERENCE, delimiter=",")
    return data[:, 0], data[:, 1:]


@pytest.fixture(scope="module")
def demo():
    return fs.arm_scenario(model_error=0.2, lam1=1.5)


def _error(res, reference) -> float:
    t, q1 = reference
    np.testing.assert_array_equal(res.t, t)
    return float(np.abs(res.q1.reshape(len(t), -1) - q1).max())


def test_initial_angles_are_the_references(demo, reference):
    # The file was written from this preset; a change of its draws needs a new file.
    np.testing.assert_array_equal(demo.q1_0.ravel(), reference[1][0])


def test_dp54_matches_the_jitcdde_peer(demo, reference):
    res = fs.simulate(demo, t_end=12.0, dt=0.5, solver="dp54", rtol=1e-10, atol=1e-10)
    assert _error(res, reference) < 1e-10  # measured 2.6e-11


def test_rk4_converges_to_the_jitcdde_peer_at_fourth_order(demo, reference):
    coarse = _error(fs.simulate(demo, t_end=12.0, dt=1e-3, save_every=500), reference)
    fine = _error(fs.simulate(demo, t_end=12.0, dt=5e-4, save_every=1000), reference)
    assert coarse < 1e-7  # measured 3.4e-8
    assert coarse / fine > 12  # measured 19.9 (2^4 = 16)
