"""Write your own consensus controller, compiled by flexsync on every solver.

Subclass :class:`CustomController` and write the control law as a static method
:meth:`~CustomController.law`: plain Python over scalars, elementwise for one agent and
joint, with NumPy's ufuncs (``np.sin``, ``np.tanh``, ...) and arithmetic only. flexsync
compiles it with numba into the stage function of every compiled solver (``rk4``,
``bs32``, ``dp54``, ``ros34pw2``, serial and parallel, every channel kind), and the
NumPy reference and the stability analysis call the same function over arrays (real,
or complex for the complex-step linearisation). The law reads (namedtuples, fields as
named here):

* ``x``: the robot's own measured state ``x.q1, x.dq1, x.q2, x.dq2`` [rad, rad/s];
* ``c``: its controller states, a tuple of :attr:`~CustomController.n_states` (zero at
  ``t = 0``; at most :data:`MAX_STATES`);
* ``e``: the weighted consensus error of the packets and its derivatives,
  ``e[k] = sum_r a_ir (own^(k) - received_r^(k))`` for the four entries of a packet
  (:attr:`~CustomController.packet`: ``"link"`` sends the link jet ``(q1, q1', q1'',
  q1''')`` with the last two from the nominal model; ``"motor"`` sends ``(q2, q2', 0,
  0)``); the channels apply the delays, the law never sees them;
* ``model``: the nominal model of that joint, with the fields of
  :class:`~flexsync.robots.Robots` (``model.inertia``, ``model.gravity``, ...);
* ``gains``: the gains named in :attr:`~CustomController.gain_names` (at most
  :data:`MAX_GAINS`), read from the instance's attributes of those names (a scalar,
  per agent, per joint or per agent and joint) by the default :meth:`resolve`.

It returns the motor torque ``u`` [N m] and the tuple of the controller states' rates.
Because the law is a module-level function of plain values, it travels to Dask workers
(pickled by reference, or by value for a class defined in ``__main__``), and its
compiled drivers are cached on disk under a hash of its code and its module's source.

A law that needs more states or gains, or code numba cannot compile, overrides
:meth:`~CustomController.torque` instead (arrays of every agent at once); it then runs
on ``solver="rk4-reference"`` only. ``examples/custom_controller.py`` writes
:class:`~flexsync.controllers.MotorPD` and the paper's law against this interface.
"""

from __future__ import annotations

import hashlib
import inspect
import marshal
from collections import namedtuple
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numba.extending import register_jitable

from flexsync._validation import as_agent_joint_array
from flexsync.robots import PARAMETERS, link_acceleration, motor_acceleration

__all__ = ["CustomController", "State", "Model", "MAX_STATES", "MAX_GAINS"]

#: Controller states per joint a compiled law may keep (the kernels' state rows).
MAX_STATES = 2
#: Gains per joint a compiled law may read (the kernels' gain slots).
MAX_GAINS = 7

