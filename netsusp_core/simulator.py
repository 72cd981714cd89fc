"""The closed loop, offline: many seeds x one scenario in one vectorised numpy run.

Order of one tick ``k`` (the nodes follow the same order, docs/derivation.md s. 8)::

    1. the sensor samples x(k) and sends it stamped k; buffer 1 stores it if usable
    2. buffer 1 releases xbar(k) (stamp k - m_sc, or holds); the controller computes
       u(k) and sends it stamped k; buffer 2 stores it if usable
    3. buffer 2 releases u_bar(k) (stamp k - m_ca, or holds); the plant outputs
       y_c(k) = C x(k) + E u_bar(k) and moves to x(k+1) = A x + B u_bar + D_w w(k)

The exosystem does not depend on the control, so every road functional the loop
needs (D_w w, Psi w, Kw w for all ticks and seeds) is computed before the loop in one
matrix product (:func:`netsusp_core.road.road_projection`).  The buffers, the
controller and the plant stepped here are the same classes the nodes use with a
batch of one.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from netsusp_core.buffers import PlayoutBuffer
from netsusp_core.channels import (
    ChannelModel,
    ChannelRealisation,
    sample_channels,
    stream_rng,
)
from netsusp_core.controller import Controller, ControllerMatrices, RoadTerms
from netsusp_core.design import ControlLaw, NetworkedSystem, RoadCoupling
from netsusp_core.errors import ParameterError
from netsusp_core.metrics import RunMetrics, run_metrics
from netsusp_core.observer import RoadObserver
from netsusp_core.road import Exosystem, draw_phases, initial_state, road_projection
from netsusp_core.types import BoolArray, FloatArray, IntArray

__all__ = [
    "LoopSpec",
    "Realisation",
    "BatchResult",
    "PlantStepper",
    "ExosystemState",
    "draw_realisation",
    "simulate",
    "Quantiser",
]

#: A map from physical values to what the wire delivers (same shape in and out).
Quantiser = Callable[[FloatArray], FloatArray]

#: A state beyond this magnitude counts as diverged (m or m/s; physical runs are < 10).
DIVERGENCE_LIMIT = 1e6


@dataclass(frozen=True)
class LoopSpec:
    """A scenario for the engine: system, the two channels and the run length."""

    system: NetworkedSystem
    sensor_to_controller: ChannelModel
    controller_to_actuator: ChannelModel
    n_ticks: int

    def __post_init__(self) -> None:
        if self.sensor_to_controller.delay_bound_samples != self.system.m_sc:
            raise ParameterError(
                "sensor_to_controller.delay_bound_samples="
                f"{self.sensor_to_controller.delay_bound_samples} must equal m_sc={self.system.m_sc}"
            )
        if self.controller_to_actuator.delay_bound_samples != self.system.m_ca:
            raise ParameterError(
                "controller_to_actuator.delay_bound_samples="
                f"{self.controller_to_actuator.delay_bound_samples} must equal"
                f" m_ca={self.system.m_ca}"
            )
        if int(self.n_ticks) < 1:
            raise ParameterError(f"n_ticks must be >= 1, got {self.n_ticks!r}")


@dataclass(frozen=True)
class Realisation:
    """Everything random in a batch of runs: road phases and both channels' packet fates."""

    seeds: tuple[int, ...]
    phases: FloatArray  # (S, p) [rad]
    sensor_to_controller: ChannelRealisation
    controller_to_actuator: ChannelRealisation


def draw_realisation(spec: LoopSpec, seeds: Sequence[int]) -> Realisation:
    """Draw road phases and channel fates, one independent stream per seed and use."""
    seeds = tuple(int(s) for s in seeds)
    if not seeds:
        raise ParameterError("seeds must not be empty")
    p = spec.system.exo.p
    phases = np.stack([draw_phases(stream_rng(s, "road"), p) for s in seeds])
    T = spec.system.plant.T
    sc = sample_channels(
        spec.sensor_to_controller,
        [stream_rng(s, "sensor_to_controller") for s in seeds],
        spec.n_ticks,
        T,
    )
    ca = sample_channels(
        spec.controller_to_actuator,
        [stream_rng(s, "controller_to_actuator") for s in seeds],
        spec.n_ticks,
        T,
    )
    return Realisation(
        seeds=seeds, phases=phases, sensor_to_controller=sc, controller_to_actuator=ca
    )


