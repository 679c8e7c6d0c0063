"""A certified rate confirmed by simulation: the nonlinear closed loop started on the
dominant mode, and the mode identified in its disagreement."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from flexsync.history import PastFunction
from flexsync.scenario import Scenario
from flexsync.stability.linearisation import Q1, Q2, SIG, V1, V2, linearisation
from flexsync.stability.report import StabilityReport, analyse_system
from flexsync.stability.roots import polish_roots

__all__ = ["Confirmation", "confirm_rate", "mode_start"]


@dataclasses.dataclass(frozen=True)
class Confirmation:
    """A certified rate and the rate a simulation shows.

    Attributes
    ----------
    delay : float
        Common delay of every channel [s].
    rate : float
        Certified rate of the disagreement [1/s] (:func:`~flexsync.stability.analyse`).
    fitted : float
        Decay rate of the slowest mode in the simulated disagreement [1/s]
        (``-Re`` of :attr:`fitted_root`).
    root : complex
        The dominant visible root [1/s] the run was started on.
    fitted_root : complex
        The slowest mode :func:`flexsync.metrics.decay_modes` finds in the simulated
        disagreement [1/s] (rate and frequency, whatever the phase of its
        oscillation).
    t_end : float
        Simulated time [s].
    """

    delay: float
    rate: float
    fitted: float
    root: complex
    t_end: float
    fitted_root: complex

    @property
    def mismatch(self) -> float:
        """``|fitted - rate| / rate``."""
        return abs(self.fitted - self.rate) / abs(self.rate)


def mode_start(scenario: Scenario, report: StabilityReport, amplitude: float = 1e-4):
    """``scenario`` started on its dominant visible mode: the history before 0 and the
    initial state are the equilibrium plus ``amplitude`` times the real part of
    ``exp(lam t) v`` (``v`` the root's eigenvector, scaled to a largest link entry of
    1 rad), and ``c_hat`` is shifted so that the controller's state is at its
    equilibrium at 0 (its entry of the mode is left out). Without gravity or with a
    small amplitude the run is then the mode's alone, so its disagreement decays at the
    root's rate, whatever the other roots."""
    lin = linearisation(scenario, report.q_c)
    system = lin.system().to_dense()
    lam = complex(report.dominant_root)
    root, vectors, _ = polish_roots(system, np.array([lam]), None)
    lam = complex(root[0])
    v = vectors[0].reshape(lin.shape)
    v = v / np.abs(v[:, Q1]).max()
    r = lin.state

    def state(t: float, rows=(Q1, V1, Q2, V2)):
        x = r[:, list(rows)] + amplitude * (np.exp(lam * t) * v[:, list(rows)]).real
        return tuple(x[:, k] for k in range(len(rows)))

    q1, dq1, q2, dq2 = state(0.0)
    controller = scenario.controller
    c_hat = np.asarray(scenario.gains["c_hat"]) - r[:, SIG]
    return scenario.replace(
        q1_0=q1, dq1_0=dq1, q2_0=q2, dq2_0=dq2, history=PastFunction(state),
        controller=dataclasses.replace(controller, c_hat=c_hat),
    )  # fmt: skip


def confirm_rate(
    scenario: Scenario,
    delay: float,
    *,
    amplitude: float = 1e-4,
    decades: float = 6.0,
    dt: float = 1e-3,
) -> Confirmation:
    """Simulate ``scenario`` with every channel on ``delay``, started on its dominant
    mode (:func:`mode_start`), for ``decades`` decades of decay at the certified rate;
    identify the slowest mode of the disagreement from 1e-2 of the start to 1e-2 of the
    end (the matrix pencil of :func:`flexsync.metrics.decay_modes`: a line through the
    log-disagreement over less than a period of the mode's oscillation would depend
    on its phase, 3 % off for the paper's network at small delays)."""
    from flexsync import metrics
    from flexsync.simulate import simulate

    scenario = scenario.replace(delays=float(delay))
    lin = linearisation(scenario)
    report = analyse_system(
        lin, lin.system(), degree=None, n_roots=None, zero_tol=1e-8, settle=0.02
    )
    if not report.rate > 0:
        raise ValueError(f"the loop does not converge at delay {delay} s (rate {report.rate})")
    started = mode_start(scenario, report, amplitude)
    t_end = decades * math.log(10.0) / report.rate + 2.0 * float(delay)
    run = simulate(started, t_end=t_end, dt=dt, save_every=max(1, round(0.01 / dt)))
    start = metrics.disagreement(run)[0]
    high, low = 1e-2 * start, start * 10.0 ** (-decades + 2)
    mode = complex(metrics.decay_modes(run, window=(low, high), after=float(delay))[0])
    return Confirmation(float(delay), report.rate, -mode.real, report.dominant_root, t_end, mode)
