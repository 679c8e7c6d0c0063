"""The output folder of a sweep: manifest, Parquet parts, trajectories; reading it back."""

from __future__ import annotations

import json
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from flexsync import files
from flexsync._atomic import FolderLock
from flexsync.sweeps.definition import Sweep, canonical_json, infer_type
from flexsync.sweeps.errors import SweepError
from flexsync.sweeps.spec import FORMAT_VERSION, METRICS, SCENARIO_COLUMNS

_MANIFEST = "manifest.json"
PARTS = "parts"
_TRAJ = "trajectories"
_SESSIONS = "sessions.jsonl"


def _arrow_schema(plan: Sweep):
    import pyarrow as pa

    kinds = {
        "float64": pa.float64(),
        "int64": pa.int64(),
        "bool": pa.bool_(),
        "string": pa.string(),
        "json": pa.string(),
    }
    cols = [("run", pa.int64())]
    cols += [(p, kinds[t]) for p, t in plan.column_types().items()]
    cols += [("status", pa.string()), ("message", pa.string())]
    cols += [(m, pa.float64()) for m in METRICS]
    cols += [(c, kinds[t]) for c, t in SCENARIO_COLUMNS]
    cols += [
        ("t_reached_s", pa.float64()),
        ("n_steps", pa.int64()),
        ("sim_wall_s", pa.float64()),
        ("wall_s", pa.float64()),
        ("worker", pa.string()),
    ]
    return pa.schema(cols)


def _manifest(plan: Sweep) -> dict:
    from flexsync import __version__

    return {
        "format": "flexsync-sweep",
        "format_version": FORMAT_VERSION,
        "name": plan.name,
        "description": plan.description,
        "hash": plan.hash,
        "n_runs": plan.n_runs,
        "shape": list(plan.shape),
        "dims": list(plan.dims),
        "parameters": plan.column_types(),
        "metrics": list(METRICS),
        "source": plan.source,
        "flexsync_version": __version__,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "definition": plan.definition,
    }


def read_manifest(out: str | os.PathLike) -> dict:
    """The manifest of the sweep folder ``out``."""
    path = Path(out) / _MANIFEST
    if not path.is_file():
        raise SweepError(f"{out}: not a sweep folder (no {_MANIFEST})")
    return json.loads(path.read_text(encoding="utf-8"))


def _differences(old, new, path="", out=None) -> list[str]:
    out = [] if out is None else out
    if len(out) >= 5:
        return out
    if isinstance(old, dict) and isinstance(new, dict):
        for k in sorted(set(old) | set(new)):
            sub = f"{path}.{k}" if path else k
            if k not in old or k not in new:
                out.append(f"{sub}: {'added' if k not in old else 'removed'}")
            else:
                _differences(old[k], new[k], sub, out)
    elif isinstance(old, list) and isinstance(new, list) and len(old) == len(new):
        for i, (a, b) in enumerate(zip(old, new, strict=True)):
            _differences(a, b, f"{path}[{i}]", out)
    elif canonical_json(old) != canonical_json(new):
        show = canonical_json
        a, b = show(old), show(new)
        if len(a) + len(b) > 80:
            a, b = (a[:37] + "...") if len(a) > 40 else a, (b[:37] + "...") if len(b) > 40 else b
        out.append(f"{path or 'definition'}: {a} -> {b}")
    return out


class Store:
    """The output folder: manifest, lock, parts written atomically."""

    def __init__(self, out: Path, plan: Sweep):
        self.out = Path(out)
        self.plan = plan
        self.schema = _arrow_schema(plan)
        self._lock = None

    def open(self) -> np.ndarray:
        """Lock the folder, check or write the manifest, clean up; the finished runs."""
        out = self.out
        if out.exists() and not out.is_dir():
            raise SweepError(f"--out {out}: exists and is not a folder")
        if out.is_dir() and any(out.iterdir()) and not (out / _MANIFEST).exists():
            raise SweepError(
                f"{out}: not empty and holds no sweep ({_MANIFEST} missing); "
                "choose a new or empty folder"
            )
        out.mkdir(parents=True, exist_ok=True)
        try:
            self._lock = FolderLock(out).acquire()
        except BlockingIOError:
            raise SweepError(f"{out}: another flexsync command is writing to this folder") from None
        manifest = out / _MANIFEST
        if manifest.exists():
            old = json.loads(manifest.read_text(encoding="utf-8"))
            if old.get("hash") != self.plan.hash:
                diff = _differences(old.get("definition", {}), self.plan.definition)
                self.close()
                raise SweepError(
                    f"{out} holds a different sweep (definition hash {old.get('hash', '?')[:12]}, "
                    f"this one {self.plan.hash[:12]}); what differs: "
                    + ("; ".join(diff) or "the definition")
                    + ". Use another --out, or delete the folder to start again."
                )
        else:
            files.atomic_write_text(manifest, json.dumps(_manifest(self.plan), indent=1) + "\n")
        (out / PARTS).mkdir(exist_ok=True)
        if self.plan.options.trajectories is not None:
            (out / _TRAJ).mkdir(exist_ok=True)
        return self._clean_and_scan()

    def _clean_and_scan(self) -> np.ndarray:
        parts = self.out / PARTS
        for folder in (parts, self.out / _TRAJ):
            if folder.is_dir():
                for p in folder.iterdir():
                    if p.name.startswith("."):  # a temporary file of a killed writer
                        p.unlink(missing_ok=True)
        names = set()
        done = []
        for p in sorted(parts.glob("part-*.parquet")):
            runs = _read_part(p, columns=["run"]).column("run").to_numpy()
            names.add(p.name)
            done.append(runs)
        traj = self.out / _TRAJ
        if traj.is_dir():
            for p in traj.glob("part-*.parquet"):
                if p.name not in names:  # written before its rows: not committed
                    p.unlink()
        runs = np.concatenate(done) if done else np.zeros(0, np.int64)
        if np.unique(runs).size != runs.size:
            raise SweepError(f"{parts}: some runs are stored twice; the folder was edited")
        return runs

    def write(self, rows: list[dict], traj: dict | None) -> Path:
        import pyarrow as pa
        import pyarrow.parquet as pq

        runs = [r["run"] for r in rows]
        name = f"part-{min(runs):08d}-{max(runs):08d}.parquet"
        if traj is not None:
            _atomic(self.out / _TRAJ / name, lambda p: pq.write_table(pa.table(traj), p))
        table = pa.Table.from_pylist(rows, schema=self.schema)
        return _atomic(self.out / PARTS / name, lambda p: pq.write_table(table, p))

    def log(self, entry: dict) -> None:
        with open(self.out / _SESSIONS, "a", encoding="utf-8") as f:
            f.write(json.dumps(entry, allow_nan=True) + "\n")

    def close(self) -> None:
        if self._lock is not None:
            self._lock.release()
            self._lock = None


