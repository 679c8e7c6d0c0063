"""What a receiver sees of a sender's past: channel models as timestamp maps.

Every channel delivers the sender's link jet as it was at a *sender time* ``s(t)``
that depends on the receiver's time ``t``:

* :class:`ConstantDelay`: ``s = t - T`` (the paper's channel);
* :class:`SineDelay`: ``s = t - T0 - A sin(2 pi f t + phase)``, bounded and causal
  (``2 pi f A < 1`` so ``s`` increases and packets stay in order);
* :class:`SwitchingDelay`: a piecewise-constant delay that switches at given times,
  or at a fixed period with seeded random values (i.i.d. jitter above a minimum, or a
  bounded random walk); with ``in_order`` the receiver never goes back to an older
  packet than the newest it has seen (the sender time is held until it catches up);
* :class:`Sampled`: the sender transmits every ``1 / rate`` seconds, each packet
  travels ``delay`` seconds, and may be lost (seeded Bernoulli or Gilbert-Elliott
  bursts); the receiver holds the newest packet received (zero-order hold).

``timestamps(t)`` evaluates ``s`` exactly (no smoothing), as the right-hand limit or,
with ``left=True``, the left-hand limit; ``jumps(t_end)`` lists the receiver times
where ``s`` is discontinuous and ``release(t_end)`` the time a streaming channel first
delivers the sender's motion (``s`` reaches 0): a fixed-step integrator lands on both.
``held`` says whether the receiver holds packets (``s`` piecewise constant). The
controllers never see any of this: they only receive the jets.

Every solver runs every channel here, mixed freely with constant delays: the NumPy
reference (``solver="rk4-reference"``) through ``timestamps``, the compiled kernels
(``solver="rk4"``, to the reference's bits, and the adaptive solvers) from the same
tables (:meth:`SwitchingDelay.pieces`, :meth:`Sampled.packets`) with O(1) lookups per
channel and step.

Which of the paper's guarantees apply: Proposition 2 is proved for constant delays.
For time-varying delays, loss and sampling the proof does not apply (the
Lyapunov-Krasovskii functional assumes constant ``T_ir``); simulations show what
happens, and the stability tools assume constant delays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flexsync._validation import check_finite, finite_float, number, positive_float, seed_value

__all__ = ["ConstantDelay", "SineDelay", "SwitchingDelay", "Sampled", "Channel"]


class Channel:
    """Base class: a map from receiver time to sender time."""

    #: Whether the receiver holds packets (``s`` piecewise constant).
    held = False

    def timestamps(self, t: np.ndarray, left: bool = False, within: float = 0.0) -> np.ndarray:
        """Sender time ``s(t)`` [s] for receiver times ``t``: the right-hand limit, or
        the left-hand one with ``left``. A switch or arrival less than ``within`` [s]
        from ``t`` counts as at ``t`` (the solvers land on it; a node a rounding error
        from it reads it as its own)."""
        raise NotImplementedError

    def jumps(self, t_end: float) -> np.ndarray:
        """Receiver times in ``(0, t_end]`` where ``s`` jumps."""
        return np.zeros(0)

    def release(self, t_end: float) -> np.ndarray:
        """When a streaming channel's ``s`` first reaches 0 (within ``(0, t_end]``)."""
        return np.zeros(0)

    def kinks(self, t_end: float) -> np.ndarray:
        """Receiver times in ``(0, t_end]`` where ``s`` is continuous but its slope
        jumps (the received jet's rate jumps there)."""
        return np.zeros(0)

    def arrivals(self, points, t_end: float) -> np.ndarray:
        """Receiver times ``t`` in ``(0, t_end]`` with ``s(t)`` in ``points``: where the
        sender's times ``points`` arrive, sorted, unique. A sender that is not smooth
        at a point makes the receiver not smooth when it arrives (one derivative
        higher): the breakpoints of a delayed solution propagate so. A channel that
        holds packets (``held``) receives values, not a stream: none propagate."""
        return np.zeros(0)

    def max_delay(self, t_end: float) -> float:
        """Largest ``t - s(t)`` on ``[0, t_end]`` [s] (sizes the history)."""
        raise NotImplementedError

    def min_delay(self, t_end: float) -> float:
        """Smallest ``t - s(t)`` on ``[0, t_end]`` [s]."""
        raise NotImplementedError


#: Most pieces of a drawn switching delay, and packets of a sampled channel, up to t_end.
MAX_EVENTS = 10_000_000


def _event_count(t_end: float, period: float, what: str) -> int:
    n = int(np.ceil(positive_float(t_end, "t_end") / period)) + 1
    if n > MAX_EVENTS:
        raise ValueError(
            f"t_end / period = {t_end:g} s / {period:g} s gives {n:.3g} {what}, more than "
            f"{MAX_EVENTS:.0e}; choose a longer period or a shorter t_end"
        )
    return n


