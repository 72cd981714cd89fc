"""Plant of eq. (1)-(2): parameters, exact ZOH discretisation, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.signal

from netsusp_core.errors import NetsuspError, ParameterError
from netsusp_core.plant import MassReading, QuarterCarParameters, continuous_plant, discretise


def test_weight_reading_gives_reference_masses() -> None:
    # Table 1's newtons divided by g = 9.8 are the reference [7] masses (972.2 kg and
    # 113.6 kg) up to the table's rounding to 0.1 N, i.e. 0.05 / 9.8 = 0.0051 kg.
    p = QuarterCarParameters()
    assert p.sprung_mass == pytest.approx(972.2, abs=0.0052)
    assert p.unsprung_mass == pytest.approx(113.6, abs=0.0052)
    assert p.body_natural_frequency == pytest.approx(math.sqrt(42719.6 * 9.8 / 9527.6), rel=1e-15)


def test_literal_reading_keeps_numbers() -> None:
    p = QuarterCarParameters(mass_reading=MassReading.LITERAL_KILOGRAMS)
    assert (p.sprung_mass, p.unsprung_mass) == (9527.6, 1113.3)


@pytest.mark.parametrize("T", [0.001, 0.01, 0.1, 0.5])
def test_zoh_matches_scipy_cont2discrete(T: float) -> None:
    cp = continuous_plant()
    d = discretise(T)
    Bc = np.hstack([cp.B_bar, cp.D_bar])
    Ad, Bd, *_ = scipy.signal.cont2discrete((cp.A_bar, Bc, cp.C, np.zeros((3, 2))), T, "zoh")
    np.testing.assert_allclose(d.A, Ad, rtol=0, atol=1e-12)
    np.testing.assert_allclose(d.B, Bd[:, :1], rtol=1e-10, atol=1e-16)
    np.testing.assert_allclose(d.D, Bd[:, 1:], rtol=1e-10, atol=1e-16)


def test_output_rows_are_acceleration_and_deflections() -> None:
    cp = continuous_plant()
    rng = np.random.default_rng(0)
    x, u = rng.normal(size=4), rng.normal()
    xdot = cp.A_bar @ x + cp.B_bar[:, 0] * u  # road velocity 0
    y = cp.C @ x + cp.E[:, 0] * u
    assert y[0] == pytest.approx(xdot[2], rel=1e-14)  # SMA = d(z_s dot)/dt
    assert (y[1], y[2]) == (x[0], x[1])


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"sprung_mass_table": -1.0}, "sprung_mass_table"),
        ({"sprung_mass_table": 0.0}, "sprung_mass_table"),
        ({"unsprung_mass_table": float("nan")}, "unsprung_mass_table"),
        ({"suspension_stiffness": 0.0}, "suspension_stiffness"),
        ({"tyre_damping": -3.0}, "tyre_damping"),
    ],
)
def test_bad_parameters_raise_naming_them(kwargs: dict[str, float], name: str) -> None:
    with pytest.raises(ParameterError, match=name) as info:
        QuarterCarParameters(**kwargs)
    assert isinstance(info.value, ValueError) and isinstance(info.value, NetsuspError)
    assert repr(next(iter(kwargs.values())))[:3] in str(info.value)


@pytest.mark.parametrize("T", [0.0, -0.1, float("nan"), float("inf")])
def test_bad_sample_period(T: float) -> None:
    with pytest.raises(ParameterError, match="T"):
        discretise(T)
