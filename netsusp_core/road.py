"""Irregular road excitation, paper eq. (4)-(7), and ISO 8608 road classes.

The road velocity ``v(t) = dz_r/dt`` [m/s] is the sum of ``p`` cosines of eq. (5)::

    v(t) = a * sum_{i=0}^{p-1} cos(omega_i t + theta_i),
    a = 0.2 v0 sqrt(pi G_d(Omega0) / l),   omega_i = beta1 omega_n + i 2 pi v0 / l,

and it is the output ``v(k) = F w(k)`` of the exosystem ``w(k+1) = G w(k)`` of
eq. (6)-(7).  The exosystem state (shape ``(2p,)``) is ``[positions; velocities]`` of
``p`` harmonic oscillators; the velocities are the cosines, so ``F = [0..0, 1..1]``.
Initial state from the phases (docs/derivation.md section 2)::

    w_i(0)     = a sin(theta_i) / omega_i       (i < p)
    w_{p+i}(0) = a cos(theta_i)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from netsusp_core.errors import ParameterError
from netsusp_core.plant import PAPER_TABLE1, QuarterCarParameters, check_positive
from netsusp_core.types import FloatArray

__all__ = [
    "ISO_8608_CLASSES",
    "RoadParameters",
    "Exosystem",
    "road_class_gd",
    "number_of_cosines",
    "exosystem",
    "draw_phases",
    "initial_state",
    "road_velocity",
    "road_projection",
    "RoadFeed",
    "displacement_psd",
]

#: ISO 8608 road classes by their geometric-mean displacement PSD G_d(n0) at
#: n0 = 0.1 cycle/m, in m^3 (each class is 4x the previous one).
ISO_8608_CLASSES: dict[str, float] = {
    "A": 16e-6,
    "B": 64e-6,
    "C": 256e-6,
    "D": 1024e-6,
    "E": 4096e-6,
    "F": 16384e-6,
    "G": 65536e-6,
    "H": 262144e-6,
}


def road_class_gd(road_class: str) -> float:
    """G_d(Omega_0) [m^3] of ISO 8608 class ``'A'``..``'H'``."""
    key = str(road_class).strip().upper()
    if key not in ISO_8608_CLASSES:
        raise ParameterError(
            f"road class must be one of {', '.join(ISO_8608_CLASSES)}, got {road_class!r}"
        )
    return ISO_8608_CLASSES[key]


@dataclass(frozen=True)
class RoadParameters:
    """Road and speed parameters of Table 1 (eq. (4)-(5)).

    Parameters
    ----------
    gd0 : float
        G_d(Omega_0), road roughness [m^3].
    velocity : float
        v0, vehicle speed [m/s].
    length : float
        l, road length [m].
    n1, n2 : float
        PSD exponents of eq. (4) (they do not enter eq. (5)).
    beta1, beta2 : float
        Band limits relative to omega_n, ``0 < beta1 < 1 < beta2``.
    """

    gd0: float = 64e-6
    velocity: float = 20.0
    length: float = 400.0
    n1: float = 2.0
    n2: float = 1.5
    beta1: float = 0.5
    beta2: float = 5.0

    def __post_init__(self) -> None:
        check_positive("gd0 (G_d(Omega_0), m^3)", self.gd0)
        check_positive("velocity (v0, m/s)", self.velocity)
        check_positive("length (l, m)", self.length)
        check_positive("n1", self.n1)
        check_positive("n2", self.n2)
        if not (0.0 < self.beta1 < 1.0):
            raise ParameterError(f"beta1 must satisfy 0 < beta1 < 1, got {self.beta1!r}")
        if not (self.beta2 > 1.0 and math.isfinite(self.beta2)):
            raise ParameterError(f"beta2 must be a finite number > 1, got {self.beta2!r}")

    @classmethod
    def for_class(cls, road_class: str, **kwargs: float) -> RoadParameters:
        """Parameters with ``gd0`` of ISO 8608 class ``road_class``."""
        return cls(gd0=road_class_gd(road_class), **kwargs)

    def amplitude(self) -> float:
        """a = 0.2 v0 sqrt(pi G_d(Omega_0) / l) [m/s], the amplitude of each cosine in (5)."""
        return 0.2 * self.velocity * math.sqrt(math.pi * self.gd0 / self.length)


def number_of_cosines(road: RoadParameters, plant: QuarterCarParameters = PAPER_TABLE1) -> int:
    """p: the one integer in ``[X + 1, X + 2)``, ``X = (beta2-beta1) omega_n l / (2 pi v0)``."""
    X = (
        (road.beta2 - road.beta1)
        * plant.body_natural_frequency
        * road.length
        / (2.0 * math.pi * road.velocity)
    )
    p = math.ceil(X + 1.0)
    # ceil is exact except for rounding right at an integer; keep p in [X+1, X+2).
    if p >= X + 2.0:
        p -= 1
    if p > 4096:
        raise ParameterError(
            f"the road needs p={p} cosines (limit 4096); raise velocity or shorten length"
        )
    return p


def displacement_psd(
    spatial_frequency: FloatArray, road: RoadParameters, omega0: float = 0.1
) -> FloatArray:
    """G_d(Omega) of eq. (4) as printed, for spatial frequency Omega [cycle/m].

    The paper writes ``G_d(Omega0) (2 pi Omega)^{-n}``; it is reported for plots
    only: eq. (5), which generates the road, does not use it.
    """
    Om = np.asarray(spatial_frequency, dtype=np.float64)
    n = np.where(Om <= omega0, road.n1, road.n2)
    out: FloatArray = road.gd0 * (2.0 * np.pi * Om) ** (-n)
    return out


@dataclass(frozen=True)
class Exosystem:
    """w(k+1) = G w(k), v(k) = F w(k) (eq. (6)-(7)).

    Shapes: ``G`` (2p, 2p), ``F`` (1, 2p), ``omegas`` (p,) [rad/s]; ``amplitude`` [m/s].
    """

    G: FloatArray
    G_inv: FloatArray
    F: FloatArray
    G_tilde: FloatArray
    omegas: FloatArray
    amplitude: float
    T: float
    road: RoadParameters

    @property
    def p(self) -> int:
        return int(self.omegas.shape[0])


def exosystem(
    T: float, road: RoadParameters, plant: QuarterCarParameters = PAPER_TABLE1
) -> Exosystem:
    """Build (G, F) of eq. (7) for sample period ``T`` [s].

    ``G = e^{G_tilde T}`` is formed block by block in closed form (each oscillator
    ``[[cos wT, sin wT / w], [-w sin wT, cos wT]]``); tests check it equals
    :func:`scipy.linalg.expm` of eq. (7)'s ``G_tilde``.
    """
    T = check_positive("T (sample period, s)", T)
    p = number_of_cosines(road, plant)
    wn = plant.body_natural_frequency
    omegas: FloatArray = road.beta1 * wn + np.arange(p, dtype=np.float64) * (
        2.0 * np.pi * road.velocity / road.length
    )
    c, s = np.cos(omegas * T), np.sin(omegas * T)
    G = np.zeros((2 * p, 2 * p))
    idx = np.arange(p)
    G[idx, idx] = c
    G[idx, p + idx] = s / omegas
    G[p + idx, idx] = -omegas * s
    G[p + idx, p + idx] = c
    G_inv = np.zeros((2 * p, 2 * p))  # e^{-G_tilde T}: the same blocks with -T
    G_inv[idx, idx] = c
    G_inv[idx, p + idx] = -s / omegas
    G_inv[p + idx, idx] = omegas * s
    G_inv[p + idx, p + idx] = c
    G_tilde = np.zeros((2 * p, 2 * p))
    G_tilde[idx, p + idx] = 1.0
    G_tilde[p + idx, idx] = -(omegas**2)
    F = np.concatenate([np.zeros(p), np.ones(p)])[None, :]
    return Exosystem(
        G=G,
        G_inv=G_inv,
        F=F,
        G_tilde=G_tilde,
        omegas=omegas,
        amplitude=road.amplitude(),
        T=T,
        road=road,
    )


def exosystem_expm(exo: Exosystem) -> FloatArray:
    """``expm(G_tilde T)`` computed generically (for checking :func:`exosystem`)."""
    import scipy.linalg  # lazily: nodes that need no design never load scipy (docs/vm.md)
    out: FloatArray = scipy.linalg.expm(exo.G_tilde * exo.T)
    return out


def draw_phases(rng: np.random.Generator, p: int, n_seeds: int | None = None) -> FloatArray:
    """Random phases theta_i uniform in [0, 2 pi); shape ``(p,)`` or ``(n_seeds, p)``."""
    shape: tuple[int, ...] = (p,) if n_seeds is None else (n_seeds, p)
    out: FloatArray = rng.uniform(0.0, 2.0 * np.pi, size=shape)
    return out


def initial_state(exo: Exosystem, phases: FloatArray) -> FloatArray:
    """w(0) such that F w(k) equals eq. (5) at t = kT; shape ``(..., 2p)``."""
    th = np.asarray(phases, dtype=np.float64)
    if th.shape[-1] != exo.p:
        raise ParameterError(f"phases must have last axis p={exo.p}, got shape {th.shape}")
    a = exo.amplitude
    out: FloatArray = np.concatenate([a * np.sin(th) / exo.omegas, a * np.cos(th)], axis=-1)
    return out


def road_velocity(exo: Exosystem, phases: FloatArray, t: FloatArray) -> FloatArray:
    """Eq. (5) evaluated directly: v(t) [m/s] for phases ``(..., p)`` and times ``t`` (n,).

    Returns shape ``(..., n)``.
    """
    th = np.asarray(phases, dtype=np.float64)[..., None, :]
    tt = np.asarray(t, dtype=np.float64)[:, None]
    out: FloatArray = exo.amplitude * np.cos(exo.omegas * tt + th).sum(axis=-1)
    return out


def road_projection(
    exo: Exosystem, L: FloatArray, phases: FloatArray, n_ticks: int, start_tick: int = 0
) -> FloatArray:
    """``L w(k)`` for k = 0..n_ticks-1 and many seeds at once, in closed form.

    Parameters
    ----------
    L : (r, 2p) array
        Linear functionals of the exosystem state.
    phases : (S, p) array
        Road phases per seed.
    start_tick : int
        First tick k (may be negative: the exosystem runs backwards as well).

    Returns
    -------
    (n_ticks, r, S) array
        ``out[k, :, s] = L w_s(k)`` with ``w_s(k) = G^k w_s(0)`` (tick-major, so the
        engine reads each tick's terms as contiguous rows).

    Notes
    -----
    With ``phi = omega_i k T + theta_i``, ``w_i(k) = a sin(phi)/omega_i`` and
    ``w_{p+i}(k) = a cos(phi)``; expanding the angle sums makes ``L w(k)`` a matrix
    product of ``[cos theta, sin theta]`` (S, 2p) with a fixed (2p, n_ticks r) matrix,
    so the whole road contribution costs one BLAS call (docs/derivation.md section 9).
    """
    L = np.atleast_2d(np.asarray(L, dtype=np.float64))
    th = np.atleast_2d(np.asarray(phases, dtype=np.float64))
    p = exo.p
    r = L.shape[0]
    alpha = exo.amplitude * L[:, :p] / exo.omegas  # (r, p)
    beta = exo.amplitude * L[:, p:]  # (r, p)
    wk = np.outer(exo.omegas, np.arange(start_tick, start_tick + n_ticks) * exo.T)  # (p, K)
    sk, ck = np.sin(wk), np.cos(wk)
    # M1[i, k, r] multiplies cos(theta_i); M2 multiplies sin(theta_i).
    M1 = sk[:, :, None] * alpha.T[:, None, :] + ck[:, :, None] * beta.T[:, None, :]
    M2 = ck[:, :, None] * alpha.T[:, None, :] - sk[:, :, None] * beta.T[:, None, :]
    M = np.concatenate([M1, M2], axis=0).reshape(2 * p, n_ticks * r)
    trig = np.concatenate([np.cos(th), np.sin(th)], axis=1)  # (S, 2p)
    out: FloatArray = (M.T @ trig.T).reshape(n_ticks, r, th.shape[0])
    return out


class RoadFeed:
    """Linear functionals ``L w(k)`` of the road, tick by tick, for ``S`` loops.

    The one road integration of netsusp: the offline engine (S seeds) and each node
    (S = 1) read the road through it, so both compute the same numbers the same way.
    Values come from :func:`road_projection` (closed form, no accumulated rounding),
    computed a chunk of ticks at a time so that a run of any length needs bounded
    memory.

    Parameters
    ----------
    exo : Exosystem
        The road exosystem of eq. (6)-(7).
    L : (r, 2p) array
        The functionals wanted (e.g. ``F`` for v(k), ``D_w`` for the plant's road term).
    phases : (S, p) array or None
        Road phases per loop [rad]; None switches the road off (every value is 0).
    history : int, optional
        How many past ticks :meth:`past` must reach back (>= 0).
    batch : int, optional
        S when ``phases`` is None.
    ticks : int, optional
        The run length, if known: no chunk reaches beyond it.

    Examples
    --------
    >>> from netsusp_core.road import RoadParameters, exosystem
    >>> exo = exosystem(0.1, RoadParameters())
    >>> feed = RoadFeed(exo, exo.F, np.zeros((1, exo.p)))
    >>> bool(np.isclose(feed.at(0)[0, 0], exo.amplitude * exo.p))  # v(0) = a * sum cos(0)
    True
    """

    #: Largest chunk kept, in floats (32 MiB).
    CHUNK_FLOATS = 1 << 22
    #: Bound on rows x cosines x ticks per chunk: one chunk costs well under 1 ms for S = 1,
    #: so a node's tick never stalls on the road (4096 ticks cost 0.2 s here).
    CHUNK_WORK = 1 << 16

    def __init__(
        self,
        exo: Exosystem,
        L: FloatArray,
        phases: FloatArray | None,
        *,
        history: int = 0,
        batch: int = 1,
        ticks: int | None = None,
    ) -> None:
        self.exo = exo
        self.L = np.atleast_2d(np.asarray(L, dtype=np.float64))
        if self.L.shape[1] != 2 * exo.p:
            raise ParameterError(f"L must have 2p={2 * exo.p} columns, got shape {self.L.shape}")
        if history < 0:
            raise ParameterError(f"history must be >= 0 ticks, got {history}")
        self.history = int(history)
        self.phases = None if phases is None else np.atleast_2d(np.asarray(phases, np.float64))
        self.batch = batch if self.phases is None else self.phases.shape[0]
        rows = self.L.shape[0]
        self.chunk_ticks = int(max(16, min(4096, self.CHUNK_FLOATS // (rows * self.batch),
                                           self.CHUNK_WORK // (rows * exo.p))))
        if ticks is not None:
            self.chunk_ticks = max(1, min(self.chunk_ticks, int(ticks)))
        self._start: int | None = None  # first tick of the chunk (history included)
        self._values: FloatArray = np.zeros((0, rows, self.batch))

    def _load(self, k: int) -> int:
        """Make tick ``k`` (and its history) resident; return its row in the chunk."""
        first = k - self.history
        if self._start is None or not (
            self._start <= first and k < self._start + self._values.shape[0]
        ):
            self._start = first
            n = self.history + self.chunk_ticks
            if self.phases is None:
                self._values = np.zeros((n, self.L.shape[0], self.batch))
            else:
                self._values = road_projection(self.exo, self.L, self.phases, n, start_tick=first)
        return k - self._start

    def at(self, k: int) -> FloatArray:
        """``L w(k)``, shape (r, S)."""
        i = self._load(k)  # before reading _values: loading replaces it
        out: FloatArray = self._values[i]
        return out

    def past(self, k: int) -> FloatArray:
        """``L w(k - history) .. L w(k - 1)`` (oldest first), shape (history, r, S)."""
        i = self._load(k)
        out: FloatArray = self._values[i - self.history : i]
        return out
