"""`flexsync stability` and `flexsync compare`, run as a user runs them."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

import flexsync

PAPER = Path(flexsync.__file__).parent / "examples" / "paper.toml"


def run_cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "flexsync.cli", *args], capture_output=True, text=True
    )


def test_stability_command_writes_the_report(tmp_path):
    done = run_cli("stability", str(PAPER), "--delays", "0:1:0.5", "--out", str(tmp_path))
    assert done.returncode == 0, done.stderr
    # what matters, printed before the file names
    assert (
        "delays 0.5 s: stable; convergence rate 1.394 1/s (2 % in 2.81 s), dominant root "
        "-1.394 +- 0.3994i" in done.stdout
    )
    assert "delay margin" in done.stdout
    report = json.loads((tmp_path / "stability.json").read_text())
    # The decay fitted from a long simulation at 0.5 s is 1.3932 1/s (docs/stability.md;
    # test_stability checks the fit): the spectrum's 1.3938 is 0.04 % above it.
    assert report["report"]["rate_per_s"] == pytest.approx(1.3932, rel=1e-3)
    for stem in ("spectrum", "rate_against_delay", "gain_map"):
        assert (tmp_path / f"{stem}.png").exists() and (tmp_path / f"{stem}.pdf").exists()


def test_stability_command_rejects_bad_delays(tmp_path):
    done = run_cli("stability", str(PAPER), "--delays", "5:0:x", "--out", str(tmp_path))
    assert done.returncode == 2
    assert "delays" in done.stderr and "Traceback" not in done.stderr
    # A range too large to chart is refused before any work (it used to need 6.9 EiB).
    huge = run_cli("stability", str(PAPER), "--delays", "0:1e9:1e-9", "--out", str(tmp_path))
    assert huge.returncode == 2 and "Traceback" not in huge.stderr
    assert "give 1e+18 delays, more than 10,000" in huge.stderr


def test_compare_command_writes_table_and_figure(tmp_path):
    done = run_cli("compare", str(PAPER), "--t-end", "5", "--out", str(tmp_path))
    assert done.returncode == 0, done.stderr
    rows = {r["controller"]: r for r in json.loads((tmp_path / "comparison.json").read_text())}
    assert set(rows) == {"paper", "rigid", "pd"}
    assert rows["paper"]["status"] == "success"
    # The table's numbers are those of the scenario run directly with each controller.
    from flexsync import compare, files, metrics

    run = files.load(PAPER)
    sim = dict(run.simulation, t_end=5.0)
    for name, controller in compare.default_controllers(run.scenario).items():
        res = flexsync.simulate(run.scenario.replace(controller=controller), **sim)
        row = rows[name]
        assert row["final_disagreement_rad"] == float(metrics.disagreement(res)[-1]), name
        assert row["peak_effort_Nm"] == float(metrics.peak_effort(res).max()), name
        assert row["rms_effort_Nm"] == float(metrics.rms_effort(res).max()), name
        assert row["peak_deflection_rad"] == float(metrics.peak_deflection(res).max()), name
    assert (tmp_path / "comparison.png").exists() and (tmp_path / "comparison.md").exists()
    bad = run_cli("compare", str(PAPER), "--controllers", "paper,magic", "--out", str(tmp_path))
    assert bad.returncode == 2 and "magic" in bad.stderr


def test_compare_takes_arm_files(tmp_path):
    """The arms of examples/arms.toml under the paper's law and the two baselines, on
    the compiled arm kernel; the rows are those of the runs made directly."""
    arms = PAPER.with_name("arms.toml")
    done = run_cli("compare", str(arms), "--t-end", "2", "--out", str(tmp_path))
    assert done.returncode == 0, done.stderr
    rows = {r["controller"]: r for r in json.loads((tmp_path / "comparison.json").read_text())}
    assert set(rows) == {"paper", "rigid", "pd"}
    from flexsync import compare, files, metrics

    run = files.load(arms)
    for name, controller in compare.default_controllers(run.scenario).items():
        res = flexsync.simulate(
            run.scenario.replace(controller=controller), **dict(run.simulation, t_end=2.0)
        )
        assert rows[name]["status"] == res.status == "success", name
        assert rows[name]["final_disagreement_rad"] == float(metrics.disagreement(res)[-1])


def test_compare_runs_the_files_solver(tmp_path):
    """stiff_joints.toml runs on ros34pw2, with outputs every 0.01 s: RK4 at that step
    (what compare used to run, whatever the file said) diverges on its stiff joints."""
    stiff = PAPER.with_name("stiff_joints.toml")
    done = run_cli("compare", str(stiff), "--t-end", "2", "--out", str(tmp_path))
    assert done.returncode == 0, done.stderr
    rows = json.loads((tmp_path / "comparison.json").read_text())
    assert [r["status"] for r in rows] == ["success"] * 3


def test_bundled_comparison_study_runs(tmp_path):
    done = subprocess.run(
        [sys.executable, str(Path(__file__).parents[1] / "examples" / "compare_baselines.py"),
         str(tmp_path)], capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    text = (tmp_path / "comparison.md").read_text()
    assert text.count("| rigid (link) | diverged |") == 8  # non-collocated: always unstable
    assert text.count("| paper | success |") == 8


def test_stability_command_can_skip_the_gain_map(tmp_path):
    done = run_cli(
        "stability", str(PAPER), "--delays", "0.5", "--no-gain-map", "--out", str(tmp_path)
    )
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "spectrum.png").exists() and not list(tmp_path.glob("gain_map.*"))


def test_comparison_table_says_not_settled_instead_of_nan():
    from flexsync import compare

    nan = float("nan")
    row = dict(controller="pd", status="success", final_disagreement_rad=0.149,
               settling_time_2pct_s=nan, consensus_drift_rad_s=1e-5, peak_effort_Nm=0.5,
               rms_effort_Nm=0.1, peak_deflection_rad=0.01)  # fmt: skip
    failed = dict(row, controller="rigid", status="diverged", final_disagreement_rad=nan)
    drifting = dict(row, controller="rigid (motor)", settling_time_2pct_s=13.8,
                    consensus_drift_rad_s=0.0146)  # fmt: skip
    text = compare.markdown_table([row, failed, drifting])
    assert "| pd | success | 0.149 | not settled | 1e-05 | 0.5 | 0.1 | 0.01 |" in text
    assert "| rigid | diverged | - | - |" in text and "nan" not in text
    assert "| rigid (motor) | success | 0.149 | drifting (13.8) | 0.0146 |" in text


def test_stability_command_takes_arms_and_tune_refuses_them(tmp_path):
    """The six-arm demo's certificate from the command line: the rate of
    ``stability.analyse`` on the file's scenario (0.676 1/s at the mean initial link
    angles), its chart and figures; the gain design stays one-joint only."""
    from flexsync import files, stability

    arms = PAPER.parent / "arms.toml"
    out = tmp_path / "stab"
    done = run_cli("stability", str(arms), "--delays", "0:1:0.5", "--no-gain-map", "--out",
                   str(out))  # fmt: skip
    assert done.returncode == 0, done.stderr
    summary = json.loads((out / "stability.json").read_text())
    want = stability.analyse(files.load(arms).scenario)
    assert summary["report"]["rate_per_s"] == pytest.approx(want.rate, rel=1e-9)
    assert summary["chart"]["delays_s"] == [0.0, 0.5, 1.0]
    assert "convergence rate 0.6759 1/s" in done.stdout
    for stem in ("spectrum", "rate_against_delay"):
        assert (out / f"{stem}.png").exists()
    tune = run_cli("tune", str(arms), "--out", str(tmp_path / "tune"))
    assert tune.returncode == 2 and "one-joint robots only" in tune.stderr
