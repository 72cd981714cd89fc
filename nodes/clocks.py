"""When a node's stage may run: the lockstep clock and the realtime clock.

A node asks its clock at every gate of its tick, giving both conditions at once::

    clock.ready(barrier=<the frame that ends this wait has arrived>, at=<wall time>)

:class:`LockstepClock` opens the gate on the barrier (the frames of the previous stage,
docs/nodes.md), never on time: the run is the offline simulator's whatever the
scheduler does.  :class:`RealtimeClock` opens it at the time ``at`` (``None``: no time
condition, ``math.inf``: not known yet), records how late it opened and counts a
deadline miss beyond ``deadline_s``.  Time comes from an injected ``time_fn`` (seconds,
monotonic), so tests hand in a fake one; nothing here reads the wall clock itself.
"""

from __future__ import annotations

import math
import os
import time
from array import array
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from netsusp_core.scenario import Mode, Scenario

__all__ = ["tune_for_realtime", "TimeFn", "HISTOGRAM_EDGES_MS", "Histogram", "TimingSummary",
           "Schedule", "Clock", "LockstepClock", "RealtimeClock", "Latency", "clock_for",
           "POLL_S"]

#: Seconds (monotonic); ``time.monotonic`` in production, a fake in tests.
TimeFn = Callable[[], float]
#: Longest a node blocks waiting for a frame before it looks at its gates again [s].
POLL_S = 0.1


#: Bin edges of the timing histograms [ms]: 0, then ten a decade from 1 us to 10 s.
HISTOGRAM_EDGES_MS: tuple[float, ...] = (0.0, *(float(e) for e in np.logspace(-3, 4, 71)))


@dataclass(frozen=True)
class Histogram:
    """Counts of time samples [ms] between :data:`HISTOGRAM_EDGES_MS` (beyond the last
    edge counted in the last bin): what the run report plots."""

    edges_ms: list[float]
    counts: list[int]

    @classmethod
    def of(cls, samples_s: Sequence[float] | np.ndarray) -> Histogram:
        """The histogram of ``samples_s`` [s]."""
        edges = np.array(HISTOGRAM_EDGES_MS)
        ms = np.clip(np.asarray(samples_s, dtype=np.float64) * 1e3, 0.0, edges[-1])
        counts, _ = np.histogram(ms, bins=edges)
        return cls(list(HISTOGRAM_EDGES_MS), [int(c) for c in counts])

    @classmethod
    def empty(cls) -> Histogram:
        return cls.of([])


@dataclass(frozen=True)
class TimingSummary:
    """Lateness of the gates a realtime clock opened, relative to their time [ms], and
    the node's CPU time per tick [us] (process time between tick moves: the stage, the
    codec and every frame the node received, its own on udp_multicast included)."""

    events: int
    lateness_median_ms: float
    lateness_p99_ms: float
    lateness_max_ms: float
    deadline_misses: int
    cpu_per_tick_median_us: float = math.nan
    cpu_per_tick_p99_us: float = math.nan
    lateness_histogram: Histogram = field(default_factory=Histogram.empty)


@dataclass(frozen=True)
class Schedule:
    """When each stage of a period may run, and its deadline: the period's one home on
    the node side (docs/nodes.md, *Realtime*).

    Realtime, with the plant's start ``t0`` and ``T`` = :attr:`period_s`::

        plant       tick k at t0 + k T: SYNC(k), PLANT_TRUTH(k), buffer 2 (eq. (20))
        controller  tick k half a sample after SYNC(k) arrived: buffer 1 (eq. (17)), law (16)
        every gate  a deadline miss beyond T/2

    Lockstep has no times: the barrier frames order the same stages (the clocks decide).
    The watchers (bus log, telemetry) read a run's frames against the same schedule.
    """

    #: T [s], the scenario's sample period (the system is discretised at it).
    period_s: float

    @classmethod
    def of(cls, scenario: Scenario) -> Schedule:
        """The schedule of ``scenario``."""
        return cls(scenario.sample_period_s)

    @property
    def period_us(self) -> int:
        """T in whole microseconds, as SYNC's PERIOD_US carries it."""
        return round(self.period_s * 1e6)

    @property
    def deadline_s(self) -> float:
        """A gate opened later than this past its time is a deadline miss [s]: T/2."""
        return self.period_s / 2

    def plant_at(self, t0: float, k: int) -> float:
        """When the plant runs tick k [s]: ``t0 + k T``."""
        return t0 + k * self.period_s

    def controller_at(self, sync_at: float) -> float:
        """When the controller runs the tick whose SYNC arrived at ``sync_at`` [s]."""
        return sync_at + self.period_s / 2

    def next_sync_at(self, sync_at: float) -> float:
        """When SYNC(k + 1) is due, SYNC(k) having arrived at ``sync_at`` [s]."""
        return sync_at + self.period_s

    def anchor(self, sync_at: dict[int, float]) -> float:
        """The plant's ``t0`` as a recording of SYNC(k) times shows it: the earliest SYNC
        against the schedule, ``min_k (t(SYNC(k)) - k T)`` (no frame precedes its tick)."""
        return min(t - k * self.period_s for k, t in sync_at.items())

    def tick_times(self, ticks: int) -> np.ndarray:
        """``k T`` for k = 0 .. ticks - 1 [s] (the time column of timeseries.csv)."""
        return self.period_s * np.arange(ticks, dtype=np.float64)