#: The robot's own state as the law reads it.
State = namedtuple("State", ("q1", "dq1", "q2", "dq2"))
#: The nominal model of one joint, fields as :class:`~flexsync.robots.Robots`.
Model = namedtuple("Model", PARAMETERS)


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
    #: The gains :meth:`law` reads, in order; each is an attribute of the instance.
    gain_names: tuple[str, ...] = ()
    #: The elementwise law ``law(x, c, e, model, gains) -> (u, rates)`` (a static
    #: method), or ``None`` for a controller that overrides :meth:`torque`.
    law = None
    #: Whether the law is analytic in its arguments (arithmetic and ufuncs such as
    #: ``np.sin``), so that the stability analysis may differentiate it by a complex
    #: step (exact to rounding). ``False`` (a law with ``abs``, ``min``, ``max`` or
    #: comparisons): central differences, about 1e-10 relative.
    complex_step = True

    def resolve(self, n_agents: int, n_joints: int) -> dict[str, np.ndarray]:
        """Gains as arrays of shape ``(N, n)``, validated: the attributes named in
        :attr:`gain_names` (finite; scalar, per agent, per joint or per agent-joint)."""
        shape = (n_agents, n_joints)
        name = type(self).__name__
        return {
            g: as_agent_joint_array(getattr(self, g), f"{name}.{g}", shape=shape)
            for g in self.gain_names
        }

    def torque(self, state: dict, e: tuple, model, gains: dict):
        """Motor torque and controller-state rates of every agent at once: the NumPy
        alternative to :attr:`law`, for a law flexsync cannot compile (any number of
        states; ``solver="rk4-reference"`` only).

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
        raise NotImplementedError(
            f"{type(self).__name__} defines neither law (compiled) nor torque (NumPy)"
        )


def check_law(ctrl: CustomController, gains: dict) -> None:
    """What a compiled law declares, and one call of it with plain floats (the
    gains of the first agent and joint, the robot at rest at 0.1 rad)."""
    name = type(ctrl).__name__
    law = inspect.getattr_static(type(ctrl), "law")
    if not isinstance(law, staticmethod) or not callable(law.__func__):
        raise TypeError(
            f"{name}.law must be a static method law(x, c, e, model, gains) -> (u, rates), "
            f"got {type(law).__name__}"
        )
    if law.__func__.__closure__:
        raise TypeError(
            f"{name}.law closes over {', '.join(law.__func__.__code__.co_freevars)}: a "
            "compiled law reads plain values only (make them gains, or module-level "
            "constants, which are compiled in)"
        )
    if ctrl.n_states > MAX_STATES:
        raise ValueError(
            f"{name}.n_states = {ctrl.n_states}: a compiled law keeps at most {MAX_STATES} "
            "states per joint; override torque instead (NumPy reference only)"
        )
    names = ctrl.gain_names
    if not isinstance(names, tuple) or not all(isinstance(g, str) and g.isidentifier()
                                               for g in names):  # fmt: skip
        raise TypeError(f"{name}.gain_names must be a tuple of identifiers, got {names!r}")
    if len(names) > MAX_GAINS:
        raise ValueError(
            f"{name}.gain_names has {len(names)} gains; a compiled law reads at most "
            f"{MAX_GAINS} per joint"
        )
    out = ctrl.law(*_trial(ctrl, {g: float(np.asarray(gains[g]).flat[0]) for g in names}))
    if not isinstance(out, tuple) or len(out) != 2 or not isinstance(out[1], tuple):
        raise TypeError(
            f"{name}.law must return (u, rates) with rates a tuple of {ctrl.n_states} "
            f"(one per state), got {out!r}"
        )
    if len(out[1]) != ctrl.n_states:
        raise ValueError(
            f"{name}.law returned {len(out[1])} state rates, n_states = {ctrl.n_states}"
        )
    values = {"u": out[0]} | {f"rates[{k}]": r for k, r in enumerate(out[1])}
    for label, value in values.items():
        if not np.isscalar(value) or not np.isfinite(value):
            raise ValueError(
                f"{name}.law must return finite scalars for scalar inputs; {label} = {value!r} "
                "(robot at rest at q = 0.1 rad, unit model, first agent's gains)"
            )


def _trial(ctrl: CustomController, gains: dict) -> tuple:
    """Plain-float arguments of a law: at rest at 0.1 rad, unit model, ``gains``."""
    return (
        State(0.1, 0.0, 0.1, 0.0),
        (0.0,) * ctrl.n_states,
        (0.0,) * 4,
        Model(*(1.0,) * len(PARAMETERS)),
        gains_type(ctrl.gain_names)(**gains),
    )


def gains_type(names: tuple[str, ...]) -> type:
    """The namedtuple of a law's gains."""
    return _GAIN_TYPES.setdefault(names, namedtuple("Gains", names))


_GAIN_TYPES: dict = {}


@dataclass(frozen=True, eq=False)
class CompiledLaw:
    """A user's law as the engine's elementwise closed-loop dynamics.

    Attributes
    ----------
    key : str
        Class name and a hash of the law's code and module source: the compiled
        drivers' names carry it, so an edit compiles afresh.
    dynamics : callable
        Same signature and outputs as
        :func:`flexsync.closedloop.closed_loop_dynamics` (scalars in the kernels,
        arrays in the reference); signals the law does not define are NaN.
    """

    key: str
    dynamics: object


def compiled_law(ctrl: CustomController) -> CompiledLaw:
    """The :class:`CompiledLaw` of ``ctrl`` (one per law and declaration)."""
    law = inspect.getattr_static(type(ctrl), "law").__func__
    key = f"{type(ctrl).__name__}-{_law_hash(ctrl, law)}"
    if key not in _LAWS:
        _LAWS[key] = CompiledLaw(key, _dynamics(law, ctrl.n_states, ctrl.gain_names))
    return _LAWS[key]


_LAWS: dict[str, CompiledLaw] = {}


def _law_hash(ctrl: CustomController, law) -> str:
    digest = hashlib.sha256(marshal.dumps(law.__code__))
    digest.update(repr((ctrl.n_states, ctrl.gain_names, ctrl.packet)).encode())
    try:  # helpers the law calls live in its module
        digest.update(Path(inspect.getsourcefile(law)).read_bytes())
    except (TypeError, OSError):
        pass
    return digest.hexdigest()[:10]


def _dynamics(law, n_states: int, gain_names: tuple[str, ...]):
    """The closed-loop dynamics of one agent-joint under ``law``."""
    law = register_jitable(inline="always")(law)
    Gains = gains_type(gain_names)
    n_gains = len(gain_names)

    @register_jitable(inline="always")
    def dynamics(
        code, q1, v1, q2, v2, c0, c1, s1, s2, e0, e1, e2, e3, a1n, j1n, plant, model, gains,
        two_state, velocity_damping,
    ):  # fmt: skip
        u, rates = law(
            State(q1, v1, q2, v2), (c0, c1)[:n_states], (e0, e1, e2, e3), Model(*model),
            Gains(*gains[:n_gains]),
        )  # fmt: skip
        zero = 0.0 * q1
        rates = rates + (zero, zero)
        Ip, Bp, Mglp, Jp, Kp, B2p = plant
        a1 = link_acceleration(q1, v1, q2, Ip, Bp, Mglp, Kp)
        a2 = motor_acceleration(q1, q2, v2, u, Jp, B2p, Kp)
        nan = zero + np.nan
        return a1, a2, rates[0], rates[1], zero, zero, nan, nan, u, nan, nan, nan, nan

    return dynamics
