"""Named experiments: the paper's Section V and standard test networks."""

from __future__ import annotations

import numpy as np

from flexsync._validation import (
    as_float_array,
    check_finite,
    int_at_least,
    positive_float,
    seed_value,
)
from flexsync.arms import PlanarArms, two_link_arm
from flexsync.controllers.paper import GAIN_NAMES, PaperController
from flexsync.network import Graph
from flexsync.robots import PARAMETERS, Robots, paper_robots
from flexsync.scenario import Scenario

__all__ = ["paper_scenario", "ring_scenario", "arm_scenario", "PAPER_DELAYS", "PAPER_Q1_0"]

#: Initial link angles of Section V [rad] (25, 15 and 5 degrees).
PAPER_Q1_0 = (0.4363, 0.2618, 0.0873)
#: The four cases of Section V: no delay, then one delay on every channel [s].
PAPER_DELAYS = (0.0, 0.05, 0.5, 2.5)
PAPER_GAINS = dict(lam1=1.5, lam2=(3.0, 3.0, 0.5), kd1=0.25, kd2=0.5)


def paper_scenario(delay: float = 0.0, *, proposition: int | None = None, **overrides) -> Scenario:
    """The experiment of the paper's Section V.

    Three one-joint robots of Table I (true inertia ``I`` and damping ``B`` in the
    plant, nominal inertia ``D`` and no damping in the controller's model) on the
    directed cycle 1 -> 2 -> 3 -> 1, links starting at 25, 15, 5 degrees with the
    motors at the link angles, ``c_hat = 0``; ``lambda_1 = 1.5``,
    ``Lambda_2 = (3, 3, 0.5)``, ``K_d1 = 0.25``, ``K_d2 = 0.5``.

    Parameters
    ----------
    delay : float
        The delay on every channel [s].
    proposition : {1, 2}, optional
        Which controller: 1 is law (8) with ``b1 = b2 = 0``, 2 is law (19) with
        ``b1 = 0.5``, ``b2 = 0``. Default: 1 without delay, 2 with.
    **overrides
        Scenario fields (``graph``, ``model``, ``q2_0``, ...) or controller gains
        (``lam1``, ``b1``, ...) to change.
    """
    delay = positive_float(delay, "delay", allow_zero=True)
    plant, model = paper_robots()
    gain_overrides = {k: overrides.pop(k) for k in list(overrides) if k in GAIN_NAMES}
    if proposition is None:
        proposition = 1 if delay == 0 else 2
    gains = {**PAPER_GAINS, **({"b1": 0.5} if proposition == 2 else {}), **gain_overrides}
    controller = PaperController(proposition=proposition, **gains)
    fields = dict(
        plant=plant,
        model=model,
        graph=Graph.cycle(3),
        controller=controller,
        q1_0=PAPER_Q1_0,
        delays=delay,
        name=f"paper, delay {delay:g} s",
    )
    allowed = set(fields) | {"q2_0", "dq1_0", "dq2_0", "channels", "history"}
    unknown = sorted(set(overrides) - allowed)
    if unknown:
        raise TypeError(
            f"paper_scenario got unknown overrides {unknown}; allowed: Scenario fields "
            f"{sorted(allowed)} and controller gains {list(GAIN_NAMES)}"
        )
    return Scenario(**{**fields, **overrides})


def _interval(value, name: str) -> tuple[float, float]:
    """A ``(low, high)`` pair of finite numbers with ``low <= high``."""
    pair = as_float_array(value, name)
    if pair.shape != (2,):
        raise ValueError(f"{name} must be a pair (low, high), got {value!r}")
    check_finite(pair, name)
    if pair[0] > pair[1]:
        raise ValueError(f"{name} must have low <= high, got {value!r}")
    return float(pair[0]), float(pair[1])


def ring_scenario(
    n_agents: int, *, delay: float = 0.5, seed: int = 0, q1_range=(0.0, 0.5)
) -> Scenario:
    """A directed ring of ``n_agents`` copies of robot 2 of Table I (plant and model).

    Initial link angles are uniform in ``q1_range`` [rad] from
    ``numpy.random.default_rng(seed)``; Proposition 2 with the paper's gains
    (``Lambda_2 = 3`` for all) and ``b1 = 0.5``; the same ``delay`` [s] on every
    channel.
    """
    n_agents = int_at_least(n_agents, "n_agents")
    delay = positive_float(delay, "delay", allow_zero=True)
    q1_range = _interval(q1_range, "q1_range")
    plant, model = paper_robots()
    plant_n, model_n = (
        Robots.from_values(n_agents=n_agents, **{k: getattr(r, k)[1, 0] for k in PARAMETERS})
        for r in (plant, model)
    )
    q1_0 = np.random.default_rng(seed_value(seed)).uniform(*q1_range, n_agents)
    controller = PaperController(proposition=2, lam1=1.5, lam2=3.0, kd1=0.25, kd2=0.5, b1=0.5)
    return Scenario(
        plant=plant_n,
        model=model_n,
        graph=Graph.cycle(n_agents),
        controller=controller,
        q1_0=q1_0,
        delays=delay,
        name=f"ring of {n_agents}, delay {delay:g} s",
    )