class PlantStepper:
    """The sampled plant for ``batch`` loops: ``x(k+1) = A x + B u_bar + D_w w(k)``.

    Feature-major: ``x`` is (4, S).
    """

    def __init__(self, system: NetworkedSystem, batch: int = 1, x0: FloatArray | None = None):
        self.A = system.A
        self.B = system.B
        self.C = system.plant.C
        self.E = system.plant.E
        self.x: FloatArray = np.zeros((4, batch))
        if x0 is not None:
            self.x[:] = np.asarray(x0, dtype=np.float64).reshape(4, -1)

    def output(self, u_applied: FloatArray) -> FloatArray:
        """y_c(k) = C x(k) + E u_bar(k), shape (3, S)."""
        out: FloatArray = self.C @ self.x + self.E * u_applied
        return out

    def advance(self, u_applied: FloatArray, dw_w: FloatArray) -> None:
        """Move to x(k+1); ``u_applied`` (S,) [N], ``dw_w`` = D_w w(k) (4, S)."""
        self.x = self.A @ self.x + self.B * u_applied + dw_w


class ExosystemState:
    """w(k) of one loop, advanced with ``w(k+1) = G w(k)`` (node API); w is (2p,)."""

    def __init__(self, exo: Exosystem, phases: FloatArray) -> None:
        self.exo = exo
        self.w: FloatArray = initial_state(exo, np.asarray(phases, dtype=np.float64).ravel())
        self.k = 0

    def advance(self) -> None:
        self.w = self.exo.G @ self.w
        self.k += 1

    def velocity(self) -> float:
        """v(k) = F w(k) [m/s]."""
        return float(self.exo.F[0] @ self.w)


@dataclass(frozen=True)
class BatchResult:
    """Trajectories of a batch; (S, K, ...) arrays, K = n_ticks."""

    seeds: tuple[int, ...]
    x: FloatArray  # (S, K, 4) plant state at each tick
    y: FloatArray  # (S, K, 3) y_c(k): [SMA m/s^2, SD m, TD m]
    u_command: FloatArray  # (S, K) u(k) the controller sent [N]
    u_applied: FloatArray  # (S, K) u_bar(k) buffer 2 applied [N]
    usable_sc: BoolArray  # (S, K) packet stamped k usable by buffer 1
    usable_ca: BoolArray  # (S, K)
    diverged: BoolArray  # (S,)

    @property
    def drops(self) -> IntArray:
        """PDS per seed: packets of both channels not usable by their buffer."""
        out: IntArray = np.count_nonzero(~self.usable_sc, axis=1) + np.count_nonzero(
            ~self.usable_ca, axis=1
        )
        return out

    def metrics(self, weights: object) -> list[RunMetrics]:
        from netsusp_core.design import CostWeights

        if not isinstance(weights, CostWeights):
            raise ParameterError(f"weights must be CostWeights, got {type(weights).__name__}")
        y = np.where(self.diverged[:, None, None], np.inf, self.y)
        u = np.where(self.diverged[:, None], np.inf, self.u_applied)
        return run_metrics(y, u, weights, self.drops)


class RoadSchedule:
    """The road terms of every tick and seed, computed before the loop (:meth:`at`).

    The exosystem does not depend on u, so the projections are one BLAS call
    (:func:`~netsusp_core.road.road_projection`).  With the paper's ZOH coupling
    ``D_w = D F`` has rank one: only v(k) and Kw w(k) are projected, and per tick
    ``D_w w(k) = D v(k)`` and ``Psi w(k) = sum_{i=1}^{m_sc} A^{i-1} D v(k-i)`` (a short
    filter over past road velocities; docs/derivation.md s. 9): 2 projected rows
    instead of 9, and no (K, 4, S) arrays.
    """

    def __init__(
        self, spec: LoopSpec, mat: ControllerMatrices, phases: FloatArray | None, batch: int
    ) -> None:
        system = spec.system
        K, self.msc = spec.n_ticks, system.m_sc
        exo = system.exo
        self.zoh = system.coupling is RoadCoupling.ZOH
        if phases is None:  # road switched off
            self.zoh = False
            self.proj = np.zeros((K, 9, batch))
            return
        if self.zoh:
            L = np.vstack([exo.F, mat.Kw[None, :]])
            proj = road_projection(exo, L, phases, K + self.msc, start_tick=-self.msc)
            self.v = np.ascontiguousarray(proj[:, 0])  # (K + m_sc, S): v(-m_sc) .. v(K-1)
            self.kw = np.ascontiguousarray(proj[self.msc :, 1])  # (K, S)
            self.D = system.plant.D  # (4, 1)
            # column j multiplies v(k - m_sc + j): A^{m_sc-1-j} D
            cols = [np.linalg.matrix_power(system.A, self.msc - 1 - j) @ self.D[:, 0]
                    for j in range(self.msc)]
            self.M_psi = np.array(cols).T.reshape(4, self.msc)
        else:
            L = np.vstack([mat.Dw, mat.Psi, mat.Kw[None, :]])
            self.proj = road_projection(exo, L, phases, K)  # (K, 9, S)

    def at(self, k: int) -> RoadTerms:
        if self.zoh:
            msc = self.msc
            v_k = self.v[k + msc]
            psi = self.M_psi @ self.v[k : k + msc] if msc else np.zeros((4, v_k.shape[0]))
            return RoadTerms(kw_w=self.kw[k], psi_w=psi, dw_w=self.D * v_k)
        p = self.proj[k]
        return RoadTerms(kw_w=p[8], psi_w=p[4:8], dw_w=p[0:4])


