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
  rest; the jet is the link jet at that state, higher entries from the nominal model;
* :class:`PastFunction` (Python only): the past state as a function of time, the jet
  at each past time the link jet at that state, higher entries from the nominal model
  (what a robot running the controller would have sent).

A past that differs from the initial state makes the solution jump at ``t = 0`` (in
a derivative): that breakpoint is where every delayed solution starts, and it is
landed on and propagated as always (:mod:`flexsync.solvers.grid`). The compiled
kernels read a constant past from one jet per robot and joint; a past function is
sampled before the run into history nodes on ``[-lookback, 0]`` (spaced by the RK4
step, or the output spacing ``dt`` for the adaptive solvers), with the jet's rates by
7-point finite differences, and read through the same cubic Hermite interpolation as
the run's own history (:func:`past_nodes`); the NumPy reference evaluates the
function itself. A held channel that has received no packet yet holds the jet at
``0``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from flexsync._validation import as_agent_joint_array

__all__ = ["PastState", "PastFunction", "READINGS", "check_history", "past_states", "past_nodes"]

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


@dataclass(frozen=True, eq=False)
class PastFunction:
    """The robots' state before ``t = 0`` as a function of time.

    Parameters
    ----------
    state : callable
        ``state(t)`` for a time ``t <= 0`` [s] returns ``(q1, dq1)`` or
        ``(q1, dq1, q2, dq2)`` [rad, rad/s]: numbers, ``(N,)`` or ``(N, n)`` arrays;
        ``q2`` defaults to ``q1`` and ``dq2`` to ``dq1`` (springs relaxed). A
        trajectory: smooth over the longest delay before 0, each rate the derivative of
        its angle (checked where it is sampled: a kink inside would not be landed on).
        Its value at ``t = 0`` is the left limit at the start: where it differs from
        the initial state the solution jumps at 0.
    """

    state: Callable

    def rows(self, t: float, shape: tuple[int, int]) -> np.ndarray:
        """``(q1, dq1, q2, dq2)`` at time ``t`` [s] as ``(N, 4, n)``, validated for
        ``shape = (N, n)``."""
        try:
            out = tuple(self.state(float(t)))
        except TypeError as exc:
            if not callable(self.state):
                raise TypeError(
                    f"PastFunction.state must be callable, got {type(self.state).__name__}"
                ) from exc
            raise
        if len(out) not in (2, 4):
            raise ValueError(
                f"PastFunction.state(t) must return (q1, dq1) or (q1, dq1, q2, dq2), got "
                f"{len(out)} values at t = {t:g} s"
            )
        q1, dq1, *motor = out
        q2, dq2 = motor or (q1, dq1)
        return PastState(q1, dq1, q2, dq2).rows(shape)


def check_history(history) -> str | PastState | PastFunction:
    """``history`` if it is one of :data:`READINGS`, a :class:`PastState` or a
    :class:`PastFunction`."""
    if isinstance(history, PastState | PastFunction) or history in READINGS:
        return history
    raise ValueError(
        f"history must be one of {READINGS}, a flexsync.PastState or a flexsync.PastFunction, "
        f"got {history!r}"
    )


def past_states(scenario) -> tuple[np.ndarray, bool]:
    """The past state ``(N, 4, n)`` (rows ``q1, dq1, q2, dq2``) of ``scenario``'s
    history (of a :class:`PastFunction`: at ``t = 0``), and whether only the angle is
    sent from it (``"rest"``: the jet's other entries are 0)."""
    history = scenario.history
    shape = (scenario.n_agents, scenario.n_joints)
    if isinstance(history, PastFunction):
        return history.rows(0.0, shape), False
    if isinstance(history, PastState):
        return history.rows(shape), False
    rest = np.zeros((scenario.n_agents, 4, scenario.n_joints))
    rest[:, 0], rest[:, 2] = scenario.q1_0, scenario.q2_0
    return rest, history == "rest"


#: Points of the finite-difference stencils of :func:`past_nodes` (order 6).
_STENCIL = 7


def _stencils(width: int) -> np.ndarray:
    """Weights ``W[r, j]`` of the first derivative at sample ``r`` of ``width`` unit-spaced
    samples, exact for polynomials of degree ``width - 1``."""
    x = np.arange(width, dtype=float)
    V = np.vander(x, width, increasing=True).T  # V[k, j] = x_j^k
    W = np.empty((width, width))
    for r in range(width):
        rhs = np.zeros(width)
        rhs[1:] = np.arange(1, width) * float(r) ** np.arange(width - 1)  # d/dx x^k at r
        W[r] = np.linalg.solve(V, rhs)
    return W


def past_nodes(past: Callable, lookback: float, spacing: float) -> tuple[np.ndarray, ...]:
    """The jets a past function sent, sampled on ``[-lookback, 0]``.

    ``past(t)`` is the jet ``(N, 4, n)`` sent at ``t <= 0``; the nodes are spaced by at
    most ``spacing`` [s] and end at 0. Returns ``(times, jets, rates)``: ``(M,)``,
    ``(M, N, 4, n)`` and the rates of the jets' last three entries ``(M, N, 3, n)``, by
    finite differences of order 6 (one-sided at the ends), whose error is far below
    that of the cubic Hermite interpolation between the nodes (order 4).
    """
    m = max(_STENCIL, int(np.ceil(lookback / spacing)) + 1)
    times = np.linspace(-max(lookback, spacing), 0.0, m)
    jets = np.stack([np.asarray(past(t), dtype=float) for t in times])
    h = times[1] - times[0]
    W = _stencils(_STENCIL)
    start = np.clip(np.arange(m) - _STENCIL // 2, 0, m - _STENCIL)
    rates = np.zeros(jets.shape)
    for j in range(_STENCIL):
        w = W[np.arange(m) - start, j] / h
        rates += w[:, None, None, None] * jets[start + j]
    # The interpolation takes the sent rate as the angle's derivative: they must agree.
    gap = np.abs(rates[:, :, 0] - jets[:, :, 1])
    if gap.max() > 1e-6 * (1.0 + np.abs(jets[:, :, 1]).max()):
        k, agent, joint = np.unravel_index(gap.argmax(), gap.shape)
        raise ValueError(
            f"history: the PastFunction's rate is not the derivative of its angle: at "
            f"t = {times[k]:.6g} s robot {agent + 1}, joint {joint + 1} sends rate "
            f"{jets[k, agent, 1, joint]:.6g}, its angle changes at {rates[k, agent, 0, joint]:.6g} "
            "(per s); give a smooth trajectory and its derivative"
        )
    return times, jets, rates[:, :, 1:]
