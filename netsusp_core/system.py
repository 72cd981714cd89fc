"""The networked system: plant, road, delay bounds and cost, and the control law's form.

What every part of netsusp shares -- the designs (:mod:`netsusp_core.design`) make a
:class:`ControlLaw` for a :class:`NetworkedSystem`; the loop, the offline engine, the
analytic cost and the nodes run it.  Eq. (1), (5)-(8) and law (16) of the paper.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

from netsusp_core.errors import ParameterError
from netsusp_core.plant import DiscretePlant, check_nonnegative, check_positive
from netsusp_core.road import Exosystem
from netsusp_core.types import FloatArray

__all__ = ["CostWeights", "PAPER_WEIGHTS", "RoadCoupling", "road_coupling_matrix",
           "NetworkedSystem", "Predictor", "ControlLaw"]


@dataclass(frozen=True)
class CostWeights:
    """Weights of cost (8): ``Q = diag(q1, q2, q3)`` on [SMA, SD, TD] and ``R`` on u.

    Parameters
    ----------
    q1 : float
        Weight on the sprung-mass acceleration [1/(m/s^2)^2], >= 0.
    q2, q3 : float
        Weights on suspension and tyre deflection [1/m^2], >= 0.
    R : float
        Weight on the force [1/N^2], > 0.  Defaults: the paper's values; J is
        dimensionless.
    """

    q1: float = 8e7
    q2: float = 1.5e7
    q3: float = 2e7
    R: float = 212.05

    def __post_init__(self) -> None:
        for name in ("q1", "q2", "q3"):
            check_nonnegative(name, getattr(self, name))
        check_positive("R (control weight)", self.R)

    @property
    def Q(self) -> FloatArray:
        """Q of eq. (8), (3, 3)."""
        return np.diag([self.q1, self.q2, self.q3])


PAPER_WEIGHTS = CostWeights()


class RoadCoupling(enum.Enum):
    """How the road enters the sampled plant."""

    #: Eq. (1): v held over each sample, ``x(k+1) = A x + B u + D F w(k)``.
    ZOH = "zoh"
    #: The continuous road of eq. (5) integrated exactly between samples:
    #: ``x(k+1) = A x + B u + D_w w(k)`` with ``D_w`` from one augmented expm.
    CONTINUOUS = "continuous"


def road_coupling_matrix(
    plant: DiscretePlant, exo: Exosystem, coupling: RoadCoupling
) -> FloatArray:
    """The road's effect over one sample: ``x(k+1) = A x + B u + D_w w(k)``.

    Parameters
    ----------
    plant : DiscretePlant
        Eq. (1), sample period T [s].
    exo : Exosystem
        Eq. (6)-(7), the same T.
    coupling : RoadCoupling
        ZOH: ``D_w = D F`` (eq. (1) with v held); CONTINUOUS: the exact integral of
        the continuous road of eq. (5) over the sample (one augmented expm).

    Returns
    -------
    (4, 2p) array
        D_w [state units per exosystem unit].
    """
    if coupling is RoadCoupling.ZOH:
        out: FloatArray = plant.D @ exo.F
        return out
    n, q = 4, exo.G.shape[0]
    M = np.zeros((n + q, n + q))
    M[:n, :n] = plant.continuous.A_bar
    M[:n, n:] = plant.continuous.D_bar @ exo.F
    M[n:, n:] = exo.G_tilde
    import scipy.linalg  # lazily: nodes that need no design never load scipy (docs/vm.md)
    Phi = scipy.linalg.expm(M * plant.T)
    out = Phi[:n, n:]
    return out


@dataclass(frozen=True)
class NetworkedSystem:
    """Plant, exosystem, delay bounds and weights: everything a design needs.

    Parameters
    ----------
    plant : DiscretePlant
        The sampled quarter car, eq. (1).
    exo : Exosystem
        The road, eq. (6)-(7); same sample period as ``plant``.
    m_sc, m_ca : int
        Buffer delays sensor->controller and controller->actuator [samples], 0..200.
    weights : CostWeights
        Cost (8).
    coupling : RoadCoupling
        How the road enters the sampled plant.

    Attributes
    ----------
    Dw : (4, 2p) array
        :func:`road_coupling_matrix` (``D F`` for the paper's eq. (1)).
    """

    plant: DiscretePlant
    exo: Exosystem
    m_sc: int
    m_ca: int
    weights: CostWeights = PAPER_WEIGHTS
    coupling: RoadCoupling = RoadCoupling.ZOH
    Dw: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        for name in ("m_sc", "m_ca"):
            m = getattr(self, name)
            if isinstance(m, bool) or not isinstance(m, (int, np.integer)) or m < 0:
                raise ParameterError(f"{name} must be a whole number of samples >= 0, got {m!r}")
            if m > 200:
                raise ParameterError(f"{name} must be <= 200 samples, got {m}")
        if abs(self.plant.T - self.exo.T) > 1e-15:
            raise ParameterError(f"plant T={self.plant.T} s and exosystem T={self.exo.T} s differ")
        object.__setattr__(self, "Dw", road_coupling_matrix(self.plant, self.exo, self.coupling))

    @property
    def A(self) -> FloatArray:
        """A of eq. (1), (4, 4)."""
        return self.plant.A

    @property
    def B(self) -> FloatArray:
        """B of eq. (1), (4, 1) [state units per N]."""
        return self.plant.B


class Predictor(enum.Enum):
    """How the controller turns buffer 1's output into an estimate of x(k)."""

    #: Use buffer 1's output as if it were x(k) (the delay-ignoring baseline).
    NONE = "none"
    #: Law (16) as printed: the held sample is taken to be m_sc samples old.
    NOMINAL_AGE = "nominal"
    #: Use the sample's stamp: predict from its true age (model propagation
    #: through dropouts; docs/derivation.md s. 5.3).
    TIMESTAMP = "timestamp"


@dataclass(frozen=True)
class ControlLaw:
    """``u(k) = -Kx xhat(k) - sum_{j=1}^{H} Ku[j-1] u(k-j) - Kw w(k)`` (law (16) in x).

    Parameters
    ----------
    name : str
        The design that made it (a key of :data:`DESIGNS`).
    Kx : (4,) array
        State gain [N per state unit]; ``xhat(k)`` is the predictor's estimate of x(k)
        built from buffer 1's output.
    Ku : (H,) array
        Gains on the controller's own past commands u(k-1) .. u(k-H) [-].
    Kw : (2p,) array
        Road feedforward [N per exosystem unit].
    predictor : Predictor
    m_sc, m_ca : int
        The delay bounds it was designed for [samples].
    """

    name: str
    Kx: FloatArray
    Ku: FloatArray
    Kw: FloatArray
    predictor: Predictor
    m_sc: int
    m_ca: int

    @property
    def history_length(self) -> int:
        """H, the number of past commands the law uses."""
        return int(self.Ku.shape[0])