_ARM_MODEL_FIELDS = ("link_inertia", "motor_inertia")


def arm_scenario(
    n_agents: int = 6,
    *,
    p: float = 0.3,
    seed: int = 0,
    delay_range=(0.1, 1.0),
    spread: float = 0.2,
    model_error: float = 0.0,
    q1_range=(-0.5, 0.5),
    lam1=1.0,
    lam2=(2.0, 4.0),
    kd1: float = 0.5,
    kd2: float = 0.5,
    b1: float = 0.5,
    b2: float = 0.0,
    realisation: str = "sigma",
) -> Scenario:
    """Heterogeneous two-link flexible arms on a random strongly connected digraph.

    ``n_agents`` copies of :func:`flexsync.arms.two_link_arm`, hanging down
    (``zero_angle = -pi/2``), each with its masses, lengths, link and motor inertias
    and stiffnesses scaled by its own factors uniform in ``[1 - spread, 1 + spread]``
    (centres of mass at mid-link, rods: ``I = m l^2 / 12``), on
    ``Graph.random_strongly_connected(n_agents, p, seed=seed)`` with per-channel delays
    uniform in ``delay_range`` [s]. All random draws come from
    ``numpy.random.default_rng(seed)``.

    The controller is Proposition 2 with per-agent gains: ``lam1`` and ``kd1``,
    ``kd2``, ``b1``, ``b2`` as given, ``Lambda_2`` per agent and joint uniform in
    ``lam2`` (a pair ``(low, high)``; a number gives it to all). The nominal model
    has the plant's link inertias (about the centres of mass) and motor inertias
    scaled by factors uniform in ``[1 - model_error, 1 + model_error]`` (``0``: the
    model is the plant); masses, hence gravity, are known, as in Table I of the paper
    where only the inertia is uncertain. Initial link
    angles are uniform in ``q1_range`` [rad] per joint, at rest, motors at the links.
    """
    n_agents = int_at_least(n_agents, "n_agents")
    delay_range = _interval(delay_range, "delay_range")
    q1_range = _interval(q1_range, "q1_range")
    if np.ndim(lam2) == 1 and len(lam2) == 2:
        lam2 = _interval(lam2, "lam2")
    rng = np.random.default_rng(seed_value(seed))
    graph = Graph.random_strongly_connected(n_agents, p, seed=rng)
    base = two_link_arm(n_agents)
    shape = (n_agents, base.n_joints)

    def factor(width):
        return rng.uniform(1 - width, 1 + width, shape)

    mass = base.mass * factor(spread)
    length = base.length * factor(spread)
    plant = PlanarArms.from_values(
        n_agents=n_agents,
        n_joints=base.n_joints,
        mass=mass,
        length=length,
        com=length / 2,
        link_inertia=mass * length**2 / 12,
        motor_inertia=base.motor_inertia * factor(spread),
        stiffness=base.stiffness * factor(spread),
        gravity=9.81,
        zero_angle=-np.pi / 2,
    )
    delays = rng.uniform(*delay_range, graph.n_edges)
    if np.ndim(lam2) == 1 and len(lam2) == 2:
        lam2 = rng.uniform(lam2[0], lam2[1], shape)
    q1_0 = rng.uniform(*q1_range, shape)
    model = None
    if model_error:
        model = plant.replace(
            **{k: getattr(plant, k) * factor(model_error) for k in _ARM_MODEL_FIELDS}
        )
    controller = PaperController(
        proposition=2, lam1=lam1, lam2=lam2, kd1=kd1, kd2=kd2, b1=b1, b2=b2,
        realisation=realisation,
    )  # fmt: skip
    return Scenario(
        plant=plant,
        model=model,
        graph=graph,
        controller=controller,
        q1_0=q1_0,
        delays=delays,
        name=f"{n_agents} two-link arms, delays in [{delay_range[0]:g}, {delay_range[1]:g}] s",
    )
