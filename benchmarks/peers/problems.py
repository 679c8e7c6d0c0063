"""Problem definitions shared by the peer simulators (no flexsync code used).

A problem is a plain dict that can be splatted into the peer simulators::

    problem = paper_problem(0.5)
    out = simulate_jitcdde(**problem, rtol=1e-9, atol=1e-9)

Keys
----
params : dict of 1-D float arrays, one entry per agent
    ``I`` (true link inertia), ``B`` (true link damping), ``Mgl`` (gravity),
    ``D`` (controller's nominal link inertia), ``J`` (motor inertia),
    ``K`` (joint stiffness), ``Lam2`` (motor-side gain).  The controller uses
    D, Mgl, K, J; the plant uses I, B, Mgl, K, J (motor damping B2 = 0).
senders : list of lists
    ``senders[i]`` are the agents whose jet agent ``i`` receives (weights 1).
delay : float or list of lists
    One delay for every channel, or ``delay[i][k]`` for the channel
    ``senders[i][k] -> i``.
q0 : 1-D float array
    Initial link angles; motors start at the link angles, everything at rest,
    controller state sigma(0) = 0, constant past.
gains : dict
    ``lam1, Kd1, Kd2, b1, b2, c_hat`` (scalars, the same for every agent).
t_end : float
"""

from __future__ import annotations

import numpy as np

PARAM_KEYS = ("I", "B", "Mgl", "D", "J", "K", "Lam2")

#: Gains of the paper's Section V (b2 is not given there: 0).
PAPER_GAINS = {"lam1": 1.5, "Kd1": 0.25, "Kd2": 0.5, "b1": 0.5, "b2": 0.0, "c_hat": 0.0}

#: Table I of the paper, robots 1..3.
TABLE_I = {
    "I": (0.05, 0.031, 0.062),
    "B": (0.0105, 0.007, 0.014),
    "Mgl": (1.2, 0.8, 1.6),
    "D": (0.046, 0.031, 0.062),
    "J": (0.006, 0.004, 0.008),
    "K": (46.5, 31.0, 62.0),
}

PAPER_Q0 = (0.4363, 0.2618, 0.0873)
PAPER_DELAYS = (0.0, 0.05, 0.5, 2.5)


def ring_senders(n: int) -> list[list[int]]:
    """Directed ring: receiver ``i`` hears sender ``(i - 1) mod n``."""
    return [[(i - 1) % n] for i in range(n)]


def paper_problem(delay: float, t_end: float = 40.0) -> dict:
    """The experiment of the paper's Section V (N = 3, directed cycle 1->2->3->1)."""
    params = {k: np.array(v, dtype=float) for k, v in TABLE_I.items()}
    params["Lam2"] = np.array([3.0, 3.0, 0.5])
    return {
        "params": params,
        "senders": ring_senders(3),
        "delay": float(delay),
        "q0": np.array(PAPER_Q0, dtype=float),
        "gains": dict(PAPER_GAINS),
        "t_end": float(t_end),
    }


def ring_problem(n: int, delay: float = 0.5, t_end: float = 20.0, seed: int = 0) -> dict:
    """Benchmark ring: ``n`` copies of robot 2, Lam2 = 3, q0 ~ U[0, 0.5) (default_rng(seed))."""
    params = {k: np.full(n, v[1], dtype=float) for k, v in TABLE_I.items()}
    params["Lam2"] = np.full(n, 3.0)
    q0 = np.random.default_rng(seed).uniform(0.0, 0.5, n)
    return {
        "params": params,
        "senders": ring_senders(n),
        "delay": float(delay),
        "q0": q0,
        "gains": dict(PAPER_GAINS),
        "t_end": float(t_end),
    }


def edge_list(senders, delay) -> list[tuple[int, int, float]]:
    """Normalise ``senders``/``delay`` to a list of ``(receiver, sender, delay)``."""
    edges = []
    for i, row in enumerate(senders):
        for k, r in enumerate(row):
            d = float(delay) if np.ndim(delay) == 0 else float(delay[i][k])
            if d < 0:
                raise ValueError("delays must be non-negative")
            if int(r) == i:
                raise ValueError("self loops are not allowed")
            edges.append((i, int(r), d))
    return edges


def check_params(params: dict, n: int) -> dict:
    """Return the parameters as float arrays of length ``n`` (scalars are broadcast)."""
    out = {}
    for key in PARAM_KEYS:
        arr = np.broadcast_to(np.asarray(params[key], dtype=float), (n,)).copy()
        out[key] = arr
    return out
