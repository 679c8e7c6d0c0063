"""A controller of your own: motor-side PD consensus written against the interface.

Run: python examples/custom_controller.py
It simulates the paper's network with this controller and with the built-in
flexsync.MotorPD, and prints how far apart they are (they are the same law).
"""

import numpy as np

import flexsync as fs
from flexsync._validation import as_agent_joint_array
from flexsync.controllers import CustomController


class MyMotorPD(CustomController):
    """u_i = G(q1_i) - kp sum_r a_ir (q2_i - q2_r(t - T_ir)) - kd q2_i'."""

    packet = "motor"  # each robot sends (q2, q2', 0, 0)

    def __init__(self, kp=1.0, kd=0.5):
        self.kp, self.kd = kp, kd

    def resolve(self, n_agents, n_joints):
        shape = (n_agents, n_joints)
        return {
            "kp": as_agent_joint_array(self.kp, "kp", shape=shape),
            "kd": as_agent_joint_array(self.kd, "kd", shape=shape),
        }

    def torque(self, state, e, model, gains):
        u = model.gravity_torque(state["q1"]) - gains["kp"] * e[0] - gains["kd"] * state["dq2"]
        return u, np.zeros((u.shape[0], 0, u.shape[1]))


if __name__ == "__main__":
    sc = fs.paper_scenario(0.5)
    mine = fs.simulate(sc.replace(controller=MyMotorPD()), t_end=5.0, solver="rk4-reference")
    builtin = fs.simulate(sc.replace(controller=fs.MotorPD()), t_end=5.0, solver="rk4-reference")
    print("max |q1 difference| =", np.abs(mine.q1 - builtin.q1).max())
