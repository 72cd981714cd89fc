"""Shared fixtures: the paper's plant and road at T = 0.1 s."""

from __future__ import annotations

from pathlib import Path

import pytest

from netsusp_core.design import NetworkedSystem
from netsusp_core.plant import DiscretePlant, discretise
from netsusp_core.road import Exosystem, RoadParameters, exosystem

DATA = Path(__file__).parent / "data"
ROOT = Path(__file__).parent.parent


@pytest.fixture(scope="session")
def plant() -> DiscretePlant:
    return discretise(0.1)


@pytest.fixture(scope="session")
def exo() -> Exosystem:
    return exosystem(0.1, RoadParameters(gd0=64e-6))


@pytest.fixture(scope="session")
def system_2_4(plant: DiscretePlant, exo: Exosystem) -> NetworkedSystem:
    return NetworkedSystem(plant, exo, 2, 4)


@pytest.fixture(scope="session")
def system_3_8(plant: DiscretePlant, exo: Exosystem) -> NetworkedSystem:
    return NetworkedSystem(plant, exo, 3, 8)
