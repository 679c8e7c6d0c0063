"""Speed of the stability analysis and of the gain design, against the issue's targets.

    python benchmarks/stability_speed.py                    # this tree (about 3 minutes)
    python benchmarks/stability_speed.py --baseline 4621258 # and that commit, same run

Every case runs in a fresh process (the median of a few calls after one warm-up call,
the command line once, the design once). With ``--baseline REV`` the analysis cases
also run on a ``git worktree`` of ``REV``, in the same run, and the table gives the
ratios. Prints a Markdown table; installs nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_TIMED = """
import json, statistics, time
import numpy as np
import flexsync as fs
from flexsync import stability
from flexsync.sweeps import load_sweep
from pathlib import Path
paper = fs.paper_scenario(2.5)
mc = load_sweep(Path(fs.__file__).parent / "examples" / "monte-carlo.toml").derive(25).scenario
def call():
    {call}
call()
times = []
for _ in range({repeat}):
    t = time.perf_counter(); call(); times.append(time.perf_counter() - t)
print(json.dumps(dict(seconds=statistics.median(times))))
"""

#: label -> (call, repeats, target [s])
CASES = {
    "one analysis, paper network (T = 2.5 s)": ("stability.analyse(paper)", 11, 0.05),
    "6 x 6 gain map (lam1 x b1), paper network": (
        "stability.gain_map(paper, values_a=np.linspace(0.5, 3, 6), values_b=np.linspace(0, 1, 6))",
        3,
        2.0,
    ),
    "one analysis, 12 robots with 28 distinct delays": ("stability.analyse(mc)", 3, 1.0),
}

_TUNE = """
import json, time
import numpy as np
import flexsync as fs
t = time.perf_counter()
r = fs.tune(fs.paper_scenario(2.5), delays=np.round(np.arange(0, 2.51, 0.1), 10))
print(json.dumps(dict(seconds=time.perf_counter() - t, before=r.worst_before,
                      after=r.worst_after, evaluations=r.evaluations, gains=r.gains)))
"""


def _python(code: str, env: dict) -> dict:
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, check=True)  # fmt: skip
    return json.loads(out.stdout.strip().splitlines()[-1])


def _command(src: Path, env: dict) -> float:
    """Wall time of ``flexsync stability examples/paper.toml`` (start-up included)."""
    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        subprocess.run([sys.executable, "-m", "flexsync.cli", "stability",
                        str(ROOT / "examples" / "paper.toml"), "--out", out],
                       env=env, check=True, capture_output=True)  # fmt: skip
        return time.perf_counter() - start


def measure(src: Path) -> dict[str, float]:
    env = dict(os.environ, PYTHONPATH=str(src), MPLBACKEND="Agg")
    out = {}
    for label, (call, repeat, _) in CASES.items():
        out[label] = _python(_TIMED.format(call=call, repeat=repeat), env)["seconds"]
        print(f"  {src}: {label}: {out[label]:.4g} s", file=sys.stderr, flush=True)
    out["`flexsync stability examples/paper.toml`"] = _command(src, env)
    return out


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--baseline", help="a commit to compare the analysis against")
    args = parser.parse_args(argv)
    targets = {label: target for label, (_, _, target) in CASES.items()}
    targets["`flexsync stability examples/paper.toml`"] = 10.0
    new = measure(ROOT / "src")
    old = None
    if args.baseline:
        with tempfile.TemporaryDirectory() as tmp:
            base = Path(tmp) / "baseline"
            subprocess.run(["git", "worktree", "add", "--detach", str(base), args.baseline],
                           cwd=ROOT, check=True, capture_output=True)  # fmt: skip
            try:
                old = measure(base / "src")
            finally:
                subprocess.run(["git", "worktree", "remove", "--force", str(base)], cwd=ROOT,
                               check=False, capture_output=True)  # fmt: skip
                shutil.rmtree(base, ignore_errors=True)
    head = (
        f"| case | target [s] | this tree [s] |{f' {args.baseline} [s] | ratio |' if old else ''}"
    )
    print(head)
    print("|---|---|---|" + ("---|---|" if old else ""))
    for label, seconds in new.items():
        row = f"| {label} | {targets[label]:g} | {seconds:.3g} |"
        if old:
            row += f" {old[label]:.3g} | {seconds / old[label]:.3f} |"
        print(row)
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"))
    tune = _python(_TUNE, env)
    print(
        f"| `fs.tune`: five gains over 26 delays (0 to 2.5 s), 3 starts | 60 | "
        f"{tune['seconds']:.3g} |" + (" | |" if old else "")
    )
    print(
        f"\nTuned worst certified rate {tune['before']:.4g} -> {tune['after']:.4g} 1/s in "
        f"{tune['evaluations']} evaluations; gains "
        + ", ".join(f"{k} = {v:.4g}" for k, v in tune["gains"].items())
    )


if __name__ == "__main__":
    main()
