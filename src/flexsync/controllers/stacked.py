"""Proposition 1 in the paper's stacked form (3)-(8), for checking the per-agent law.

The whole network is one vector ``col(q1bar, q1bar', q2bar, q2bar', zeta, z)`` of
length ``6 N n``; the consensus error is ``e1 = (L kron I_n) q1bar`` and every model
matrix is block diagonal. The law is the paper's (8) with its two controller states
``zeta = int(lam1 e1 - Lam2 q2)`` and ``z = int(q2d)`` (filter ``p (p + Lam2)^-1``),
written with matrices rather than with the elementwise functions of
:mod:`flexsync.controllers.paper`, so that agreement of the two is a real check.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import block_diag

from flexsync.scenario import Scenario

__all__ = ["StackedProposition1"]


class StackedProposition1:
    """Right-hand side of the undelayed closed loop in stacked matrix form.

    Parameters
    ----------
    scenario : Scenario
        A scenario with Proposition 1's controller and no delays.
    """

    def __init__(self, scenario: Scenario):
        if scenario.controller.proposition != 1:
            raise ValueError("StackedProposition1 needs a Proposition 1 controller")
        self.scenario = scenario
        n_agents, n = scenario.n_agents, scenario.n_joints
        self.size = n_agents * n
        self.lap = np.kron(scenario.graph.laplacian(), np.eye(n))
        g = scenario.gains

        def stacked(values):
            return np.diag(values.reshape(-1))

        self.lam1 = g["lam1"].reshape(-1)
        self.lam2 = stacked(g["lam2"])
        self.kd1, self.kd2 = stacked(g["kd1"]), stacked(g["kd2"])
        self.c_hat = g["c_hat"].reshape(-1)
        self.plant, self.model = scenario.plant, scenario.nominal

    def initial_state(self) -> np.ndarray:
        """``col(q1bar, q1bar', q2bar, q2bar', zeta, z)`` at ``t = 0``."""
        sc = self.scenario
        zeros = np.zeros(self.size)
        return np.concatenate(
            [sc.q1_0.ravel(), sc.dq1_0.ravel(), sc.q2_0.ravel(), sc.dq2_0.ravel(), zeros, zeros]
        )

    def __call__(self, t: float, x: np.ndarray) -> np.ndarray:
        """``x'`` for :func:`scipy.integrate.solve_ivp`."""
        q1, v1, q2, v2, zeta, z = np.split(x, 6)
        shape = self.scenario.q1_0.shape
        m, p = self.model, self.plant
        D = block_diag(*m.inertia_matrix(q1.reshape(shape)))
        C = block_diag(*m.coriolis_matrix(q1.reshape(shape), v1.reshape(shape)))
        K = block_diag(*m.stiffness_matrix())
        J = np.diag(m.motor_inertia.ravel())
        Bn = np.diag(m.link_damping.ravel())
        B2n = np.diag(m.motor_damping.ravel())
        G = m.gravity_torque(q1.reshape(shape)).ravel()
        # Nominal link jet and the consensus-error jet e1 = (L kron I) q1.
        a1 = np.linalg.solve(D, -C @ v1 - G - Bn @ v1 - K @ (q1 - q2))
        _, dG, _ = m.gravity_jet(q1.reshape(shape), v1.reshape(shape), a1.reshape(shape))
        j1 = np.linalg.solve(D, -dG.ravel() - Bn @ a1 - K @ (v1 - v2))
        _, _, ddG = m.gravity_jet(q1.reshape(shape), v1.reshape(shape), a1.reshape(shape))
        e0, e1, e2, e3 = (self.lap @ y for y in (q1, v1, a1, j1))
        lam1 = self.lam1
        eps1 = v1 + lam1 * e0
        # (8): u_r and its exact derivatives (D and C constant for decoupled joints).
        ur = -D @ (lam1 * e1) - C @ (lam1 * e0) + G + Bn @ v1 - self.kd1 @ eps1
        dur = -D @ (lam1 * e2) + dG.ravel() + Bn @ a1 - self.kd1 @ (a1 + lam1 * e1)
        ddur = -D @ (lam1 * e3) + ddG.ravel() + Bn @ j1 - self.kd1 @ (j1 + lam1 * e2)
        Kinv = np.linalg.inv(K)
        lam2 = self.lam2
        dzeta = lam1 * e0 - lam2 @ q2
        q2d = Kinv @ ur - zeta + self.c_hat - lam2 @ z
        dq2d = Kinv @ dur - dzeta - lam2 @ q2d
        ddq2d = Kinv @ ddur - (lam1 * e1 - lam2 @ v2) - lam2 @ dq2d
        eps2 = (v2 - dq2d) + lam2 @ (q2 - q2d)
        u = ur - self.kd2 @ eps2 + J @ (ddq2d - lam2 @ (v2 - dq2d)) + B2n @ v2
        # True plant (3).
        Dp = block_diag(*p.inertia_matrix(q1.reshape(shape)))
        Cp = block_diag(*p.coriolis_matrix(q1.reshape(shape), v1.reshape(shape)))
        Kp = block_diag(*p.stiffness_matrix())
        Gp = p.gravity_torque(q1.reshape(shape)).ravel()
        acc1 = np.linalg.solve(Dp, -Cp @ v1 - Gp - p.link_damping.ravel() * v1 - Kp @ (q1 - q2))
        acc2 = (u - p.motor_damping.ravel() * v2 + Kp @ (q1 - q2)) / p.motor_inertia.ravel()
        return np.concatenate([v1, acc1, v2, acc2, dzeta, q2d])