def simulate(
    spec: LoopSpec,
    law: ControlLaw,
    seeds: Sequence[int] | None = None,
    *,
    realisation: Realisation | None = None,
    x0: FloatArray | None = None,
    road: bool = True,
    quantise_state: Quantiser | None = None,
    quantise_force: Quantiser | None = None,
    quantise_road: Quantiser | None = None,
    road_information: str = "paper",
) -> BatchResult:
    """Run the closed loop for every seed at once.

    Parameters
    ----------
    spec : LoopSpec
    law : ControlLaw
        From :func:`netsusp_core.design.design`.
    seeds : sequence of int
        Scenario seeds (ignored when ``realisation`` is given).
    realisation : Realisation, optional
        Pre-drawn randomness (e.g. shared by several controllers for paired comparison).
    x0 : (4,) array, optional
        Initial plant state (default 0, as in the paper).
    road : bool
        False switches the road off (homogeneous response; used to check the
        stability model).
    quantise_state, quantise_force, quantise_road : callable, optional
        What the wire does to x(k), u(k) and v(k) (the DBC's scaling).
    road_information : {"paper", "observer"}
        ``paper``: the controller knows w(k) (the paper's assumption; the node
        regenerates it from the road seed).  ``observer``: it estimates w(k) from the
        road velocity that travels with each sample through buffer 1
        (:class:`netsusp_core.observer.RoadObserver`).
    """
    if road_information not in ("paper", "observer"):
        raise ParameterError(
            f"road_information must be 'paper' or 'observer', got {road_information!r}"
        )
    observe = road_information == "observer"
    if realisation is None:
        if seeds is None:
            raise ParameterError("give seeds or a realisation")
        realisation = draw_realisation(spec, seeds)
    S, K = len(realisation.seeds), spec.n_ticks
    if realisation.sensor_to_controller.usable.shape != (S, K):
        raise ParameterError(
            f"realisation has shape {realisation.sensor_to_controller.usable.shape},"
            f" spec needs {(S, K)}"
        )
    system = spec.system
    controller = Controller(system, law, S)
    schedule = RoadSchedule(spec, controller.mat, realisation.phases if road else None, S)
    usable_sc = np.ascontiguousarray(realisation.sensor_to_controller.usable.T)  # (K, S)
    usable_ca = np.ascontiguousarray(realisation.controller_to_actuator.usable.T)
    # Buffer 1 carries [x(k); v(k)]: the road sample shares the state's packet fate.
    buffer1 = PlayoutBuffer(system.m_sc, 5 if observe else 4, S)
    observer = RoadObserver(system.exo, system.m_sc, S) if observe else None
    v_true = (
        road_projection(system.exo, system.exo.F, realisation.phases, K)[:, 0]
        if observe
        else None
    )
    buffer2 = PlayoutBuffer(system.m_ca, 1, S)
    plant = PlantStepper(system, S, x0)
    xs = np.empty((K, 4, S))
    ys = np.empty((K, 3, S))
    u_cmd = np.empty((K, S))
    u_app = np.empty((K, S))
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(K):
            xs[k] = plant.x
            sent = plant.x if quantise_state is None else quantise_state(plant.x.T).T
            if observer is not None and v_true is not None:
                v = v_true[k] if quantise_road is None else quantise_road(v_true[k])
                sent = np.vstack([sent, v[None, :]])
            buffer1.receive_many(k, sent, usable_sc[k])
            xbar, stamp = buffer1.release(k)
            true_road = schedule.at(k)
            if observer is not None:
                w_hat = observer.step(stamp == k - system.m_sc, xbar[4])
                terms = controller.road_terms(w_hat)
                xbar = xbar[:4]
            else:
                terms = true_road
            u = controller.step(k, xbar, stamp, terms)
            u_cmd[k] = u
            sent_u = u if quantise_force is None else quantise_force(u)
            buffer2.receive_many(k, sent_u[None, :], usable_ca[k])
            ubar = buffer2.release(k)[0][0]
            u_app[k] = ubar
            ys[k] = plant.output(ubar)
            plant.advance(ubar, true_road.dw_w)
        # NaN propagates through max and fails the comparison: counted as diverged.
        diverged = ~(np.abs(xs).max(axis=(0, 1)) <= DIVERGENCE_LIMIT)
    return BatchResult(
        seeds=realisation.seeds,
        x=xs.transpose(2, 0, 1),
        y=ys.transpose(2, 0, 1),
        u_command=u_cmd.T,
        u_applied=u_app.T,
        usable_sc=realisation.sensor_to_controller.usable,
        usable_ca=realisation.controller_to_actuator.usable,
        diverged=diverged,
    )
