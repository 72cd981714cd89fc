"""Road-state observer: estimate the exosystem state w(k) from delayed road samples.

The controller's "observer" mode does not regenerate the road from its seed; it
learns it from the ROAD frames (road velocity ``v(s) = F w(s)`` stamped ``s``) that
come through buffer 1 together with the state (same packet fate).  The exosystem
``w(k+1) = G w(k)`` is observable from ``v`` (p distinct frequencies), so a
steady-state Kalman predictor converges::

    w_s <- G w_s                                  (advance the estimate at stamp time)
    w_s <- w_s + L (v(s) - F w_s)                 (when buffer 1 released a fresh sample)
    w_hat(k) = G^{m_sc} w_s                       (predict to the present)

``L`` comes from the filter Riccati equation with small process noise ``q`` (the
exosystem is exact, so only a little is needed to keep the gain from vanishing) and
measurement noise ``r`` (the ROAD signal's quantisation, resolution^2 / 12).
Shapes: w (2p, S).  See docs/derivation.md s. 11.
"""

from __future__ import annotations

import numpy as np

from netsusp_core.errors import SolverError
from netsusp_core.road import Exosystem
from netsusp_core.types import BoolArray, FloatArray

__all__ = ["RoadObserver", "observer_gain"]


def observer_gain(exo: Exosystem, process_noise: float, measurement_noise: float) -> FloatArray:
    """Steady-state Kalman gain L (2p,) for ``w(k+1) = G w + n``, ``v = F w + e``."""
    q = exo.G.shape[0]
    Qn = process_noise * np.eye(q)
    Rn = np.array([[measurement_noise]])
    try:
        import scipy.linalg  # lazily: nodes that need no design never load scipy (docs/vm.md)
        Pf = scipy.linalg.solve_discrete_are(exo.G.T, exo.F.T, Qn, Rn)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise SolverError(f"road observer Riccati equation failed ({exc})") from exc
    S = exo.F @ Pf @ exo.F.T + Rn
    L: FloatArray = (Pf @ exo.F.T / S)[:, 0]
    rho = float(np.max(np.abs(np.linalg.eigvals(exo.G - exo.G @ np.outer(L, exo.F[0])))))
    if not rho < 1.0:
        raise SolverError(f"road observer is not convergent: rho = {rho:.6g} >= 1")
    return L


class RoadObserver:
    """Kalman predictor of w(k) from buffer-1 road samples, for ``batch`` loops."""

    def __init__(
        self,
        exo: Exosystem,
        m_sc: int,
        batch: int = 1,
        *,
        process_noise: float | None = None,
        measurement_noise: float = 1e-10,
    ) -> None:
        self.exo = exo
        self.m_sc = int(m_sc)
        a2 = exo.amplitude**2
        self.L = observer_gain(
            exo, process_noise if process_noise is not None else 1e-6 * a2, measurement_noise
        )
        self.G_msc = np.linalg.matrix_power(exo.G, self.m_sc)
        self.w_s: FloatArray = np.zeros((exo.G.shape[0], batch))  # estimate of w(k - m_sc)

    def step(self, fresh: BoolArray, v_sample: FloatArray) -> FloatArray:
        """Advance to tick k and return w_hat(k) (2p, S).

        ``fresh`` (S,) says whether buffer 1 released the sample stamped k - m_sc this
        tick; ``v_sample`` (S,) is its road velocity [m/s] (ignored where not fresh).
        The caller calls this once per tick, starting at k = 0.
        """
        self.w_s = self.exo.G @ self.w_s
        innovation = np.where(fresh, v_sample - self.exo.F[0] @ self.w_s, 0.0)
        self.w_s = self.w_s + self.L[:, None] * innovation
        out: FloatArray = self.G_msc @ self.w_s
        return out
