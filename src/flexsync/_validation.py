"""Argument checks shared by the public constructors: name the field, the rule, the value."""

from __future__ import annotations

import numpy as np


def as_agent_joint_array(value, name: str, *, shape: tuple[int, int] | None) -> np.ndarray:
    """A finite float array of shape ``(N, n)``.

    With ``shape`` given, a scalar, an ``(N,)`` per-agent array or an ``(N, n)`` array
    is accepted and broadcast; without it the value must already be 2-D.
    """
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be numeric, got {value!r}") from exc
    if shape is None:
        if arr.ndim != 2:
            raise ValueError(f"{name} must have shape (agent, joint), got shape {arr.shape}")
    else:
        n_agents, n_joints = shape
        if arr.ndim == 1 and arr.shape[0] == n_agents:
            arr = arr[:, None]
        if arr.ndim > 2 or not _broadcastable(arr.shape, shape):
            raise ValueError(
                f"{name} must be a scalar, a per-agent array of length {n_agents} or an "
                f"array of shape {shape}, got shape {arr.shape}"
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


def positive_float(value, name: str, *, allow_zero: bool = False) -> float:
    """A finite float > 0 (or >= 0 with ``allow_zero``)."""
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be a number, got {value!r}") from exc
    if not np.isfinite(x) or x < 0 or (x == 0 and not allow_zero):
        rule = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be a finite number {rule}, got {value!r}")
    return x