class Clock:
    """Base: the schedule, the time function, the heartbeat rule and the lateness record.

    ``schedule`` says when each stage runs; ``time_fn`` (monotonic seconds), ``cpu_fn``
    (process CPU seconds), ``sleep_fn`` and ``wall_fn`` (epoch seconds, the clock of the
    frames' kernel time stamps) are injected.
    """

    #: Gates open at times (True) or on barrier frames (False).
    realtime = False

    def __init__(self, schedule: Schedule, time_fn: TimeFn = time.monotonic,
                 deadline_s: float = math.inf, *, cpu_fn: TimeFn = time.process_time,
                 sleep_fn: Callable[[float], None] = time.sleep,
                 wall_fn: TimeFn = time.time) -> None:
        self.schedule = schedule
        self.now, self.cpu, self.sleep, self.wall = time_fn, cpu_fn, sleep_fn, wall_fn
        self.deadline_s = deadline_s
        self.lateness = array("d")  # [s], one entry per gate opened on time
        self.misses = 0  # gates opened more than deadline_s late
        self.cpu_per_tick = array("d")  # [s] of process CPU per tick
        self._cpu_mark: float | None = None
        self._next_at = math.inf

    def ready(self, *, barrier: bool = True, at: float | None = None) -> bool:
        """True if the gate is open now (see the module docstring)."""
        raise NotImplementedError

    def begin_step(self) -> None:
        """A new pass over the node's gates starts: forget the last pass's deadlines."""
        self._next_at = math.inf

    def timeout(self) -> float:
        """How long the node may block for a frame before its next gate is due [s]."""
        return min(POLL_S, max(0.0, self._next_at - self.now()))

    def wake_at(self, at: float) -> None:
        """Have the node look at its gates again at ``at`` (a hint; opens no gate)."""
        self._next_at = min(self._next_at, at)

    def arrival(self, stamp_s: float | None) -> float:
        """When a frame with kernel receive time stamp ``stamp_s`` (epoch seconds)
        arrived, on this clock: now, less how long it has waited since (at most 1 s)."""
        if not stamp_s:
            return self.now()
        return self.now() - min(1.0, max(0.0, self.wall() - stamp_s))

    def status_due(self, last_sent: float, period_s: float, *, barrier: bool = False) -> bool:
        """Send a status frame now?  Every ``period_s``; a barrier one as the clock says."""
        return self.now() - last_sent >= period_s

    def periods_since(self, at: float | None) -> float | None:
        """Realtime: sample periods since ``at`` (None in lockstep, or without ``at``)."""
        if not self.realtime or at is None:
            return None
        return (self.now() - at) / self.schedule.period_s

    def release_at(self, stamp: int, delay_samples: int, m: int, jitter_s: float,
                   arrived: float) -> float:
        """When the network delivers a frame stamped ``stamp`` delayed ``delay_samples``
        that reached the injector at ``arrived`` (:meth:`arrival`)."""
        raise NotImplementedError

    def horizon(self, done_tick: int) -> float:
        """Frames due up to this value may be delivered (in :meth:`release_at`'s unit)."""
        raise NotImplementedError

    def ticks_done(self, n: int) -> None:
        """The node's tick moved by ``n``: note the CPU time it took (from the second on)."""
        cpu = self.cpu()
        if self._cpu_mark is not None and n > 0:
            share = (cpu - self._cpu_mark) / n
            self.cpu_per_tick.extend([share] * n)
        self._cpu_mark = cpu

    def summary(self) -> TimingSummary:
        """Median, p99 and max lateness, the deadline misses and the CPU per tick so far."""
        lat = np.frombuffer(self.lateness, dtype=np.float64) if self.lateness else np.zeros(1)
        cpu = (np.frombuffer(self.cpu_per_tick, dtype=np.float64) * 1e6 if self.cpu_per_tick
               else np.full(1, np.nan))
        return TimingSummary(len(self.lateness), float(np.median(lat) * 1e3),
                             float(np.percentile(lat, 99) * 1e3), float(lat.max() * 1e3),
                             self.misses, float(np.median(cpu)), float(np.percentile(cpu, 99)),
                             Histogram.of(np.frombuffer(self.lateness, dtype=np.float64)))


