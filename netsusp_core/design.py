"""The gain designs of a :class:`~netsusp_core.system.NetworkedSystem`: the paper's Theorem 1 and the baselines.

Everything here is offline mathematics: it turns a plant, a road and the two delay
bounds into a :class:`ControlLaw` (gains) that :mod:`netsusp_core.controller` runs.

Designs
-------
``paper``
    Theorem 1: state transformation (10)-(11), weights Q_zu, Q_wu, R_tilde of (14),
    Riccati (18), Stein (19), law (16).  Typos resolved in docs/derivation.md s. 3-5.
``exact``
    The exact optimum of the drop-free delayed problem by state augmentation:
    state (x, u(k-m_ca) .. u(k-1)) with the exosystem as feedforward.
``exact_z``
    The same optimum reached through the transformation (10): cost (8) is, exactly,
    a delay-free cost in (z, w, u) (docs/derivation.md s. 3.3).  Tests check its gains
    equal ``exact``'s, which checks both.
``lqr``
    An LQR designed as if there were no delays (m_sc = m_ca = 0), run on the delayed loop.
``passive``
    u = 0.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Literal, get_args

import numpy as np

from netsusp_core.errors import ParameterError, SolverError
from netsusp_core.system import (
    PAPER_WEIGHTS,
    ControlLaw,
    NetworkedSystem,
    Predictor,
)
from netsusp_core.types import FloatArray, IntArray

__all__ = [
    "LQSolution",
    "PaperWeights",
    "Design",
    "ControllerName",
    "CONTROLLERS",
    "solve_lq_exosystem",
    "paper_weights",
    "design",
    "DESIGNS",
    "solve_stein",
    "history_length",
    "exact_z_weights",
    "delay_free_weights",
    "diagnose",
]

#: Tolerance on the relative residuals of the Riccati and Stein equations.
RESIDUAL_TOLERANCE = 1e-9
_EPS = float(np.finfo(float).eps)
#: How far a weight may lie from the paper's before a failing design is blamed on it
#: [decades] (:func:`diagnose`, its last rule).
WEIGHT_DECADES = 3.0


@dataclass(frozen=True)
class LQSolution:
    """Solution of the average-cost LQ problem with an exosystem feedforward.

    Attributes
    ----------
    P : (n, n) array
        Solves the Riccati equation (18).
    P1 : (n, q) array
        Solves the Stein equation (19).
    K, Kw : (r, n), (r, q) arrays
        ``u = -K s - Kw w`` (r inputs).
    riccati_residual, stein_residual : float
        Relative residuals (Frobenius norm of the residual over the largest term's).
    effective_r : float
        The smallest eigenvalue of ``R + B'PB`` (the value itself for one input); > 0
        for a minimum.
    closed_loop_radius : float
        rho(A - B K) < 1.
    """

    P: FloatArray
    P1: FloatArray
    K: FloatArray
    Kw: FloatArray
    riccati_residual: float
    stein_residual: float
    effective_r: float  # min eigenvalue of R + B^T P B, must be > 0
    closed_loop_radius: float


def _rel(res: FloatArray, *terms: FloatArray) -> float:
    scale = max(float(np.linalg.norm(t)) for t in terms)
    return float(np.linalg.norm(res)) / (scale if scale > 0 else 1.0)


def solve_lq_exosystem(
    A: FloatArray,
    B: FloatArray,
    Dw: FloatArray,
    G: FloatArray,
    Qss: FloatArray,
    S: FloatArray,
    Nsw: FloatArray,
    Swu: FloatArray,
    R: FloatArray,
    *,
    tolerance: float = RESIDUAL_TOLERANCE,
) -> LQSolution:
    """Minimise the average of ``s'Qss s + 2 s'Nsw w + 2 s'S u + 2 w'Swu u + u'R u``.

    Subject to ``s(k+1) = A s + B u + Dw w``, ``w(k+1) = G w`` (w marginally stable,
    uncontrollable).  The relative value function is ``s'P s + 2 s'P1 w``:

    * Riccati:  ``P = A'PA - (A'PB + S)(R + B'PB)^{-1}(B'PA + S') + Qss``
    * gain:     ``K = (R + B'PB)^{-1}(B'PA + S')``, ``Acl = A - B K``
    * Stein:    ``P1 = Acl' P1 G + Nsw + Acl' P Dw - K' Swu'``
    * feedforward: ``Kw = (R + B'PB)^{-1}(B'P Dw + B'P1 G + Swu')``

    ``R`` may be indefinite: the stabilising solution is sought and
    ``R + B'PB > 0`` is checked (docs/derivation.md s. 5).

    Parameters
    ----------
    A, B, Dw, G : (n, n), (n, r), (n, q), (q, q) arrays
        Dynamics of s and of the exosystem w; r inputs (1 for the quarter car, 4 for
        the full car of :mod:`netsusp_core.vehicle`).
    Qss, S, Nsw, Swu, R : (n, n), (n, r), (n, q), (q, r), (r, r) arrays
        Cost weights (for the paper's design: eq. (14)-(15)).
    tolerance : float
        Largest relative residual accepted for (18) and (19).

    Returns
    -------
    LQSolution

    Raises
    ------
    SolverError
        If the Riccati equation has no stabilising solution, ``R + B'PB <= 0``, or a
        residual exceeds ``tolerance``.
    """
    Qss = 0.5 * (Qss + Qss.T)
    try:
        import scipy.linalg  # lazily: nodes that need no design never load scipy (docs/vm.md)
        P = scipy.linalg.solve_discrete_are(A, B, Qss, R, s=S)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise SolverError(f"Riccati equation: no stabilising solution ({exc})") from exc
    if not np.all(np.isfinite(P)):
        raise SolverError("Riccati equation: solution is not finite")
    Reff = R + B.T @ P @ B
    reff = float(np.min(np.linalg.eigvalsh(0.5 * (Reff + Reff.T))))
    if not reff > 0:
        raise SolverError(
            f"R + B'PB must be > 0 for a minimum, got min eigenvalue {reff:.6g} (limit 0)"
        )
    K = np.linalg.solve(Reff, B.T @ P @ A + S.T)
    ric = A.T @ P @ A - (A.T @ P @ B + S) @ K + Qss - P
    ric_rel = _rel(ric, P, A.T @ P @ A, Qss)
    if not ric_rel <= tolerance:
        raise SolverError(
            f"Riccati residual {ric_rel:.3g} above tolerance {tolerance:.1g} (relative)"
        )
    Acl = A - B @ K
    rho = float(np.max(np.abs(np.linalg.eigvals(Acl))))
    if not rho < 1.0:
        raise SolverError(f"Riccati solution is not stabilising: rho(A - BK) = {rho:.6g} >= 1")
    N = Nsw + Acl.T @ P @ Dw - K.T @ Swu.T
    P1 = solve_stein(Acl.T, G, N)
    stein = Acl.T @ P1 @ G + N - P1
    stein_rel = _rel(stein, P1, N)
    if not stein_rel <= tolerance:
        raise SolverError(
            f"Stein residual {stein_rel:.3g} above tolerance {tolerance:.1g} (relative)"
        )
    Kw = np.linalg.solve(Reff, B.T @ P @ Dw + B.T @ P1 @ G + Swu.T)
    return LQSolution(
        P=P,
        P1=P1,
        K=K,
        Kw=Kw,
        riccati_residual=ric_rel,
        stein_residual=stein_rel,
        effective_r=reff,
        closed_loop_radius=rho,
    )


def solve_stein(M: FloatArray, G: FloatArray, N: FloatArray) -> FloatArray:
    """Solve the Stein equation ``X - M X G = N`` exactly (no iteration); eq. (19).

    Parameters
    ----------
    M, G, N : (n, n), (q, q), (n, q) arrays

    Returns
    -------
    (n, q) array
        X.

    Notes
    -----
    Columns of X couple only through the
    non-zero pattern of G, so X splits into independent column blocks (for the road
    exosystem: one 2-column block per oscillator); each block is solved through its
    Kronecker form ``(I - G_b' (x) M) vec(X_b) = vec(N_b)``.  A dense G of large
    size falls back to Bartels-Stewart (:func:`scipy.linalg.solve_sylvester`).
    Unique iff no product of eigenvalues ``lambda_i(M) mu_j(G)`` equals 1.
    """
    n, q = N.shape
    import scipy.linalg  # lazily: nodes that need no design never load scipy (docs/vm.md)
    import scipy.sparse
    import scipy.sparse.csgraph
    n_comp, labels = scipy.sparse.csgraph.connected_components(
        scipy.sparse.csr_matrix(np.abs(G) + np.abs(G.T) > 0), directed=False
    )
    blocks: dict[int, list[IntArray]] = {}
    for c in range(n_comp):
        idx = np.flatnonzero(labels == c)
        blocks.setdefault(idx.size, []).append(idx)
    X = np.zeros((n, q))
    try:
        for size, idx_list in blocks.items():
            if size * n > 1024:
                for idx in idx_list:
                    Gb = G[np.ix_(idx, idx)]
                    Ginv = np.linalg.inv(Gb)
                    X[:, idx] = scipy.linalg.solve_sylvester(M, -Ginv, -N[:, idx] @ Ginv)
                continue
            I = np.array(idx_list)  # (nb, size)
            Gb = G[I[:, :, None], I[:, None, :]]  # (nb, size, size)
            # vec (column-major) of M X G is (G' kron M) vec X.
            kron = np.einsum("bij,kl->bjkil", Gb, M).reshape(len(idx_list), size * n, size * n)
            lhs = np.eye(size * n)[None] - kron
            rhs = N[:, I].transpose(1, 2, 0).reshape(len(idx_list), size * n)
            sol = np.linalg.solve(lhs, rhs[..., None])[..., 0]
            X[:, I] = sol.reshape(len(idx_list), size, n).transpose(2, 0, 1)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise SolverError(f"Stein equation X - M X G = N: solve failed ({exc})") from exc
    return X


def _powers(A: FloatArray, lo: int, hi: int) -> dict[int, FloatArray]:
    """{i: A^i} for lo <= i <= hi (negative powers through the inverse)."""
    out: dict[int, FloatArray] = {0: np.eye(A.shape[0])}
    try:
        Ainv = np.linalg.inv(A)
    except np.linalg.LinAlgError:
        cond = f"A = e^(A_bar T) is singular to machine precision (cond {np.linalg.cond(A):.3g})"
        raise SolverError(f"{cond}: the sample period is too long", inputs=("plant", "T"),
                          condition=f"{cond}, limit 1/eps = {1 / _EPS:.3g}") from None
    for i in range(1, max(hi, 0) + 1):
        out[i] = out[i - 1] @ A
    for i in range(1, max(-lo, 0) + 1):
        out[-i] = out[-(i - 1)] @ Ainv
    return out


@dataclass(frozen=True)
class PaperWeights:
    """Eq. (14) with the typos resolved (B_bar = A^{-m_ca} B, eq. (11)).

    Attributes
    ----------
    B_bar : (4, 1) array
        Input matrix of the transformed state z, eq. (11).
    Qzu, Qwu : (4, 1), (2p, 1) arrays
        Cross weights of cost (15).
    R1, R_tilde : (1, 1) arrays
        ``R_tilde = R + R_tilde_1``; may be negative (docs/derivation.md s. 5).
    """

    B_bar: FloatArray
    Qzu: FloatArray
    Qwu: FloatArray
    R1: FloatArray
    R_tilde: FloatArray


def paper_weights(system: NetworkedSystem) -> PaperWeights:
    """Q_zu, Q_wu, R_tilde_1 and R_tilde = R + R_tilde_1 of eq. (14).

    Parameters
    ----------
    system : NetworkedSystem

    Returns
    -------
    PaperWeights
    """
    A, B, C, E = system.A, system.B, system.plant.C, system.plant.E
    Dw, G, Q = system.Dw, system.exo.G, system.weights.Q
    m = system.m_ca
    Ap = _powers(A, -m, m)
    B_bar = Ap[-m] @ B  # eq. (11): the printed "B_bar = A^{-m}" lacks B
    Qzu = (C @ Ap[m]).T @ Q @ E
    for i in range(1, m + 1):
        Qzu = Qzu - (C @ Ap[i]).T @ Q @ C @ Ap[i - 1] @ B_bar
    Gp = [np.eye(G.shape[0])]
    for _ in range(max(m - 1, 0)):
        Gp.append(Gp[-1] @ G)
    q = G.shape[0]
    first = np.zeros((C.shape[0], q))
    for i in range(1, m + 1):
        first = first + C @ Ap[m - i] @ Dw @ Gp[i - 1]
    Qwu = first.T @ Q @ E
    for i in range(1, m + 1):
        for j in range(0, m - i + 1):
            Qwu = Qwu - (C @ Ap[j] @ Dw @ Gp[i - 1]).T @ Q @ C @ Ap[j + i - 1] @ B_bar
    R1 = E.T @ Q @ E
    for i in range(1, m + 1):
        CB = C @ Ap[-i] @ B
        R1 = R1 - CB.T @ Q @ CB
    R_tilde = system.weights.R * np.eye(1) + R1
    return PaperWeights(B_bar=B_bar, Qzu=Qzu, Qwu=Qwu, R1=R1, R_tilde=R_tilde)


@dataclass(frozen=True)
class Design:
    """A designed controller: the runtime law plus what the design computed.

    Attributes
    ----------
    law : ControlLaw
    solution : LQSolution or None
        None for designs without an LQ problem (``passive``).
    system : NetworkedSystem
    extras : dict of str to array
        Intermediate matrices (e.g. eq. (14)'s weights for ``paper``).
    """

    law: ControlLaw
    solution: LQSolution | None
    system: NetworkedSystem
    extras: dict[str, FloatArray] = field(default_factory=dict)


def history_length(system: NetworkedSystem) -> int:
    """H = m_ca + m_sc + 1: the controller's own past commands every law may need.

    Parameters
    ----------
    system : NetworkedSystem

    Returns
    -------
    int

    The nominal predictor uses u(k - m_ca - i), i = 1..m_sc; the time-stamp
    predictor u(k - 1 - m_ca); the z-transformation (10) u(k-1) .. u(k-m_ca).
    """
    return system.m_ca + system.m_sc + 1


def _z_law_history(system: NetworkedSystem, Kz: FloatArray) -> FloatArray:
    """Ku of the z-form law: z(k) = x(k) + sum_{l=1}^{m} A^{-(m+1-l)} B u(k-l) (eq. (10))."""
    m = system.m_ca
    H = history_length(system)
    Ku = np.zeros(H)
    Ap = _powers(system.A, -m, 0)
    for lag in range(1, m + 1):
        Ku[lag - 1] = float((Kz @ Ap[-(m + 1 - lag)] @ system.B).item())
    return Ku


def _z_law(system: NetworkedSystem, sol: LQSolution, name: str, predictor: Predictor) -> ControlLaw:
    """The runtime law of a design in z: u = -K z(k) - Kw w(k), z from (10)."""
    return ControlLaw(
        name=name,
        Kx=sol.K[0].copy(),
        Ku=_z_law_history(system, sol.K),
        Kw=sol.Kw[0].copy(),
        predictor=predictor,
        m_sc=system.m_sc,
        m_ca=system.m_ca,
    )


def _design_paper(system: NetworkedSystem, predictor: Predictor) -> Design:
    pw = paper_weights(system)
    C, Q = system.plant.C, system.weights.Q
    q = system.exo.G.shape[0]
    sol = solve_lq_exosystem(
        system.A,
        pw.B_bar,
        system.Dw,
        system.exo.G,
        C.T @ Q @ C,
        pw.Qzu,
        np.zeros((4, q)),
        pw.Qwu,
        pw.R_tilde,
    )
    name = "paper" if predictor is Predictor.NOMINAL_AGE else "paper_ts"
    law = _z_law(system, sol, name, predictor)
    extras = {
        "B_bar": pw.B_bar,
        "Qzu": pw.Qzu,
        "Qwu": pw.Qwu,
        "R1": pw.R1,
        "R_tilde": pw.R_tilde,
    }
    return Design(law=law, solution=sol, system=system, extras=extras)


def exact_z_weights(system: NetworkedSystem) -> dict[str, FloatArray]:
    """The exact delay-free cost in (z, w, u): ``y(k + m) = C A^m z + C Phi_w w + E u``.

    ``Phi_w = sum_{i=0}^{m-1} A^{m-1-i} D_w G^i`` (docs/derivation.md s. 3.3).

    Parameters
    ----------
    system : NetworkedSystem

    Returns
    -------
    dict of str to array
        ``B_bar`` (4, 1), ``Cz`` (3, 4), ``Cw`` (3, 2p) and the weights ``Qss``, ``S``,
        ``Nsw``, ``Swu``, ``R`` for :func:`solve_lq_exosystem`.
    """
    return delay_free_weights(system.A, system.B, system.plant.C, system.plant.E, system.Dw,
                              system.exo.G, system.weights.Q,
                              system.weights.R * np.eye(1), system.m_ca)


def delay_free_weights(A: FloatArray, B: FloatArray, C: FloatArray, E: FloatArray,
                       Dw: FloatArray, G: FloatArray, Q: FloatArray, R: FloatArray, m: int,
                       H: FloatArray | None = None) -> dict[str, FloatArray]:
    """:func:`exact_z_weights` for any plant: n states, r inputs, outputs with a road term.

    ``x(k+1) = A x + B u(k - m) + Dw w``, ``y(k) = C x + E u(k - m) + H w(k)``; then
    ``y(k + m) = C A^m z(k) + (C Phi_w + H G^m) w(k) + E u(k)`` with z of (10)
    (docs/derivation.md s. 3.2; docs/vehicle.md s. 4 for ``H``).

    Parameters
    ----------
    A, B, C, E, Dw, G : (n, n), (n, r), (o, n), (o, r), (n, q), (q, q) arrays
    Q, R : (o, o), (r, r) arrays
        Weights of cost (8) on y and on u.
    m : int
        m_ca [samples].
    H : (o, q) array, optional
        The road's direct term in y (None: the paper's y_c = C x + E u).

    Returns
    -------
    dict of str to array
        ``B_bar`` (n, r), ``Cz`` (o, n), ``Cw`` (o, q), ``Qss``, ``S``, ``Nsw``, ``Swu``, ``R``.
    """
    Ap = _powers(A, -m, m)
    Phi = np.zeros_like(Dw)
    Gi = np.eye(G.shape[0])
    for i in range(m):
        Phi = Phi + Ap[m - 1 - i] @ Dw @ Gi
        Gi = Gi @ G
    Cz, Cw = C @ Ap[m], C @ Phi
    if H is not None:  # Gi is G^m here
        Cw = Cw + H @ Gi
    return {
        "B_bar": Ap[-m] @ B,
        "Cz": Cz,
        "Cw": Cw,
        "Qss": Cz.T @ Q @ Cz,
        "S": Cz.T @ Q @ E,
        "Nsw": Cz.T @ Q @ Cw,
        "Swu": Cw.T @ Q @ E,
        "R": R + E.T @ Q @ E,
    }


def _design_exact_z(system: NetworkedSystem, predictor: Predictor) -> Design:
    w = exact_z_weights(system)
    sol = solve_lq_exosystem(
        system.A, w["B_bar"], system.Dw, system.exo.G, w["Qss"], w["S"], w["Nsw"], w["Swu"], w["R"]
    )
    return Design(
        law=_z_law(system, sol, "exact_z", predictor), solution=sol, system=system, extras=w
    )


def _design_exact_augmented(system: NetworkedSystem, predictor: Predictor) -> Design:
    """State (x(k), u(k-m), ..., u(k-1)); y(k) = C x(k) + E u(k-m)."""
    A, B, C, E = system.A, system.B, system.plant.C, system.plant.E
    Dw, G, Q, R = system.Dw, system.exo.G, system.weights.Q, system.weights.R
    m, q = system.m_ca, system.exo.G.shape[0]
    n = 4 + m
    if m == 0:
        As, Bs, Dws = A, B, Dw
        Cy, Ey = C, E
    else:
        As = np.zeros((n, n))
        As[:4, :4] = A
        As[:4, 4:5] = B  # x(k+1) gets B u(k - m) = B h_1
        As[4:-1, 5:] = np.eye(m - 1)  # h shifts towards the oldest slot
        Bs = np.zeros((n, 1))
        Bs[-1, 0] = 1.0  # h_m(k+1) = u(k)
        Dws = np.vstack([Dw, np.zeros((m, q))])
        Cy = np.hstack([C, E, np.zeros((3, m - 1))])
        Ey = np.zeros((3, 1))
    sol = solve_lq_exosystem(
        As,
        Bs,
        Dws,
        G,
        Cy.T @ Q @ Cy,
        Cy.T @ Q @ Ey,
        np.zeros((n, q)),
        np.zeros((q, 1)),
        R * np.eye(1) + Ey.T @ Q @ Ey,
    )
    H = history_length(system)
    Ku = np.zeros(H)
    for j in range(1, m + 1):  # h_j = u(k - m - 1 + j): lag m + 1 - j
        Ku[m + 1 - j - 1] = sol.K[0, 4 + j - 1]
    law = ControlLaw(
        name="exact",
        Kx=sol.K[0, :4].copy(),
        Ku=Ku,
        Kw=sol.Kw[0].copy(),
        predictor=predictor,
        m_sc=system.m_sc,
        m_ca=system.m_ca,
    )
    return Design(law=law, solution=sol, system=system)


def _design_lqr(system: NetworkedSystem) -> Design:
    free = NetworkedSystem(
        plant=system.plant,
        exo=system.exo,
        m_sc=0,
        m_ca=0,
        weights=system.weights,
        coupling=system.coupling,
    )
    d = _design_exact_z(free, Predictor.NONE)
    law = ControlLaw(
        name="lqr",
        Kx=d.law.Kx,
        Ku=np.zeros(history_length(system)),
        Kw=d.law.Kw,
        predictor=Predictor.NONE,
        m_sc=system.m_sc,
        m_ca=system.m_ca,
    )
    return Design(law=law, solution=d.solution, system=system)


def _design_passive(system: NetworkedSystem) -> Design:
    law = ControlLaw(
        name="passive",
        Kx=np.zeros(4),
        Ku=np.zeros(history_length(system)),
        Kw=np.zeros(system.exo.G.shape[0]),
        predictor=Predictor.NONE,
        m_sc=system.m_sc,
        m_ca=system.m_ca,
    )
    return Design(law=law, solution=None, system=system)


#: The designs, by the name scenarios and the CLI use.
ControllerName = Literal["paper", "paper_ts", "exact", "exact_z", "lqr", "passive"]
CONTROLLERS: tuple[ControllerName, ...] = get_args(ControllerName)

#: Registry: controller name -> design function (one table, no if-chain).
DESIGNS: Mapping[str, Callable[[NetworkedSystem], Design]] = {
    "paper": lambda s: _design_paper(s, Predictor.NOMINAL_AGE),
    "paper_ts": lambda s: _design_paper(s, Predictor.TIMESTAMP),
    "exact": lambda s: _design_exact_augmented(s, Predictor.TIMESTAMP),
    "exact_z": lambda s: _design_exact_z(s, Predictor.TIMESTAMP),
    "lqr": _design_lqr,
    "passive": _design_passive,
}


def design(system: NetworkedSystem, controller: str = "paper") -> Design:
    """Design ``controller`` for ``system``.

    Parameters
    ----------
    system : NetworkedSystem
    controller : str
        A key of :data:`DESIGNS`: ``paper`` (Theorem 1, law (16) as printed),
        ``paper_ts`` (the same gains, time-stamp predictor), ``exact`` (state
        augmentation), ``exact_z`` (the same optimum through (10)), ``lqr`` (delays
        ignored), ``passive`` (u = 0).

    Returns
    -------
    Design

    Raises
    ------
    ParameterError
        Unknown controller name.
    SolverError
        The Riccati or Stein equation has no acceptable solution.

    Examples
    --------
    >>> from netsusp_core.plant import discretise
    >>> from netsusp_core.road import RoadParameters, exosystem
    >>> s = NetworkedSystem(discretise(0.1), exosystem(0.1, RoadParameters()), 2, 4)
    >>> d = design(s, "paper")
    >>> d.law.Kx.shape, d.law.history_length, d.solution.closed_loop_radius < 1
    ((4,), 7, True)
    """
    try:
        build = DESIGNS[controller]
    except KeyError:
        raise ParameterError(
            f"controller must be one of {', '.join(DESIGNS)}, got {controller!r}"
        ) from None
    try:
        return build(system)
    except SolverError as exc:
        if exc.inputs:
            raise
        found = diagnose(system, controller)
        if found is None:
            raise
        raise SolverError(str(exc), inputs=found[0], condition=found[1]) from exc


#: The designs that run on z of transformation (10), so divide by A^m_ca.
_Z_DESIGNS = ("paper", "paper_ts", "exact_z")


def diagnose(system: NetworkedSystem, controller: str) -> tuple[tuple[str, ...], str] | None:
    """Which input of a design that failed the failure traces to, from the system alone.

    Called once, after the design raised :class:`SolverError`; the design is not run
    again.  The rules, in order (docs/scenarios.md, *A design that fails*):

    1. a term ``q_i C_i' C_i`` of cost (8) overflows (not finite): ``weights.q_i``;
    2. the input is lost to rounding: a mode of A with ``|lambda| >= 1 - sqrt(eps)`` has
       PBH margin ``sigma_min([A - lambda I, B]) / ||[A B]|| < sqrt(eps)`` -- (A, B) is not
       stabilisable in double precision: ``plant``, then ``T``;
    3. transformation (10) divides by ``A^m_ca`` (the z designs): with
       ``eps cond(A^m_ca)^2`` above the residual tolerance the weights of (14) cancel
       beyond a double's precision: ``m_ca``, then ``T``;
    4. a weight more than :data:`WEIGHT_DECADES` decades from the paper's (they set the
       Riccati equation's scaling): the weights, furthest first.

    Parameters
    ----------
    system : NetworkedSystem
        The system whose design failed.
    controller : str
        The design's name.

    Returns
    -------
    (inputs, condition) or None
        ``inputs`` as :class:`SolverError`'s (``weights.q1``, ``plant``, ``m_ca``, ``T``),
        ``condition`` one line naming the quantity and its limit; None when no rule holds.
    """
    C, E, B, A = system.plant.C, system.plant.E, system.B, system.A
    w = system.weights
    with np.errstate(all="ignore"):
        over = [i for i, q in enumerate((w.q1, w.q2, w.q3))
                if not (np.all(np.isfinite(q * np.outer(C[i], C[i])))
                        and np.isfinite(q * E[i, 0] ** 2))]
    if over:
        i = over[0]
        return (tuple(f"weights.q{j + 1}" for j in over),
                f"q{i + 1} C{i + 1}'C{i + 1} of cost (8) overflows: beyond the largest double "
                f"{np.finfo(float).max:.3g}")
    AB = np.hstack([A, B])
    scale = float(np.linalg.norm(AB, 2))
    for lam in np.linalg.eigvals(A):
        if abs(lam) >= 1.0 - np.sqrt(_EPS):
            margin = float(np.linalg.svd(AB - np.hstack([lam * np.eye(4), np.zeros((4, 1))]),
                                         compute_uv=False)[-1]) / scale
            if margin < np.sqrt(_EPS):
                return (("plant", "T"),
                        f"(A, B) is not stabilisable in double precision: the mode at "
                        f"|lambda| = {abs(lam):.10g} has PBH margin {margin:.3g}, limit "
                        f"sqrt(eps) = {np.sqrt(_EPS):.2g} (|B| = {np.linalg.norm(B):.3g})")
    if controller in _Z_DESIGNS and system.m_ca > 0:
        kappa = float(np.linalg.cond(np.linalg.matrix_power(A, system.m_ca)))
        if _EPS * kappa**2 > RESIDUAL_TOLERANCE:
            return (("m_ca", "T"),
                    f"transformation (10) divides by A^{system.m_ca}, cond {kappa:.3g}: "
                    f"eps cond^2 = {_EPS * kappa**2:.3g} above the residual tolerance "
                    f"{RESIDUAL_TOLERANCE:.1g}")
    paper = PAPER_WEIGHTS
    far = sorted(((abs(np.log10(getattr(w, k) / getattr(paper, k))), k)
                  for k in ("q1", "q2", "q3", "R") if getattr(w, k) > 0), reverse=True)
    far = [(d, k) for d, k in far if d > WEIGHT_DECADES]
    if far:
        (d, k), others = far[0], "".join(f"; {k} {d:.3g}" for d, k in far[1:])
        return (tuple(f"weights.{k}" for _, k in far),
                f"{k} is {d:.3g} decades from the paper's {getattr(paper, k):.6g}, limit "
                f"{WEIGHT_DECADES:g}{others}")
    return None
