"""What recording costs: a ring of 10,000 robots over 20 s on dp54 (rtol = atol = 3e-6).

    python benchmarks/recording.py            # about 2 minutes
    python benchmarks/recording.py --repeat 5

Each case runs in a fresh process (its peak resident memory, ``VmHWM``, is the
process's own; Linux), the cases interleaved ``--repeat`` times; the table gives the
median simulation time (``Result.stats["wall_s"]``), the ratio to the run with
outputs every second, the median peak memory and the size of ``result.nc`` (float64
and float32). Prints a Markdown table; the kernels must be compiled already (run it
twice if the first reports compile time).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile

_CASE = """
import json, os, sys
import flexsync as fs
every, record, path = float(sys.argv[1]), json.loads(sys.argv[2]), sys.argv[3]
r = fs.simulate(fs.ring_scenario(10_000), t_end=20.0, dt=every, solver="dp54", rtol=3e-6,
                atol=3e-6, record=record)
# VmHWM: this process's own peak (ru_maxrss would keep the parent's across fork and exec)
peak = int(next(x for x in open("/proc/self/status") if x.startswith("VmHWM")).split()[1]) * 1024
sizes = {}
for precision in ("float64", "float32"):
    r.to_netcdf(path, precision=precision)
    sizes[precision] = os.path.getsize(path)
print(json.dumps(dict(wall=r.stats["wall_s"], peak=peak, sizes=sizes, rhs=r.stats["n_rhs"])))
"""

CASES = {
    "outputs every 1 s, everything": (1.0, None),
    "outputs every 10 ms, everything": (0.01, None),
    "outputs every 10 ms, q1 only": (0.01, ["q1"]),
    "outputs every 10 ms, q1 and u": (0.01, ["q1", "u"]),
}


def measure(every: float, record, path: str) -> dict:
    proc = subprocess.run(
        [sys.executable, "-c", _CASE, str(every), json.dumps(record), path],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    runs: dict[str, list[dict]] = {name: [] for name in CASES}
    with tempfile.TemporaryDirectory() as tmp:
        measure(1.0, None, f"{tmp}/warm.nc")  # loads the kernels once
        for _ in range(args.repeat):
            for name, (every, record) in CASES.items():
                runs[name].append(measure(every, record, f"{tmp}/result.nc"))
    base = statistics.median(r["wall"] for r in runs[next(iter(CASES))])
    print("| case | simulation [s] | vs 1 s outputs | evaluations | peak memory [GB] "
          "| result.nc float64 / float32 [MB] |")  # fmt: skip
    print("|---|---|---|---|---|---|")
    for name, rs in runs.items():
        wall = statistics.median(r["wall"] for r in rs)
        peak = statistics.median(r["peak"] for r in rs) / 1e9
        s64, s32 = (rs[0]["sizes"][p] / 1e6 for p in ("float64", "float32"))
        print(f"| {name} | {wall:.2f} | {wall / base:.2f} | {rs[0]['rhs']} | {peak:.2f} "
              f"| {s64:.0f} / {s32:.0f} |")  # fmt: skip


if __name__ == "__main__":
    main()
