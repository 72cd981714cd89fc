"""Bus load figures (docs/protocol.md quotes these)."""

from __future__ import annotations

from pathlib import Path

import pytest

from netsusp_core.errors import ParameterError
from netsusp_core.protocol import bus_load, frame_bits

DOC = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"


def test_frame_bits() -> None:
    assert frame_bits(8) == 135
    assert frame_bits(8, worst_case_stuffing=False) == 111
    assert frame_bits(0) == 55
    with pytest.raises(ParameterError):
        frame_bits(9)


@pytest.mark.parametrize(
    ("period", "bits_per_s", "load"),
    [(0.1, 21_870, 0.04374), (0.01, 167_670, 0.33534), (0.001, 1_625_670, 3.25134)],
)
def test_bus_load_500k(period: float, bits_per_s: float, load: float) -> None:
    result = bus_load(period)
    assert result.frames_per_tick == 12  # SYNC + 3 PLANT_TRUTH + 2x(2 SENSOR_STATE, ROAD, CMD)
    assert result.cyclic_frames_per_s == pytest.approx(42.0)  # 4 NODE_STATUS x 10/s + 2/s
    assert result.bits_per_s == pytest.approx(bits_per_s)
    assert result.load == pytest.approx(load)
    assert result.min_period_s == pytest.approx(1620 / (500_000 - 5_670))


def test_bus_load_figures_are_in_the_docs() -> None:
    text = DOC.read_text()
    for figure in ("4.37 %", "33.5 %", "325 %", "3.28 ms", "21 870", "167 670", "1 625 670"):
        assert figure in text, figure


def test_bus_load_rejects_bad_input() -> None:
    with pytest.raises(ParameterError):
        bus_load(0.0)
    with pytest.raises(ParameterError):
        bus_load(0.01, bitrate=0)
