"""The full car's offline prediction (netsusp_core.prediction.vehicle_prediction): the bus's
fates, the seed's road, the DBC's rounding, through the same stages as the study."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from netsusp_core.canbus.vehicle_bus import corner_message, vehicle_spec
from netsusp_core.loop import Wire
from netsusp_core.prediction import vehicle_bus_fates, vehicle_prediction
from netsusp_core.scenario import Scenario, load_scenario
from netsusp_core.types import FloatArray
from netsusp_core.vehicle_loop import simulate_vehicle
from netsusp_core.vehicle_stages import vehicle_model

SCENARIO = Path(__file__).parent / "data" / "scenarios_valid" / "full_vehicle_short.toml"
_X = ("X1_SUSP_DEFL", "X2_TYRE_DEFL", "X3_SPRUNG_VEL", "X4_UNSPRUNG_VEL", "ROAD_VEL")


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return load_scenario(SCENARIO)


def _through_cantools(message: str, signals: tuple[str, ...]):  # type: ignore[no-untyped-def]
    """A quantiser made of cantools' own encode and decode of the vehicle DBC's frame,
    value by value: an independent account of the wire's rounding."""
    spec = vehicle_spec("reversed")
    msg = spec.db.get_message_by_name(message)

    def carry(values: FloatArray) -> FloatArray:
        x = np.asarray(values, dtype=np.float64)
        flat = x.reshape(-1, len(signals))
        out = np.empty_like(flat)
        for i, row in enumerate(flat):
            data = {s.name: 0 for s in msg.signals} | dict(zip(signals, row, strict=True))
            decoded = msg.decode(msg.encode(data, scaling=True, strict=True), scaling=True)
            out[i] = [decoded[s] for s in signals]
        return out.reshape(x.shape)

    return carry


def _run(sc: Scenario, wire: Wire | None) -> FloatArray:
    model, fates = vehicle_model(sc), vehicle_bus_fates(sc)
    run = simulate_vehicle(model.car, model.controller, systems=model.systems,
                           designs=model.designs, central=model.central, ticks=sc.n_ticks,
                           seeds=1, rng=None, weights=sc.weights,
                           arrivals=(fates.sample, fates.command), phases=model.phases,
                           wire=wire)
    return run.j[0]


def test_the_prediction_rounds_as_cantools_does(scenario: Scenario) -> None:
    predicted = vehicle_prediction(scenario).j[0]
    force = _through_cantools(corner_message("ACTUATOR_CMD_RX", "FL"), ("FORCE",))
    cantools_wire = Wire(sample=_through_cantools(corner_message("SENSOR_SAMPLE_RX", "FL"), _X),
                         force=lambda u: force(u[..., None])[..., 0])
    np.testing.assert_allclose(predicted, _run(scenario, cantools_wire), rtol=1e-12, atol=0)
    exact = _run(scenario, None)  # no rounding at all: close, not equal
    assert 0 < np.max(np.abs(predicted - exact) / exact) < 1e-3


def test_the_prediction_loses_what_the_bus_loses(scenario: Scenario) -> None:
    """PDS = the packets stamped 0 .. K - m - 1 the bus run made unusable, counted on the
    fates; here FL's commands lose arbitration twice ('reversed': FL's forward is last)."""
    fates, K = vehicle_bus_fates(scenario), scenario.n_ticks
    lost = (~fates.sample[:K - scenario.m_sc]).sum() + (~fates.command[:K - scenario.m_ca]).sum()
    assert (~fates.command[:, 0]).sum() == lost == 2
    assert vehicle_prediction(scenario).pds[0] == lost
    late = fates.realisations[0][1]  # FL, controller -> actuator
    assert sorted(late.delay[0][~late.usable[0]]) == [1, 1]  # one period late, not lost
