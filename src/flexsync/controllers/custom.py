"""Write your own consensus controller: the interface, for the NumPy reference path.

Subclass :class:`CustomController` and implement :meth:`~CustomController.torque`.
The simulator gives the controller, for every agent and joint at once (arrays of
shape ``(N, n)``):

* the robot's own measured state ``q1, dq1, q2, dq2`` and its controller states
  (``(N, n_states, n)``, zero at ``t = 0``);
* ``e``: the weighted consensus error of the packets, ``e[k] = sum_r a_ir (own^(k) -
  received_r^(k))`` for the four entries of a packet (:attr:`packet`: ``"link"``
  sends the link jet ``(q1, q1', q1'', q1''')`` with the last two from the nominal
  model; ``"motor"`` sends ``(q2, q2', 0, 0)``); delays are applied by the channels,
  the controller never sees them;
* the nominal model (a :class:`~flexsync.robots.Robots`) and the gains from
  :meth:`resolve`.

It returns the motor torque ``u`` and the rates of its own states. Custom controllers
run on ``solver="rk4-reference"``; the compiled kernels know the built-in laws only.
``examples/custom_controller.py`` writes :class:`~flexsync.controllers.MotorPD`
against this interface and checks it against the built-in one.
"""

from __future__ import annotations

import numpy as np

__all__ = ["CustomController"]


class CustomController:
    """Base class of user-written controllers (see the module docstring)."""

    #: Controller states per joint.
    n_states = 0
    #: What the graph must satisfy: "strong", "spanning_tree" or "none".
    connectivity = "spanning_tree"
    #: What each robot transmits: "link" (its link jet) or "motor" (its motor angle).
    packet = "link"
    #: Not one of the paper's propositions.
    proposition = None

    def resolve(self, n_agents: int, n_joints: int) -> dict[str, np.ndarray]:
        """Gains as arrays of shape ``(N, n)``, validated; default: none."""
        return {}

    def torque(self, state: dict, e: tuple, model, gains: dict):
        """Motor torque and controller-state rates.

        Parameters
        ----------
        state : dict
            ``q1, dq1, q2, dq2`` (``(N, n)``, rad and rad/s) and ``controller``
            (``(N, n_states, n)``).
        e : tuple of 4 ndarray (N, n)
            Weighted consensus error of the packets and its first three derivatives.
        model : Robots
            The controller's nominal model.
        gains : dict
            What :meth:`resolve` returned.

        Returns
        -------
        u : ndarray (N, n)
            Motor torque [N m].
        rates : ndarray (N, n_states, n)
            Time derivatives of the controller states.
        """
        raise NotImplementedError
