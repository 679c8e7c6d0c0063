"""Benchmark cases of arms on the compiled solvers (:mod:`flexsync.solvers.armkernel`).

:func:`rows` times fixed-step RK4 (dt = 1 ms) on rings of ``n``-joint arms against the
one-joint compiled kernel on the ring of :func:`flexsync.ring_scenario`, per step and
agent-joint, and the six-arm demonstration network of :func:`flexsync.presets.arm_scenario`
compiled and on the NumPy reference; :func:`adaptive_rows` the adaptive solvers against
RK4 at equal accuracy on the demonstration network, on the same arms with joints 100
times stiffer and on a ring of 100 two-link arms, and the jitcdde peer of
:mod:`benchmarks.peers.jitcdde_arms` on the same cases when jitcdde is installed
(``pip install .[bench]``); :func:`cold_compile` the first call with an empty numba
cache. Run ``python benchmarks/arms_cases.py`` for the tables (a few minutes with the
reference rows); ``--peer-reference`` rewrites ``peers/arm_reference_q1.csv``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import flexsync as fs  # noqa: E402
from flexsync.arms import PlanarArms  # noqa: E402
from flexsync.presets import arm_scenario  # noqa: E402
from flexsync.scenario import Scenario  # noqa: E402

try:
    from benchmarks.peers.jitcdde_arms import ARM_FIELDS, GAINS, JitcddeArms
except ImportError:  # jitcdde is the optional [bench] extra
    JitcddeArms = None

DT = 1e-3
PEER_REFERENCE = ROOT / "benchmarks" / "peers" / "arm_reference_q1.csv"
DEMO = dict(model_error=0.2, lam1=1.5)


def chain_arms(n_agents: int, n_joints: int) -> PlanarArms:
    """``n_agents`` copies of an ``n_joints``-link hanging chain: link ``k`` (from 0) a
    uniform rod of mass ``1.2 (2/3)^k`` kg and length ``0.4 (3/4)^k`` m, motor inertia
    ``0.01 / 2^k`` kg m^2, stiffness ``100 (0.6)^k`` N m/rad (two links: the arm of
    :func:`flexsync.arms.two_link_arm`)."""
    k = np.arange(n_joints)[None, :]
    mass, length = 1.2 * (2 / 3) ** k, 0.4 * 0.75**k
    return PlanarArms.from_values(
        n_agents=n_agents,
        n_joints=n_joints,
        mass=mass,
        length=length,
        com=length / 2,
        link_inertia=mass * length**2 / 12,
        motor_inertia=0.01 * 0.5**k,
        stiffness=100.0 * 0.6**k,
        gravity=9.81,
        zero_angle=-np.pi / 2,
    )


def arm_ring(n_agents: int, n_joints: int, delay: float = 0.5, seed: int = 0) -> Scenario:
    """A directed ring of :func:`chain_arms` under Proposition 2 (``lam1 = 1``,
    ``Lambda_2 = 3``, ``K_d1 = K_d2 = b1 = 0.5``), the same ``delay`` [s] on every
    channel, link angles uniform in [-0.5, 0.5) rad from ``default_rng(seed)``."""
    return Scenario(
        plant=chain_arms(n_agents, n_joints),
        graph=fs.Graph.cycle(n_agents),
        controller=fs.PaperController(
            proposition=2, lam1=1.0, lam2=3.0, kd1=0.5, kd2=0.5, b1=0.5
        ),  # fmt: skip
        q1_0=np.random.default_rng(seed).uniform(-0.5, 0.5, (n_agents, n_joints)),
        delays=delay,
        name=f"ring of {n_agents} {n_joints}-joint arms, delay {delay:g} s",
    )


def compiled(scenario: Scenario, t_end: float, save_every: int = 100) -> tuple:
    """``simulate`` with the default compiled RK4: the arm kernel for arms, the one-joint
    kernel otherwise."""
    res = fs.simulate(scenario, t_end=t_end, dt=DT, save_every=save_every)
    return res, res.stats["n_steps"]


def reference(scenario: Scenario, t_end: float, save_every: int = 100) -> tuple:
    """The NumPy reference solver."""
    res = fs.simulate(scenario, t_end=t_end, dt=DT, solver="rk4-reference",
                      save_every=save_every)  # fmt: skip
    return res, res.stats["n_steps"]


def _timed(fn, repeat: int) -> tuple[float, float, int]:
    """Best wall and process (CPU) time of ``repeat`` calls of ``fn`` and its steps."""
    wall, cpu = np.inf, np.inf
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        _, steps = fn()
        wall = min(wall, time.perf_counter() - w0)
        cpu = min(cpu, time.process_time() - c0)
    return wall, cpu, steps


def rows(
    *,
    n_agents: int = 100,
    t_end: float = 20.0,
    joints=(1, 2, 3),
    repeat: int = 3,
    reference_t_end: float | None = 1.0,
    demo_t_end: float = 12.0,
    demo_reference: bool = True,
) -> list[dict]:
    """Timing rows: ``case, N, n, method, run_s, cpu_s, us_per_agent_joint`` (wall time
    per RK4 step and agent-joint [us]) and ``x_one_joint`` (that cost over the one-joint
    kernel's on the ring of ``n_agents``).

    ``reference_t_end``: horizon of the reference rows on the rings (their cost per step
    does not depend on it; ``None`` skips them). ``demo_reference``: time the demo
    network on the reference too (about a minute).
    """
    ring = f"ring T=0.5 {t_end:g}s"
    out = []

    def add(case, sc, method, fn, horizon, n_rep):
        fn(sc, min(horizon, 0.1))  # compile or load the cache
        wall, cpu, steps = _timed(lambda: fn(sc, horizon), n_rep)
        per = wall / (steps * sc.n_agents * sc.n_joints) * 1e6
        out.append(dict(case=case, N=sc.n_agents, n=sc.n_joints, method=method, run_s=wall,
                        cpu_s=cpu, us_per_agent_joint=per))  # fmt: skip

    add(ring, fs.ring_scenario(n_agents), "rk4 one-joint kernel", compiled, t_end, repeat)
    base = out[0]["us_per_agent_joint"]
    for n in joints:
        sc = arm_ring(n_agents, n)
        add(ring, sc, "rk4 arm kernel", compiled, t_end, repeat)
        if reference_t_end:
            add(f"ring T=0.5 {reference_t_end:g}s", sc, "rk4-reference", reference,
                reference_t_end, 1)  # fmt: skip
    demo = arm_scenario(**DEMO)
    add(f"arm demo {demo_t_end:g}s", demo, "rk4 arm kernel", compiled, demo_t_end, repeat)
    if demo_reference:
        add(f"arm demo {demo_t_end:g}s", demo, "rk4-reference", reference, demo_t_end, 1)
    for r in out:
        r["x_one_joint"] = r["us_per_agent_joint"] / base
    return out


def stiff(scenario: Scenario, factor: float = 100.0) -> Scenario:
    """``scenario`` with its joints ``factor`` times stiffer, in the plant and the model
    (harmonic drives are a hundred or more times stiffer than Table I's spring)."""
    return scenario.replace(
        plant=scenario.plant.replace(stiffness=scenario.plant.stiffness * factor),
        model=scenario.nominal.replace(stiffness=scenario.nominal.stiffness * factor),
    )


def _run(sc, t_end, solver, step, repeat):
    """Best wall time of ``repeat`` runs (after one that compiles) and the last result:
    RK4 at ``dt = step``, an adaptive solver at ``rtol = atol = step``, outputs every
    10 ms."""
    if solver == "rk4":
        kw = dict(dt=step, save_every=int(round(0.01 / step)))
    else:
        kw = dict(dt=0.01, solver=solver, rtol=step, atol=step)
    fs.simulate(sc, t_end=min(t_end, 0.1), **kw)
    wall = np.inf
    for _ in range(repeat):
        start = time.perf_counter()
        res = fs.simulate(sc, t_end=t_end, **kw)
        wall = min(wall, time.perf_counter() - start)
    return res, wall


def adaptive_rows(*, repeat: int = 3, demo_t_end: float = 12.0, ring_t_end: float = 20.0):
    """Rows ``case, solver, step, run_s, steps, error_rad`` (the largest link-angle error
    against the case's reference, every 10 ms): the demonstration network (reference:
    RK4 at dt = 0.25 ms), the same arms with joints 100 times stiffer and a ring of 100
    two-link arms (reference: dp54 at 1e-11), RK4 at several steps and each adaptive
    solver at several tolerances."""
    demo = arm_scenario(**DEMO)
    cases = [
        (f"arm demo {demo_t_end:g}s", demo, demo_t_end, ("rk4", 2.5e-4),
         [("rk4", 1e-3), ("rk4", 5e-4)], (1e-6, 1e-7), (1e-6, 1e-7)),
        (f"arm demo, joints x100, {demo_t_end:g}s", stiff(demo), demo_t_end, ("dp54", 1e-11),
         [("rk4", 1e-3), ("rk4", 5e-4), ("rk4", 2.5e-4)], (1e-5, 1e-6, 1e-7),
         (1e-4, 1e-5, 1e-6)),
        (f"ring of 100 two-link arms {ring_t_end:g}s", arm_ring(100, 2), ring_t_end,
         ("dp54", 1e-11), [("rk4", 1e-3)], (1e-6,), (1e-6,)),
    ]  # fmt: skip
    out = []
    for case, sc, t_end, (ref_solver, ref_step), fixed, tolerances, peer_tols in cases:
        ref, _ = _run(sc, t_end, ref_solver, ref_step, 1)

        def add(solver, step, wall, steps, q1, case=case, ref=ref, **extra):
            out.append(dict(case=case, solver=solver, step=step, run_s=wall, steps=steps,
                            error_rad=float(np.abs(q1 - ref.q1).max()), **extra))  # fmt: skip

        runs = fixed + [(s, tol) for s in ("bs32", "dp54", "ros34pw2") for tol in tolerances]
        for solver, step in runs:
            res, wall = _run(sc, t_end, solver, step, repeat)
            add(solver, step, wall, res.stats["n_steps"], res.q1)
        if JitcddeArms is not None:
            peer = JitcddeArms(**peer_problem(sc))
            for tol in peer_tols:
                runs = [peer.run(sc.q1_0, t_end, ref.t, rtol=tol, atol=tol) for _ in range(repeat)]
                best = min(runs, key=lambda r: r["integrate_s"])
                add("jitcdde", tol, best["integrate_s"], best["n_steps"], best["q1"],
                    compile_s=peer.compile_s)  # fmt: skip
    return out


def peer_problem(scenario: Scenario) -> dict:
    """The inputs of :class:`benchmarks.peers.jitcdde_arms.JitcddeArms` for an arm
    ``scenario`` under the paper's law with constant delays: plain arrays of the true
    and nominal arms, the channels and the gains (no flexsync objects)."""

    def arm(a: PlanarArms) -> dict:
        return {f: np.asarray(getattr(a, f)) for f in ARM_FIELDS + ("gravity", "zero_angle")}

    g = scenario.graph
    delays = np.broadcast_to(scenario.delays, g.senders.shape)
    shape = scenario.q1_0.shape
    return dict(
        plant=arm(scenario.plant),
        model=arm(scenario.nominal),
        edges=list(zip(g.receivers, g.senders, delays, g.weights, strict=True)),
        gains={k: np.broadcast_to(scenario.gains[k], shape) for k in GAINS},
    )


def write_peer_reference(t_end: float = 12.0, tol: float = 1e-10) -> Path:
    """Write ``PEER_REFERENCE``: ``q1`` of the six-arm demo every 0.5 s from the jitcdde
    peer at ``rtol = atol = tol`` (``tests/test_arms_peer.py`` checks flexsync on it)."""
    sc = arm_scenario(**DEMO)
    peer = JitcddeArms(**peer_problem(sc))
    times = np.linspace(0.0, t_end, int(round(t_end / 0.5)) + 1)
    out = peer.run(sc.q1_0, t_end, times, rtol=tol, atol=tol)
    header = (
        "q1 (rad) of the six-arm demo, flexsync.arm_scenario(model_error=0.2, lam1=1.5),\n"
        f"from the jitcdde peer (benchmarks/peers/jitcdde_arms.py) at rtol = atol = {tol:g};\n"
        "columns: t (s), then agent a joint k as q1_a_k, agent-major"
    )
    n_agents, n_joints = sc.q1_0.shape
    names = ["t"] + [f"q1_{a}_{k}" for a in range(n_agents) for k in range(n_joints)]
    data = np.column_stack([times, out["q1"].reshape(len(times), -1)])
    np.savetxt(PEER_REFERENCE, data, delimiter=",", fmt="%.17g",
               header=header + "\n" + ",".join(names))  # fmt: skip
    return PEER_REFERENCE


def cold_compile() -> float:
    """Seconds of the first arm-kernel call with an empty numba cache (a new process with
    ``NUMBA_CACHE_DIR`` in a new directory), less the same call warm."""
    code = (
        "import time, sys\n"
        f"sys.path.insert(0, {str(ROOT)!r})\n"
        "from benchmarks.arms_cases import arm_ring, compiled\n"
        "sc = arm_ring(3, 2)\n"
        "t0 = time.perf_counter(); compiled(sc, 0.1)\n"
        "t1 = time.perf_counter(); compiled(sc, 0.1)\n"
        "print(2 * t1 - t0 - time.perf_counter())\n"
    )
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                              check=True, env=env)  # fmt: skip
    return float(done.stdout.split()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--peer-reference", action="store_true",
                        help="only rewrite the jitcdde reference of the six-arm demo")  # fmt: skip
    if parser.parse_args().peer_reference:
        print(f"wrote {write_peer_reference()}")
        return
    table = rows()
    print("| case | N | n | method | run s | cpu s | us / step / agent-joint | x one-joint |")
    print("|---|---|---|---|---|---|---|---|")
    for r in table:
        cells = [r["case"], r["N"], r["n"], r["method"]]
        cells += [f"{r[k]:.3g}" for k in ("run_s", "cpu_s", "us_per_agent_joint", "x_one_joint")]
        print("| " + " | ".join(str(c) for c in cells) + " |")
    print()
    print("| case | solver | dt or tol | run s | steps | error rad | compile s |")
    print("|---|---|---|---|---|---|---|")
    for r in adaptive_rows():
        compile_s = f"{r['compile_s']:.1f}" if "compile_s" in r else ""
        cells = [r["case"], r["solver"], f"{r['step']:g}", f"{r['run_s']:.3g}", r["steps"],
                 f"{r['error_rad']:.2g}", compile_s]  # fmt: skip
        print("| " + " | ".join(str(c) for c in cells) + " |")
    print(f"cold compile of the arm kernel: {cold_compile():.1f} s")


if __name__ == "__main__":
    main()
