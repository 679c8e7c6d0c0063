"""The sweep-file format: pydantic models of its tables."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, StrictInt, StrictStr

from flexsync import files

#: Version of the sweep file format and of the output folder's layout.
FORMAT_VERSION = 1
#: Metrics stored for every run (``flexsync.metrics.summary``), NaN for a failed run.
METRICS = (
    "settling_time_s",
    "initial_disagreement_rad",
    "final_disagreement_rad",
    "consensus_value_rad",
    "peak_effort_Nm",
    "final_eps_norm",
    "final_link_speed_rad_s",
)
#: What the resolved scenario of a run says about it (null for an invalid run).
SCENARIO_COLUMNS = (
    ("n_agents", "int64"),
    ("n_joints", "int64"),
    ("n_channels", "int64"),
    ("max_delay_s", "float64"),
    ("mean_delay_s", "float64"),
)
#: Status of a run: reached t_end; left the blow-up bound; rejected by the scenario
#: checks (the message names the field); raised an unexpected exception.
STATUSES = ("success", "diverged", "invalid", "error")
#: Signals that can be kept as decimated trajectories.
TRAJECTORY_SIGNALS = ("q1", "dq1", "q2", "dq2", "q2d", "u", "e1")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)


Finite = float
Path_ = Annotated[StrictStr, Field(min_length=1)]
Size = Annotated[StrictInt, Field(ge=1, le=files.MAX_AGENTS)] | Path_


class _Grid(_Strict):
    values: Annotated[list[Any], Field(min_length=1)] | None = None
    """Explicit values (any TOML value: numbers, lists, tables, strings)."""
    linspace: Annotated[list[Finite], Field(min_length=3, max_length=3)] | None = None
    """``[start, stop, num]``: ``num`` evenly spaced values, ends included."""
    geomspace: Annotated[list[Finite], Field(min_length=3, max_length=3)] | None = None
    """``[start, stop, num]``: ``num`` values evenly spaced on a log scale."""


class GridAxis(_Grid):
    """One field, a list of values."""

    path: Path_
    name: Path_ | None = None


class ZipMember(_Grid):
    path: Path_


class ZipAxis(_Strict):
    """Several fields varied together: lists of one length."""

    zip: Annotated[list[ZipMember], Field(min_length=1)]
    name: Path_ | None = None


class _Draw(_Strict):
    path: Path_


class _Scalar(_Draw):
    size: Size | None = None
    """Draw a list of this many values (an integer, or the dotted path of one, such as
    ``robots.n_agents``) instead of one value."""


class UniformDraw(_Scalar):
    distribution: Literal["uniform"]
    low: Finite
    high: Finite


class LogUniformDraw(_Scalar):
    distribution: Literal["loguniform"]
    low: Annotated[float, Field(gt=0)]
    high: Annotated[float, Field(gt=0)]


class NormalDraw(_Scalar):
    distribution: Literal["normal"]
    mean: Finite
    std: Annotated[float, Field(ge=0)]


class IntegersDraw(_Scalar):
    distribution: Literal["integers"]
    low: StrictInt
    high: StrictInt
    """Inclusive."""


class ChoiceDraw(_Scalar):
    distribution: Literal["choice"]
    values: Annotated[list[Any], Field(min_length=1)]
    weights: list[Annotated[float, Field(ge=0)]] | None = None


class SeedDraw(_Draw):
    distribution: Literal["seed"]


class DigraphDraw(_Draw):
    distribution: Literal["strongly_connected_digraph"]
    nodes: Size
    """Number of robots: an integer or the dotted path of one (``robots.n_agents``)."""
    p: Annotated[float, Field(ge=0, le=1)]
    """Probability of each channel beyond a random spanning cycle."""


class PerEdgeDraw(_Draw):
    distribution: Literal["per_edge"]
    law: Literal["uniform", "loguniform"] = "uniform"
    low: Annotated[float, Field(ge=0)]
    high: Annotated[float, Field(ge=0)]
    edges: Path_ = "network.edges"
    """Where the channels are read from: a list of [sender, receiver] pairs."""


DRAWS = {
    "uniform": UniformDraw,
    "loguniform": LogUniformDraw,
    "normal": NormalDraw,
    "integers": IntegersDraw,
    "choice": ChoiceDraw,
    "seed": SeedDraw,
    "strongly_connected_digraph": DigraphDraw,
    "per_edge": PerEdgeDraw,
}


class SamplesAxis(_Strict):
    """``samples`` random members, each drawing every field of ``draw``."""

    samples: Annotated[StrictInt, Field(ge=1, le=10_000_000)]
    draw: Annotated[list[Any], Field(min_length=1)]
    name: Path_ = "sample"


class Trajectories(_Strict):
    every: Annotated[float, Field(gt=0)]
    """Keep one sample every ``every`` seconds (at least the recorded spacing)."""
    signals: Annotated[list[Literal[TRAJECTORY_SIGNALS]], Field(min_length=1)] = ["q1"]


class Options(_Strict):
    settling_tol: Annotated[float, Field(gt=0, lt=1)] = 0.02
    """Settling tolerance, a fraction of the initial disagreement."""
    trajectories: Trajectories | None = None
    """Keep decimated trajectories of every run (Parquet, long format)."""
    batch_size: Annotated[StrictInt, Field(ge=1)] | None = None
    """Runs per Dask task (default: about two seconds of work per task)."""


class SweepSpec(_Strict):
    format_version: Literal[1] = FORMAT_VERSION
    name: StrictStr | None = None
    description: StrictStr = ""
    seed: Annotated[StrictInt, Field(ge=0, lt=2**63)] = 0
    base: Path_ | dict
    overrides: dict[str, Any] = {}
    axes: list[Any] = []
    options: Options = Options()
