"""The ``flexsync`` command, run as a subprocess the way a user runs it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from conftest import on_a_terminal
from PIL import Image

import flexsync
from flexsync import cli, files

EXAMPLES = Path(flexsync.__file__).parent / "examples"
PAPER = EXAMPLES / "paper.toml"


def flexsync(*args, cwd=None, tty=False):
    """Run ``python -m flexsync.cli ARGS``; returns the CompletedProcess."""
    cmd = [sys.executable, "-m", "flexsync.cli", *map(str, args)]
    return subprocess.run(cmd, capture_output=True, text=True, cwd=cwd, timeout=300)


def arrays(path: Path) -> dict:
    with xr.open_dataset(path) as ds:
        return {k: v.values.copy() for k, v in ds.data_vars.items()} | {
            "time": ds["time"].values.copy()
        }


def test_run_writes_everything_and_repeats_bit_for_bit(tmp_path, capsys):
    out = tmp_path / "a"
    p = flexsync("run", PAPER, "--out", out, "--set", "simulation.t_end=0.5", "--json")
    assert p.returncode == 0, p.stderr
    summary = json.loads(p.stdout)
    assert summary["status"] == "success" and summary["t_end_s"] == 0.5
    assert "\x1b[" not in p.stdout  # no progress display when not on a terminal
    names = {
        "result.nc",
        "scenario.toml",
        "summary.json",
        "fig_standard.png",
        "fig_q1.png",
        "fig_e1.png",
        "fig_tracking.png",
    }
    assert {f.name for f in out.iterdir() if not f.name.startswith(".")} == names
    # hidden: the folder's lock and the record of what the run wrote
    assert {f.name for f in out.iterdir() if f.name.startswith(".")} == {
        ".lock",
        ".flexsync-run.json",
    }
    assert set(json.loads((out / ".flexsync-run.json").read_text())) == names
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["final_disagreement_rad"] == summary["final_disagreement_rad"]
    with xr.open_dataset(out / "result.nc") as ds:
        attrs = dict(ds.attrs)
    assert attrs["flexsync_version"] and attrs["seed"] == 0
    assert json.loads(attrs["overrides"]) == ["simulation.t_end=0.5"]
    assert attrs["source_file"] == str(PAPER)
    resolved = files.loads(attrs["scenario"])
    assert resolved.simulation["t_end"] == 0.5
    assert resolved.to_toml() == files.loads((out / "scenario.toml").read_text()).to_toml()

    # never overwritten without --force; nothing touched
    stamp = (out / "result.nc").stat().st_mtime_ns
    assert cli.main(["run", str(PAPER), "--out", str(out), "--set", "simulation.t_end=0.5"]) == 2
    assert "--force" in capsys.readouterr().err
    assert (out / "result.nc").stat().st_mtime_ns == stamp
    # the same file twice, and the resolved scenario it wrote: bit-identical arrays
    second = flexsync("run", PAPER, "--out", tmp_path / "b", "--set", "simulation.t_end=0.5")
    assert second.returncode == 0, second.stderr
    assert "paper, delay 0.5 s: success" in second.stdout
    third = flexsync("run", out / "scenario.toml", "--out", tmp_path / "c", "--quiet")
    assert third.returncode == 0 and third.stdout == ""
    a, b, c = (arrays(tmp_path / d / "result.nc") for d in "abc")
    assert a.keys() == b.keys() == c.keys()
    for k in a:
        assert np.array_equal(a[k], b[k]) and np.array_equal(a[k], c[k]), k
    time.sleep(0.01)
    forced = ["run", str(PAPER), "--out", str(out), "--set", "simulation.t_end=0.5", "--force"]
    assert cli.main(forced + ["--quiet"]) == 0
    assert (out / "result.nc").stat().st_mtime_ns != stamp
    assert not [f for f in out.iterdir() if f.name.endswith(".part")]


SCENARIO_EXAMPLES = sorted(
    p.stem for p in EXAMPLES.glob("*.toml") if "base" not in tomllib.loads(p.read_text())
)


@pytest.mark.parametrize("example", SCENARIO_EXAMPLES)
def test_every_example_runs(example, tmp_path, capsys):
    args = ["run", str(EXAMPLES / f"{example}.toml"), "--out", str(tmp_path), "--json"]
    assert cli.main(args + ["--set", "simulation.t_end=0.3"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["status"] == "success" and summary["t_end_s"] == 0.3
    assert (tmp_path / "result.nc").is_file() and (tmp_path / "fig_standard.png").is_file()


def test_bad_input_exits_2_without_traceback_and_writes_nothing(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(PAPER.read_text().replace("[0, 1], [1, 2], [2, 0]", "[0, 1], [1, 2], [2, 7]"))
    out = tmp_path / "out"
    p = flexsync("run", bad, "--out", out)
    assert p.returncode == 2
    assert "network.edges[2]: node 7 does not exist; agents are 0..2" in p.stderr
    assert f"{bad}:" in p.stderr and "Traceback" not in p.stderr
    assert not out.exists()
    p = flexsync("validate", bad, "--json", "--debug")
    assert p.returncode == 2 and "Traceback" in p.stderr
    errors = json.loads(p.stdout)["errors"]
    assert errors[0]["path"] == "network.edges[2]" and errors[0]["line"] is not None
    assert cli.main(["run", str(PAPER), "--set", "controller.lam1=fast", "--out", str(out)]) == 2
    assert "--set controller.lam1=fast: controller.lam1:" in capsys.readouterr().err
    assert not out.exists()
    assert cli.main(["run", str(tmp_path / "missing.toml")]) == 2
    assert "cannot read" in capsys.readouterr().err
    assert sorted(f.name for f in tmp_path.iterdir()) == ["bad.toml"]


def test_validate_schema_and_examples(tmp_path, capsys):
    p = flexsync("validate", PAPER)
    assert p.returncode == 0 and "valid" in p.stdout
    assert cli.main(["schema"]) == 0
    schema = json.loads(capsys.readouterr().out)
    assert schema["title"] == "flexsync scenario" and "robots" in schema["properties"]
    p = flexsync("examples")
    assert p.returncode == 0
    assert all(name in p.stdout for name in ("paper", "ring100", "random_network"))
    p = flexsync("examples", "paper", "ring100", "--copy", tmp_path / "ex")
    assert p.returncode == 0, p.stderr
    assert sorted(f.name for f in (tmp_path / "ex").iterdir()) == ["paper.toml", "ring100.toml"]
    assert (tmp_path / "ex" / "paper.toml").read_text() == PAPER.read_text()
    assert cli.main(["examples", "--copy", str(tmp_path / "ex")]) == 2
    assert "--force" in capsys.readouterr().err
    assert not (tmp_path / "ex" / "random_network.toml").exists()


def test_plot_and_info(tmp_path, capsys):
    out = tmp_path / "run"
    p = flexsync("run", PAPER, "--out", out, "--set", "simulation.t_end=0.4",
                 "--set", "output.figures=[]", "--quiet")  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert not list(out.glob("fig_*"))
    p = flexsync("plot", out / "result.nc", "--signals", "q1,e1,u", "--out", tmp_path / "figs",
                 "--formats", "png,svg")  # fmt: skip
    assert p.returncode == 0, p.stderr
    made = sorted(f.name for f in (tmp_path / "figs").iterdir())
    assert made == sorted(f"fig_{s}.{e}" for s in ("q1", "e1", "u") for e in ("png", "svg"))
    assert (
        cli.main(
            ["plot", str(out / "result.nc"), "--signals", "q1", "--out", str(tmp_path / "figs")]
        )
        == 2
    )
    assert "--force" in capsys.readouterr().err
    assert cli.main(["plot", str(out / "result.nc")]) == 0
    assert (out / "fig_standard.png").is_file()
    # Right after run, plot redraws the figures beside the result (the first thing a
    # user tries), with other signals or units.
    assert cli.main(["plot", str(out / "result.nc"), "--radians"]) == 0
    p = flexsync("info", out / "result.nc")
    assert p.returncode == 0 and "paper, delay 0.5 s" in p.stdout and "success" in p.stdout
    capsys.readouterr()
    assert cli.main(["info", str(out / "result.nc"), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["n_agents"] == 3 and info["overrides"][0] == "simulation.t_end=0.4"
    assert cli.main(["info", str(out / "result.nc"), "--scenario"]) == 0
    assert files.loads(capsys.readouterr().out).simulation["t_end"] == 0.4


def test_in_process_errors_of_plot_info_and_examples(tmp_path, capsys):
    junk = tmp_path / "junk.nc"
    junk.write_text("not netcdf")
    assert cli.main(["info", str(junk)]) == 2
    assert cli.main(["info", str(tmp_path / "none.nc")]) == 2
    assert cli.main(["plot", str(junk), "--signals", "speed"]) == 2
    assert cli.main(["plot", str(junk), "--formats", "gif"]) == 2
    assert cli.main(["examples", "nope"]) == 2
    assert cli.main(["run", str(PAPER), "--out", str(junk)]) == 2
    assert cli.main(["run", str(PAPER), "--set", "no-equals-sign"]) == 2
    err = capsys.readouterr().err
    assert f"{junk}: not a NetCDF file (a result is the result.nc of flexsync run)" in err
    assert "engine" not in err  # no backend hint of xarray's
    assert "speed" in err and "gif" in err
    assert "no bundled example nope" in err and "not a folder" in err and "KEY=VALUE" in err
    assert "Traceback" not in err
    assert sorted(f.name for f in tmp_path.iterdir()) == ["junk.nc"]


def test_reproduce_keeps_its_interface():
    p = flexsync("reproduce", "--help")
    assert p.returncode == 0
    for option in ("--out", "--t-end", "--dt"):
        assert option in p.stdout
    assert cli.build_parser().parse_args(["reproduce"]).out == "results/paper"


def test_progress_display_on_a_terminal(tmp_path):
    args = ["run", PAPER, "--out", tmp_path, "--set", "simulation.t_end=2",
            "--set", 'output.formats=["png", "pdf"]']  # fmt: skip
    status, text, err = on_a_terminal(args, env=dict(os.environ, COLUMNS="100"), timeout=60)
    assert status == 0, err
    assert "paper, delay 0.5 s: success" in text
    # What only the display shows (a run off a terminal prints the summary alone).
    assert "drawing fig_" in text or "writing result" in text, text[:2000]


def test_stages_display_in_process():
    """The display draws each stage, its count and a note beside it; disabled, nothing."""
    import io

    from rich.console import Console

    from flexsync.progress import Stages

    def drawn(enabled):
        out = io.StringIO()
        console = Console(file=out, force_terminal=True, width=120)
        with Stages(3, enabled=enabled, delay=0.0, console=console) as s:
            time.sleep(0.2)
            s.stage("one")
            s.advance()
            time.sleep(0.2)
            s.stage("two", done=2)
            s.aside("compiling the kernel")
            time.sleep(0.2)
        return out.getvalue()

    text = drawn(True)
    for part in ("one", "1/3", "two", "2/3", "two (compiling the kernel)"):
        assert part in text, (part, text[-400:])
    assert drawn(False) == ""


def test_a_diverging_run_is_written_and_exits_1(tmp_path, capsys):
    status = cli.main(
        ["run", str(PAPER), "--out", str(tmp_path), "--quiet", "--set", "simulation.dt=0.03",
         "--set", "simulation.t_end=10", "--set", "output.figures=[]"]
    )  # fmt: skip
    assert status == 1
    assert "diverged" in capsys.readouterr().err
    with xr.open_dataset(tmp_path / "result.nc") as ds:
        assert ds.attrs["status"] == "diverged"
    assert json.loads((tmp_path / "summary.json").read_text())["status"] == "diverged"


def test_arm_scenario_validates_runs_and_is_described(tmp_path, capsys):
    arms = EXAMPLES / "arms.toml"
    assert cli.main(["validate", str(arms)]) == 0
    assert "6 planar 2-link arms, 10 channels" in capsys.readouterr().out
    assert cli.main(["validate", str(arms), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["robot_type"] == "arm" and info["n_joints"] == 2
    assert info["solver"] == "rk4" and info["proposition"] == 2
    out = tmp_path / "run"
    args = ["run", str(arms), "--out", str(out), "--set", "simulation.t_end=0.1"]
    assert cli.main(args + ["--set", "output.figures=[]"]) == 0
    text = capsys.readouterr().out
    assert "6 two-link arms, delays in [0.1, 1] s: success" in text
    assert "6 planar 2-link arms, 10 channels" in text
    assert json.loads((out / "summary.json").read_text())["robot_type"] == "arm"
    assert files.loads((out / "scenario.toml").read_text()).scenario.plant == (
        files.load(arms).scenario.plant
    )
    assert cli.main(["info", str(out / "result.nc")]) == 0
    assert "x 6 planar 2-link arms" in capsys.readouterr().out
    assert cli.main(["info", str(out / "result.nc"), "--json"]) == 0
    meta = json.loads(capsys.readouterr().out)
    assert meta["robot_type"] == "arm" and (meta["n_agents"], meta["n_joints"]) == (6, 2)
    assert cli.main(["plot", str(out / "result.nc"), "--signals", "q1,u"]) == 0
    assert {p.name for p in out.glob("fig_*")} == {"fig_q1.png", "fig_u.png"}
    capsys.readouterr()
    # the animation takes the arms' geometry from the scenario stored in result.nc
    gif = out / "arms.gif"
    assert cli.main(["animate", str(out / "result.nc"), "--out", str(gif), "--fps", "50"]) == 0
    assert capsys.readouterr().out.strip() == str(gif)
    with Image.open(gif) as im:
        assert im.n_frames == 6  # t = 0, 0.02, ..., 0.1 s
    assert cli.main(["animate", str(out / "result.nc"), "--out", str(gif)]) == 2
    assert "refusing to overwrite" in capsys.readouterr().err
    assert cli.main(["animate", str(out / "result.nc"), "--out", str(out / "a.avi")]) == 2
    assert ".gif or .mp4" in capsys.readouterr().err


def test_validate_describes_baseline_controllers(capsys):
    assert cli.main(["validate", str(PAPER), "--json", "--set", 'controller={type="pd"}']) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["controller"] == "MotorPD" and info["proposition"] is None
    assert info["robot_type"] == "decoupled"


def test_tune_refuses_arms_with_exit_2(tmp_path, capsys):
    """(``flexsync stability`` and ``compare`` take arms: tests/test_cli_analysis.py.)"""
    command = "tune"
    args = [command, str(EXAMPLES / "arms.toml"), "--out", str(tmp_path / "out")]
    assert cli.main(args) == 2
    err = capsys.readouterr().err
    assert f"flexsync {command}: " in err and 'robots.type = "arm"' in err
    assert "Traceback" not in err and not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    "args, message",
    [
        (["run", PAPER, "--out", "{tmp}/afile/sub"], "afile is a file, not a folder"),
        (["compare", PAPER, "--t-end", "-1"], "--t-end: expected a number > 0, got -1"),
        (["info", "{tmp}"], "a folder, not a result file"),
        (["stability", PAPER, "--degree", "0", "--out", "{tmp}/st"], "--degree: expected a number"),
    ],
)
def test_bad_command_line_input_exits_2_and_writes_nothing(tmp_path, capsys, args, message):
    (tmp_path / "afile").write_text("")
    args = [str(a).format(tmp=tmp_path) for a in args]
    assert cli.main(args) == 2
    assert message in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]


def test_validate_checks_sweep_files_too(tmp_path, capsys):
    assert cli.main(["validate", str(EXAMPLES / "delay-sweep.toml")]) == 0
    assert "valid sweep 'delay sweep, paper network': 204 runs" in capsys.readouterr().out
    bad = tmp_path / "bad-sweep.toml"
    (tmp_path / "paper.toml").write_text(PAPER.read_text())  # its base
    text = (EXAMPLES / "delay-sweep.toml").read_text()
    bad.write_text(text.replace('path = "delays"', 'path = "delays"\nvalus = [1]', 1))
    assert 'path = "delays"' in text
    assert cli.main(["validate", str(bad)]) == 2
    assert "valus" in capsys.readouterr().err


def test_output_cut_short_by_the_reader_exits_quietly():
    """`flexsync schema | head`: the reader closes the pipe early (a wide indent makes the
    schema larger than the pipe's buffer)."""
    cmd = [sys.executable, "-m", "flexsync.cli", "schema", "--indent", "60"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.read(100)
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == 0 and err == ""


def test_run_on_a_sweep_file_points_to_sweep(capsys):
    sweep_file = EXAMPLES / "delay-sweep.toml"
    assert cli.main(["run", str(sweep_file)]) == 2
    err = capsys.readouterr().err
    assert f"is a sweep file: run it with `flexsync sweep {sweep_file}`" in err
    assert err.count("\n") == 1  # one line, not the schema errors of a scenario file


@pytest.mark.parametrize(
    "command", [["run", str(PAPER)], ["reproduce"], ["compare", str(PAPER), "--t-end", "1"]]
)
def test_an_unwritable_out_is_refused_before_any_work(command, tmp_path, capsys):
    """A folder that cannot be created (under /proc, or a 300-character name) exits 2
    naming it, before the simulation; nothing is left behind."""
    for out in (Path("/proc/flexsync-test"), tmp_path / ("x" * 300)):
        assert cli.main([*command, "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert f"--out {out}: cannot write there" in err
        assert not os.path.exists(out)  # (Path.exists raises for a name too long)
    assert list(tmp_path.iterdir()) == []


def run_args(out, *extra):
    return ["run", str(PAPER), "--out", str(out), "--quiet", "--set", "simulation.t_end=0.3",
            *extra]  # fmt: skip


def test_a_second_command_writing_to_the_same_folder_is_refused(tmp_path, capsys):
    from flexsync._atomic import FolderLock

    out = tmp_path / "run"
    out.mkdir()
    with FolderLock(out):  # as a run (or a sweep) in another process holds it
        assert cli.main(run_args(out)) == 2
        assert "another flexsync command is writing there" in capsys.readouterr().err
    assert [p.name for p in out.iterdir()] == [".lock"]
    assert cli.main(run_args(out)) == 0


def test_temporaries_of_a_killed_writer_are_removed_by_the_next_run(tmp_path, monkeypatch):
    out = tmp_path / "run"
    out.mkdir()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()  # a pid that no longer runs
    stale = out / f".result.csv.{dead.pid}.part"
    stale.write_bytes(b"x" * 1000)
    live = out / f".notes.txt.{os.getpid()}.part"  # a writer still running: kept
    live.write_text("busy")
    renamed = []
    replace = os.replace

    def record(src, dst):
        renamed.append(Path(src).name)
        return replace(src, dst)

    monkeypatch.setattr(os, "replace", record)
    assert cli.main(run_args(out, "--set", "output.csv=true", "--set", "output.figures=[]")) == 0
    assert not stale.exists() and live.exists()
    # each output written under one temporary name (result.csv's was doubled before)
    assert ".result.csv" in {name.split(".part")[0].rsplit(".", 1)[0] for name in renamed}
    assert all(name.count(".part") == 1 for name in renamed), renamed


def test_force_replaces_exactly_what_the_previous_run_wrote(tmp_path):
    out = tmp_path / "run"
    assert cli.main(run_args(out, "--set", 'output.figures=["q1", "e1"]')) == 0
    (out / "notes.txt").write_text("mine")
    assert (out / "fig_e1.png").exists()
    assert cli.main(run_args(out, "--set", 'output.figures=["q1"]', "--force")) == 0
    assert not (out / "fig_e1.png").exists()  # the previous run's, no longer asked for
    assert (out / "fig_q1.png").exists() and (out / "notes.txt").read_text() == "mine"
