"""Regenerate ``broken_frames.log`` (run from the repository root).

    .venv/bin/python tests/data/protocol/make_frames.py

Layouts come from the DBC through the codec (or, for deliberately invalid
frames, through cantools with ``strict=False``); see README.md for the list.
"""

from __future__ import annotations

from pathlib import Path

import can

from netsusp_core.protocol import ActuatorCommand, Codec, RoadSample, SensorState, SyncRecord
from netsusp_core.protocol.e2e import p11_crc

HERE = Path(__file__).resolve().parent


def _crafted(codec: Codec, name: str, values: dict[str, int | float]) -> bytearray:
    """Encode ``values`` of ``name`` without range checks (for invalid frames)."""
    msg = codec.spec.db.get_message_by_name(name)
    return bytearray(msg.encode(values, strict=False))


def frames() -> list[can.Message]:
    """Return the frames of ``broken_frames.log``, in order."""
    codec = Codec()
    out: list[can.Message] = []

    def rx(frame: can.Message) -> can.Message:
        forwarded = codec.forward(frame)
        assert forwarded is not None
        return forwarded

    a, b = codec.encode(SensorState(100, (0.01234, -0.00321, 0.5, -1.25)), counter=3)
    out += [rx(a), rx(b)]                                                   # 1, 2 OK
    cmd = rx(codec.encode(ActuatorCommand(100, 812.34), counter=3)[0])
    again = can.Message(arbitration_id=cmd.arbitration_id, is_extended_id=False, data=cmd.data)
    out += [cmd, again]                                                     # 3 OK, 4 REPEATED
    out.append(rx(codec.encode(ActuatorCommand(101, 5.0), counter=12)[0]))  # 5 WRONG_SEQUENCE
    road = rx(codec.encode(RoadSample(100, 0.25), counter=3)[0])
    out.append(can.Message(arbitration_id=road.arbitration_id, is_extended_id=False,
                           data=road.data[:7]))                             # 6 WRONG_DLC
    bad = rx(codec.encode(SensorState(101, (0.0, 0.0, 0.0, 0.0)), counter=4)[0])
    flipped = bytearray(bad.data)
    flipped[5] ^= 0x10
    out.append(can.Message(arbitration_id=bad.arbitration_id, is_extended_id=False,
                           data=flipped))                                   # 7 CRC mismatch
    out.append(can.Message(arbitration_id=0x123, is_extended_id=False,
                           data=bytes(8)))                                  # 8 unknown ID
    spec = codec.spec.message("SYNC")
    assert spec.e2e is not None
    sync15 = _crafted(codec, "SYNC", {"E2E_CRC": 0, "E2E_COUNTER": 15, "TICK": 100,
                                      "PERIOD_US": 1000})
    sync15[spec.e2e.crc_byte] = p11_crc(spec.e2e.seed, sync15, spec.e2e.crc_byte)
    out.append(can.Message(arbitration_id=spec.frame_id, is_extended_id=False,
                           data=sync15))                                    # 9 counter 15
    wrong_node = _crafted(codec, "NODE_STATUS_SENSOR", {
        "NODE": 3, "STATE": 1, "TICK": 100, "E2E_ERRORS": 0, "DEADLINE_MISSES": 0,
        "BUS_ERRORS": 0})
    out.append(can.Message(arbitration_id=codec.frame_id("NODE_STATUS_SENSOR"),
                           is_extended_id=False, data=wrong_node))          # 10 NODE mismatch
    bad_state = _crafted(codec, "NODE_STATUS_PLANT", {
        "NODE": 1, "STATE": 9, "TICK": 100, "E2E_ERRORS": 0, "DEADLINE_MISSES": 0,
        "BUS_ERRORS": 0})
    out.append(can.Message(arbitration_id=codec.frame_id("NODE_STATUS_PLANT"),
                           is_extended_id=False, data=bad_state))           # 11 STATE 9
    out.append(can.Message(arbitration_id=codec.frame_id("SYNC"), is_extended_id=False,
                           is_remote_frame=True, dlc=8))                    # 12 remote frame
    sync = codec.encode(SyncRecord(100, 1000), counter=3)[0]
    out.append(can.Message(arbitration_id=sync.arbitration_id, is_extended_id=True,
                           data=sync.data))                                 # 13 extended ID
    out.append(sync)                                                        # 14 OK
    out.append(rx(codec.encode(ActuatorCommand(102, -40.5), counter=13)[0]))  # 15 OK (resync)
    for i, frame in enumerate(out):
        frame.timestamp = 1.0 + 0.001 * i
        frame.channel = "vcan0"
        frame.is_rx = False
    return out


def main() -> None:
    """Write ``broken_frames.log``."""
    with can.Logger(str(HERE / "broken_frames.log")) as logger:
        for frame in frames():
            logger.on_message_received(frame)


if __name__ == "__main__":
    main()
