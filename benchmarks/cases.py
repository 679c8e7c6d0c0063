"""Benchmark cases, the floating-point operation count of the kernels, the machine.

Kept apart from ``run.py`` so that tests and notebooks can reuse them.
"""

from __future__ import annotations

import os
import platform
import re
import subprocess
from pathlib import Path

import numpy as np

import flexsync as fs
from flexsync.network import Graph
from flexsync.scenario import Scenario

ROOT = Path(__file__).resolve().parents[1]
REFERENCE_CSV = ROOT / "benchmarks" / "peers" / "paper_reference_q1.csv"
_ROBOT_FIELDS = (
    "inertia",
    "link_damping",
    "gravity",
    "motor_inertia",
    "stiffness",
    "motor_damping",
)


def paper_reference(delay: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """``(t, q1)`` of the paper experiment every 0.5 s: jitcdde at rtol = atol = 1e-11
    (independent DOP853 method of steps agrees to 4e-12 rad)."""
    table = np.loadtxt(REFERENCE_CSV, delimiter=",")
    col = {0.0: 1, 0.05: 4, 0.5: 7, 2.5: 10}[delay]
    return table[:, 0], table[:, col : col + 3]


def sparse_cycle(n: int) -> Graph:
    """The directed cycle of :meth:`Graph.cycle` built directly in CSR form.

    ``Graph.cycle`` goes through a dense ``N x N`` adjacency matrix (80 GB for
    N = 100,000); the kernels only need the CSR arrays.
    """
    idx = np.arange(n, dtype=np.int64)
    return Graph(
        n_agents=n,
        receivers=idx,
        senders=(idx - 1) % n,
        weights=np.ones(n),
        indptr=np.arange(n + 1, dtype=np.int64),
    )


def ring_scenario(n: int, delay: float = 0.5, seed: int = 0) -> Scenario:
    """:func:`flexsync.ring_scenario` (robot 2 of Table I, q1(0) ~ U[0, 0.5), seed 0),
    with the graph built sparsely so that it scales to 10^5 agents."""
    if n <= 2000:
        return fs.ring_scenario(n, delay=delay, seed=seed)
    small = fs.ring_scenario(3, delay=delay, seed=seed)

    def robots(r):
        return fs.Robots.from_values(n_agents=n, **{k: getattr(r, k)[0, 0] for k in _ROBOT_FIELDS})

    return Scenario(
        plant=robots(small.plant),
        model=robots(small.model),
        graph=sparse_cycle(n),
        controller=small.controller,
        q1_0=np.random.default_rng(seed).uniform(0.0, 0.5, n),
        delays=delay,
        name=f"ring of {n}, delay {delay:g} s",
    )


def stiff_paper(factor: float) -> Scenario:
    """The paper experiment (T = 0.5 s) with every joint ``factor`` times stiffer, in
    the plant and in the controller's model."""
    sc = fs.paper_scenario(0.5)
    return sc.replace(
        plant=sc.plant.replace(stiffness=sc.plant.stiffness * factor),
        model=sc.model.replace(stiffness=sc.model.stiffness * factor),
        name=f"paper, delay 0.5 s, joints x{factor:g} stiffer",
    )


# ---------------------------------------------------------------------------
# Floating-point operations per agent-joint and right-hand-side evaluation, counted
# in the kernel's arithmetic (adds, multiplies, divides; an FMA counts 2; sin and cos
# are library calls, counted apart: 2 sincos per evaluation, one more per node).

FLOPS = {
    # own nominal jet: link_acceleration 7, link_jerk 8
    "own jet": 15,
    # one delayed channel: 4 jet entries x (4 Hermite terms: 4 mul + 3 add, weight:
    # 1 mul + 1 add), then e = deg * own - sum: 4 x 2
    "channel gather (1 channel)": 4 * 9 + 8,
    # agent_dynamics: u_r and its two derivatives 35 (incl. D lam1 + b1), q2d jet and
    # sigma' 15, motor torque and eps2 14, eps1 2, plant link and motor accelerations
    # 13, identity residuals 21
    "closed-loop dynamics": 100,
    # history node once per step: link_jet_rate 19
    "history node": 19,
}


def flops_per_rhs(method: str, rows: int = 7) -> float:
    """Average flops per agent-joint and evaluation for ``method`` (ring: 1 channel)."""
    core = FLOPS["own jet"] + FLOPS["channel gather (1 channel)"] + FLOPS["closed-loop dynamics"]
    if method == "rk4":
        # 4 evaluations per step: stage states 3 x rows x 2, update rows x 7, 1 node
        return core + (3 * rows * 2 + rows * 7 + FLOPS["history node"]) / 4
    stages = {"bs32": 4, "dp54": 7}[method]
    new = stages - 1  # FSAL
    # stage s forms x + sum_{m<s} a_sm K_m (2 s flops per row); the error estimate
    # sum_m e_m K_m / (atol + rtol max(|x|,|x_new|)) squared and summed: 2 S + 5 per row
    combos = sum(2 * s * rows for s in range(1, stages))
    per_step = combos + (2 * stages + 5) * rows + FLOPS["history node"]
    return core + per_step / new


# ---------------------------------------------------------------------------
# Machine


def machine() -> dict:
    """CPU model, cores, frequency, vector width and the peak double-precision rate of
    one core (frequency x FMA units x lanes x 2)."""
    info = {"platform": platform.platform(), "cpus": os.cpu_count()}
    try:
        lscpu = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        lscpu = ""
    fields = dict(
        (k.strip(), v.strip())
        for k, v in (ln.split(":", 1) for ln in lscpu.splitlines() if ":" in ln)
    )
    info["model"] = fields.get("Model name", platform.processor())
    flags = fields.get("Flags", "")
    mhz = None
    for key in ("CPU max MHz", "CPU MHz"):
        if key in fields:
            mhz = float(fields[key])
            break
    if mhz is None:
        try:
            text = Path("/proc/cpuinfo").read_text()
            mhz = float(re.search(r"cpu MHz\s*:\s*([\d.]+)", text).group(1))
        except (OSError, AttributeError):
            mhz = float("nan")
    lanes = 8 if "avx512f" in flags else 4 if "avx2" in flags else 2
    # Server cores with AVX-512 (Skylake-SP and later Xeons) have two FMA units per
    # core; that is the assumption here, stated in the output.
    fma_units = 2
    info.update(
        mhz=mhz,
        simd_doubles=lanes,
        fma_units=fma_units,
        peak_gflops_core=mhz * 1e-3 * fma_units * lanes * 2,
        scalar_peak_gflops_core=mhz * 1e-3 * fma_units * 2,
    )
    return info
