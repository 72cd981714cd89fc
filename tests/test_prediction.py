"""The passive reference: u = 0 on the bus run's own road (netsusp_core.prediction)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from netsusp_core.prediction import offline_prediction, passive_prediction
from netsusp_core.scenario import load_scenario

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"


def test_passive_is_the_same_road_without_force() -> None:
    """Superposition (eq. (1) is linear): the closed loop minus the passive run is the
    plant's response to the applied force alone, sum_j A^(k-1-j) B u_bar(j), from a zero
    state and with no road.  This holds only if both runs saw the same road."""
    sc = load_scenario(SCENARIOS / "faults_demo.toml")
    passive, closed = passive_prediction(sc), offline_prediction(sc)
    assert np.all(passive.u_applied == 0.0)
    plant = sc.system().plant
    u = closed.u_applied[0]
    dx = np.zeros(4)
    expected = [dx.copy()]
    for k in range(sc.n_ticks - 1):
        dx = plant.A @ dx + plant.B[:, 0] * u[k]
        expected.append(dx.copy())
    difference = closed.x[0] - passive.x[0]
    scale = np.abs(closed.x[0]).max(axis=0)
    assert np.all(np.abs(difference - np.array(expected)) <= 1e-6 * scale)
    # and the force matters: the two runs are not the same
    assert np.abs(difference).max() > 1e-3 * np.abs(closed.x[0]).max()
