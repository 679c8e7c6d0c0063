"""The front door: ``simulate(scenario, t_end=..., dt=...) -> Result``."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from flexsync import armloop
from flexsync._validation import positive_float
from flexsync.closedloop import (
    PLANT_ROWS,
    SIGNALS,
    ClosedLoop,
    derivatives,
    transmitted,
    transmitted_rate,
)
from flexsync.controllers.custom import CustomController
from flexsync.history import past_nodes
from flexsync.result import RECORDABLE, Result, SimulationError, check_record, empty_record
from flexsync.scenario import Scenario
from flexsync.solvers import reference
from flexsync.solvers.grid import (
    TimeGrid,
    capped_breakpoints,
    channel_breaks,
    check_output_times,
    make_grid,
)

__all__ = ["simulate", "solver_problem", "SOLVERS"]

#: The adaptive solvers with error control (compiled, :mod:`flexsync.solvers.adaptive`,
#: whose ``METHODS`` has the same names; that module is imported only when one runs):
#: the explicit pairs Bogacki-Shampine 3(2) and Dormand-Prince 5(4), and the
#: Rosenbrock-W method ROS34PW2.
ADAPTIVE = ("bs32", "dp54", "ros34pw2")
#: Fixed-step classical RK4, compiled kernel (default) and the NumPy reference, then the
#: adaptive solvers.
SOLVERS = ("rk4", "rk4-reference") + ADAPTIVE
_ROW_NAMES = ("q1", "dq1", "q2", "dq2")
#: The largest ``blowup`` (rad, rad/s): beyond it a diverging run could overflow to
#: infinity between two checks and still end, so "success" would not mean "bounded".
MAX_BLOWUP = 1e15


def simulate(
    scenario: Scenario,
    *,
    t_end: float,
    dt: float = 1e-3,
    save_every: int = 1,
    times=None,
    solver: str = "rk4",
    discontinuity_order: int | None = None,
    blowup: float = 1e6,
    throw: bool = True,
    rtol: float = 1e-6,
    atol: float = 1e-6,
    record=None,
    spill=None,
) -> Result:
    """Simulate the delayed closed loop of ``scenario`` from ``t = 0`` to ``t_end``.

    Parameters
    ----------
    scenario : Scenario
        What to simulate.
    t_end : float
        Final time [s].
    dt : float
        RK4 step [s]; at most the smallest nonzero delay. Steps are split to land on
        the sums of up to ``discontinuity_order`` delays, where the solution is not
        smooth. For the adaptive solvers, the output spacing (the times RK4 records) and
        the largest spacing of the samples of a :class:`~flexsync.history.PastFunction`.
    save_every : int
        Record every ``save_every``-th step (output decimation).
    times : array_like, optional
        Output times [s] instead: increasing, within ``[0, t_end]``. RK4 lands a step
        on each; the adaptive solvers fill them from their dense output. With
        ``times``, ``save_every`` must be 1 (and ``dt`` is only RK4's step).
    solver : {"rk4", "rk4-reference", "bs32", "dp54", "ros34pw2"}
        The compiled RK4 kernel, the plain NumPy reference (slow, for checking), or an
        adaptive method (:mod:`flexsync.solvers.adaptive`) that chooses its steps for
        ``rtol``/``atol``: the explicit pairs ``"bs32"`` and ``"dp54"``, or the
        linearly implicit ``"ros34pw2"`` (:mod:`flexsync.solvers.rosenbrock`), whose
        step is not held at the stability bound of a stiff joint. Every solver runs
        every channel of :mod:`flexsync.channels` (the two RK4 solvers agree to
        rounding; the adaptive ones land on the same breakpoints). Arm scenarios (a
        :class:`~flexsync.arms.PlanarArms` plant, :mod:`flexsync.armloop`) run on both
        RK4 solvers (compiled: constant delays), custom controllers on
        ``"rk4-reference"`` only (:func:`solver_problem` says what runs where).
    discontinuity_order : int, optional
        How many delays a landed breakpoint may sum; default 3 for RK4 (keeps its
        fourth order), lowered (to 2, then 1: the delays themselves) while many
        distinct delays would give more breakpoints than steps; the method's order
        for the adaptive solvers, lowered where they would give more than 1,000
        breakpoints and 4 per smallest delay
        (:func:`default_discontinuity_order`; ``Result.stats["discontinuity_order"]``
        says which).
    blowup : float
        A state entry (angle, velocity, controller state) beyond this magnitude stops
        the run as diverged; at most :data:`MAX_BLOWUP`, and above the initial state.
    throw : bool
        Raise :class:`~flexsync.result.SimulationError` on divergence (default);
        with ``False`` return the partial result with ``status="diverged"``.
    rtol, atol : float
        Relative and absolute tolerances of the adaptive solvers (ignored by RK4).
    record : sequence of str, optional
        The variables to record (:data:`flexsync.result.RECORDABLE`; ``q1`` always),
        e.g. ``("q1", "u")``; default all. The others are ``None`` in the result, and
        the measures that need them say so. Memory falls with each variable left out;
        the adaptive solvers record states without an extra evaluation when no signal
        (``q2d``, ``u``, ``e1``, ``eps``, ``identity``) is recorded.
    spill : path, optional
        An existing folder for the records of a run larger than memory (compiled
        solvers): they are memory-mapped files there (``*.npy``) that the operating
        system writes to disk as the run goes, and the result's arrays are views of
        them (keep the folder while the result is used; remove it after).

    Returns
    -------
    Result
    """
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be a Scenario, got {type(scenario).__name__}")
    blowup = positive_float(blowup, "blowup")
    if blowup > MAX_BLOWUP:
        raise ValueError(
            f"blowup must be <= {MAX_BLOWUP:g} (no robot's state is larger; beyond it a "
            f"diverging run can overflow and still end), got {blowup:g}"
        )
    for name in ("q1_0", "q2_0", "dq1_0", "dq2_0"):
        value = getattr(scenario, name)
        if value is not None and not np.abs(value).max() <= blowup:
            raise ValueError(
                f"scenario.{name}: {np.abs(value).max():g} lies beyond blowup = {blowup:g}, "
                "where a run stops as diverged"
            )
    problem = solver_problem(scenario, solver)
    if problem is not None:
        raise ValueError(problem)
    record = check_record(record)
    spill = _spill_folder(spill, solver)
    if solver in ADAPTIVE:
        result = _simulate_adaptive(
            scenario, solver, t_end, dt, save_every, times, discontinuity_order, blowup,
            rtol, atol, record, spill,
        )  # fmt: skip
    else:
        result = _simulate_fixed(
            scenario, solver, t_end, dt, save_every, times, discontinuity_order, blowup,
            record, spill,
        )  # fmt: skip
    result.settings.update(
        t_end=float(t_end), dt=float(dt), save_every=int(save_every),
        times=None if times is None else [float(t) for t in np.asarray(times).ravel()],
        solver=solver, discontinuity_order=int(result.stats["discontinuity_order"]),
        blowup=blowup, rtol=float(rtol), atol=float(atol),
    )  # fmt: skip
    if throw and not result.ok:
        raise SimulationError(result.message, result)
    return result


def _simulate_fixed(
    scenario, solver, t_end, dt, save_every, times, discontinuity_order, blowup, record, spill
) -> Result:
    """:func:`simulate` with RK4, compiled or the reference."""
    order = (
        default_discontinuity_order(
            solver,
            scenario.delays,
            positive_float(t_end, "t_end"),
            positive_float(dt, "dt"),
            scenario.channels,
        )  # fmt: skip
        if discontinuity_order is None
        else discontinuity_order
    )
    grid = _grid(scenario, t_end, dt, order, save_every, solver, times)
    cl = _closed_loop(scenario)
    rows, cols = record_plan(record, cl.x0.shape[1])
    start = time.perf_counter()
    if solver == "rk4":
        from flexsync.solvers import rk4

        traj = rk4.integrate(cl, grid, blowup=blowup, rows=rows, cols=cols, spill=spill)
    elif isinstance(cl, armloop.ArmLoop):
        traj = _integrate_reference(
            cl, grid, blowup, armloop.arm_derivatives, armloop.arm_transmitted,
            armloop.arm_transmitted_rate,
        )  # fmt: skip
    else:
        traj = _integrate_reference(cl, grid, blowup)
    if solver == "rk4-reference":  # it records everything: keep what was asked for
        traj = (traj[0], traj[1][:, :, rows], {SIGNALS[c]: traj[2][SIGNALS[c]] for c in cols},
                *traj[3:])  # fmt: skip
    wall = time.perf_counter() - start
    result = _to_result(scenario, cl, grid, traj, solver, wall, record, rows, spill)
    result.stats["discontinuity_order"] = order
    return result


def _closed_loop(scenario: Scenario) -> ClosedLoop | armloop.ArmLoop:
    """The flat closed loop of ``scenario``: of arms or of one-joint robots."""
    if armloop.is_arm_scenario(scenario):
        return armloop.ArmLoop.from_scenario(scenario)
    return ClosedLoop.from_scenario(scenario)


def default_discontinuity_order(solver: str, delays, t_end: float, dt: float, channels=None) -> int:
    """How many delays a landed breakpoint may sum by default, for ``delays`` [s] (and
    the time-varying ``channels`` where given, one per channel or ``None``) over
    ``[0, t_end]``: for RK4 3 (keeps its fourth order), lowered (to 2, then 1) while
    there would be more breakpoints than steps of ``dt``; for the adaptive solvers the
    method's order, lowered where there would be too many breakpoints
    (:func:`flexsync.solvers.adaptive.default_order`). Many distinct delays have many
    sums: 73 delays over 40 s have 2,774 sums of up to two, 70,226 of up to three."""
    if solver in ADAPTIVE:
        from flexsync.solvers import adaptive

        return adaptive.default_order(adaptive.METHODS[solver], delays, t_end, channels)
    plain, varying, _, starts = channel_breaks(delays, channels, t_end)
    return capped_breakpoints(plain, t_end, 3, t_end / dt, channels=varying, starts=starts)[1]


def solver_problem(scenario: Scenario, solver: str) -> str | None:
    """Why ``solver`` cannot simulate ``scenario``, or ``None`` if it can.

    The one place that says which solver runs what (:func:`simulate` raises it as a
    ``ValueError``; scenario files report it on ``simulation.solver``):

    * ``"rk4-reference"`` runs every scenario;
    * ``"rk4"`` (compiled) runs the one-joint model with the built-in laws and a
      user's compiled law (:attr:`CustomController.law`), over constant delays and
      the channels of :mod:`flexsync.channels` (sine, switching, jitter, random walk,
      sampled with loss), mixed freely;
    * ``"bs32"``, ``"dp54"`` and ``"ros34pw2"`` (compiled) run what ``"rk4"`` runs,
      every channel kind included;
    * arms (:class:`~flexsync.arms.PlanarArms`) under the paper's law and the
      baselines (:class:`~flexsync.armloop.ArmLoop` refuses other controllers) run on
      every solver, the compiled ones through the arms' parts
      (:mod:`flexsync.solvers.armkernel`), with the channels they run and any
      history;
    * a :class:`CustomController` that writes ``torque`` (NumPy) runs on
      ``"rk4-reference"`` only.
    """
    if solver not in SOLVERS:
        return f"solver must be one of {SOLVERS}, got {solver!r}"
    if solver == "rk4-reference":
        return None
    if armloop.is_arm_scenario(scenario):
        return _channel_problem(scenario, solver)
    ctrl = scenario.controller
    if isinstance(ctrl, CustomController) and ctrl.law is None:
        return (
            f"{type(ctrl).__name__} writes torque (NumPy), which runs on "
            f"solver='rk4-reference' only; write its law to compile it (got solver={solver!r})"
        )
    return _channel_problem(scenario, solver)


def _channel_problem(scenario: Scenario, solver: str) -> str | None:
    """Why the compiled ``solver`` cannot run ``scenario``'s channels, or ``None``."""
    channels = [c for c in scenario.channels or () if c is not None]
    if channels:
        from flexsync.solvers.flat import CHANNEL_TYPES

        unknown = sorted({type(c).__name__ for c in channels if not isinstance(c, CHANNEL_TYPES)})
        if unknown:
            known = ", ".join(t.__name__ for t in CHANNEL_TYPES)
            return (
                f"channels of type {', '.join(unknown)} run on solver='rk4-reference' only "
                f"(the compiled solvers know {known}), got solver={solver!r}"
            )
    return None


def _simulate_adaptive(
    scenario, solver, t_end, dt, save_every, times, discontinuity_order, blowup, rtol, atol,
    record, spill,
) -> Result:  # fmt: skip
    """:func:`simulate` with an adaptive solver."""
    from flexsync.solvers import adaptive

    if times is None:
        times = adaptive.output_times(t_end, dt, save_every)
    else:
        times = check_output_times(times, positive_float(t_end, "t_end"), save_every)
    rtol, atol = adaptive.check_tolerances(rtol, atol)
    _channel_delays(scenario, float(t_end))
    cl = _closed_loop(scenario)
    rows, cols = record_plan(record, cl.x0.shape[1])
    start = time.perf_counter()
    traj, info = adaptive.integrate(
        cl, adaptive.METHODS[solver], t_end=float(t_end), times=times, rtol=rtol,
        atol=atol, discontinuity_order=discontinuity_order, blowup=blowup, rows=rows,
        cols=cols, spill=spill, past_spacing=positive_float(dt, "dt"),
    )  # fmt: skip
    wall = time.perf_counter() - start
    grid = TimeGrid(times=times, jump=np.zeros(times.shape, bool), record=np.arange(times.size),
                    dt=float(times[1] - times[0]) if times.size > 1 else float(t_end))  # fmt: skip
    result = _to_result(scenario, cl, grid, traj, solver, wall, record, rows, spill)
    result.stats.update(
        n_steps=info["n_steps"], n_rejected=info["n_rejected"], rtol=rtol, atol=atol,
        t_end=float(t_end), discontinuity_order=info["discontinuity_order"],
    )  # fmt: skip
    if traj[3] != "success" and info["message"] != "diverged":
        where = _component(info["worst"], cl)
        message = f"{result.message} ({info['message']}; the error estimate is largest at {where})"
        object.__setattr__(result, "message", message)
    return result


def _grid(scenario: Scenario, t_end, dt, order, save_every, solver, times=None) -> TimeGrid:
    """The RK4 step grid: the breakpoints of the constant delays and of the other
    channels (where what they deliver jumps, or its rate, and where those points and
    the start arrive through every channel's sender-time map, up to ``order``);
    ``times`` are landed on and recorded."""
    t_end = float(t_end)
    for k, ch, least in _channel_delays(scenario, t_end):
        if least < dt and not (ch.held and least == 0):
            # a held packet without transport delay is exact at any dt; one that
            # arrives less than a step after it was sent is not (its jet is not stored)
            raise ValueError(
                f"dt must be <= the smallest delay of channels[{k}] ({least:g} s)"
                + (" or the transport delay 0" if ch.held else "")
                + f", got {dt:g} s"
            )
    plain, varying, jumps, starts = channel_breaks(scenario.delays, scenario.channels, t_end)
    return make_grid(
        t_end, dt, plain, order=order, save_every=save_every, jumps=jumps, outputs=times,
        channels=varying, starts=starts,
    )  # fmt: skip


def _channel_delays(scenario: Scenario, t_end: float):
    """``(index, channel, least delay [s])`` of each channel object of ``scenario``;
    refuses a streaming channel whose delay reaches 0 by ``t_end``."""
    out = []
    for k, ch in enumerate(scenario.channels or ()):
        if ch is None:
            continue
        least = ch.min_delay(t_end)
        if least == 0 and not ch.held:
            raise ValueError(
                f"channels[{k}] has a zero delay (at some t <= t_end); a delayed channel "
                "needs a positive delay; for an instantaneous link leave the channel None "
                "and give it the plain delay 0 (delays=...)"
            )
        out.append((k, ch, least))
    return out


def _integrate_reference(
    cl: ClosedLoop,
    grid: TimeGrid,
    blowup: float,
    derivatives=derivatives,
    transmitted=transmitted,
    transmitted_rate=transmitted_rate,
):
    shape = cl.x0.shape
    joints = shape[2]
    jet = PLANT_ROWS * joints
    comps = cl.senders[:, None] * jet + np.arange(jet)
    lags = reference.Lags(delays=cl.delays, components=comps, channels=cl.channels)
    past = cl.past_jet.reshape(-1)
    if cl.past is not None:  # the check the compiled solvers make on its samples
        t_end = float(grid.times[-1])
        reach = [c.max_delay(t_end) for c in cl.channels or () if c is not None and not c.held]
        past_nodes(cl.past, max([*cl.delays, *reach], default=0.0), grid.dt)

    def history(s, components):
        """The past jets' entries ``components`` at sender times ``s`` < 0 (a held
        channel's ``-inf``, before its first packet: the jet at 0)."""
        if cl.past is None:
            return past[components]
        out = np.empty(components.shape)
        for when in np.unique(s):
            at = s == when
            jet = cl.past(when) if np.isfinite(when) else cl.past_jet
            out[at] = jet.reshape(-1)[components[at]]
        return out

    def f(t, x, z):
        dx, signals = derivatives(cl, x.reshape(shape), z.reshape(-1, PLANT_ROWS, joints))
        return dx.reshape(-1), signals

    traj = reference.integrate(
        f,
        cl.x0.reshape(-1),
        grid,
        lags,
        history,
        transmit=lambda x: transmitted(cl, x.reshape(shape)).reshape(-1),
        transmit_rate=lambda x, dx: transmitted_rate(
            cl, x.reshape(shape), dx.reshape(shape)
        ).reshape(-1),
        blowup=blowup,
    )
    states = traj.states.reshape((-1,) + shape)
    return (
        traj.times,
        states,
        traj.signals,
        traj.status,
        traj.failed_time,
        traj.failed_index,
        (traj.n_rhs),
    )


def _component(index: int, cl) -> str:
    """``"robot i, joint j, dq2"`` (counted from 1, as the paper and the figures count
    them): an entry of the flat ``(N, rows, n)`` state."""
    _, rows, joints = cl.x0.shape
    agent, rest = divmod(index, rows * joints)
    row, joint = divmod(rest, joints)
    what = _ROW_NAMES[row] if row < PLANT_ROWS else "controller state"
    return f"robot {agent + 1}, joint {joint + 1}, {what}"


#: The closed loop's signals (:data:`flexsync.closedloop.SIGNALS`) each recorded
#: variable is made of; the states are rows of the closed loop's state.
_SIGNALS_OF = {
    "q2d": ("q2d",),
    "u": ("u",),
    "e1": ("e1",),
    "eps": ("eps1", "eps2"),
    "identity": ("identity_link", "identity_motor", "ur"),
}


def record_plan(record: tuple[str, ...], n_rows: int) -> tuple[np.ndarray, np.ndarray]:
    """The state rows and signal columns (indices into :data:`SIGNALS`) that the kernels
    record for the variables ``record`` of a closed loop of ``n_rows`` state rows
    (``q1, q1', q2, q2'``, the controller's states, ``s1, s2``)."""
    rows = [k for k, v in enumerate(_ROW_NAMES) if v in record]
    if "controller_state" in record:
        rows += list(range(PLANT_ROWS, n_rows - 2))
    names = {name for v in record for name in _SIGNALS_OF.get(v, ())}
    cols = [c for c, name in enumerate(SIGNALS) if name in names]
    return np.array(rows, dtype=np.int64), np.array(cols, dtype=np.int64)


def _spill_folder(spill, solver: str):
    """``spill`` as an existing folder, or ``None``."""
    if spill is None:
        return None
    if solver == "rk4-reference":
        raise ValueError("spill: the reference solver keeps its records in memory; use a "
                         "compiled solver (rk4, bs32, dp54, ros34pw2)")  # fmt: skip
    folder = Path(spill)
    if not folder.is_dir():
        raise ValueError(f"spill must be an existing folder, got {str(spill)!r}")
    return folder


def _to_result(
    scenario, cl, grid, traj, solver, wall, record=RECORDABLE, rows=None, spill=None
) -> Result:
    """The :class:`Result` of a solver's trajectory that recorded the variables
    ``record``: the state ``rows`` (default all) and their signals; the arrays it
    makes (``eps``, ``identity``) go where the records are (``spill``)."""
    times, states, signals, status, failed_time, failed_index, n_rhs = traj
    rows = range(cl.x0.shape[1]) if rows is None else rows
    row = {int(r): states[:, :, j] for j, r in enumerate(rows)}
    identity = eps = None
    if "eps" in record:
        link = signals["eps1"]
        eps = empty_record(link.shape[:2] + (2,) + link.shape[2:], spill, "eps")
        eps[:, :, 0] = link
        eps[:, :, 1] = signals["eps2"]
    if "identity" in record:
        K = cl.model[4]
        c_link = -(K * (cl.x0[:, 0] - cl.x0[:, 2]) + signals["ur"][0])
        ur = signals["ur"]
        identity = empty_record(ur.shape[:2] + (2,) + ur.shape[2:], spill, "identity")
        np.subtract(signals["identity_link"], c_link, out=identity[:, :, 0])
        np.add(signals["identity_motor"], c_link, out=identity[:, :, 1])
    message = "completed"
    n_steps = grid.n_steps
    if status != "success":  # the steps taken up to the failure
        n_steps = int(np.searchsorted(grid.times, failed_time, side="left"))
    if status != "success" and failed_index is None:  # the solver gave up, no state blew up
        message = f"simulation stopped at t = {failed_time:.6g} s, before t_end"
    elif status != "success":
        step = (  # an adaptive solver's step is not the user's to blame
            "dt too large for the stiffest joint (its spring mode sqrt(K (1/I + 1/J)) is up "
            f"to {scenario.plant.spring_rate().max():.3g} rad/s; RK4 needs dt times it below "
            "2.8), "
            if solver not in ADAPTIVE
            else ""
        )
        message = (
            f"simulation diverged at t = {failed_time:.6g} s: {_component(failed_index, cl)} "
            f"left the bound |x| <= blowup. Likely causes: {step}gains outside the "
            "proposition's conditions, or a delay the loop cannot tolerate with this nominal "
            "model."
        )
    # Copies in memory, so that the rest of the signals' record is freed; views of
    # records on disk.
    kept = {
        name: signals[name] if spill is not None else signals[name].copy()
        for name in ("q2d", "u", "e1")
        if name in record
    }
    return Result(
        t=times,
        q1=row[0],
        dq1=row.get(1),
        q2=row.get(2),
        dq2=row.get(3),
        **kept,
        eps=eps,
        controller_state=(  # the last rows recorded
            states[:, :, len(rows) - (cl.x0.shape[1] - PLANT_ROWS - 2) :]
            if "controller_state" in record
            else None
        ),
        identity=identity,
        scenario=scenario,
        status=status,
        message=message,
        stats=dict(
            solver=solver,
            n_steps=n_steps,
            n_rhs=int(n_rhs),
            wall_s=wall,
            dt=grid.dt,
            t_end=float(grid.times[-1]),
        ),
        copy=False,  # the states' record is this result's alone
    )
