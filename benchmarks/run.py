"""flexsync against jitcdde on the same problems at the same accuracy.

Install and run (from the repository root)::

    pip install .[bench]          # jitcdde, the peer (optional: without it, its rows are skipped)
    python benchmarks/run.py      # or: python -m benchmarks.run      (about 5 minutes)
    python benchmarks/run.py --skip-100k    # without the N = 100,000 ring (about 2 minutes)

Prints one table (case, N, method, error, compile s, run s, ratios to jitcdde) and
writes it with the figures and the machine to ``benchmarks/results.md``. Installs
nothing itself. Timings are the best of several repeats (wall clock).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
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
from benchmarks import arms_cases, cases  # noqa: E402
from flexsync.solvers import kernel  # noqa: E402

TOLERANCES = (1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10)
TARGET_ERROR = 1e-7
RING_T_END = 20.0

try:
    from benchmarks.peers.jitcdde_closedloop import JitcddeClosedLoop
    from benchmarks.peers.problems import paper_problem, ring_problem

    HAVE_JITCDDE = True
except ImportError:  # jitcdde is the optional [bench] extra
    HAVE_JITCDDE = False


def best_of(fn, repeat):
    best, out = np.inf, None
    for _ in range(repeat):
        start = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - start)
    return best, out


def row(case, n, method, error, compile_s, run_s, **extra):
    return dict(case=case, N=n, method=method, error=error, compile_s=compile_s, run_s=run_s,
                **extra)  # fmt: skip


# ---------------------------------------------------------------------------
# Paper experiment: work-precision against jitcdde


def paper_rows(repeat):
    t_ref, q_ref = cases.paper_reference(0.5)
    sc = fs.paper_scenario(0.5)
    rows = []
    jit = {}
    if HAVE_JITCDDE:
        pb = paper_problem(0.5)
        model = JitcddeClosedLoop(pb["params"], pb["senders"], pb["delay"], pb["gains"])
        for tol in TOLERANCES:
            try:
                run_s, out = best_of(
                    lambda tol=tol: model.run(pb["q0"], 40.0, times=t_ref, rtol=tol, atol=tol),
                    repeat,
                )
            except Exception as exc:  # noqa: BLE001 - report and go on
                print(f"jitcdde at {tol:g} failed: {exc}")
                continue
            err = float(np.abs(out["q1"] - q_ref).max())
            jit[tol] = (err, run_s)
            rows.append(row("paper T=0.5", 3, f"jitcdde tol={tol:g}", err, model.compile_s, run_s,
                            steps=out["n_steps"], rejected=out["n_rejected"]))  # fmt: skip
    for solver in ("bs32", "dp54", "ros34pw2"):
        for tol in TOLERANCES:
            run_s, res = best_of(
                lambda s=solver, tol=tol: fs.simulate(
                    sc, t_end=40.0, dt=0.5, solver=s, rtol=tol, atol=tol
                ),
                repeat,
            )
            err = float(np.abs(res.q1[:, :, 0] - q_ref).max())
            rows.append(row("paper T=0.5", 3, f"{solver} tol={tol:g}", err, 0.0, run_s,
                            steps=res.stats["n_steps"], rejected=res.stats["n_rejected"],
                            n_rhs=res.stats["n_rhs"]))  # fmt: skip
    for dt in (4e-3, 2e-3, 1e-3):
        run_s, res = best_of(
            lambda dt=dt: fs.simulate(sc, t_end=40.0, dt=dt, save_every=int(round(0.5 / dt))),
            max(1, repeat // 2),
        )
        err = float(np.abs(res.q1[:, :, 0] - q_ref).max())
        rows.append(row("paper T=0.5", 3, f"rk4 dt={dt:g}", err, 0.0, run_s,
                        steps=res.stats["n_steps"], n_rhs=res.stats["n_rhs"]))  # fmt: skip
    return rows, jit


def paper_dense_rows(repeat, tol=1e-6):
    """The paper experiment recording every 1 ms (the resolution of its figures): jitcdde
    fills each time from its dense output; flexsync records the states and the
    controller's signals (u, q2d, identity, ...), one right-hand side per output."""
    t_ref, q_ref = cases.paper_reference(0.5)
    every = int(round((t_ref[1] - t_ref[0]) / 1e-3))
    times = np.linspace(0.0, 40.0, 40_001)
    case = "paper T=0.5, outputs every 1 ms"
    rows = []
    if HAVE_JITCDDE:
        pb = paper_problem(0.5)
        model = JitcddeClosedLoop(pb["params"], pb["senders"], pb["delay"], pb["gains"])
        run_s, out = best_of(
            lambda: model.run(pb["q0"], 40.0, times=times, rtol=tol, atol=tol), repeat
        )
        err = float(np.abs(out["q1"][::every] - q_ref).max())
        rows.append(row(case, 3, f"jitcdde tol={tol:g}", err, model.compile_s, run_s,
                        steps=out["n_steps"]))  # fmt: skip
    sc = fs.paper_scenario(0.5)
    for solver in ("bs32", "dp54"):
        run_s, res = best_of(
            lambda s=solver: fs.simulate(sc, t_end=40.0, dt=1e-3, solver=s, rtol=tol, atol=tol),
            repeat,
        )
        err = float(np.abs(res.q1[::every, :, 0] - q_ref).max())
        rows.append(row(case, 3, f"{solver} tol={tol:g}", err, 0.0, run_s,
                        steps=res.stats["n_steps"], n_rhs=res.stats["n_rhs"]))  # fmt: skip
    run_s, res = best_of(lambda: fs.simulate(sc, t_end=40.0, dt=1e-3), max(1, repeat // 2))
    err = float(np.abs(res.q1[::every, :, 0] - q_ref).max())
    rows.append(row(case, 3, "rk4 dt=0.001", err, 0.0, run_s, steps=res.stats["n_steps"],
                    n_rhs=res.stats["n_rhs"]))  # fmt: skip
    return rows


def channel_rows(repeat):
    """Non-constant channels on the compiled RK4 kernel against the NumPy reference
    (``examples/lossy.toml``) and against constant delays (a ring of 100 with i.i.d.
    jitter in [0.4, 0.6] s redrawn every 50 ms on each channel, in order)."""
    from flexsync import files

    rows = []
    lossy = files.load(ROOT / "examples" / "lossy.toml")
    sc, sim = lossy.scenario, lossy.simulation
    kw = dict(t_end=sim["t_end"], dt=sim["dt"], save_every=sim["save_every"])
    fast_s, fast = best_of(lambda: fs.simulate(sc, **kw, solver="rk4"), repeat)
    ref_s, ref = best_of(lambda: fs.simulate(sc, **kw, solver="rk4-reference"), 1)
    same = float(np.abs(fast.q1 - ref.q1).max())
    for method, run_s in (("rk4", fast_s), ("rk4-reference", ref_s)):
        rows.append(row("lossy.toml 10s (sampled 50 Hz, bursty loss)", 3, method, same, 0.0,
                        run_s, steps=fast.stats["n_steps"]))  # fmt: skip
    ring = cases.ring_scenario(100)
    jitter = tuple(
        fs.SwitchingDelay.jitter(minimum=0.4, spread=0.2, period=0.05, t_end=RING_T_END, seed=k)
        for k in range(ring.graph.n_edges)
    )
    for label, sc in (
        ("constant 0.5 s", ring),
        ("jitter [0.4, 0.6] s", ring.replace(channels=jitter)),
    ):
        run_s, res = best_of(
            lambda sc=sc: fs.simulate(sc, t_end=RING_T_END, dt=1e-3, save_every=1000), repeat
        )
        per = run_s / (res.stats["n_steps"] * sc.n_agents) * 1e9
        rows.append(row(f"ring {label} {RING_T_END:g}s", 100, "rk4 dt=0.001", float("nan"), 0.0,
                        run_s, steps=res.stats["n_steps"], ns_per_agent_step=per))  # fmt: skip
    return rows


def fastest_within(rows, prefix, target):
    good = [r for r in rows if r["method"].startswith(prefix) and r["error"] <= target]
    return min(good, key=lambda r: r["run_s"]) if good else None


# ---------------------------------------------------------------------------
# Rings (at jitcdde's 1e-6 accuracy) and stiff joints (within 1e-7 rad) against jitcdde


def versus_jitcdde(case, sc, pb, t_end, times, repeat, solvers=("bs32", "dp54"),
                   tolerances=(1e-5, 3e-6, 1e-6, 3e-7, 1e-7), peer_tolerances=(1e-6,),
                   target=None):  # fmt: skip
    """jitcdde on problem ``pb``, then per flexsync solver its fastest run of ``sc``
    within the same error, over ``tolerances``; errors at ``times`` against flexsync
    dp54 at 1e-11. The error to meet is ``target`` [rad] (jitcdde's row: its fastest
    run within it) or, by default, jitcdde's error at its one tolerance."""
    dt = float(times[1] - times[0])
    ref = fs.simulate(sc, t_end=t_end, dt=dt, solver="dp54", rtol=1e-11, atol=1e-11)
    q_ref = ref.q1[:, :, 0]
    rows = []
    if HAVE_JITCDDE:
        assert np.array_equal(pb["q0"], sc.q1_0[:, 0])
        model = JitcddeClosedLoop(pb["params"], pb["senders"], pb["delay"], pb["gains"])
        peers = []
        for tol in peer_tolerances:
            run_s, out = best_of(
                lambda tol=tol: model.run(pb["q0"], t_end, times=times, rtol=tol, atol=tol),
                max(1, repeat // 2),
            )
            err = float(np.abs(out["q1"] - q_ref).max())
            peers.append(row(case, sc.n_agents, f"jitcdde tol={tol:g}", err, model.compile_s,
                             run_s, steps=out["n_steps"]))  # fmt: skip
        within = [r for r in peers if target is None or r["error"] <= target]
        rows.append(min(within, key=lambda r: r["run_s"]) if within
                    else min(peers, key=lambda r: r["error"]))  # fmt: skip
        if target is None:
            target = rows[0]["error"]
    for solver in solvers:
        candidates = []
        for tol in tolerances:
            run_s, res = best_of(
                lambda s=solver, tol=tol: fs.simulate(
                    sc, t_end=t_end, dt=dt, solver=s, rtol=tol, atol=tol
                ),
                repeat,
            )
            err = float(np.abs(res.q1[:, :, 0] - q_ref).max())
            candidates.append(row(case, sc.n_agents, f"{solver} tol={tol:g}", err, 0.0, run_s,
                                  steps=res.stats["n_steps"]))  # fmt: skip
        ok = [c for c in candidates if target is None or c["error"] <= target]
        rows.append(min(ok, key=lambda r: r["run_s"]) if ok
                    else min(candidates, key=lambda r: r["error"]))  # fmt: skip
    return rows


def ring_vs_jitcdde(n, repeat):
    times = np.linspace(0.0, RING_T_END, 81)
    pb = ring_problem(n) if HAVE_JITCDDE else None
    return versus_jitcdde(f"ring T=0.5 {RING_T_END:g}s", cases.ring_scenario(n), pb,
                          RING_T_END, times, repeat)  # fmt: skip


def stiff_vs_jitcdde(factor, repeat):
    """The paper experiment with joints ``factor`` times stiffer (plant and model), each
    method's fastest run within the paper's target error."""
    pb = None
    if HAVE_JITCDDE:
        pb = paper_problem(0.5)
        pb["params"]["K"] = pb["params"]["K"] * factor
    return versus_jitcdde(f"paper T=0.5, joints x{factor:g} stiffer", cases.stiff_paper(factor),
                          pb, 40.0, np.linspace(0.0, 40.0, 81), repeat,
                          solvers=("bs32", "dp54", "ros34pw2"),
                          tolerances=(1e-4, 1e-5, 3e-6, 1e-6, 3e-7, 1e-7, 1e-8),
                          peer_tolerances=(1e-3, 1e-4, 1e-5, 1e-6),
                          target=TARGET_ERROR)  # fmt: skip


# ---------------------------------------------------------------------------
# Scaling in N (a subprocess per size for its peak memory)


def ring_worker(n, solver, tol, repeat):
    """One ring size in its own process: warm the kernels up (serial and parallel
    builds), then the best of ``repeat`` runs; prints JSON."""
    for parallel_size in (10, max(kernel.PARALLEL_MIN_AGENTS, 10)):
        fs.simulate(cases.ring_scenario(parallel_size), t_end=0.1, dt=0.05, solver=solver)
    sc = cases.ring_scenario(n)
    best = None
    for _ in range(repeat):
        start, cpu = time.perf_counter(), time.process_time()
        res = fs.simulate(sc, t_end=RING_T_END, dt=1.0, solver=solver, rtol=tol, atol=tol)
        wall, cpu = time.perf_counter() - start, time.process_time() - cpu
        if best is None or wall < best[0]:
            best = (wall, cpu)
        del res.stats["wall_s"]
    print(json.dumps(dict(
        N=n, run_s=best[0], cpu_s=best[1], steps=res.stats["n_steps"], n_rhs=res.stats["n_rhs"],
        peak_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        disagreement=float(np.ptp(res.q1[-1])), ok=res.ok,
        threads=kernel.n_blocks(n, None),
    )))  # fmt: skip


def scaling_rows(sizes, solver="dp54", tol=1e-6):
    rows = []
    for n in sizes:
        repeat = 2 if n >= 100_000 else 3
        out = subprocess.run(
            [sys.executable, __file__, "--ring-worker", str(n), solver, str(tol), str(repeat)],
            capture_output=True, text=True, check=True, cwd=ROOT,
        )  # fmt: skip
        r = json.loads(out.stdout.strip().splitlines()[-1])
        rows.append(row(f"ring scaling {RING_T_END:g}s", n, f"{solver} tol={tol:g}",
                        float("nan"), 0.0, r["run_s"], steps=r["steps"], n_rhs=r["n_rhs"],
                        peak_mb=r["peak_mb"], cpu_s=r["cpu_s"], threads=r["threads"]))  # fmt: skip
        print(
            f"  ring N={n}: {r['run_s']:.2f} s (cpu {r['cpu_s']:.2f} s), "
            f"{r['peak_mb']:.0f} MB peak",
            flush=True,
        )
    return rows


# ---------------------------------------------------------------------------
# Fresh process and cold compile

_FRESH = """
import time
t0 = time.perf_counter()
import flexsync as fs
t1 = time.perf_counter()
fs.simulate(fs.paper_scenario(0.5), t_end=40.0, dt={dt}, solver={solver!r}{extra})
t2 = time.perf_counter()
print(t1 - t0, t2 - t1)
"""


def fresh_process(solver, dt, extra="", env=None, repeat=3):
    code = _FRESH.format(solver=solver, dt=dt, extra=extra)
    best = None
    for _ in range(repeat):
        start = time.perf_counter()
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                             check=True, env=env)  # fmt: skip
        total = time.perf_counter() - start
        imp, first = map(float, out.stdout.split())
        if best is None or total < best[0]:
            best = (total, imp, first)
    return best


def cold_compile():
    """First calls with an empty numba cache (NUMBA_CACHE_DIR set to a new directory):
    RK4, then the explicit pairs' driver, then the W-method's [s]."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        code = (
            "import time, flexsync as fs\n"
            "sc = fs.paper_scenario(0.5)\n"
            "t = time.perf_counter(); fs.simulate(sc, t_end=1.0)\n"
            "t1 = time.perf_counter(); fs.simulate(sc, t_end=1.0, dt=0.5, solver='dp54')\n"
            "t2 = time.perf_counter(); fs.simulate(sc, t_end=1.0, dt=0.5, solver='ros34pw2')\n"
            "print(t1 - t, t2 - t1, time.perf_counter() - t2)\n"
        )
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                             check=True, env=env)  # fmt: skip
        rk4, adaptive, w_method = map(float, out.stdout.split())
    return rk4, adaptive, w_method


# ---------------------------------------------------------------------------
# Report


def fmt_table(rows):
    head = ("case", "N", "method", "error rad", "compile s", "run s", "x jitcdde run",
            "x jitcdde total")  # fmt: skip
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:

        def g(v, f="{:.3g}"):
            return "" if v is None or (isinstance(v, float) and np.isnan(v)) else f.format(v)

        lines.append("| " + " | ".join([
            r["case"], str(r["N"]), r["method"], g(r["error"], "{:.1e}"), g(r["compile_s"]),
            g(r["run_s"]), g(r.get("ratio_run"), "{:.1f}"), g(r.get("ratio_total"), "{:.0f}"),
        ]) + " |")  # fmt: skip
    return "\n".join(lines)


def add_ratios(rows, peer):
    if peer is None:
        return
    for r in rows:
        if r["method"].startswith("jitcdde"):
            continue
        r["ratio_run"] = peer["run_s"] / r["run_s"]
        r["ratio_total"] = (peer["run_s"] + peer["compile_s"]) / (r["run_s"] + r["compile_s"])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--skip-100k", action="store_true", help="leave out the N = 100,000 ring")
    ap.add_argument("--quick", action="store_true", help="fewer repeats, rings up to 10^4")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results.md"))
    ap.add_argument("--ring-worker", nargs=4, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.ring_worker:
        n, solver, tol, repeat = args.ring_worker
        ring_worker(int(n), solver, float(tol), int(repeat))
        return
    repeat = 2 if args.quick else 5
    started = time.perf_counter()
    mach = cases.machine()
    print(f"machine: {mach['model']}, {mach['cpus']} cores, {mach['mhz']:.0f} MHz", flush=True)
    if not HAVE_JITCDDE:
        print("jitcdde not installed (pip install .[bench]): its rows are skipped")
    # Warm the cache (a first, cold build takes about two minutes).
    fs.simulate(fs.paper_scenario(0.5), t_end=1.0)
    for solver in ("dp54", "ros34pw2"):
        fs.simulate(fs.paper_scenario(0.5), t_end=1.0, dt=0.5, solver=solver)

    print("paper experiment ...", flush=True)
    paper, jit = paper_rows(repeat)
    peer = fastest_within(paper, "jitcdde", TARGET_ERROR)
    selected = [r for r in (peer, fastest_within(paper, "bs32", TARGET_ERROR),
                            fastest_within(paper, "dp54", TARGET_ERROR),
                            fastest_within(paper, "ros34pw2", TARGET_ERROR),
                            fastest_within(paper, "rk4", TARGET_ERROR)) if r]  # fmt: skip
    add_ratios(paper, peer)

    dense = paper_dense_rows(repeat)
    add_ratios(dense, dense[0] if dense[0]["method"].startswith("jitcdde") else None)

    print("rings against jitcdde ...", flush=True)
    rings = []
    for n in (10, 100):
        part = ring_vs_jitcdde(n, repeat)
        add_ratios(part, part[0] if part[0]["method"].startswith("jitcdde") else None)
        rings += part

    print("stiff joints against jitcdde ...", flush=True)
    stiff = []
    for factor in (10, 100, 1000):
        part = stiff_vs_jitcdde(factor, repeat)
        add_ratios(part, part[0] if part[0]["method"].startswith("jitcdde") else None)
        stiff += part

    print("channels and arms ...", flush=True)
    channels = channel_rows(repeat)
    arm_rows = arms_cases.rows(repeat=max(1, repeat // 2))
    cold_arm = arms_cases.cold_compile()

    sizes = [100, 1000, 10_000] + ([] if (args.skip_100k or args.quick) else [100_000])
    print("ring scaling ...", flush=True)
    scaling = scaling_rows(sizes)
    ns = np.array([r["N"] for r in scaling], dtype=float)
    ts = np.array([r["run_s"] for r in scaling])
    slope = float(np.polyfit(np.log(ns), np.log(ts), 1)[0])

    print("fresh process and cold compile ...", flush=True)
    fresh_dp = fresh_process("dp54", 0.5)
    fresh_rk = fresh_process("rk4", 1e-3)
    cold_rk4, cold_adaptive, cold_w = cold_compile()
    load_s = fresh_dp[2]  # first call in a fresh process: cache load + run
    for r in paper + dense + rings + stiff:
        if not r["method"].startswith("jitcdde"):
            r["compile_s"] = 0.0

    # Arithmetic rate: flops per agent-joint and evaluation x evaluations / time.
    rate = []
    for label, r in (("paper N=3", fastest_within(paper, "dp54", TARGET_ERROR)),
                     ("paper N=3", fastest_within(paper, "rk4", TARGET_ERROR))):  # fmt: skip
        if r is None:
            continue
        method = r["method"].split()[0]
        flops = cases.flops_per_rhs(method) * 3 * r["n_rhs"]
        rate.append((label, r["method"], cases.flops_per_rhs(method), flops / r["run_s"] / 1e9, 1))
    big = next(r for r in scaling if r["N"] == 10_000)
    threads = big["threads"]
    flops = cases.flops_per_rhs("dp54") * 10_000 * big["n_rhs"]
    rate.append(("ring N=10^4", big["method"], cases.flops_per_rhs("dp54"),
                 flops / big["run_s"] / 1e9, threads))  # fmt: skip

    table_rows = (selected + [r for r in paper if r not in selected] + dense + rings + stiff
                  + scaling + channels)  # fmt: skip
    # One table, best candidates of the paper experiment first.
    table = fmt_table(table_rows)
    print()
    print(table)
    figures = summarize(peer, selected, dense, rings, stiff, scaling, slope, fresh_dp, fresh_rk,
                        (cold_rk4, cold_adaptive, cold_w), load_s, rate, mach)  # fmt: skip
    figures += "\n" + summarize_extensions(channels, arm_rows, cold_arm)
    print()
    print(figures)
    elapsed = time.perf_counter() - started
    write_report(Path(args.out), table, figures, mach, elapsed, args)
    print(f"\nwrote {args.out} ({elapsed:.0f} s)")


def summarize(peer, selected, dense, rings, stiff, scaling, slope, fresh_dp, fresh_rk, cold,
              load_s, rate, mach):  # fmt: skip
    out = []
    if peer:
        out.append(f"- Paper experiment at error <= {TARGET_ERROR:g} rad: jitcdde "
                   f"{peer['method'].split()[1]} {peer['run_s'] * 1e3:.2f} ms integration "
                   f"(+ {peer['compile_s']:.2f} s compile).")  # fmt: skip
        for r in selected:
            if r is peer:
                continue
            out.append(f"  - {r['method']}: {r['run_s'] * 1e3:.2f} ms, error {r['error']:.1e}: "
                       f"{r['ratio_run']:.1f}x jitcdde's integration, "
                       f"{r['ratio_total']:.0f}x its compile + integration; "
                       f"{(peer['run_s'] + peer['compile_s']) / (r['run_s'] + load_s):.1f}x "
                       f"counting flexsync's one-off kernel load ({load_s:.2f} s).")  # fmt: skip
    for r in dense:
        if r.get("ratio_total"):
            out.append(f"- Paper experiment, outputs every 1 ms: {r['method']} "
                       f"{r['run_s'] * 1e3:.1f} ms ({r['n_rhs']} right-hand sides), error "
                       f"{r['error']:.1e}: {r['ratio_run']:.1f}x jitcdde's integration "
                       f"({dense[0]['run_s'] * 1e3:.1f} ms, states only), "
                       f"{r['ratio_total']:.0f}x its compile + integration.")  # fmt: skip
    for r in rings:
        if r.get("ratio_total"):
            out.append(f"- Ring N={r['N']}: {r['method']} {r['run_s'] * 1e3:.1f} ms, error "
                       f"{r['error']:.1e}: {r['ratio_run']:.0f}x jitcdde's integration, "
                       f"{r['ratio_total']:.0f}x its compile + integration.")  # fmt: skip
    for r in stiff:
        if r.get("ratio_total"):
            out.append(f"- {r['case']}: {r['method']} {r['run_s'] * 1e3:.1f} ms "
                       f"({r['steps']} steps), error {r['error']:.1e}: "
                       f"{r['ratio_run']:.1f}x jitcdde's integration, "
                       f"{r['ratio_total']:.0f}x its compile + integration.")  # fmt: skip
    for r in scaling:
        out.append(f"- Ring N={r['N']:,} (20 s, dp54 1e-6, outputs every 1 s, {r['threads']} "
                   f"thread(s)): {r['run_s']:.2f} s wall ({r['cpu_s']:.2f} s cpu), "
                   f"{r['steps']} steps, peak memory {r['peak_mb']:.0f} MB.")  # fmt: skip
    out.append(f"- Fitted log-log slope of run time against N from {scaling[0]['N']:,} to "
               f"{scaling[-1]['N']:,}: {slope:.2f}.")  # fmt: skip
    out.append(f"- Fresh process (interpreter, import, cached kernel load, paper experiment): "
               f"dp54 {fresh_dp[0]:.2f} s (import {fresh_dp[1]:.2f} s, load + run "
               f"{fresh_dp[2]:.2f} s); rk4 dt=1e-3 {fresh_rk[0]:.2f} s.")  # fmt: skip
    out.append(f"- Cold compile (empty cache): rk4 path {cold[0]:.0f} s, then the explicit "
               f"pairs' driver {cold[1]:.0f} s, then the W-method's {cold[2]:.0f} s.")  # fmt: skip
    peak = mach["peak_gflops_core"]
    scalar = mach["scalar_peak_gflops_core"]
    out.append(f"- Peak of one core: {mach['mhz']:.0f} MHz x {mach['fma_units']} FMA units x "
               f"{mach['simd_doubles']} doubles x 2 = {peak:.1f} GFLOP/s "
               f"({scalar:.1f} scalar).")  # fmt: skip
    for label, method, per, gflops, threads in rate:
        out.append(f"- {label} {method}: {per:.0f} flop per agent-joint and evaluation "
                   f"(+2 sincos), {gflops:.2f} GFLOP/s on {threads} thread(s) = "
                   f"{gflops / threads / peak * 100:.1f} % of one core's peak "
                   f"({gflops / threads / scalar * 100:.0f} % of its scalar peak).")  # fmt: skip
    return "\n".join(out)


def summarize_extensions(channels, arm_rows, cold_arm):
    out = []
    fast, ref = channels[0], channels[1]
    out.append(f"- lossy.toml (10 s, sampled channels with bursty loss): rk4 "
               f"{fast['run_s']:.2f} s, "
               f"rk4-reference {ref['run_s']:.1f} s ({ref['run_s'] / fast['run_s']:.0f}x), "
               f"max |q1| difference {fast['error']:.1e} rad.")  # fmt: skip
    const, jit = channels[2], channels[3]
    out.append(f"- Ring N=100, 20 s, rk4 dt = 1 ms: {const['ns_per_agent_step']:.0f} ns per agent "
               f"and step with constant delays, {jit['ns_per_agent_step']:.0f} ns with jitter "
               f"channels ({jit['run_s'] / const['run_s']:.2f}x).")  # fmt: skip
    out.append("- Arms (rk4 dt = 1 ms; us per step and agent-joint; x one-joint kernel):")
    for r in arm_rows:
        out.append(f"  - {r['case']}, N={r['N']}, n={r['n']}, {r['method']}: {r['run_s']:.3g} s, "
                   f"{r['us_per_agent_joint']:.3g} us ({r['x_one_joint']:.1f}x)")  # fmt: skip
    out.append(f"- Cold compile of the arm kernel: {cold_arm:.0f} s.")
    return "\n".join(out)


def write_report(path, table, figures, mach, elapsed, args):
    options = (" --skip-100k" if args.skip_100k else "") + (" --quick" if args.quick else "")
    text = f"""# Benchmark: flexsync against jitcdde

Command: `python benchmarks/run.py{options}` \
({elapsed:.0f} s). Machine: {mach["model"]}, {mach["cpus"]} cores, {mach["mhz"]:.0f} MHz, \
{mach["platform"]}.

Errors: max |q1 - reference| over the samples (paper: every 0.5 s against jitcdde at 1e-11,
`benchmarks/peers/paper_reference_q1.csv`; rings: every 0.25 s against flexsync dp54 at
1e-11). jitcdde samples the same times. `run s`: best of several runs, wall clock, the
whole `simulate` call (Result included) for flexsync, `run()` for jitcdde. `compile s`:
jitcdde builds C code per problem; flexsync's kernels are compiled once per install
(cached by numba) for every problem, so 0 here; its one-off load per process and the
cold compile are given below. `x jitcdde run`: jitcdde's integration time over
flexsync's; `x jitcdde total`: jitcdde's compile + integration over flexsync's run
(paper: jitcdde's fastest run within {TARGET_ERROR:g} rad is the yardstick).

{table}

{figures}
"""
    path.write_text(text)


if __name__ == "__main__":
    main()