def _number_or_nan(value) -> float:
    """``value`` as a float for a range check, NaN (failing every check) if not a number."""
    try:
        return number(value, "")
    except TypeError:
        return float("nan")


@dataclass(frozen=True)
class ConstantDelay(Channel):
    """``s(t) = t - delay``."""

    delay: float

    def __post_init__(self):
        object.__setattr__(self, "delay", positive_float(self.delay, "delay", allow_zero=True))

    def timestamps(self, t, left=False, within=0.0):
        return np.asarray(t, dtype=float) - self.delay

    def release(self, t_end):
        return np.array([self.delay]) if 0 < self.delay <= t_end else np.zeros(0)

    def arrivals(self, points, t_end):
        t = np.unique(np.asarray(points, dtype=float) + self.delay)
        return t[(t > 0) & (t <= t_end)]

    def max_delay(self, t_end):
        return self.delay

    def min_delay(self, t_end):
        return self.delay


@dataclass(frozen=True)
class SineDelay(Channel):
    """``T(t) = mean + amplitude sin(2 pi frequency t + phase)``; needs
    ``0 <= amplitude <= mean`` and ``2 pi frequency amplitude < 1`` (causal, in order).
    """

    mean: float
    amplitude: float
    frequency: float
    phase: float = 0.0

    def __post_init__(self):
        mean = positive_float(self.mean, "mean")
        amp = positive_float(self.amplitude, "amplitude", allow_zero=True)
        freq = positive_float(self.frequency, "frequency", allow_zero=True)
        if amp > mean:
            raise ValueError(f"amplitude must be <= mean ({mean:g} s), got {amp:g} s")
        if 2 * np.pi * freq * amp >= 1:
            raise ValueError(
                "2 pi frequency amplitude must be < 1 (the delay may not grow faster than "
                f"time), got {2 * np.pi * freq * amp:g}"
            )
        object.__setattr__(self, "phase", finite_float(self.phase, "phase"))

    @property
    def angular_frequency(self) -> float:
        """``2 pi frequency`` [rad/s]."""
        return 2 * np.pi * self.frequency

    def delay_at(self, t):
        """``T(t)`` [s]."""
        w = self.angular_frequency
        return self.mean + self.amplitude * np.sin(w * np.asarray(t, dtype=float) + self.phase)

    def timestamps(self, t, left=False, within=0.0):
        t = np.asarray(t, dtype=float)
        return t - self.delay_at(t)

    def release(self, t_end):
        from scipy.optimize import brentq

        lo, hi = self.mean - self.amplitude, self.mean + self.amplitude
        root = lo if lo > 0 and self.timestamps(lo) >= 0 else brentq(self.timestamps, 0.0, hi)
        return np.array([root]) if 0 < root <= t_end else np.zeros(0)

    def arrivals(self, points, t_end):
        # s increases (2 pi f A < 1): one root of t - T(t) = p in [p + T_min, p + T_max],
        # by bisection to the last bit (64 halvings of a bracket below a few seconds).
        p = np.asarray(points, dtype=float)
        p = p[p + self.min_delay(t_end) <= t_end]
        lo, hi = p + self.min_delay(t_end), p + self.max_delay(t_end)
        for _ in range(64):
            mid = 0.5 * (lo + hi)
            below = self.timestamps(mid) < p
            lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
        t = np.unique(hi)
        return t[(t > 0) & (t <= t_end)]

    def max_delay(self, t_end):
        return self.mean + self.amplitude

    def min_delay(self, t_end):
        return self.mean - self.amplitude


