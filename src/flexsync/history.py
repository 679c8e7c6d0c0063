"""What the robots did before ``t = 0``: the history a delayed closed loop starts from.

A receiver hears its sender's past until the sender's time ``t - T`` reaches 0, so a
delayed loop needs the jets the robots sent before they started. Three readings
(``Scenario(history=...)``, ``[initial.history]`` in files):

* ``"rest"`` (default): every robot rested at its initial angles and sent the jet
  ``(q1(0), 0, 0, 0)`` (its motor angle ``(q2(0), 0, 0, 0)`` under the motor-measured
  baselines);
* ``"model"``: the robots rested, but the jet's last two entries, which the sender
  computes from its nominal model, are those of the model at the resting state
  ``(q1(0), 0, q2(0), 0)``: the link acceleration and jerk the model predicts there
  (gravity and a stretched spring make them nonzero), the other reading of the
  paper's transmitted ``q_i1^(k)``;
* :class:`PastState`: a constant past state per robot and joint, not necessarily at
  rest; the jet is the link jet at that state, higher entries from the nominal model.

A past that differs from the initial state makes the solution jump at ``t = 0`` (in
a derivative): that breakpoint is where every delayed solution starts, and it is
landed on and propagated as always (:mod:`flexsync.solvers.grid`). Every history is
constant in time, so every solver takes it (the compiled kernels read one past jet
per robot and joint).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flexsync._validation import as_agent_joint_array

__all__ = ["PastState", "READINGS", "check_history", "past_states"]

#: The named readings of the past.
READINGS = ("rest", "model")


@dataclass(frozen=True, eq=False)
class PastState:
    """A constant state of every robot before ``t = 0`` [rad, rad/s]: numbers, ``(N,)``
    or ``(N, n)``; ``q2`` defaults to ``q1`` (springs relaxed)."""

    q1: np.ndarray
    dq1: np.ndarray = 0.0
    q2: np.ndarray | None = None
    dq2: np.ndarray = 0.0

    def rows(self, shape: tuple[int, int]) -> np.ndarray:
        """``(q1, dq1, q2, dq2)`` as ``(N, 4, n)``, validated for ``shape = (N, n)``."""
        q1 = as_agent_joint_array(self.q1, "history.q1", shape=shape)
        parts = [q1, self.dq1, q1 if self.q2 is None else self.q2, self.dq2]
        names = ("q1", "dq1", "q2", "dq2")
        return np.stack(
            [as_agent_joint_array(v, f"history.{k}", shape=shape) for k, v in
             zip(names, parts, strict=True)], axis=1,
        )  # fmt: skip


def check_history(history) -> str | PastState:
    """``history`` if it is one of :data:`READINGS` or a :class:`PastState`."""
    if isinstance(history, PastState) or history in READINGS:
        return history
    raise ValueError(f"history must be one of {READINGS} or a flexsync.PastState, got {history!r}")


def past_states(scenario) -> tuple[np.ndarray, bool]:
    """The past state ``(N, 4, n)`` (rows ``q1, dq1, q2, dq2``) of ``scenario``'s
    history, and whether only the angle is sent from it (``"rest"``: the jet's other
    entries are 0)."""
    history = scenario.history
    if isinstance(history, PastState):
        return history.rows((scenario.n_agents, scenario.n_joints)), False
    rest = np.zeros((scenario.n_agents, 4, scenario.n_joints))
    rest[:, 0], rest[:, 2] = scenario.q1_0, scenario.q2_0
    return rest, history == "rest"
