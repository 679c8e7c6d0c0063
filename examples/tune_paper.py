"""Tune the paper's five gains for delays from 0 to 2.5 s, and write the report.

    python examples/tune_paper.py [OUT]        # default results/paper-tune (about 1 minute)

The worst certified rate of the paper's gains over these delays is 0.066 1/s (at 2.5
s); the tuned gains' is printed, with the confirmation by simulation at the worst delay
before and after. ``docs/images/tune_rate.png`` is the report's
``rate_against_delay.png``.
"""

import json
import sys

import numpy as np

import flexsync as fs
from flexsync import stability

out = sys.argv[1] if len(sys.argv) > 1 else "results/paper-tune"
result = fs.tune(fs.paper_scenario(2.5), delays=np.round(np.arange(0.0, 2.51, 0.1), 10))
paths = stability.tune_report(result, out)
summary = json.loads(paths["summary_json"].read_text())
print("tuned:", ", ".join(f"{k} = {v:.4g}" for k, v in result.gains.items()))
print(f"worst certified rate {result.worst_before:.4g} -> {result.worst_after:.4g} 1/s "
      f"({result.seconds:.0f} s, {result.evaluations} evaluations)")  # fmt: skip
for key, c in summary["confirmed_by_simulation"].items():
    print(f"{key}: at {c['delay']:g} s certified {c['rate']:.4g}, simulated {c['fitted']:.4g} 1/s")
print("written to", out)
