"""Controllers of your own, compiled by flexsync: motor-side PD and the paper's law.

Run: python examples/custom_controller.py
Each law is plain Python over one agent and joint (see flexsync.controllers.custom);
flexsync compiles it into every solver. The script simulates the paper's network with
each user law and with its built-in twin (flexsync.MotorPD, flexsync.PaperController)
on the compiled RK4 and prints how far apart they are.
"""

import numpy as np

import flexsync as fs
from flexsync.controllers import CustomController
from flexsync.robots import link_acceleration, link_jerk


class MyMotorPD(CustomController):
    """u_i = G(q1_i) - kp sum_r a_ir (q2_i - q2_r(t - T_ir)) - kd q2_i'."""

    packet = "motor"  # each robot sends (q2, q2', 0, 0)
    gain_names = ("kp", "kd")

    def __init__(self, kp=1.0, kd=0.5):
        self.kp, self.kd = kp, kd

    @staticmethod
    def law(x, c, e, model, gains):
        u = model.gravity * np.sin(x.q1) - gains.kp * e[0] - gains.kd * x.dq2
        return u, ()


class MyPaperLaw(CustomController):
    """The paper's law (19) with its bounded state ``sigma``, written out.

    ``u_r = -(D lam1 + b1) e' + G(q1) + Bn q1' - Kd1 (q1' + lam1 e)``,
    ``q2d = u_r / K + c_hat - sigma`` with ``sigma' = lam1 e - lam2 (q2 - q2d)``, and
    ``u = u_r - Kd2 eps2 + J (q2d'' - lam2 (q2 - q2d)') - b2 (q2 - q2d)' + B2n q2'``
    with ``eps2 = (q2 - q2d)' + lam2 (q2 - q2d)``. The derivatives of ``u_r`` use the
    own link jet from the nominal model (``link_acceleration``, ``link_jerk``).
    """

    n_states = 1
    connectivity = "strong"
    gain_names = ("lam1", "lam2", "kd1", "kd2", "b1", "b2", "c_hat")

    def __init__(self, lam1=1.5, lam2=1.0, kd1=1.0, kd2=1.0, b1=0.5, b2=0.0, c_hat=0.0):
        self.lam1, self.lam2, self.kd1, self.kd2 = lam1, lam2, kd1, kd2
        self.b1, self.b2, self.c_hat = b1, b2, c_hat

    @staticmethod
    def law(x, c, e, model, g):
        (sigma,) = c
        D, Bn, Mgl, J, K, B2n = model
        a1 = link_acceleration(x.q1, x.dq1, x.q2, D, Bn, Mgl, K)
        j1 = link_jerk(x.q1, x.dq1, a1, x.dq2, D, Bn, Mgl, K)
        s, co = np.sin(x.q1), np.cos(x.q1)
        damp = D * g.lam1 + g.b1
        ur = -damp * e[1] + Mgl * s + Bn * x.dq1 - g.kd1 * (x.dq1 + g.lam1 * e[0])
        dur = -damp * e[2] + Mgl * co * x.dq1 + Bn * a1 - g.kd1 * (a1 + g.lam1 * e[1])
        ddur = (-damp * e[3] - Mgl * s * x.dq1 * x.dq1 + Mgl * co * a1 + Bn * j1
                - g.kd1 * (j1 + g.lam1 * e[2]))  # fmt: skip
        q2d = ur / K + g.c_hat - sigma
        dsigma = g.lam1 * e[0] - g.lam2 * (x.q2 - q2d)
        dq2d = dur / K - dsigma
        ddq2d = ddur / K - (g.lam1 * e[1] - g.lam2 * (x.dq2 - dq2d))
        qt, dqt = x.q2 - q2d, x.dq2 - dq2d
        eps2 = dqt + g.lam2 * qt
        u = ur - g.kd2 * eps2 + J * (ddq2d - g.lam2 * dqt) - g.b2 * dqt + B2n * x.dq2
        return u, (dsigma,)


if __name__ == "__main__":
    sc = fs.paper_scenario(0.5)  # Proposition 2, T = 0.5 s on every channel
    paper = sc.controller
    twins = [
        (MyMotorPD(), fs.MotorPD()),
        (MyPaperLaw(**{g: getattr(paper, g) for g in MyPaperLaw.gain_names}),
         paper),
    ]  # fmt: skip
    for mine, builtin in twins:
        a = fs.simulate(sc.replace(controller=mine), t_end=40.0)
        b = fs.simulate(sc.replace(controller=builtin), t_end=40.0)
        gap = np.abs(a.q1 - b.q1).max()
        print(f"{type(mine).__name__}: max |q1 - q1 of the built-in| = {gap:.2e} rad")