@dataclass(frozen=True)
class SwitchingDelay(Channel):
    """A piecewise-constant delay ``values[k]`` on ``[times[k], times[k+1])``.

    ``times[0]`` must be 0. With ``in_order`` (default) a switch to a longer delay
    holds the newest packet's sender time until ``t - T`` catches up with it.
    Build random sequences with :meth:`jitter` or :meth:`random_walk`.
    """

    times: tuple
    values: tuple
    in_order: bool = True

    def __post_init__(self):
        times = np.asarray(self.times, dtype=float)
        values = np.asarray(self.values, dtype=float)
        if times.ndim != 1 or times.shape != values.shape or times.size == 0:
            raise ValueError(
                f"times and values must be 1-D of equal length, got {times.shape} and "
                f"{values.shape}"
            )
        check_finite(times, "times")
        if times[0] != 0 or np.any(np.diff(times) <= 0):
            raise ValueError("times must start at 0 and increase strictly")
        if not np.all(np.isfinite(values)) or np.any(values < 0):
            raise ValueError(f"values must be finite delays >= 0, got min {values.min()!r}")
        object.__setattr__(self, "times", tuple(times.tolist()))
        object.__setattr__(self, "values", tuple(values.tolist()))

    @classmethod
    def jitter(cls, *, minimum, spread, period, t_end, seed, in_order=True):
        """I.i.d. delays ``minimum + Uniform(0, spread)`` redrawn every ``period`` s."""
        period = positive_float(period, "period")
        n = _event_count(t_end, period, "pieces")
        rng = np.random.default_rng(seed_value(seed))
        values = positive_float(minimum, "minimum", allow_zero=True) + rng.uniform(
            0, positive_float(spread, "spread", allow_zero=True), n
        )
        return cls(tuple(np.arange(n) * period), tuple(values), in_order)

    @classmethod
    def random_walk(cls, *, start, step, lower, upper, period, t_end, seed, in_order=True):
        """A random walk of the delay (steps ``+-step`` every ``period`` s), reflected
        into ``[lower, upper]``."""
        start = finite_float(start, "start")
        lower = finite_float(lower, "lower")
        upper = finite_float(upper, "upper")
        step = positive_float(step, "step", allow_zero=True)
        if not 0 <= lower <= start <= upper:
            raise ValueError(f"need 0 <= lower <= start <= upper, got {lower}, {start}, {upper}")
        period = positive_float(period, "period")
        n = _event_count(t_end, period, "pieces")
        rng = np.random.default_rng(seed_value(seed))
        if step > 2 * (upper - lower) > 0:  # reflection has period 2 (upper - lower)
            step %= 2 * (upper - lower)
        values = np.empty(n)
        values[0] = start
        for k in range(1, n):
            v = values[k - 1] + step * rng.choice((-1.0, 1.0))
            while (v > upper or v < lower) and upper > lower:  # a step may cross both walls
                v = upper - (v - upper) if v > upper else lower + (lower - v)
            values[k] = v if upper > lower else lower
        return cls(tuple(np.arange(n) * period), tuple(values), in_order)

    def pieces(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(times, values, newest)``: on piece ``k`` the sender time is
        ``max(t - values[k], newest[k])``, where ``newest[k]`` [s] is the newest sender
        time received before ``times[k]`` (in order) or ``-inf``."""
        times, values = np.asarray(self.times), np.asarray(self.values)
        if not self.in_order:
            return times, values, np.full(times.shape, -np.inf)
        # The raw map t - values[k] is increasing on each piece, so its running maximum
        # is the max of its value now and its left limits at the switches before t.
        before = times[1:] - values[:-1]  # s just before each switch
        return times, values, np.maximum.accumulate(np.concatenate([[-np.inf], before]))

    def timestamps(self, t, left=False, within=0.0):
        t = np.asarray(t, dtype=float)
        times, values, newest = self.pieces()
        at = t - within if left else t + within
        k = np.maximum(np.searchsorted(times, at, side="left" if left else "right") - 1, 0)
        return np.maximum(t - values[k], newest[k])

    def release(self, t_end):
        times, values = np.asarray(self.times), np.asarray(self.values)
        ends = np.append(times[1:], np.inf)
        start = np.maximum(times, values)  # first t of each piece with t - value >= 0
        ok = start < ends
        first = start[ok][0] if np.any(ok) else np.inf
        return np.array([first]) if 0 < first <= t_end else np.zeros(0)

    def jumps(self, t_end):
        times, values = np.asarray(self.times), np.asarray(self.values)
        inside = (times > 0) & (times <= t_end)
        # A switch to a shorter delay makes s jump forward; to a longer one, backward
        # (or, in order, it holds: continuous, with a kink where it catches up).
        up = inside.copy()
        up[1:] &= values[1:] < values[:-1]
        down = inside.copy()
        down[1:] &= values[1:] > values[:-1]
        jumps = times[up]
        if not self.in_order:
            jumps = np.concatenate([jumps, times[down]])
        return np.unique(jumps)

    def kinks(self, t_end):
        # In order, a switch to a longer delay holds s at the newest sender time seen
        # (slope 0 from the switch) until t - values[k] catches up with it (slope 1).
        if not self.in_order:
            return np.zeros(0)
        times, values, newest = self.pieces()
        ends = np.append(times[1:], np.inf)
        catch = newest + values
        held = catch > times
        t = np.concatenate([times[held], catch[held & (catch < ends)]])
        return np.unique(t[(t > 0) & (t <= t_end)])

    def arrivals(self, points, t_end):
        # On piece k, s(t) = t - values[k] where that is at least newest[k]: the sender
        # time p arrives at p + values[k] if that lies within the piece.
        times, values, newest = self.pieces()
        keep = times <= t_end
        times, values, newest = times[keep], values[keep], newest[keep]
        ends = np.append(times[1:], np.inf)
        p = np.asarray(points, dtype=float)
        found = [np.zeros(0)]
        rows = max(1, 4_000_000 // max(times.size, 1))
        for start in range(0, p.size, rows):
            block = p[start : start + rows, None]
            t = block + values[None, :]
            hit = (t >= times) & (t < ends) & (block >= newest) & (t <= t_end) & (t > 0)
            found.append(t[hit])
        return np.unique(np.concatenate(found))

    def max_delay(self, t_end):
        return float(max(v for t, v in zip(self.times, self.values, strict=True) if t <= t_end))

    def min_delay(self, t_end):
        return float(min(v for t, v in zip(self.times, self.values, strict=True) if t <= t_end))


@dataclass(frozen=True)
class Sampled(Channel):
    """Packets every ``1 / rate`` s (first at ``offset``), each delivered ``delay`` s
    later unless lost; the receiver holds the newest packet received.

    Parameters
    ----------
    rate : float
        Transmissions per second [Hz].
    delay : float
        Transport delay of every packet [s].
    loss : float
        Bernoulli loss probability, or with ``burst`` the loss probability in the
        Gilbert-Elliott "bad" state (0 in the good state).
    burst : tuple (p_good_to_bad, p_bad_to_good), optional
        Gilbert-Elliott transition probabilities per packet.
    seed : int
        Seed of the loss sequence.
    offset : float
        Time of the first transmission [s], in ``[0, 1 / rate)``.
    """

    held = True

    rate: float
    delay: float = 0.0
    loss: float = 0.0
    burst: tuple | None = None
    seed: int = 0
    offset: float = 0.0

    def __post_init__(self):
        positive_float(self.rate, "rate")
        positive_float(self.delay, "delay", allow_zero=True)
        seed_value(self.seed)
        if not 0 <= _number_or_nan(self.loss) <= 1:
            raise ValueError(f"loss must be a probability in [0, 1], got {self.loss!r}")
        if self.burst is not None:
            burst = self.burst if isinstance(self.burst, tuple | list) else ()
            if len(burst) != 2 or not all(0 <= _number_or_nan(p) <= 1 for p in burst):
                raise ValueError(f"burst must be two probabilities, got {self.burst!r}")
        if not 0 <= _number_or_nan(self.offset) < 1 / self.rate:
            raise ValueError(f"offset must be in [0, 1/rate), got {self.offset!r}")

    def lost(self, n_packets: int) -> np.ndarray:
        """Which of the first ``n_packets`` packets are lost (seeded, reproducible)."""
        # One (loss, state switch) pair per packet: a prefix of the sequence does not
        # depend on how many packets are drawn.
        draws, switch = np.random.default_rng(self.seed).random((n_packets, 2)).T
        if self.burst is None:
            return draws < self.loss
        p_gb, p_bg = self.burst
        bad = np.zeros(n_packets, dtype=bool)
        state = False
        for k in range(n_packets):
            state = switch[k] < (1 - p_bg if state else p_gb)
            bad[k] = state
        return bad & (draws < self.loss)

    def packets(self, t_end: float) -> tuple[np.ndarray, np.ndarray]:
        """Send and arrival times [s] of the delivered packets, increasing, covering
        at least ``t_end`` (cached: later packets may be included)."""
        n = max(int(np.floor((t_end - self.offset - self.delay) * self.rate)) + 1, 0)
        if n > MAX_EVENTS:
            raise ValueError(
                f"rate * t_end = {self.rate:g} Hz * {t_end:g} s gives {n:.3g} packets, more "
                f"than {MAX_EVENTS:.0e}; choose a lower rate or a shorter t_end"
            )
        cache = self.__dict__.get("_cache")
        if cache is None or cache[0] < n:
            total = max(n, 2 * (cache[0] if cache else 0), 64)
            sent = self.offset + np.arange(total) / self.rate
            sent = sent[~self.lost(total)]
            cache = (total, sent, sent + self.delay)
            object.__setattr__(self, "_cache", cache)
        return cache[1], cache[2]

    def timestamps(self, t, left=False, within=0.0):
        t = np.asarray(t, dtype=float)
        sent, arrived = self.packets(float(np.max(t, initial=0.0)) + within)
        at = t - within if left else t + within
        k = np.searchsorted(arrived, at, side="left" if left else "right") - 1
        # Before the first packet arrives the receiver holds the sender's past: its
        # jet at rest, i.e. any time before 0.
        if sent.size == 0:
            return np.full(t.shape, -np.inf)
        return np.where(k >= 0, sent[np.maximum(k, 0)], -np.inf)

    def jumps(self, t_end):
        _, arrived = self.packets(t_end)
        return arrived[(arrived > 0) & (arrived <= t_end)]

    def max_delay(self, t_end):
        return float(t_end)  # a burst of losses can hold an old packet for long

    def min_delay(self, t_end):
        return float(self.delay)
