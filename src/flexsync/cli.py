"""The ``flexsync`` command line.

Exit status: 0 success; 1 the simulation diverged or an unexpected error; 2 bad input
(an invalid scenario file or override, a bad argument, an output that exists without
``--force``); 130 interrupted. Problems are reported without a traceback unless
``--debug`` is given.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import sys
import tempfile
from pathlib import Path

from flexsync._atomic import FolderLock, atomic_write, remove_leftovers

__all__ = ["main", "build_parser", "UsageError"]

EXIT_OK, EXIT_FAILED, EXIT_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130


class UsageError(Exception):
    """Bad command-line input (exit status 2)."""


# ---------------------------------------------------------------------------
# reproduce (from the core issue)


def _reproduce(args: argparse.Namespace) -> int:
    from flexsync.reproduce import reproduce_paper

    _check_out_dir(Path(args.out))
    out = reproduce_paper(args.out, t_end=args.t_end, dt=args.dt)
    print(f"Section V reproduced in {args.out}:")
    for path in out["files"]:
        print(f"  {path}")
    return 0


# ---------------------------------------------------------------------------
# run / validate / schema


def _load(args: argparse.Namespace):
    """The scenario file ``args.file``, or the one a result file keeps (a rerun)."""
    from flexsync import files

    if not _is_netcdf(args.file):
        return files.load(args.file, overrides=args.set or None)
    from flexsync.provenance import rerun_text

    _, attrs = _open_result(args.file)
    try:
        text = rerun_text(attrs, args.file)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    return files.loads(text, overrides=args.set or None, source=args.file,
                       default_name=Path(args.file).stem)  # fmt: skip


def _is_netcdf(path: str) -> bool:
    """Whether ``path`` is a file that starts as NetCDF 3 or 4 (HDF5) files do."""
    try:
        with open(path, "rb") as f:
            signature = f.read(8)
    except OSError:
        return False
    return signature.startswith((b"CDF\x01", b"CDF\x02", b"\x89HDF\r\n\x1a\n"))


def _planned(out: Path, output) -> list[Path]:
    """The files ``run`` will write, in order."""
    paths = []
    if output.result:
        paths.append(out / "result.nc")
    if output.scenario:
        paths.append(out / "scenario.toml")
    if output.summary:
        paths.append(out / "summary.json")
    if output.csv:
        paths.append(out / "result.csv")
    paths += _figure_paths(out, output.figures, output.formats)
    return paths


def _figure_paths(out: Path, figures, formats) -> list[Path]:
    return [out / f"fig_{name}.{fmt}" for name in figures for fmt in formats]


def _refuse_overwrite(paths: list[Path], force: bool) -> None:
    existing = [str(p) for p in paths if p.exists()]
    if existing and not force:
        shown = ", ".join(existing[:5]) + (
            f" and {len(existing) - 5} more" if len(existing) > 5 else ""
        )
        raise UsageError(f"refusing to overwrite {shown}; pass --force to replace")


def _check_out_dir(out: Path) -> None:
    """Refuse an output folder that cannot hold files, before any work is done: it
    exists as a file, lies below a file, or cannot be created or written (no leftovers:
    folders made for the check are removed again)."""
    missing = []
    try:
        if out.exists() and not out.is_dir():
            raise UsageError(f"--out {out}: exists and is not a folder")
        above = next((p for p in out.parents if p.exists()), None)
        if above is not None and not above.is_dir():
            raise UsageError(f"--out {out}: {above} is a file, not a folder")
        missing = [p for p in (out, *out.parents) if not p.exists()]  # innermost first
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as exc:
        raise UsageError(f"--out {out}: cannot write there ({exc.strerror or exc})") from exc
    finally:
        for p in missing:
            with contextlib.suppress(OSError):
                p.rmdir()


def _check_positive(**options) -> None:
    """Refuse option values that must be > 0 (``None``: not given)."""
    for name, value in options.items():
        if value is not None and not value > 0:
            raise UsageError(f"--{name.replace('_', '-')}: expected a number > 0, got {value:g}")


def _run(args: argparse.Namespace) -> int:
    from flexsync import files

    is_file = Path(args.file).is_file() and not _is_netcdf(args.file)
    if is_file and _is_sweep(files.load_document(args.file)):
        raise UsageError(f"{args.file} is a sweep file: run it with `flexsync sweep {args.file}`")
    run = _load(args)
    out = Path(args.out) if args.out else _default_out(args.file)
    _check_out_dir(out)
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    try:
        with FolderLock(out):
            return _run_into(args, run, out)
    except BlockingIOError:
        raise UsageError(f"--out {out}: another flexsync command is writing there") from None
    finally:  # a folder made for a run that wrote nothing goes again
        if created and {p.name for p in out.iterdir()} <= {FolderLock.NAME}:
            shutil.rmtree(out)


def _default_out(file: str) -> Path:
    """``results/<file name>`` for a scenario file; for a result file, whose name is
    usually ``result.nc``, ``results/<its folder>-rerun``."""
    path = Path(file)
    if _is_netcdf(file):
        return Path("results") / f"{path.resolve().parent.name or path.stem}-rerun"
    return Path("results") / path.stem


#: The files a run wrote into its folder, by name (what --force may replace).
_WRITTEN = ".flexsync-run.json"
#: Where a run with ``[output] spill`` keeps its records while it writes its outputs.
_RECORDS = ".flexsync-records"


def _run_into(args: argparse.Namespace, run, out: Path) -> int:
    """``flexsync run`` into ``out``, which this process has locked."""
    from flexsync import files
    from flexsync.progress import Stages

    remove_leftovers(out)
    planned = _planned(out, run.output)
    _refuse_overwrite(planned, args.force)
    show = not (args.quiet or args.json) and sys.stdout.isatty()
    sc = run.scenario
    n_stages = 1 + len(planned)
    with Stages(n_stages, enabled=show) as progress:
        progress.stage(
            f"simulating {sc.n_agents} robots, {sc.graph.n_edges} channels to "
            f"t = {run.simulation['t_end']:g} s"
        )
        shutil.rmtree(out / _RECORDS, ignore_errors=True)  # a killed run's records
        spill = out / _RECORDS if run.output.spill else None
        if spill is not None:
            spill.mkdir()
        try:
            try:
                result = run.simulate(throw=False, spill=spill)
            except (ValueError, TypeError) as exc:
                raise files.ScenarioFileError(
                    [files.Issue("simulation", str(exc))], run.source
                ) from exc
            progress.advance()
            written = _write_outputs(result, run, out, args.set or [], progress)
        finally:
            if spill is not None:
                shutil.rmtree(spill, ignore_errors=True)
    _record_outputs(out, written, replace=args.force)
    summary = _summary(result, run, written)
    if args.json:
        print(json.dumps(summary, indent=2))
    elif not args.quiet:
        print(_summary_text(summary, result, out, written))
    if not result.ok:
        print(f"error: {result.message}", file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK


def _write_outputs(result, run, out: Path, overrides, progress) -> list[Path]:
    written = []
    _write_each(result, run, out, overrides, progress, run.output, written)
    return written


def _record_outputs(out: Path, written: list[Path], *, replace: bool) -> None:
    """Record the files of ``out`` that runs wrote. With ``replace`` (``--force``) the
    outputs of the runs before that this one did not write again (a figure no longer
    asked for) are removed, and never another file; else they are kept."""
    record = out / _WRITTEN
    names = {p.name for p in written}
    before = set(json.loads(record.read_text())) if record.exists() else set()
    if replace:
        for name in before - names:
            (out / name).unlink(missing_ok=True)
    else:
        names |= {name for name in before if (out / name).exists()}
    atomic_write(record, lambda tmp: tmp.write_text(json.dumps(sorted(names))))


def _write_each(result, run, out, overrides, progress, output, written) -> None:
    from flexsync import files
    from flexsync.result import write_netcdf

    if output.result:
        progress.stage("writing result.nc")
        ds = files.result_dataset(result, overrides=overrides)
        written.append(write_netcdf(ds, out / "result.nc", output.precision))
        progress.advance()
    if output.scenario:
        progress.stage("writing scenario.toml")
        path = out / "scenario.toml"
        files.atomic_write_text(path, run.to_toml(header=_header(run, overrides)))
        written.append(path)
        progress.advance()
    if output.summary:
        progress.stage("writing summary.json")
        text = json.dumps(_summary(result, run, None), indent=2) + "\n"
        path = out / "summary.json"
        files.atomic_write_text(path, text)
        written.append(path)
        progress.advance()
    if output.csv:
        progress.stage("writing result.csv")
        written.append(result.to_csv(out / "result.csv"))
        progress.advance()
    if output.figures:
        written += _figures(
            result, out, output.figures, output.formats, output.degrees, progress=progress
        )


def _header(run, overrides) -> str:
    from flexsync import __version__

    lines = [f"Resolved by flexsync {__version__}: every value explicit."]
    if run.source:
        lines.append(
            f"From {run.source}" + (f" with --set {' '.join(overrides)}" if overrides else "")
        )
    return "\n".join(lines)


def _figures(result, out: Path, figures, formats, degrees: bool, *, progress=None) -> list[Path]:
    from flexsync import plots

    paths = []
    for name in figures:
        if progress is not None:
            progress.stage(f"drawing fig_{name}")
        if name == "standard":
            fig = plots.standard_figure(result, degrees=degrees)
        else:
            label = plots.SIGNALS[name][0]
            fig = plots.panels([(result, name, label)], degrees=degrees)
        paths += plots.save(fig, out / f"fig_{name}", formats)
        if progress is not None:
            for _ in formats:
                progress.advance()
    return paths


def _summary(result, run, written) -> dict:
    from flexsync import __version__, metrics
    from flexsync.files import robot_type

    out = {
        "scenario": run.scenario.name,
        "status": result.status,
        "message": result.message,
        "robot_type": robot_type(run.scenario),
        "n_agents": run.scenario.n_agents,
        "n_joints": run.scenario.n_joints,
        "n_channels": run.scenario.graph.n_edges,
        "max_delay_s": run.scenario.max_delay,
        "delays": _delays_text(run.scenario),
        "seed": run.seed,
        "flexsync_version": __version__,
        "wall_s": float(result.stats.get("wall_s", float("nan"))),
        "n_steps": int(result.stats.get("n_steps", 0)),
    }
    out.update(metrics.summary(result, tol=run.output.settling_tol))
    if written is not None:
        out["files"] = [str(p) for p in written]
    return _json_safe(out)


def _json_safe(value):
    """NaN and infinities as null, so that the output is strict JSON."""
    if isinstance(value, float):
        return value if value == value and abs(value) != float("inf") else None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_json_safe(v) for v in value]
    return value


def _drift_text(drift) -> str:
    from flexsync.metrics import DRIFT_TOL

    if drift is None:
        return "-"
    worst = max(abs(v) for v in drift)
    verdict = "drifting: the robots agree but move together" if worst > DRIFT_TOL else "none"
    return f"{worst:.3g} rad/s at the end ({verdict})"


def _missing_eps(result, not_recorded: str) -> str:
    """Why the summary has no control error: not recorded, or a law without one (the
    baselines and users' laws define no eps)."""
    return "not defined by this law" if "eps" in result.recorded else not_recorded


def _summary_text(s: dict, result, out: Path, written) -> str:
    settle_key = next(k for k in s if k.startswith("settling_time_"))
    pct = settle_key.removeprefix("settling_time_").removesuffix("pct_s")
    settle = s[settle_key]
    peaks = s["peak_effort_Nm"]
    not_recorded = "not recorded (output.record)"
    if peaks is None:
        peak = not_recorded
    else:
        worst = max(range(len(peaks)), key=peaks.__getitem__)
        peak = f"{peaks[worst]:.3g} N m (robot {worst + 1})"
    eps = s["final_eps_norm"]
    consensus = ", ".join(f"{v:.6g}" for v in s["consensus_value_rad"])
    rows = [
        ("robots", f"{_robots_text(s)}, {s['n_channels']} channels"),
        ("delays", s["delays"]),
        (
            "horizon",
            f"t = {s['t_end_s']:g} s, {s['n_steps']} steps in {s['wall_s']:.2f} s",
        ),
        (
            "disagreement",
            f"{s['final_disagreement_rad']:.3g} rad (initial {s['initial_disagreement_rad']:.3g})",
        ),
        (f"settling ({pct} %)", "not settled" if settle is None else f"{settle:.3g} s"),
        ("consensus value", f"{consensus} rad"),
        ("drift", _drift_text(s.get("consensus_drift_rad_s"))),
        ("peak |u|", peak),
        ("final |eps|", f"{eps:.3g}" if eps is not None else _missing_eps(result, not_recorded)),
    ]
    width = max(len(k) for k, _ in rows)
    lines = [f"{s['scenario']}: {s['status']}" + ("" if result.ok else f" ({s['message']})")]
    lines += [f"  {k:<{width}}  {v}" for k, v in rows]
    lines.append(f"wrote {out}{os.sep}: " + ", ".join(p.name for p in written))
    return "\n".join(lines)


def _robots_text(info: dict) -> str:
    """``"3 robots x 1 joint(s)"`` or ``"6 planar 2-link arms"``, from ``robot_type``,
    ``n_agents`` and ``n_joints``."""
    if info.get("robot_type") == "arm":
        return f"{info['n_agents']} planar {info['n_joints']}-link arms"
    return f"{info['n_agents']} robots x {info['n_joints']} joint(s)"


def _delays_text(sc) -> str:
    """How the scenario's channels delay, in a few words."""
    if sc.channels is None:
        return f"delays up to {sc.max_delay:g} s"
    kinds = sorted({type(ch).__name__ for ch in sc.channels if ch is not None})
    return f"{', '.join(kinds)} channels"


def _controller_text(sc) -> str:
    proposition = getattr(sc.controller, "proposition", None)
    return f"Proposition {proposition}" if proposition else type(sc.controller).__name__


def _validate(args: argparse.Namespace) -> int:
    from flexsync import files
    from flexsync.files import robot_type

    if _is_sweep(files.load_document(args.file)):
        return _validate_sweep(args)
    run = _load(args)
    sc = run.scenario
    if args.resolved:
        print(run.to_toml(), end="")
        return EXIT_OK
    sim = run.simulation
    info = {
        "ok": True,
        "file": args.file,
        "scenario": sc.name,
        "robot_type": robot_type(sc),
        "n_agents": sc.n_agents,
        "n_joints": sc.n_joints,
        "n_channels": sc.graph.n_edges,
        "max_delay_s": sc.max_delay,
        "controller": type(sc.controller).__name__,
        "proposition": getattr(sc.controller, "proposition", None),
        "t_end_s": sim["t_end"],
        "dt_s": sim["dt"],
        "solver": sim["solver"],
    }
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        print(
            f"{args.file}: valid. {sc.name!r}: {_robots_text(info)}, "
            f"{sc.graph.n_edges} channels, {_delays_text(sc)}, {_controller_text(sc)}; "
            f"t_end = {sim['t_end']:g} s, dt = {sim['dt']:g} s, solver {sim['solver']}"
        )
    return EXIT_OK


def _is_sweep(document: dict) -> bool:
    """A sweep file has a ``base`` and ``axes`` (docs/sweeps.md); a scenario file has
    neither."""
    return "base" in document or "axes" in document


def _validate_sweep(args: argparse.Namespace) -> int:
    from flexsync.sweeps import load_sweep

    if args.set or args.resolved:
        raise UsageError(f"--set and --resolved take scenario files; {args.file} is a sweep file")
    plan = load_sweep(args.file)
    info = {
        "ok": True,
        "file": args.file,
        "sweep": plan.name,
        "n_runs": plan.n_runs,
        "dims": dict(zip(plan.dims, plan.shape, strict=True)),
    }
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        dims = " x ".join(f"{d} ({n})" for d, n in info["dims"].items())
        print(f"{args.file}: valid sweep {plan.name!r}: {plan.n_runs} runs over {dims}")
    return EXIT_OK


def _schema(args: argparse.Namespace) -> int:
    from flexsync import files

    print(json.dumps(files.json_schema(), indent=args.indent))
    return EXIT_OK


# ---------------------------------------------------------------------------
# plot / info


def _open_result(path: str):
    """The result and its dataset attributes, or a UsageError."""
    import xarray as xr

    from flexsync.result import load_result

    p = Path(path)
    if p.is_dir():
        raise UsageError(f"{path}: a folder, not a result file (result.nc)")
    if not p.is_file():
        raise UsageError(f"{path}: no such file")
    if not _is_netcdf(path):
        raise UsageError(f"{path}: not a NetCDF file (a result is the result.nc of flexsync run)")
    try:
        with xr.open_dataset(p) as ds:
            attrs = dict(ds.attrs)
        result = load_result(p)
    except Exception as exc:  # noqa: BLE001 - any reader failure means "not a result"
        raise UsageError(
            f"{path}: not a flexsync result file ({type(exc).__name__}: {exc})"
        ) from exc
    return result, attrs


def _plot(args: argparse.Namespace) -> int:
    from flexsync import files

    names = (
        [s.strip() for s in args.signals.split(",") if s.strip()] if args.signals else ["standard"]
    )
    allowed = ("standard",) + files.SIGNAL_NAMES
    bad = [s for s in names if s not in allowed]
    if bad:
        raise UsageError(f"--signals: unknown {', '.join(bad)}; choose from {', '.join(allowed)}")
    formats = [f.strip() for f in args.formats.split(",") if f.strip()]
    bad = [f for f in formats if f not in files.FIGURE_FORMATS]
    if bad or not formats:
        raise UsageError(
            f"--formats: expected some of {', '.join(files.FIGURE_FORMATS)}, got {args.formats!r}"
        )
    result, _ = _open_result(args.result)
    names = _drawable(result, names, explicit=bool(args.signals))
    out = Path(args.out) if args.out else Path(args.result).parent
    _check_out_dir(out)
    # Beside the result, its figures are made from it: drawn again, nothing is lost.
    _refuse_overwrite(_figure_paths(out, names, formats), args.force or args.out is None)
    out.mkdir(parents=True, exist_ok=True)
    paths = _figures(result, out, names, formats, not args.radians)
    for p in paths:
        print(p)
    return EXIT_OK


def _drawable(result, names: list[str], *, explicit: bool) -> list[str]:
    """The figures ``names`` that ``result`` holds the variables for. Asked for by name,
    one it cannot draw is an error; the default (the standard figure) falls back to
    the signals it recorded."""
    from flexsync.plots import NEEDS

    held = set(result.recorded)
    missing = {n: [v for v in NEEDS[n] if v not in held] for n in names}
    if explicit:
        bad = [f"{n!r} needs {' and '.join(v)}" for n, v in missing.items() if v]
        if bad:
            raise UsageError(
                f"--signals: {'; '.join(bad)}, which the run did not record (the result "
                f"holds {', '.join(result.recorded)})"
            )
        return names
    if not any(missing.values()):
        return names
    return [n for n, needs in NEEDS.items() if n != "standard" and held.issuperset(needs)]


def _animate(args: argparse.Namespace) -> int:
    from flexsync import animation, files

    result, attrs = _open_result(args.result)
    if result.q2 is None:
        raise UsageError(f"{args.result}: an animation draws the motors too, but the run did not "
                         "record q2 (output.record)")  # fmt: skip
    out = Path(args.out) if args.out else Path(args.result).with_name("animation.gif")
    if out.suffix not in (".gif", ".mp4"):
        raise UsageError(f"--out: expected a .gif or .mp4 file, got {str(out)!r}")
    _check_out_dir(out.parent)
    _refuse_overwrite([out], args.force)
    _check_positive(fps=args.fps, speed=args.speed)
    plant = None
    text = attrs.get("scenario")
    if text and str(text).lstrip().startswith("#"):
        plant = files.loads(str(text)).scenario.plant  # the geometry of arms
    out.parent.mkdir(parents=True, exist_ok=True)
    from flexsync.progress import Stages

    with Stages(1, enabled=sys.stdout.isatty()) as shown:
        written = animation.animate(
            result, out, plant=plant, fps=args.fps, speed=args.speed,
            progress=lambda done, total: shown.stage("drawing frames", done=done, total=total),
        )  # fmt: skip
    print(written)
    return EXIT_OK


def _info(args: argparse.Namespace) -> int:
    from flexsync import metrics
    from flexsync.citations import cite
    from flexsync.provenance import rerun_text

    if args.result is None:
        if not args.cite:
            raise UsageError("flexsync info needs a result file (or --cite alone)")
        cite()
        return EXIT_OK
    result, attrs = _open_result(args.result)
    if args.cite:
        cite(result)
        return EXIT_OK
    if args.scenario:
        try:
            text = rerun_text(attrs, args.result)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        print(text, end="" if str(text).endswith("\n") else "\n")
        return EXIT_OK
    T, N, n = result.q1.shape
    meta = {
        "file": args.result,
        "scenario": attrs.get("scenario_name"),
        "robot_type": _robot_type_attr(attrs),
        "status": result.status,
        "message": result.message,
        "flexsync_version": attrs.get("flexsync_version"),
        "versions": {k: attrs.get(f"{k}_version") for k in ("numba", "numpy", "python")},
        "platform": attrs.get("platform"),
        "created": attrs.get("created"),
        "seed": _plain_attr(attrs.get("seed")),
        "source_file": attrs.get("source_file"),
        "overrides": json.loads(attrs.get("overrides", "[]") or "[]"),
        "n_times": T,
        "n_agents": N,
        "n_joints": n,
        "t_start_s": float(result.t[0]),
        "t_end_s": float(result.t[-1]),
        "stats": {k: _plain_attr(v) for k, v in result.stats.items()},
        "summary": metrics.summary(result),
    }
    meta = _json_safe(meta)
    if args.json:
        print(json.dumps(meta, indent=2))
        return EXIT_OK
    s = meta["summary"]
    lines = [
        f"{args.result}",
        f"  scenario          {meta['scenario']}",
        f"  status            {meta['status']} ({meta['message']})",
        f"  written by        flexsync {meta['flexsync_version']}, seed {meta['seed']}"
        + (f", {meta['created']}" if meta["created"] else ""),
        "  with              "
        + ", ".join(f"{k} {v}" for k, v in meta["versions"].items() if v)
        + (f" on {meta['platform']}" if meta["platform"] else ""),
        f"  source            {meta['source_file'] or '-'}"
        + (f" with --set {' '.join(meta['overrides'])}" if meta["overrides"] else ""),
        f"  shape             {T} times x "
        + _robots_text({"robot_type": meta["robot_type"], "n_agents": N, "n_joints": n}),
        f"  time              {meta['t_start_s']:g} .. {meta['t_end_s']:g} s",
        f"  solver            {meta['stats'].get('solver', '?')}, dt = "
        f"{meta['stats'].get('dt', float('nan')):g} s, {meta['stats'].get('n_steps', '?')} steps",
        f"  disagreement      {s['final_disagreement_rad']:.3g} rad at the end "
        f"(initial {s['initial_disagreement_rad']:.3g})",
        "  variables         " + ", ".join(result.recorded),
        f"  (flexsync info {args.result} --scenario prints the resolved scenario, "
        "--cite the references; flexsync run it --out DIR reruns it)",
    ]
    print("\n".join(lines))
    return EXIT_OK


def _robot_type_attr(attrs: dict) -> str | None:
    """``robots.type`` of the resolved scenario a result file keeps, if it keeps one."""
    import tomllib

    try:
        robots = tomllib.loads(str(attrs.get("scenario", ""))).get("robots", {})
    except tomllib.TOMLDecodeError:
        return None
    kind = robots.get("type", "decoupled" if robots else None)
    return kind if isinstance(kind, str) else None


def _plain_attr(value):
    if hasattr(value, "item"):
        return value.item()
    return value


# ---------------------------------------------------------------------------
# examples


def _examples_dir():
    from importlib.resources import files as resources

    return resources("flexsync") / "examples"


def bundled_examples() -> dict[str, object]:
    """``{name: resource}`` of the example scenario files shipped with flexsync."""
    folder = _examples_dir()
    return {
        p.name.removesuffix(".toml"): p
        for p in sorted(folder.iterdir(), key=lambda p: p.name)
        if p.name.endswith(".toml")
    }


def _examples(args: argparse.Namespace) -> int:
    import tomllib

    found = bundled_examples()
    names = args.names or list(found)
    unknown = [n for n in names if n.removesuffix(".toml") not in found]
    if unknown:
        raise UsageError(f"no bundled example {', '.join(unknown)}; there are {', '.join(found)}")
    chosen = {n.removesuffix(".toml"): found[n.removesuffix(".toml")] for n in names}
    if args.copy is None:
        width = max(len(n) for n in chosen)
        for name, res in chosen.items():
            text = res.read_text(encoding="utf-8")
            try:
                desc = tomllib.loads(text).get("description", "")
            except tomllib.TOMLDecodeError:
                desc = ""
            print(f"{name:<{width}}  {desc.splitlines()[0] if desc else ''}")
        print("\nCopy them with: flexsync examples --copy DIR  (then: flexsync run DIR/NAME.toml)")
        return EXIT_OK
    out = Path(args.copy)
    _check_out_dir(out)
    targets = {name: out / f"{name}.toml" for name in chosen}
    _refuse_overwrite(list(targets.values()), args.force)
    out.mkdir(parents=True, exist_ok=True)
    from flexsync.files import atomic_write_text

    for name, target in targets.items():
        atomic_write_text(target, chosen[name].read_text(encoding="utf-8"))
        print(target)
    return EXIT_OK


# ---------------------------------------------------------------------------
# sweep / sweep-report


def _sweep(args: argparse.Namespace) -> int:
    from flexsync.sweeps import (
        ProgressBar,
        SweepError,
        SweepExecutionError,
        load_sweep,
        read_rows,
    )
    from flexsync.sweeps import run as run_sweep

    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers: expected a positive integer, got {args.workers}")
    if args.batch_size is not None and args.batch_size < 1:
        raise UsageError(f"--batch-size: expected a positive integer, got {args.batch_size}")
    if args.workers is not None and args.scheduler:
        raise UsageError("--workers starts a local cluster; it cannot go with --scheduler")
    plan = load_sweep(args.file)
    out = Path(args.out) if args.out else Path("sweeps") / Path(args.file).stem
    show = not (args.quiet or args.json)
    if show:
        print(
            f"{plan.name}: {plan.n_runs} runs ({' x '.join(map(str, plan.shape)) or '1'} over "
            f"{', '.join(plan.dims) or 'no axis'}) into {out}",
            file=sys.stderr,
        )
    try:
        with ProgressBar(plan.n_runs, tty=None if show else False) as bar:
            stats = run_sweep(
                plan,
                out,
                scheduler=args.scheduler,
                workers=args.workers,
                batch_size=args.batch_size,
                progress=bar if show else None,
            )
    except SweepExecutionError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except SweepError as exc:
        raise UsageError(str(exc)) from exc
    except KeyboardInterrupt:
        try:
            stored = len(read_rows(out))
        except Exception:  # noqa: BLE001 - interrupted before the first batch was written
            stored = 0
        print(
            f"interrupted: {stored} of {plan.n_runs} runs are stored in {out}; the same "
            "command resumes from there",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    if args.json:
        print(json.dumps(_json_safe({"out": str(out), **stats.to_dict()}), indent=2))
    elif not args.quiet:
        print(stats.text())
        bad = read_rows(out).query("status != 'success'") if stats.failed else None
        if bad is not None and len(bad):
            print(f"failed runs (first of {len(bad)}):")
            for _, r in bad.head(5).iterrows():
                print(f"  run {r['run']}: {r['status']}: {str(r['message'])[:150]}")
        print(f"results in {out}{os.sep}; tables and figures: flexsync sweep-report {out}")
    return EXIT_OK if stats.complete else EXIT_FAILED


def _sweep_report(args: argparse.Namespace) -> int:
    from flexsync.sweep_report import report
    from flexsync.sweeps import SweepError

    formats = [f.strip() for f in args.formats.split(",") if f.strip()]
    bad = [f for f in formats if f not in ("png", "pdf", "svg")]
    if bad or not formats:
        raise UsageError(f"--formats: expected some of png, pdf, svg, got {args.formats!r}")
    try:
        written, text = report(args.dir, args.out, formats=formats, x=args.x, y=args.y)
    except SweepError as exc:
        raise UsageError(str(exc)) from exc
    print(text)
    for p in written:
        print(p)
    return EXIT_OK


def _one_joint_only(run, command: str, reason: str) -> None:
    """Refuse a scenario of planar arms for a command that knows one-joint robots only."""
    from flexsync.files import robot_type

    kind = robot_type(run.scenario)
    if kind != "decoupled":
        raise UsageError(f'flexsync {command}: {reason}; {run.source} has robots.type = "{kind}"')


def _linearised_run(args: argparse.Namespace, command: str):
    """The scenario of ``flexsync stability`` (robots or arms) or ``tune`` (robots), and
    its output folder (checked)."""
    run = _load(args)
    if command == "tune":
        _one_joint_only(run, command, "the gain design knows one-joint robots only")
    out = Path(args.out or f"results/{Path(args.file).stem}-{command}")
    _check_out_dir(out)
    return run, out


#: The delay chart of ``flexsync stability`` by default: for one-joint robots, and for
#: arms (one analysis of the six-arm demo takes about 4 s: two eigenproblems of size 1140
#: and 1680).
_DELAYS, _ARM_DELAYS = "0:5:0.1", "0:2:0.25"


def _stability(args: argparse.Namespace) -> int:
    from flexsync import stability
    from flexsync.files import robot_type
    from flexsync.progress import Stages

    run, out = _linearised_run(args, "stability")
    _check_positive(degree=args.degree, n_roots=args.n_roots)
    delays = args.delays or (_ARM_DELAYS if robot_type(run.scenario) == "arm" else _DELAYS)
    created = not out.exists()
    show = not args.json and sys.stdout.isatty()
    try:
        with Stages(1, enabled=show) as progress:
            paths = stability.stability_report(
                run.scenario, delays=delays, out_dir=out, degree=args.degree,
                n_roots=args.n_roots, gains=False if args.no_gain_map else None,
                progress=lambda done, total, what: progress.stage(what, done=done, total=total),
            )  # fmt: skip
    except ValueError as exc:
        if created and out.is_dir() and not any(out.iterdir()):
            out.rmdir()
        raise UsageError(str(exc).replace("n_roots", "--n-roots")) from exc
    if args.json:
        print(Path(paths["summary_json"]).read_text())
    else:
        print(_stability_text(json.loads(Path(paths["summary_json"]).read_text())))
        print(f"stability of {run.scenario.name} written to {out}:")
        for p in paths.values():
            print(f"  {p}")
    return EXIT_OK


def _stability_text(summary: dict) -> str:
    """The figures that matter of a stability summary: stability, rate, root; margin."""
    r = summary["report"]
    delays = ", ".join(f"{d:g}" for d in r["delays_s"]) or "none"
    re, im = r["dominant_root"]
    lines = [
        f"delays {delays} s: {'stable' if r['stable'] else 'NOT stable'}; convergence rate "
        f"{r['rate_per_s']:.4g} 1/s (2 % in {r['settling_time_2pct_s']:.3g} s), dominant "
        f"root {re:.4g} {'+-' if im else '+'} {abs(im):.4g}i",
    ]
    margin = summary.get("delay_margin_s")
    searched = summary.get("delay_margin_searched_up_to_s")
    if margin is not None:
        lines.append(f"delay margin (one delay on every channel): {margin:.4g} s")
    elif searched is not None:
        lines.append(f"delay margin: none found up to {searched:g} s")
    return "\n".join(lines)


def _parse_bounds(text: str | None) -> dict:
    """``lam1=0.1:5,b1=0:2`` -> ``{"lam1": (0.1, 5.0), "b1": (0.0, 2.0)}``."""
    out = {}
    for item in (text or "").split(","):
        if not item.strip():
            continue
        name, _, pair = item.partition("=")
        low, sep, high = pair.partition(":")
        try:
            out[name.strip()] = (float(low), float(high))
        except ValueError:
            sep = ""
        if not sep:
            raise UsageError(f"--bounds: {item.strip()!r} must read NAME=LOW:HIGH, e.g. lam1=0.1:5")
    return out


def _tune(args: argparse.Namespace) -> int:
    from flexsync import stability
    from flexsync.progress import Stages

    run, out = _linearised_run(args, "tune")
    _check_positive(starts=args.starts, samples=args.samples)
    gains = None if args.gains is None else tuple(g.strip() for g in args.gains.split(","))
    show = not args.json and sys.stdout.isatty()
    try:
        delays = stability.parse_delays(args.delays)
        samples = ()
        if args.model_error is not None:
            samples = stability.model_error_samples(
                run.scenario, args.model_error, args.samples, seed=args.seed
            )
        with Stages(1, enabled=show) as progress:
            result = stability.tune(
                run.scenario, gains, delays=delays, bounds=_parse_bounds(args.bounds),
                n_starts=args.starts, seed=args.seed, torque_limit=args.torque_limit,
                samples=samples,
                simulation=run.simulation,
                progress=lambda done, total, what: progress.stage(what, done=done, total=total),
            )  # fmt: skip
            paths = stability.tune_report(
                result, out, simulation={"dt": run.simulation.get("dt", 1e-3)},
                progress=lambda done, total, what: progress.stage(what, done=done, total=total),
            )  # fmt: skip
    except ValueError as exc:
        raise UsageError(str(exc)) from exc
    if args.json:
        print(Path(paths["summary_json"]).read_text())
        return EXIT_OK
    gains_text = ", ".join(f"{k} = {v:.4g}" for k, v in result.gains.items())
    print(
        f"tuned {gains_text}\nworst certified rate over delays {delays[0]:g} to {delays[-1]:g} s: "
        f"{result.worst_before:.4g} -> {result.worst_after:.4g} 1/s "
        f"({result.seconds:.0f} s, {result.evaluations} evaluations)"
    )
    print(f"design of {run.scenario.name} written to {out}:")
    for path in paths.values():
        print(f"  {path}")
    return EXIT_OK


def _compare(args: argparse.Namespace) -> int:
    from flexsync import compare

    run = _load(args)
    known = compare.default_controllers(run.scenario)
    names = list(known) if args.controllers is None else [
        n.strip() for n in args.controllers.split(",") if n.strip()
    ]  # fmt: skip
    unknown = [n for n in names if n not in known]
    if unknown or not names:
        raise UsageError(f"--controllers: expected names from {sorted(known)}, got {unknown}")
    _check_positive(t_end=args.t_end)
    out = Path(args.out or f"results/{Path(args.file).stem}-compare")
    _check_out_dir(out)
    sim = dict(run.simulation)  # the file's solver and tolerances too
    if args.t_end is not None:
        sim["t_end"] = args.t_end
    runs = compare.compare(run.scenario, {n: known[n] for n in names}, **sim)
    written = compare.write_comparison(runs, out, title=run.scenario.name)
    print(compare.markdown_table(compare.comparison_table(runs), run.scenario.name))
    for p in written:
        print(p)
    return EXIT_OK


# ---------------------------------------------------------------------------
# cache


def _cache(args: argparse.Namespace) -> int:
    from flexsync.solvers import compiled

    if args.action == "clear":
        n, size = compiled.clear_cache()
        print(f"removed {n} cached kernel files ({size / 1e6:.1f} MB); the next run compiles")
        return EXIT_OK
    info = compiled.cache_info()
    if args.json:
        print(json.dumps(info, indent=2))
        return EXIT_OK
    print(f"flexsync {info['flexsync']}, numba {info['numba']}, kernel source {info['source']}")
    for folder in info["folders"]:
        print(f"cache folder: {folder}")
    print(f"size: {info['bytes'] / 1e6:.1f} MB")
    width = max(map(len, info["kernels"]), default=0)
    for name, done in info["kernels"].items():
        state = {True: "compiled", False: "not compiled", None: "unknown"}[done]
        print(f"  {name:<{width}}  {state}")
    return EXIT_OK


# ---------------------------------------------------------------------------
# parser and entry point


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand."""
    parser = argparse.ArgumentParser(
        prog="flexsync",
        description="Consensus of networked flexible-joint robots over delayed channels.",
        epilog="Exit status: 0 ok, 1 simulation failed, 2 bad input, 130 interrupted.",
    )
    parser.add_argument("--version", action="store_true", help="print the version and exit")
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument(
        "--debug", action="store_true", default=argparse.SUPPRESS, help="show tracebacks"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    rep = sub.add_parser(
        "reproduce",
        help="reproduce the paper's Section V (Figures 2-6, summary tables)",
        parents=[common],
    )
    rep.add_argument("--out", default="results/paper", help="output folder (default: %(default)s)")
    rep.add_argument("--t-end", type=float, default=40.0, help="horizon [s] (default: 40)")
    rep.add_argument("--dt", type=float, default=1e-3, help="RK4 step [s] (default: 0.001)")
    rep.set_defaults(func=_reproduce)

    overrides = argparse.ArgumentParser(add_help=False)
    overrides.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        default=[],
        help="change a value by its dotted path, e.g. --set controller.lam1=2 --set "
        "delays=0.3 --set network.edges[2]=[1,0] (values are TOML; repeatable)",
    )
    run = sub.add_parser(
        "run",
        help="run a scenario file (or rerun a result.nc): result.nc, summary.json, figures",
        parents=[common, overrides],
        description="Validate and simulate a scenario file; write result.nc (with the "
        "resolved scenario), scenario.toml, summary.json and the figures to --out. Given "
        "a result file (result.nc, or one written by Result.to_netcdf), rerun the "
        "scenario it keeps: bit-identical on the same machine.",
    )
    run.add_argument("file", help="scenario file (TOML), or a result file to rerun")
    run.add_argument(
        "--out",
        help="output folder (default: results/<file name>; for a result file "
        "results/<its folder>-rerun)",
    )
    run.add_argument("--force", action="store_true", help="overwrite existing outputs")
    run.add_argument("--quiet", action="store_true", help="no progress display, no summary")
    run.add_argument("--json", action="store_true", help="print the summary as JSON")
    run.set_defaults(func=_run)

    val = sub.add_parser(
        "validate",
        help="check a scenario file without running it",
        parents=[common, overrides],
    )
    val.add_argument("file", help="scenario file (TOML)")
    val.add_argument("--json", action="store_true", help="print the result as JSON")
    val.add_argument(
        "--resolved", action="store_true", help="print the resolved scenario (every value explicit)"
    )
    val.set_defaults(func=_validate)

    sch = sub.add_parser("schema", help="print the JSON Schema of scenario files", parents=[common])
    sch.add_argument("--indent", type=int, default=2, help="JSON indentation (default: 2)")
    sch.set_defaults(func=_schema)

    plo = sub.add_parser("plot", help="draw figures from a result.nc", parents=[common])
    plo.add_argument("result", help="a result.nc written by flexsync run")
    plo.add_argument(
        "--signals",
        help="comma-separated: standard, q1, q2, e1, tracking, eps1, eps2, u (default: standard)",
    )
    plo.add_argument("--out", help="output folder (default: the result's folder)")
    plo.add_argument(
        "--formats", default="png", help="comma-separated: png, pdf, svg (default: png)"
    )
    plo.add_argument("--radians", action="store_true", help="angles in radians (default: degrees)")
    plo.add_argument(
        "--force",
        action="store_true",
        help="overwrite existing figures in --out (beside the result they are always redrawn)",
    )
    plo.set_defaults(func=_plot)

    ani = sub.add_parser(
        "animate", help="animate the robots of a result.nc (GIF or MP4)", parents=[common]
    )
    ani.add_argument("result", help="a result.nc written by flexsync run")
    ani.add_argument("--out", help="output .gif or .mp4 (default: animation.gif beside it)")
    ani.add_argument("--fps", type=float, default=20.0, help="frames per second (default: 20)")
    ani.add_argument(
        "--speed", type=float, default=1.0, help="simulated seconds per second (default: 1)"
    )
    ani.add_argument("--force", action="store_true", help="overwrite an existing file")
    ani.set_defaults(func=_animate)

    inf = sub.add_parser("info", help="describe a result.nc", parents=[common])
    inf.add_argument(
        "result", nargs="?", help="a result.nc written by flexsync run or Result.to_netcdf"
    )
    inf.add_argument("--json", action="store_true", help="print as JSON")
    inf.add_argument(
        "--scenario", action="store_true", help="print the resolved scenario it was run from"
    )
    inf.add_argument(
        "--cite",
        action="store_true",
        help="print the references the result depends on (every one without a result)",
    )
    inf.set_defaults(func=_info)

    exa = sub.add_parser(
        "examples", help="list or copy the bundled example scenarios", parents=[common]
    )
    exa.add_argument("names", nargs="*", help="examples to list or copy (default: all)")
    exa.add_argument("--copy", metavar="DIR", help="copy them into DIR")
    exa.add_argument("--force", action="store_true", help="overwrite existing files in DIR")
    exa.set_defaults(func=_examples)

    swp = sub.add_parser(
        "sweep",
        help="run a sweep or Monte Carlo study on Dask (resumable)",
        parents=[common],
        description="Run every member of a sweep file (docs/sweeps.md) on a local Dask "
        "cluster or an existing one; store one row per run in --out as it finishes. Run "
        "it again with the same --out to finish an interrupted sweep.",
    )
    swp.add_argument("file", help="sweep file (TOML)")
    swp.add_argument("--out", help="output folder (default: sweeps/<file name>)")
    swp.add_argument(
        "--scheduler", metavar="ADDR", help="address of a running Dask scheduler (tcp://...)"
    )
    swp.add_argument(
        "--workers", type=int, help="workers of the local cluster (default: one per core)"
    )
    swp.add_argument(
        "--batch-size", type=int, help="runs per task (default: about 2 s of work per task)"
    )
    swp.add_argument("--quiet", action="store_true", help="no progress display, no summary")
    swp.add_argument("--json", action="store_true", help="print the summary as JSON")
    swp.set_defaults(func=_sweep)

    rpt = sub.add_parser(
        "sweep-report",
        help="tables and figures of a sweep folder",
        parents=[common],
        description="Summary tables, settling-time heatmap, settling time and final "
        "disagreement against delay, and a map of the failed runs.",
    )
    rpt.add_argument("dir", help="a folder written by flexsync sweep")
    rpt.add_argument("--out", help="where to write (default: DIR/report)")
    rpt.add_argument(
        "--formats", default="png,pdf", help="comma-separated: png, pdf, svg (default: png,pdf)"
    )
    rpt.add_argument("--x", help="column on the x axis of the heatmap (default: chosen)")
    rpt.add_argument("--y", help="column on the y axis of the heatmap (default: chosen)")
    rpt.set_defaults(func=_sweep_report)

    stb = sub.add_parser(
        "stability",
        help="characteristic roots, rate and delay chart of a scenario's closed loop",
        parents=[common, overrides],
    )
    stb.add_argument("file", help="scenario file (TOML)")
    stb.add_argument(
        "--delays",
        help="common delays to chart, START:STOP:STEP [s] (default 0:5:0.1; arms 0:2:0.25)",
    )
    stb.add_argument("--degree", type=int, default=None, help="discretisation degree")
    stb.add_argument(
        "--n-roots", type=int, default=None, help="roots to compute (needed for large networks)"
    )
    stb.add_argument(
        "--no-gain-map", action="store_true", help="skip the gain map (the slowest part)"
    )
    stb.add_argument("--out", help="output folder (default: results/<file>-stability)")
    stb.add_argument("--json", action="store_true", help="print the report as JSON")
    stb.set_defaults(func=_stability)

    tun = sub.add_parser(
        "tune",
        help="design gains that maximise the worst certified rate over delays; report",
        parents=[common, overrides],
    )
    tun.add_argument("file", help="scenario file (TOML)")
    tun.add_argument(
        "--gains",
        help="gains to design, comma-separated (default: lam1,lam2,kd1,kd2 and, under "
        "Proposition 2, b1)",
    )
    tun.add_argument(
        "--delays", default="0:2.5:0.1", help="common delays of the worst case, START:STOP:STEP [s]"
    )
    tun.add_argument("--bounds", help="NAME=LOW:HIGH,... (default: a tenth to ten times each gain)")
    tun.add_argument("--starts", type=int, default=3, help="optimiser starts (default 3)")
    tun.add_argument("--seed", type=int, default=0, help="seed of the random starts")
    tun.add_argument(
        "--model-error", type=float, default=None,
        help="robust design: plants with inertias and damping off by up to this fraction",
    )  # fmt: skip
    tun.add_argument(
        "--samples", type=int, default=4, help="plant samples of --model-error (default 4)"
    )
    tun.add_argument(
        "--torque-limit", type=float, default=None,
        help="largest motor torque max|u| [N m], checked by simulating the file's run",
    )  # fmt: skip
    tun.add_argument("--out", help="output folder (default: results/<file>-tune)")
    tun.add_argument("--json", action="store_true", help="print the summary as JSON")
    tun.set_defaults(func=_tune)

    cmp_ = sub.add_parser(
        "compare",
        help="run a scenario with the paper's controller and baselines; table and figures",
        parents=[common, overrides],
    )
    cmp_.add_argument("file", help="scenario file (TOML)")
    cmp_.add_argument(
        "--controllers",
        help="comma-separated, from: the file's law (paper, rigid, pd or a custom law's class "
        "name), paper, rigid, pd (default: all)",
    )
    cmp_.add_argument("--t-end", type=float, default=None, help="horizon [s] (default: file's)")
    cmp_.add_argument("--out", help="output folder (default: results/<file>-compare)")
    cmp_.set_defaults(func=_compare)

    exp = sub.add_parser(
        "explore",
        help="an interactive explorer in the browser (needs the explore extra)",
        parents=[common],
        description="Serve a page on this machine where the delay, gains, law, network, "
        "robots, channels and solver can be changed and the run, its disagreement with "
        "the certified rate, the torques, the characteristic roots, the network and the "
        'robots are redrawn live. Needs: pip install "flexsync[explore]".',
    )
    exp.add_argument(
        "file", nargs="?", help="scenario file to start from (default: the paper experiment)"
    )
    exp.add_argument("--port", type=int, default=None, help="TCP port (default: a free one)")
    exp.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to listen on (default: %(default)s; any other warns: there is no login)",
    )
    exp.add_argument("--no-browser", action="store_true", help="do not open a browser")
    exp.set_defaults(func=_explore)

    cch = sub.add_parser(
        "cache",
        help="where the compiled kernels are cached, which are compiled; clear them",
        parents=[common],
        description="The simulation kernels compile on first use (about 15 s for RK4) and "
        "are cached on disk. 'info' says where and which; 'clear' removes them all (the "
        "remedy for a cache that a crash or a copy left broken).",
    )
    cch.add_argument("action", choices=("info", "clear"), help="what to do")
    cch.add_argument("--json", action="store_true", help="print the information as JSON")
    cch.set_defaults(func=_cache)
    return parser


# ---------------------------------------------------------------------------
# explore (issue 22): the app lives in flexsync.explore


def _explore(args: argparse.Namespace) -> int:
    from flexsync import explore

    try:
        explore.require()
    except explore.MissingExtra as exc:
        raise UsageError(str(exc)) from None
    if args.port is not None and not 0 < args.port < 65536:
        raise UsageError(f"--port must be in 1..65535, got {args.port}")
    try:
        explore.serve(args.file, host=args.host, port=args.port, open_browser=not args.no_browser)
    except OSError as exc:
        raise UsageError(str(exc)) from None
    return EXIT_OK


def _announce_compiles() -> None:
    """On a terminal, show on the progress display when a first run compiles."""
    import logging

    from flexsync.progress import CompileNotice

    logger = logging.getLogger("flexsync.compile")
    if not any(isinstance(h, CompileNotice) for h in logger.handlers):
        logger.addHandler(CompileNotice())
        logger.setLevel(logging.INFO)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``flexsync`` console script; returns the exit status."""
    os.environ.setdefault("MPLBACKEND", "Agg")  # it writes figures to files, never shows one
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.version:
        from flexsync import __version__

        print(__version__)
        return EXIT_OK
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_INPUT
    debug = getattr(args, "debug", False)
    json_out = getattr(args, "json", False)
    if sys.stdout.isatty() and not (json_out or getattr(args, "quiet", False)):
        _announce_compiles()
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # the reader went away (flexsync schema | head): stop quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_OK
    except Exception as exc:
        from flexsync.files import ScenarioFileError

        if isinstance(exc, ScenarioFileError):
            print(f"error: {exc.report()}", file=sys.stderr)
            if json_out:
                print(
                    json.dumps({"ok": False, "errors": [i.to_dict() for i in exc.issues]}, indent=2)
                )
            status = EXIT_INPUT
        elif isinstance(exc, UsageError):
            print(f"error: {exc}", file=sys.stderr)
            status = EXIT_INPUT
        else:
            print(f"error: {type(exc).__name__}: {exc}", file=sys.stderr)
            if not debug:
                print("(run again with --debug for the traceback)", file=sys.stderr)
            status = EXIT_FAILED
        if debug:
            import traceback

            traceback.print_exc()
        return status


if __name__ == "__main__":
    sys.exit(main())
