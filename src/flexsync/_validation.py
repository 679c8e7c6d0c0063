"""Argument checks shared by the public constructors: name the field, the rule, the value."""

from __future__ import annotations

import numpy as np


def as_agent_joint_array(value, name: str, *, shape: tuple[int, int] | None) -> np.ndarray:
    """A finite float array of shape ``(N, n)``.

    With ``shape`` given, a scalar, an ``(N,)`` per-agent array, a ``(1, n)`` per-joint
    row or an ``(N, n)`` array is accepted and broadcast (a flat list of length ``n`` is
    read per joint unless ``n == N``, when it is per agent: write ``[[...]]`` to be
    explicit); without ``shape`` the value must already be 2-D.
    """
    arr = as_float_array(value, name)
    if shape is None:
        if arr.ndim != 2 or 0 in arr.shape:
            raise ValueError(
                f"{name} must have shape (agent, joint) with at least one agent and one joint, "
                f"got shape {arr.shape}"
            )
    else:
        n_agents, n_joints = shape
        if arr.ndim == 1 and arr.shape[0] == n_agents:
            arr = arr[:, None]
        if arr.ndim > 2 or not _broadcastable(arr.shape, shape):
            raise ValueError(
                f"{name} must be a scalar, a per-agent array of length {n_agents}, a per-joint "
                f"row [[...]] of length {n_joints} or an array of shape {shape}, got shape "
                f"{arr.shape}"
            )
        arr = np.array(np.broadcast_to(arr, shape))
    check_finite(arr, name)
    return arr


def _broadcastable(have: tuple[int, ...], want: tuple[int, int]) -> bool:
    return all(h in (1, w) for h, w in zip(reversed(have), reversed(want), strict=False))


def check_finite(arr: np.ndarray, name: str) -> None:
    """Raise if any entry of ``arr`` is NaN or infinite, naming the first one."""
    bad = ~np.isfinite(arr)
    if np.any(bad):
        idx = tuple(int(k) for k in np.argwhere(bad)[0])
        raise ValueError(f"{name} must be finite, got {float(arr[idx])!r} at index {idx}")


def as_float_array(value, name: str) -> np.ndarray:
    """``value`` as a float array; booleans, strings and ``None`` are refused, not read
    as numbers."""
    try:
        raw = np.asarray(value)
    except ValueError as exc:  # ragged nesting
        raise ValueError(f"{name} must be a regular array of numbers, got {value!r}") from exc
    if raw.dtype.kind not in "iuf":
        raise TypeError(f"{name} must be numeric, got {value!r}")
    return np.array(raw, dtype=float)


def number(value, name: str) -> float:
    """``value`` as a float; booleans, strings and ``None`` are refused."""
    if isinstance(value, bool | np.bool_ | str | bytes) or value is None:
        raise TypeError(f"{name} must be a number, got {value!r}")
    try:
        return float(value)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be a number, got {value!r}") from exc


def int_at_least(value, name: str, *, minimum: int = 1) -> int:
    """An integer >= ``minimum`` (booleans and whole floats such as ``2.0`` are refused)."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer):
        raise TypeError(f"{name} must be an integer >= {minimum}, got {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def finite_float(value, name: str) -> float:
    """A finite float."""
    x = number(value, name)
    if not np.isfinite(x):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return x


def seed_value(value, name: str = "seed") -> int:
    """A seed for :func:`numpy.random.default_rng`: an integer >= 0."""
    return int_at_least(value, name, minimum=0)


def positive_float(value, name: str, *, allow_zero: bool = False) -> float:
    """A finite float > 0 (or >= 0 with ``allow_zero``)."""
    x = number(value, name)
    if not np.isfinite(x) or x < 0 or (x == 0 and not allow_zero):
        rule = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be a finite number {rule}, got {value!r}")
    return x