class LockstepClock(Clock):
    """Gates open on barrier frames only; a delayed frame is due in a tick phase."""

    def ready(self, *, barrier: bool = True, at: float | None = None) -> bool:
        return barrier

    def status_due(self, last_sent: float, period_s: float, *, barrier: bool = False) -> bool:
        # The injector's FAULT_STATS ends a phase of tick k: sent every time.
        return barrier or super().status_due(last_sent, period_s)

    def release_at(self, stamp: int, delay_samples: int, m: int, jitter_s: float,
                   arrived: float) -> float:
        # Forwarded in the phase of tick s + tau + 1 (s + tau when m = 0): usable at its
        # release tick s + m iff tau < m, as the offline channel model says.
        return float(stamp + delay_samples + (1 if m >= 1 else 0))

    def horizon(self, done_tick: int) -> float:
        return float(done_tick)


class RealtimeClock(Clock):
    """Gates open at their time; the schedule's period converts sample delays to seconds.

    Parameters
    ----------
    schedule : Schedule
    time_fn : callable, optional
        Monotonic seconds (default :func:`time.monotonic`).
    deadline_s : float, optional
        Lateness beyond which a gate counts as a deadline miss (default the schedule's,
        T/2).
    """

    realtime = True

    def __init__(self, schedule: Schedule, time_fn: TimeFn = time.monotonic,
                 deadline_s: float | None = None, **injected: Any) -> None:
        super().__init__(schedule, time_fn,
                         schedule.deadline_s if deadline_s is None else deadline_s, **injected)

    def ready(self, *, barrier: bool = True, at: float | None = None) -> bool:
        if at is None:
            return True
        late = self.now() - at
        if late < 0:
            self._next_at = min(self._next_at, at)
            return False
        self.lateness.append(late)
        self.misses += late > self.deadline_s
        return True

    def release_at(self, stamp: int, delay_samples: int, m: int, jitter_s: float,
                   arrived: float) -> float:
        return arrived + delay_samples * self.schedule.period_s + jitter_s

    def horizon(self, done_tick: int) -> float:
        return self.now()


class Latency:
    """Time from a frame of stamp k sent to the answer of stamp k received, on one clock.

    Only ``window`` stamps are kept waiting: an answer that never comes is forgotten.
    """

    def __init__(self, clock: Clock, window: int) -> None:
        self.clock, self.window = clock, max(1, window)
        self._sent: dict[int, float] = {}
        self.samples = array("d")  # [s]

    @classmethod
    def of_loop(cls, clock: Clock, m: int, period_s: float) -> Latency:
        """PLANT_TRUTH(k) -> command k of a loop whose buffer 2 waits ``m`` samples: answers
        up to 2 s (or 2 m + 2 ticks) late are kept."""
        return cls(clock, max(2 * m + 2, math.ceil(2.0 / period_s)))

    def sent(self, stamp: int) -> None:
        self._sent[stamp] = self.clock.now()
        self._sent.pop(stamp - self.window, None)

    def answered(self, stamp: int, at: float | None = None) -> None:
        """The answer to ``stamp`` arrived ``at`` (default now)."""
        if (t := self._sent.pop(stamp, None)) is not None:
            self.samples.append((self.clock.now() if at is None else at) - t)

    def histogram(self) -> Histogram:
        """The latencies as a :class:`Histogram`."""
        return Histogram.of(np.frombuffer(self.samples, dtype=np.float64))

    def summary(self) -> dict[str, float]:
        """Median and p99 [ms] and the count (NaN figures without samples)."""
        lat = np.frombuffer(self.samples, dtype=np.float64) * 1e3 if self.samples else (
            np.full(1, np.nan))
        return {"median": float(np.median(lat)), "p99": float(np.percentile(lat, 99)),
                "count": len(self.samples)}


def tune_for_realtime(niceness: int = -10) -> list[str]:
    """Ask the kernel for what a periodic process needs (Linux; each a no-op elsewhere).

    * timer slack 1 ns (``PR_SET_TIMERSLACK``; the default 50 us lets a 1 ms sleep
      overrun by that much, measured here: median lateness 95 -> 44 us, p99 0.9 -> 0.2 ms);
    * a higher priority (``niceness``), where the process may raise it (root).

    Returns what was done, for the node's log.
    """
    done = []
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(29, 1, 0, 0, 0) == 0:  # PR_SET_TIMERSLACK = 29
            done.append("timer slack 1 ns")
    except (OSError, AttributeError):
        pass
    try:
        os.setpriority(os.PRIO_PROCESS, 0, niceness)
        done.append(f"nice {niceness}")
    except (OSError, AttributeError):  # not permitted: the default priority
        pass
    return done


def clock_for(scenario: Scenario, time_fn: TimeFn = time.monotonic) -> Clock:
    """The clock the scenario's mode asks for, on the scenario's :class:`Schedule`."""
    if scenario.mode is Mode.REALTIME:
        return RealtimeClock(Schedule.of(scenario), time_fn)
    return LockstepClock(Schedule.of(scenario), time_fn)
