"""All four nodes in one process on python-can's virtual bus (lockstep).

Covers the node logic and the barrier: the bus run must reproduce the offline
simulator (same scenario, same seed, the DBC's quantisation) to 1e-9, and the frame
counts must agree with what the injector reports.
"""

from __future__ import annotations

import json
import threading
import uuid
from pathlib import Path

import can
import numpy as np
import pytest

from netsusp_core.metrics import summarise
from netsusp_core.protocol import Codec, force_quantiser, road_quantiser, state_quantiser
from netsusp_core.scenario import Scenario, load_scenario, scenario_from_toml
from netsusp_core.simulator import simulate
from nodes.controller import ControllerNode
from nodes.injector import InjectorNode
from nodes.plant import PlantNode
from nodes.sensor import SensorNode

ROOT = Path(__file__).parent.parent


def run_virtual(
    scenario: Scenario, run_dir: Path, timeout: float = 120.0, gateway: bool = False
) -> list[can.Message]:
    """Run the four nodes in threads; with ``gateway`` the controller sits on a second bus."""
    side_a, side_b = f"netsusp-{uuid.uuid4().hex}", f"netsusp-{uuid.uuid4().hex}"
    stop = threading.Event()

    def bus(channel: str) -> can.BusABC:
        return can.Bus(interface="virtual", channel=channel)

    ctrl_channel = side_b if gateway else side_a
    buses = [bus(side_a), bus(ctrl_channel), bus(side_a), bus(side_a), bus(side_a)]
    extra = [bus(side_b)] if gateway else []
    recorder = can.BufferedReader()
    rec_notifier = can.Notifier(buses[4], [recorder])
    nodes = [
        SensorNode(buses[0], scenario, stop, run_dir),
        ControllerNode(buses[1], scenario, stop, run_dir),
        InjectorNode(
            buses[2], scenario, stop, run_dir, controller_bus=extra[0] if gateway else None
        ),
        PlantNode(buses[3], scenario, stop, run_dir),
    ]
    errors: list[BaseException] = []

    def target(node) -> None:
        try:
            node.run()
        except BaseException as exc:  # noqa: BLE001 - reported by the test
            errors.append(exc)
            stop.set()

    threads = [threading.Thread(target=target, args=(n,), daemon=True) for n in nodes]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout)
    stop.set()
    alive = [t for t in threads if t.is_alive()]
    for n in nodes:
        n.io.close()
    rec_notifier.stop()
    for b in buses + extra:
        b.shutdown()
    assert not errors, errors
    assert not alive, "a node did not finish"
    frames = []
    while (m := recorder.get_message(timeout=0)) is not None:
        frames.append(m)
    return frames


def offline(scenario: Scenario):
    spec = scenario.loop_spec()
    law = scenario.design(spec.system).law
    return simulate(
        spec,
        law,
        seeds=[scenario.seed],
        quantise_state=state_quantiser(),
        quantise_force=force_quantiser(),
        quantise_road=road_quantiser(),
        road_information=scenario.road_information,
    )


FAULTS = (Path(__file__).parent / "data" / "scenarios_valid" / "virtual_faults.toml").read_text()


@pytest.mark.parametrize(
    "text_or_file", [FAULTS, "scenarios/table2_d.toml"], ids=["faults", "table2_d"]
)
def test_lockstep_bus_run_equals_offline(tmp_path: Path, text_or_file: str) -> None:
    if text_or_file.endswith(".toml"):
        scenario = load_scenario(ROOT / text_or_file)
        scenario = Scenario(**{**scenario.__dict__, "duration_s": 8.0})
    else:
        scenario = scenario_from_toml(text_or_file)
    frames = run_virtual(scenario, tmp_path)
    ref = offline(scenario)
    plant = json.loads((tmp_path / "plant.json").read_text())
    ours = plant["metrics"]
    m, _ = summarise(ref.metrics(scenario.weights))
    for key in ("sma", "sd", "td", "u_rms", "j"):
        assert ours[key] == pytest.approx(getattr(m, key), rel=1e-9, abs=1e-12), key
    # The whole trajectory, not only its RMS.
    data = np.genfromtxt(tmp_path / "timeseries.csv", delimiter=",", names=True)
    np.testing.assert_allclose(data["u_applied_n"], ref.u_applied[0], rtol=1e-9, atol=1e-9)
    # Frame counts on the bus agree with what the injector says it did.
    inj = json.loads((tmp_path / "injector.json").read_text())
    codec = Codec()
    ids = [f.arbitration_id for f in frames]
    for ch, names in (
        ("sensor_to_controller", ("SENSOR_STATE_A", "SENSOR_STATE_B", "ROAD")),
        ("controller_to_actuator", ("ACTUATOR_CMD",)),
    ):
        tx = sum(ids.count(codec.frame_id(f"{n}_TX")) for n in names)
        rx = sum(ids.count(codec.frame_id(f"{n}_RX")) for n in names)
        c = inj[ch]
        assert tx == c["seen"]
        assert rx == tx - c["dropped"] + c["duplicated"] == c["forwarded"]
        fate_unusable = c["unusable_packets"]
        assert fate_unusable == int(
            np.count_nonzero(~(ref.usable_sc if ch == "sensor_to_controller" else ref.usable_ca))
        )


def test_two_buses_with_the_injector_as_gateway(tmp_path: Path) -> None:
    scenario = scenario_from_toml(FAULTS)
    frames = run_virtual(scenario, tmp_path, gateway=True)
    ref = offline(scenario)
    ours = json.loads((tmp_path / "plant.json").read_text())["metrics"]
    m, _ = summarise(ref.metrics(scenario.weights))
    for key in ("sma", "sd", "td", "u_rms", "j"):
        assert ours[key] == pytest.approx(getattr(m, key), rel=1e-9, abs=1e-12), key
    # On the plant's bus: no SENSOR_STATE_RX (they went to the controller's bus).
    codec = Codec()
    ids = {f.arbitration_id for f in frames}
    assert codec.frame_id("SENSOR_STATE_A_RX") not in ids
    assert codec.frame_id("ACTUATOR_CMD_RX") in ids and codec.frame_id("SENSOR_STATE_A_TX") in ids
