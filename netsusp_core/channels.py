"""Random network channels: delivery, delay, burst loss, lateness, corruption, outages.

A channel carries one packet per sample, stamped with its sample index ``s``.  For
each packet it draws (all seeded, reproducible, in a fixed order):

* delivery: Bernoulli with probability ``delivery_probability`` (the paper's delta —
  the tables use delta as the probability that a packet is *delivered*; PDS counts
  drops), or a Gilbert-Elliott two-state burst-loss chain;
* delay ``tau`` in whole samples, uniform in ``[0, m)`` (``0`` when ``m = 0``);
  with probability ``late_probability`` the packet is late instead: ``tau`` uniform in
  ``[max(m,1), 2 max(m,1)]``;
* corruption (the receiver's E2E check rejects it) and duplication (the buffer
  ignores the copy);
* scheduled outages (``[start_s, end_s)`` in seconds): every packet sent inside is lost.

A packet stamped ``s`` is *usable* by its buffer at tick ``s + m`` iff it was
delivered, not corrupted, not in an outage, and ``tau < max(m, 1)`` (docs/derivation.md
section 4: with ``m = 0`` an on-time packet arrives inside its own tick).
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Generic, Literal, Protocol, TypeVar

import numpy as np

from netsusp_core.errors import ParameterError
from netsusp_core.types import BoolArray, IntArray

__all__ = [
    "CHANNELS",
    "Forwarder",
    "Hop",
    "Hops",
    "GilbertElliott",
    "Outage",
    "ChannelModel",
    "ChannelRealisation",
    "STREAMS",
    "stream_rng",
    "check_probability",
    "check_delay_bound",
    "sample_channel",
    "sample_channels",
    "BusSettings",
    "BusModel",
    "register_bus_model",
    "bus_model",
    "stack_fates",
]

#: The loop's two network channels, by their scenario keys (its tables, the fates' keys):
#: sensor -> controller (bound m_sc), controller -> actuator (bound m_ca).
CHANNELS = ("sensor_to_controller", "controller_to_actuator")

#: Independent random streams of one seed (numpy SeedSequence spawn keys).
STREAMS: dict[str, int] = {
    "road": 0,
    "sensor_to_controller": 1,
    "controller_to_actuator": 2,
    "bus_background": 3,  # model = "can": the other ECUs' phases (netsusp_core.canbus.network)
    "bus_errors": 4,  # model = "can": where bit errors strike
    "realtime_jitter": 99,  # the fault injector's extra delay in realtime runs only
}


def stream_rng(seed: int, stream: str) -> np.random.Generator:
    """The Generator of ``stream`` for scenario seed ``seed`` (independent streams)."""
    if stream not in STREAMS:
        raise ParameterError(f"stream must be one of {sorted(STREAMS)}, got {stream!r}")
    if int(seed) < 0:
        raise ParameterError(f"seed must be >= 0, got {seed!r}")
    ss = np.random.SeedSequence(int(seed), spawn_key=(STREAMS[stream],))
    return np.random.Generator(np.random.PCG64(ss))


def check_probability(name: str, value: float) -> float:
    """Return ``value`` if it is a probability in [0, 1], else raise ParameterError."""
    v = float(value)
    if not math.isfinite(v) or not (0.0 <= v <= 1.0):
        raise ParameterError(f"{name} must lie in [0, 1], got {value!r}")
    return v


def check_delay_bound(name: str, value: float | int, T: float | None = None) -> int:
    """A delay bound as a whole number of samples >= 0.

    ``value`` is in samples, or in seconds when ``T`` is given (then it must be a
    whole multiple of ``T`` to 1e-9 relative).
    """
    v = float(value)
    samples = v / T if T is not None else v
    unit = f" s (T={T} s)" if T is not None else " samples"
    if not math.isfinite(samples) or samples < 0:
        raise ParameterError(f"{name} must be >= 0, got {value!r}{unit}")
    n = round(samples)
    if abs(samples - n) > 1e-9 * max(1.0, abs(samples)):
        raise ParameterError(
            f"{name} must be a whole number of samples, got {value!r}{unit} = {samples!r} samples"
        )
    return int(n)


@dataclass(frozen=True)
class GilbertElliott:
    """Two-state Markov burst loss: Good <-> Bad with per-sample transition probabilities.

    ``loss_good`` / ``loss_bad`` are the loss probabilities in each state.  The chain
    starts in its stationary distribution.
    """

    p_good_to_bad: float
    p_bad_to_good: float
    loss_good: float = 0.0
    loss_bad: float = 1.0

    def __post_init__(self) -> None:
        check_probability("p_good_to_bad", self.p_good_to_bad)
        check_probability("p_bad_to_good", self.p_bad_to_good)
        check_probability("loss_good", self.loss_good)
        check_probability("loss_bad", self.loss_bad)
        if self.p_good_to_bad + self.p_bad_to_good <= 0:
            raise ParameterError("p_good_to_bad + p_bad_to_good must be > 0, got 0")

    @property
    def stationary_bad(self) -> float:
        return self.p_good_to_bad / (self.p_good_to_bad + self.p_bad_to_good)

    @property
    def mean_loss(self) -> float:
        pb = self.stationary_bad
        return (1 - pb) * self.loss_good + pb * self.loss_bad


@dataclass(frozen=True)
class Outage:
    """The channel is down for packets sent in ``[start_s, end_s)`` seconds."""

    start_s: float
    end_s: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.start_s) and math.isfinite(self.end_s)):
            raise ParameterError(f"outage bounds must be finite, got {self!r}")
        if self.start_s < 0 or self.end_s <= self.start_s:
            raise ParameterError(
                f"outage needs 0 <= start_s < end_s, got start_s={self.start_s}, end_s={self.end_s}"
            )


@dataclass(frozen=True)
class ChannelModel:
    """One network channel (sensor->controller or controller->actuator).

    Parameters
    ----------
    delay_bound_samples : int
        m, the buffer's constant delay [samples], ``>= 0``.
    delivery_probability : float
        delta in [0, 1] (Bernoulli model; ignored when ``burst`` is set).
    burst : GilbertElliott or None
        Burst-loss model replacing the Bernoulli draw.
    late_probability, corruption_probability, duplicate_probability : float
        Per packet, in [0, 1].
    outages : sequence of Outage
        Scheduled down times [s].
    """

    delay_bound_samples: int = 0
    delivery_probability: float = 1.0
    burst: GilbertElliott | None = None
    late_probability: float = 0.0
    corruption_probability: float = 0.0
    duplicate_probability: float = 0.0
    outages: tuple[Outage, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        m = self.delay_bound_samples
        if isinstance(m, bool) or not isinstance(m, (int, np.integer)) or m < 0:
            raise ParameterError(
                f"delay_bound_samples must be a whole number of samples >= 0, got {m!r}"
            )
        check_probability("delivery_probability (delta)", self.delivery_probability)
        check_probability("late_probability", self.late_probability)
        check_probability("corruption_probability", self.corruption_probability)
        check_probability("duplicate_probability", self.duplicate_probability)
        object.__setattr__(self, "outages", tuple(self.outages))

    @property
    def effective_delivery(self) -> float:
        """Probability that a packet is usable, outages excluded."""
        base = (1.0 - self.burst.mean_loss) if self.burst else self.delivery_probability
        return base * (1.0 - self.late_probability) * (1.0 - self.corruption_probability)

    @property
    def is_bernoulli(self) -> bool:
        """True if usability is i.i.d. per packet (no bursts, no outages)."""
        return self.burst is None and not self.outages


@dataclass(frozen=True)
class ChannelRealisation:
    """The drawn fate of every packet; arrays of shape ``(S, K)`` (seeds, samples).

    ``delay`` is tau [samples]; ``usable[s, k]`` tells whether packet stamped ``k`` is
    released by its buffer at tick ``k + m``.
    """

    delivered: BoolArray
    delay: IntArray
    late: BoolArray
    corrupted: BoolArray
    duplicated: BoolArray
    in_outage: BoolArray
    usable: BoolArray
    delay_bound_samples: int

    @property
    def dropped_count(self) -> IntArray:
        """Packets not usable, per seed (the paper's PDS for one channel)."""
        out: IntArray = np.count_nonzero(~self.usable, axis=-1).astype(np.int64)
        return out


def _draw_one(
    model: ChannelModel, rng: np.random.Generator, n: int, T: float
) -> tuple[BoolArray, IntArray, BoolArray, BoolArray, BoolArray, BoolArray]:
    m = int(model.delay_bound_samples)
    width = max(m, 1)
    # Fixed draw order (the fault-injector node draws with this same function); a
    # draw whose probability is 0 is skipped, which keeps the order a function of
    # the model alone.
    zeros = np.zeros(n, dtype=bool)
    u_loss = rng.random(n) if (model.burst or model.delivery_probability < 1.0) else None
    late = rng.random(n) < model.late_probability if model.late_probability > 0 else zeros
    on_time_delay = rng.integers(0, width, size=n) if m > 1 else np.zeros(n, dtype=np.int64)
    late_delay = (
        rng.integers(width, 2 * width + 1, size=n) if late.any() else np.zeros(n, dtype=np.int64)
    )
    corrupted = (
        rng.random(n) < model.corruption_probability if model.corruption_probability > 0 else zeros
    )
    duplicated = (
        rng.random(n) < model.duplicate_probability if model.duplicate_probability > 0 else zeros
    )
    if u_loss is None:
        delivered = ~zeros
    elif model.burst is None:
        delivered = u_loss < model.delivery_probability
    else:
        ge = model.burst
        u_state = rng.random(n)
        bad = np.empty(n, dtype=bool)
        state_bad = u_state[0] < ge.stationary_bad
        for k in range(n):
            if k > 0:
                if state_bad:
                    state_bad = not (u_state[k] < ge.p_bad_to_good)
                else:
                    state_bad = bool(u_state[k] < ge.p_good_to_bad)
            bad[k] = state_bad
        loss_p = np.where(bad, ge.loss_bad, ge.loss_good)
        delivered = u_loss >= loss_p
    delay = np.where(late, late_delay, on_time_delay).astype(np.int64)
    t = np.arange(n) * T
    in_outage = np.zeros(n, dtype=bool)
    for o in model.outages:
        in_outage |= (t >= o.start_s - 1e-12) & (t < o.end_s - 1e-12)
    return delivered, delay, late, corrupted, duplicated, in_outage


def sample_channel(
    model: ChannelModel, rng: np.random.Generator, n_samples: int, T: float
) -> ChannelRealisation:
    """Draw the fate of ``n_samples`` packets of one seed; arrays of shape ``(1, n)``."""
    return sample_channels(model, [rng], n_samples, T)


def sample_channels(
    model: ChannelModel,
    rngs: Sequence[np.random.Generator],
    n_samples: int,
    T: float,
) -> ChannelRealisation:
    """Draw packet fates for many seeds, one Generator per seed; arrays ``(S, n)``."""
    if n_samples < 1:
        raise ParameterError(f"n_samples must be >= 1, got {n_samples!r}")
    parts = [_draw_one(model, rng, n_samples, T) for rng in rngs]
    delivered: BoolArray = np.stack([p[0] for p in parts])
    delay: IntArray = np.stack([p[1] for p in parts])
    late: BoolArray = np.stack([p[2] for p in parts])
    corrupted: BoolArray = np.stack([p[3] for p in parts])
    duplicated: BoolArray = np.stack([p[4] for p in parts])
    in_outage: BoolArray = np.stack([p[5] for p in parts])
    width = max(int(model.delay_bound_samples), 1)
    usable = delivered & ~corrupted & ~in_outage & (delay < width)
    return ChannelRealisation(
        delivered=delivered,
        delay=delay,
        late=late,
        corrupted=corrupted,
        duplicated=duplicated,
        in_outage=in_outage,
        usable=usable,
        delay_bound_samples=int(model.delay_bound_samples),
    )


def stack_fates(bus: ChannelRealisation, drawn: ChannelRealisation) -> ChannelRealisation:
    """The bus's packet fates with the random model's faults on top (``[network] model =
    "can"`` and a channel that also asks for losses, lateness, corruption, duplicates or
    outages): the bus decides the delay; a packet the random model makes late takes the
    larger of the two delays; the random model's on-time delay (uniform in [0, m)) is not
    used.  Arrays (S, K), both for the same seeds and channel."""
    late = drawn.late
    delay: IntArray = np.where(late, np.maximum(bus.delay, drawn.delay), bus.delay)
    delivered = bus.delivered & drawn.delivered
    width = max(int(bus.delay_bound_samples), 1)
    return ChannelRealisation(
        delivered=delivered, delay=delay, late=bus.late | late,
        corrupted=drawn.corrupted, duplicated=drawn.duplicated, in_outage=drawn.in_outage,
        usable=delivered & ~drawn.corrupted & ~drawn.in_outage & (delay < width),
        delay_bound_samples=bus.delay_bound_samples)


@dataclass(frozen=True)
class BusSettings:
    """The bus the packets cross when ``[network] model = "can"`` (docs/protocol.md, *The
    injector as the bus*): one CAN bus carrying the DBC's frames and other ECUs' traffic.

    Attributes
    ----------
    dbc : {"classic", "fd"}
        The scenario's frame format (which DBC's frames).
    bitrate, data_bitrate : float
        Nominal and CAN FD data-phase bit rates [bit/s].
    queue : {"priority", "fifo"}
        Every node's transmit queue.
    background_load : float
        The other ECUs' share of the bus, in [0, 0.9].
    bit_error_rate : float
        Probability that a bit is destroyed (errors are retransmitted; bus-off loses).
    """

    dbc: Literal["classic", "fd"] = "fd"
    bitrate: float = 500_000.0
    data_bitrate: float = 2_000_000.0
    queue: Literal["priority", "fifo"] = "priority"
    background_load: float = 0.0
    bit_error_rate: float = 0.0


class BusModel(Protocol):
    """What the bus model (:mod:`netsusp_core.canbus.network`, a layer above: it reads the
    DBC) gives the maths: both channels' packet fates, and the delay bounds its worst-case
    response times need."""

    def fates(self, bus: BusSettings, period_s: float, n_ticks: int, m_sc: int, m_ca: int,
              seeds: Sequence[int]) -> tuple[ChannelRealisation, ChannelRealisation]:
        """Sensor->controller and controller->actuator fates, arrays (S, K)."""
        ...

    def bounds(self, bus: BusSettings, period_s: float) -> dict[str, tuple[str, float]]:
        """Per channel (``sensor_to_controller``, ``controller_to_actuator``): its slowest
        message and R [s], the worst-case response time counted from the receiving stage's
        instant of the packet's own tick (m = ceil(R / T) suffices)."""
        ...


_BUS_MODEL: list[BusModel] = []


def register_bus_model(model: BusModel) -> None:
    """Make ``model`` the bus of ``model = "can"`` (:mod:`netsusp_core.canbus.network` does
    it when imported: ``import netsusp_core.canbus``; the node framework, the CLI and the
    prediction do; not the package netsusp_nodes, so the netns helper stays one thread)."""
    _BUS_MODEL[:] = [model]


def bus_model() -> BusModel:
    """The registered bus model (ParameterError if netsusp_core.canbus is not imported)."""
    if not _BUS_MODEL:
        raise ParameterError("network.model = 'can' needs the bus model: import "
                             "netsusp_core.canbus (it registers itself)")
    return _BUS_MODEL[0]


Payload = TypeVar("Payload")


class Forwarder(Generic[Payload]):
    """One channel of the fault-injecting network, for one seed: fates applied to packets.

    The packet stamped ``s`` (every frame of it) is dropped, or delayed ``delay[s]``
    samples, corrupted and duplicated as the realisation drew it -- the offline engine's
    fates, so the fault injector node and the simulator see the same network.  Time is
    the caller's: ``release_at(stamp, delay)`` says when a packet is due (a tick phase in
    lockstep, seconds in realtime) and :meth:`due` hands out what is due by then.

    ``counts``: frames seen, forwarded, dropped, delayed, late, corrupted, duplicated.
    """

    COUNTS = ("seen", "forwarded", "dropped", "delayed", "late", "corrupted", "duplicated")

    def __init__(self, fate: ChannelRealisation) -> None:
        self.fate = fate
        self.counts: Counter[str] = Counter()
        self._queue: list[tuple[float, int, Payload]] = []
        self._order = itertools.count()

    def offer(self, stamp: int, payload: Payload, release_at: Callable[[int, int], float],
              corrupt: Callable[[Payload, int], Payload]) -> None:
        """One frame of the packet stamped ``stamp`` enters the network."""
        self.counts["seen"] += 1
        f, s = self.fate, stamp
        if not 0 <= s < f.delivered.shape[1] or not f.delivered[0, s] or f.in_outage[0, s]:
            self.counts["dropped"] += 1
            return
        tau = int(f.delay[0, s])
        self.counts["delayed"] += tau > 0
        self.counts["late"] += bool(f.late[0, s])
        if f.corrupted[0, s]:
            payload = corrupt(payload, s)
            self.counts["corrupted"] += 1
        copies = 2 if f.duplicated[0, s] else 1
        self.counts["duplicated"] += copies - 1
        due = release_at(s, tau)
        for _ in range(copies):
            heapq.heappush(self._queue, (due, next(self._order), payload))

    def next_due(self) -> float | None:
        """When the earliest queued frame is due (None: nothing queued)."""
        return self._queue[0][0] if self._queue else None

    def due(self, upto: float) -> list[Payload]:
        """The frames due by ``upto``, in due order (then arrival order); they leave."""
        out = []
        while self._queue and self._queue[0][0] <= upto:
            out.append(heapq.heappop(self._queue)[2])
        self.counts["forwarded"] += len(out)
        return out


class Hop(Forwarder[Payload]):
    """One direction of the fault-injecting network, for one seed: the packet fates
    (:class:`Forwarder`), how far its sender has come, and a jitter per packet.

    Parameters
    ----------
    fate : ChannelRealisation
        The channel's fates, the offline engine's (one seed).
    jitter_s : float, optional
        Realtime: each packet is held a further uniform [0, jitter_s) [s] (0: none).
    rng : numpy.random.Generator, optional
        Draws the jitter (the seed's ``realtime_jitter`` stream; shared by both hops).
    """

    def __init__(self, fate: ChannelRealisation, jitter_s: float = 0.0,
                 rng: np.random.Generator | None = None) -> None:
        super().__init__(fate)
        self.jitter_s, self._rng = float(jitter_s), rng
        self._jitter = (-1, 0.0)  # (stamp, extra delay [s]): one per packet
        #: The sender's last finished tick: the last frame of its packet has been seen.
        self.done = -1
        #: Lockstep: the last tick phase whose due frames went out.
        self.flushed = -1

    def jitter(self, stamp: int) -> float:
        """The extra delay of the packet stamped ``stamp`` [s]: one draw per packet (its
        frames come one after the other)."""
        if self._jitter[0] != stamp:
            draw = 0.0 if self._rng is None else float(self._rng.uniform(0.0, self.jitter_s))
            self._jitter = (stamp, draw)
        return self._jitter[1]

    def through(self, last_tick: int, realtime: bool) -> bool:
        """The hop is through the run: lockstep, its phase of ``last_tick`` delivered;
        realtime, the sender's last packet seen and nothing left queued."""
        if realtime:
            return self.done >= last_tick and self.next_due() is None
        return self.flushed >= last_tick

    def tally(self) -> dict[str, int]:
        """Every count of :attr:`Forwarder.COUNTS`, zeros included."""
        return {c: self.counts[c] for c in self.COUNTS}

    def admits(self, stamp: int, authenticated: bool, last_sync: int,
               periods_since_sync: float | None, last_tick: int) -> bool:
        """May a frame stamped ``stamp`` enter the network?  Not if no sender can have made
        it: outside the run, or -- unless ``authenticated`` (the hop MAC verified it: it is
        the sender's, only the run bounds it) -- beyond :meth:`newest`.  Such a frame would
        move this hop's phase ahead of the plant (lockstep: barriers for ticks not run)."""
        bound = last_tick if authenticated else self.newest(last_sync, periods_since_sync,
                                                            last_tick)
        return 0 <= stamp <= bound

    def newest(self, last_sync: int, periods_since_sync: float | None, last_tick: int) -> int:
        """The highest stamp a sender can have made by now.

        A sample or a command of tick k follows SYNC(k) on the bus, so: the last SYNC
        seen (``last_sync``), or this hop's last packet + 1 (a lost SYNC stalls nothing),
        or in realtime the last SYNC plus the periods since it came (+ 1); never beyond
        ``last_tick``.
        """
        newest = max(last_sync, self.done + 1)
        if periods_since_sync is not None:
            newest = max(newest, last_sync + math.floor(periods_since_sync) + 1)
        return min(newest, last_tick)


class Hops(Generic[Payload]):
    """One direction of the network for L loops sharing the bus (the full car's corners),
    each loop's :class:`Hop` with its own fates; the quarter car has one.

    A lockstep phase is a tick of the direction: it is through when every loop's sender
    has finished it (:attr:`done`, the least of the hops'), and :meth:`flush` hands out
    what every hop has due by then, in loop order.  The receiving stage waits for the
    one FAULT_STATS of the phase: all corners' packets of that tick are out before it.
    """

    def __init__(self, hops: Sequence[Hop[Payload]]) -> None:
        self.hops = tuple(hops)

    @property
    def done(self) -> int:
        """The last tick every loop's sender has finished."""
        return min(h.done for h in self.hops)

    @property
    def flushed(self) -> int:
        """Lockstep: the last phase whose due frames went out."""
        return self.hops[0].flushed

    def next_due(self) -> float | None:
        """When the earliest frame queued in any hop is due (None: nothing queued)."""
        due = [t for h in self.hops if (t := h.next_due()) is not None]
        return min(due) if due else None

    def flush(self, horizon: Callable[[int], float]) -> list[Payload]:
        """Lockstep: the next phase (at most :attr:`done`); its frames due by
        ``horizon(phase)``, hop by hop (realtime: what is due now, phase as lockstep)."""
        flushed = min(self.flushed + 1, self.done)
        out: list[Payload] = []
        for h in self.hops:
            h.flushed = flushed
            out += h.due(horizon(flushed))
        return out

    def due(self, upto: float) -> list[Payload]:
        """Every hop's frames due by ``upto``."""
        return [p for h in self.hops for p in h.due(upto)]

    def through(self, last_tick: int, realtime: bool) -> bool:
        return all(h.through(last_tick, realtime) for h in self.hops)

    @property
    def counts(self) -> Counter[str]:
        """The hops' :attr:`Forwarder.counts` added."""
        return sum((h.counts for h in self.hops), Counter())

    def tally(self) -> dict[str, int]:
        """Every count of :attr:`Forwarder.COUNTS` over the hops, zeros included."""
        c = self.counts
        return {name: c[name] for name in Forwarder.COUNTS}