def _atomic(path: Path, write) -> Path:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        write(tmp)
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def _read_part(path: Path, **options):
    """A stored part (``pyarrow.parquet.read_table`` options); a damaged one raises a
    :class:`SweepError` that names it and the remedy."""
    import pyarrow.parquet as pq

    try:
        return pq.read_table(path, **options)
    except Exception as exc:  # noqa: BLE001 - any reader failure: a damaged part
        raise SweepError(
            f"{path}: unreadable part ({type(exc).__name__}: {exc}); delete it to redo its runs"
        ) from exc


def read_rows(out: str | os.PathLike):
    """One row per finished run, sorted by run: a :class:`pandas.DataFrame`."""
    import pandas as pd
    import pyarrow as pa

    out = Path(out)
    read_manifest(out)
    tables = [_read_part(p) for p in sorted((out / PARTS).glob("part-*.parquet"))]
    if not tables:
        return pd.DataFrame(columns=["run", "status", "message", *METRICS])
    df = pa.concat_tables(tables).to_pandas()
    return df.sort_values("run", kind="stable").reset_index(drop=True)


def read_trajectories(out: str | os.PathLike, runs: Sequence[int] | None = None):
    """The decimated trajectories (long format: run, t, agent, joint, signals)."""
    import pandas as pd

    out = Path(out)
    committed = {p.name for p in (out / PARTS).glob("part-*.parquet")}
    frames = []
    for p in sorted((out / _TRAJ).glob("part-*.parquet")):
        if p.name in committed:
            filters = [("run", "in", list(runs))] if runs is not None else None
            frames.append(_read_part(p, filters=filters).to_pandas())
    if not frames:
        return pd.DataFrame(columns=["run", "t", "agent", "joint"])
    df = pd.concat(frames, ignore_index=True)
    return df.sort_values(["run", "t", "agent", "joint"], kind="stable").reset_index(drop=True)


def to_dataset(rows, manifest: Mapping):
    """The rows as an :class:`xarray.Dataset` with one dimension per axis (``ds.flexsync``:
    its summary, figure and display, :class:`~flexsync.sweeps.table.SweepTable`).

    Grid and zip axes get their values as coordinates (when they are numbers or
    strings), a samples axis the sample number; runs not (yet) done are NaN or None.
    """
    import xarray as xr

    from flexsync.sweeps import table  # noqa: F401 - registers the ds.flexsync accessor

    definition = manifest["definition"]
    shape = tuple(manifest["shape"])
    dims = tuple(manifest["dims"])
    n = int(np.prod(shape)) if shape else 1
    runs = rows["run"].to_numpy()
    coords: dict = {}
    as_coords: set[str] = set()
    for axis in definition["axes"]:
        if axis["kind"] == "samples":
            coords[axis["name"]] = np.arange(axis["samples"])
            continue
        for j, (path, values) in enumerate(zip(axis["paths"], axis["values"], strict=True)):
            kind = infer_type(values)
            data = np.asarray(values) if kind != "json" else np.arange(len(values))
            if kind != "json":
                as_coords.add(path)
            if j == 0 and path == axis["name"]:
                coords[axis["name"]] = data
            else:
                coords.setdefault(axis["name"], np.arange(len(values)))
                coords[path] = (axis["name"], data)
    data_vars = {}
    for col in rows.columns:
        if col == "run" or col in as_coords:
            continue
        values = rows[col].to_numpy()
        if values.dtype.kind in "iub":
            full = np.full(n, np.nan)
        elif values.dtype.kind == "f":
            full = np.full(n, np.nan)
        else:
            full = np.full(n, None, dtype=object)
        full[runs] = values
        data_vars[col] = (dims, full.reshape(shape))
    full_run = np.full(n, -1, np.int64)
    full_run[runs] = runs
    data_vars["run"] = (dims, full_run.reshape(shape))
    ds = xr.Dataset(data_vars, coords=coords)
    ds.attrs.update(
        name=manifest.get("name", ""),
        hash=manifest.get("hash", ""),
        settling_tol=definition["options"]["settling_tol"],
    )
    return ds
